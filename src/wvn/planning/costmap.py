"""Costmap and signed distance field from a traversability layer (paper IV-B).

The chosen layer of a :class:`~wvn.mapping.LocalMap` becomes a cost ``1 - traversability`` (unknown
cells cost 1 when ``planner.unknown_is_obstacle``, except within ``planner.blind_radius`` of the
robot, else 0), smoothed by a median filter
(``scipy.ndimage.median_filter``); cells costing more than ``1 - planner.threshold`` are obstacles,
except the disc the robot stands on. The signed distance field is the Euclidean distance transform
(``scipy.ndimage.distance_transform_edt``) of the free cells minus that of the obstacle cells, in
metres between cell centres: positive in free space (distance to the nearest obstacle cell),
negative inside obstacles (distance to the nearest free cell).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from wvn.config import PlannerConfig
from wvn.errors import InputError
from wvn.geometry import FloatArray
from wvn.mapping.local_map import LocalMap

__all__ = ["SignedDistanceField", "obstacle_mask", "planning_layer", "signed_distance"]


def _dijkstra(
    free: NDArray[np.bool_], sources: NDArray[np.bool_], start: FloatArray, resolution: float
) -> FloatArray:
    """Cost to a virtual goal node joined to each ``sources`` cell at cost ``start``."""
    n0, n1 = free.shape
    ids = np.arange(n0 * n1).reshape(n0, n1)
    rows, cols, weights = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = ids[max(-di, 0) : n0 - max(di, 0), max(-dj, 0) : n1 - max(dj, 0)]
        b = ids[max(di, 0) : n0 + min(di, 0) or None, max(dj, 0) : n1 + min(dj, 0) or None]
        ok = free.reshape(-1)[a.ravel()] & free.reshape(-1)[b.ravel()]
        w = resolution * np.hypot(di, dj)
        for u, v in ((a.ravel()[ok], b.ravel()[ok]), (b.ravel()[ok], a.ravel()[ok])):
            rows.append(u)
            cols.append(v)
            weights.append(np.full(u.size, w))
    src = np.flatnonzero(sources)
    rows.append(np.full(src.size, n0 * n1))
    cols.append(src)
    weights.append(start.reshape(-1)[src] + 1e-9)  # 0 would be no edge
    graph = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n0 * n1 + 1, n0 * n1 + 1),
    )
    dist = csgraph.dijkstra(graph, directed=True, indices=n0 * n1)
    return np.asarray(dist[:-1].reshape(n0, n1), dtype=np.float64)


def obstacle_mask(
    local_map: LocalMap, cfg: PlannerConfig, robot_xy: ArrayLike | None = None
) -> NDArray[np.bool_]:
    """Obstacle cells ``(n, n)`` of ``local_map``'s layer ``cfg.layer`` after the median filter;
    the cells within ``robot_radius`` of ``robot_xy`` (world, m) are free, and so are unknown
    cells within ``blind_radius`` of it (with ``occluded_obstacles``, only those the robot's
    disc reaches through unknown cells, and after the median)."""
    if cfg.layer not in local_map.layers:
        raise InputError(
            f"planner.layer {cfg.layer!r} is not a layer of the map (has "
            f"{sorted(local_map.layers)}); compute the geometric layers with "
            "wvn.mapping.add_geometric_layers"
        )
    trav = planning_layer(local_map, cfg)
    unknown = np.isnan(trav)
    distance = np.full(trav.shape, np.inf)
    if robot_xy is not None:
        xs, ys = local_map.cell_centers()
        xy = np.asarray(robot_xy, dtype=np.float64).reshape(-1)[:2]
        distance = np.hypot(xs[:, None] - xy[0], ys[None, :] - xy[1])
    disc = distance <= cfg.robot_radius
    if cfg.occluded_obstacles:
        near = distance <= cfg.blind_radius
        free_unknown = _blind_spot(unknown, near, disc) if cfg.unknown_is_obstacle else unknown
        cost = np.where(unknown, 1.0, 1.0 - trav)  # the median sees an unseen cell as blocked
        return (_median(cost, cfg) > 1.0 - cfg.threshold) & ~free_unknown & ~disc
    blocked = unknown & cfg.unknown_is_obstacle & (distance > cfg.blind_radius)
    cost = np.where(unknown, np.where(blocked, 1.0, 0.0), 1.0 - trav)
    return (_median(cost, cfg) > 1.0 - cfg.threshold) & ~disc


def planning_layer(local_map: LocalMap, cfg: PlannerConfig) -> FloatArray:
    """The layer ``cfg.layer`` of ``local_map`` the costmap is made from; with
    ``novel_obstacles`` (on the ``traversability`` layer), 0 where the geometric ``novel_layer``
    is below ``threshold`` and the fused ``confidence`` below ``novel_confidence`` (cells without
    a fused confidence are left as they are)."""
    trav = local_map.layers[cfg.layer]
    if not cfg.novel_obstacles or cfg.layer != "traversability":
        return trav
    confidence = local_map.layers.get("confidence")
    if confidence is None:
        return trav
    if cfg.novel_layer not in local_map.layers:
        raise InputError(
            f"planner.novel_layer {cfg.novel_layer!r} is not a layer of the map (it has a "
            "confidence layer to gate it with); compute the geometric layers with "
            "wvn.mapping.add_geometric_layers"
        )
    with np.errstate(invalid="ignore"):
        novel = (local_map.layers[cfg.novel_layer] < cfg.threshold) & (
            confidence < cfg.novel_confidence
        )
    return np.where(novel & ~np.isnan(trav), 0.0, trav)


def _median(cost: FloatArray, cfg: PlannerConfig) -> FloatArray:
    if cfg.median_size <= 1:
        return cost
    return np.asarray(ndimage.median_filter(cost, size=cfg.median_size, mode="nearest"))


def _blind_spot(
    unknown: NDArray[np.bool_], near: NDArray[np.bool_], disc: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """The unknown cells of ``near`` joined to the robot's ``disc`` through unknown cells of
    ``near`` (8-connected): the ground at its feet the camera never saw, not the unseen core of a
    trunk or a bush that seen cells enclose."""
    zone = (unknown & near) | disc
    labels, _ = ndimage.label(zone, structure=np.ones((3, 3), dtype=bool))
    touching = np.unique(labels[disc & zone])
    return unknown & near & np.isin(labels, touching[touching > 0])


def signed_distance(obstacles: NDArray[np.bool_], resolution: float) -> FloatArray:
    """Signed distance field, m, of an obstacle mask: cell centre to the nearest obstacle cell's
    centre in free space, minus the distance to the nearest free cell inside obstacles. Without any
    obstacle every cell gets ``inf``; without free cells, ``-inf``."""
    if not obstacles.any():
        return np.full(obstacles.shape, np.inf)
    if obstacles.all():
        return np.full(obstacles.shape, -np.inf)
    outside = np.asarray(ndimage.distance_transform_edt(~obstacles), dtype=np.float64)
    inside = np.asarray(ndimage.distance_transform_edt(obstacles), dtype=np.float64)
    return (outside - inside) * resolution


@dataclass
class SignedDistanceField:
    """A signed distance field on a map's grid, looked up in world coordinates.

    Attributes:
        values: ``(n, n)`` signed distances, m (axis 0 world x, axis 1 world y).
        origin_index: world cell index of array cell ``(0, 0)``.
        resolution: cell side, m.
        outside: value returned for points beyond the grid, m.
        unknown: cells never seen (``None``: not tracked).
    """

    values: FloatArray
    origin_index: NDArray[np.int64]
    resolution: float
    outside: float
    unknown: NDArray[np.bool_] | None = None
    """``(n, n)`` cells never seen, if known: the frontier a goal beyond them is reached through."""

    @classmethod
    def from_map(
        cls, local_map: LocalMap, cfg: PlannerConfig, robot_xy: ArrayLike | None = None
    ) -> SignedDistanceField:
        """The SDF of ``local_map``'s costmap (see :func:`obstacle_mask`); beyond the map is
        an obstacle when unknown cells are, else free."""
        values = signed_distance(obstacle_mask(local_map, cfg, robot_xy), local_map.resolution)
        outside = -local_map.resolution if cfg.unknown_is_obstacle else np.inf
        unknown = np.isnan(local_map.layers[cfg.layer])
        return cls(values, local_map.origin_index.copy(), local_map.resolution, outside, unknown)

    def index(self, xy: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Array indices ``(..., 2)`` of world points ``(..., 2)`` and whether each is inside."""
        pts = np.asarray(xy, dtype=np.float64)
        idx = np.floor(pts / self.resolution).astype(np.int64) - self.origin_index
        n0, n1 = self.values.shape
        inside = (idx[..., 0] >= 0) & (idx[..., 0] < n0) & (idx[..., 1] >= 0) & (idx[..., 1] < n1)
        return idx, inside

    def lookup(self, grid: FloatArray, xy: ArrayLike, outside: float | FloatArray) -> FloatArray:
        """Values of an ``(n, n)`` ``grid`` on this field's cells at world points ``(..., 2)``;
        ``outside`` (a scalar or one value per point) beyond the grid."""
        idx, inside = self.index(xy)
        out = np.array(np.broadcast_to(outside, inside.shape), dtype=np.float64)
        out[inside] = grid[idx[inside][:, 0], idx[inside][:, 1]]
        return out

    def at(self, xy: ArrayLike) -> FloatArray:
        """Signed distance at world points ``(..., 2)`` (the value of the cell they lie in)."""
        return self.lookup(self.values, xy, self.outside)

    def cost_to_go(
        self, goal: ArrayLike, radius: float, start: ArrayLike | None = None
    ) -> FloatArray:
        """Shortest path length, m, from each cell to the world ``goal`` ``(x, y)`` through cells
        more than ``radius`` from obstacles (8-connected, Dijkstra); inf where none exists.

        A goal beyond the map, in an obstacle or in unknown cells is reached through the free
        cells of the border, of the frontier (within ``radius`` plus two cells of an unknown
        cell) or within that distance of the goal, each at its straight-line distance.
        If that leaves the cell of ``start`` (world ``(x, y)``) without a path, any free cell
        is a way out at its straight-line distance to the goal (head for the known cell nearest
        to it: what lies beyond may open up).
        """
        g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        free = self.values > radius
        xs, ys = self.cell_centers()
        straight = np.hypot(xs[:, None] - g[0], ys[None, :] - g[1])
        gi, inside = self.index(g)
        if inside and free[gi[0], gi[1]]:
            sources = np.zeros_like(free)
            sources[gi[0], gi[1]] = True
            straight = np.zeros_like(straight)
        else:
            border = np.zeros_like(free)
            border[[0, -1], :] = border[:, [0, -1]] = True
            reach = radius + 2 * self.resolution
            if self.unknown is not None and self.unknown.any():
                near = ndimage.distance_transform_edt(~self.unknown) * self.resolution <= reach
                border |= near
            sources = free & (border | (straight <= reach))
        dist = _dijkstra(free, sources, straight, self.resolution)
        if start is not None:
            si, s_inside = self.index(np.asarray(start, dtype=np.float64).reshape(-1)[:2])
            if s_inside and not np.isfinite(dist[si[0], si[1]]):
                dist = _dijkstra(free, free, np.hypot(xs[:, None] - g[0], ys[None, :] - g[1]),
                                 self.resolution)  # fmt: skip
        return dist

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """World x of the cell centres along axis 0 and world y along axis 1."""
        n0, n1 = self.values.shape
        x0, y0 = self.origin_index * self.resolution
        return (np.arange(n0) + 0.5) * self.resolution + x0, (
            np.arange(n1) + 0.5
        ) * self.resolution + y0
