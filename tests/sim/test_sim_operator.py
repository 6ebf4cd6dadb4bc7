"""Demonstration operator, demonstration loop, held-out views and the fixed-horizon baseline."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from scipy.spatial import cKDTree

from wvn.config import SimConfig, WVNConfig
from wvn.errors import InputError
from wvn.geometry import CameraInfo, yaw_of
from wvn.sim import (
    DemonstrationOperator,
    Glance,
    Simulator,
    best_horizon_row,
    build_world,
    camera_extrinsic,
    demonstrate,
    held_out_views,
    horizon_baseline,
    horizon_row,
)

pytestmark = pytest.mark.sim


def test_operator_drives_the_route_without_leaving_it() -> None:
    cfg = WVNConfig(sim=SimConfig(texture_size=256, n_held_out=0))
    world = build_world("hilly", 0, cfg.sim)
    sim = Simulator(world, cfg)
    op = DemonstrationOperator.for_world(world, cfg.sim)
    samples = list(demonstrate(sim, op, duration=30.0, render=False))
    assert len(samples) == 300
    assert all(s.frame is None for s in samples)
    deviation = cKDTree(world.route).query(np.array([s.T_world_base[:2, 3] for s in samples]))[0]
    assert deviation.max() < 0.4
    assert 0.8 * 30 * cfg.sim.demo_speed < op.progress <= 30 * cfg.sim.demo_speed
    speeds = np.array([s.twist[0] for s in samples[10:]])
    assert np.median(speeds) == pytest.approx(cfg.sim.demo_speed, abs=0.1)
    assert [s.t for s in samples[:3]] == pytest.approx([0.0, 0.1, 0.2])


def test_demonstrate_renders_at_the_camera_rate() -> None:
    cfg = WVNConfig(sim=SimConfig(texture_size=128, image_height=32, image_width=32, n_held_out=0))
    sim = Simulator(build_world("flat", 0, cfg.sim), cfg)
    op = DemonstrationOperator.for_world(sim.world, cfg.sim)
    samples = list(demonstrate(sim, op, duration=2.0, control_rate=10.0, camera_rate=2.0))
    assert [i for i, s in enumerate(samples) if s.frame is not None] == [0, 5, 10, 15]
    assert samples[5].frame is not None and samples[5].frame.t == pytest.approx(0.5)
    with pytest.raises(InputError, match="rates must be > 0"):
        next(demonstrate(sim, op, camera_rate=0.0))


def test_operator_rejects_a_degenerate_route() -> None:
    with pytest.raises(InputError, match=r"route must be \(M, 2\)"):
        DemonstrationOperator(np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"glance indices must lie in \[0, 3\).*at \[5\]"):
        DemonstrationOperator(np.eye(3)[:, :2], glances=[Glance(5, (0.0, 0.0), 1.0)])
    with pytest.raises(InputError, match=r"with wade_to after them.*at \[1\]"):
        DemonstrationOperator(np.eye(3)[:, :2], glances=[Glance(1, (0.0, 0.0), 1.0, wade_to=0)])


def test_a_glance_stops_faces_its_target_holds_then_drives_on() -> None:
    """At its route point the operator turns the robot on the spot toward the glance's target,
    holds it there for the glance's seconds, then drives on along the route."""
    cfg = WVNConfig(sim=SimConfig(texture_size=256, n_held_out=0))
    world = build_world("hilly", 0, cfg.sim)
    sim = Simulator(world, cfg)
    route = np.asarray(world.route)
    i = 40  # 4 m along the route
    heading = np.arctan2(*(route[i + 1] - route[i])[::-1])
    left = route[i] + 5.0 * np.array([-np.sin(heading), np.cos(heading)])  # 5 m to its left
    op = DemonstrationOperator(
        route, cfg.sim.demo_speed, cfg.sim.lookahead, cfg.sim.max_yaw_rate,
        glances=[Glance(i, (float(left[0]), float(left[1])), hold=3.0)],
    )  # fmt: skip
    samples = list(demonstrate(sim, op, duration=25.0, render=False))
    still = [s for s in samples if not np.any(s.command)]
    assert 2.5 <= 0.1 * len(still) <= 4.0  # the hold (plus a tick or two of settling)
    pose = still[len(still) // 2].T_world_base
    d = left - pose[:2, 3]
    err = np.remainder(np.arctan2(d[1], d[0]) - yaw_of(pose) + np.pi, 2 * np.pi) - np.pi
    assert abs(err) < 0.15  # faces the target
    assert np.linalg.norm(pose[:2, 3] - route[i]) < 1.0  # from the glance's route point
    turning = [s for s in samples if s.command[0] == 0 and s.command[2] != 0]
    assert len(turning) > 5  # it turned on the spot
    deviation = cKDTree(route).query(np.array([s.T_world_base[:2, 3] for s in samples]))[0]
    assert deviation.max() < 0.6
    assert op.progress > 10.0  # and drove on


def test_horizon_row_of_a_pitched_camera() -> None:
    cam = CameraInfo.from_fov(100, 120, 90.0, camera_extrinsic((0.3, 0.0, 0.6), 12.0))
    expected = cam.K[1, 2] - cam.K[1, 1] * np.tan(np.radians(12.0))
    assert horizon_row(cam) == pytest.approx(expected)
    up = CameraInfo.from_fov(100, 120, 90.0, camera_extrinsic((0.3, 0.0, 0.6), -90.0))
    with pytest.raises(InputError, match="does not look forward"):
        horizon_row(up)


def test_horizon_baseline_and_its_best_row() -> None:
    pred = horizon_baseline(6, 3, 2.0)
    assert pred[:, 0].tolist() == [0, 0, 1, 1, 1, 1]
    assert pred.shape == (6, 3)
    gt = np.full((8, 4), 1, dtype=np.uint8)
    gt[:3] = 0
    gt[0] = 255  # unknown rows do not count
    gt2 = gt.copy()
    gt2[3, :] = 0
    assert best_horizon_row([gt]) == 3
    assert best_horizon_row([gt, gt2, gt2]) == 4
    with pytest.raises(InputError, match="at least one"):
        best_horizon_row([])
    with pytest.raises(InputError, match="one size"):
        best_horizon_row([gt, gt[:4]])


def test_held_out_views_are_hard_for_a_fixed_horizon() -> None:
    """Held-out views put mud, tall grass and obstacles ahead: a fixed horizon misses much."""
    cfg = WVNConfig(sim=SimConfig(texture_size=512, image_height=64, image_width=64, n_held_out=8))
    world = build_world("hilly", 0, cfg.sim)
    views = held_out_views(world, base_to_ground=0.0)
    assert len(views) == 8
    with Simulator(world, cfg) as sim:
        gts = [sim.render_from(T).gt for T in views]
        start = sim.render().gt
    row = best_horizon_row(gts)
    pred = horizon_baseline(64, 64, row)
    known = [g != 255 for g in gts]
    accuracy = sum(((g == pred) & k).sum() for g, k in zip(gts, known, strict=True)) / sum(
        k.sum() for k in known
    )
    assert accuracy < 0.9
    start_known = start != 255
    start_acc = ((start == horizon_baseline(64, 64, best_horizon_row([start]))) & start_known).sum()
    assert start_acc / start_known.sum() > accuracy  # the route's own view is easy for it


def test_a_wading_glance_backs_out_of_the_water_without_turning_in_it() -> None:
    """With ``demo.glance_entry`` the spur reaches into the lake: the operator drives in, where
    the water slows the robot, and backs straight out (a turn on the spot in the water would
    score well: no forward command to miss), then turns on dry ground and drives on."""
    from wvn.sim.demo import demo_config, demonstration_operator
    from wvn.sim.terrain import TerrainClass

    cfg = demo_config(WVNConfig(), "grass-lake", 0)
    cfg = dataclasses.replace(
        cfg,
        demo=dataclasses.replace(cfg.demo, glance_entry=0.3, glance_kinds=("water",)),
        sim=dataclasses.replace(cfg.sim, texture_size=256, n_held_out=0),
    )
    world = build_world("grass-lake", 0, cfg.sim)
    sim = Simulator(world, cfg)
    op = demonstration_operator(world, cfg)
    (g,) = op.glances
    assert g.wade_to is not None and g.wade_to > g.index
    wet, after = [], []
    for s in demonstrate(sim, op, duration=75.0, render=False):
        xy = sim.pose()[:2, 3]
        if int(world.class_at(xy[0], xy[1])) in (TerrainClass.WATER, TerrainClass.MUD):
            wet.append(s)
        elif wet:
            after.append(s)
    assert 2.0 < 0.1 * len(wet) < 15.0  # in, slowed, and out again
    assert any(s.command[0] > 0 for s in wet) and any(s.command[0] < 0 for s in wet)
    assert not any(s.command[0] == 0 and s.command[2] != 0 for s in wet)  # no turn in the water
    assert np.median([np.hypot(*s.twist[:2]) for s in wet]) < 0.3 * cfg.sim.demo_speed
    assert 0.1 * len(after) > 10.0 and op._i is not None and op._i > 2 * g.wade_to - g.index
