"""Reprojection of the footprint track into a camera view, and per-segment labels (paper III-C).

:func:`reproject_track` renders scored world polygons into the auxiliary supervision image ``S``
of one mission node; :func:`segment_labels` turns ``S`` into the per-segment supervision
``tau_n``: the mean of ``S`` over the pixels the track touches in each segment, and 0
(untraversable) for segments it does not touch. :class:`AuxiliaryImage` keeps one view's ``S``
across graph interactions and, as the track moves on, fills only the footprints that changed
(:func:`update_auxiliary_images` does many views in one batch), with the same result.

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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.errors import InputError
from wvn.geometry import check_pose, invert
from wvn.supervision.footprint import check_scores

__all__ = [
    "AuxiliaryImage",
    "backproject",
    "clip_polygon_near",
    "project_world",
    "reproject_track",
    "segment_labels",
    "update_auxiliary_images",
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


def _check_track(polygons_world: ArrayLike, scores: ArrayLike) -> tuple[FloatArray, FloatArray]:
    polys = np.asarray(polygons_world, dtype=np.float64)
    if polys.ndim != 3 or polys.shape[2] != 3 or (polys.shape[0] and polys.shape[1] < 3):
        raise InputError(f"polygons_world must have shape (M, P>=3, 3), got {polys.shape}")
    if not np.all(np.isfinite(polys)):
        raise InputError("polygons_world contains NaN or infinite values")
    return polys, check_scores(scores, polys.shape[0])


def _check_view(height: int, width: int, overlap: str) -> tuple[int, int]:
    if int(height) < 1 or int(width) < 1:
        raise InputError(f"image size must be positive, got {height}x{width}")
    if overlap not in ("min", "max", "last"):
        raise InputError(f"overlap must be 'min', 'max' or 'last', got {overlap!r}")
    return int(height), int(width)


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
    polys, tau = _check_track(polygons_world, scores)
    Kf = _check_K(K)
    T_cam_world = invert(check_pose(T_world_cam, "T_world_cam"))
    h, w = _check_view(height, width, overlap)
    canvas = np.full((h, w), -1.0, dtype=np.float32)  # scores are >= 0: -1 marks untouched
    if polys.shape[0] == 0:
        return np.zeros((h, w), np.float32), np.zeros((h, w), bool)
    cam = polys @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]  # (M, P, 3)
    Ks = np.broadcast_to(Kf, (polys.shape[0], 3, 3))
    _paint(canvas, _pixel_polygons(cam, _project(cam, Kf), Ks, h, w, near), tau, overlap)
    touched = canvas >= 0.0
    return np.maximum(canvas, 0.0), touched


def _project(cam: FloatArray, K: FloatArray) -> FloatArray:
    """Pixels ``(M, P, 2)`` of camera-frame points ``(M, P, 3)`` (inf or NaN where ``z <= 0``)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        p = cam @ K.T
        return np.asarray(p[..., :2] / p[..., 2:3])


def _pixel_polygons(
    cam: FloatArray, uv_all: FloatArray, K: FloatArray, h: int, w: int, near: float
) -> list[FloatArray | None]:
    """Pixel outlines ``(Q, 2)`` to fill, already shrunk by half a pixel, for camera-frame
    polygons ``cam`` ``(M, P, 3)`` seen through intrinsics ``K`` ``(M, 3, 3)`` (one per polygon),
    ``uv_all`` ``(M, P, 2)`` being :func:`_project` of them. ``None`` for a polygon that paints
    nothing. Each outline depends on its polygon alone, not on the others in the batch."""
    z = cam[..., 2]
    lo, hi = np.array([-w, -h], float), np.array([2.0 * w, 2.0 * h])
    pixels: list[FloatArray | None] = [None] * cam.shape[0]
    # Fast path, batched: polygons wholly in front of the near plane with moderate pixel values.
    front = np.all(z >= near, axis=1)
    inside = front & np.all((uv_all >= lo) & (uv_all <= hi), axis=(1, 2))
    on_image = (
        np.all(uv_all.max(axis=1) >= 0, axis=1)
        & (uv_all[..., 0].min(axis=1) <= w)
        & (uv_all[..., 1].min(axis=1) <= h)
    )
    fast = np.flatnonzero(inside & on_image)
    _shrink(pixels, fast, uv_all[fast])
    # Slow path: polygons crossing the near plane or reaching far off the image, clipped one by
    # one, then shrunk in batches of equal vertex count.
    clipped: dict[int, list[tuple[int, FloatArray]]] = {}
    for i in np.flatnonzero(~inside & ~np.all(z < near, axis=1)):
        poly = cam[i] if front[i] else clip_polygon_near(cam[i], near)
        if poly.shape[0] < 3:
            continue
        q = poly @ K[i].T
        uv = _clip_polygon_rect(q[:, :2] / q[:, 2:3], lo, hi)
        if uv.shape[0] >= 3:
            clipped.setdefault(uv.shape[0], []).append((int(i), uv))
    for group in clipped.values():
        _shrink(pixels, np.array([i for i, _ in group]), np.stack([uv for _, uv in group]))
    return pixels


def _shrink(pixels: list[FloatArray | None], index: NDArray[np.intp], uv: FloatArray) -> None:
    """``pixels[index[j]]`` = outline ``uv[j]`` ``(P, 2)`` shrunk by half a pixel (``None`` when
    nothing is left), as :func:`_erode_one` of each alone would give."""
    if not index.size:
        return
    eroded, status = _erode_convex(uv)
    for j, i in enumerate(index):
        if status[j] <= 1:
            pixels[i] = eroded[j]
        elif status[j] == 3:
            pixels[i] = _erode_one(uv[j])


def _paint(
    canvas: NDArray[np.float32],
    pixels: Sequence[FloatArray | None],
    tau: FloatArray,
    overlap: Overlap,
) -> None:
    """Fill the pixel outlines ``pixels[i]`` with ``tau[i]`` into ``canvas`` ``(H, W)``, in place.

    Painter's algorithm: the polygon painted last wins, so sorting by score gives min or max.
    """
    if overlap == "min":
        order = np.argsort(-tau, kind="stable")
    elif overlap == "max":
        order = np.argsort(tau, kind="stable")
    else:
        order = np.arange(tau.shape[0])
    scale = float(1 << _SHIFT)
    for i in order:
        uv = pixels[i]
        if uv is not None:
            pts = np.round(uv * scale).astype(np.int32)
            cv2.fillPoly(canvas, [pts], float(tau[i]), lineType=cv2.LINE_8, shift=_SHIFT)


@dataclass
class _Plan:
    """The polygons one :class:`AuxiliaryImage` update fills: scores ``(t,)``, camera-frame
    polygons ``(t, P, 3)`` and their pixels ``(t, P, 2)``; ``restart`` clears the image first;
    ``painted`` is the image's record of the track afterwards."""

    tau: FloatArray
    cam: FloatArray
    uv: FloatArray
    restart: bool
    painted: dict[bytes, float]


class AuxiliaryImage:
    """The auxiliary image ``S`` of one camera view, kept up to date as the footprint track moves.

    After each :meth:`update` with the current track, :attr:`S` and :attr:`touched` equal
    :func:`reproject_track` of that track bit for bit. With ``overlap="min"`` an update fills only
    the polygons not painted yet or whose score dropped (a polygon is known by its exact
    vertices): the min over the old and the new polygons is the min over the track. It repaints
    the whole track when a polygon it painted has left the track or scored higher (a min cannot
    forget), and for the other overlap rules always.

    With ``keep`` (``graph.keep_footprints``) ``S`` is instead that of every polygon any update
    gave it: a footprint that left the supervision graph's ring buffer stays painted (older
    than the current track, and with the score it last had), so the lowest score a pixel ever
    got wins across the whole time the view can be relabelled, as the swept volume's points do
    (:class:`~wvn.supervision.volume.VolumeLabels`).

    Args:
        K: ``(3, 3)`` intrinsics of the ``height x width`` image.
        T_world_cam: ``(4, 4)`` pose of the optical frame.
        height, width: image size, px.
        overlap, near: as in :func:`reproject_track`.
        keep: keep the polygons that left the track (see above).

    Raises:
        InputError: bad ``K``, pose, size or overlap rule.
    """

    def __init__(
        self,
        K: ArrayLike,
        T_world_cam: ArrayLike,
        height: int,
        width: int,
        overlap: Overlap = "min",
        near: float = 0.05,
        keep: bool = False,
    ) -> None:
        self.K = _check_K(K)
        self._T_cam_world = invert(check_pose(T_world_cam, "T_world_cam"))
        self.height, self.width = _check_view(height, width, overlap)
        self.overlap: Overlap = overlap
        self.near = float(near)
        self.keep = bool(keep)
        self._values = np.full((self.height, self.width), np.inf, np.float32)  # inf: untouched
        self._box = (0, 0, 0, 0)  # rows r0:r1, columns c0:c1 holding every touched pixel
        self._painted: dict[bytes, float] = {}  # polygon vertices -> score painted

    @property
    def S(self) -> NDArray[np.float32]:
        """``(H, W)`` float32 in ``[0, 1]``, 0 where untouched."""
        return np.where(np.isfinite(self._values), self._values, np.float32(0.0))

    @property
    def touched(self) -> NDArray[np.bool_]:
        """``(H, W)`` bool, the pixels covered by the track."""
        return np.isfinite(self._values)

    @property
    def nbytes(self) -> int:
        """Bytes held (the image and about 200 B per polygon key)."""
        return int(self._values.nbytes + 200 * len(self._painted))

    def to_arrays(self) -> dict[str, NDArray[np.generic]]:
        """The whole state as plain numeric arrays (mission persistence; no Python objects)."""
        keys = list(self._painted)
        width = len(keys[0]) if keys else 0
        return {
            "K": self.K.copy(),
            "T_cam_world": self._T_cam_world.copy(),
            "size_near": np.array([self.height, self.width, self.near], np.float64),
            "keep": np.array(self.keep),
            "overlap": np.array(self.overlap),
            "values": self._values.copy(),
            "box": np.array(self._box, np.int64),
            "painted_keys": np.frombuffer(b"".join(keys), np.uint8).reshape(len(keys), width),
            "painted_scores": np.array(list(self._painted.values()), np.float64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[np.generic]]) -> AuxiliaryImage:
        """Rebuild what :meth:`to_arrays` returned, bit for bit.

        Raises:
            InputError: a missing array, or arrays of the wrong shape or value.
        """
        try:
            h, w, near = (float(v) for v in arrays["size_near"])
            T_cam_world = np.asarray(arrays["T_cam_world"], np.float64)
            overlap = str(arrays["overlap"])
            if overlap not in ("min", "max", "last"):
                raise ValueError(f"unknown overlap rule {overlap!r}")
            rule: Overlap = "min" if overlap == "min" else "max" if overlap == "max" else "last"
            keep = bool(arrays["keep"]) if "keep" in arrays else False  # states written before
            aux = cls(arrays["K"], invert(T_cam_world), int(h), int(w), rule, near, keep)
            values = np.asarray(arrays["values"], np.float32)
            box = tuple(int(v) for v in arrays["box"])
            keys = np.asarray(arrays["painted_keys"], np.uint8)
            scores = np.asarray(arrays["painted_scores"], np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed auxiliary image state: {exc!r}") from exc
        if values.shape != (aux.height, aux.width) or len(box) != 4 or len(keys) != len(scores):
            raise InputError(
                f"malformed auxiliary image state: values {values.shape} for a "
                f"{aux.height}x{aux.width} view, box {box}, {len(keys)} keys, {len(scores)} scores"
            )
        aux._T_cam_world = check_pose(T_cam_world, "T_cam_world").copy()
        aux._values = values.copy()
        aux._box = (box[0], box[1], box[2], box[3])
        aux._painted = {k.tobytes(): float(v) for k, v in zip(keys, scores, strict=True)}
        return aux

    def update(self, polygons_world: ArrayLike, scores: ArrayLike) -> int:
        """Make ``S`` that of the current track: polygons ``(M, P, 3)`` in world, oldest first,
        and their scores ``(M,)`` in ``[0, 1]`` (as for :func:`reproject_track`).

        Returns:
            The number of polygons filled (``M`` when it repainted all).

        Raises:
            InputError: wrong shapes, non-finite values, scores outside ``[0, 1]``.
        """
        return update_auxiliary_images([self], [polygons_world], [scores])[0]

    def segment_labels(
        self, segments: NDArray[np.integer], n_segments: int, min_coverage: float = 0.0
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """:func:`segment_labels` of ``S`` (the same numbers), and which segments it touches.

        Args:
            segments: ``(H, W)`` segment ids in ``[0, n_segments)`` (not checked).
            min_coverage: a segment counts as touched only when the track covers at least this
                share of its pixels (``graph.min_coverage``); 0: any pixel.

        Returns:
            labels ``(n,)`` float32 (0 where not touched) and ``hit`` ``(n,)`` bool.
        """
        r0, r1, c0, c1 = self._box
        values = self._values[r0:r1, c0:c1]
        m = np.isfinite(values)
        ids = segments[r0:r1, c0:c1][m]
        sums = np.bincount(ids, weights=values[m], minlength=n_segments)
        counts = np.bincount(ids, minlength=n_segments)
        hit = covered_segments(counts, segments, n_segments, min_coverage)
        labels = np.divide(sums, counts, out=np.zeros(n_segments), where=hit)
        return labels.astype(np.float32), hit

    def _plan(self, polygons_world: ArrayLike, scores: ArrayLike) -> _Plan:
        polys, tau = _check_track(polygons_world, scores)
        keys = [p.tobytes() for p in polys]
        current: dict[bytes, float] = {}
        for key, score in zip(keys, tau.tolist(), strict=True):
            current[key] = min(current.get(key, np.inf), score)
        left = {k: v for k, v in self._painted.items() if k not in current} if self.keep else {}
        restart = self.overlap != "min" or any(
            current.get(key, np.inf) > score
            for key, score in self._painted.items()
            if key not in left
        )
        if restart:
            if left:  # repaint what left the track too, oldest first
                old = np.stack([np.frombuffer(k, np.float64).reshape(-1, 3) for k in left])
                polys = np.concatenate([old, polys.reshape(-1, *old.shape[1:])])
                tau = np.concatenate([np.array(list(left.values())), tau])
            todo = np.arange(len(tau))
        else:
            todo = np.array(
                [i for i, key in enumerate(keys) if tau[i] < self._painted.get(key, np.inf)], int
            )
        cam = polys[todo] @ self._T_cam_world[:3, :3].T + self._T_cam_world[:3, 3]
        return _Plan(tau[todo], cam, _project(cam, self.K), restart, {**left, **current})

    def _fill(self, plan: _Plan, pixels: Sequence[FloatArray | None]) -> None:
        self._painted = plan.painted
        if plan.restart:
            self._values.fill(np.inf)
            self._box = (0, 0, 0, 0)
        outlines = [uv for uv in pixels if uv is not None]
        if not outlines:
            return
        # fillPoly stays within a pixel of an outline: merge only that box into the image
        corners = np.concatenate(outlines)
        r0, c0 = np.maximum(np.floor(corners.min(axis=0)[::-1]).astype(int) - 1, 0)
        r1, c1 = np.minimum(
            np.ceil(corners.max(axis=0)[::-1]).astype(int) + 2, (self.height, self.width)
        )
        canvas = np.full_like(self._values, -1.0)
        _paint(canvas, pixels, plan.tau, self.overlap)
        box = canvas[r0:r1, c0:c1]
        np.minimum(
            self._values[r0:r1, c0:c1],
            np.where(box >= 0.0, box, np.inf),
            out=self._values[r0:r1, c0:c1],
        )
        if self._box[1] > self._box[0]:
            a0, a1, b0, b1 = self._box
            r0, r1, c0, c1 = min(r0, a0), max(r1, a1), min(c0, b0), max(c1, b1)
        self._box = (int(r0), int(r1), int(c0), int(c1))


def update_auxiliary_images(
    images: Sequence[AuxiliaryImage],
    polygons_world: Sequence[ArrayLike],
    scores: Sequence[ArrayLike],
) -> list[int]:
    """:meth:`AuxiliaryImage.update` of several views of one size, their polygons projected and
    shrunk in one batch (numpy's per-call cost dominates a few polygons per view).

    Args:
        images: the views, all ``height x width`` with one ``near``.
        polygons_world: per view, ``(M_k, P, 3)`` polygons in world.
        scores: per view, ``(M_k,)`` scores in ``[0, 1]``.

    Returns:
        The number of polygons filled in each view.

    Raises:
        InputError: views of different sizes or near planes, mismatched lengths, or bad tracks.
    """
    if not (len(images) == len(polygons_world) == len(scores)):
        raise InputError(
            f"need one track per view, got {len(images)} views, {len(polygons_world)} polygon "
            f"sets and {len(scores)} score sets"
        )
    if not images:
        return []
    first = images[0]
    for img in images:
        if (img.height, img.width, img.near) != (first.height, first.width, first.near):
            raise InputError(
                f"views must share size and near plane, got {img.height}x{img.width} near "
                f"{img.near} and {first.height}x{first.width} near {first.near}"
            )
    # plan all (checking every track) before changing any image
    plans = [img._plan(p, s) for img, p, s in zip(images, polygons_world, scores, strict=True)]
    sizes = [plan.tau.shape[0] for plan in plans]
    pixels: list[FloatArray | None] = []
    if sum(sizes):
        live = [(plan, img) for plan, img in zip(plans, images, strict=True) if plan.tau.size]
        pixels = _pixel_polygons(
            np.concatenate([plan.cam for plan, _ in live]),
            np.concatenate([plan.uv for plan, _ in live]),
            np.concatenate([np.broadcast_to(img.K, (plan.tau.size, 3, 3)) for plan, img in live]),
            first.height,
            first.width,
            first.near,
        )
    start = 0
    for img, plan, n in zip(images, plans, sizes, strict=True):
        img._fill(plan, pixels[start : start + n])
        start += n
    return sizes


def covered_segments(
    counts: NDArray[np.intp], ids: NDArray[np.integer], n_segments: int, min_coverage: float
) -> NDArray[np.bool_]:
    """Which segments have ``counts`` (touched pixels or points) > 0 and at least
    ``min_coverage`` of their own (``ids``: the segment id of every pixel or point) touched."""
    hit = counts > 0
    if min_coverage > 0.0:
        total = np.bincount(np.asarray(ids, dtype=np.int64).ravel(), minlength=n_segments)
        hit &= counts >= min_coverage * total
    return hit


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
