"""Figures of ``wvn nav``: the top-down map of a run and the strip of camera frames.

``topdown.png``, three panels over the region the robot visited, north up, in metres: (1) the
world's ground classes and objects with the dirt path, the demonstration, the driven path, the
goals (reached or not), collisions, interventions and where the planner began a recovery; (2)
the planner's layer as fused over the whole run (unknown cells grey; the planner's threshold
marked on the colour bar); (3) the signed distance field of that layer. ``camera_strip.png``:
frames of the closed loop, each above its predicted traversability with the learner's threshold
as a white contour and as a black mark on the colour bar. Every colour bar names its colour map
and what its ends mean.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colorbar import Colorbar
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from numpy.typing import NDArray

from wvn.eval.visualize import format_threshold, save_figure
from wvn.geometry import FloatArray
from wvn.mapping import LocalMap
from wvn.planning import planning_layer
from wvn.sim.nav import NavFrame, NavLoop
from wvn.sim.nav_tasks import Goal, Intervention
from wvn.sim.overview import draw_objects, ground_image, ground_legend

__all__ = ["camera_strip_figure", "topdown_figure", "write_camera_strip", "write_topdown"]

_SDF_RANGE = (-1.0, 3.0)
"""Signed distances shown, m (clipped beyond)."""
_TRAV_CMAP = "RdYlGn"
"""Colour map of traversability in both figures: red 0 .. green 1."""
_TRAV_LABEL = f"{_TRAV_CMAP}: 0 untraversable .. 1 traversable"
"""The first line of every traversability colour bar's label."""
_SDF_CMAP = "coolwarm_r"
"""Colour map of the signed distance field: red inside obstacles .. blue in the clear."""
_DEPTH_CMAP = "viridis_r"
"""Colour map of the depth in the camera strip: yellow near .. purple far."""
_DEPTH_RANGE = (0.0, 8.0)
"""Depths shown in the camera strip without a prediction, m (clipped beyond)."""


def _mark(bar: Colorbar, values: Sequence[float]) -> None:
    """Black lines across colour bar ``bar`` at ``values`` (in its data units)."""
    line = bar.ax.axhline if bar.orientation == "vertical" else bar.ax.axvline
    for v in values:
        line(v, color="black", lw=2.0)


def _thresholds(values: Sequence[float]) -> str:
    """Thresholds for a label, as printed: each distinct one (up to three), else their range."""
    texts = list(dict.fromkeys(format_threshold(v) for v in sorted(values)))
    return ", ".join(texts) if len(texts) <= 3 else f"{texts[0]} to {texts[-1]}"


def _extent(m: LocalMap) -> tuple[float, float, float, float]:
    xs, ys = m.cell_centers()
    h = m.resolution / 2
    return (float(xs[0] - h), float(xs[-1] + h), float(ys[0] - h), float(ys[-1] + h))


def _bounds(points: FloatArray, margin: float, half: float) -> tuple[float, float, float, float]:
    """Square view ``(x0, x1, y0, y1)`` around finite ``points`` ``(N, 2)``, within the world."""
    p = points[np.all(np.isfinite(points), axis=1)]
    lo, hi = p.min(axis=0) - margin, p.max(axis=0) + margin
    side = float(max(hi - lo))
    c = (lo + hi) / 2
    x0, y0 = np.clip(c - side / 2, -half, half)
    x1, y1 = np.clip(c + side / 2, -half, half)
    return float(x0), float(x1), float(y0), float(y1)


def _tracks(ax: Axes, loop: NavLoop, demo: FloatArray) -> None:
    traj = np.asarray(loop.trajectory)
    if len(demo) > 1:
        ax.plot(demo[:, 0], demo[:, 1], color="0.3", lw=0.8, ls="--", label="demonstration")
    ax.plot(traj[:, 0], traj[:, 1], color="red", lw=1.4, label="driven by the planner")
    s = traj[0]
    ax.plot(s[0], s[1], "o", color="white", mec="black", ms=6, label="start of the task")


def _events(
    ax: Axes,
    loop: NavLoop,
    goals: Sequence[Goal],
    reached: Sequence[bool],
    interventions: Sequence[Intervention],
) -> None:
    for k, (g, ok) in enumerate(zip(goals, reached, strict=True)):
        ax.plot(
            *g.xy,
            marker="*",
            ms=14,
            color="lime" if ok else "magenta",
            mec="black",
            label=("goal reached" if ok else "goal missed") if k == [*reached].index(ok) else None,
        )
        ax.annotate(
            str(k + 1),
            (float(g.xy[0]), float(g.xy[1])),
            xytext=(5, 5),
            textcoords="offset points",
            fontsize=9,
            color="white",
            weight="bold",
        )
    if loop.collision_xy:
        c = np.asarray(loop.collision_xy)
        ax.plot(c[:, 0], c[:, 1], "X", color="orange", mec="black", ms=9, label="collision")
    if interventions:
        p = np.asarray([i.xy for i in interventions])
        ax.plot(p[:, 0], p[:, 1], "P", color="cyan", mec="black", ms=9, label="intervention")
    if loop.recoveries:
        r = np.asarray([e.xy for e in loop.recoveries])
        ax.plot(r[:, 0], r[:, 1], "D", color="yellow", mec="black", ms=6, label="recovery")


def _world_panel(
    ax: Axes,
    loop: NavLoop,
    goals: Sequence[Goal],
    reached: Sequence[bool],
    interventions: Sequence[Intervention],
    demo: FloatArray,
) -> None:
    world = loop.sim.world
    half = world.size / 2
    ax.imshow(ground_image(world, 1024), extent=(-half, half, -half, half), interpolation="nearest")
    draw_objects(ax, world)
    path = world.layout.path
    if len(path):
        closed = np.vstack([path, path[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="white", lw=0.8, ls=":", label="dirt path axis")
    _tracks(ax, loop, demo)
    _events(ax, loop, goals, reached, interventions)
    ax.set_title("world (ground truth)")


def _layer_panel(ax: Axes, fig: Figure, loop: NavLoop, layer: str) -> None:
    m = loop.overview
    assert m is not None
    loop.overview_layers()
    cfg = loop.planner.cfg
    values = planning_layer(m, cfg)
    if cfg.novel_obstacles and cfg.layer == "traversability":
        layer = f"{layer} + {cfg.novel_layer} if unfamiliar"
    cmap = colormaps[_TRAV_CMAP].with_extremes(bad="0.55")
    im = ax.imshow(
        values.T,
        origin="lower",
        extent=_extent(m),
        cmap=cmap,
        vmin=0.0,
        vmax=1.0,
        interpolation="nearest",
    )
    t = loop.planner.cfg.threshold
    label = (
        f"{_TRAV_LABEL}\n{layer}; grey: never seen\n"
        f"black: planner threshold {format_threshold(t)} (below: an obstacle)"
    )
    _mark(fig.colorbar(im, ax=ax, shrink=0.7, label=label), [t])
    traj = np.asarray(loop.trajectory)
    ax.plot(traj[:, 0], traj[:, 1], color="black", lw=0.8)
    ax.set_title(f"fused map layer the planner used: {layer}")


def _sdf_panel(ax: Axes, fig: Figure, loop: NavLoop) -> None:
    m, sdf = loop.overview, loop.overview_sdf()
    assert m is not None and sdf is not None
    values = np.where(np.isnan(m.layers[loop.layer]), np.nan, np.clip(sdf.values, *_SDF_RANGE))
    im = ax.imshow(
        values.T,
        origin="lower",
        extent=_extent(m),
        cmap=colormaps[_SDF_CMAP].with_extremes(bad="0.55"),
        vmin=_SDF_RANGE[0],
        vmax=_SDF_RANGE[1],
        interpolation="nearest",
    )
    lo, hi = _SDF_RANGE
    label = (
        f"{_SDF_CMAP}: signed distance, m, {lo:g} in an obstacle .. {hi:g} clear (clipped)\n"
        "grey: never seen, an obstacle"
    )
    fig.colorbar(im, ax=ax, shrink=0.7, label=label)
    xs, ys = sdf.cell_centers()
    r = loop.planner.disc_radius
    ax.contour(xs, ys, sdf.values.T, levels=[r], colors="black", linewidths=0.6)
    traj = np.asarray(loop.trajectory)
    ax.plot(traj[:, 0], traj[:, 1], color="red", lw=0.8)
    n = len(loop.planner.disc_offsets)
    what = f"{n} footprint discs of {r:.2f} m" if n > 1 else f"robot radius {r:g} m"
    ax.set_title(f"SDF of that layer (black: {what})")


def _title(metrics: dict[str, Any]) -> str:
    head = (
        f"{metrics['world']} seed {metrics['seed']}, {metrics['method']}, task {metrics['task']}: "
    )
    if metrics["task"] == "goals":
        body = (
            f"{metrics['goals_reached']}/{metrics['goals']} goals reached, "
            f"{metrics['collisions']} collisions"
        )
    else:
        body = (
            f"{metrics['distance_m']:.0f} m, {metrics['interventions']} interventions, "
            f"{metrics['collisions']} collisions"
        )
    return head + body + f", {metrics['nav_sim_seconds']:.0f} s simulated"


def topdown_figure(
    loop: NavLoop,
    metrics: dict[str, Any],
    goals: Sequence[Goal],
    interventions: Sequence[Intervention],
    demo: FloatArray,
) -> Figure:
    """The three panels of the module's docstring, titled with the run's results."""
    reached = [bool(o["reached"]) for o in metrics.get("per_goal", [])]
    fig = Figure(figsize=(19.5, 7.4), dpi=90, layout="constrained")
    axes = fig.subplots(1, 3)
    _world_panel(axes[0], loop, goals, reached, interventions, demo)
    _layer_panel(axes[1], fig, loop, loop.layer)
    _sdf_panel(axes[2], fig, loop)
    pts = np.vstack([np.asarray(loop.trajectory), *[g.xy[None] for g in goals]])
    x0, x1, y0, y1 = _bounds(pts, 3.0, loop.sim.world.size / 2)
    for ax in axes:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, east)")
    axes[0].set_ylabel("y (m, north)")
    handles, _ = axes[0].get_legend_handles_labels()
    handles += ground_legend(loop.sim.world)
    axes[0].legend(
        handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.09), ncol=3, fontsize=8
    )
    fig.suptitle(_title(metrics))
    return fig


def write_topdown(
    path: str | Path,
    loop: NavLoop,
    metrics: dict[str, Any],
    goals: Sequence[Goal],
    interventions: Sequence[Intervention],
    demo: FloatArray,
) -> None:
    """Write :func:`topdown_figure` as a PNG."""
    save_figure(topdown_figure(loop, metrics, goals, interventions, demo), path)


def _pick(frames: Sequence[NavFrame], n: int) -> list[NavFrame]:
    if not frames or n <= 0:
        return []
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int))
    return [frames[i] for i in idx]


def _strip_colorbar(
    fig: Figure,
    row: list[Axes],
    trav: AxesImage | None,
    depth: AxesImage | None,
    thresholds: Sequence[float],
) -> None:
    """The camera strip's colour bar under its bottom ``row``: traversability with the learner's
    ``thresholds`` marked, or (no prediction at all) the depth."""
    if trav is not None:
        marks = _thresholds(thresholds)
        label = f"{_TRAV_LABEL}\nlearner's threshold {marks} (black marks; white contours)"
        _mark(fig.colorbar(trav, ax=row, location="bottom", shrink=0.8, label=label), thresholds)
    elif depth is not None:
        near, far = _DEPTH_RANGE
        label = f"{_DEPTH_CMAP}: depth, m, {near:g} near .. {far:g} far (overhangs cut)"
        fig.colorbar(depth, ax=row, location="bottom", shrink=0.8, label=label)


def camera_strip_figure(frames: Sequence[NavFrame], n: int) -> Figure:
    """``n`` frames spread over ``frames``: camera image above predicted traversability."""
    picked = _pick(frames, n)
    cols = max(1, len(picked))
    fig = Figure(figsize=(2.4 * cols + 1.2, 5.2), dpi=90, layout="constrained")
    axes: NDArray[Any] = np.asarray(fig.subplots(2, cols, squeeze=False))
    im = shown = None
    thresholds: set[float] = set()
    for k, f in enumerate(picked):
        axes[0, k].imshow(f.rgb)
        axes[0, k].set_title(f"t = {f.t:.0f} s", fontsize=9)
        if f.traversability is None or f.threshold is None:
            shown = axes[1, k].imshow(f.depth, cmap=_DEPTH_CMAP, vmin=0.0, vmax=_DEPTH_RANGE[1])
            axes[1, k].set_title("no prediction: the depth fused", fontsize=8)
            continue
        im = axes[1, k].imshow(f.traversability, cmap=_TRAV_CMAP, vmin=0.0, vmax=1.0)
        axes[1, k].contour(f.traversability, levels=[f.threshold], colors="white", linewidths=0.7)
        axes[1, k].set_title(f"threshold {format_threshold(f.threshold, 3)}", fontsize=8)
        thresholds.add(float(f.threshold))
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0, 0].set_ylabel("camera")
    axes[1, 0].set_ylabel("predicted traversability")
    _strip_colorbar(fig, axes[1, :].tolist(), im, shown, sorted(thresholds))
    title = (
        "closed loop: camera frames and WVN's prediction (white: learner's threshold)"
        if im is not None
        else "closed loop: camera frames and the depth the map fused"
    )
    fig.suptitle(textwrap.fill(title, width=round(10 * fig.get_figwidth())))  # ~10 chars/in
    return fig


def write_camera_strip(path: str | Path, frames: Sequence[NavFrame], n: int) -> None:
    """Write :func:`camera_strip_figure` as a PNG."""
    save_figure(camera_strip_figure(frames, n), path)
