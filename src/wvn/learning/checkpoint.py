"""Learner checkpoints that cannot lie: hashed, checked finite, written atomically.

A checkpoint holds the learner's :meth:`~wvn.learning.learner.Learner.state_dict` (weights,
optimiser state, threshold, confidence statistics, ``feature_dim``, ``hidden``, step count, loss
history, sampling state) and a caller's ``extra`` mapping of plain values.

File layout (format version 2, docs/RELIABILITY.md)::

    b"\\x89WVN-CKPT\\r\\n\\x1a\\n"                 magic (10 bytes; catches text-mode mangling)
    {"format": "wvn.learner", "version": 2,   one JSON line, ASCII, ending in b"\\n"
     "payload_bytes": N, "payload_sha256": H}
    payload                                    N bytes: ``torch.save`` of the payload dict

On load the size and SHA-256 of the payload are checked before it is parsed, the payload is read
with ``torch.load(weights_only=True)`` (no code from the file ever runs), and every float in it,
tensors included, must be finite. Version 1 files (a bare ``torch.save`` zip, no hash) still load:
their zip CRC-32 of every member is verified first, which catches damaged bytes.

The file is written to a temporary file in the same folder, flushed to disk, and renamed over
the target, so a crash leaves either the old file or the new one, never half of one.

Example:
    >>> save_checkpoint(path, learner, {"mission": "park"})      # doctest: +SKIP
    >>> load_checkpoint(path, learner)["extra"]                   # doctest: +SKIP
    {'mission': 'park'}
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
import re
import tempfile
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from wvn.errors import CheckpointError, InputError
from wvn.learning.learner import Learner

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_MAGIC",
    "CHECKPOINT_VERSION",
    "check_finite",
    "decode_checkpoint",
    "encode_checkpoint",
    "learner_payload",
    "load_checkpoint",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "wvn.learner"
"""Value of the ``format`` key that marks a wvn learner checkpoint."""
CHECKPOINT_VERSION = 2
"""Layout version written by :func:`save_checkpoint` (1: bare torch zip without a hash)."""
CHECKPOINT_MAGIC = b"\x89WVN-CKPT\r\n\x1a\n"
"""First bytes of a version-2 checkpoint file."""

_LEGACY_VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"
_MAX_HEADER = 4096
"""Longest header line read, bytes."""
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


def check_finite(value: Any, where: str = "checkpoint") -> str | None:
    """The dotted name of the first non-finite float or floating tensor in ``value``, with what
    is wrong; ``None`` when every one is finite."""
    if isinstance(value, torch.Tensor):
        if value.is_floating_point() or value.is_complex():
            bad = ~torch.isfinite(value)
            if bool(bad.any()):
                n_nan = int(torch.isnan(value).sum())
                n_inf = int(bad.sum()) - n_nan
                return f"{where} ({n_nan} NaN, {n_inf} infinite of {value.numel()})"
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else f"{where} (= {value})"
    items: Any = ()
    if isinstance(value, dict):
        items = ((f"{where}.{k}", v) for k, v in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(value))
    for name, v in items:
        found = check_finite(v, name)
        if found is not None:
            return found
    return None


def encode_checkpoint(payload: dict[str, Any]) -> bytes:
    """The bytes of a version-2 checkpoint file holding ``payload`` (magic, header, payload)."""
    buf = io.BytesIO()
    torch.save(payload, buf)
    body = buf.getvalue()
    header = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "payload_bytes": len(body),
        "payload_sha256": hashlib.sha256(body).hexdigest(),
    }
    return CHECKPOINT_MAGIC + json.dumps(header).encode("ascii") + b"\n" + body


def learner_payload(
    learner: Learner, extra: dict[str, Any] | None = None, where: str | Path = "checkpoint"
) -> dict[str, Any]:
    """The checkpoint payload of ``learner``'s state and ``extra`` (checked plain and finite).

    Raises:
        InputError: ``extra`` holds a value ``weights_only`` loading cannot read back.
        CheckpointError: the learner's state holds NaN or infinite values.
    """
    extra = dict(extra or {})
    _check_plain(extra, "extra")
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "learner": learner.state_dict(),
        "extra": extra,
    }
    bad = check_finite(payload["learner"], "learner")
    if bad is not None:
        raise CheckpointError(f"not writing checkpoint {where}: non-finite values in {bad}")
    return payload


def save_checkpoint(
    path: str | Path, learner: Learner, extra: dict[str, Any] | None = None
) -> None:
    """Write ``learner``'s state and ``extra`` to ``path`` atomically.

    Raises:
        InputError: ``extra`` holds a value ``weights_only`` loading cannot read back.
        CheckpointError: the learner's state holds NaN or infinite values (it is not written),
            or the file cannot be written (the message names the path and the cause).
    """
    path = Path(path)
    payload = learner_payload(learner, extra, path)
    try:
        data = encode_checkpoint(payload)
        _write_atomically(path, data)
    except OSError as exc:
        raise CheckpointError(f"cannot write checkpoint {path}: {exc}") from exc


def _write_atomically(path: Path, data: bytes) -> None:
    """Temporary file in ``path``'s folder, fsync, ``os.replace``, fsync of the folder."""
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def _describe_start(data: bytes) -> str:
    """What the first bytes of a non-checkpoint look like, for the error message."""
    head = data[:64]
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return f"it starts with bytes {head[:16]!r}"
    if text.isprintable() or all(c.isprintable() or c in "\r\n\t" for c in text):
        return f"it looks like text: {text.splitlines()[0][:40]!r}"
    return f"it starts with bytes {head[:16]!r}"


def _read_header(path: Path, data: bytes) -> tuple[dict[str, Any], bytes]:
    """The parsed header and the payload bytes of a version-2 file (size and hash checked)."""
    rest = data[len(CHECKPOINT_MAGIC) :]
    end = rest.find(b"\n", 0, _MAX_HEADER)
    if end < 0:
        raise CheckpointError(f"cannot read checkpoint {path} (truncated or damaged header)")
    try:
        header = json.loads(rest[:end].decode("ascii"))
        size, digest = int(header["payload_bytes"]), str(header["payload_sha256"])
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"cannot read checkpoint {path} (damaged header: {exc})") from exc
    if header.get("format") != CHECKPOINT_FORMAT or header.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {header.get('format')!r} version "
            f"{header.get('version')!r}; this wvn reads {CHECKPOINT_FORMAT!r} versions "
            f"{_LEGACY_VERSION} and {CHECKPOINT_VERSION}"
        )
    body = rest[end + 1 :]
    if len(body) < size:
        raise CheckpointError(
            f"cannot read checkpoint {path} (truncated: the header promises {size} payload "
            f"bytes, the file holds {len(body)})"
        )
    if len(body) > size:
        raise CheckpointError(
            f"checkpoint {path} is damaged: {len(body) - size} bytes follow the {size}-byte payload"
        )
    actual = hashlib.sha256(body).hexdigest()
    if actual != digest:
        raise CheckpointError(
            f"checkpoint {path} is damaged: content hash mismatch (sha256 {actual[:16]}..., "
            f"the header says {digest[:16]}...)"
        )
    return header, body


def _check_legacy_zip(path: Path, data: bytes) -> None:
    """Verify the CRC-32 of every member of a version-1 (bare zip) checkpoint."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            bad = zf.testzip()
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise CheckpointError(
            f"cannot read checkpoint {path} (truncated or not a torch file): {exc}"
        ) from exc
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is damaged: CRC mismatch in member {bad}")


def _unpickle(path: Path, body: bytes) -> Any:
    """``torch.load(weights_only=True)`` of ``body``; torch's warnings and advice stay inside."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(io.BytesIO(body), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL ([\w.]+)", str(exc))
        what = f" (it references {found.group(1)})" if found else ""
        raise CheckpointError(
            f"refused checkpoint {path}: it holds Python objects other than tensors and plain "
            f"values{what}; nothing in it was run"
        ) from None
    except (zipfile.BadZipFile, EOFError, RuntimeError, ValueError, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(
            f"cannot read checkpoint {path} (truncated or not a torch file): "
            f"{type(exc).__name__}: {first}"
        ) from None


def _read_payload(path: Path) -> dict[str, Any]:
    """The checked payload dict of the file at ``path``."""
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    return decode_checkpoint(data, path)


def decode_checkpoint(data: bytes, path: str | Path = "<bytes>") -> dict[str, Any]:
    """The checked payload of checkpoint bytes (those :func:`encode_checkpoint` writes, or a
    version-1 zip), with every check of :func:`load_checkpoint`; ``path`` names them in errors.

    Raises:
        CheckpointError: as :func:`load_checkpoint`.
    """
    path = Path(path)
    if not data:
        raise CheckpointError(f"cannot read checkpoint {path} (truncated: the file is empty)")
    if data.startswith(CHECKPOINT_MAGIC):
        _, body = _read_header(path, data)
        version = CHECKPOINT_VERSION
    elif data.startswith(_ZIP_MAGIC):
        _check_legacy_zip(path, data)
        body, version = data, _LEGACY_VERSION
    elif CHECKPOINT_MAGIC.startswith(data):
        raise CheckpointError(f"cannot read checkpoint {path} (truncated inside the magic bytes)")
    else:
        raise CheckpointError(
            f"{path} is not a wvn learner checkpoint: {_describe_start(data)}; expected a file "
            f"written by wvn's save_checkpoint / WVNPipeline.save"
        )
    payload = _unpickle(path, body)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(
            f"{path} is not a wvn learner checkpoint: expected format {CHECKPOINT_FORMAT!r}, "
            f"got {found!r}"
        )
    if payload.get("version") != version:
        raise CheckpointError(
            f"{path} has checkpoint version {payload.get('version')!r} inside a version-{version} "
            f"file; this wvn reads versions {_LEGACY_VERSION} and {CHECKPOINT_VERSION}"
        )
    if not isinstance(payload.get("learner"), dict):
        raise CheckpointError(f"checkpoint {path} holds no learner state")
    bad = check_finite(payload, "checkpoint")
    if bad is not None:
        raise CheckpointError(f"refused checkpoint {path}: non-finite values in {bad}")
    return payload


def load_checkpoint(path: str | Path, learner: Learner | None = None) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`, and restore ``learner`` if given.

    Returns:
        ``{"format", "version", "learner": state dict, "extra": dict}``.

    Raises:
        CheckpointError: the file is missing, empty, truncated, damaged (hash or CRC mismatch),
            not a wvn learner checkpoint, holds Python objects other than tensors and plain
            values (a foreign or hostile pickle: refused, never run), holds NaN or infinite
            values, or was written for another ``feature_dim``/``hidden`` than ``learner``'s. The
            message names the path and the cause; ``learner`` is unchanged then.
    """
    path = Path(path)
    payload = _read_payload(path)
    if learner is not None:
        try:
            learner.load_state_dict(payload["learner"])
        except CheckpointError as exc:
            raise CheckpointError(f"cannot restore {path}: {exc}") from exc
    return payload
