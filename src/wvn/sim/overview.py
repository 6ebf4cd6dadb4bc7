"""A top-down map of a world: ground classes, objects, the demonstration route, held-out views.

Drawn from the layout alone (no rendering), north (+y) up, for reports and demo output.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.geometry import yaw_of
from wvn.sim.terrain import TerrainClass
from wvn.sim.textures import GROUND_COLOURS
from wvn.sim.worlds import World

__all__ = ["world_map"]

_OBJECT_COLOURS = {
    "tree": (0.10, 0.35, 0.10),
    "fir": (0.05, 0.22, 0.12),
    "bush": (0.20, 0.42, 0.25),
    "rock": (0.55, 0.55, 0.55),
}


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
    colours = np.zeros((256, 3), dtype=np.float32)
    for cls, rgb in GROUND_COLOURS.items():
        colours[cls] = rgb
    colours[TerrainClass.WATER] = (0.18, 0.35, 0.60)
    classes = cv2.resize(world.layout.class_map, (size, size), interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray((np.flipud(colours[classes]) * 255).astype(np.uint8))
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
