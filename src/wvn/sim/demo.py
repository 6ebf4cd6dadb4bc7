"""``wvn demo``: learn traversability online during a simulated demonstration, then evaluate it.

An operator drives the demonstration route (:func:`demonstration_route`: the world's route with
detours that walk up to mud, bushes, rocks and the lake shore, as the paper's operator shows the
robot its surroundings; :func:`demonstration_glances`: spurs that walk up to the lake and the mud,
hold the camera on them, wade in and back out) for ``sim.demo_duration`` simulated seconds
(the paper's 2-minute demonstration). Every control tick feeds the measured and commanded twist to
:meth:`WVNPipeline.add_proprioception`; every camera frame goes to :meth:`WVNPipeline.add_image`;
the learner trains beside it, either ``demo.steps_per_frame`` steps after each frame in this
thread (``demo.learning = "sync"``, reproducible) or in its background thread (``"thread"``).
Every ``demo.eval_every`` learning steps the model is scored on the world's held-out views, which
the robot never sees during the demonstration (the learning curve of the paper's Fig. 9).

Scores, over the held-out views' pixels of known ground truth (sky is unknown), pooled over all
views: pixel accuracy of the thresholded prediction, AUROC of the traversability, and AUROC over
the lower image half only (the ground ahead, where sky-versus-ground gives no easy separation).

Horizon baseline: every pixel below one fixed image row is traversable, everything above it not.
The row is the one that classifies the *demonstration* frames best (their simulator ground truth:
a baseline given privileged labels, never the held-out views'); it is then scored on the held-out
views like the model. The camera's geometric horizon row is reported beside it.

Outputs in ``out_dir``: ``metrics.json``, ``curve.json`` (every evaluation and step loss),
``learning_curve.png``, ``overlay_step{N}.png`` (rows of held-out views: image | traversability
| confidence | ground truth), ``world_map.png`` (the driven trajectory and the held-out views) and
``checkpoint.pt``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2
import numpy as np
import torch
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from numpy.typing import NDArray

from wvn.config import DemoConfig, WVNConfig
from wvn.eval.metrics import auroc, best_threshold_accuracy
from wvn.eval.visualize import (
    OverlayView,
    figure_to_rgb,
    overlay_figure,
    save_figure,
    write_png,
)
from wvn.features.extractor import ExtractedFeatures
from wvn.features.pooling import segments_to_pixels
from wvn.learning import StepResult
from wvn.paths import check_output_folder, prepare_output
from wvn.pipeline import WVNPipeline
from wvn.sim.diagnostics import (
    GroundScoreLog,
    SupervisionLog,
    finite_or_none,
    per_class_scores,
)
from wvn.sim.layout import BLOCKING_KINDS, resample_polyline
from wvn.sim.lookahead import look_ahead
from wvn.sim.operator import (
    DemonstrationOperator,
    Glance,
    best_horizon_row,
    demonstrate,
    held_out_views,
    horizon_baseline,
    horizon_row,
)
from wvn.sim.overview import write_world_map
from wvn.sim.simulator import Frame, Simulator
from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN, TerrainClass
from wvn.sim.worlds import World, build_world
from wvn.view import Outputs, graph_view, open_outputs

__all__ = [
    "EvalPoint",
    "HeldOutView",
    "Teaching",
    "ViewPrediction",
    "ViewScores",
    "demo_config",
    "demonstration_glances",
    "demonstration_operator",
    "demonstration_route",
    "horizon_accuracy",
    "landmarks_of",
    "learning_curve_figure",
    "plot_learning_curve",
    "predict_view",
    "run_demo",
    "score_views",
    "teach",
    "to_pixels",
]

FloatArray = NDArray[np.float32]


@dataclass(frozen=True)
class HeldOutView:
    """A held-out test view, featurised once (the backbone is frozen).

    Attributes:
        rgb: ``(H, W, 3)`` uint8 rendered image.
        gt: ``(H, W)`` uint8 ground truth: 1 traversable, 0 untraversable, 255 unknown.
        extracted: segments and raw per-segment features at the backbone input size.
        classes: ``(H, W)`` uint8 :class:`TerrainClass` of each pixel (per-class scores).
    """

    rgb: NDArray[np.uint8]
    gt: NDArray[np.uint8]
    extracted: ExtractedFeatures
    classes: NDArray[np.uint8] | None = None


@dataclass(frozen=True)
class ViewPrediction:
    """Per-segment prediction of one view (tiny: kept for the overlays of every evaluation)."""

    traversability: NDArray[np.float32]
    """``(n,)`` per-segment traversability."""
    confidence: NDArray[np.float32]
    """``(n,)`` per-segment confidence."""
    threshold: float


@dataclass(frozen=True)
class ViewScores:
    """Scores of a prediction on a set of views, pooled over their pixels of known ground truth."""

    pixel_accuracy: float
    auroc: float
    auroc_lower_half: float
    per_view_accuracy: tuple[float, ...]


@dataclass(frozen=True)
class EvalPoint:
    """One point of the learning curve."""

    step: int
    """Learning steps taken."""
    t: float
    """Simulated time, s."""
    pixel_accuracy: float
    auroc: float
    auroc_lower_half: float
    threshold: float


def demo_config(cfg: WVNConfig, world: str | None = None, seed: int | None = None) -> WVNConfig:
    """``cfg`` with the demo's world and seed in ``cfg.sim`` and ``demo.input_size`` (if set) as
    the backbone input size."""
    sim = dataclasses.replace(
        cfg.sim,
        world=cfg.sim.world if world is None else world,  # type: ignore[arg-type]
        seed=cfg.sim.seed if seed is None else seed,
    )
    backbone = cfg.backbone
    if cfg.demo.input_size is not None:
        h, w = cfg.demo.input_size
        backbone = dataclasses.replace(backbone, input_size=(h, w))
    return dataclasses.replace(cfg, sim=sim, backbone=backbone)


_EDGE = {"mud": 1.3, "bush": 1.1, "rock": 1.0, "tree": 1.0, "fir": 1.0, "tall_grass": 1.3}
"""Object edge as a multiple of :attr:`WorldObject.radius` (mud and grass blobs have wobbly
borders up to ~27 % beyond their radius; bushes are clusters of ellipsoids)."""
_KEEP_OFF = (int(TerrainClass.MUD), int(TerrainClass.WATER))


def _left_normals(route: NDArray[np.float64]) -> NDArray[np.float64]:
    """Left unit normals ``(M, 2)`` of a closed polyline ``(M, 2)``."""
    tangent = np.roll(route, -1, axis=0) - np.roll(route, 1, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def _bump(n: int, centre: int, half: int) -> NDArray[np.float64]:
    """Raised-cosine weights ``(n,)`` over the closed index window ``centre +- half``."""
    ds = (np.arange(n) - centre + n // 2) % n - n // 2
    return np.where(np.abs(ds) < half, 0.5 * (1.0 + np.cos(np.pi * ds / max(half, 1))), 0.0)


def landmarks_of(world: World, kinds: set[str]) -> list[tuple[str, float, float, float]]:
    """``(kind, x, y, edge radius)`` of the world's objects of ``kinds`` (and its lake, ``water``,
    with the mud ring of its shore)."""
    out: list[tuple[str, float, float, float]] = [
        (str(o.kind), o.x, o.y, _EDGE.get(o.kind, 1.0) * o.radius)
        for o in world.objects
        if o.kind in kinds
    ]
    lake = world.layout.lake
    if "water" in kinds and lake is not None:
        out.append(("water", lake[0], lake[1], 1.2 * lake[2]))
    return out


def _mud_edge(world: World, p: NDArray[np.float64], x: float, y: float) -> float:
    """Distance from mud centre ``(x, y)`` to the first mud on the line from ``p`` to it, m."""
    d = float(np.hypot(x - p[0], y - p[1]))
    f = np.linspace(0.0, 1.0, max(2, int(d / 0.05) + 1))
    cls = world.class_at(p[0] + f * (x - p[0]), p[1] + f * (y - p[1]))
    hit = np.flatnonzero(cls == TerrainClass.MUD)
    return d * (1.0 - float(f[hit[0]])) if len(hit) else 0.0


def demonstration_route(world: World, dc: DemoConfig) -> NDArray[np.float64]:
    """The operator's closed route ``(M, 2)`` (0.1 m spacing): the world's route with a smooth
    detour toward every object of ``dc.detour_kinds`` whose edge lies within ``dc.detour_range``
    of it, passing ``dc.detour_clearance`` from that edge, as the paper's operator walks the robot
    up to the terrain it should learn about (``water``: the lake's shore).

    Tall grass is walked through (the detour reaches the patch's centre). With ``dc.mud_entry``
    set, the detour toward a mud patch reaches that far past its actual edge (the first mud on the
    line to its centre; negative: short of it) instead: ``> 0`` steps into the mud. A detour that
    would bring the robot within ``dc.detour_clearance`` of another blocking object, onto (other)
    mud or water, off the world, or across less tall grass than the world's route crosses along
    its stretch is made shallower (down to 40 %), else dropped; detours never overlap, and those
    toward mud and water (ground the robot cannot cross) are laid first.
    """
    route = np.asarray(world.route, dtype=np.float64)
    kinds = set(dc.detour_kinds)
    if not kinds or len(route) < 3:
        return route
    n = len(route)
    spacing = float(np.mean(np.linalg.norm(np.diff(route, axis=0), axis=1)))
    normals = _left_normals(route)
    half_w = 0.5 * world.size - 2.0
    blocking = [
        (o.x, o.y, _EDGE.get(o.kind, 1.0) * o.radius)
        for o in world.objects
        if o.kind in BLOCKING_KINDS
    ]
    on_grass = world.class_at(route[:, 0], route[:, 1]) == TerrainClass.TALL_GRASS
    taken = np.zeros(n, dtype=bool)
    taken[0] = True  # the robot starts on the world's route, facing along it
    offsets = np.zeros(n)
    entering: tuple[float, float, float] | None = None

    def valid(pts: NDArray[np.float64], x: float, y: float, window: NDArray[np.bool_]) -> bool:
        if not np.all(np.abs(pts) < half_w):
            return False
        for bx, by, br in blocking:
            if (bx, by) != (x, y) and np.min(np.hypot(pts[:, 0] - bx, pts[:, 1] - by)) < (
                br + dc.detour_clearance
            ):
                return False
        cls = world.class_at(pts[:, 0], pts[:, 1])
        off = np.isin(cls, _KEEP_OFF)
        if entering is not None:  # the mud patch it steps into
            ex, ey, er = entering
            near = np.hypot(pts[:, 0] - ex, pts[:, 1] - ey) < er
            off &= ~(near & (cls == TerrainClass.MUD))
        if off.any():
            return False
        # the world's own tall-grass crossings stay crossed
        return int((cls == TerrainClass.TALL_GRASS).sum()) >= int(on_grass[window].sum())

    def detour(i: int, kind: str, x: float, y: float, r: float) -> bool:
        """Lay a detour from route point ``i`` toward the landmark if one fits."""
        nonlocal offsets, taken
        toward = np.array([x, y]) - route[i]
        side = 1.0 if float(toward @ normals[i]) >= 0 else -1.0
        # the robot walks through tall grass, into mud by dc.mud_entry, and up to the rest
        nonlocal entering
        entering = None
        target = 0.0 if kind == "tall_grass" else r + dc.detour_clearance
        if kind == "mud" and dc.mud_entry is not None:
            target = max(_mud_edge(world, route[i], x, y) - dc.mud_entry, 0.0)
            entering = (x, y, r + 0.5) if dc.mud_entry > 0 else None
        depth = float(np.hypot(*toward)) - target
        half = round(max(dc.detour_half_length, 1.5 * depth) / spacing)
        bump = _bump(n, i, half)
        window = bump > 0
        if (taken & window).any():
            return False
        for _ in range(6):  # the landmark seldom lies exactly along the normal
            trial = route + normals * (offsets + side * depth * bump)[:, None]
            short = target - float(np.min(np.hypot(trial[window, 0] - x, trial[window, 1] - y)))
            if short <= 0.02:
                break
            depth -= short
        if depth < dc.detour_clearance:  # the route passes close enough already
            return False
        for scale in (1.0, 0.85, 0.7, 0.55, 0.4):
            trial = route + normals * (offsets + side * scale * depth * bump)[:, None]
            if valid(trial[window], x, y, window):
                offsets = offsets + side * scale * depth * bump
                taken = taken | window
                return True
        return False

    candidates = []
    for kind, x, y, r in landmarks_of(world, kinds):
        d = np.hypot(route[:, 0] - x, route[:, 1] - y)
        i = int(np.argmin(d))
        gap = float(d[i]) - r
        entered = kind == "mud" and dc.mud_entry is not None  # however close the route passes
        if (entered or dc.detour_clearance < gap) and gap <= dc.detour_range:
            candidates.append((gap, i, kind, x, y, r, d))
    # ground the robot cannot cross (mud, water) first, then the nearest
    candidates.sort(key=lambda c: (c[2] not in ("mud", "water"), c[0]))
    step = max(1, round(dc.detour_half_length / spacing))
    for _, i, kind, x, y, r, d in candidates:
        # from the nearest route point, else from points a half-length before or after it
        for k in (0, -1, 1, -2, 2):
            j = (i + k * step) % n
            if float(d[j]) - r <= dc.detour_range and detour(j, kind, x, y, r):
                break
    out = route + normals * offsets[:, None]
    return resample_polyline(out, spacing, closed=True)


def _spur(
    world: World, base: NDArray[np.float64], target: tuple[float, float], dc: DemoConfig,
    spacing: float,
) -> tuple[NDArray[np.float64], int] | None:  # fmt: skip
    """A straight walk from ``base`` toward ``target`` ``(x, y)``: its points ``(K, 2)`` and the
    one to hold at, ``dc.glance_clearance`` short of the shore (the first mud or water on the
    way). With ``dc.glance_entry`` set, the walk goes on that far past the shore (wading in),
    else it ends at the hold. ``None`` where the walk to the hold is longer than
    ``dc.glance_range``, leaves the world, passes within ``dc.detour_clearance`` of a blocking
    object, or holds in tall grass (which would hide the view)."""
    toward = np.array(target) - base
    dist = float(np.hypot(*toward))
    line = base + np.linspace(0.0, 1.0, max(2, int(dist / 0.05) + 1))[:, None] * toward
    wet = np.flatnonzero(np.isin(world.class_at(line[:, 0], line[:, 1]), _KEEP_OFF))
    if len(wet) == 0:
        return None
    shore = float(np.hypot(*(line[wet[0]] - base)))
    hold = shore - dc.glance_clearance
    if not spacing <= hold <= dc.glance_range:
        return None
    end = hold if dc.glance_entry is None else max(hold, shore + dc.glance_entry)
    steps = np.arange(1, int(end / spacing) + 1) * spacing
    pts = base + (steps / dist)[:, None] * toward
    dry = pts[steps <= hold]
    if not np.all(np.abs(pts) < 0.5 * world.size - 2.0):
        return None
    for o in world.objects:
        if o.kind in BLOCKING_KINDS:
            edge = _EDGE.get(o.kind, 1.0) * o.radius + dc.detour_clearance
            if np.min(np.hypot(pts[:, 0] - o.x, pts[:, 1] - o.y)) < edge:
                return None
    around = dry[-1] + np.linspace(-1.0, 0.5, 7)[:, None] * (toward / dist)
    if (world.class_at(around[:, 0], around[:, 1]) == TerrainClass.TALL_GRASS).any():
        return None
    return pts, len(dry) - 1


def demonstration_glances(
    world: World, route: NDArray[np.float64], dc: DemoConfig, reach: float | None = None
) -> tuple[NDArray[np.float64], list[Glance]]:
    """``route`` with the operator's glances: for every landmark of ``dc.glance_kinds`` (in that
    order: the first kinds take the route first), up to
    ``dc.glances_per_landmark`` straight spurs from the route points nearest to it (at least a
    third of the route apart; ``dc.glance_start`` ``first``: the first such points along the
    route instead) that walk toward its centre (see :func:`_spur`) and back; returns
    the route with the spurs and a :class:`Glance` at each spur's hold point,
    ``dc.glance_clearance`` short of the shore, facing the landmark's centre for
    ``dc.glance_hold`` seconds (wading to the spur's end after it, with ``dc.glance_entry``).
    With ``reach``, m, only route points within that distance of the route's start leave."""
    route = np.asarray(route, dtype=np.float64)
    n = len(route)
    steps = np.linalg.norm(np.diff(route, axis=0), axis=1)
    spacing = float(np.mean(steps))
    reached = np.r_[0.0, np.cumsum(steps)] <= (np.inf if reach is None else reach)
    spurs: dict[int, tuple[NDArray[np.float64], int, tuple[float, float]]] = {}
    landmarks = landmarks_of(world, set(dc.glance_kinds))
    landmarks.sort(key=lambda lm: dc.glance_kinds.index(lm[0]))  # in the order of the kinds
    for _, x, y, r in landmarks:
        chosen = 0
        gap = np.hypot(route[:, 0] - x, route[:, 1] - y) - r
        near = np.flatnonzero(reached & (gap <= dc.glance_range))  # along the route
        order = near if dc.glance_start == "first" else near[np.argsort(gap[near], kind="stable")]
        for i in order:
            if chosen >= dc.glances_per_landmark:
                break
            if any(min(abs(int(i) - j), n - abs(int(i) - j)) < n / 3 for j in spurs):
                continue
            spur = _spur(world, route[i], (x, y), dc, spacing)
            if spur is not None:
                spurs[int(i)] = (*spur, (x, y))
                chosen += 1
    parts, glances, start, size = [], [], 0, 0
    for i in sorted(spurs):
        pts, hold, target = spurs[i]
        parts += [route[start : i + 1], pts, pts[::-1][1:]]
        size += i + 1 - start
        wade = size + len(pts) - 1 if len(pts) - 1 > hold else None
        glances.append(Glance(size + hold, target, dc.glance_hold, wade_to=wade))
        size += 2 * len(pts) - 1
        start = i + 1
    parts.append(route[start:])
    return np.vstack(parts), glances


def demonstration_operator(world: World, cfg: WVNConfig) -> DemonstrationOperator:
    """The operator of ``wvn demo`` in ``world``: :func:`demonstration_route` with the spurs of
    its :func:`demonstration_glances`, at ``cfg.sim``'s speed, lookahead and yaw-rate limit."""
    sc = cfg.sim
    dc = cfg.demo
    reach = None if dc.glance_reach is None else dc.glance_reach * sc.demo_speed * sc.demo_duration
    route, glances = demonstration_glances(world, demonstration_route(world, dc), dc, reach)
    return DemonstrationOperator(route, sc.demo_speed, sc.lookahead, sc.max_yaw_rate, glances)


def predict_view(pipe: WVNPipeline, ex: ExtractedFeatures) -> ViewPrediction:
    """Per-segment traversability and confidence of featurised view ``ex`` with the current model
    (the learner's published snapshot; safe while it trains in its thread)."""
    out = pipe.learner.predict(pipe.extractor.normalize(ex.features))
    return ViewPrediction(
        traversability=out.traversability.float().cpu().numpy(),
        confidence=out.confidence.float().cpu().numpy(),
        threshold=float(out.threshold),
    )


def to_pixels(
    values: NDArray[np.float32], segments: torch.Tensor, size: tuple[int, int]
) -> FloatArray:
    """Per-segment ``values`` ``(n,)`` painted on ``segments`` ``(h, w)`` and resized (bilinear, as
    :class:`~wvn.pipeline.Prediction`) to ``size = (H, W)``: ``(H, W)`` float32."""
    dense: FloatArray = (
        segments_to_pixels(torch.from_numpy(values), segments).numpy().astype(np.float32)
    )
    if dense.shape == size:
        return dense
    out = cv2.resize(dense, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
    return np.asarray(out, dtype=np.float32)


def score_views(
    traversability: Sequence[FloatArray],
    masks: Sequence[NDArray[np.bool_]],
    gts: Sequence[NDArray[np.uint8]],
) -> ViewScores:
    """Pooled pixel accuracy and AUROCs of per-view traversability ``(H, W)`` and traversable
    masks ``(H, W)`` against ground truth ``(H, W)`` (1 / 0 / 255 unknown).

    Accuracy counts agreeing known pixels over all known pixels of all views; the AUROCs rank all
    known pixels of all views (``auroc_lower_half``: those in rows ``>= H // 2``); ``nan`` where a
    class is missing.
    """
    correct = known = 0
    per_view = []
    scores, labels, lower_s, lower_l = [], [], [], []
    for trav, mask, gt in zip(traversability, masks, gts, strict=True):
        valid = gt != GT_UNKNOWN
        truth = gt == GT_TRAVERSABLE
        c = int(((mask == truth) & valid).sum())
        n = int(valid.sum())
        correct += c
        known += n
        per_view.append(c / n if n else float("nan"))
        scores.append(trav[valid])
        labels.append(truth[valid])
        half = gt.shape[0] // 2
        lv = valid[half:]
        lower_s.append(trav[half:][lv])
        lower_l.append(truth[half:][lv])
    acc = correct / known if known else float("nan")
    if not labels:
        return ViewScores(acc, float("nan"), float("nan"), ())
    return ViewScores(
        pixel_accuracy=float(acc),
        auroc=auroc(np.concatenate(scores), np.concatenate(labels)),
        auroc_lower_half=auroc(np.concatenate(lower_s), np.concatenate(lower_l)),
        per_view_accuracy=tuple(per_view),
    )


def horizon_accuracy(gts: Sequence[NDArray[np.uint8]], row: float) -> float:
    """Pooled pixel accuracy of :func:`horizon_baseline` at ``row`` on ground truth ``(H, W)``."""
    correct = known = 0
    for gt in gts:
        pred = horizon_baseline(gt.shape[0], gt.shape[1], row)
        valid = gt != GT_UNKNOWN
        correct += int(((pred == gt) & valid).sum())
        known += int(valid.sum())
    return correct / known if known else float("nan")


def _plot_loss(ax: Axes, x: NDArray[Any], values: Sequence[float], **style: Any) -> None:
    """Raw loss (faint) and its running mean (labelled) against learning steps."""
    v = np.asarray(values, dtype=np.float64)
    ax.plot(x[: len(v)], v, lw=0.6, alpha=0.3, color=style.get("color"))
    k = max(1, len(v) // 40)  # running mean for a readable trend
    smooth = np.convolve(v, np.ones(k) / k, mode="valid")
    ax.plot(x[k - 1 : len(v)], smooth, lw=1.6, **style)


def _plain_log_labels(ax: Axes) -> None:
    """Log-axis tick labels as plain numbers (0.5, not 5 x 10^-1); the minor ticks are labelled
    only when the axis spans less than about a decade (else they would crowd)."""

    def minor(v: float, _pos: int | None) -> str:
        lo, hi = ax.get_ylim()
        return f"{v:.2g}" if lo > 0 and hi / lo < 10**1.2 else ""

    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(minor))


def learning_curve_figure(
    steps: Sequence[int],
    losses: Mapping[str, Sequence[float]],
    evals: Sequence[EvalPoint],
    baseline: float | None = None,
    title: str = "",
) -> Figure:
    """The learning curve: the total loss (left), its weighted terms (middle, when there are
    any) and the held-out scores with the horizon baseline (right), all against learning steps."""
    terms = {k: v for k, v in losses.items() if k != "total" and len(v)}
    n = 3 if terms else 2
    fig = Figure(figsize=(4.2 * n, 3.9), dpi=100, layout="constrained")
    axes = fig.subplots(1, n)
    x = np.asarray(steps)
    ax_t, ax_a = axes[0], axes[-1]
    if len(losses.get("total", [])):
        _plot_loss(ax_t, x, losses["total"], color="black", label="total loss (running mean)")
    ax_t.set_title("training loss: total")
    for ax in axes[:-1]:
        ax.set_xlabel("learning step (optimiser updates)")
        ax.set_ylabel("loss (unitless, log scale)")
        ax.set_yscale("log")
        _plain_log_labels(ax)
        ax.grid(alpha=0.3, which="both")
    if terms:
        for (name, v), ls in zip(terms.items(), ["-", "--", ":", "-."], strict=False):
            _plot_loss(axes[1], x, v, ls=ls, label=f"{name} (running mean)")
        axes[1].set_title("training loss: weighted terms")
        axes[1].legend(fontsize=8)
    ax_t.legend(fontsize=8)
    es = [e.step for e in evals]
    ax_a.plot(es, [e.pixel_accuracy for e in evals], "o-", ms=3, label="pixel accuracy")
    ax_a.plot(es, [e.auroc for e in evals], "s-", ms=3, label="AUROC")
    ax_a.plot(es, [e.auroc_lower_half for e in evals], "^-", ms=3, label="AUROC, lower image half")
    if baseline is not None:
        ax_a.axhline(baseline, ls="--", color="grey", label="horizon baseline: pixel accuracy")
    ax_a.set_xlabel("learning step (optimiser updates)")
    ax_a.set_ylabel("score (fraction, 0..1)")
    ax_a.set_ylim(0.0, 1.0)
    ax_a.set_title("held-out views")
    ax_a.grid(alpha=0.3)
    ax_a.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def plot_learning_curve(
    path: str | Path,
    steps: Sequence[int],
    losses: Mapping[str, Sequence[float]],
    evals: Sequence[EvalPoint],
    baseline: float | None = None,
    title: str = "",
) -> None:
    """Write :func:`learning_curve_figure` as a PNG."""
    save_figure(learning_curve_figure(steps, losses, evals, baseline, title), path)


def _overlay(
    views: Sequence[HeldOutView], preds: Sequence[ViewPrediction], step: int
) -> NDArray[np.uint8]:
    """The held-out views' overlay figure at learning ``step`` (one row per view) as RGB."""
    rows = []
    for v, p in zip(views, preds, strict=True):
        size = v.gt.shape
        trav = to_pixels(p.traversability, v.extracted.segments, size)
        conf = to_pixels(p.confidence, v.extracted.segments, size)
        rows.append(OverlayView(v.rgb, trav, conf, v.gt, threshold=p.threshold))
    return figure_to_rgb(overlay_figure(rows, f"held-out views after learning step {step}"))


class _Evaluator:
    """Scores the held-out views and keeps what the curve, the overlays and the diagnosis need."""

    def __init__(self, pipe: WVNPipeline, views: Sequence[HeldOutView], n_overlay: int) -> None:
        self.pipe = pipe
        self.views = list(views)
        self.n_overlay = n_overlay
        self.points: list[EvalPoint] = []
        self.overlay_preds: list[list[ViewPrediction]] = []
        self.last: ViewScores | None = None
        self.last_preds: list[ViewPrediction] = []
        self.last_pixels: tuple[list[FloatArray], list[NDArray[np.bool_]]] = ([], [])

    def __call__(self, t: float, progress: bool = False) -> EvalPoint:
        """Score the current model at simulated time ``t`` (``progress``: a bar over the views)."""
        step = self.pipe.learner.steps
        preds: list[ViewPrediction] = []
        travs: list[FloatArray] = []
        masks: list[NDArray[np.bool_]] = []
        desc = f"wvn demo: evaluating on {len(self.views)} held-out views"
        for v in _view_bar(self.views, desc, progress):
            p = predict_view(self.pipe, v.extracted)
            trav = to_pixels(p.traversability, v.extracted.segments, v.gt.shape)
            preds.append(p)
            travs.append(trav)
            masks.append(trav >= p.threshold)
        self.last = score_views(travs, masks, [v.gt for v in self.views])
        self.last_preds, self.last_pixels = preds, (travs, masks)
        point = EvalPoint(
            step=step,
            t=t,
            pixel_accuracy=self.last.pixel_accuracy,
            auroc=self.last.auroc,
            auroc_lower_half=self.last.auroc_lower_half,
            threshold=self.pipe.learner.threshold,
        )
        self.points.append(point)
        self.overlay_preds.append(preds[: self.n_overlay])
        return point

    def diagnosis(self) -> dict[str, Any]:
        """The last evaluation's per-class scores and accuracy at the best threshold (an oracle
        chosen on these views: diagnosis only)."""
        travs, masks = self.last_pixels
        gts = [v.gt for v in self.views]
        known = [g != GT_UNKNOWN for g in gts]
        scores = [t[k] for t, k in zip(travs, known, strict=True)]
        labels = [g[k] == GT_TRAVERSABLE for g, k in zip(gts, known, strict=True)]
        best, thr = best_threshold_accuracy(
            np.concatenate(scores) if scores else np.zeros(0),
            np.concatenate(labels) if labels else np.zeros(0, bool),
        )
        confs = [
            to_pixels(p.confidence, v.extracted.segments, v.gt.shape)
            for v, p in zip(self.views, self.last_preds, strict=True)
        ]
        classes = [
            v.classes if v.classes is not None else np.full(v.gt.shape, 255, np.uint8)
            for v in self.views
        ]
        return {
            "pixel_accuracy_best_threshold": finite_or_none(best),
            "best_threshold": finite_or_none(thr),
            "per_class": per_class_scores(
                classes, travs, masks, gts, confs, thr if np.isfinite(thr) else None
            ),
        }


_V = TypeVar("_V")


def _view_bar(views: Sequence[_V], desc: str, progress: bool) -> Iterable[_V]:
    """``views``, counted by a tqdm bar on stderr in held-out views (none without ``progress``
    or without views)."""
    from tqdm import tqdm

    shown = progress and len(views) > 0
    return tqdm(views, desc=desc, unit="view", disable=not shown, dynamic_ncols=True)


def _held_out(
    sim: Simulator, world: World, pipe: WVNPipeline, progress: bool = False
) -> list[HeldOutView]:
    """Render and featurise the held-out views of ``world`` (``progress``: a bar over them)."""
    views = []
    poses = held_out_views(world, sim.cfg.robot.base_to_ground)
    for T in _view_bar(poses, f"wvn demo: rendering {len(poses)} held-out views", progress):
        frame = sim.render_from(T)
        views.append(
            HeldOutView(
                rgb=frame.rgb,
                gt=frame.gt,
                extracted=pipe.extractor(frame.rgb),
                classes=frame.classes,
            )
        )
    return views


def _path_length(points: Sequence[NDArray[np.float64]], closed: bool = False) -> float:
    """Length, m, of a polyline of ``(2,)`` points (closed: back to the first)."""
    if len(points) < 2:
        return 0.0
    p = np.asarray(points, dtype=np.float64)
    if closed:
        p = np.vstack([p, p[:1]])
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


@dataclass
class _Record:
    """What the demonstration loop collected."""

    results: list[StepResult] = dataclasses.field(default_factory=list)
    demo_gts: list[NDArray[np.uint8]] = dataclasses.field(default_factory=list)
    trajectory: list[NDArray[np.float64]] = dataclasses.field(default_factory=list)
    ground: GroundScoreLog = dataclasses.field(default_factory=GroundScoreLog)
    supervision: SupervisionLog = dataclasses.field(default_factory=SupervisionLog)
    frames: int = 0
    t: float = 0.0


def _learn_sync(pipe: WVNPipeline, dc: DemoConfig, rec: _Record, evaluate: _Evaluator) -> None:
    """``dc.steps_per_frame`` learning steps in this thread, evaluating every ``eval_every``."""
    for _ in range(dc.steps_per_frame):
        r = pipe.learner.step()
        if r is None:
            break
        rec.results.append(r)
        last = evaluate.points[-1].step if evaluate.points else 0
        if r.step >= last + dc.eval_every:
            evaluate(rec.t)


def _on_frame(
    pipe: WVNPipeline,
    dc: DemoConfig,
    rec: _Record,
    evaluate: _Evaluator,
    frame: Frame,
    T_world_base: NDArray[np.float64],
    outputs: Outputs | None = None,
    extracted: ExtractedFeatures | None = None,
) -> None:
    """Feed one camera frame (odometry pose ``T_world_base``; its features if already
    ``extracted``), then learn or evaluate; the prediction and the graphs go to the live view
    (``outputs``)."""
    res = pipe.add_image(
        rec.t, frame.rgb, frame.camera, T_world_base, depth=frame.depth, extracted=extracted
    )
    if outputs:
        outputs.image(rec.t, 0, frame.rgb, res.prediction, frame.camera, T_world_base)
        if outputs.graphs_due(rec.t):
            outputs.graphs(rec.t, graph_view(pipe, pipe.cfg))
    if res.mission_node is not None and res.mission_node.segments is not None:
        rec.supervision.add(res.mission_node, frame.classes)
    rec.demo_gts.append(frame.gt)
    rec.frames += 1
    if dc.learning == "sync":
        _learn_sync(pipe, dc, rec, evaluate)
    elif pipe.learner.steps >= evaluate.points[-1].step + dc.eval_every:
        evaluate(rec.t)


_BAR = (
    "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} simulated s "
    "[{elapsed}<{remaining}{postfix}]"
)
"""Progress bar layout of the demonstration: simulated seconds (the bar counts control ticks)."""


def _demonstrate(
    sim: Simulator,
    pipe: WVNPipeline,
    operator: DemonstrationOperator,
    evaluate: _Evaluator,
    progress: bool,
    outputs: Outputs | None = None,
) -> _Record:
    """Drive the demonstration, feeding the pipeline and learning beside it (``demo.learning``);
    the untrained model is evaluated first, the final one is not. ``outputs``: the live view."""
    from tqdm import tqdm

    cfg = sim.cfg
    dc, sc = cfg.demo, cfg.sim
    rec = _Record()
    command = np.zeros(3)  # the command in force while the measured velocity was reached
    bar = tqdm(  # counts control ticks, shown as simulated seconds
        total=round(sc.demo_duration * sc.control_rate),
        disable=not progress,
        desc=f"wvn demo {sc.world}/{sc.seed}",
        unit_scale=1.0 / sc.control_rate,
        bar_format=_BAR,
        dynamic_ncols=True,
    )
    if dc.learning == "thread":
        pipe.start_learning()
    evaluate(rec.t)  # the untrained model
    samples = demonstrate(sim, operator, sc.demo_duration)
    for tick in look_ahead(samples, sim, pipe.extract if dc.prefetch_features else None):
        sample = tick.sample
        rec.t = t = sample.t
        score = pipe.add_proprioception(t, sample.T_world_base, sample.twist, command)
        if outputs:
            outputs.score(t, score)
        rec.ground.add(
            tick.ground_class,
            score,
            float(np.hypot(*command[:2])),
            float(np.hypot(*sample.twist[:2])),
        )
        command = sample.command
        rec.trajectory.append(sample.T_world_base[:2, 3].copy())
        if sample.frame is not None:
            extracted = None if tick.features is None else tick.features.result()
            _on_frame(
                pipe, dc, rec, evaluate, sample.frame, sample.T_world_base, outputs, extracted
            )
            if evaluate.last is not None:
                bar.set_postfix_str(
                    f"learning steps={pipe.learner.steps}, held-out pixel acc="
                    f"{evaluate.last.pixel_accuracy:.3f}",
                    refresh=False,
                )
        bar.update(1)
    if dc.learning == "thread":
        pipe.stop_learning()
        if pipe.learner.error is not None:
            raise pipe.learner.error
    bar.close()
    return rec


@dataclass(frozen=True)
class Teaching:
    """What a demonstration taught (:func:`teach`)."""

    held_out: ViewScores
    """Scores of the final model on the world's held-out views."""
    learning_steps: int
    frames: int
    trajectory: NDArray[np.float64]
    """``(N, 2)`` odometry positions of the demonstration, m."""


def teach(sim: Simulator, pipe: WVNPipeline, progress: bool = True) -> Teaching:
    """Run ``wvn demo``'s demonstration in ``sim`` from its current state with online learning
    into ``pipe`` (``demo.learning``; the learner is stopped after it), score the final model on
    the held-out views, and write nothing: the teaching phase of ``wvn nav``."""
    cfg = sim.cfg
    evaluate = _Evaluator(pipe, _held_out(sim, sim.world, pipe, progress), 0)
    rec = _demonstrate(sim, pipe, demonstration_operator(sim.world, cfg), evaluate, progress)
    evaluate(rec.t + 1.0 / cfg.sim.control_rate, progress)
    assert evaluate.last is not None
    return Teaching(
        held_out=evaluate.last,
        learning_steps=pipe.learner.steps,
        frames=rec.frames,
        trajectory=np.asarray(rec.trajectory, dtype=np.float64).reshape(-1, 2),
    )


def _losses(
    cfg: WVNConfig, pipe: WVNPipeline, rec: _Record
) -> tuple[list[int], dict[str, list[float]]]:
    """Learning steps and the losses at each (their weighted terms in ``sync`` mode)."""
    if cfg.demo.learning == "sync":
        results = rec.results
        return [r.step for r in results], {
            "total": [r.loss for r in results],
            "w_trav L_trav": [cfg.learning.w_trav * r.trav for r in results],
            "w_reco L_reco": [cfg.learning.w_reco * r.reco for r in results],
        }
    history = pipe.learner.history  # the last learning.max_history steps
    first = pipe.learner.steps - len(history) + 1
    return list(range(first, first + len(history))), {"total": history}


def _overlay_picks(dc: DemoConfig, evaluate: _Evaluator) -> list[int]:
    """Indices of the ``dc.n_overlays`` evaluation points, spread over the run, drawn as overlays
    (none without overlays or held-out views)."""
    if dc.n_overlays <= 0 or dc.overlay_views <= 0 or not evaluate.views:
        return []
    spread = np.linspace(0, len(evaluate.points) - 1, dc.n_overlays).round().astype(int)
    return [int(i) for i in np.unique(spread)]


def _write_overlays(
    out: Path, dc: DemoConfig, evaluate: _Evaluator, written: Callable[[str], None]
) -> list[str]:
    """Overlay PNGs at the evaluation points of :func:`_overlay_picks`; their names, each also
    passed to ``written`` once on disk."""
    views = evaluate.views[: dc.overlay_views]
    names = []
    for i in _overlay_picks(dc, evaluate):
        step = evaluate.points[i].step
        name = f"overlay_step{step:05d}.png"
        write_png(out / name, _overlay(views, evaluate.overlay_preds[i], step))
        written(name)
        names.append(name)
    return names


def _metrics(
    cfg: WVNConfig,
    sim: Simulator,
    pipe: WVNPipeline,
    rec: _Record,
    evaluate: _Evaluator,
    route: NDArray[np.float64],
) -> dict[str, Any]:
    """The contents of ``metrics.json`` (``overlays`` and ``wall_seconds`` are added later)."""
    sc = cfg.sim
    final = evaluate.last
    assert final is not None
    gts = [v.gt for v in evaluate.views]
    row = best_horizon_row(rec.demo_gts) if rec.demo_gts else horizon_row(sim.camera)
    geometric = horizon_row(sim.camera)
    diagnosis = evaluate.diagnosis()
    return {
        "world": sc.world,
        "seed": sc.seed,
        "pixel_accuracy": finite_or_none(final.pixel_accuracy),
        "pixel_accuracy_best_threshold": diagnosis["pixel_accuracy_best_threshold"],
        "best_threshold": diagnosis["best_threshold"],
        "auroc": finite_or_none(final.auroc),
        "auroc_lower_half": finite_or_none(final.auroc_lower_half),
        "horizon_baseline_accuracy": finite_or_none(horizon_accuracy(gts, row)),
        "horizon_baseline_row": row,
        "horizon_geometric_row": geometric,
        "horizon_geometric_accuracy": finite_or_none(horizon_accuracy(gts, geometric)),
        "threshold": float(pipe.learner.threshold),
        "per_class": diagnosis["per_class"],
        "supervision_by_class": rec.supervision.summary(),
        "score_by_ground_class": rec.ground.summary(1.0 / sc.control_rate),
        "learning_steps": pipe.learner.steps,
        "learning": cfg.demo.learning,
        "demo_seconds": sc.demo_duration,
        "frames": rec.frames,
        "mission_nodes": len(pipe.mission_graph),
        "supervised_mission_nodes": sum(1 for n in pipe.mission_graph.nodes() if n.supervised),
        "held_out_views": len(evaluate.views),
        "per_view_accuracy": [finite_or_none(a) for a in final.per_view_accuracy],
        "image_size": [sc.image_height, sc.image_width],
        "backbone": cfg.backbone.name,
        "input_size": list(cfg.backbone.input_size),
        "distance_driven_m": _path_length(rec.trajectory),
        "route_length_m": _path_length(list(route), closed=True),
    }


def _file_bar(out: Path, total: int, progress: bool) -> Any:
    """A tqdm bar on stderr counting the files written to ``out`` (hidden without ``progress``);
    a context manager, as tqdm's bars are."""
    from tqdm import tqdm

    desc = f"wvn demo: writing {out}"
    return tqdm(total=total, desc=desc, unit="file", disable=not progress, dynamic_ncols=True)


def _counter(bar: Any) -> Callable[[str], None]:
    """A ``written(name)`` callback that advances ``bar`` by one file, naming it."""

    def written(name: str) -> None:
        bar.set_postfix_str(name, refresh=False)
        bar.update(1)

    return written


def _write_outputs(
    out: Path,
    cfg: WVNConfig,
    sim: Simulator,
    pipe: WVNPipeline,
    rec: _Record,
    evaluate: _Evaluator,
    written: Callable[[str], None],
) -> list[str]:
    """Learning curve, overlays, world map, checkpoint and ``curve.json``; the overlays' names.
    Each file's name goes to ``written`` once it is on disk (``len(_overlay_picks(...)) + 4``
    in all)."""
    sc = cfg.sim
    steps, losses = _losses(cfg, pipe, rec)
    row = best_horizon_row(rec.demo_gts) if rec.demo_gts else horizon_row(sim.camera)
    baseline = horizon_accuracy([v.gt for v in evaluate.views], row)
    title = (
        f"{sc.world} seed {sc.seed}: {sc.demo_duration:g} s demonstration, "
        f"{cfg.backbone.name} {cfg.backbone.input_size[0]}x{cfg.backbone.input_size[1]}"
    )
    plot_learning_curve(out / "learning_curve.png", steps, losses, evaluate.points, baseline, title)
    written("learning_curve.png")
    overlays = _write_overlays(out, cfg.demo, evaluate, written)
    traj = np.asarray(rec.trajectory) if rec.trajectory else None
    write_world_map(out / "world_map.png", sim.world, trajectory=traj)
    written("world_map.png")
    pipe.save(out / "checkpoint.pt")
    written("checkpoint.pt")
    curve = {
        "evaluations": [dataclasses.asdict(p) for p in evaluate.points],
        "steps": steps,
        "losses": losses,
    }
    (out / "curve.json").write_text(json.dumps(curve, allow_nan=True))
    written("curve.json")
    return overlays


def run_demo(
    cfg: WVNConfig | None = None,
    world: str | None = None,
    seed: int | None = None,
    out_dir: str | Path = "out/demo",
    progress: bool = True,
) -> dict[str, Any]:
    """Build the world, drive the demonstration while the loop learns online, evaluate, and write
    the results under ``out_dir``.

    Args:
        cfg: configuration (``sim``, ``demo`` and the core's sections); default :class:`WVNConfig`.
        world: world preset; ``None`` takes ``cfg.sim.world``.
        seed: world seed (layout, textures, odometry noise); ``None`` takes ``cfg.sim.seed``.
        out_dir: output folder (created).
        progress: tqdm progress bars on stderr: the held-out views rendered, the
            demonstration, the final evaluation over the held-out views, the files written.

    Returns:
        The metrics written to ``out_dir/metrics.json``. Beside the scores of the module's
        docstring: ``pixel_accuracy_best_threshold`` (and ``best_threshold``), the accuracy at the
        threshold that maximises it on the held-out views themselves (an oracle, for diagnosis
        only: how much a better threshold rule could give); ``per_class``, per terrain class of
        the held-out views (:func:`~wvn.sim.diagnostics.per_class_scores`); ``supervision_by_class``
        (the labels the mission nodes got, per class) and ``score_by_ground_class`` (the score
        while the robot stood on each class).

    Raises:
        InputError: unknown world preset; ``out_dir`` is a file or cannot be created.
        RenderError: no offscreen OpenGL backend.
    """
    wall0 = time.perf_counter()
    cfg = demo_config(cfg or WVNConfig(), world, seed)
    sc = cfg.sim
    out = check_output_folder(out_dir)
    wld = build_world(sc.world, sc.seed, sc)
    prepare_output(out)
    sim = Simulator(wld, cfg)
    pipe = WVNPipeline(cfg)
    outputs = Outputs()
    try:
        evaluate = _Evaluator(pipe, _held_out(sim, wld, pipe, progress), cfg.demo.overlay_views)
        operator = demonstration_operator(wld, cfg)
        route = operator.route
        outputs = open_outputs(cfg, "wvn_demo")
        rec = _demonstrate(sim, pipe, operator, evaluate, progress, outputs)
        final = evaluate(rec.t + 1.0 / sc.control_rate, progress)
        if len(evaluate.points) > 1 and evaluate.points[-2].step == final.step:
            evaluate.points.pop(-2)
            evaluate.overlay_preds.pop(-2)
        metrics = _metrics(cfg, sim, pipe, rec, evaluate, route)
        n_files = len(_overlay_picks(cfg.demo, evaluate)) + 4
        with _file_bar(out, n_files, progress) as bar:
            metrics["overlays"] = _write_outputs(out, cfg, sim, pipe, rec, evaluate, _counter(bar))
        metrics["wall_seconds"] = time.perf_counter() - wall0
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        return metrics
    finally:
        outputs.close()
        if pipe.learner.running:
            pipe.stop_learning()
        sim.close()
