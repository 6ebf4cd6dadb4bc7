"""Output paths checked before any work: a command that would fail to write its results after
minutes of simulation or measurement fails at once instead, naming the path and the flag."""

from __future__ import annotations

import os
from pathlib import Path

from wvn.errors import InputError

__all__ = ["check_output_file", "check_output_folder", "prepare_output"]


def _nearest_existing(path: Path) -> Path:
    """``path`` itself or its nearest ancestor that exists (``.`` for a relative path)."""
    for p in (path, *path.parents):
        if p.exists():
            return p
    return Path(".")


def _check_creatable(path: Path, what: str) -> None:
    """Raise :class:`InputError` unless ``path``'s missing parents can be created and written."""
    base = _nearest_existing(path.parent)
    if not base.is_dir():
        raise InputError(f"cannot create {what} {path}: {base} exists and is not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"cannot create {what} {path}: {base} is not writable")


def check_output_folder(path: str | Path, what: str = "the output folder") -> Path:
    """``path`` as a :class:`Path` if it is a folder or can be created; creates nothing.

    Raises:
        InputError: ``path`` exists and is not a folder, or a parent of it is a file or is not
            writable (the message names ``what``, e.g. ``--out``).
    """
    out = Path(path)
    if out.exists():
        if not out.is_dir():
            raise InputError(f"{what} {out} exists and is not a folder")
        return out
    _check_creatable(out, what)
    return out


def check_output_file(path: str | Path, what: str) -> Path:
    """``path`` as a :class:`Path` if a file can be written there (missing parent folders are
    created when it is written); creates nothing.

    Raises:
        InputError: ``path`` is a folder, or a parent of it is a file or is not writable.
    """
    out = Path(path)
    if out.is_dir():
        raise InputError(f"{what} {out} is a folder, not a file")
    _check_creatable(out, what)
    return out


def prepare_output(out_dir: str | Path) -> Path:
    """Create the output folder (parents too); raise :class:`InputError` if that is impossible."""
    out = check_output_folder(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder {out}: {exc}") from exc
    return out
