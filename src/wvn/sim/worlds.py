"""Simulated field worlds as MuJoCo MJCF: terrain, vegetation, rocks, mud, a lake, and a sky.

:func:`build_world` turns a preset and a seed into a :class:`World`: a self-contained MJCF
document with its textures as in-memory PNG assets, plus what the MJCF does not say (the ground's
class map, the geom -> class table, the operator's route, held-out viewpoints). The same
``(preset, seed, config)`` always gives the same MJCF text and the same asset bytes.

Collision groups: obstacles (tree trunks, bushes, rocks) have ``contype = conaffinity = 2``, like
the robot; the ground, tree canopies, water and tall grass have 0, so the robot passes through tall
grass (visual only) and is blocked by obstacles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from wvn.config import SimConfig
from wvn.sim.layout import Layout, WorldObject, generate_layout
from wvn.sim.terrain import TerrainClass
from wvn.sim.textures import encode_png, ground_texture, object_texture

__all__ = [
    "CAMERA_NAME",
    "GROUND_GEOM",
    "ROBOT_MARKER",
    "World",
    "build_world",
    "vertical_fov_deg",
]

FloatArray = NDArray[np.float64]

GROUND_GEOM = "ground"
"""Name of the terrain geom; its pixels take the class of the class map under them."""
CAMERA_NAME = "wvn_camera"
"""Name of the world camera that every frame is rendered from (its pose is set per frame)."""
ROBOT_MARKER = "<!-- robot -->"
"""Comment in the world MJCF's worldbody where :meth:`World.compose` inserts a robot."""
_ACTUATOR_MARKER = "<!-- actuators -->"
_SKY_TOP = (0.42, 0.60, 0.86)
_SKY_HORIZON = (0.80, 0.86, 0.92)
_BLADE_DENSITY = 80.0  # blades per m^2 of tall grass
_GRASS_SHADES = ((0.62, 0.66, 0.27), (0.50, 0.58, 0.22), (0.72, 0.70, 0.36))


@dataclass(frozen=True)
class World:
    """A generated world: its MJCF and everything about it the MJCF does not say.

    Attributes:
        layout: the seeded layout (terrain heights, class map, objects, route, held-out views).
        mjcf: complete MJCF document of the world alone (no robot), loadable with :attr:`assets`.
        assets: ``{file name: PNG bytes}`` of the textures named in :attr:`mjcf`.
        geom_classes: ``{geom name: TerrainClass}`` of every named geom but the ground.
    """

    layout: Layout
    mjcf: str
    assets: Mapping[str, bytes]
    geom_classes: Mapping[str, TerrainClass]

    @property
    def preset(self) -> str:
        return self.layout.preset

    @property
    def seed(self) -> int:
        return self.layout.seed

    @property
    def size(self) -> float:
        """Side of the square world, m."""
        return self.layout.size

    @property
    def route(self) -> FloatArray:
        """``(M, 2)`` closed route of the demonstration operator, m."""
        return self.layout.route

    @property
    def objects(self) -> tuple[WorldObject, ...]:
        return self.layout.objects

    @property
    def start(self) -> FloatArray:
        """``(4, 4)`` ground pose at the route's first point, facing along it."""
        p, q = self.layout.route[0], self.layout.route[1]
        yaw = math.atan2(q[1] - p[1], q[0] - p[0])
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:3, 3] = [p[0], p[1], float(self.height_at(p[0], p[1]))]
        return T

    def height_at(self, x: FloatArray | float, y: FloatArray | float) -> FloatArray:
        """Terrain height, m, at world points (the lake's bed under the water)."""
        return self.layout.height_at(x, y)

    def class_at(self, x: FloatArray | float, y: FloatArray | float) -> NDArray[np.uint8]:
        """Ground :class:`TerrainClass` at world points."""
        return self.layout.class_at(x, y)

    def save(self, directory: str | Path) -> Path:
        """Write the MJCF as ``world.xml`` beside its texture PNGs into ``directory`` (created if
        needed); returns the XML's path, loadable with ``mujoco.MjModel.from_xml_path``."""
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        for name, data in self.assets.items():
            (out / name).write_bytes(data)
        xml = out / "world.xml"
        xml.write_text(self.mjcf)
        return xml

    def compose(self, robot_body: str = "", actuators: str = "") -> str:
        """The world MJCF with a robot's ``<body>`` XML and its actuator elements inserted."""
        xml = self.mjcf.replace(ROBOT_MARKER, robot_body, 1)
        return xml.replace(
            _ACTUATOR_MARKER, f"<actuator>{actuators}</actuator>" if actuators else "", 1
        )


def vertical_fov_deg(hfov_deg: float, height: int, width: int) -> float:
    """Vertical field of view, deg, of a centred pinhole with square pixels and horizontal FoV."""
    return math.degrees(2 * math.atan(math.tan(math.radians(hfov_deg) / 2) * height / width))


def build_world(
    preset: str | None = None,
    seed: int | None = None,
    cfg: SimConfig | None = None,
    extra_objects: Sequence[WorldObject] = (),
) -> World:
    """Generate a world from a preset and a seed.

    Args:
        preset: ``hilly``, ``forest``, ``grass-lake`` or ``flat``; ``None`` takes ``cfg.world``.
        seed: layout and texture seed; ``None`` takes ``cfg.seed``.
        cfg: simulator settings (world size, texture size, camera size and FoV, timestep).
        extra_objects: objects placed as given on top of the generated ones (for tests and
            experiments, e.g. one tree straight ahead in the ``flat`` world).

    Raises:
        InputError: unknown preset.

    Example:
        >>> world = build_world("flat", 0, SimConfig(texture_size=128))
        >>> world.geom_classes == {}
        True
    """
    cfg = cfg or SimConfig()
    preset = cfg.world if preset is None else preset
    seed = cfg.seed if seed is None else seed
    layout = generate_layout(
        preset, seed, cfg.world_size, cfg.texture_size, cfg.n_held_out, extra_objects
    )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7, len(preset)]))
    mjcf, assets, classes = _assemble(layout, rng, cfg)
    return World(
        layout=layout,
        mjcf=mjcf,
        assets=MappingProxyType(assets),
        geom_classes=MappingProxyType(classes),
    )


def _f(*values: float) -> str:
    return " ".join(f"{v:.4g}" for v in values)


def _quat_z(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


class _Builder:
    """Collects the asset and worldbody XML of a world and the class of every geom."""

    def __init__(self, layout: Layout, rng: np.random.Generator) -> None:
        self.layout = layout
        self.rng = rng
        self.assets: list[str] = []
        self.body: list[str] = []
        self.classes: dict[str, TerrainClass] = {}
        self.counts: dict[str, int] = {}

    def name(self, prefix: str) -> str:
        k = self.counts.get(prefix, 0)
        self.counts[prefix] = k + 1
        return f"{prefix}{k}"

    def geom(self, name: str, cls: TerrainClass, attrs: str, blocking: bool) -> None:
        coll = 'contype="2" conaffinity="2"' if blocking else 'contype="0" conaffinity="0"'
        self.body.append(f'<geom name="{name}" {attrs} {coll}/>')
        self.classes[name] = cls

    def ground(self, o: WorldObject) -> float:
        return float(self.layout.height_at(o.x, o.y))

    def pick(self, prefix: str, n: int) -> str:
        return f"{prefix}{int(self.rng.integers(n))}"

    def tree(self, o: WorldObject, fruit: bool) -> None:
        rng, name, z0 = self.rng, self.name("tree"), self.ground(o)
        radius = float(rng.uniform(1.0, 1.6))
        crown = o.height - 1.4 * radius if o.height > 0 else float(rng.uniform(1.4, 2.0))
        half = (crown + 0.5 * radius) / 2
        self.geom(
            f"{name}_trunk",
            TerrainClass.TREE,
            f'type="cylinder" size="{_f(o.radius, half + 0.1)}" '
            f'pos="{_f(o.x, o.y, z0 + half - 0.1)}" '
            f'material="{self.pick("bark", 2)}"',
            blocking=True,
        )
        leaves = "fruit_leaves" if fruit else "leaves"
        zc = z0 + crown + 0.7 * radius
        self.geom(
            f"{name}_crown0",
            TerrainClass.TREE,
            f'type="ellipsoid" size="{_f(radius, radius, 0.75 * radius)}" pos="{_f(o.x, o.y, zc)}" '
            f'material="{self.pick(leaves, 3)}"',
            blocking=False,
        )
        for k in range(int(rng.integers(1, 3))):
            a = float(rng.uniform(0, 2 * math.pi))
            dx, dy = 0.55 * radius * math.cos(a), 0.55 * radius * math.sin(a)
            r2 = 0.6 * radius
            self.geom(
                f"{name}_crown{k + 1}",
                TerrainClass.TREE,
                f'type="ellipsoid" size="{_f(r2, r2, 0.8 * r2)}" '
                f'pos="{_f(o.x + dx, o.y + dy, zc + float(rng.uniform(-0.2, 0.4)) * radius)}" '
                f'material="{self.pick(leaves, 3)}"',
                blocking=False,
            )

    def fir(self, o: WorldObject) -> None:
        rng, name, z0 = self.rng, self.name("fir"), self.ground(o)
        total = o.height if o.height > 0 else float(rng.uniform(5.0, 9.0))
        base = float(rng.uniform(1.0, 1.5))
        radius = float(rng.uniform(0.22, 0.3)) * total
        self.geom(
            f"{name}_trunk",
            TerrainClass.TREE,
            f'type="cylinder" size="{_f(o.radius, total / 2)}" '
            f'pos="{_f(o.x, o.y, z0 + total / 2 - 0.1)}" '
            f'material="{self.pick("bark", 2)}"',
            blocking=True,
        )
        verts, faces = _fir_mesh(rng, base, total, radius)
        self.assets.append(
            f'<mesh name="{name}_mesh" vertex="{_f(*verts.ravel())}" '
            f'face="{" ".join(map(str, faces.ravel()))}" inertia="shell"/>'
        )
        self.geom(
            f"{name}_crown",
            TerrainClass.TREE,
            f'type="mesh" mesh="{name}_mesh" pos="{_f(o.x, o.y, z0)}" '
            f'material="{self.pick("fir", 2)}"',
            blocking=False,
        )

    def bush(self, o: WorldObject) -> None:
        rng, name, z0 = self.rng, self.name("bush"), self.ground(o)
        height = o.height if o.height > 0 else float(rng.uniform(0.6, 1.1))
        for k in range(int(rng.integers(2, 5))):
            a, d = float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0.0, 0.45)) * o.radius
            sx = float(rng.uniform(0.45, 0.6)) * o.radius
            sz = float(rng.uniform(0.45, 0.55)) * height
            self.geom(
                f"{name}_{k}",
                TerrainClass.BUSH,
                f'type="ellipsoid" size="{_f(sx, sx * float(rng.uniform(0.8, 1.0)), sz)}" '
                f'pos="{_f(o.x + d * math.cos(a), o.y + d * math.sin(a), z0 + 0.8 * sz)}" '
                f'quat="{_f(*_quat_z(a))}" material="{self.pick("bush", 3)}"',
                blocking=True,
            )

    def rock(self, o: WorldObject) -> None:
        rng, name, z0 = self.rng, self.name("rock"), self.ground(o)
        sy, sz = o.radius * float(rng.uniform(0.6, 0.9)), o.radius * float(rng.uniform(0.4, 0.7))
        if o.height > 0:
            sz = o.height / 0.8
        yaw, tilt = float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(-0.2, 0.2))
        q = (
            math.cos(yaw / 2) * math.cos(tilt / 2),
            math.sin(tilt / 2) * math.cos(yaw / 2),
            math.sin(tilt / 2) * math.sin(yaw / 2),
            math.sin(yaw / 2) * math.cos(tilt / 2),
        )
        self.geom(
            name,
            TerrainClass.ROCK,
            f'type="ellipsoid" size="{_f(o.radius, sy, sz)}" pos="{_f(o.x, o.y, z0 + 0.2 * sz)}" '
            f'quat="{_f(*q)}" material="{self.pick("rock", 3)}"',
            blocking=True,
        )

    def tall_grass(self, o: WorldObject) -> None:
        rng, name = self.rng, self.name("grass")
        height = o.height if o.height > 0 else 1.0
        n = int(_BLADE_DENSITY * math.pi * o.radius**2)
        r = o.radius * 1.3 * np.sqrt(rng.random(n))
        a = rng.uniform(0, 2 * math.pi, n)
        x, y = o.x + r * np.cos(a), o.y + r * np.sin(a)
        keep = self.layout.class_at(x, y) == TerrainClass.TALL_GRASS
        x, y = x[keep], y[keep]
        if len(x) == 0:
            return
        z = self.layout.height_at(x, y) - 0.05
        shade = rng.integers(len(_GRASS_SHADES), size=len(x))
        for k in range(len(_GRASS_SHADES)):
            sel = shade == k
            if not sel.any():
                continue
            verts, faces = _blade_mesh(rng, x[sel] - o.x, y[sel] - o.y, z[sel], height)
            mesh = f"{name}_{k}_mesh"
            self.assets.append(
                f'<mesh name="{mesh}" vertex="{_f(*verts.ravel())}" '
                f'face="{" ".join(map(str, faces.ravel()))}" inertia="shell"/>'
            )
            self.geom(
                f"{name}_{k}",
                TerrainClass.TALL_GRASS,
                f'type="mesh" mesh="{mesh}" pos="{_f(o.x, o.y, 0.0)}" material="blades{k}"',
                blocking=False,
            )


def _blade_mesh(
    rng: np.random.Generator, x: FloatArray, y: FloatArray, z: FloatArray, height: float
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Vertices ``(4n, 3)`` and faces ``(4n, 3)`` of ``n`` thin leaning blades (tetrahedra)."""
    n = len(x)
    heading = rng.uniform(0, math.pi, n)
    width = rng.uniform(0.03, 0.05, n)
    h = height * rng.uniform(0.55, 1.0, n)
    d = np.stack([np.cos(heading), np.sin(heading)], axis=1) * (width / 2)[:, None]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) * 0.3
    lean = rng.normal(0.0, 0.12, (n, 2)) * h[:, None]
    base = np.stack([x, y], axis=1)
    p0 = np.column_stack([base - d, z])
    p1 = np.column_stack([base + d, z])
    p2 = np.column_stack([base + nrm, z])
    tip = np.column_stack([base + lean, z + h])
    verts = np.stack([p0, p1, p2, tip], axis=1).reshape(-1, 3)
    k = 4 * np.arange(n)[:, None]
    local = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])
    faces = (k[:, None, :] + local[None]).reshape(-1, 3)
    return verts, faces


def _fir_mesh(
    rng: np.random.Generator, base: float, total: float, radius: float, segments: int = 10
) -> tuple[FloatArray, NDArray[np.int64]]:
    """A fir crown of three stacked, slightly irregular cones, from height ``base`` to ``total``."""
    verts: list[FloatArray] = []
    faces: list[NDArray[np.int64]] = []
    span = total - base
    for tier in range(3):
        z_lo = base + span * (0.0, 0.3, 0.55)[tier]
        z_hi = base + span * (0.55, 0.8, 1.0)[tier]
        r = radius * (1.0, 0.75, 0.5)[tier]
        theta = np.linspace(0, 2 * math.pi, segments, endpoint=False) + rng.uniform(0, 1)
        rr = r * rng.uniform(0.8, 1.1, segments)
        ring = np.column_stack([rr * np.cos(theta), rr * np.sin(theta), np.full(segments, z_lo)])
        k = sum(len(v) for v in verts)
        verts.append(np.vstack([ring, [[0.0, 0.0, z_hi], [0.0, 0.0, z_lo + 0.1 * (z_hi - z_lo)]]]))
        i = np.arange(segments)
        j = (i + 1) % segments
        side = np.column_stack([k + i, k + j, np.full(segments, k + segments)])
        bottom = np.column_stack([k + j, k + i, np.full(segments, k + segments + 1)])
        faces.append(np.vstack([side, bottom]))
    return np.vstack(verts), np.vstack(faces)


def _assemble(
    layout: Layout, rng: np.random.Generator, cfg: SimConfig
) -> tuple[str, dict[str, bytes], dict[str, TerrainClass]]:
    """MJCF text, PNG assets and geom classes of a layout."""
    b = _Builder(layout, rng)
    assets: dict[str, bytes] = {
        "ground.png": encode_png(
            np.flipud(ground_texture(layout.class_map, rng, layout.texel, layout.tint))
        )
    }
    for kind, variants in (
        ("bark", 2),
        ("leaves", 3),
        ("fruit_leaves", 3),
        ("fir", 2),
        ("bush", 3),
        ("rock", 3),
    ):
        assets[f"{kind}.png"] = encode_png(object_texture(kind, rng))
        b.assets.append(f'<texture name="{kind}" type="cube" file="{kind}.png"/>')
        for v in range(variants):
            tint = np.clip(1.0 + rng.normal(0.0, 0.08, 3), 0.7, 1.2)
            b.assets.append(
                f'<material name="{kind}{v}" texture="{kind}" rgba="{_f(*tint, 1.0)}" '
                'specular="0.05"/>'
            )
    for k, shade in enumerate(_GRASS_SHADES):
        b.assets.append(f'<material name="blades{k}" rgba="{_f(*shade, 1.0)}" specular="0.1"/>')

    for o in layout.objects:
        if o.kind == "tree":
            b.tree(o, fruit=layout.preset == "hilly")
        elif o.kind == "fir":
            b.fir(o)
        elif o.kind == "bush":
            b.bush(o)
        elif o.kind == "rock":
            b.rock(o)
        elif o.kind == "tall_grass":
            b.tall_grass(o)

    h = layout.heights
    h_min, h_range = float(h.min()), max(float(h.max() - h.min()), 1e-3)
    elevation = np.flipud((h - h_min) / h_range)  # MJCF rows run from +y to -y
    n = h.shape[0]
    half = layout.size / 2
    water = ""
    if layout.lake is not None and layout.water_level is not None:
        assets["water.png"] = encode_png(object_texture("water", rng, 256))
        b.assets.append('<texture name="water" type="2d" file="water.png"/>')
        b.assets.append(
            '<material name="water" texture="water" texrepeat="6 6" specular="0.4" '
            'shininess="0.6"/>'
        )
        lx, ly, lr = layout.lake
        water = (
            f'<geom name="water" type="plane" size="{_f(1.15 * lr, 1.15 * lr, 1.0)}" '
            f'pos="{_f(lx, ly, layout.water_level)}" material="water" contype="0" conaffinity="0"/>'
        )
        b.classes["water"] = TerrainClass.WATER

    extent = half
    fovy = vertical_fov_deg(cfg.hfov_deg, cfg.image_height, cfg.image_width)
    mjcf = f"""<mujoco model="wvn_{layout.preset}_{layout.seed}">
<compiler angle="radian"/>
<option timestep="{cfg.timestep}" gravity="0 0 0" integrator="implicitfast"/>
<statistic extent="{extent}" center="0 0 0"/>
<visual>
<global offwidth="{max(cfg.image_width, 640)}" offheight="{max(cfg.image_height, 480)}"/>
<quality shadowsize="0"/>
<headlight ambient="0.38 0.38 0.38" diffuse="0.3 0.3 0.3" specular="0 0 0"/>
<map znear="{0.03 / extent:.6g}" zfar="{2.0 * layout.size / extent:.6g}"
 fogstart="{12.0 / extent:.6g}" fogend="{40.0 / extent:.6g}"/>
<rgba fog="{_f(*_SKY_HORIZON, 1.0)}" haze="{_f(*_SKY_HORIZON, 1.0)}"/>
</visual>
<asset>
<texture name="sky" type="skybox" builtin="gradient" rgb1="{_f(*_SKY_TOP)}"
 rgb2="{_f(*_SKY_HORIZON)}" width="256" height="256"/>
<texture name="ground" type="2d" file="ground.png"/>
<material name="ground" texture="ground" texrepeat="1 1" specular="0" shininess="0"/>
<hfield name="terrain" nrow="{n}" ncol="{n}" size="{_f(half, half, h_range)} 0.5"
 elevation="{" ".join(f"{v:.4f}" for v in elevation.ravel())}"/>
{chr(10).join(b.assets)}
</asset>
<worldbody>
<light name="sun" directional="true" pos="0 0 50" dir="-0.35 0.25 -1" diffuse="0.75 0.73 0.68"
 specular="0.1 0.1 0.1" castshadow="false"/>
<geom name="{GROUND_GEOM}" type="hfield" hfield="terrain" pos="0 0 {h_min:.4f}" material="ground"
 contype="0" conaffinity="0"/>
{water}
{chr(10).join(b.body)}
<camera name="{CAMERA_NAME}" pos="0 0 1" fovy="{fovy:.6f}"/>
{ROBOT_MARKER}
</worldbody>
{_ACTUATOR_MARKER}
</mujoco>
"""
    return mjcf, assets, b.classes
