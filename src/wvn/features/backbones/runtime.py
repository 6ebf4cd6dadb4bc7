"""Backbone inference runtimes (``backbone.runtime``): torch, ONNX Runtime, OpenVINO, TensorRT.

The exported graph (:mod:`wvn.features.backbones.export`) of the loaded backbone runs in:

- ``onnxruntime``: ONNX Runtime's CPU provider (its CUDA provider when ``backbone.device`` is a
  GPU: untested, no GPU was available), ``backbone.onnxruntime_threads`` intra-op threads;
- ``openvino``: OpenVINO on the CPU with the inference precision set to f32 (its default on a
  CPU with bf16/fp16 support gave features 0.8 off), ``backbone.openvino_threads`` threads,
  no core pinning (the learner shares the cores);
- ``tensorrt``: ONNX Runtime's TensorRT provider (``onnxruntime-gpu`` built with TensorRT) on a
  GPU. **Untested**: no GPU was available;
- ``auto``: of the installed CPU runtimes, those whose features match torch's on a probe frame,
  and torch itself, the fastest on that frame (median of :data:`AUTO_PROBE_CALLS` calls).

Every runtime's features are compared with torch's on a probe frame at start (once per cached
graph and CPU: a passed check is recorded beside the graph): beyond
``backbone.runtime_tolerance`` (max abs difference) the runtime is refused with a logged error
and torch runs. So do export and load failures. A runtime asked for by name whose package is
absent raises :class:`RuntimeUnavailableError` naming the ``runtime`` extra (``auto`` warns and
skips it). The graph has the fixed shape ``(1, 3, *backbone.input_size)``; other shapes run in
torch.
"""

from __future__ import annotations

import importlib
import logging
import statistics
import threading
import time
from collections.abc import Callable
from types import ModuleType
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from wvn.config import BackboneConfig
from wvn.errors import ConfigError
from wvn.features.backbones.base import Backbone
from wvn.features.backbones.export import CachedGraph, cached_graph, record_check

__all__ = [
    "AUTO_ORDER",
    "AUTO_PROBE_CALLS",
    "RUNTIME_EXTRA",
    "RuntimeBackbone",
    "RuntimeName",
    "RuntimeUnavailableError",
    "attach_runtime",
    "available",
    "load_runtime",
    "max_abs_diff",
    "probe_frame",
    "runtime_version",
]

log = logging.getLogger(__name__)

RuntimeName = Literal["onnxruntime", "openvino", "tensorrt"]
"""The runtimes that run an exported graph."""
RUNTIME_EXTRA = "runtime"
"""The optional dependency group (``pip install 'wvn[runtime]'``) with the runtimes."""
_PACKAGES: dict[str, str] = {
    "onnxruntime": "onnxruntime",
    "openvino": "openvino",
    "tensorrt": "onnxruntime",
}
AUTO_ORDER: tuple[RuntimeName, ...] = ("openvino", "onnxruntime")
"""CPU runtimes ``auto`` tries (fastest first on the 2-core benchmark machine)."""
AUTO_PROBE_CALLS = 3
"""Timed calls per candidate when ``auto`` picks the fastest."""

Engine = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""An exported graph ready to run: ``(1, 3, H, W)`` float32 -> ``(1, E, h, w)`` float32."""


class RuntimeUnavailableError(ConfigError):
    """``backbone.runtime`` names a runtime whose package (or GPU provider) is not installed."""


def _module(runtime: str) -> ModuleType:
    """Import the runtime's package or raise :class:`RuntimeUnavailableError`."""
    package = _PACKAGES[runtime]
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise RuntimeUnavailableError(
            f"backbone.runtime {runtime!r} needs the Python package {package!r}, which is not "
            f"installed: pip install 'wvn[{RUNTIME_EXTRA}]' (or set backbone.runtime to 'torch' "
            "or 'auto')"
        ) from exc


def available(runtime: str) -> bool:
    """Whether ``runtime``'s package imports here."""
    try:
        _module(runtime)
    except RuntimeUnavailableError:
        return False
    return True


def runtime_version(runtime: str) -> str:
    """The installed version of ``runtime``'s package (part of the cache key)."""
    return str(_module(runtime).__version__)


def _ort_providers(runtime: str, device: str) -> list[str]:
    """ONNX Runtime execution providers for ``runtime`` on ``device`` (GPU ones untested)."""
    ort = _module("onnxruntime")
    have = set(ort.get_available_providers())
    if runtime == "tensorrt":
        wanted = ["TensorrtExecutionProvider", "CUDAExecutionProvider"]
    elif device.startswith("cuda"):
        wanted = ["CUDAExecutionProvider"]
    else:
        return ["CPUExecutionProvider"]
    if wanted[0] not in have:
        raise RuntimeUnavailableError(
            f"backbone.runtime {runtime!r} on {device!r} needs ONNX Runtime's {wanted[0]} "
            f"(pip install onnxruntime-gpu, with TensorRT for 'tensorrt'); this onnxruntime "
            f"has {sorted(have)}"
        )
    return [p for p in wanted if p in have]


def _ort_engine(graph: CachedGraph, cfg: BackboneConfig, runtime: str) -> Engine:
    ort = _module("onnxruntime")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = cfg.onnxruntime_threads
    opts.inter_op_num_threads = 1
    # no busy-waiting threads: they would take the learner's core
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(graph.model, opts, providers=_ort_providers(runtime, cfg.device))
    name = session.get_inputs()[0].name

    def run(x: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.asarray(session.run(None, {name: x})[0], dtype=np.float32)

    return run


def _openvino_engine(graph: CachedGraph, cfg: BackboneConfig) -> Engine:
    ov = _module("openvino")
    core = ov.Core()
    config: dict[str, Any] = {
        "INFERENCE_PRECISION_HINT": "f32",  # the CPU default (bf16/fp16) is 0.8 off
        "INFERENCE_NUM_THREADS": cfg.openvino_threads,
        "NUM_STREAMS": 1,
        "PERFORMANCE_HINT": "LATENCY",
        "ENABLE_CPU_PINNING": False,
    }
    compiled = core.compile_model(core.read_model(str(graph.path)), "CPU", config)
    request = compiled.create_infer_request()
    lock = threading.Lock()  # an infer request serves one call at a time

    def run(x: NDArray[np.float32]) -> NDArray[np.float32]:
        with lock:
            request.infer({0: x})
            return np.array(request.get_output_tensor(0).data, dtype=np.float32)

    return run


def _engine(graph: CachedGraph, cfg: BackboneConfig, runtime: RuntimeName) -> Engine:
    if runtime == "openvino":
        return _openvino_engine(graph, cfg)
    return _ort_engine(graph, cfg, runtime)


class RuntimeBackbone(Backbone):
    """A backbone whose :meth:`extract` runs its exported graph in another runtime.

    Inputs of the exported shape run in the runtime; others in the wrapped torch backbone.
    """

    def __init__(
        self, torch_backbone: Backbone, engine: Engine, runtime: RuntimeName, graph: CachedGraph
    ) -> None:
        super().__init__()
        self.torch_backbone = torch_backbone
        self.engine = engine
        self.runtime = runtime
        self.graph = graph
        self.input_shape = (1, 3, *graph.key["input_size"])
        self.feature_dim = torch_backbone.feature_dim
        self.stride = torch_backbone.stride
        self.min_input_size = torch_backbone.min_input_size

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """The torch backbone's output size."""
        return self.torch_backbone.output_size(height, width)

    def extract(self, images: Tensor) -> Tensor:
        """Features from the runtime for the exported shape, else from torch."""
        if tuple(images.shape) != self.input_shape:
            return self.torch_backbone.extract(images)
        x = images.detach().float().cpu().contiguous().numpy()
        return torch.from_numpy(self.engine(x)).to(images.device)


def load_runtime(backbone: Backbone, cfg: BackboneConfig, runtime: RuntimeName) -> RuntimeBackbone:
    """``backbone`` in ``runtime``: the cached graph (exported on first use) loaded there. A
    cached graph the runtime cannot load is rebuilt once.

    Raises:
        RuntimeUnavailableError: the runtime's package or GPU provider is absent.
        ExportError: the export failed.
    """
    version = runtime_version(runtime)
    graph = cached_graph(backbone, cfg, runtime, version)
    try:
        engine = _engine(graph, cfg, runtime)
    except RuntimeUnavailableError:
        raise
    except Exception as exc:
        if graph.built:
            raise
        log.warning(
            "cached backbone graph %s does not load in %s (%s); rebuilding it",
            graph.path,
            runtime,
            exc,
        )
        graph = cached_graph(backbone, cfg, runtime, version, rebuild=True)
        engine = _engine(graph, cfg, runtime)
    return RuntimeBackbone(backbone, engine, runtime, graph)


def probe_frame(height: int, width: int) -> Tensor:
    """A deterministic ``(1, 3, H, W)`` test image in ``[0, 1]``: colour ramps, blobs, noise."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    u, v = xx / max(width - 1, 1), yy / max(height - 1, 1)
    rng = np.random.default_rng(0)
    img = np.stack([u, v, 0.5 + 0.5 * np.sin(6 * u + 4 * v)], axis=0)
    img = 0.8 * img + 0.2 * rng.random(img.shape, dtype=np.float32)
    return torch.from_numpy(np.round(img.clip(0, 1) * 255) / 255).float()[None]


def max_abs_diff(a: Backbone, b: Backbone, images: Tensor) -> float:
    """Largest absolute difference of the two backbones' features of ``images``."""
    return float((a(images) - b(images)).abs().max())


def _checked(backbone: Backbone, cfg: BackboneConfig, runtime: RuntimeName) -> Backbone | None:
    """``backbone`` in ``runtime`` if it loads and matches torch on the probe frame, else ``None``
    with the reason logged as an error."""
    try:
        candidate = load_runtime(backbone, cfg, runtime)
    except RuntimeUnavailableError:
        raise
    except Exception as exc:
        log.error(
            "backbone.runtime %s: exporting or loading %s failed (%s: %s); running torch",
            runtime,
            cfg.name,
            type(exc).__name__,
            exc,
        )
        return None
    diff = candidate.graph.checked_diff
    if diff is None or not diff <= cfg.runtime_tolerance:  # not yet checked on this CPU
        diff = max_abs_diff(backbone, candidate, probe_frame(*cfg.input_size).to(cfg.device))
        if diff <= cfg.runtime_tolerance:
            _record(candidate.graph, diff)
    if not diff <= cfg.runtime_tolerance:
        log.error(
            "backbone.runtime %s: features of %s differ from torch's by %.3g on the probe "
            "frame (backbone.runtime_tolerance %.3g); running torch",
            runtime,
            cfg.name,
            diff,
            cfg.runtime_tolerance,
        )
        return None
    log.info("backbone %s runs in %s (max abs diff from torch %.2g)", cfg.name, runtime, diff)
    return candidate


def _record(graph: CachedGraph, diff: float) -> None:
    """:func:`record_check`; a read-only cache only costs the check at the next start."""
    try:
        record_check(graph, diff)
    except OSError as exc:
        log.warning("cannot record the start check in %s: %s", graph.path.parent, exc)


def _median_s(backbone: Backbone, images: Tensor) -> float:
    backbone(images)  # warm-up
    samples = []
    for _ in range(AUTO_PROBE_CALLS):
        t0 = time.perf_counter()
        backbone(images)
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def _auto(backbone: Backbone, cfg: BackboneConfig) -> Backbone:
    """The fastest of torch and the installed CPU runtimes that match torch on the probe."""
    if cfg.device != "cpu":
        log.info("backbone.runtime auto chooses among CPU runtimes; %s runs torch", cfg.device)
        return backbone
    candidates: list[Backbone] = [backbone]
    for runtime in AUTO_ORDER:
        if not available(runtime):
            log.warning(
                "backbone.runtime auto: %s is not installed (pip install 'wvn[%s]')",
                runtime,
                RUNTIME_EXTRA,
            )
            continue
        checked = _checked(backbone, cfg, runtime)
        if checked is not None:
            candidates.append(checked)
    probe = probe_frame(*cfg.input_size).to(cfg.device)
    times = {c.runtime: _median_s(c, probe) for c in candidates}
    best = min(candidates, key=lambda c: times[c.runtime])
    log.info(
        "backbone.runtime auto chose %s (probe ms: %s)",
        best.runtime,
        ", ".join(f"{k} {v * 1e3:.1f}" for k, v in times.items()),
    )
    return best


def attach_runtime(backbone: Backbone, cfg: BackboneConfig) -> Backbone:
    """``backbone`` as ``cfg.runtime`` runs it: itself for ``torch``, else its exported graph in
    the runtime (torch, with a logged error, when export, loading or the check fails).

    Raises:
        RuntimeUnavailableError: a runtime named in ``cfg.runtime`` is not installed.
    """
    if cfg.runtime == "torch":
        return backbone
    if cfg.runtime == "auto":
        return _auto(backbone, cfg)
    runtime: RuntimeName = cfg.runtime
    if runtime == "tensorrt" and not cfg.device.startswith("cuda"):
        raise ConfigError(f"backbone.runtime 'tensorrt' needs a GPU device, got {cfg.device!r}")
    _module(runtime)
    checked = _checked(backbone, cfg, runtime)
    return backbone if checked is None else checked
