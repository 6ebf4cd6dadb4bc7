"""``wvn bench``: per-stage timings, throughput beside learning, memory over a long mission.

For the 224x224 ``realtime`` preset (top level of the result) and the ``default`` configuration
(under ``"default"``), after warm-up and over many frames of 640x480 JPEG camera images:

- each stage of the per-frame loop alone (medians): JPEG decode, resize, backbone,
  segmentation, segment pooling, heads (standardisation + MLP + confidence), painting the
  prediction back to the camera's pixels, building a mission node, one proprioceptive
  supervision update, the graph interaction of one new mission node (reprojection into every
  node in range), one learning step;
- the whole inference step ``WVNPipeline.add_image`` on a decoded frame, with no learner and
  with the background learner training in the same process; frames come back to back (the
  loop's capacity) and, in ``paced``, at a camera rate (10 Hz). The robot moves just over
  ``d_mis`` per frame, so every frame becomes a mission node: the worst case (2 m/s at 10 Hz);
- the memory of one mission node and of a mission graph of 7000 nodes (1.4 km at 0.2 m), built
  from real nodes of the run: the graph's own accounting and the process's resident-set growth
  (the larger is ``mission_mb_7000_nodes``).

``step_ms`` is the mean latency of ``add_image``; ``step_hz`` frames over wall time with
everything of the loop included (proprioception, background graph interaction). The
``overhead_ratio`` is ``(step_ms - backbone_ms) / backbone_ms``, both from the same run;
``overhead_ratio_cpu`` compares CPU times instead (``add_image``'s thread plus the segmentation
helper, against the backbone's), which a shared machine disturbs far less than wall time. The
machine record says how loaded the machine was (load average, Linux CPU pressure, and how much
faster two threads of GIL-free work ran than one: ~2 on two free cores).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import PRESETS, WVNConfig, load_config_dict, merge_dicts
from wvn.errors import ConfigError
from wvn.features.backbones import BACKBONES, build_backbone, check_device
from wvn.features.extractor import FeatureExtractor, resize_image
from wvn.features.pooling import segment_mean
from wvn.features.segmentation import segment
from wvn.geometry import CameraInfo
from wvn.graphs import MissionGraph, MissionNode
from wvn.paths import check_output_file
from wvn.pipeline import WVNPipeline

__all__ = ["CAMERA_SIZE", "MISSION_NODES", "TARGETS", "run_bench"]

CAMERA_SIZE = (480, 640)
"""Native camera size of the benchmark frames (height, width): a typical robot camera."""
MISSION_NODES = 7000
"""Mission graph size for the memory figure: a 1.4 km mission at ``d_mis = 0.2`` m."""
TARGETS: dict[str, tuple[str, float]] = {
    "step_hz": (">=", 10.0),
    "step_hz_while_learning": (">=", 10.0),
    "learn_steps_per_s_while_inferring": (">=", 10.0),
    "overhead_ratio": ("<=", 0.25),
    "mission_mb_7000_nodes": ("<=", 300.0),
}
"""Targets of the 224x224 preset on a 2-core CPU (issue 4)."""

_BENCH_PRESETS = ("realtime", "default")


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
        "logical_cpus": os.cpu_count(),
        "torch": torch.__version__,
        "opencv": cv2.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    if hasattr(os, "getloadavg"):
        info["load_average_1min_start"] = round(os.getloadavg()[0], 2)
    info["cpu_pressure_avg10_start"] = _cpu_pressure()
    info["two_thread_speedup"] = round(_two_thread_speedup(), 2)
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def _cpu_pressure() -> float | None:
    """Share of the last 10 s in which some runnable task waited for a CPU (Linux PSI), %."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
        return float(line.split("avg10=")[1].split()[0])
    except (OSError, IndexError, ValueError):
        return None


def _two_thread_speedup() -> float:
    """How many cores this process gets right now: the wall-time speedup of two threads of
    GIL-free OpenCV work over one (2.0 on two idle cores; ~1 when another load takes a core)."""
    import threading

    a = np.random.default_rng(0).random((600, 600), dtype=np.float32)

    def work() -> None:
        for _ in range(6):
            cv2.GaussianBlur(a, (31, 31), 5.0)

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        t0 = time.perf_counter()
        work()
        one = time.perf_counter() - t0
        threads = [threading.Thread(target=work) for _ in range(2)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        two = time.perf_counter() - t0
    finally:
        cv2.setNumThreads(n)
    return 2.0 * one / two


def _frames(n: int, seed: int = 0) -> list[bytes]:
    """``n`` JPEG frames (640x480) of natural photos (scikit-image's), shifted per frame."""
    from skimage import data

    sources = [data.astronaut(), data.chelsea(), data.coffee(), data.rocket()]
    rng = np.random.default_rng(seed)
    h, w = CAMERA_SIZE
    out = []
    for i in range(n):
        img = cv2.resize(sources[i % len(sources)], (w, h))
        shift = rng.integers(-20, 20, size=2)
        img = np.roll(img, (int(shift[0]), int(shift[1])), axis=(0, 1))
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]))
        if not ok:
            raise RuntimeError("JPEG encoding of a benchmark frame failed")
        out.append(buf.tobytes())
    return out


def _decode(jpeg: bytes) -> NDArray[np.uint8]:
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError("a benchmark frame does not decode")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _median_ms(fn: Callable[[int], Any], repeats: int, device: str) -> float:
    """Median wall time of ``fn(i)``, ``i = 0..repeats-1``, after two untimed calls."""
    fn(0)
    fn(1)
    _sync(device)
    samples = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        _sync(device)
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def _median_cpu_ms(fn: Callable[[int], Any], repeats: int) -> float:
    """Median CPU time of the calling thread in ``fn(i)`` (all of it for single-threaded work)."""
    fn(0)
    samples = []
    for i in range(repeats):
        t0 = time.thread_time()
        fn(i)
        samples.append((time.thread_time() - t0) * 1e3)
    return statistics.median(samples)


def _camera() -> CameraInfo:
    h, w = CAMERA_SIZE
    # forward camera 0.6 m above the ground, pitched 15 deg down, 90 deg horizontal field of view
    pitch = np.deg2rad(15.0)
    c, s = np.cos(pitch), np.sin(pitch)
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical -> base
    R_pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about base y
    T = np.eye(4)
    T[:3, :3] = R_pitch @ R
    T[:3, 3] = (0.4, 0.0, 0.6)
    return CameraInfo.from_fov(h, w, 90.0, T)


def _pose(x: float, y: float = 0.0, yaw: float = 0.0) -> NDArray[np.float64]:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


class _Robot:
    """A robot walking a gentle curve; proprioception at 4x the camera rate."""

    def __init__(self, step: float) -> None:
        self.step = step
        self.s = 0.0
        self.t = 0.0

    def pose(self) -> NDArray[np.float64]:
        r = 40.0  # m, radius of the curve
        a = self.s / r
        return _pose(r * np.sin(a), r * (1.0 - np.cos(a)), a)

    def advance(self, pipe: WVNPipeline) -> float:
        """Move one camera frame ahead feeding proprioception; returns its seconds."""
        elapsed = 0.0
        for _ in range(4):
            self.s += self.step / 4
            self.t += 0.025
            pose = self.pose()
            v = 0.5 + 0.3 * np.sin(self.s)  # some velocity error, so scores vary
            t0 = time.perf_counter()
            pipe.add_proprioception(self.t, pose, [v, 0, 0], [0.8, 0, 0])
            elapsed += time.perf_counter() - t0
        self.t += 0.001
        return elapsed


def _drive(
    pipe: WVNPipeline,
    robot: _Robot,
    rgbs: Sequence[NDArray[np.uint8]],
    rate_hz: float | None = None,
    probe: Callable[[], None] | None = None,
    probe_every: int = 5,
) -> dict[str, float]:
    """Feed ``len(rgbs)`` decoded frames, back to back or at ``rate_hz``.

    ``probe`` (back to back only) runs before every ``probe_every``-th frame, after a
    :meth:`WVNPipeline.flush` so no background work overlaps it; its own time is left out of
    the wall and CPU times. The overhead ratio times the backbone alone there, interleaved with
    the steps, so a machine whose speed drifts (a shared host) slows both alike.

    Returns:
        ``step_ms`` (mean ``add_image`` latency), ``backbone_in_step_ms`` (mean backbone time
        within those steps), ``step_median_ms``, ``step_p90_ms``, ``step_hz`` (frames over the
        wall time of the loop, proprioception and the final :meth:`WVNPipeline.flush`
        included), ``inference_cpu_ms`` (CPU time of ``add_image`` per frame: its thread and
        the segmentation helper), ``step_cpu_ms`` (CPU time of all the process's threads per
        frame, less the proprioception's), ``mission_nodes_per_frame``,
        ``graph_interactions_per_node``, ``proprioception_ms`` (mean per sample), ``wall_s``.
    """
    cam = _camera()
    steps, prop, backbone, infer_cpu = [], [], [], []
    n_nodes, n_graph = len(pipe.mission_graph), pipe.graph_interactions
    helper = pipe.extractor.parallel_segmentation
    if probe is not None and rate_hz is not None:
        raise ValueError("a probe interleaves with back-to-back frames only")
    skip_cpu = probe_s = 0.0
    w0, c0 = time.perf_counter(), time.process_time()
    for k, rgb in enumerate(rgbs):
        if rate_hz is not None:
            time.sleep(max(0.0, w0 + k / rate_hz - time.perf_counter()))
        if probe is not None and k % probe_every == 0:
            pipe.flush()
            tp, cp = time.perf_counter(), time.process_time()
            probe()
            probe_s += time.perf_counter() - tp
            skip_cpu += time.process_time() - cp
        tc = time.thread_time()
        prop.append(robot.advance(pipe) / 4 * 1e3)
        skip_cpu += time.thread_time() - tc
        t0, tc = time.perf_counter(), time.thread_time()
        pipe.add_image(robot.t, rgb, cam, robot.pose())
        steps.append((time.perf_counter() - t0) * 1e3)
        timings = pipe.extractor.last_timings
        cpu_k = time.thread_time() - tc + (timings["segmentation_cpu"] if helper else 0.0)
        infer_cpu.append(cpu_k * 1e3)
        backbone.append(timings["backbone"] * 1e3)
    pipe.flush()
    wall = time.perf_counter() - w0 - probe_s
    if rate_hz is not None:  # n frames take n periods, the last one included
        wall = max(wall, len(rgbs) / rate_hz)
    cpu = time.process_time() - c0 - skip_cpu
    new_nodes = len(pipe.mission_graph) - n_nodes
    return {
        "backbone_in_step_ms": statistics.mean(backbone),
        "inference_cpu_ms": statistics.mean(infer_cpu),
        "step_cpu_ms": cpu / len(rgbs) * 1e3,
        "mission_nodes_per_frame": new_nodes / len(rgbs),
        "graph_interactions_per_node": (pipe.graph_interactions - n_graph) / max(new_nodes, 1),
        "step_ms": statistics.mean(steps),
        "step_median_ms": statistics.median(steps),
        "step_p90_ms": float(np.percentile(steps, 90)),
        "step_hz": len(rgbs) / wall,
        "proprioception_ms": statistics.mean(prop),
        "wall_s": wall,
    }


def _build_pipeline(cfg: WVNConfig, random_init: bool) -> WVNPipeline:
    """The pipeline of ``cfg``, learning without ``learning.max_epochs``: the bench times learning
    steps, so the learner must never wait for new data."""
    cfg = dataclasses.replace(cfg, learning=dataclasses.replace(cfg.learning, max_epochs=None))
    if not random_init:
        return WVNPipeline(cfg)
    torch.manual_seed(0)  # the same random weights every run: one exported graph in the cache
    net = build_backbone(cfg.backbone, random_init=True)
    ex = FeatureExtractor(
        cfg.backbone,
        cfg.segmentation,
        backbone=net,
        parallel_segmentation=cfg.runtime.parallel_segmentation,
    )
    return WVNPipeline(cfg, extractor=ex)


BENCH_STAGES = ("warm-up", "per-stage timings", "loop beside the learner", "paced loop", "memory")
"""The phases of one preset's measurement, as the progress bar of ``wvn bench`` names them."""


def _no_stage(name: str) -> None:
    """Stage callback that reports nothing."""


def _bench_config(
    cfg: WVNConfig,
    jpegs: list[bytes],
    frames: int,
    random_init: bool,
    rate_hz: float | None,
    stage: Callable[[str], None] = _no_stage,
) -> dict[str, Any]:
    """Measure one configuration; ``stage(name)`` is called as each of :data:`BENCH_STAGES`
    starts (between measurements, never inside one)."""
    device = cfg.backbone.device
    stage(BENCH_STAGES[0])
    pipe = _build_pipeline(cfg, random_init)
    ex = pipe.extractor
    size = cfg.backbone.input_size
    rgbs = [_decode(j) for j in jpegs]
    smalls = [resize_image(r, size) for r in rgbs]
    robot = _Robot(1.02 * cfg.graph.d_mis)  # just over d_mis along a curve: a node per frame
    n_img = len(rgbs)

    # warm-up: fills the supervision and mission graphs, starts the model and its threshold
    _drive(pipe, robot, rgbs[: min(20, n_img)])
    pipe.train(20)
    _drive(pipe, robot, rgbs[:5])

    res: dict[str, Any] = {
        "preset_input_size": list(size),
        "camera_size": list(CAMERA_SIZE),
        "feature_dim": ex.feature_dim,
        "runtime": {
            "num_threads": cfg.runtime.num_threads,
            "opencv_threads": cfg.runtime.opencv_threads,
            "parallel_segmentation": cfg.runtime.parallel_segmentation,
            "graph_interaction": cfg.runtime.graph_interaction,
        },
    }
    r = frames
    stage(BENCH_STAGES[1])
    res["decode_ms"] = _median_ms(lambda i: _decode(jpegs[i % n_img]), r, device)
    res["resize_ms"] = _median_ms(lambda i: resize_image(rgbs[i % n_img], size), r, device)
    res["decode_resize_ms"] = res["decode_ms"] + res["resize_ms"]
    res["backbone_median_ms"] = _median_ms(lambda i: ex.dense(smalls[i % n_img]), r, device)
    res["backbone_cpu_ms"] = _median_cpu_ms(lambda i: ex.dense(smalls[i % n_img]), r)
    segs = [torch.from_numpy(segment(s, cfg.segmentation).astype(np.int64)) for s in smalls]
    res["segmentation_ms"] = _median_ms(
        lambda i: segment(smalls[i % n_img], cfg.segmentation), r, device
    )
    dense = [ex.dense(smalls[i]) for i in range(min(8, n_img))]
    n_seg = [int(sg.max()) + 1 for sg in segs]
    k = len(dense)
    res["pooling_ms"] = _median_ms(
        lambda i: segment_mean(dense[i % k], segs[i % k], n_seg[i % k]), r, device
    )
    extracted = [ex(rgbs[i]) for i in range(min(8, n_img))]
    res["extract_ms"] = _median_ms(lambda i: ex(rgbs[i % n_img]), r, device)
    res["n_segments"] = statistics.mean(e.n_segments for e in extracted)
    k = len(extracted)
    res["heads_ms"] = _median_ms(
        lambda i: pipe.learner.predict(ex.normalize(extracted[i % k].features)).confidence.cpu(),
        r,
        device,
    )
    res["predict_paint_ms"] = _median_ms(
        lambda i: pipe._predict_extracted(extracted[i % k], CAMERA_SIZE), r, device
    )
    res["paint_ms"] = max(res["predict_paint_ms"] - res["heads_ms"], 0.0)
    cam_small = _camera().scaled(*size)
    pose = robot.pose()
    res["mission_node_ms"] = _median_ms(
        lambda i: pipe._make_node(0.0, pose, cam_small, extracted[i % k]), r, device
    )
    in_range = [
        n
        for n in pipe.mission_graph.nodes_in_range(pose[:3, 3], pipe.reproject_range)
        if n.segments is not None
    ]
    res["graph_interaction_nodes"] = len(in_range)
    # as in the loop: the robot moves d_mis, a mission node is added, its interaction is timed
    graph_ms = []
    for i in range(r):
        robot.advance(pipe)
        moved = robot.pose()
        pipe.mission_graph.add(pipe._make_node(robot.t, moved, cam_small, extracted[i % k]))
        t0 = time.perf_counter()
        pipe._update_labels(moved)
        graph_ms.append((time.perf_counter() - t0) * 1e3)
    res["graph_interaction_ms"] = statistics.median(graph_ms)
    res["learn_step_ms"] = _median_ms(lambda i: pipe.learner.step(), r, device)

    feed = [rgbs[i % n_img] for i in range(frames)]
    stage(BENCH_STAGES[2])
    # the whole step back to back (the loop's capacity), then at the camera rate; the backbone
    # alone is timed between blocks of those steps (mean against mean: the same statistic)
    alone_ms: list[float] = []

    def probe() -> None:
        for _ in range(3):
            j = len(alone_ms) % n_img
            t0 = time.perf_counter()
            ex.dense(smalls[j])
            _sync(device)
            alone_ms.append((time.perf_counter() - t0) * 1e3)

    res.update(_with_and_without_learner(pipe, robot, feed, None, probe))
    res["backbone_ms"] = statistics.mean(alone_ms)
    res["backbone_samples"] = len(alone_ms)
    res["overhead_ratio"] = (res["step_ms"] - res["backbone_ms"]) / res["backbone_ms"]
    # the same with the backbone timed inside those very steps: what the rest of the path costs,
    # apart from the backbone slowing down beside background threads on a shared core
    res["path_overhead_ratio"] = (res["step_ms"] - res["backbone_in_step_ms"]) / res[
        "backbone_in_step_ms"
    ]
    res["overhead_ratio_cpu"] = (res["inference_cpu_ms"] - res["backbone_cpu_ms"]) / res[
        "backbone_cpu_ms"
    ]
    stage(BENCH_STAGES[3])
    if rate_hz is not None:
        paced = _with_and_without_learner(pipe, robot, feed, rate_hz)
        paced["rate_hz"] = rate_hz
        paced["overhead_ratio"] = (paced["step_ms"] - res["backbone_ms"]) / res["backbone_ms"]
        paced["path_overhead_ratio"] = (paced["step_ms"] - paced["backbone_in_step_ms"]) / paced[
            "backbone_in_step_ms"
        ]
        res["paced"] = paced
    stage(BENCH_STAGES[4])
    res.update(_memory(pipe))
    return res


def _with_and_without_learner(
    pipe: WVNPipeline,
    robot: _Robot,
    feed: list[NDArray[np.uint8]],
    rate_hz: float | None,
    probe: Callable[[], None] | None = None,
) -> dict[str, float]:
    """:func:`_drive` with no learner (with ``probe``), the background learner alone for 1 s,
    then both."""
    alone = _drive(pipe, robot, feed, rate_hz, probe=probe)
    alone.pop("wall_s")
    res = dict(alone)
    s0 = pipe.learner.steps
    pipe.start_learning()
    t0 = time.perf_counter()
    time.sleep(1.0)
    res["learn_steps_per_s"] = (pipe.learner.steps - s0) / (time.perf_counter() - t0)
    s0 = pipe.learner.steps
    t0 = time.perf_counter()
    busy = _drive(pipe, robot, feed, rate_hz)
    elapsed = time.perf_counter() - t0
    res["learn_steps_per_s_while_inferring"] = (pipe.learner.steps - s0) / elapsed
    pipe.stop_learning()
    if pipe.learner.error is not None:
        raise RuntimeError("the background learner failed") from pipe.learner.error
    for key in (
        "step_ms",
        "step_p90_ms",
        "step_hz",
        "backbone_in_step_ms",
        "inference_cpu_ms",
        "graph_interactions_per_node",
    ):
        res[f"{key}_while_learning"] = busy[key]
    return res


def _rss_bytes() -> int | None:
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE")


def _memory(pipe: WVNPipeline) -> dict[str, float]:
    """One mission node, and a 7000-node mission graph made of this run's real nodes.

    Frozen nodes (features, labels, poses; no segmentation) are cycled with fresh tensors along a
    1.4 km path; the newest nodes within the reprojection range are real unfrozen ones (with
    segmentation and JPEG), as in a live mission.
    """
    pipe.flush()
    nodes = pipe.mission_graph.nodes()
    frozen = [n for n in nodes if n.frozen]
    active = [n for n in nodes if not n.frozen]
    if not frozen or not active:
        raise RuntimeError(f"need frozen and active nodes, got {len(frozen)} and {len(active)}")
    n_active = min(len(active), int(pipe.reproject_range / pipe.cfg.graph.d_mis) + 1)
    d = pipe.cfg.graph.d_mis
    gc.collect()
    rss0 = _rss_bytes()
    graph = MissionGraph(pipe.cfg.graph)
    for i in range(MISSION_NODES):
        src = (
            frozen[i % len(frozen)]
            if i < MISSION_NODES - n_active
            else active[i - MISSION_NODES + n_active]
        )
        T = _pose(d * i)
        graph.add(
            MissionNode(
                id=i,
                t=0.1 * i,
                T_world_base=T,
                T_world_cam=T @ (np.linalg.inv(src.T_world_base) @ src.T_world_cam),
                K=src.K,
                segments=None if src.segments is None else src.segments.copy(),
                features=src.features.clone(),
                labels=src.labels.copy(),
                image=src.image,
            )
        )
    gc.collect()
    rss1 = _rss_bytes()
    accounted = graph.memory_bytes()
    frozen_bytes = graph.memory_bytes() - sum(
        n.payload_bytes() for n in graph.nodes() if not n.frozen
    )
    out = {
        "mission_node_kb": frozen[-1].payload_bytes() / 1024,
        "mission_node_active_kb": active[-1].payload_bytes() / 1024,
        "mission_mb_7000_nodes_accounted": accounted / 2**20,
        "mission_frozen_mb_7000_nodes": frozen_bytes / 2**20,
    }
    if rss0 is not None and rss1 is not None:
        out["mission_mb_7000_nodes_rss"] = (rss1 - rss0) / 2**20
        out["process_rss_mb"] = rss1 / 2**20
    # the larger of the graph's own accounting and the process's growth
    out["mission_mb_7000_nodes"] = max(
        out["mission_mb_7000_nodes_accounted"], out.get("mission_mb_7000_nodes_rss", 0.0)
    )
    del graph
    return out


def _targets(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    out = {}
    for key, (op, bound) in TARGETS.items():
        v = float(result[key])
        met = v >= bound if op == ">=" else v <= bound
        out[key] = {"value": round(v, 3), "target": f"{op} {bound:g}", "met": met}
    return out


_ROWS: list[tuple[str, str, str]] = [
    ("JPEG decode (640x480)", "decode_ms", "{:.2f}"),
    ("resize to the input size", "resize_ms", "{:.2f}"),
    ("backbone", "backbone_ms", "{:.2f}"),
    ("segmentation (SLIC)", "segmentation_ms", "{:.2f}"),
    ("segment pooling", "pooling_ms", "{:.2f}"),
    ("heads (standardise + MLP + confidence)", "heads_ms", "{:.2f}"),
    ("paint to camera pixels + mask", "paint_ms", "{:.2f}"),
    ("mission node (fp16 features, JPEG)", "mission_node_ms", "{:.2f}"),
    ("supervision update (per proprioceptive sample)", "proprioception_ms", "{:.3f}"),
    ("graph interaction per new mission node", "graph_interaction_ms", "{:.2f}"),
    ("one learning step (batch of 8 nodes)", "learn_step_ms", "{:.2f}"),
    ("whole step `add_image`, no learner (mean)", "step_ms", "{:.2f}"),
    ("whole step `add_image`, learner training (mean)", "step_ms_while_learning", "{:.2f}"),
    ("step rate, no learner (Hz)", "step_hz", "{:.1f}"),
    ("step rate, learner training (Hz)", "step_hz_while_learning", "{:.1f}"),
    ("learning steps/s, alone", "learn_steps_per_s", "{:.0f}"),
    ("learning steps/s, beside inference", "learn_steps_per_s_while_inferring", "{:.0f}"),
    ("overhead ratio (step - backbone) / backbone", "overhead_ratio", "{:.3f}"),
    ("backbone timed within those steps (mean)", "backbone_in_step_ms", "{:.2f}"),
    ("path overhead ratio (step - backbone within it) / that", "path_overhead_ratio", "{:.3f}"),
    (
        "CPU time of `add_image` per frame (its thread + segmentation helper)",
        "inference_cpu_ms",
        "{:.2f}",
    ),
    ("CPU time of all threads per frame (graph worker included)", "step_cpu_ms", "{:.2f}"),
    (
        "overhead ratio in CPU time (`add_image` CPU vs backbone CPU)",
        "overhead_ratio_cpu",
        "{:.3f}",
    ),
    (
        "graph interactions per new mission node (< 1: coalesced)",
        "graph_interactions_per_node",
        "{:.2f}",
    ),
    ("one frozen mission node (kB)", "mission_node_kb", "{:.1f}"),
    ("mission graph, 7000 nodes (MB)", "mission_mb_7000_nodes", "{:.1f}"),
]


_PACED_ROWS: list[tuple[str, str, str]] = [
    ("step, no learner (mean ms)", "step_ms", "{:.2f}"),
    ("step, learner training (mean ms)", "step_ms_while_learning", "{:.2f}"),
    ("frames/s kept, learner training", "step_hz_while_learning", "{:.1f}"),
    ("learning steps/s beside inference", "learn_steps_per_s_while_inferring", "{:.0f}"),
    ("overhead ratio", "overhead_ratio", "{:.3f}"),
    ("path overhead ratio", "path_overhead_ratio", "{:.3f}"),
    ("graph interactions per node", "graph_interactions_per_node", "{:.2f}"),
]


def _markdown(result: dict[str, Any]) -> str:
    cols = [(str(result["preset"]), result)] + [
        (name, result[name]) for name in PRESETS if isinstance(result.get(name), dict)
    ]
    head = " | ".join(f"{name} {'x'.join(map(str, r['preset_input_size']))}" for name, r in cols)
    lines = [f"| stage (ms unless noted) | {head} |", "|---|" + "---:|" * len(cols)]
    for label, key, fmt in _ROWS:
        vals = " | ".join(fmt.format(r[key]) for _, r in cols)
        lines.append(f"| {label} | {vals} |")
    if all("paced" in r for _, r in cols):
        rate = cols[0][1]["paced"]["rate_hz"]
        for label, key, fmt in _PACED_ROWS:
            vals = " | ".join(fmt.format(r["paced"][key]) for _, r in cols)
            lines.append(f"| at {rate:g} Hz camera: {label} | {vals} |")
    m = result["machine"]
    rt = result["runtime"]
    lines.append("")
    lines.append(
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs"
        + (f", GPU {m['gpu']}" if "gpu" in m and result["device"].startswith("cuda") else "")
        + f"; torch {m['torch']}, OpenCV {m['opencv']}; backbone {result['backbone']} on "
        f"{result['device']}; {rt['num_threads']} torch thread(s), {rt['opencv_threads']} OpenCV "
        f"thread(s), parallel segmentation {rt['parallel_segmentation']}, graph interaction "
        f"{rt['graph_interaction']}; at start: 1-min load average "
        f"{m.get('load_average_1min_start')}, CPU pressure {m.get('cpu_pressure_avg10_start')} %, "
        f"two-thread speedup {m.get('two_thread_speedup')}."
    )
    met = result["targets"]
    lines.append(
        "Targets (realtime): "
        + ", ".join(
            f"{k} {v['target']}: {v['value']:g} ({'met' if v['met'] else 'NOT met'})"
            for k, v in met.items()
        )
        + "."
    )
    return "\n".join(lines)


def _backbone_overrides(backbone: str, device: str) -> tuple[dict[str, Any], bool]:
    """``--backbone`` value -> backbone config overrides and whether weights are random.

    ``vit_s8_random`` is ViT-S/8 (DINO's shape) with random weights; ``NAME_random`` is any
    registered backbone with random weights.
    """
    name, random_init = backbone, False
    if backbone == "vit_s8_random":
        name, random_init = "dino_vits8", True
    elif backbone.endswith("_random"):
        name, random_init = backbone[: -len("_random")], True
    if name not in BACKBONES:
        raise ConfigError(
            f"--backbone must be one of {sorted(BACKBONES)}, NAME_random or vit_s8_random, "
            f"got {backbone!r}"
        )
    over: dict[str, Any] = {"name": name, "device": device}
    if random_init and name.startswith("dino"):
        over["weights"] = "(random)"  # never read with random_init; the config demands a path
    return over, random_init


def _stage_bar(n_presets: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=n_presets * len(BENCH_STAGES),
        disable=not enabled,
        desc="wvn bench",
        unit="stage",
        dynamic_ncols=True,
    )


def run_bench(
    device: str = "cpu",
    backbone: str = "efficientnet_lite0",
    frames: int = 30,
    json_path: str | Path | None = None,
    presets: Sequence[str] = _BENCH_PRESETS,
    overrides: dict[str, Any] | None = None,
    rate_hz: float | None = 10.0,
    progress: bool = False,
) -> dict[str, Any]:
    """Run the benchmark and return its result (also written as JSON to ``json_path``).

    Args:
        device: torch device of the backbone and heads (``cpu``, ``cuda``).
        backbone: a registered backbone name, ``NAME_random`` for random weights, or
            ``vit_s8_random`` (ViT-S/8 shape, random weights).
        frames: frames (and repeats) per measurement, >= 10.
        json_path: where to write the result as JSON.
        presets: the first is reported at the top level, the others under their names.
        overrides: nested configuration overrides applied to every preset.
        rate_hz: also feed the frames at this camera rate (``paced`` in the result); ``None``
            skips it.
        progress: a bar on stderr counting the measurement stages of every preset (named in
            :data:`BENCH_STAGES`); it is redrawn only between measurements.

    Returns:
        The measurements of the first preset at the top level, the others under their preset
        names, plus ``machine``, ``backbone``, ``device``, ``targets`` and ``markdown``.

    Raises:
        InputError: ``json_path`` is a folder or cannot be written.
        ConfigError: an unknown backbone or preset, ``frames < 10``, or a device torch cannot
            use here.
    """
    if frames < 10:
        raise ConfigError(f"frames must be >= 10, got {frames}")
    unknown = [p for p in presets if p not in PRESETS]
    if unknown or not presets:
        raise ConfigError(f"presets must be among {sorted(PRESETS)}, got {list(presets)}")
    check_device(device)  # before a minute of work on the CPU presets' warm-up
    json_file = None if json_path is None else check_output_file(json_path, "--json")
    machine = _machine()
    bb, random_init = _backbone_overrides(backbone, device)
    jpegs = _frames(min(frames, 40))
    results: dict[str, dict[str, Any]] = {}
    bar = _stage_bar(len(presets), progress)
    for name in presets:
        data = merge_dicts(PRESETS[name], {"backbone": bb})
        if overrides:
            data = merge_dicts(data, overrides)
        cfg = load_config_dict(data)

        def stage(what: str, preset: str = name) -> None:
            if what != BENCH_STAGES[0]:
                bar.update(1)
            bar.set_postfix_str(f"{preset}: {what}")

        results[name] = _bench_config(cfg, jpegs, frames, random_init, rate_hz, stage)
        bar.update(1)
        gc.collect()
    bar.close()
    first = presets[0]
    out: dict[str, Any] = dict(results[first])
    out["preset"] = first
    for name in presets[1:]:
        out[name] = results[name]
    if hasattr(os, "getloadavg"):
        machine["load_average_1min_end"] = round(os.getloadavg()[0], 2)
    machine["cpu_pressure_avg10_end"] = _cpu_pressure()
    machine["torch_threads"] = out["runtime"]["num_threads"]
    out["machine"] = machine
    out["backbone"] = backbone
    out["device"] = device
    out["targets"] = _targets(out)
    out["markdown"] = _markdown(out)
    if json_file is not None:
        json_file.parent.mkdir(parents=True, exist_ok=True)
        json_file.write_text(json.dumps(out, indent=2))
    return out
