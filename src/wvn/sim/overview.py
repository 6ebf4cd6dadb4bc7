"""A top-down map of a world: ground classes, objects, the demonstration route, held-out views.

Drawn from the layout alone (no rendering), north (+y) up, for reports and demo output.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.geometry import yaw_of
from wvn.sim.terrain import TerrainClass
from wvn.sim.textures import GROUND_COLOURS
from wvn.sim.worlds import World

__all__ = ["world_map", "world_map_figure", "write_world_map"]

_OBJECT_COLOURS = {
    "tree": (0.10, 0.35, 0.10),
    "fir": (0.05, 0.22, 0.12),
    "bush": (0.20, 0.42, 0.25),
    "rock": (0.55, 0.55, 0.55),
}
_WATER = (0.18, 0.35, 0.60)


def _colours() -> dict[int, tuple[float, float, float]]:
    return {**{int(c): rgb for c, rgb in GROUND_COLOURS.items()}, TerrainClass.WATER: _WATER}


def ground_image(world: World, size: int) -> NDArray[np.uint8]:
    """The ground classes in their base colours, ``(size, size, 3)`` RGB, north up."""
    colours = np.zeros((256, 3), dtype=np.float32)
    for cls, rgb in _colours().items():
        colours[cls] = rgb
    classes = cv2.resize(world.layout.class_map, (size, size), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(
        (np.flipud(colours[np.asarray(classes, dtype=np.intp)]) * 255).astype(np.uint8)
    )


def world_map(
    world: World,
    size: int = 512,
    trajectory: NDArray[np.float64] | None = None,
    views: Sequence[NDArray[np.float64]] | None = None,
) -> NDArray[np.uint8]:
    """Top-down map ``(size, size, 3)`` uint8 RGB of ``world``.

    Ground classes in their base colours (water blue), blocking objects as discs, the route in
    white, an optional driven ``trajectory`` ``(N, 2)`` in red, and ``views`` (``(4, 4)`` poses;
    default: the held-out views) as yellow arrows.

    Raises:
        InputError: ``size`` below 64.
    """
    if size < 64:
        raise InputError(f"map size must be at least 64 px, got {size}")
    img = ground_image(world, size)
    scale = size / world.size

    def px(x: float, y: float) -> tuple[int, int]:
        return int((x + world.size / 2) * scale), int((world.size / 2 - y) * scale)

    for o in world.objects:
        if o.kind in _OBJECT_COLOURS:
            r = o.radius * (5.0 if o.kind in ("tree", "fir") else 1.0)  # crowns, not trunks
            fill = tuple(int(255 * c) for c in _OBJECT_COLOURS[o.kind])
            cv2.circle(img, px(o.x, o.y), max(1, int(r * scale)), fill, -1, cv2.LINE_AA)
            if o.kind in ("tree", "fir"):
                cv2.circle(img, px(o.x, o.y), max(1, int(o.radius * scale)), (90, 60, 30), -1)

    def polyline(points: NDArray[np.float64], rgb: tuple[int, int, int], closed: bool) -> None:
        pts = np.array([px(x, y) for x, y in points], dtype=np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], closed, rgb, max(1, size // 256), cv2.LINE_AA)

    polyline(world.route, (255, 255, 255), True)
    if trajectory is not None and len(trajectory) > 1:
        polyline(np.asarray(trajectory)[:, :2], (220, 30, 30), False)
    for T in world.layout.held_out if views is None else views:
        x, y = T[0, 3], T[1, 3]
        yaw = yaw_of(T)
        tip = (x + 1.5 * np.cos(yaw), y + 1.5 * np.sin(yaw))
        cv2.arrowedLine(
            img, px(x, y), px(*tip), (250, 220, 0), max(1, size // 256), cv2.LINE_AA, 0, 0.4
        )
    start = world.start
    cv2.circle(img, px(start[0, 3], start[1, 3]), max(3, size // 80), (255, 255, 255), -1)
    return img


def draw_objects(ax: Axes, world: World) -> None:
    """Objects as discs (tree and fir crowns), one legend entry per kind present."""
    for kind, colour in _OBJECT_COLOURS.items():
        objs = [o for o in world.objects if o.kind == kind]
        for o in objs:
            r = o.radius * (5.0 if kind in ("tree", "fir") else 1.0)  # crowns, not trunks
            ax.add_patch(_disc((o.x, o.y), r, colour))
        if objs:
            ax.add_patch(_disc((np.nan, np.nan), 1.0, colour, f"{kind} ({len(objs)})"))


def _disc(xy: tuple[float, float], r: float, colour: tuple[float, ...], label: str = "") -> Circle:
    return Circle(xy, r, facecolor=colour, edgecolor="black", lw=0.3, label=label or None)


def ground_legend(world: World) -> list[Patch]:
    present = np.unique(world.layout.class_map)
    return [
        Patch(color=rgb, label=f"ground: {TerrainClass(c).name.lower().replace('_', ' ')}")
        for c, rgb in sorted(_colours().items())
        if c in present
    ]


def world_map_figure(
    world: World,
    trajectory: NDArray[np.float64] | None = None,
    views: Sequence[NDArray[np.float64]] | None = None,
    title: str = "",
) -> Figure:
    """A titled top-down map in metres: ground classes, objects by kind, the route, the driven
    ``trajectory`` and the held-out ``views`` (default: the world's), with a legend of each."""
    half = world.size / 2
    fig = Figure(figsize=(8.6, 5.4), dpi=100, layout="constrained")  # the map fills the height
    ax = fig.subplots()
    ax.imshow(ground_image(world, 512), extent=(-half, half, -half, half), interpolation="nearest")
    draw_objects(ax, world)
    route = np.vstack([world.route, world.route[:1]])
    ax.plot(route[:, 0], route[:, 1], color="white", lw=1.5, label="operator route (planned)")
    if trajectory is not None and len(trajectory) > 1:
        tr = np.asarray(trajectory)
        ax.plot(tr[:, 0], tr[:, 1], color="red", lw=1.2, label="driven trajectory")
    poses = np.asarray(world.layout.held_out if views is None else views).reshape(-1, 4, 4)
    if len(poses):
        yaw = np.array([yaw_of(T) for T in poses])
        ax.quiver(poses[:, 0, 3], poses[:, 1, 3], np.cos(yaw), np.sin(yaw), color="gold",
                  edgecolor="black", linewidth=0.4, scale=25, width=0.006,
                  label="held-out camera views (position, heading)")  # fmt: skip
    s = world.start
    ax.plot(s[0, 3], s[1, 3], "o", color="white", mec="black", ms=7, label="start")
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    handles, _ = ax.get_legend_handles_labels()
    fig.legend(handles=handles + ground_legend(world), loc="outside right upper", fontsize=8,
               facecolor="0.8", framealpha=1.0)  # fmt: skip
    ax.set_title(title or f"{world.preset} world, {world.size:g} m x {world.size:g} m, north up")
    return fig


def write_world_map(
    path: str | Path,
    world: World,
    trajectory: NDArray[np.float64] | None = None,
    views: Sequence[NDArray[np.float64]] | None = None,
    title: str = "",
) -> None:
    """Write :func:`world_map_figure` as a PNG (parent folders created)."""
    from wvn.eval.visualize import save_figure

    save_figure(world_map_figure(world, trajectory, views, title), path)
