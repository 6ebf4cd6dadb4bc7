"""How far the footprints reach in a mission image: the segments of ground beyond it.

Footprints are reprojected only into the mission images taken within ``graph.reproject_range``
of them, so in any mission image only the ground within that range of the robot can ever be
labelled. An unsupervised segment of ground farther away is unlabelled because no footprint was
reprojected that far, not because the robot kept off it. The paper's ``L_trav`` regresses it to 0
all the same (weight ``1 - c``), which teaches that far ground is untraversable: in the worlds the
score of short grass fell from ~0.6 at 0-2 m to ~0.3 at 2-4 m and ~0.2 beyond
(docs/QUALITY.md, "Far ground"). With ``learning.far_ground = "ignored"`` such segments have no
weight in ``L_trav``.

The ground is the plane the base stands on at capture (``z = -robot.base_to_ground`` in the base
frame). A pixel whose ray meets it farther than the reach (horizontal distance from the base) is
far ground; a pixel whose ray never meets it (sky, canopies above the horizon) is not, and its
segment stays a negative.

Example:
    >>> import numpy as np
    >>> K = np.array([[50.0, 0, 50], [0, 50, 50], [0, 0, 1]])
    >>> T = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])
    >>> d = ground_distance(K, T, 0.5, (100, 100))  # camera 0.5 m up, looking ahead level
    >>> bool(np.isinf(d[10, 50])), round(float(d[99, 50]), 2)  # above the horizon; bottom row
    (True, 0.51)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError

__all__ = ["far_ground_segments", "ground_distance"]


def ground_distance(
    K: NDArray[np.floating],
    T_base_cam: NDArray[np.floating],
    base_to_ground: float,
    shape: tuple[int, int],
) -> NDArray[np.float64]:
    """Horizontal distance, m, from the base to where each pixel's ray meets the ground plane.

    Args:
        K: ``(3, 3)`` intrinsics of images of size ``shape``.
        T_base_cam: ``(4, 4)`` pose of the optical frame in the base frame.
        base_to_ground: height of the base frame above the ground, m (the plane is
            ``z = -base_to_ground`` in the base frame).
        shape: ``(H, W)`` of the image.

    Returns:
        ``(H, W)``: the distance at each pixel centre; ``inf`` where the ray never meets the plane
        (at or above the horizon, or the camera at or below the ground).
    """
    h, w = shape
    if h < 1 or w < 1:
        raise InputError(f"image shape must be positive, got {shape}")
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_base_cam, dtype=np.float64)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    d = rays @ T[:3, :3].T
    height = float(T[2, 3]) + base_to_ground  # camera above the plane
    down = d[..., 2] < -1e-9
    s = np.where(down, height / np.where(down, -d[..., 2], 1.0), np.inf)
    meets = down & (height > 0)
    s = np.where(meets, s, 0.0)  # no inf * 0 below
    xy = T[:2, 3] + s[..., None] * d[..., :2]
    return np.where(meets, np.linalg.norm(xy, axis=-1), np.inf)


def far_ground_segments(
    segments: NDArray[np.integer], distance: NDArray[np.floating], reach: float, n_segments: int
) -> NDArray[np.bool_]:
    """Which segments are ground beyond ``reach``: more than half their pixels' rays meet the
    ground plane farther than ``reach`` m (:func:`ground_distance`).

    Args:
        segments: ``(H, W)`` segment ids in ``[0, n_segments)``.
        distance: ``(H, W)`` :func:`ground_distance` of the same image size.
        reach: m, > 0.
        n_segments: number of segments.

    Returns:
        ``(n_segments,)`` bool.
    """
    if segments.shape != distance.shape:
        raise InputError(
            f"segments {segments.shape} and ground distances {distance.shape} must have the same "
            "shape"
        )
    if not reach > 0:
        raise InputError(f"reach must be > 0 m, got {reach}")
    ids = np.asarray(segments, dtype=np.int64).ravel()
    far = (np.isfinite(distance) & (distance > reach)).ravel()
    count = np.bincount(ids, minlength=n_segments)[:n_segments]
    n_far = np.bincount(ids, weights=far, minlength=n_segments)[:n_segments]
    return np.asarray(2 * n_far > count)
