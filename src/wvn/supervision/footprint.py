"""Footprint polygons of the robot along the supervision graph (paper III-C).

The footprint track is what gets reprojected into past camera views: the rectangle under the robot
at each supervision node, and a ribbon of the robot's width joining consecutive nodes, each with
the traversability score measured there. Polygons live on the ground plane of each base pose
(``base_to_ground`` below the base origin along its -z axis), in world coordinates.

Example:
    >>> import numpy as np
    >>> footprint_polygon(np.eye(4), length=0.8, width=0.4, ground_offset=0.0)[:, :2]
    array([[ 0.4, -0.2],
           [ 0.4,  0.2],
           [-0.4,  0.2],
           [-0.4, -0.2]])
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import RobotConfig
from wvn.errors import InputError
from wvn.geometry import check_pose

__all__ = ["check_scores", "footprint_polygon", "footprint_track", "side_points"]

FloatArray = NDArray[np.float64]


def check_scores(scores: ArrayLike, n: int, name: str = "scores") -> FloatArray:
    """Return ``scores`` as ``(n,)`` float64 in ``[0, 1]``, or raise :class:`InputError`."""
    arr = np.asarray(scores, dtype=np.float64)
    if arr.shape != (n,):
        raise InputError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)) or (n and (arr.min() < 0.0 or arr.max() > 1.0)):
        raise InputError(f"{name} must be finite and lie in [0, 1], got {arr.tolist()[:8]}")
    return arr


def _check_poses(poses: ArrayLike) -> FloatArray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise InputError(f"T_world_base must have shape (N, 4, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=(1, 2)))[0])
        raise InputError(f"T_world_base[{bad}] contains NaN or infinite values")
    return arr


def _to_world(T: FloatArray, local: FloatArray) -> FloatArray:
    """``T`` ``(..., 4, 4)``, ``local`` ``(P, 3)`` -> ``(..., P, 3)``."""
    return np.einsum("...ij,pj->...pi", T[..., :3, :3], local) + T[..., None, :3, 3]


def footprint_polygon(
    T_world_base: ArrayLike, length: float, width: float, ground_offset: float
) -> FloatArray:
    """The robot's rectangular footprint on its ground plane.

    Args:
        T_world_base: ``(4, 4)`` pose of the base.
        length: extent along the base x axis, m.
        width: extent along the base y axis, m.
        ground_offset: distance of the ground below the base origin along the base -z axis, m.

    Returns:
        ``(4, 3)`` world corners, counter-clockwise seen from above: front-right, front-left,
        rear-left, rear-right.
    """
    T = check_pose(T_world_base, "T_world_base")
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, -hw, 0.0], [hl, hw, 0.0], [-hl, hw, 0.0], [-hl, -hw, 0.0]])
    local[:, 2] = -ground_offset
    return _to_world(T, local)


def side_points(T_world_base: FloatArray, width: float, ground_offset: float) -> FloatArray:
    """Left and right ends of each base's lateral axis on the ground.

    ``T_world_base`` ``(N, 4, 4)`` -> ``(N, 2, 3)`` (left, right) in world.
    """
    local = np.array([[0.0, 0.5 * width, -ground_offset], [0.0, -0.5 * width, -ground_offset]])
    return _to_world(np.asarray(T_world_base, dtype=np.float64), local)


def footprint_track(
    T_world_base: ArrayLike, scores: ArrayLike, robot: RobotConfig
) -> tuple[FloatArray, FloatArray]:
    """Footprint track of a supervision graph as scored world polygons, oldest first.

    The output interleaves, in time order, each node's footprint rectangle and the ribbon (the
    robot's width) from that node to the next; a ribbon carries the score of its newer end, the
    one measured while walking it (as in the reference implementation). Later polygons are newer,
    which matters for ``overlap="last"`` in :func:`~wvn.supervision.reprojection.reproject_track`.

    Args:
        T_world_base: ``(N, 4, 4)`` poses of the supervision nodes, oldest first.
        scores: ``(N,)`` traversability scores in ``[0, 1]``.
        robot: footprint size and ground offset.

    Returns:
        polygons ``(M, 4, 3)`` in world and their scores ``(M,)``, ``M = max(2 N - 1, 0)``.

    Raises:
        InputError: wrong shapes, non-finite poses, scores outside ``[0, 1]``.
    """
    poses = _check_poses(T_world_base)
    n = poses.shape[0]
    tau = check_scores(scores, n)
    if n == 0:
        return np.zeros((0, 4, 3)), np.zeros(0)
    hl, hw, g = 0.5 * robot.length, 0.5 * robot.width, robot.base_to_ground
    rect = np.array([[hl, -hw, -g], [hl, hw, -g], [-hl, hw, -g], [-hl, -hw, -g]])
    rects = _to_world(poses, rect)  # (N, 4, 3)
    sides = side_points(poses, robot.width, g)  # (N, 2, 3): left, right
    ribbons = np.concatenate([sides[:-1], sides[1:, ::-1]], axis=1)  # l_i, r_i, r_i+1, l_i+1
    polygons = np.empty((2 * n - 1, 4, 3))
    polygons[0::2] = rects
    polygons[1::2] = ribbons
    out_scores = np.empty(2 * n - 1)
    out_scores[0::2] = tau
    out_scores[1::2] = tau[1:]
    return polygons, out_scores
