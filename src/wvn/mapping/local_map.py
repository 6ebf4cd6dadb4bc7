"""Robot-centric 2.5-D terrain map with fused traversability (paper IV-A).

A square grid of ``n x n`` cells of side ``resolution`` whose axes are the world's x (array axis
0) and y (array axis 1). Array cell ``(i, j)`` is world cell ``origin_index + (i, j)``: the world
square ``[(origin_index + (i, j)) * resolution, ... + resolution)``. Moving the map with the robot
(:meth:`LocalMap.move_to`) changes ``origin_index`` by whole cells and shifts the arrays, so a cell
keeps its world position and its content; cells that enter the map are unknown.

Layers (``(n, n)`` float64, NaN where never seen):
- ``elevation``: surface height, m, fused from depth points (a depth image with ``K`` and the
  camera pose, or a world point cloud), per cell and scan the highest point, fused over time by a
  1-D Kalman update (or a running maximum);
- ``variance``: the elevation's variance, m^2;
- ``traversability``: the predicted traversability image fused by casting each pixel into the map
  (its depth point where a depth image is given, else its ray marched through the elevation, so
  an obstacle occludes what lies behind it), exponentially averaged over time.

Other image layers (the learner's ``confidence``) are fused the same way into a layer of their
name, made on their first fusion.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import MapConfig
from wvn.errors import InputError
from wvn.geometry import FloatArray, check_pose
from wvn.supervision.volume import depth_points

__all__ = ["LAYERS", "LocalMap"]

LAYERS = ("elevation", "variance", "traversability")
"""Layers every :class:`LocalMap` holds."""


class LocalMap:
    """Robot-centric grid map that moves with the robot, cells fixed in the world frame.

    Args:
        cfg: size, resolution and update settings.
        center: world ``(x, y)`` the map is first centred on, m.
    """

    def __init__(self, cfg: MapConfig | None = None, center: ArrayLike = (0.0, 0.0)) -> None:
        self.cfg = cfg if cfg is not None else MapConfig()
        self.resolution = self.cfg.resolution
        self.n = round(self.cfg.size / self.resolution)
        self.origin_index = self._origin_for(_xy(center, "center"))
        self.layers: dict[str, FloatArray] = {k: np.full((self.n, self.n), np.nan) for k in LAYERS}
        self._last_update: float | None = None

    # --- geometry of the grid -------------------------------------------------------------
    def _origin_for(self, xy: FloatArray) -> NDArray[np.int64]:
        return np.floor(xy / self.resolution).astype(np.int64) - self.n // 2

    @property
    def center(self) -> FloatArray:
        """World ``(x, y)`` of the centre of the map's middle cell, m."""
        return np.asarray(
            (self.origin_index + self.n // 2 + 0.5) * self.resolution, dtype=np.float64
        )

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """World x of the cell centres along axis 0 and world y along axis 1, ``(n,)`` each."""
        ax = (np.arange(self.n) + 0.5) * self.resolution
        x0, y0 = self.origin_index * self.resolution
        return ax + x0, ax + y0

    def world_to_index(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Array indices ``(N, 2)`` of world points ``(N, 2)`` and whether each lies in the map."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        idx = np.floor(pts / self.resolution).astype(np.int64) - self.origin_index
        inside = np.all((idx >= 0) & (idx < self.n), axis=1)
        return idx, inside

    def index_to_world(self, idx: ArrayLike) -> FloatArray:
        """World ``(x, y)`` of the centres of array cells ``(N, 2)``."""
        return (np.asarray(idx, dtype=np.float64) + self.origin_index + 0.5) * self.resolution

    def move_to(self, xy: ArrayLike) -> None:
        """Recentre the map on world ``(x, y)``: shift every layer by whole cells (kept in the
        world frame), cells that enter the map unknown."""
        new = self._origin_for(_xy(xy, "xy"))
        di, dj = (new - self.origin_index).tolist()
        self.origin_index = new
        if di == 0 and dj == 0:
            return
        for name, arr in self.layers.items():
            self.layers[name] = _shifted(arr, int(di), int(dj))

    def due(self, stamp: float) -> bool:
        """Whether a scan at ``stamp`` (s) is due at ``map.update_rate``; marks it fused if so."""
        if self._last_update is not None and stamp - self._last_update < 1.0 / self.cfg.update_rate:
            return False
        self._last_update = stamp
        return True

    # --- elevation ------------------------------------------------------------------------
    def fuse_points(self, points: ArrayLike, sensor: ArrayLike | None = None) -> int:
        """Fuse a world point cloud ``(N, 3)`` into the elevation; returns the cells updated.

        ``sensor`` is the world position of the sensor: points outside ``[min_range, max_range]``
        from it are dropped and a point's variance grows with its range. Without it every point
        has ``point_variance``.
        """
        pts = _points(points)
        var = np.full(len(pts), self.cfg.point_variance)
        if sensor is not None:
            rng = np.linalg.norm(pts - _vec3(sensor), axis=1)
            keep = (rng >= self.cfg.min_range) & (rng <= self.cfg.max_range)
            pts = pts[keep]
            var = var[keep] + self.cfg.range_variance * rng[keep] ** 2
        flat, z, v = self._scan_max(pts, var)
        if flat.size:
            self._fuse_elevation(flat, z, v)
        return int(flat.size)

    def _scan_max(
        self, pts: FloatArray, var: FloatArray
    ) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        """Per cell of one scan, the highest point's height and variance."""
        idx, inside = self.world_to_index(pts[:, :2])
        flat_all = idx[inside, 0] * self.n + idx[inside, 1]
        z_all, v_all = pts[inside, 2], var[inside]
        order = np.lexsort((-z_all, flat_all))  # by cell, highest first
        flat_sorted = flat_all[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = flat_sorted[1:] != flat_sorted[:-1]
        pick = order[first]
        return flat_all[pick], z_all[pick], v_all[pick]

    def _fuse_elevation(self, flat: NDArray[np.int64], z: FloatArray, v: FloatArray) -> None:
        h = self.layers["elevation"].reshape(-1)
        p = self.layers["variance"].reshape(-1)
        h0, p0 = h[flat], p[flat]
        new = np.isnan(h0)
        if self.cfg.elevation_fusion == "max":
            higher = new | (z > h0)
            h[flat] = np.where(higher, z, h0)
            p[flat] = np.where(higher, v, p0)
            return
        jump = ~new & (z - h0 > self.cfg.mahalanobis_threshold * np.sqrt(p0 + v))
        gain = np.where(new | jump, 1.0, p0 / (p0 + v))
        h[flat] = np.where(new | jump, z, h0 + gain * (z - h0))
        p[flat] = np.where(new | jump, v, (1.0 - gain) * p0)

    def fuse_depth(
        self,
        depth: ArrayLike,
        K: ArrayLike,
        T_world_cam: ArrayLike,
        traversability: ArrayLike | None = None,
        confidence: ArrayLike | None = None,
    ) -> int:
        """Fuse a depth image (z-depth, m; ``K`` its intrinsics) into the elevation, and a
        traversability image (and a confidence image) of any size, resampled to the depth image,
        at the same points.

        Returns the elevation cells updated.
        """
        T = check_pose(T_world_cam, "T_world_cam")
        d = np.asarray(depth, dtype=np.float64)
        pts, rows, cols = depth_points(d, K, T, self.cfg.ray_stride)
        rng = np.linalg.norm(pts - T[:3, 3], axis=1)
        keep = (rng >= self.cfg.min_range) & (rng <= self.cfg.max_range)
        images = {
            layer: _trav_image(image, layer)  # checked before anything is fused
            for layer, image in (("traversability", traversability), ("confidence", confidence))
            if image is not None
        }
        n = self.fuse_points(pts[keep], T[:3, 3])
        for layer, image in images.items():
            values = _sample(image, rows[keep], cols[keep], d.shape)
            self.fuse_traversability_points(pts[keep], values, layer)
        return n

    # --- traversability -------------------------------------------------------------------
    def fuse_traversability_points(
        self, points: ArrayLike, values: ArrayLike, layer: str = "traversability"
    ) -> int:
        """Fuse traversability ``values`` ``(N,)`` measured at world points ``(N, 3)``: per cell
        the scan's mean, exponentially averaged into ``layer`` (made, unknown everywhere, if the
        map has none: e.g. ``confidence``); returns the cells updated."""
        if layer in ("elevation", "variance"):
            raise InputError(f"layer must be an image layer, not the map's {layer!r}")
        pts = _points(points)
        val = np.asarray(values, dtype=np.float64).reshape(-1)
        if val.shape != (len(pts),):
            raise InputError(f"values must be ({len(pts)},) like points, got shape {val.shape}")
        ok = np.isfinite(val)
        idx, inside = self.world_to_index(pts[ok, :2])
        flat = idx[inside, 0] * self.n + idx[inside, 1]
        count = np.bincount(flat, minlength=self.n * self.n)
        total = np.bincount(flat, weights=val[ok][inside], minlength=self.n * self.n)
        seen = np.flatnonzero(count)
        mean = total[seen] / count[seen]
        if layer not in self.layers:
            self.layers[layer] = np.full((self.n, self.n), np.nan)
        t = self.layers[layer].reshape(-1)
        old = t[seen]
        a = self.cfg.traversability_alpha
        t[seen] = np.where(np.isnan(old), mean, (1.0 - a) * old + a * mean)
        return int(seen.size)

    def raycast(
        self, K: ArrayLike, T_world_cam: ArrayLike, shape: tuple[int, int]
    ) -> tuple[FloatArray, NDArray[np.intp], NDArray[np.intp]]:
        """Cast the rays of every ``ray_stride``-th pixel of an ``(H, W)`` image through the
        elevation; returns the world points ``(M, 3)`` where rays first pass below the surface,
        with the rows and columns of their pixels (rays that hit nothing known are dropped)."""
        T = check_pose(T_world_cam, "T_world_cam")
        Kf = _intrinsics(K)
        s = self.cfg.ray_stride
        rows, cols = np.mgrid[s // 2 : shape[0] : s, s // 2 : shape[1] : s]
        rows, cols = rows.ravel(), cols.ravel()
        rays = np.stack([(cols - Kf[0, 2]) / Kf[0, 0], (rows - Kf[1, 2]) / Kf[1, 1],
                         np.ones(len(rows))], axis=1)  # fmt: skip
        rays = rays / np.linalg.norm(rays, axis=1, keepdims=True) @ T[:3, :3].T
        t = np.arange(self.cfg.min_range, self.cfg.max_range, self.resolution / 2)
        samples = T[:3, 3] + rays[:, None, :] * t[None, :, None]  # (P, S, 3)
        idx, inside = self.world_to_index(samples[..., :2].reshape(-1, 2))
        surface = np.full(idx.shape[0], np.nan)
        surface[inside] = self.layers["elevation"][idx[inside, 0], idx[inside, 1]]
        below = (samples[..., 2].reshape(-1) <= surface).reshape(samples.shape[:2])
        hit = below.any(axis=1)
        first = below.argmax(axis=1)[hit]
        return samples[np.flatnonzero(hit), first], rows[hit], cols[hit]

    def fuse_traversability(
        self,
        traversability: ArrayLike,
        K: ArrayLike,
        T_world_cam: ArrayLike,
        depth: ArrayLike | None = None,
    ) -> int:
        """Fuse a predicted traversability image ``(H, W)`` in [0, 1] seen with intrinsics ``K``
        (of that image) from ``T_world_cam``: each pixel lands at its depth point if a depth
        image of the same size is given, else where its ray meets the elevation."""
        trav = _trav_image(traversability)
        if depth is not None:
            d = np.asarray(depth, dtype=np.float64)
            if d.shape != trav.shape:
                raise InputError(
                    f"depth must have the traversability image's shape {trav.shape}, got {d.shape}"
                )
            T = check_pose(T_world_cam, "T_world_cam")
            pts, rows, cols = depth_points(d, K, T, self.cfg.ray_stride)
            rng = np.linalg.norm(pts - T[:3, 3], axis=1)
            keep = (rng >= self.cfg.min_range) & (rng <= self.cfg.max_range)
            pts, rows, cols = pts[keep], rows[keep], cols[keep]
        else:
            pts, rows, cols = self.raycast(K, T_world_cam, trav.shape)
        return self.fuse_traversability_points(pts, trav[rows, cols])


def _shifted(arr: FloatArray, di: int, dj: int) -> FloatArray:
    """``arr`` seen from an origin ``(di, dj)`` cells on: ``out[i, j] = arr[i + di, j + dj]``."""
    n0, n1 = arr.shape
    out = np.full_like(arr, np.nan)
    src0, dst0 = slice(max(di, 0), min(n0 + di, n0)), slice(max(-di, 0), min(n0 - di, n0))
    src1, dst1 = slice(max(dj, 0), min(n1 + dj, n1)), slice(max(-dj, 0), min(n1 - dj, n1))
    if src0.start < src0.stop and src1.start < src1.stop:
        out[dst0, dst1] = arr[src0, src1]
    return out


def _xy(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape[0] < 2 or not np.all(np.isfinite(arr[:2])):
        raise InputError(f"{name} must be a finite world (x, y), got {np.asarray(value).tolist()}")
    return arr[:2]


def _vec3(value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"sensor must be a finite world (x, y, z), got shape {arr.shape}")
    return arr


def _points(points: ArrayLike) -> FloatArray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"points must be an (N, 3) world point cloud, got shape {pts.shape}")
    return pts[np.all(np.isfinite(pts), axis=1)]


def _intrinsics(K: ArrayLike) -> FloatArray:
    Kf = np.asarray(K, dtype=np.float64)
    if Kf.shape != (3, 3) or not np.all(np.isfinite(Kf)) or Kf[0, 0] <= 0 or Kf[1, 1] <= 0:
        raise InputError(f"K must be a finite (3, 3) matrix with positive focal lengths, got {Kf}")
    return Kf


def _trav_image(image: ArrayLike, name: str = "traversability") -> FloatArray:
    t = np.asarray(image, dtype=np.float64)
    if t.ndim != 2 or t.size == 0:
        raise InputError(f"{name} must be a non-empty (H, W) image, got shape {t.shape}")
    return t


def _sample(
    image: FloatArray, rows: NDArray[np.intp], cols: NDArray[np.intp], shape: tuple[int, ...]
) -> FloatArray:
    """Values of ``image`` at pixels ``(rows, cols)`` of an image of ``shape`` (nearest)."""
    r = np.minimum((rows + 0.5) * image.shape[0] / shape[0], image.shape[0] - 1).astype(np.intp)
    c = np.minimum((cols + 0.5) * image.shape[1] / shape[1], image.shape[1] - 1).astype(np.intp)
    return image[r, c]
