"""Backbone runtimes (``backbone.runtime``): ONNX Runtime and OpenVINO against torch, the graph
cache (rebuilt on a change of weights or input size or when corrupt, reused otherwise), the
errors and the torch fallback, ``auto``."""

from __future__ import annotations

import copy
import importlib.util
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import skimage.data
import torch

from wvn.config import BackboneConfig
from wvn.errors import ConfigError
from wvn.features.backbones import Backbone, build_backbone
from wvn.features.backbones.efficientnet_lite import EfficientNetLiteBackbone, resample_to
from wvn.features.backbones.export import cache_key, weights_hash
from wvn.features.backbones.runtime import (
    RuntimeBackbone,
    RuntimeUnavailableError,
    attach_runtime,
    load_runtime,
    probe_frame,
)
from wvn.features.extractor import FeatureExtractor, resize_image

CPU_RUNTIMES = [
    pytest.param(
        rt,
        marks=pytest.mark.skipif(importlib.util.find_spec(rt) is None, reason=f"{rt} absent"),
    )
    for rt in ("onnxruntime", "openvino")
]
TOL = 1e-4
SIZE = (64, 96)


def _cfg(tmp_path: Path, **kw: Any) -> BackboneConfig:
    base: dict[str, Any] = {
        "name": "efficientnet_lite0",
        "layers": (5,),
        "input_size": SIZE,
        "runtime_cache_dir": str(tmp_path / "cache"),
    }
    return BackboneConfig(**{**base, **kw})


def _frames(size: tuple[int, int], shared: Path | None) -> list[torch.Tensor]:
    """Real frames at ``size``: RUGD images where the shared data is present, else scikit-image
    photos."""
    if shared is not None and (shared / "rugd" / "images").is_dir():
        import cv2

        files = sorted((shared / "rugd" / "images").glob("*.png"))[:3]
        images = [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]
    else:
        images = [skimage.data.astronaut(), skimage.data.chelsea(), skimage.data.coffee()]
    return [
        torch.from_numpy(resize_image(np.ascontiguousarray(im), size)).permute(2, 0, 1)[None]
        / 255.0
        for im in images
    ]


SHARED_DATA = Path(
    os.environ.get("WVN_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data")
)


@pytest.fixture(scope="module")
def frames_source() -> Path | None:
    """The shared data directory (RUGD frames) where present, else ``None`` (photos)."""
    return SHARED_DATA if SHARED_DATA.is_dir() else None


def _max_diff(a: Backbone, b: Backbone, frames: list[torch.Tensor]) -> float:
    return max(float((a(x) - b(x)).abs().max()) for x in frames)


def _fp64_features(backbone: EfficientNetLiteBackbone, x: torch.Tensor) -> torch.Tensor:
    """The backbone's features computed in float64: the exact values both float32 runs round."""
    net = copy.deepcopy(backbone).double()
    mean = torch.tensor(net.mean, dtype=torch.float64).view(1, 3, 1, 1)
    std = torch.tensor(net.std, dtype=torch.float64).view(1, 3, 1, 1)
    with torch.no_grad():
        feats = net.net.stages((x.double() - mean) / std, net.layers)
    size = net.output_size(*x.shape[-2:])
    return torch.cat([resample_to(feats[s], size) for s in net.layers], dim=1)


@pytest.mark.parametrize("runtime", CPU_RUNTIMES)
@pytest.mark.parametrize(
    ("name", "layers", "padding"),
    [
        ("efficientnet_lite0", (5,), "replicate"),
        ("efficientnet_lite1", (3, 5), "zeros"),
        ("efficientnet_lite2", (5, 6), "replicate"),
        ("efficientnet_lite0", (2, 4), "reflect"),
    ],
)
def test_runtime_features_equal_torch_on_real_frames(
    tmp_path: Path,
    frames_source: Path | None,
    runtime: str,
    name: str,
    layers: tuple[int, ...],
    padding: str,
) -> None:
    """Within 1e-4 (abs) of torch's features; where not (float32 rounding differs by up to
    ~1.3e-4 on features of magnitude ~20), no farther from the exact float64 features than
    torch's float32 ones are plus 1e-4, and within 2e-4 of torch."""
    cfg = _cfg(tmp_path, name=name, layers=layers, padding=padding)
    reference = build_backbone(cfg)
    assert isinstance(reference, EfficientNetLiteBackbone)
    net = build_backbone(BackboneConfig(**{**cfg.__dict__, "runtime": runtime}))
    assert isinstance(net, RuntimeBackbone) and net.runtime == runtime
    assert net.feature_dim == reference.feature_dim
    for x in _frames(SIZE, frames_source):
        out, ref = net(x), reference(x)
        assert out.shape == ref.shape == (1, net.feature_dim, *reference.output_size(*SIZE))
        diff = float((out - ref).abs().max())
        if diff <= TOL:
            continue
        exact = _fp64_features(reference, x)
        torch_err = float((ref.double() - exact).abs().max())
        runtime_err = float((out.double() - exact).abs().max())
        assert runtime_err <= torch_err + TOL, (diff, runtime_err, torch_err)
        # float32 rounding is relative: 2e-4 at the RUGD frames' feature magnitude (~20), scaled
        # for frames whose features reach further (the scikit-image photos used without ../shared)
        scale = max(1.0, float(ref.abs().max()) / 20.0)
        assert diff <= 2 * TOL * scale, (diff, float(ref.abs().max()))


@pytest.mark.parametrize("runtime", CPU_RUNTIMES)
def test_other_input_shapes_run_in_torch(tmp_path: Path, runtime: str) -> None:
    cfg = _cfg(tmp_path, runtime=runtime)
    net = build_backbone(cfg)
    x = torch.rand(1, 3, 32, 48)
    torch.testing.assert_close(net(x), net.torch_backbone(x), rtol=0, atol=0)


def test_classical_backbone_runs_in_onnxruntime(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    cfg = _cfg(tmp_path, name="classical", runtime="onnxruntime")
    net = build_backbone(cfg)
    assert net.runtime == "onnxruntime"
    frames = _frames(SIZE, None)
    reference = build_backbone(BackboneConfig(**{**cfg.__dict__, "runtime": "torch"}))
    assert _max_diff(net, reference, frames) <= TOL


@pytest.mark.parametrize("runtime", ["onnxruntime", "openvino"])
def test_a_runtime_that_fails_the_start_check_is_refused_and_torch_runs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, runtime: str
) -> None:
    """Float32 rounding puts every runtime's Lite0 features 1e-7..1e-4 from torch's: under a
    tolerance of 1e-9 the start check refuses the runtime (torch runs, the error is logged); under
    the default one the same cached graph is accepted. (The check once caught OpenVINO computing
    the exported classical graph 0.5 off on another CPU; on some CPUs it matches.)"""
    pytest.importorskip(runtime)
    with caplog.at_level(logging.ERROR):
        net = build_backbone(_cfg(tmp_path, runtime=runtime, runtime_tolerance=1e-9))
    assert net.runtime == "torch"
    assert "differ from torch's" in caplog.text and "running torch" in caplog.text
    assert build_backbone(_cfg(tmp_path, runtime=runtime)).runtime == runtime


def test_vit_shape_exports(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    cfg = _cfg(tmp_path, name="dino_vits16", weights="(random)", input_size=(32, 48))
    torch.manual_seed(0)
    reference = build_backbone(cfg, random_init=True)
    net = load_runtime(reference, BackboneConfig(**{**cfg.__dict__}), "onnxruntime")
    x = probe_frame(32, 48)
    assert net(x).shape == (1, 384, 2, 3)
    assert float((net(x) - reference(x)).abs().max()) <= TOL


# ------------------------------------------------------------------------------- the cache


def _graph_files(tmp_path: Path) -> list[Path]:
    return sorted((tmp_path / "cache").glob("*.onnx"))


def test_cache_is_reused_and_rebuilt_when_the_input_size_or_weights_change(
    tmp_path: Path,
) -> None:
    pytest.importorskip("onnxruntime")
    cfg = _cfg(tmp_path, runtime="onnxruntime")
    first = build_backbone(cfg)
    assert isinstance(first, RuntimeBackbone) and first.graph.built
    (path,) = _graph_files(tmp_path)
    mtime = path.stat().st_mtime_ns

    again = build_backbone(cfg)
    assert isinstance(again, RuntimeBackbone) and not again.graph.built
    assert again.graph.path == path and path.stat().st_mtime_ns == mtime
    # the start check passed once and was recorded: this start skipped it
    assert again.graph.checked_diff is not None and again.graph.checked_diff <= TOL

    resized = build_backbone(_cfg(tmp_path, runtime="onnxruntime", input_size=(32, 64)))
    assert isinstance(resized, RuntimeBackbone) and resized.graph.built
    assert resized(probe_frame(32, 64)).shape[-2:] == (2, 4)

    torch_net = build_backbone(_cfg(tmp_path))
    with torch.no_grad():
        next(torch_net.parameters()).mul_(1.01)  # other weights
    changed = attach_runtime(torch_net, cfg)
    assert isinstance(changed, RuntimeBackbone) and changed.graph.built
    assert changed.graph.key["weights_sha256"] != first.graph.key["weights_sha256"]
    assert len(_graph_files(tmp_path)) == 3
    assert path.stat().st_mtime_ns == mtime  # the first entry is untouched


@pytest.mark.parametrize("damage", ["truncate", "flip", "meta"])
def test_corrupt_cache_file_is_rebuilt_not_trusted(tmp_path: Path, damage: str) -> None:
    pytest.importorskip("onnxruntime")
    cfg = _cfg(tmp_path, runtime="onnxruntime")
    first = build_backbone(cfg)
    assert isinstance(first, RuntimeBackbone)
    path = first.graph.path
    good = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "flip":  # same length, one weight byte changed: only the hash sees it
        data = bytearray(good)
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
    else:
        path.with_suffix(".json").write_text("{not json")
    net = build_backbone(cfg)
    assert isinstance(net, RuntimeBackbone) and net.graph.built
    assert path.read_bytes() == good  # the export is deterministic
    assert json.loads(path.with_suffix(".json").read_text())["key"] == net.graph.key
    x = probe_frame(*SIZE)
    assert float((net(x) - net.torch_backbone(x)).abs().max()) <= TOL


def test_cache_writes_leave_no_temporary_files(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    build_backbone(_cfg(tmp_path, runtime="onnxruntime"))
    names = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(names) == 2 and all(not n.startswith(".") for n in names)


def test_cache_key_names_what_the_graph_depends_on(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path)
    net = build_backbone(cfg)
    key = cache_key(cfg, net, "onnxruntime", "1.0")
    assert key["weights_sha256"] == weights_hash(net)
    assert {"backbone", "input_size", "padding", "layers", "runtime", "runtime_version"} <= set(key)
    other = cache_key(_cfg(tmp_path, padding="zeros"), net, "onnxruntime", "1.0")
    assert other != key


def test_default_cache_dir_is_under_the_user_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from wvn.features.backbones.export import cache_dir

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir(BackboneConfig()) == tmp_path / "xdg" / "wvn"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_dir(BackboneConfig()) == Path.home() / ".cache" / "wvn"


# ---------------------------------------------------------------- errors and fallbacks


def _hide(monkeypatch: pytest.MonkeyPatch, package: str) -> None:
    """Make ``import package`` fail, as where it is not installed."""
    import sys

    monkeypatch.setitem(sys.modules, package, None)  # type: ignore[arg-type]


def test_runtime_absent_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _hide(monkeypatch, "openvino")
    with pytest.raises(RuntimeUnavailableError, match=r"'openvino'.*pip install 'wvn\[runtime\]'"):
        build_backbone(_cfg(tmp_path, runtime="openvino"))


def test_auto_skips_an_absent_runtime_with_a_warning(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    _hide(monkeypatch, "openvino")
    _hide(monkeypatch, "onnxruntime")
    with caplog.at_level(logging.WARNING):
        net = build_backbone(_cfg(tmp_path, runtime="auto"))
    assert net.runtime == "torch"
    assert "openvino is not installed" in caplog.text and "wvn[runtime]" in caplog.text


def test_tensorrt_needs_a_gpu(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"tensorrt.*GPU"):
        build_backbone(_cfg(tmp_path, runtime="tensorrt"))


def test_export_failure_is_logged_and_torch_runs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("onnxruntime")

    class Unexportable(Backbone):
        feature_dim, stride = 3, 1

        def extract(self, images: torch.Tensor) -> torch.Tensor:
            if float(images.sum()) > 0:  # data-dependent control flow: torch.export refuses
                return images
            return -images

    net = Unexportable()
    with caplog.at_level(logging.ERROR):
        out = attach_runtime(net, _cfg(tmp_path, runtime="onnxruntime"))
    assert out is net
    assert "exporting or loading" in caplog.text and "running torch" in caplog.text


def test_tolerance_below_the_runtime_error_falls_back_to_torch(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    pytest.importorskip("onnxruntime")
    with caplog.at_level(logging.ERROR):
        net = build_backbone(_cfg(tmp_path, runtime="onnxruntime", runtime_tolerance=1e-12))
    assert net.runtime == "torch" and "runtime_tolerance" in caplog.text


def test_config_rejects_bad_runtime_values(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="runtime_tolerance"):
        BackboneConfig(runtime_tolerance=0.0)
    with pytest.raises(ConfigError, match="openvino_threads"):
        BackboneConfig(openvino_threads=0)


# ---------------------------------------------------------------------------------- auto


def test_auto_picks_a_runtime_that_passes_the_check(tmp_path: Path) -> None:
    if not any(importlib.util.find_spec(rt) for rt in ("onnxruntime", "openvino")):
        pytest.skip("no runtime installed")
    cfg = _cfg(tmp_path, runtime="auto")
    net = build_backbone(cfg)
    assert net.runtime in ("torch", "onnxruntime", "openvino")
    reference = build_backbone(_cfg(tmp_path))
    x = probe_frame(*SIZE)
    assert float((net(x) - reference(x)).abs().max()) <= cfg.runtime_tolerance


def test_pipeline_extractor_uses_the_runtime(tmp_path: Path) -> None:
    pytest.importorskip("onnxruntime")
    from wvn.config import SegmentationConfig

    ex = FeatureExtractor(_cfg(tmp_path, runtime="onnxruntime"), SegmentationConfig(n_segments=10))
    assert ex.backbone.runtime == "onnxruntime"
    image = np.ascontiguousarray(skimage.data.astronaut()[::4, ::4])
    out = ex(image)
    assert out.features.shape == (out.n_segments, ex.feature_dim)
    assert os.listdir(tmp_path / "cache")
