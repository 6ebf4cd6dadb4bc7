"""World generation: determinism, presets, terrain and textures that agree with the physics."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

import mujoco

import wvn.sim
from wvn.config import SimConfig, WVNConfig, load_config_dict
from wvn.errors import InputError
from wvn.sim import (
    PRESETS,
    Simulator,
    TerrainClass,
    WorldObject,
    build_world,
    held_out_views,
    world_map,
)
from wvn.sim.layout import BLOCKING_KINDS
from wvn.sim.overview import world_map_figure, write_world_map

pytestmark = pytest.mark.sim

SMALL = SimConfig(texture_size=256, n_held_out=6, image_height=48, image_width=64)


def _model(world: wvn.sim.World) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(world.mjcf, dict(world.assets))


def test_same_seed_gives_same_world_and_frame_other_seed_differs() -> None:
    a, b, c = (build_world("hilly", s, SMALL) for s in (3, 3, 4))
    assert a.mjcf == b.mjcf
    assert dict(a.assets) == dict(b.assets)
    assert a.mjcf != c.mjcf
    assert not np.array_equal(a.layout.class_map, c.layout.class_map)
    cfg = WVNConfig(sim=SMALL)
    frames = []
    for world in (a, b, c):
        with Simulator(world, cfg) as sim:
            frames.append(sim.render())
    assert np.array_equal(frames[0].rgb, frames[1].rgb)
    assert np.array_equal(frames[0].gt, frames[1].gt)
    assert not np.array_equal(frames[0].rgb, frames[2].rgb)


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_compiles_with_its_own_scenery(preset: str) -> None:
    world = build_world(preset, 0, SMALL)
    model = _model(world)
    kinds = {o.kind for o in world.objects}
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(model.ngeom)]
    if preset == "flat":
        assert kinds == set() and names == ["ground"]
        return
    assert {"tall_grass", "mud", "bush", "rock"} <= kinds
    assert "fir" in kinds if preset == "forest" else "tree" in kinds
    assert ("water" in names) == (preset == "grass-lake")
    fruit = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "fruit_leaves0")
    assert (fruit in set(model.geom_matid)) == (preset == "hilly")
    # the route leaves the dirt path through tall grass
    classes = world.class_at(world.route[:, 0], world.route[:, 1])
    assert (classes == TerrainClass.DIRT_PATH).mean() > 0.6
    assert (classes == TerrainClass.TALL_GRASS).sum() > 20


def test_unknown_preset_and_bad_object_are_rejected() -> None:
    with pytest.raises(InputError, match="unknown world preset 'moon'"):
        build_world("moon", 0, SMALL)
    with pytest.raises(InputError, match=r"WorldObject\.kind must be"):
        WorldObject("lamp", 0.0, 0.0, 1.0)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="radius must be > 0"):
        WorldObject("tree", 0.0, 0.0, 0.0)


def test_tall_grass_is_visual_only_and_obstacles_collide() -> None:
    world = build_world("hilly", 1, SMALL)
    model = _model(world)
    seen = set()
    for name, cls in world.geom_classes.items():
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        collides = model.geom_contype[g] != 0 or model.geom_conaffinity[g] != 0
        if cls == TerrainClass.TALL_GRASS:
            assert not collides, name
        if name.endswith("_trunk") or cls in (TerrainClass.BUSH, TerrainClass.ROCK):
            assert collides, name
        seen.add(cls)
    assert {
        TerrainClass.TALL_GRASS,
        TerrainClass.TREE,
        TerrainClass.BUSH,
        TerrainClass.ROCK,
    } <= seen


def test_terrain_heights_match_the_mujoco_heightfield() -> None:
    world = build_world("hilly", 2, SMALL)
    model = _model(world)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    rng = np.random.default_rng(0)
    checked = 0
    for x, y in rng.uniform(-20, 20, (40, 2)):
        gid = np.zeros(1, np.int32)
        dist = mujoco.mj_ray(
            model, data, np.array([x, y, 20.0]), np.array([0, 0, -1.0]), None, 1, -1, gid
        )
        if gid[0] != ground:
            continue
        assert 20.0 - dist == pytest.approx(float(world.height_at(x, y)), abs=0.03)
        checked += 1
    assert checked > 20
    assert np.ptp(world.layout.heights) > 1.0  # hilly has relief


def test_ground_texture_lines_up_with_the_class_map() -> None:
    """Seen from above, the brown mud texture covers the pixels the class map calls mud."""
    cfg = load_config_dict(
        {
            "sim": {
                "texture_size": 512,
                "camera_pitch_deg": 90.0,
                "camera_position": [0.0, 0.0, 6.0],
                "hfov_deg": 60.0,
                "image_height": 96,
                "image_width": 96,
            }
        }
    )
    world = build_world("flat", 0, cfg.sim, extra_objects=[WorldObject("mud", 13.0, -7.0, 1.2)])
    T = np.eye(4)
    T[:2, 3] = [13.0, -7.0]
    with Simulator(world, cfg) as sim:
        frame = sim.render_from(T)
    rgb = frame.rgb.astype(int)
    brown = rgb[..., 0] > rgb[..., 1]
    mud = frame.classes == TerrainClass.MUD
    assert mud.sum() > 500
    assert (brown & mud).sum() / (brown | mud).sum() > 0.85
    assert set(np.unique(frame.gt[mud])) == {0}


def test_route_and_held_out_views_keep_clear_of_obstacles() -> None:
    world = build_world("forest", 5, SMALL)
    blocking = [o for o in world.objects if o.kind in BLOCKING_KINDS]
    route = world.route
    assert np.linalg.norm(route[0] - route[-1]) < 0.2  # closed loop
    assert np.median(np.linalg.norm(np.diff(route, axis=0), axis=1)) == pytest.approx(0.1, abs=0.02)
    for o in blocking:
        assert np.min(np.hypot(route[:, 0] - o.x, route[:, 1] - o.y)) > o.radius + 0.5
    views = held_out_views(world)
    assert len(views) == SMALL.n_held_out
    for T in views:
        x, y = T[:2, 3]
        assert max(abs(x), abs(y)) < world.size / 2 - 3
        assert T[2, 3] == pytest.approx(float(world.height_at(x, y)))
        assert int(world.class_at(x, y)) not in (TerrainClass.MUD, TerrainClass.WATER)
        assert all(np.hypot(o.x - x, o.y - y) > o.radius + 0.5 for o in blocking)


def test_world_saves_as_loadable_mjcf_and_draws_a_map(tmp_path) -> None:  # type: ignore[no-untyped-def]
    world = build_world("grass-lake", 1, SMALL)
    model = mujoco.MjModel.from_xml_path(str(world.save(tmp_path / "w")))
    assert model.ngeom == _model(world).ngeom
    img = world_map(world, 128)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    blue = (img[..., 2] > 120) & (img[..., 0] < 80)
    assert blue.sum() > 100  # the lake
    assert (img > 200).all(axis=2).sum() > 100  # the route and start in white
    with pytest.raises(InputError, match="at least 64 px"):
        world_map(world, 32)


def test_world_map_figure_has_title_legend_and_units(tmp_path) -> None:  # type: ignore[no-untyped-def]
    world = build_world("hilly", 0, SMALL)
    traj = np.asarray(world.route[:20], dtype=np.float64)
    fig = world_map_figure(world, trajectory=traj)
    (ax,) = fig.axes
    assert "hilly" in ax.get_title()
    assert "(m" in ax.get_xlabel() and "(m" in ax.get_ylabel()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for want in ("operator route", "driven trajectory", "held-out camera views", "start"):
        assert any(want in label for label in labels), want
    kinds = {o.kind for o in world.objects if o.kind in ("tree", "fir", "bush", "rock")}
    assert kinds and all(any(label.startswith(k) for label in labels) for k in kinds)
    assert any(label.startswith("ground: dirt path") for label in labels)
    path = tmp_path / "m.png"
    write_world_map(path, world, trajectory=traj)
    img = cv2.imread(str(path))
    assert img is not None and img.shape == (540, 860, 3)
