"""Reprojection of the footprint track into a camera view, and per-segment labels (paper III-C).

:func:`reproject_track` renders scored world polygons into the auxiliary supervision image ``S``
of one mission node; :func:`segment_labels` turns ``S`` into the per-segment supervision
``tau_n``: the mean of ``S`` over the pixels the track touches in each segment, and 0
(untraversable) for segments it does not touch.

Pixel convention (OpenCV/ROS): pixel ``(u, v)`` = (column, row) has its centre at integer
coordinates; a pixel belongs to a polygon when its centre lies inside. ``cv2.fillPoly`` (at
1/16 px precision) also fills the pixels its outline passes through, which grows a polygon by about
half a pixel all round; convex polygons are therefore shrunk by half a pixel before filling.

Example:
    >>> import numpy as np
    >>> K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    >>> uv, depth = project_world(np.array([[0.0, 0.0, 2.0]]), K, np.eye(4))
    >>> uv.tolist(), depth.tolist()
    ([[50.0, 50.0]], [2.0])
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.errors import InputError
from wvn.geometry import check_pose, invert
from wvn.supervision.footprint import check_scores

__all__ = [
    "backproject",
    "clip_polygon_near",
    "project_world",
    "reproject_track",
    "segment_labels",
]

FloatArray = NDArray[np.float64]
Overlap = Literal["min", "max", "last"]

_SHIFT = 4
"""Fractional bits of the fixed-point vertices handed to ``cv2.fillPoly`` (1/16 px)."""


def _check_K(K: ArrayLike) -> FloatArray:
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise InputError(f"K must be a finite (3, 3) matrix, got shape {arr.shape}")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0 or not np.allclose(arr[2], [0.0, 0.0, 1.0]):
        raise InputError(
            f"K must have positive focal lengths and last row [0, 0, 1], got {arr.tolist()}"
        )
    return arr


def project_world(
    points_world: ArrayLike, K: ArrayLike, T_world_cam: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Project world points into a pinhole camera.

    Args:
        points_world: ``(N, 3)``.
        K: ``(3, 3)`` intrinsics of the image the pixels refer to.
        T_world_cam: ``(4, 4)`` pose of the optical frame (z forward, x right, y down).

    Returns:
        pixels ``(N, 2)`` as (u, v), NaN for points with depth <= 0, and depths ``(N,)`` (camera z).
    """
    Kf = _check_K(K)
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    T_cam_world = invert(check_pose(T_world_cam, "T_world_cam"))
    cam = pts @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    depth = cam[:, 2]
    uv = np.full((pts.shape[0], 2), np.nan)
    front = depth > 0
    p = cam[front] @ Kf.T
    uv[front] = p[:, :2] / p[:, 2:3]
    return uv, depth


def backproject(
    uv: ArrayLike, depth: ArrayLike, K: ArrayLike, T_world_cam: ArrayLike
) -> FloatArray:
    """Inverse of :func:`project_world`: pixels ``(N, 2)`` at camera depths ``(N,)`` -> world
    points ``(N, 3)``."""
    Kf = _check_K(K)
    pix = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    if z.shape[0] != pix.shape[0]:
        raise InputError(
            f"uv and depth must have the same length, got {pix.shape[0]} and {z.shape[0]}"
        )
    rays = np.concatenate([pix, np.ones((pix.shape[0], 1))], axis=1) @ np.linalg.inv(Kf).T
    cam = rays * (z / rays[:, 2])[:, None]
    T = check_pose(T_world_cam, "T_world_cam")
    return np.asarray(cam @ T[:3, :3].T + T[:3, 3])


def clip_polygon_near(poly_cam: FloatArray, near: float) -> FloatArray:
    """Clip a planar polygon ``(P, 3)`` in the camera frame to the half-space ``z >= near``.

    Sutherland-Hodgman against one plane; returns ``(Q, 3)``, ``Q = 0`` when fully behind.
    """
    out: list[FloatArray] = []
    n = poly_cam.shape[0]
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


def _clip_polygon_rect(poly: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Clip a 2-D polygon ``(P, 2)`` to the box ``[lo, hi]`` (Sutherland-Hodgman, 4 edges)."""
    for axis in (0, 1):
        for bound, keep_below in ((lo[axis], False), (hi[axis], True)):
            if poly.shape[0] == 0:
                return poly
            out: list[FloatArray] = []
            n = poly.shape[0]
            for i in range(n):
                a, b = poly[i], poly[(i + 1) % n]
                a_in = a[axis] <= bound if keep_below else a[axis] >= bound
                b_in = b[axis] <= bound if keep_below else b[axis] >= bound
                if a_in:
                    out.append(a)
                if a_in != b_in:
                    s = (bound - a[axis]) / (b[axis] - a[axis])
                    out.append(a + s * (b - a))
            poly = np.array(out).reshape(-1, 2)
    return poly


def _erode_convex(polys: FloatArray, r: float = 0.5) -> tuple[FloatArray, NDArray[np.int8]]:
    """Shrink convex 2-D polygons ``(M, P, 2)`` by the square ``[-r, r]^2`` (Minkowski erosion).

    Undoes ``cv2.fillPoly``'s half-pixel growth. Returns the polygons and a status per polygon:
    0 eroded, 1 not convex (returned unchanged), 2 nothing left (thinner than ``2 r``), 3
    degenerate (a repeated or collinear vertex: erode it alone with :func:`_erode_one`).
    """
    edges = np.roll(polys, -1, axis=1) - polys  # (M, P, 2)
    length = np.linalg.norm(edges, axis=2)
    nxt = np.roll(edges, -1, axis=1)
    cross = edges[..., 0] * nxt[..., 1] - edges[..., 1] * nxt[..., 0]  # turn at vertex i+1
    status = np.zeros(polys.shape[0], np.int8)
    degenerate = np.any(length < 1e-9, axis=1) | np.any(np.abs(cross) < 1e-9, axis=1)
    convex = np.all(cross > 0, axis=1) | np.all(cross < 0, axis=1)
    status[~convex] = 1
    status[degenerate] = 3
    sign = np.where(cross[:, 0] > 0, 1.0, -1.0)[:, None]  # +1: counter-clockwise in (u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        normals = np.stack([-edges[..., 1], edges[..., 0]], axis=2) / length[..., None]
        normals *= sign[..., None]  # inward
        offsets = np.einsum("mpj,mpj->mp", normals, polys) + r * np.abs(normals).sum(axis=2)
        n_prev, d_prev = np.roll(normals, 1, axis=1), np.roll(offsets, 1, axis=1)
        det = n_prev[..., 0] * normals[..., 1] - n_prev[..., 1] * normals[..., 0]
        # vertex i of the result: intersection of the lines of edges i-1 and i
        x = (d_prev * normals[..., 1] - offsets * n_prev[..., 1]) / det
        y = (n_prev[..., 0] * offsets - normals[..., 0] * d_prev) / det
    out = np.stack([x, y], axis=2)
    area2 = np.sum(
        out[..., 0] * np.roll(out[..., 1], -1, axis=1)
        - np.roll(out[..., 0], -1, axis=1) * out[..., 1],
        axis=1,
    )
    # erosion keeps every edge direction; a flipped or vanished polygon has nothing left
    nxt_out = np.roll(out, -1, axis=1) - out
    flipped = np.any(np.einsum("mpj,mpj->mp", nxt_out, edges) <= 0, axis=1)
    empty = (sign[:, 0] * area2 <= 0) | flipped
    status[(status == 0) & empty] = 2
    out[status == 1] = polys[status == 1]
    return out, status


def _erode_one(poly: FloatArray, r: float = 0.5) -> FloatArray | None:
    """:func:`_erode_convex` for one polygon ``(P, 2)`` of any vertex count, after dropping
    repeated and collinear vertices; ``None`` when nothing is left."""
    for _ in range(poly.shape[0]):
        edges = np.roll(poly, -1, axis=0) - poly
        nxt = np.roll(edges, -1, axis=0)
        cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
        bad = (np.linalg.norm(edges, axis=1) < 1e-9) | (np.abs(cross) < 1e-9)
        if not bad.any():
            break
        # drop the vertex after the first bad edge/turn
        poly = np.delete(poly, (int(np.flatnonzero(bad)[0]) + 1) % poly.shape[0], axis=0)
        if poly.shape[0] < 3:
            return None
    out, status = _erode_convex(poly[None], r)
    return None if status[0] >= 2 else out[0]


def reproject_track(
    polygons_world: ArrayLike,
    scores: ArrayLike,
    K: ArrayLike,
    T_world_cam: ArrayLike,
    height: int,
    width: int,
    overlap: Overlap = "min",
    near: float = 0.05,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Render scored world polygons into one camera view: the auxiliary image ``S``.

    Polygons are clipped against the near plane ``z = near`` in the camera frame (so footprints
    behind or under the camera never wrap around), projected with ``K``, and filled.

    Args:
        polygons_world: ``(M, P, 3)`` planar polygons in world, ``P >= 3`` (e.g. from
            :func:`~wvn.supervision.footprint.footprint_track`), oldest first.
        scores: ``(M,)`` traversability score of each polygon, in ``[0, 1]``.
        K: ``(3, 3)`` intrinsics of the ``height x width`` image (e.g. at the model input size).
        T_world_cam: ``(4, 4)`` pose of the optical frame.
        height, width: image size, px.
        overlap: where polygons overlap, ``S`` holds their ``min`` (pessimistic, the reference
            implementation's rule), ``max``, or the ``last`` (newest) one's score.
        near: near-plane distance, m.

    Returns:
        ``S`` ``(H, W)`` float32 in ``[0, 1]`` (0 where untouched) and ``touched`` ``(H, W)`` bool.

    Raises:
        InputError: wrong shapes, non-finite values, scores outside ``[0, 1]``, bad ``K``/pose.
    """
    polys = np.asarray(polygons_world, dtype=np.float64)
    if polys.ndim != 3 or polys.shape[2] != 3 or (polys.shape[0] and polys.shape[1] < 3):
        raise InputError(f"polygons_world must have shape (M, P>=3, 3), got {polys.shape}")
    if not np.all(np.isfinite(polys)):
        raise InputError("polygons_world contains NaN or infinite values")
    tau = check_scores(scores, polys.shape[0])
    Kf = _check_K(K)
    T_cam_world = invert(check_pose(T_world_cam, "T_world_cam"))
    if int(height) < 1 or int(width) < 1:
        raise InputError(f"image size must be positive, got {height}x{width}")
    if overlap not in ("min", "max", "last"):
        raise InputError(f"overlap must be 'min', 'max' or 'last', got {overlap!r}")
    h, w = int(height), int(width)
    canvas = np.full((h, w), -1.0, dtype=np.float32)  # scores are >= 0: -1 marks untouched
    if polys.shape[0] == 0:
        return np.zeros((h, w), np.float32), np.zeros((h, w), bool)

    cam = polys @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]  # (M, P, 3)
    z = cam[..., 2]
    lo, hi = np.array([-w, -h], float), np.array([2.0 * w, 2.0 * h])
    pixels: list[FloatArray | None] = [None] * polys.shape[0]
    # Fast path, batched: polygons wholly in front of the near plane with moderate pixel values.
    front = np.all(z >= near, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = cam @ Kf.T
        uv_all = p[..., :2] / p[..., 2:3]
    inside = front & np.all((uv_all >= lo) & (uv_all <= hi), axis=(1, 2))
    on_image = (
        np.all(uv_all.max(axis=1) >= 0, axis=1)
        & (uv_all[..., 0].min(axis=1) <= w)
        & (uv_all[..., 1].min(axis=1) <= h)
    )
    fast = np.flatnonzero(inside & on_image)
    if fast.size:
        eroded, status = _erode_convex(uv_all[fast])
        for j, i in enumerate(fast):
            if status[j] <= 1:
                pixels[i] = eroded[j]
            elif status[j] == 3:
                pixels[i] = _erode_one(uv_all[i])
    # Slow path, one by one: polygons crossing the near plane or reaching far off the image.
    for i in np.flatnonzero(~inside & ~np.all(z < near, axis=1)):
        poly = cam[i] if front[i] else clip_polygon_near(cam[i], near)
        if poly.shape[0] < 3:
            continue
        q = poly @ Kf.T
        uv = _clip_polygon_rect(q[:, :2] / q[:, 2:3], lo, hi)
        if uv.shape[0] >= 3:
            pixels[i] = _erode_one(uv)
    # Painter's algorithm: the polygon painted last wins, so sorting by score gives min or max.
    if overlap == "min":
        order = np.argsort(-tau, kind="stable")
    elif overlap == "max":
        order = np.argsort(tau, kind="stable")
    else:
        order = np.arange(polys.shape[0])
    scale = float(1 << _SHIFT)
    for i in order:
        uv = pixels[i]
        if uv is not None:
            pts = np.round(uv * scale).astype(np.int32)
            cv2.fillPoly(canvas, [pts], float(tau[i]), lineType=cv2.LINE_8, shift=_SHIFT)
    touched = canvas >= 0.0
    return np.maximum(canvas, 0.0), touched


def segment_labels(
    S: ArrayLike, touched: ArrayLike, segments: ArrayLike, n_segments: int
) -> NDArray[np.float32]:
    """Per-segment supervision ``tau_n``: mean of ``S`` over each segment's touched pixels.

    Args:
        S: ``(H, W)`` auxiliary image in ``[0, 1]``.
        touched: ``(H, W)`` bool, pixels covered by the footprint track.
        segments: ``(H, W)`` integer segment ids in ``[0, n_segments)`` (any integer dtype).
        n_segments: number of segments ``n``.

    Returns:
        ``(n,)`` float32; 0 for segments the track does not touch (the paper's "untraversable").

    Raises:
        InputError: shapes differ, or a segment id lies outside ``[0, n_segments)``.
    """
    s = np.asarray(S, dtype=np.float64)
    m = np.asarray(touched, dtype=bool)
    seg = np.asarray(segments)
    if s.ndim != 2 or m.shape != s.shape or seg.shape != s.shape:
        raise InputError(
            f"S, touched and segments must share one (H, W) shape, got {s.shape}, {m.shape}, "
            f"{seg.shape}"
        )
    if not np.issubdtype(seg.dtype, np.integer):
        raise InputError(f"segments must hold integer ids, got dtype {seg.dtype}")
    n = int(n_segments)
    if n < 1:
        raise InputError(f"n_segments must be >= 1, got {n_segments}")
    if seg.size and (int(seg.min()) < 0 or int(seg.max()) >= n):
        raise InputError(
            f"segment ids must lie in [0, {n}), got [{int(seg.min())}, {int(seg.max())}]"
        )
    ids = seg[m].astype(np.int64)
    sums = np.bincount(ids, weights=s[m], minlength=n)
    counts = np.bincount(ids, minlength=n)
    labels = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
    return labels.astype(np.float32)
