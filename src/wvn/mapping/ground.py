"""Traversability into a :class:`~wvn.mapping.LocalMap` without depth: the flat-ground model.

Each ray of every ``map.ray_stride``-th pixel lands where it meets the robot's ground plane (the
plane ``robot.base_to_ground`` below the base, normal to the base z axis), within
``[map.min_range, map.max_range]`` of the camera. Used where no depth image nor elevation exists
(the ROS node), so obstacles are painted on the ground behind them too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.geometry import check_pose
from wvn.mapping.local_map import LocalMap

__all__ = ["fuse_on_ground_plane", "ground_plane_points"]

FloatArray = NDArray[np.float64]


def ground_plane_points(
    K: ArrayLike, T_world_cam: ArrayLike, T_world_base: ArrayLike, shape: tuple[int, int],
    stride: int, base_to_ground: float, max_range: float, min_range: float = 0.0,
) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.intp]]:  # fmt: skip
    """World points ``(M, 3)`` where the rays of every ``stride``-th pixel of an ``(H, W)``
    image meet the ground plane, with their pixels' rows and columns (rays missing it dropped)."""
    Tc = check_pose(T_world_cam, "T_world_cam")
    Tb = check_pose(T_world_base, "T_world_base")
    Kf = np.asarray(K, dtype=np.float64).reshape(3, 3)
    rows, cols = np.mgrid[stride // 2 : shape[0] : stride, stride // 2 : shape[1] : stride]
    rows, cols = rows.ravel(), cols.ravel()
    rays = np.stack([(cols + 0.5 - Kf[0, 2]) / Kf[0, 0], (rows + 0.5 - Kf[1, 2]) / Kf[1, 1],
                     np.ones(len(rows))], axis=1) @ Tc[:3, :3].T  # fmt: skip
    normal = Tb[:3, 2]
    ground = Tb[:3, 3] - base_to_ground * normal
    denom = rays @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((ground - Tc[:3, 3]) @ normal) / denom
    pts = Tc[:3, 3] + s[:, None] * rays
    dist = np.linalg.norm(pts - Tc[:3, 3], axis=1)
    hit = (denom < 0) & np.isfinite(s) & (s > 0) & (dist >= min_range) & (dist <= max_range)
    return pts[hit], rows[hit], cols[hit]


def fuse_on_ground_plane(
    local_map: LocalMap, traversability: ArrayLike, K: ArrayLike, T_world_cam: ArrayLike,
    T_world_base: ArrayLike, base_to_ground: float,
) -> int:  # fmt: skip
    """Recentre ``local_map`` on the robot and fuse a traversability image ``(H, W)`` seen with
    intrinsics ``K`` from ``T_world_cam`` on the flat ground; returns the cells updated."""
    trav = np.asarray(traversability, dtype=np.float64)
    local_map.move_to(np.asarray(T_world_base, dtype=np.float64)[:2, 3])
    cfg = local_map.cfg
    pts, rows, cols = ground_plane_points(
        K, T_world_cam, T_world_base, trav.shape[:2], cfg.ray_stride, base_to_ground,
        cfg.max_range, cfg.min_range,
    )  # fmt: skip
    return local_map.fuse_traversability_points(pts, trav[rows, cols])
