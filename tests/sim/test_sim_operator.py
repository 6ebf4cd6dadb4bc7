"""Demonstration operator, demonstration loop, held-out views and the fixed-horizon baseline."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from scipy.spatial import cKDTree

from wvn.config import SimConfig, WVNConfig
from wvn.errors import InputError
from wvn.geometry import CameraInfo
from wvn.sim import (
    DemonstrationOperator,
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
