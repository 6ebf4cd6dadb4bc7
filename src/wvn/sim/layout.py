"""Seeded layout of a simulated field world: terrain, ground classes, path, route, objects, views.

Pure numpy, no MuJoCo: :func:`generate_layout` turns a preset name and a seed into a
:class:`Layout` that :mod:`wvn.sim.worlds` assembles into an MJCF model. Rasters use the map
convention: row ``i`` lies at ``y = -size / 2 + (i + 0.5) * cell`` (y up), column ``j`` at
``x = -size / 2 + (j + 0.5) * cell``; the elevation grid's nodes lie on the borders instead
(``y = -size / 2 + i * size / (n - 1)``).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from wvn.errors import InputError
from wvn.sim.terrain import TerrainClass
from wvn.sim.textures import fractal_noise

__all__ = [
    "PRESETS",
    "Layout",
    "ObjectKind",
    "WorldObject",
    "bilinear",
    "generate_layout",
    "resample_polyline",
]

FloatArray = NDArray[np.float64]
ObjectKind = Literal["tree", "fir", "bush", "rock", "tall_grass", "mud"]
BLOCKING_KINDS = frozenset({"tree", "fir", "bush", "rock"})
PRESETS = ("hilly", "forest", "grass-lake", "flat")
"""World presets understood by :func:`generate_layout`."""

MUD_CLEARING = 2.0
"""Distance, m, between the two route-side mud patches and any tree, bush or rock: room for the
demonstration to lead the robot into them."""
MUD_START_DISTANCE = 10.0
"""Route-side mud lies at least this far, m, from the start of the route, which the
demonstration does not leave."""
ELEVATION_CELL = 0.25
"""Spacing of the elevation grid, m."""


@dataclass(frozen=True)
class WorldObject:
    """One object of a world, placed on the terrain.

    Attributes:
        kind: ``tree`` (deciduous, fruit-bearing in ``hilly``), ``fir``, ``bush``, ``rock``,
            ``tall_grass`` (a patch of blades the robot passes through) or ``mud`` (a ground patch).
        x, y: centre in the world, m.
        radius: trunk radius for trees; footprint radius for the other kinds, m.
        height: height of the object above the ground, m; 0 picks the kind's default.
    """

    kind: ObjectKind
    x: float
    y: float
    radius: float
    height: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("tree", "fir", "bush", "rock", "tall_grass", "mud"):
            raise InputError(
                "WorldObject.kind must be tree, fir, bush, rock, tall_grass or mud, "
                f"got {self.kind!r}"
            )
        if not self.radius > 0:
            raise InputError(f"WorldObject.radius must be > 0, got {self.radius}")


@dataclass(frozen=True)
class Layout:
    """Everything of a world that is not MuJoCo: rasters, objects, route and test viewpoints.

    Attributes:
        preset, seed, size: what generated it; ``size`` is the side of the square world, m.
        heights: ``(N, N)`` elevation grid, m (nodes on the world's border, map convention).
        class_map: ``(T, T)`` uint8 :class:`TerrainClass` of the ground (map convention).
        path: ``(P, 2)`` centreline of the dirt path, closed loop, m (empty for ``flat``).
        route: ``(M, 2)`` closed loop the demonstration operator drives, 0.1 m spacing.
        objects: the placed objects.
        held_out: ``(4, 4)`` ground poses (x forward, y left, z up) looking at hard terrain.
        water_level: height of the lake surface, m, or ``None`` without a lake.
        lake: ``(x, y, radius)`` of the lake, or ``None``.
        tint: RGB multiplier of the ground texture.
    """

    preset: str
    seed: int
    size: float
    heights: FloatArray
    class_map: NDArray[np.uint8]
    path: FloatArray
    route: FloatArray
    objects: tuple[WorldObject, ...]
    held_out: tuple[FloatArray, ...]
    water_level: float | None = None
    lake: tuple[float, float, float] | None = None
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def texel(self) -> float:
        """Side of one class-map cell, m."""
        return self.size / self.class_map.shape[0]

    def height_at(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
        """Terrain height, m, at world points (any broadcastable shapes), bilinear in the grid."""
        return bilinear(
            self.heights,
            self.size,
            np.asarray(x, dtype=np.float64),
            np.asarray(y, dtype=np.float64),
        )

    def class_at(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.uint8]:
        """Ground :class:`TerrainClass` at world points (nearest class-map cell)."""
        t = self.class_map.shape[0]
        j = np.clip(((np.asarray(x) + self.size / 2) / self.texel).astype(np.int64), 0, t - 1)
        i = np.clip(((np.asarray(y) + self.size / 2) / self.texel).astype(np.int64), 0, t - 1)
        return self.class_map[i, j]


@dataclass(frozen=True)
class _Style:
    """Per-preset numbers of the generator (counts are per 44 m x 44 m)."""

    max_slope: float
    path_width: float
    n_trees: int = 0
    n_firs: int = 0
    n_bushes: int = 0
    n_rocks: int = 0
    n_grass: int = 0
    n_mud: int = 0
    grass_radius: tuple[float, float] = (1.2, 3.0)
    lake_radius: float = 0.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    extra: dict[str, float] = field(default_factory=dict)


_STYLES: dict[str, _Style] = {
    "hilly": _Style(
        max_slope=0.16, path_width=1.2, n_trees=22, n_bushes=30, n_rocks=10, n_grass=16, n_mud=5
    ),
    "forest": _Style(
        max_slope=0.09,
        path_width=1.0,
        n_firs=50,
        n_trees=4,
        n_bushes=26,
        n_rocks=16,
        n_grass=14,
        n_mud=4,
        grass_radius=(1.0, 2.5),
        tint=(0.85, 0.9, 0.85),
    ),
    "grass-lake": _Style(
        max_slope=0.08,
        path_width=1.6,
        n_trees=8,
        n_firs=5,
        n_bushes=10,
        n_rocks=6,
        n_grass=18,
        n_mud=3,
        grass_radius=(1.8, 3.6),
        lake_radius=4.5,
        tint=(1.05, 1.05, 0.95),
    ),
    "flat": _Style(max_slope=0.0, path_width=0.0),
}


def bilinear(grid: FloatArray, size: float, x: FloatArray, y: FloatArray) -> FloatArray:
    """Bilinear sample of a node grid ``(N, N)`` spanning ``[-size/2, size/2]^2`` at ``x, y``."""
    n = grid.shape[0]
    fx = np.clip((x + size / 2) / size * (n - 1), 0.0, n - 1 - 1e-9)
    fy = np.clip((y + size / 2) / size * (n - 1), 0.0, n - 1 - 1e-9)
    j, i = fx.astype(np.int64), fy.astype(np.int64)
    tx, ty = fx - j, fy - i
    top = grid[i, j] * (1 - tx) + grid[i, j + 1] * tx
    bottom = grid[i + 1, j] * (1 - tx) + grid[i + 1, j + 1] * tx
    return np.asarray(top * (1 - ty) + bottom * ty, dtype=np.float64)


def resample_polyline(points: FloatArray, spacing: float, closed: bool) -> FloatArray:
    """Points ``(M, 2)`` evenly spaced by ``spacing`` along a polyline ``(P, 2)``."""
    pts = np.vstack([points, points[:1]]) if closed else points
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(s[-1] / spacing))
    t = np.linspace(0.0, s[-1], n, endpoint=not closed)
    return np.stack([np.interp(t, s, pts[:, 0]), np.interp(t, s, pts[:, 1])], axis=1)


def _rng(preset: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(preset.encode())]))


def _elevation(rng: np.random.Generator, style: _Style, size: float) -> FloatArray:
    n = round(size / ELEVATION_CELL) + 1
    if style.max_slope == 0.0:
        return np.zeros((n, n))
    h = fractal_noise(rng, (n, n), cells=2, octaves=4, persistence=0.45).astype(np.float64)
    gy, gx = np.gradient(h, size / (n - 1))
    slope = float(np.percentile(np.hypot(gx, gy), 95))
    return (h - h.mean()) * (style.max_slope / max(slope, 1e-9))


def _loop(rng: np.random.Generator, size: float, min_radius: float) -> FloatArray:
    """A closed, smooth, roughly elliptic loop ``(P, 2)`` around the world centre."""
    theta = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    a2, a3 = rng.uniform(0.05, 0.12), rng.uniform(0.03, 0.08)
    r = (
        1
        + a2 * np.sin(2 * theta + rng.uniform(0, 2 * np.pi))
        + a3 * np.sin(3 * theta + rng.uniform(0, 2 * np.pi))
    )
    r0 = max(0.3 * size, min_radius / (1 - a2 - a3))
    centre = rng.uniform(-0.02 * size, 0.02 * size, 2)
    pts = centre + r0 * r[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    return resample_polyline(pts, 0.1, closed=True)


def _normals(route: FloatArray) -> FloatArray:
    """Left unit normals ``(M, 2)`` of a closed polyline."""
    tangent = np.roll(route, -1, axis=0) - np.roll(route, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def _detour(path: FloatArray, centre: int, half_len: float, offset: float) -> FloatArray:
    """Lateral offsets ``(P,)`` of a smooth bump off a closed path, ``offset`` m at ``centre``."""
    n = len(path)
    ds = np.arange(n) - centre
    ds = (ds + n // 2) % n - n // 2
    s = ds * 0.1
    bump = np.where(np.abs(s) < half_len, 0.5 * (1 + np.cos(np.pi * s / half_len)), 0.0)
    return offset * bump


def _paint_blob(
    rng: np.random.Generator,
    target: NDArray[np.uint8],
    size: float,
    cx: float,
    cy: float,
    r: float,
    value: int,
    keep: int | None = None,
) -> None:
    """Set ``target`` ``(T, T)`` to ``value`` in a blob with a wobbly border around ``(cx, cy)``.

    Cells holding ``keep`` are left as they are.
    """
    t = target.shape[0]
    cell = size / t
    j0, j1 = (
        int(np.clip((v + size / 2) / cell, 0, t)) for v in (cx - 1.3 * r, cx + 1.3 * r + cell)
    )
    i0, i1 = (
        int(np.clip((v + size / 2) / cell, 0, t)) for v in (cy - 1.3 * r, cy + 1.3 * r + cell)
    )
    dx = -size / 2 + (np.arange(j0, j1) + 0.5) * cell - cx
    dy = -size / 2 + (np.arange(i0, i1) + 0.5) * cell - cy
    theta = np.arctan2(dy[:, None], dx[None, :])
    wobble = np.zeros_like(theta)
    for k in (2, 3, 5):
        wobble += rng.uniform(0.03, 0.09) * np.sin(k * theta + rng.uniform(0, 2 * np.pi))
    inside = np.hypot(dx[None, :], dy[:, None]) < r * (1 + wobble)
    window = target[i0:i1, j0:j1]
    if keep is not None:
        inside &= window != keep
    window[inside] = value


def _path_distance(path: FloatArray, size: float, t: int) -> FloatArray:
    """Distance ``(T, T)``, m, from each class-map cell to the closed polyline ``path``."""
    scale = t / size
    pix = np.round((path + size / 2) * scale * 8).astype(np.int32)  # 3 fractional bits
    canvas = np.full((t, t), 255, dtype=np.uint8)
    cv2.polylines(canvas, [pix.reshape(-1, 1, 2)], isClosed=True, color=0, thickness=1, shift=3)
    return cv2.distanceTransform(canvas, cv2.DIST_L2, 5).astype(np.float64) / scale


class _Placer:
    """Rejection sampling of objects away from the route and from each other."""

    def __init__(
        self,
        rng: np.random.Generator,
        size: float,
        route: FloatArray,
        class_map: NDArray[np.uint8],
        keepout: Sequence[tuple[float, float, float]] = (),
    ) -> None:
        self.rng = rng
        self.size = size
        self.route_tree = cKDTree(route) if len(route) else None
        self.objects: list[WorldObject] = []
        self.class_map = class_map
        self.keepout = list(keepout)

    def class_at(self, x: float, y: float) -> int:
        t = self.class_map.shape[0]
        j = int(np.clip((x + self.size / 2) / self.size * t, 0, t - 1))
        i = int(np.clip((y + self.size / 2) / self.size * t, 0, t - 1))
        return int(self.class_map[i, j])

    def route_distance(self, x: float, y: float) -> float:
        return float(self.route_tree.query([x, y])[0]) if self.route_tree is not None else np.inf

    def free(self, x: float, y: float, r: float, gap: float, blocking: bool) -> bool:
        if any(np.hypot(kx - x, ky - y) < r + kr for kx, ky, kr in self.keepout):
            return False
        if not blocking:
            return True
        return all(
            o.kind not in BLOCKING_KINDS or np.hypot(o.x - x, o.y - y) >= r + o.radius + gap
            for o in self.objects
        )

    def place(
        self,
        kind: ObjectKind,
        radius: tuple[float, float],
        route_gap: tuple[float, float],
        gap: float,
        height: tuple[float, float] = (0.0, 0.0),
        avoid: Sequence[int] = (),
        tries: int = 300,
        clearing: float | None = None,
        apart: Sequence[tuple[float, float, float]] = (),
    ) -> WorldObject | None:
        margin = 1.5
        for _ in range(tries):
            r = float(self.rng.uniform(*radius))
            x, y = (
                float(v)
                for v in self.rng.uniform(-self.size / 2 + margin, self.size / 2 - margin, 2)
            )
            if not route_gap[0] <= self.route_distance(x, y) - r <= route_gap[1]:
                continue
            if not self.free(x, y, r, gap, kind in BLOCKING_KINDS):
                continue
            if clearing is not None and not self.free(x, y, r, clearing, True):
                continue
            if any(np.hypot(ax - x, ay - y) < r + d for ax, ay, d in apart):
                continue
            if self.class_at(x, y) in avoid:
                continue
            obj = WorldObject(kind, x, y, r, float(self.rng.uniform(*height)))
            self.objects.append(obj)
            return obj
        return None


def generate_layout(
    preset: str,
    seed: int,
    size: float,
    texture_size: int,
    n_held_out: int = 24,
    extra_objects: Sequence[WorldObject] = (),
) -> Layout:
    """Seeded layout of a world preset (one of :data:`PRESETS`).

    Args:
        preset: ``hilly``, ``forest``, ``grass-lake`` or ``flat`` (no path, no objects).
        seed: layout seed; the same ``(preset, seed, size, texture_size)`` gives the same layout.
        size: side of the square world, m.
        texture_size: side ``T`` of the class map, cells.
        n_held_out: number of held-out viewpoints.
        extra_objects: objects added as given after the generated ones (their mud and tall grass
            are painted into the class map).

    Raises:
        InputError: unknown preset.
    """
    if preset not in _STYLES:
        raise InputError(f"unknown world preset {preset!r}; choose one of {list(PRESETS)}")
    style = _STYLES[preset]
    rng = _rng(preset, seed)
    t = texture_size
    heights = _elevation(rng, style, size)
    area = (size / 44.0) ** 2

    lake: tuple[float, float, float] | None = None
    water_level: float | None = None
    if style.lake_radius > 0:
        lx, ly = rng.uniform(-1.0, 1.0, 2)
        lake = (float(lx), float(ly), style.lake_radius)
        heights, water_level = _carve_lake(heights, size, lake)

    if preset == "flat":
        theta = np.linspace(-np.pi / 2, 1.5 * np.pi, 503, endpoint=False)
        path = np.zeros((0, 2))
        route = resample_polyline(
            np.stack([8 * np.cos(theta), 8 + 8 * np.sin(theta)], axis=1), 0.1, True
        )
    else:
        min_r = (lake[2] * 1.3 + 4.0) if lake else 0.0
        path = _loop(rng, size, min_r)
        route = path.copy()

    class_map = np.full((t, t), TerrainClass.SHORT_GRASS, dtype=np.uint8)
    layout_rng_objects: list[WorldObject] = []
    if len(path):
        dist = _path_distance(path, size, t)
        edge = 0.15 * (fractal_noise(rng, (t, t), cells=24, octaves=2) - 0.5)
        class_map[dist < style.path_width / 2 + edge] = TerrainClass.DIRT_PATH
        normals = _normals(path)
        n = len(path)
        # twice per lap the operator leaves the path through a patch of tall grass, and twice it
        # walks around a tree standing on the path
        i0 = int(rng.integers(n))
        jitter = [int(j) for j in rng.integers(-n // 16, n // 16, size=3)]
        grass_at = [i0, (i0 + n // 2 + jitter[0]) % n]
        trees_at = [(i0 + n // 4 + jitter[1]) % n, (i0 + 3 * n // 4 + jitter[2]) % n]
        sides = [1.0 if rng.random() < 0.5 else -1.0 for _ in range(4)]
        offsets = np.zeros(n)
        for i, side in zip(grass_at, sides[:2], strict=True):
            offsets += _detour(path, i, 7.0, side * 3.0)
        for i, side in zip(trees_at, sides[2:], strict=True):
            offsets += _detour(path, i, 3.0, side * 1.6)
        route = path + normals * offsets[:, None]
        for i in grass_at:
            radius, height = float(rng.uniform(2.4, 3.0)), float(rng.uniform(1.0, 1.3))
            layout_rng_objects.append(
                WorldObject("tall_grass", float(route[i, 0]), float(route[i, 1]), radius, height)
            )
        for i, side in zip(trees_at, sides[2:], strict=True):
            tx, ty = path[i] - normals[i] * side * 0.1
            kind: ObjectKind = "fir" if preset == "forest" else "tree"
            layout_rng_objects.append(WorldObject(kind, float(tx), float(ty), 0.2))

    keepout = [(lake[0], lake[1], lake[2] * 1.05)] if lake is not None else []
    placer = _Placer(rng, size, route if preset != "flat" else np.zeros((0, 2)), class_map, keepout)
    placer.objects.extend(layout_rng_objects)
    dirt = (int(TerrainClass.DIRT_PATH),)
    # trees beside the route: the operator passes close to them
    for _ in range(3 if len(path) else 0):
        placer.place(
            "fir" if preset == "forest" else "tree", (0.15, 0.25), (0.9, 1.4), 2.0, avoid=dirt
        )
    for _ in range(round(style.n_trees * area)):
        placer.place("tree", (0.12, 0.22), (1.2, np.inf), 2.0, avoid=dirt)
    for _ in range(round(style.n_firs * area)):
        placer.place("fir", (0.14, 0.3), (1.2, np.inf), 1.6, avoid=dirt)
    for _ in range(round(style.n_bushes * area)):
        placer.place("bush", (0.5, 1.1), (0.9, np.inf), 0.4, avoid=dirt)
    for _ in range(round(style.n_rocks * area)):
        placer.place("rock", (0.25, 0.6), (0.9, np.inf), 0.5, avoid=dirt)
    for _ in range(round(style.n_grass * area)):
        placer.place(
            "tall_grass", style.grass_radius, (-np.inf, np.inf), 0.0, height=(1.0, 1.5), avoid=dirt
        )
    beside: list[WorldObject] = []
    for k in range(round(style.n_mud * area)):
        # some mud lies right beside the route, where the demonstration's camera sees it, in a
        # clearing the operator can lead the robot into
        if k < 2 and len(route):
            # apart from each other and from the start, where the route cannot detour
            apart = [(float(route[0, 0]), float(route[0, 1]), MUD_START_DISTANCE)]
            apart += [(m.x, m.y, m.radius + MUD_CLEARING) for m in beside]
            mud = placer.place(
                "mud", (0.9, 1.8), (1.0, 2.0), 0.0, tries=2000, clearing=MUD_CLEARING, apart=apart
            )
            beside += [mud] if mud is not None else []
        else:
            placer.place("mud", (0.9, 1.8), (1.0, np.inf), 0.0)
    objects = [*placer.objects, *extra_objects]

    for o in objects:
        if o.kind == "tall_grass":
            _paint_blob(
                rng,
                class_map,
                size,
                o.x,
                o.y,
                o.radius,
                TerrainClass.TALL_GRASS,
                TerrainClass.DIRT_PATH,
            )
    for o in objects:
        if o.kind == "mud":
            _paint_blob(rng, class_map, size, o.x, o.y, o.radius, TerrainClass.MUD)
    if water_level is not None and lake is not None:
        h_cells = cv2.resize(heights.astype(np.float32), (t, t), interpolation=cv2.INTER_LINEAR)
        centres = -size / 2 + (np.arange(t) + 0.5) * (size / t)
        in_lake = np.hypot(centres[None, :] - lake[0], centres[:, None] - lake[1]) < 1.1 * lake[2]
        class_map[in_lake & (h_cells < water_level + 0.06) & (h_cells >= water_level)] = (
            TerrainClass.MUD
        )
        class_map[in_lake & (h_cells < water_level)] = TerrainClass.WATER

    result = Layout(
        preset=preset,
        seed=seed,
        size=size,
        heights=heights,
        class_map=class_map,
        path=path,
        route=resample_polyline(route, 0.1, closed=True),
        objects=tuple(objects),
        held_out=(),
        water_level=water_level,
        lake=lake,
        tint=style.tint,
    )
    views = _held_out(rng, result, n_held_out)
    return Layout(**{**result.__dict__, "held_out": views})


def _carve_lake(
    heights: FloatArray, size: float, lake: tuple[float, float, float]
) -> tuple[FloatArray, float]:
    """Flatten the land around the lake, dig its bowl; returns new heights and the water level."""
    n = heights.shape[0]
    g = np.linspace(-size / 2, size / 2, n)
    lx, ly, lr = lake
    d = np.hypot(g[None, :] - lx, g[:, None] - ly)
    ring = (d > lr) & (d < 1.4 * lr)
    rim = float(np.median(heights[ring]))
    blend = np.clip((d - lr) / (1.5 * lr), 0.0, 1.0)
    blend = blend * blend * (3 - 2 * blend)
    h = rim + (heights - rim) * blend
    level = rim - 0.1
    h = np.where(d < lr, rim - 0.9 * (1 - (d / lr) ** 2), h)
    h = np.where((d >= lr) & (d < 1.7 * lr), np.maximum(h, level + 0.08), h)
    return h, level


def _held_out(rng: np.random.Generator, layout: Layout, n: int) -> tuple[FloatArray, ...]:
    """Ground poses ``(4, 4)`` facing tall grass, mud, trees, bushes, rocks or water up close."""
    by_kind: dict[str, list[WorldObject]] = {}
    for o in layout.objects:
        by_kind.setdefault("tree" if o.kind == "fir" else o.kind, []).append(o)
    order = ["tall_grass", "mud", "tree", "bush", "tall_grass", "rock", "mud", "water"]
    blocking = [o for o in layout.objects if o.kind in BLOCKING_KINDS]
    traversable = (TerrainClass.DIRT_PATH, TerrainClass.SHORT_GRASS, TerrainClass.TALL_GRASS)
    views: list[FloatArray] = []
    k = 0
    while len(views) < n and k < 40 * max(n, 1):
        kind = order[k % len(order)]
        k += 1
        if kind == "water":
            if layout.lake is None:
                continue
            tx, ty, tr = layout.lake
        else:
            pool = by_kind.get(kind)
            if not pool:
                continue
            o = pool[int(rng.integers(len(pool)))]
            tx, ty, tr = o.x, o.y, o.radius
        near = {"tree": (1.0, 2.5), "water": (0.3, 1.5), "mud": (0.3, 1.2)}.get(kind, (0.6, 1.8))
        d = tr + float(rng.uniform(*near))
        bearing = float(rng.uniform(-np.pi, np.pi))
        x, y = tx - d * np.cos(bearing), ty - d * np.sin(bearing)
        if max(abs(x), abs(y)) > layout.size / 2 - 4.0:
            continue
        cls = int(layout.class_at(x, y))
        if cls not in traversable or (kind != "tall_grass" and cls == TerrainClass.TALL_GRASS):
            continue
        if any(np.hypot(o.x - x, o.y - y) < o.radius + 0.7 for o in blocking):
            continue
        yaw = bearing + float(rng.uniform(-0.3, 0.3))
        T = np.eye(4)
        T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        T[:3, 3] = [x, y, float(layout.height_at(x, y))]
        views.append(T)
    return tuple(views)
