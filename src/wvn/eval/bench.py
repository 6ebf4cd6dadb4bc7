"""``wvn bench``: per-stage timings, throughput beside learning, memory over a long mission.

Measures, after warm-up and over many frames, each stage of the per-frame loop for the 224x224
``realtime`` preset (top level of the JSON) and the ``default`` configuration (under ``default``):
image decode + resize, backbone, segmentation, segment pooling, heads, painting the prediction
back to pixels, the supervision update with reprojection, one learning step; the whole inference
step alone and with the learner training in a thread of the same process; the memory of one
mission node and of a 7000-node mission graph (a 1.4 km mission at 0.2 m).

Timings are medians in milliseconds. Ratios (``overhead_ratio``) come from one run, since absolute
times on a shared CPU are noisy.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from wvn.config import PRESETS, WVNConfig, load_config_dict, merge_dicts
from wvn.features.extractor import resize_image
from wvn.features.pooling import segment_mean, segments_to_pixels
from wvn.features.segmentation import segment
from wvn.geometry import CameraInfo
from wvn.pipeline import WVNPipeline

__all__ = ["run_bench"]

CAMERA_SIZE = (480, 640)
"""Native camera size of the benchmark frames (height, width): a typical robot camera."""


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "cpu": cpu,
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def _frames(n: int, seed: int = 0) -> list[bytes]:
    """JPEG frames of natural images (scikit-image's bundled photos), jittered per frame."""
    from skimage import data

    sources = [data.astronaut(), data.chelsea(), data.coffee(), data.rocket()]
    rng = np.random.default_rng(seed)
    out = []
    h, w = CAMERA_SIZE
    for i in range(n):
        img = cv2.resize(sources[i % len(sources)], (w, h))
        shift = rng.integers(-20, 20, size=2)
        img = np.roll(img, tuple(shift), axis=(0, 1))
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]))
        assert ok
        out.append(buf.tobytes())
    return out


def _decode(jpeg: bytes) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(bgr[..., ::-1])


def _time(fn: Callable[[], Any], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _camera() -> CameraInfo:
    h, w = CAMERA_SIZE
    T = np.array(
        [[0.0, 0.0, 1.0, 0.4], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0, 0, 0, 1.0]]
    )
    return CameraInfo.from_fov(h, w, 90.0, T)


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _drive(
    pipe: WVNPipeline, jpegs: list[bytes], x0: float, cam: CameraInfo
) -> tuple[list[float], float]:
    """Feed frames as a robot moving d_mis per frame (a mission node and a reprojection every
    frame: the worst case). Returns per-frame step times (ms) and the final x."""
    d = pipe.cfg.graph.d_mis
    times = []
    x = x0
    for k, jpeg in enumerate(jpegs):
        for j in range(4):  # proprioception at 4x the camera rate, spaced past d_sup
            x += d / 4
            pipe.add_proprioception(x0 + k + j / 4, _pose(x), [0.5, 0, 0], [0.5, 0, 0])
        t0 = time.perf_counter()
        rgb = _decode(jpeg)
        pipe.add_image(x0 + k + 0.99, rgb, cam, _pose(x))
        times.append((time.perf_counter() - t0) * 1e3)
    return times, x


def _bench_config(cfg: WVNConfig, jpegs: list[bytes], frames: int) -> dict[str, Any]:
    pipe = WVNPipeline(cfg)
    cam = _camera()
    ex = pipe.extractor
    rgb = _decode(jpegs[0])
    small = resize_image(rgb, cfg.backbone.input_size)
    repeats = max(5, frames)
    # warm-up: also fills the mission graph so that learning and reprojection have data
    _, x = _drive(pipe, jpegs[:10], 0.0, cam)
    pipe.train(5)

    res: dict[str, Any] = {
        "input_size": list(cfg.backbone.input_size),
        "camera_size": list(CAMERA_SIZE),
    }
    res["decode_resize_ms"] = _time(
        lambda: resize_image(_decode(jpegs[1]), cfg.backbone.input_size), repeats
    )
    res["backbone_ms"] = _time(lambda: ex.dense(small), repeats)
    seg = segment(small, cfg.segmentation)
    res["segmentation_ms"] = _time(lambda: segment(small, cfg.segmentation), repeats)
    dense = ex.dense(small)
    seg_t = torch.from_numpy(seg.astype(np.int64))
    n = int(seg_t.max()) + 1
    res["pooling_ms"] = _time(lambda: segment_mean(dense, seg_t, n), repeats)
    feats = ex.normalize(segment_mean(dense, seg_t, n))
    res["heads_ms"] = _time(lambda: pipe.learner.predict(feats), repeats)
    vals = pipe.learner.predict(feats).traversability
    res["paint_ms"] = _time(
        lambda: cv2.resize(segments_to_pixels(vals, seg_t).numpy(), CAMERA_SIZE[::-1]), repeats
    )
    pose = _pose(x)
    res["supervision_reprojection_ms"] = _time(lambda: pipe._update_labels(pose), repeats)
    res["learn_step_ms"] = _time(lambda: pipe.learner.step(), repeats)

    times, x = _drive(pipe, jpegs[:frames], x + 1.0, cam)
    res["step_ms"] = statistics.median(times)
    res["step_hz"] = 1e3 / res["step_ms"]
    res["overhead_ratio"] = (res["step_ms"] - res["backbone_ms"]) / res["backbone_ms"]
    t0 = time.perf_counter()
    s0 = pipe.learner.steps
    for _ in range(50):
        pipe.learner.step()
    res["learn_steps_per_s"] = (pipe.learner.steps - s0) / (time.perf_counter() - t0)

    s0 = pipe.learner.steps
    pipe.start_learning()
    t0 = time.perf_counter()
    times, x = _drive(pipe, jpegs[:frames], x + 1.0, cam)
    elapsed = time.perf_counter() - t0
    pipe.stop_learning()
    res["step_ms_while_learning"] = statistics.median(times)
    res["step_hz_while_learning"] = 1e3 / res["step_ms_while_learning"]
    res["learn_steps_per_s_while_inferring"] = (pipe.learner.steps - s0) / elapsed
    res.update(_memory(pipe))
    res["feature_dim"] = ex.feature_dim
    return res


def _memory(pipe: WVNPipeline) -> dict[str, float]:
    """Bytes of one stored mission node, and of a 7000-node mission built from copies of it."""
    from copy import deepcopy

    from wvn.graphs import MissionGraph

    nodes = pipe.mission_graph.nodes
    frozen = [n for n in nodes if n.segments is None] or nodes
    graph = MissionGraph(pipe.cfg.graph)
    template = frozen[-1]
    for i in range(7000):
        node = deepcopy(template) if i == 0 else _clone(template, i)
        node.T_world_base = _pose(0.2 * i)
        graph.add(node)
        graph.freeze(node)
    total = graph.memory_bytes()
    return {
        "mission_node_kb": total / 7000 / 1024,
        "mission_mb_7000_nodes": total / 2**20,
    }


def _clone(node: Any, i: int) -> Any:
    from dataclasses import replace

    return replace(node, id=i, features=node.features.clone(), labels=node.labels.copy())


def _markdown(result: dict[str, Any]) -> str:
    rows = [
        ("decode + resize", "decode_resize_ms"),
        ("backbone", "backbone_ms"),
        ("segmentation (SLIC)", "segmentation_ms"),
        ("segment pooling", "pooling_ms"),
        ("heads (MLP + confidence)", "heads_ms"),
        ("paint to pixels", "paint_ms"),
        ("supervision + reprojection", "supervision_reprojection_ms"),
        ("one learning step", "learn_step_ms"),
        ("whole step (no learner)", "step_ms"),
        ("whole step (learner running)", "step_ms_while_learning"),
    ]
    d = result["default"]
    h_rt = "x".join(map(str, result["input_size"]))
    h_d = "x".join(map(str, d["input_size"]))
    lines = [f"| stage | realtime {h_rt} (ms) | default {h_d} (ms) |", "|---|---:|---:|"]
    for name, key in rows:
        lines.append(f"| {name} | {result[key]:.2f} | {d[key]:.2f} |")
    for name, key, fmt in [
        ("step rate (Hz)", "step_hz", "{:.1f}"),
        ("step rate while learning (Hz)", "step_hz_while_learning", "{:.1f}"),
        ("learning steps/s (alone)", "learn_steps_per_s", "{:.0f}"),
        ("learning steps/s while inferring", "learn_steps_per_s_while_inferring", "{:.0f}"),
        ("overhead ratio (step - backbone) / backbone", "overhead_ratio", "{:.3f}"),
        ("mission graph, 7000 nodes (MB)", "mission_mb_7000_nodes", "{:.1f}"),
    ]:
        lines.append(f"| {name} | {fmt.format(result[key])} | {fmt.format(d[key])} |")
    m = result["machine"]
    lines.append("")
    lines.append(
        f"Machine: {m['cpu']}, {m['torch_threads']} torch threads, torch {m['torch']}"
        + (f", GPU {m['gpu']}" if "gpu" in m else "")
        + f"; backbone {result['backbone']} on {result['device']}."
    )
    return "\n".join(lines)


def run_bench(
    device: str = "cpu",
    backbone: str = "efficientnet_lite0",
    frames: int = 30,
    json_path: str | Path | None = None,
) -> dict[str, Any]:
    """Run the benchmark; returns the result dict (also written to ``json_path`` when given)."""
    jpegs = _frames(max(frames, 10) + 2)
    overrides: dict[str, Any] = {"device": device}
    if backbone == "vit_s8_random":
        overrides.update(name="dino_vits8", weights=None, random_init=True)
    else:
        overrides["name"] = backbone
    results = {}
    for name in ("realtime", "default"):
        cfg = load_config_dict(merge_dicts(PRESETS[name], {"backbone": overrides}))
        results[name] = _bench_config(cfg, jpegs, frames)
    out: dict[str, Any] = dict(results["realtime"])
    out["default"] = results["default"]
    out["machine"] = _machine()
    out["backbone"] = backbone
    out["device"] = device
    out["markdown"] = _markdown(out)
    if json_path is not None:
        Path(json_path).write_text(json.dumps(out, indent=2))
    return out
