"""Supervision from the volume the robot's body swept, where a depth image is given.

The footprint track (:mod:`~wvn.supervision.footprint`) labels the pixels where the robot's
ground contact *projects*, whatever the camera actually sees there: a bush between the camera and
the path is labelled with the path's score, and the tops of tall grass the robot walked through,
which stand above the footprint's silhouette, are never labelled. With a depth image each pixel
has a 3-D point; a point that lies inside the box the robot's body occupied at a later supervision
node was passable (the robot went through that space), and a point outside every box says
nothing. That labels the grass blades the body pushed aside, leaves out what the camera sees
behind or in front of the track, and handles occlusion without a ray cast.

The box of a supervision node, in its base frame: ``|x| <= length / 2``, ``|y| <= width / 2``,
and from ``ground_margin`` below the ground (``base_to_ground`` below the base origin) to
``height`` above it. A point inside several boxes takes the lowest of their scores (the
footprint's ``overlap="min"`` rule).

Example:
    >>> import numpy as np
    >>> from wvn.config import RobotConfig
    >>> pts = np.array([[0.1, 0.0, 0.3], [3.0, 0.0, 0.3]])
    >>> swept_volume_scores(pts, np.eye(4)[None], np.array([0.9]), RobotConfig()).tolist()
    [0.8999999761581421, inf]
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import RobotConfig
from wvn.errors import InputError
from wvn.geometry import check_pose
from wvn.supervision.footprint import check_scores
from wvn.supervision.reprojection import covered_segments

__all__ = ["VolumeLabels", "depth_points", "swept_volume_scores"]

FloatArray = NDArray[np.float64]


def _box_bounds(robot: RobotConfig) -> tuple[FloatArray, FloatArray]:
    """Lower and upper corners ``(3,)`` of the robot's box in its base frame."""
    g = robot.base_to_ground
    lo = np.array([-0.5 * robot.length, -0.5 * robot.width, -g - robot.ground_margin])
    hi = np.array([0.5 * robot.length, 0.5 * robot.width, -g + robot.height])
    return lo, hi


def swept_volume_scores(
    points_world: ArrayLike, T_world_base: ArrayLike, scores: ArrayLike, robot: RobotConfig
) -> NDArray[np.float32]:
    """Lowest score of the robot boxes each point lies in; ``inf`` for points in none.

    Args:
        points_world: ``(N, 3)`` points in world.
        T_world_base: ``(M, 4, 4)`` base poses of the supervision nodes.
        scores: ``(M,)`` traversability scores in ``[0, 1]``.
        robot: footprint, body height and ground margin.

    Returns:
        ``(N,)`` float32.

    Raises:
        InputError: wrong shapes, non-finite poses, scores outside ``[0, 1]``.
    """
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    poses = np.asarray(T_world_base, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise InputError(f"T_world_base must have shape (M, 4, 4), got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise InputError("T_world_base contains NaN or infinite values")
    tau = check_scores(scores, poses.shape[0])
    out = np.full(pts.shape[0], np.inf, np.float32)
    if not pts.shape[0] or not poses.shape[0]:
        return out
    lo, hi = _box_bounds(robot)
    reach = float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))
    # only points near the track can lie in a box: cull the rest once
    near = np.all(
        (pts >= poses[:, :3, 3].min(axis=0) - reach) & (pts <= poses[:, :3, 3].max(axis=0) + reach),
        axis=1,
    )
    idx = np.flatnonzero(near & np.all(np.isfinite(pts), axis=1))
    if not idx.size:
        return out
    p = pts[idx]
    best = np.full(idx.size, np.inf)
    for T, score in zip(poses, tau, strict=True):
        local = (p - T[:3, 3]) @ T[:3, :3]  # R^T (p - t), row vectors
        inside = np.all((local >= lo) & (local <= hi), axis=1)
        np.minimum(best, np.where(inside, score, np.inf), out=best)
    out[idx] = best.astype(np.float32)
    return out


def depth_points(
    depth: ArrayLike, K: ArrayLike, T_world_cam: ArrayLike, stride: int
) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.intp]]:
    """World points of every ``stride``-th pixel of a depth image, and their rows and columns.

    Args:
        depth: ``(H, W)`` z-depth along the optical axis, m; values that are not finite or not
            positive (no return, sky) give no point.
        K: ``(3, 3)`` intrinsics of the ``H x W`` image.
        T_world_cam: ``(4, 4)`` pose of the optical frame (z forward, x right, y down).
        stride: pixel step of the sampling grid (the grid starts at ``stride // 2``).

    Returns:
        points ``(N, 3)`` in world, rows ``(N,)`` and columns ``(N,)`` of the pixels they come from.

    Raises:
        InputError: a depth image that is not 2-D, a bad ``K`` or pose, or ``stride < 1``.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise InputError(f"depth must be a non-empty (H, W) image, got shape {d.shape}")
    Kf = np.asarray(K, dtype=np.float64)
    if Kf.shape != (3, 3) or not np.all(np.isfinite(Kf)) or Kf[0, 0] <= 0 or Kf[1, 1] <= 0:
        raise InputError(f"K must be a finite (3, 3) matrix with positive focal lengths, got {Kf}")
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    T = check_pose(T_world_cam, "T_world_cam")
    rows, cols = np.mgrid[stride // 2 : d.shape[0] : stride, stride // 2 : d.shape[1] : stride]
    rows, cols = rows.ravel(), cols.ravel()
    z = d[rows, cols]
    ok = np.isfinite(z) & (z > 0)
    rows, cols, z = rows[ok], cols[ok], z[ok]
    x = (cols - Kf[0, 2]) / Kf[0, 0] * z
    y = (rows - Kf[1, 2]) / Kf[1, 1] * z
    cam = np.stack([x, y, z], axis=1)
    return cam @ T[:3, :3].T + T[:3, 3], rows, cols


class VolumeLabels:
    """Per-segment supervision of one mission node from its depth points and the swept volume.

    Kept with the node while it can be relabelled (the mission graph's relabel state), as
    :class:`~wvn.supervision.reprojection.AuxiliaryImage` is for the footprint track.

    Args:
        points_world: ``(N, 3)`` world points of the node's sampled pixels (:func:`depth_points`).
        rows, cols: ``(N,)`` pixel of each point, in the node's segmentation image.
    """

    def __init__(
        self, points_world: FloatArray, rows: NDArray[np.intp], cols: NDArray[np.intp]
    ) -> None:
        self.points = np.asarray(points_world, dtype=np.float32)
        self.rows = np.asarray(rows, dtype=np.intp)
        self.cols = np.asarray(cols, dtype=np.intp)
        if not (self.points.shape[0] == self.rows.shape[0] == self.cols.shape[0]):
            raise InputError(
                f"points, rows and cols must have one length, got {self.points.shape[0]}, "
                f"{self.rows.shape[0]} and {self.cols.shape[0]}"
            )
        self.values = np.full(self.points.shape[0], np.inf, np.float32)

    @property
    def nbytes(self) -> int:
        """Bytes held."""
        return int(self.points.nbytes + self.rows.nbytes + self.cols.nbytes + self.values.nbytes)

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """The whole state as plain numeric arrays (mission persistence)."""
        return {
            "points": self.points.copy(),
            "rows": self.rows.astype(np.int64),
            "cols": self.cols.astype(np.int64),
            "values": self.values.copy(),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[np.generic]]) -> VolumeLabels:
        """Rebuild what :meth:`to_arrays` returned.

        Raises:
            InputError: a missing array, or arrays whose lengths differ.
        """
        try:
            vol = cls(
                np.asarray(arrays["points"], np.float64).reshape(-1, 3),
                np.asarray(arrays["rows"], np.intp),
                np.asarray(arrays["cols"], np.intp),
            )
            values = np.asarray(arrays["values"], np.float32)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed swept-volume state: {exc!r}") from exc
        if values.shape != vol.values.shape:
            raise InputError(
                f"malformed swept-volume state: {values.shape[0]} values for "
                f"{vol.values.shape[0]} points"
            )
        vol.values = values.copy()
        return vol

    def update(self, T_world_base: ArrayLike, scores: ArrayLike, robot: RobotConfig) -> None:
        """Score the points with the current supervision track (the lowest box score; a point
        keeps the lowest score any track gave it)."""
        new = swept_volume_scores(self.points, T_world_base, scores, robot)
        np.minimum(self.values, new, out=self.values)

    def segment_labels(
        self, segments: NDArray[np.integer], n_segments: int, min_coverage: float = 0.0
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """Mean score over each segment's points inside the volume, and which segments have any.

        Args:
            segments: ``(H, W)`` segment ids in ``[0, n_segments)`` of the node's image.
            min_coverage: a segment counts only when at least this share of its depth points lies
                in the volume (``graph.min_coverage``); 0: any point.
        """
        m = np.isfinite(self.values)
        ids = segments[self.rows[m], self.cols[m]].astype(np.int64)
        sums = np.bincount(ids, weights=self.values[m], minlength=n_segments)
        counts = np.bincount(ids, minlength=n_segments)
        hit = covered_segments(counts, segments[self.rows, self.cols], n_segments, min_coverage)
        labels = np.divide(sums, counts, out=np.zeros(n_segments), where=hit)
        return labels.astype(np.float32), hit
