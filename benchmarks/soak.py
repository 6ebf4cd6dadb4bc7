"""Soak run: a long simulated mission through the whole online loop, memory sampled over time.

A robot walks a circle of radius ``--radius`` m at 1 m/s around an analytic world (green grass,
a brown path under the route, red rocks scattered off it), seen by a forward camera. Each
simulated second gives 20 proprioceptive samples and 5 images; every image is predicted, the
learner takes ``--steps-per-image`` steps after it, and the mission is persisted
(``persistence.snapshot_every`` s of mission time) to a mission store in a temporary folder.
A seeded fraction of the inputs is bad (``--fault-rate``: NaN twists, truncated images); they
must be refused and counted, never end the run.

The pieces are importable: :class:`SoakSettings` (the options), :class:`Soak` (the mission, one
:class:`Window` per sample) and :func:`summarize`; ``tests/faults/test_faults_soak.py`` runs a
short soak with them in CI.

Every ``--sample-every`` simulated seconds the script records the process RSS, the mission
graph's size, the store's size on disk, and the step times since the previous sample. At the
end it prints the table and a summary: RSS growth over the second half of the run (the mission
graph reaches its cap, ``--max-nodes``, before then), the RSS slope there, step-time
percentiles, prediction rate at the start and at the end, snapshot cost, and drop counts.

Usage:
    python benchmarks/soak.py --minutes 15                 # the long run (wall-clock minutes)
    python benchmarks/soak.py --minutes 90 --sim-minutes 60  # a 60-minute simulated mission
    python benchmarks/soak.py --minutes 3 --max-nodes 1500 # the short one
    python benchmarks/soak.py --minutes 3 --json soak.json --plot soak.png
    python benchmarks/soak.py --plot-from soak.json --plot soak.png  # plot an earlier result
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from wvn import CameraInfo, WVNPipeline
from wvn.config import WVNConfig, load_config_dict
from wvn.errors import InputError
from wvn.mission_store import STORE_NAME

H, W = 48, 64
RATE = 20.0
IMAGE_EVERY = 4
SPEED = 1.0
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)


def soak_config(max_nodes: int, snapshot_every: float) -> WVNConfig:
    """Cheap features (classical, 48 x 64), the default graph spacing, a node cap."""
    return load_config_dict(
        {
            "backbone": {"name": "classical", "input_size": [H, W]},
            "segmentation": {"n_segments": 30},
            "graph": {"max_mission_nodes": max_nodes},
            "robot": {"length": 0.8, "width": 0.5},
            "learning": {"hidden": [64, 16], "dropout": 0.0, "batch_size": 8},
            "persistence": {"snapshot_every": snapshot_every, "durable": True},
        }
    )


def rss_mb() -> float:
    """Resident set size of this process, MB (from /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _malloc_trim() -> None:
    """Hand the heap's free memory back to the system (glibc), so that RSS counts live memory."""
    import ctypes

    ctypes.CDLL("libc.so.6").malloc_trim(0)


class World:
    """The circle route and the image seen along it."""

    def __init__(self, radius: float, seed: int) -> None:
        self.radius = radius
        self.rng = np.random.default_rng(seed)
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        K = CAMERA.K
        self._rays_cam = np.stack(
            [(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)], -1
        )

    def pose(self, t: float) -> NDArray[np.float64]:
        """Base pose at time ``t`` (counter-clockwise on the circle, heading along it)."""
        a = SPEED * t / self.radius
        T = np.eye(4)
        T[:2, 3] = self.radius * np.cos(a), self.radius * np.sin(a)
        yaw = a + np.pi / 2
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        return T

    def twist(self) -> list[float]:
        return [SPEED, 0.0, 0.0, 0.0, 0.0, SPEED / self.radius]

    def render(self, T_world_base: NDArray[np.float64]) -> NDArray[np.uint8]:
        T_wc = T_world_base @ T_BASE_CAM
        rays = self._rays_cam @ T_wc[:3, :3].T
        origin = T_wc[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -origin[2] / rays[..., 2]
        ground = (s > 0) & (s < 15.0)
        hit = origin + np.where(ground, s, 0.0)[..., None] * rays
        r = np.hypot(hit[..., 0], hit[..., 1])
        cell = np.floor(hit[..., :2] / 1.5).astype(np.int64)
        hashed = ((cell[..., 0] * 73856093) ^ (cell[..., 1] * 19349663)) % 1000
        path = ground & (np.abs(r - self.radius) < 0.6)
        rock = ground & ~path & (hashed < 60)
        img = np.empty((H, W, 3))
        img[...] = (150, 170, 200)  # sky
        img[ground] = (60, 150, 50)
        img[path] = (150, 110, 70)
        img[rock] = (170, 40, 40)
        img += self.rng.normal(0, 10, img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class SoakSettings:
    """One soak run's settings: the command-line options of the same names (their defaults)."""

    minutes: float = 3.0
    """Wall-clock minutes to run."""
    sim_minutes: float | None = None
    """Also stop once this many simulated minutes have run (whichever comes first)."""
    max_nodes: int = 1500
    """``graph.max_mission_nodes``."""
    snapshot_every: float = 5.0
    """Seconds of mission time between snapshots."""
    sample_every: float = 60.0
    """Simulated seconds per sample (:class:`Window`)."""
    steps_per_image: int = 2
    """Learning steps after each image."""
    radius: float = 60.0
    """Route radius, m."""
    fault_rate: float = 0.005
    """Fraction of bad inputs (each proprioceptive sample and each image drawn apart)."""
    seed: int = 0
    malloc_trim: bool = False
    """Call glibc ``malloc_trim(0)`` before each RSS sample."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SoakSettings:
        """The settings among the parsed command-line options."""
        return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})


@dataclass
class Window:
    """What happened between two samples."""

    sim_s: float
    wall_s: float
    rss_mb: float
    nodes: int
    graph_mb: float
    store_mb: float
    images: int
    image_ms_p50: float
    image_ms_p95: float
    train_ms_p50: float
    snapshot_ms_mean: float
    snapshots: int
    nodes_written: int
    drops: int


class Soak:
    """Runs the mission and keeps one :class:`Window` per sample (bounded per window).

    Besides the windows it counts the bad inputs it made (:attr:`injected`, by kind), the
    refusals (:attr:`drops`, by the error's text before its first colon) and the most mission
    nodes the graph held after any image (:attr:`peak_nodes`).
    """

    def __init__(self, args: SoakSettings, folder: Path) -> None:
        self.args = args
        self.cfg = soak_config(args.max_nodes, args.snapshot_every)
        self.world = World(args.radius, args.seed)
        self.faults = np.random.default_rng(args.seed + 1)
        self.pipe = WVNPipeline(self.cfg)
        self.pipe.persist(folder / "mission", auto=False)
        self.db = folder / "mission" / STORE_NAME
        self.windows: list[Window] = []
        self.drops: dict[str, int] = {}
        self.injected: dict[str, int] = {}
        self.peak_nodes = 0
        self._reset_window()

    def _reset_window(self) -> None:
        self._image_ms: list[float] = []
        self._train_ms: list[float] = []
        self._snap_ms: list[float] = []
        self._written = 0
        self._drops = 0

    def _drop(self, exc: InputError) -> None:
        key = str(exc).split(":")[0]
        self.drops[key] = self.drops.get(key, 0) + 1
        self._drops += 1

    def _inject(self, kind: str) -> None:
        self.injected[kind] = self.injected.get(kind, 0) + 1

    def step(self, i: int) -> None:
        """Proprioceptive sample ``i`` (and its image, every ``IMAGE_EVERY``)."""
        t = i / RATE
        T = self.world.pose(t)
        twist = self.world.twist()
        measured = twist
        if self.faults.random() < self.args.fault_rate:
            measured = [float("nan")] * 6
            self._inject("NaN twist")
        try:
            self.pipe.add_proprioception(t, T, measured, twist)
        except InputError as exc:
            self._drop(exc)
        if i % IMAGE_EVERY:
            return
        image = self.world.render(T)
        if self.faults.random() < self.args.fault_rate:
            image = image[: H // 2]  # truncated
            self._inject("truncated image")
        if self.pipe.snapshot_due(t):
            info = self.pipe.snapshot({"sample": i}, mission_t=t)
            self._snap_ms.append(1e3 * info.seconds)
            self._written += info.written
        t0 = time.perf_counter()
        try:
            self.pipe.add_image(t, image, CAMERA, T)
        except InputError as exc:
            self._drop(exc)
            return
        t1 = time.perf_counter()
        self.peak_nodes = max(self.peak_nodes, len(self.pipe.mission_graph))
        self.pipe.train(self.args.steps_per_image)
        self._image_ms.append(1e3 * (t1 - t0))
        self._train_ms.append(1e3 * (time.perf_counter() - t1))

    def sample(self, sim_s: float, wall_s: float) -> Window:
        def pct(values: list[float], q: float) -> float:
            return float(np.percentile(values, q)) if values else float("nan")

        if self.args.malloc_trim:
            _malloc_trim()
        graph = self.pipe.mission_graph
        store = sum(p.stat().st_size for p in self.db.parent.glob(STORE_NAME + "*"))
        w = Window(
            sim_s=sim_s,
            wall_s=wall_s,
            rss_mb=rss_mb(),
            nodes=len(graph),
            graph_mb=graph.memory_bytes() / 1e6,
            store_mb=store / 1e6,
            images=len(self._image_ms),
            image_ms_p50=pct(self._image_ms, 50),
            image_ms_p95=pct(self._image_ms, 95),
            train_ms_p50=pct(self._train_ms, 50),
            snapshot_ms_mean=float(np.mean(self._snap_ms)) if self._snap_ms else float("nan"),
            snapshots=len(self._snap_ms),
            nodes_written=self._written,
            drops=self._drops,
        )
        self.windows.append(w)
        self._reset_window()
        return w

    def run(self, on_sample: Callable[[Window], None] | None = None) -> None:
        """Step until ``minutes`` of wall time or ``sim_minutes`` of mission have passed (checked
        at each sample); ``on_sample`` sees each :class:`Window` as it is taken."""
        limit = 60.0 * self.args.minutes
        every = int(self.args.sample_every * RATE)
        t0 = time.perf_counter()
        i = 0
        while True:
            self.step(i)
            i += 1
            if i % every == 0:
                wall = time.perf_counter() - t0
                w = self.sample(i / RATE, wall)
                if on_sample is not None:
                    on_sample(w)
                sim_limit = self.args.sim_minutes
                if wall >= limit or (sim_limit is not None and i / RATE >= 60.0 * sim_limit):
                    break


_HEADER = (
    f"{'sim s':>7} {'wall s':>7} {'RSS MB':>7} {'nodes':>6} {'graph MB':>8} {'store MB':>8} "
    f"{'img p50':>7} {'img p95':>7} {'train':>6} {'snap ms':>7} {'drops':>5}"
)


def _row(w: Window) -> str:
    return (
        f"{w.sim_s:7.0f} {w.wall_s:7.1f} {w.rss_mb:7.1f} {w.nodes:6d} {w.graph_mb:8.2f} "
        f"{w.store_mb:8.2f} {w.image_ms_p50:7.1f} {w.image_ms_p95:7.1f} {w.train_ms_p50:6.1f} "
        f"{w.snapshot_ms_mean:7.1f} {w.drops:5d}"
    )


def summarize(soak: Soak) -> dict[str, Any]:
    """Growth and slope over the second half, times, rates, snapshot cost, drops."""
    ws = soak.windows
    half = ws[len(ws) // 2 :]
    first, last = half[0], half[-1]
    hours = (last.sim_s - first.sim_s) / 3600.0
    slope = np.polyfit([w.sim_s / 3600.0 for w in half], [w.rss_mb for w in half], 1)[0]
    quarter = max(1, len(ws) // 4)

    def rate(part: list[Window]) -> float:
        images = sum(w.images for w in part)
        wall = part[-1].wall_s - (ws[ws.index(part[0]) - 1].wall_s if ws.index(part[0]) else 0.0)
        return images / wall

    snaps = [w for w in ws if w.snapshots]
    snap_ms = sum(w.snapshot_ms_mean * w.snapshots for w in snaps) / sum(w.snapshots for w in snaps)
    written = sum(w.nodes_written for w in ws)
    n_snap = sum(w.snapshots for w in ws)
    image_ms = float(np.median([w.image_ms_p50 for w in ws]))
    train_ms = float(np.median([w.train_ms_p50 for w in ws]))
    return {
        "simulated_minutes": ws[-1].sim_s / 60.0,
        "wall_minutes": ws[-1].wall_s / 60.0,
        "mission_nodes_final": ws[-1].nodes,
        "cap_reached_at_sim_s": next((w.sim_s for w in ws if w.nodes >= soak.args.max_nodes), None),
        "rss_mb_start": ws[0].rss_mb,
        "rss_mb_half": first.rss_mb,
        "rss_mb_end": last.rss_mb,
        "rss_mb_peak": max(w.rss_mb for w in ws),
        "rss_growth_second_half_percent": 100.0 * (last.rss_mb - first.rss_mb) / first.rss_mb,
        "rss_slope_second_half_mb_per_sim_hour": float(slope),
        "second_half_sim_hours": hours,
        "store_mb_end": last.store_mb,
        "image_ms_p50": image_ms,
        "image_ms_p95_worst_window": max(w.image_ms_p95 for w in ws),
        "train_ms_p50": train_ms,
        "images_per_wall_s_first_quarter": rate(ws[:quarter]),
        "images_per_wall_s_last_quarter": rate(ws[-quarter:]),
        "snapshots": n_snap,
        "snapshot_ms_mean": snap_ms,
        "nodes_written": written,
        "written_nodes_per_snapshot_mean": written / max(n_snap, 1),
        "snapshot_percent_of_loop_time": 100.0
        * snap_ms
        * n_snap
        / (sum(w.images for w in ws) * (image_ms + train_ms)),
        "mission_nodes_per_image_step": written / max(sum(w.images for w in ws), 1),
        "drops": soak.drops,
        "drops_total": sum(soak.drops.values()),
        "learning_steps": soak.pipe.learner.steps,
        "max_rss_mb_getrusage": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def per_node_cost(soak: Soak, folder: Path, repeats: int = 3) -> dict[str, float]:
    """Persistence cost per mission node: a snapshot of the whole graph into a fresh store
    (every node written) against one that writes no node (nothing changed), medians."""
    full, none = [], []
    for k in range(repeats):
        soak.pipe.persist(folder / f"cost_{k}", auto=False)
        full.append(soak.pipe.snapshot().seconds)
        none.append(soak.pipe.snapshot().seconds)
    n = len(soak.pipe.mission_graph)
    t_full, t_none = float(np.median(full)), float(np.median(none))
    return {
        "snapshot_ms_no_node_written": 1e3 * t_none,
        "snapshot_ms_all_nodes_written": 1e3 * t_full,
        "nodes_in_full_snapshot": n,
        "persistence_ms_per_node": 1e3 * (t_full - t_none) / max(n, 1),
    }


def plot(result: dict[str, Any], path: Path) -> None:
    """RSS and mission nodes over simulated time, and step times, from a ``--json`` result."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = result["samples"]
    minutes = [w["sim_s"] / 60.0 for w in samples]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(minutes, [w["rss_mb"] for w in samples], "o-", label="process RSS")
    top.set_ylabel("RSS, MB")
    nodes = top.twinx()
    nodes.plot(minutes, [w["nodes"] for w in samples], "s--", color="tab:green", label="nodes")
    nodes.set_ylabel("mission nodes", color="tab:green")
    nodes.set_ylim(0, 1.6 * max(w["nodes"] for w in samples))  # below the RSS curve
    top.set_title("soak: memory and mission graph size")
    series = {"image_ms_p50": "image p50", "image_ms_p95": "image p95",
              "train_ms_p50": "learning p50", "snapshot_ms_mean": "snapshot"}  # fmt: skip
    for key, label in series.items():
        bottom.plot(minutes, [w[key] for w in samples], label=label)
    bottom.set_xlabel("simulated minutes")
    bottom.set_ylabel("ms")
    bottom.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    d = SoakSettings()
    p.add_argument("--minutes", type=float, default=d.minutes, help="wall-clock minutes to run")
    p.add_argument(
        "--sim-minutes",
        type=float,
        default=d.sim_minutes,
        help="also stop once this many simulated minutes have run (whichever comes first)",
    )
    p.add_argument("--max-nodes", type=int, default=d.max_nodes, help="graph.max_mission_nodes")
    p.add_argument(
        "--snapshot-every", type=float, default=d.snapshot_every, help="s of mission time"
    )
    p.add_argument(
        "--sample-every", type=float, default=d.sample_every, help="simulated s per sample"
    )
    p.add_argument("--steps-per-image", type=int, default=d.steps_per_image)
    p.add_argument("--radius", type=float, default=d.radius, help="route radius, m")
    p.add_argument("--fault-rate", type=float, default=d.fault_rate, help="fraction of bad inputs")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    p.add_argument("--quiet", action="store_true", help="no table while running")
    p.add_argument(
        "--malloc-trim",
        action="store_true",
        help="call glibc malloc_trim(0) before each RSS sample: RSS then counts live memory, "
        "not free heap memory the allocator kept",
    )
    p.add_argument("--plot", type=Path, default=None, help="also plot the samples to this PNG")
    p.add_argument(
        "--plot-from", type=Path, default=None, metavar="JSON", help="only plot a --json result"
    )
    args = p.parse_args()
    if args.plot_from is not None:
        target = args.plot or args.plot_from.with_suffix(".png")
        plot(json.loads(args.plot_from.read_text()), target)
        return
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="wvn-soak-") as folder:
        soak = Soak(SoakSettings.from_args(args), Path(folder))
        if not args.quiet:
            print(_HEADER, flush=True)
        soak.run(None if args.quiet else lambda w: print(_row(w), flush=True))
        summary = summarize(soak)
        summary.update(per_node_cost(soak, Path(folder)))
        image_step = summary["image_ms_p50"] + summary["train_ms_p50"]
        summary["persistence_percent_of_step_per_node"] = (
            100.0 * summary["persistence_ms_per_node"] / image_step
        )
    print(json.dumps(summary, indent=2))
    if args.json is not None:
        settings = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
        result = {"args": settings, "summary": summary,
                  "samples": [asdict(w) for w in soak.windows]}  # fmt: skip
        args.json.write_text(json.dumps(result, indent=2))
    if args.plot is not None:
        plot({"samples": [asdict(w) for w in soak.windows]}, args.plot)


if __name__ == "__main__":
    main()
