"""ONNX export of a backbone and its on-disk cache (``backbone.runtime``, docs/BENCHMARK.md).

A backbone's :meth:`~wvn.features.backbones.base.Backbone.extract` (normalisation included) is
exported with ``torch.onnx.export(dynamo=True)`` (the ``torch.export`` exporter, opset
:data:`OPSET`) for one fixed input shape ``(1, 3, H, W)``. The graph is cached under a key of
the backbone name, a SHA-256 of its weights, the input size, padding, layers, stride, the
runtime and its version, and the torch version (:func:`cache_key`): ``NAME-DIGEST.onnx`` beside
``NAME-DIGEST.json``, whose ``key`` must equal the wanted key and whose ``sha256`` must match the
graph file's bytes. A file that fails either check (truncated, overwritten, another key) is
rebuilt, never trusted. Both files are written atomically (a temporary file in the same directory,
then ``os.replace``), the JSON last, so a crash mid-write leaves no valid-looking entry. The
files are data (an ONNX protobuf and JSON): loading them runs no code from them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import platform
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from wvn.config import BackboneConfig
from wvn.features.backbones.base import Backbone

__all__ = [
    "EXPORT_FORMAT",
    "OPSET",
    "CachedGraph",
    "ExportError",
    "cache_dir",
    "cache_key",
    "cached_graph",
    "export_onnx",
    "record_check",
    "weights_hash",
]

log = logging.getLogger(__name__)

OPSET = 18
"""ONNX opset of the exported graphs (the dynamo exporter's ``Pad`` does not convert to 17)."""
EXPORT_FORMAT = 1
"""Version of this module's export recipe; part of the cache key."""


class ExportError(RuntimeError):
    """The backbone could not be exported to ONNX (the message names the backbone and shape)."""


def weights_hash(module: nn.Module) -> str:
    """SHA-256 (hex) of ``module``'s state dict: names, dtypes, shapes and values, in key order."""
    h = hashlib.sha256()
    for name, value in sorted(module.state_dict().items()):
        h.update(name.encode())
        h.update(f"{value.dtype}{tuple(value.shape)}".encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def cache_dir(cfg: BackboneConfig) -> Path:
    """``cfg.runtime_cache_dir``, else ``$XDG_CACHE_HOME/wvn`` or ``~/.cache/wvn``."""
    if cfg.runtime_cache_dir is not None:
        return Path(cfg.runtime_cache_dir).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wvn"


def cache_key(
    cfg: BackboneConfig, backbone: Backbone, runtime: str, version: str
) -> dict[str, Any]:
    """What the exported graph depends on: backbone, weights, shape, runtime and exporter."""
    return {
        "format": EXPORT_FORMAT,
        "backbone": cfg.name,
        "weights_sha256": weights_hash(backbone),
        "input_size": list(cfg.input_size),
        "padding": cfg.padding,
        "layers": list(cfg.layers),
        "feature_stride": cfg.feature_stride,
        "add_classical": cfg.add_classical,
        "runtime": runtime,
        "runtime_version": version,
        "torch": torch.__version__,
        "opset": OPSET,
    }


class _Extract(nn.Module):
    """``backbone.extract`` as a module's forward (the exported function, without input checks)."""

    def __init__(self, backbone: Backbone) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, images: Tensor) -> Tensor:
        return self.backbone.extract(images).float()


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporter's warnings and info logs (a failure still raises)."""
    loggers = [
        logging.getLogger(n) for n in ("torch.onnx", "torch.export", "onnxscript", "onnx_ir")
    ]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def export_onnx(backbone: Backbone, input_size: tuple[int, int]) -> bytes:
    """The ONNX graph (bytes) of ``backbone.extract`` for input ``(1, 3, *input_size)``.

    Raises:
        ExportError: the exporter (or its ``onnxscript`` dependency) failed.
    """
    example = torch.rand(1, 3, *input_size, generator=torch.Generator().manual_seed(0))
    with tempfile.TemporaryDirectory(prefix="wvn-export-") as tmp:
        path = Path(tmp) / "backbone.onnx"
        try:
            with _quiet_exporter(), torch.no_grad():
                torch.onnx.export(
                    _Extract(backbone).eval(),
                    (example,),
                    str(path),
                    dynamo=True,
                    opset_version=OPSET,
                    input_names=["images"],
                    output_names=["features"],
                    external_data=False,
                    verbose=False,
                )
        except Exception as exc:  # the exporter raises many types
            raise ExportError(
                f"torch.onnx.export of {type(backbone).__name__} at input {input_size} failed: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        return path.read_bytes()


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


@dataclass(frozen=True)
class CachedGraph:
    """An exported graph on disk: its file, bytes, key, and whether this call exported it."""

    path: Path
    model: bytes
    key: dict[str, Any]
    built: bool
    checked_diff: float | None = None
    """The start check's max abs difference from torch recorded on this CPU, if any."""


def _paths(cfg: BackboneConfig, key: dict[str, Any]) -> tuple[Path, Path]:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:24]
    stem = f"{cfg.name}-{key['runtime']}-{digest}"
    root = cache_dir(cfg)
    return root / f"{stem}.onnx", root / f"{stem}.json"


def _cpu() -> str:
    """This machine's CPU model and architecture (a recorded start check holds only there)."""
    model = platform.processor()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model} {platform.machine()} {os.cpu_count()}"


def _recorded_check(record: dict[str, Any]) -> float | None:
    check = record.get("check")
    if not isinstance(check, dict) or check.get("cpu") != _cpu():
        return None
    diff = check.get("max_abs_diff")
    return float(diff) if isinstance(diff, int | float) else None


def record_check(graph: CachedGraph, diff: float) -> None:
    """Record a passed start check beside the graph, so later starts on this CPU skip it."""
    meta = graph.path.with_suffix(".json")
    record = {
        "key": graph.key,
        "sha256": hashlib.sha256(graph.model).hexdigest(),
        "check": {"cpu": _cpu(), "max_abs_diff": diff},
    }
    _atomic_write(meta, json.dumps(record, indent=1).encode())


def _read_valid(
    graph: Path, meta: Path, key: dict[str, Any]
) -> tuple[bytes, dict[str, Any]] | None:
    """The graph's bytes and record if both files exist, the key matches and the hash checks."""
    if not graph.is_file() or not meta.is_file():
        return None
    try:
        record = json.loads(meta.read_text())
        data = graph.read_bytes()
    except (OSError, ValueError) as exc:
        log.warning("backbone graph cache %s is unreadable (%s); rebuilding it", meta, exc)
        return None
    if not isinstance(record, dict) or record.get("key") != key:
        log.warning("backbone graph cache %s was written for another key; rebuilding it", meta)
        return None
    if record.get("sha256") != hashlib.sha256(data).hexdigest():
        log.warning("backbone graph %s does not match its recorded SHA-256; rebuilding it", graph)
        return None
    return data, record


def cached_graph(
    backbone: Backbone, cfg: BackboneConfig, runtime: str, version: str, rebuild: bool = False
) -> CachedGraph:
    """The cached graph of ``backbone`` for ``runtime``, exported and written when absent, stale
    or corrupt (or when ``rebuild``).

    Raises:
        ExportError: the export failed.
        OSError: the cache directory cannot be written.
    """
    key = cache_key(cfg, backbone, runtime, version)
    graph, meta = _paths(cfg, key)
    found = None if rebuild else _read_valid(graph, meta, key)
    if found is not None:
        return CachedGraph(
            graph, found[0], key, built=False, checked_diff=_recorded_check(found[1])
        )
    log.info(
        "exporting backbone %s to ONNX for %s (first use; cached in %s)",
        cfg.name,
        runtime,
        graph.parent,
    )
    data = export_onnx(backbone, cfg.input_size)
    graph.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(graph, data)
    record = {"key": key, "sha256": hashlib.sha256(data).hexdigest()}
    _atomic_write(meta, json.dumps(record, indent=1).encode())
    return CachedGraph(graph, data, key, built=True)
