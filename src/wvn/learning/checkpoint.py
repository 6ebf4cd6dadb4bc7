"""Learner checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint holds the learner's :meth:`~wvn.learning.learner.Learner.state_dict` (weights,
optimiser state, threshold, confidence statistics, ``feature_dim``, ``hidden``, step count, loss
history, sampling state) and a caller's ``extra`` mapping of plain values. It is written to a
temporary file in the same folder, flushed to disk, and renamed over the target, so a crash leaves
either the old file or the new one, never half of one.

Example:
    >>> save_checkpoint(path, learner, {"mission": "park"})      # doctest: +SKIP
    >>> load_checkpoint(path, learner)["extra"]                   # doctest: +SKIP
    {'mission': 'park'}
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import torch

from wvn.errors import CheckpointError, InputError
from wvn.learning.learner import Learner

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "wvn.learner"
"""Value of the ``format`` key that marks a wvn learner checkpoint."""
CHECKPOINT_VERSION = 1
"""Layout version written by :func:`save_checkpoint`."""

_PLAIN = (str, int, float, bool, type(None), torch.Tensor)


def _check_plain(value: Any, where: str) -> None:
    """Raise unless ``value`` is made of what ``torch.load(weights_only=True)`` reads back."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str | int):
                raise InputError(
                    f"checkpoint keys must be str or int, got {type(k).__name__} at {where}"
                )
            _check_plain(v, f"{where}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
    elif not isinstance(value, _PLAIN):
        raise InputError(
            f"checkpoint values must be str, int, float, bool, None, tensors, lists or dicts; "
            f"got {type(value).__name__} at {where}"
        )


def save_checkpoint(
    path: str | Path, learner: Learner, extra: dict[str, Any] | None = None
) -> None:
    """Write ``learner``'s state and ``extra`` to ``path`` atomically.

    Raises:
        InputError: ``extra`` holds a value ``weights_only`` loading cannot read back.
        CheckpointError: the file cannot be written (the message names the path and the cause).
    """
    path = Path(path)
    extra = dict(extra or {})
    _check_plain(extra, "extra")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "learner": learner.state_dict(),
        "extra": extra,
    }
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        raise CheckpointError(f"cannot write checkpoint {path}: {exc}") from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def load_checkpoint(path: str | Path, learner: Learner | None = None) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`, and restore ``learner`` if given.

    Returns:
        ``{"format", "version", "learner": state dict, "extra": dict}``.

    Raises:
        CheckpointError: the file is missing, truncated, not a wvn learner checkpoint, or was
            written for another ``feature_dim``/``hidden`` than ``learner``'s (the message names
            the path and the cause).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (
        pickle.UnpicklingError,
        zipfile.BadZipFile,
        EOFError,
        RuntimeError,
        ValueError,
        OSError,
    ) as exc:
        raise CheckpointError(
            f"cannot read checkpoint {path} (truncated or not a torch file): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path} is not a wvn learner checkpoint: expected format {CHECKPOINT_FORMAT!r}, "
            f"got {found!r}"
        )
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')!r}, "
            f"expected {CHECKPOINT_VERSION}"
        )
    if learner is not None:
        try:
            learner.load_state_dict(payload.get("learner", {}))
        except CheckpointError as exc:
            raise CheckpointError(f"cannot restore {path}: {exc}") from exc
    return payload
