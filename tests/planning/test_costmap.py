"""Costmap (median filter, unknown cells, robot disc) and the signed distance field."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wvn.config import MapConfig, PlannerConfig, load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.mapping import LocalMap
from wvn.planning import SignedDistanceField, obstacle_mask, planning_layer, signed_distance


def test_sdf_of_a_known_layout_is_exact_to_the_cell() -> None:
    obst = np.zeros((21, 21), dtype=bool)
    obst[10, 10] = True
    sdf = signed_distance(obst, 0.1)
    assert sdf[10, 15] == pytest.approx(0.5)
    assert sdf[13, 14] == pytest.approx(0.5)  # 3-4-5
    assert sdf[0, 0] == pytest.approx(0.1 * np.hypot(10, 10))
    assert sdf[10, 10] == pytest.approx(-0.1)
    block = np.zeros((21, 21), dtype=bool)
    block[5:10, 5:10] = True  # 5 x 5 cells
    sdf = signed_distance(block, 0.1)
    assert sdf[7, 7] == pytest.approx(-0.3)  # 3 cells to the nearest free cell
    assert sdf[7, 12] == pytest.approx(0.3) and sdf[12, 12] == pytest.approx(0.1 * np.hypot(3, 3))
    assert np.isinf(signed_distance(np.zeros((5, 5), dtype=bool), 0.1)).all()


def field(trav: float = 1.0) -> LocalMap:
    m = LocalMap(MapConfig(size=4.0, resolution=0.1), center=(0.0, 0.0))
    m.layers["traversability"][:] = trav
    return m


def test_median_filter_unknown_cells_and_the_robot_disc() -> None:
    m = field()
    m.layers["traversability"][5, 5] = 0.0  # a lone artefact
    m.layers["traversability"][20:30, 20:30] = 0.1  # a real obstacle
    cfg = PlannerConfig(median_size=3)
    obst = obstacle_mask(m, cfg)
    assert not obst[5, 5] and obst[21:29, 21:29].all()
    assert obstacle_mask(m, PlannerConfig(median_size=1))[5, 5]
    m.layers["traversability"][:, :8] = np.nan  # never seen
    assert obstacle_mask(m, cfg)[:, :7].all()
    assert not obstacle_mask(m, PlannerConfig(unknown_is_obstacle=False))[:, :7].any()
    # unknown at the robot's feet (the camera's blind spot) is free, a known obstacle is not
    blind = PlannerConfig(median_size=1, blind_radius=1.0)
    xy = m.index_to_world([[10, 3]])[0]
    obst = obstacle_mask(m, blind, xy)
    assert not obst[8:13, 0:8].any() and obst[25:, 0:8].all()
    m.layers["traversability"][10, 9] = 0.0  # 0.6 m from the robot
    assert obstacle_mask(m, blind, xy)[10, 9]
    # the robot stands on the obstacle's corner: the cells under it are free
    xy = m.index_to_world([[24, 24]])[0]
    obst = obstacle_mask(m, cfg, xy)
    assert not obst[24, 24] and obst[21, 21]


def test_sdf_lookup_in_world_coordinates() -> None:
    m = field()
    m.layers["traversability"][30, 20] = 0.0
    cfg = PlannerConfig(median_size=1)
    sdf = SignedDistanceField.from_map(m, cfg)
    at = m.index_to_world([[30, 25], [30, 20]])
    assert sdf.at(at) == pytest.approx([0.5, -0.1])
    assert sdf.at(np.array([[50.0, 0.0]]))[0] < 0  # beyond the map: unknown, an obstacle
    assert np.isinf(SignedDistanceField.from_map(field(), cfg).values).all()


def test_errors_name_what_was_expected() -> None:
    with pytest.raises(InputError, match="add_geometric_layers"):
        obstacle_mask(field(), PlannerConfig(layer="geometric_slope"))
    with pytest.raises(ConfigError, match=r"planner\.layer"):
        load_config_dict({"planner": {"layer": "lidar"}})
    with pytest.raises(ConfigError, match=r"planner\.carrot_min_distance"):
        PlannerConfig(carrot_min_distance=5.0, carrot_max_distance=3.0)


def trunk_seen_from_one_side() -> tuple[LocalMap, np.ndarray]:
    """A 0.15 m trunk 0.6 m ahead of a robot at the origin facing +x, as a forward camera fuses
    it: a one-cell rim of low traversability on the side facing the robot, its core and the
    shadow behind it never seen, open ground around; and the trunk's cells."""
    m = LocalMap(MapConfig(size=4.0, resolution=0.1), center=(0.0, 0.0))
    xs, ys = m.cell_centers()
    x, y = np.meshgrid(xs, ys, indexing="ij")
    trav = np.full(x.shape, 0.8)
    inside = np.hypot(x - 0.6, y) <= 0.15
    rim = np.hypot(x - 0.6, y) <= 0.2
    ring = rim & ~inside
    trav[ring & (x < 0.6)] = 0.05  # the side the rays hit
    trav[inside | (ring & (x >= 0.6)) | ((x > 0.6) & (np.abs(y) < 0.15))] = np.nan  # core, shadow
    m.layers["traversability"][:] = trav
    return m, np.hypot(x - 0.6, y) <= 0.2


def test_an_occluded_trunk_core_in_the_blind_radius_stays_an_obstacle() -> None:
    m, trunk = trunk_seen_from_one_side()
    cfg = PlannerConfig(occluded_obstacles=True)  # blind_radius 1 m, median 3
    assert cfg.blind_radius > 0.6
    obst = obstacle_mask(m, cfg, (0.0, 0.0))
    assert obst[trunk].sum() >= 5  # rim and core
    sdf = SignedDistanceField.from_map(m, cfg, (0.0, 0.0))
    assert sdf.at(np.array([[0.0, 0.0]]))[0] <= 0.45  # the bark is 0.45 m away
    # before: the core counted as the blind spot at the robot's feet, the median erased the rim
    old = dataclasses.replace(cfg, occluded_obstacles=False)
    assert obstacle_mask(m, old, (0.0, 0.0))[trunk].sum() < obst[trunk].sum()
    assert SignedDistanceField.from_map(m, old, (0.0, 0.0)).at(np.array([[0.0, 0.0]]))[0] > 0.45
    # the known field (unknown cells free) keeps the rim too
    known = dataclasses.replace(cfg, unknown_is_obstacle=False)
    seen = trunk & np.isfinite(m.layers["traversability"])
    assert obstacle_mask(m, known, (0.0, 0.0))[seen].any()


def test_the_blind_spot_is_the_unknown_ground_joined_to_the_robot() -> None:
    m = field(0.9)
    xy = m.index_to_world([[20, 20]])[0]
    xs, ys = m.cell_centers()
    d = np.hypot(xs[:, None] - xy[0], ys[None, :] - xy[1])
    m.layers["traversability"][d <= 0.5] = np.nan  # never seen around its feet
    hole = np.zeros_like(d, dtype=bool)
    hole[28:30, 20:22] = True  # 0.8-0.9 m ahead, seen cells between it and the feet
    m.layers["traversability"][hole] = np.nan
    m.layers["traversability"][d > 1.5] = np.nan  # far: not the blind spot
    obst = obstacle_mask(m, PlannerConfig(median_size=1, occluded_obstacles=True), xy)
    assert not obst[d <= 0.5].any()  # the feet
    assert obst[hole].all()  # enclosed: something the rays could not pass
    assert obst[d > 1.6].all()
    old = obstacle_mask(m, PlannerConfig(median_size=1, occluded_obstacles=False), xy)
    assert not old[hole].any()


def test_novel_obstacles_block_geometry_only_where_the_ground_is_unfamiliar() -> None:
    m = field(0.9)  # every cell scored traversable
    m.layers["geometric_step"] = np.full((40, 40), 1.0)
    m.layers["geometric_step"][20:30, 5:35] = 0.0  # a band that stands up: grass and a bush
    m.layers["confidence"] = np.full((40, 40), 0.9)
    m.layers["confidence"][20:30, 20:30] = 0.1  # the bush: never walked on
    m.layers["traversability"][0, 0] = np.nan  # never seen stays unknown
    off = PlannerConfig(median_size=1, novel_obstacles=False)
    on = dataclasses.replace(off, novel_obstacles=True, novel_confidence=0.3)
    assert np.array_equal(planning_layer(m, off), m.layers["traversability"], equal_nan=True)
    gated = planning_layer(m, on)
    assert (gated[20:30, 20:30] == 0.0).all()  # the unfamiliar part of the band
    assert np.allclose(gated[20:30, 5:20], 0.9)  # the familiar part (tall grass walked through)
    assert np.isnan(gated[0, 0])
    obst = obstacle_mask(m, on)
    assert obst[20:30, 20:30].all() and not obst[20:30, 5:20].any()
    assert not obstacle_mask(m, off)[1:, 1:].any()  # only the unknown cell
    # the geometric layers plan on their own values; a map without confidence is not gated
    step = dataclasses.replace(on, layer="geometric_step")
    assert np.array_equal(planning_layer(m, step), m.layers["geometric_step"])
    del m.layers["geometric_step"]
    with pytest.raises(InputError, match="add_geometric_layers"):
        planning_layer(m, on)
    del m.layers["confidence"]
    assert np.allclose(planning_layer(m, on)[20:30, 20:30], 0.9)
    with pytest.raises(ConfigError, match="novel_confidence"):
        PlannerConfig(novel_confidence=1.5)
