"""SE(2) planner and smart carrot in small kinematic rollouts (the twist integrated)."""

from __future__ import annotations

import numpy as np
import pytest

from wvn.config import MapConfig, PlannerConfig
from wvn.errors import ConfigError, InputError
from wvn.mapping import LocalMap, add_geometric_layers
from wvn.planning import (
    LocalPlanner,
    SignedDistanceField,
    carrot_goal,
    footprint_discs,
    rollout,
)

DT = 0.1


def open_field(center: tuple[float, float] = (2.0, 0.0)) -> LocalMap:
    m = LocalMap(MapConfig(size=8.0, resolution=0.1), center=center)
    m.layers["traversability"][:] = 1.0
    m.layers["elevation"][:] = 0.0
    return m


def block(m: LocalMap, x: tuple[float, float], y: tuple[float, float], value: float = 0.0) -> None:
    xs, ys = m.cell_centers()
    sel = (xs[:, None] > x[0]) & (xs[:, None] < x[1]) & (ys[None, :] > y[0]) & (ys[None, :] < y[1])
    m.layers["traversability"][sel] = value


def drive(
    planner: LocalPlanner, m: LocalMap, goal: tuple[float, float] | None, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the planner's twist from (0, 0, 0); returns the poses and the twists."""
    pose = np.zeros(3)
    poses, twists = [pose], []
    for _ in range(steps):
        twist = planner.step(m, pose, DT, goal)
        pose = rollout(pose, twist[None, :], DT, 1)[0, -1]
        poses.append(pose)
        twists.append(twist)
    return np.array(poses), np.array(twists)


def test_rollout_integrates_body_twists() -> None:
    poses = rollout((1.0, 2.0, np.pi / 2), np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0]]), 0.1, 10)
    assert poses[0, -1] == pytest.approx([1.0, 3.0, np.pi / 2])  # forward is world +y
    assert poses[1, -1] == pytest.approx([0.5, 2.0, np.pi / 2])  # left is world -x
    turn = rollout((0.0, 0.0, 0.0), np.array([[0.0, 0.0, 1.0]]), 0.1, 10)
    assert turn[0, -1] == pytest.approx([0.0, 0.0, 1.0])


def test_turns_away_from_an_obstacle_and_reaches_the_goal() -> None:
    m = open_field()
    block(m, (1.5, 2.1), (-0.6, 0.6))  # a tree on the straight line to the goal
    cfg = PlannerConfig()
    planner = LocalPlanner(cfg)
    poses, twists = drive(planner, m, (4.0, 0.0), 150)
    reached = np.flatnonzero(np.hypot(poses[:, 0] - 4.0, poses[:, 1]) <= cfg.goal_tolerance)
    assert reached.size, f"goal not reached, ended at {poses[-1]}"
    sdf = SignedDistanceField.from_map(m, cfg)
    assert sdf.at(poses[:, :2]).min() >= cfg.robot_radius  # never collided
    assert np.abs(poses[:, 1]).max() > 0.6 + cfg.robot_radius  # went around the tree
    assert np.abs(twists[:20, 2]).max() > 0.1  # by turning
    assert np.allclose(twists[-5:], 0.0, atol=0.2)  # and stops at the goal


def test_straight_to_a_free_goal() -> None:
    planner = LocalPlanner(PlannerConfig())
    poses, _ = drive(planner, open_field(), (3.0, 0.0), 60)
    assert np.hypot(*(poses[-1, :2] - (3.0, 0.0))) <= 0.3
    assert np.abs(poses[:, 1]).max() < 0.1


def test_a_goal_in_unknown_terrain_is_approached_through_the_known_cells() -> None:
    m = open_field()
    xs, _ = m.cell_centers()
    m.layers["traversability"][xs > 2.5, :] = np.nan  # never seen beyond 2.5 m
    cfg = PlannerConfig()
    poses, _ = drive(LocalPlanner(cfg), m, (5.0, 0.0), 40)
    assert poses[-1, 0] > 1.2 and abs(poses[-1, 1]) < 0.2
    assert SignedDistanceField.from_map(m, cfg).at(poses[:, :2]).min() >= cfg.robot_radius


def test_velocity_and_acceleration_limits() -> None:
    cfg = PlannerConfig(max_vx=0.8, max_vy=0.2, max_wz=0.7, max_ax=0.5, max_ay=0.4, max_alpha=1.0)
    m = open_field()
    block(m, (1.0, 1.6), (-0.5, 0.5))
    _, twists = drive(LocalPlanner(cfg), m, (3.5, 1.0), 120)
    vmax = np.array([cfg.max_vx, cfg.max_vy, cfg.max_wz])
    amax = np.array([cfg.max_ax, cfg.max_ay, cfg.max_alpha]) * DT
    assert (np.abs(twists) <= vmax + 1e-12).all()
    steps = np.diff(np.vstack([np.zeros(3), twists]), axis=0)
    assert (np.abs(steps) <= amax + 1e-12).all()
    assert twists[0, 0] == pytest.approx(0.05)  # 0.5 m/s^2 for 0.1 s from standstill
    assert np.abs(twists[:, 0]).max() == pytest.approx(cfg.max_vx)  # the limit is reached


def test_carrot_picks_the_centre_of_a_corridor() -> None:
    m = open_field()
    m.layers["traversability"][:] = 0.0
    block(m, (-2.0, 6.0), (-0.7, 1.3), 1.0)  # corridor along x, centre line y = 0.3
    cfg = PlannerConfig()
    sdf = SignedDistanceField.from_map(m, cfg, (0.0, 0.0))
    goal = carrot_goal(sdf, (0.0, 0.0, 0.0), cfg)
    assert goal is not None
    assert abs(goal[1] - 0.3) <= 0.1
    assert cfg.carrot_min_distance <= goal[0] <= cfg.carrot_max_distance
    # the SDF changes (a bush in the middle ahead): the carrot moves off it
    block(m, (1.0, 3.2), (0.1, 0.5))
    sdf = SignedDistanceField.from_map(m, cfg, (0.0, 0.0))
    moved = carrot_goal(sdf, (0.0, 0.0, 0.0), cfg)
    assert moved is not None and sdf.at(moved[None, :])[0] > cfg.robot_radius
    assert abs(moved[1] - 0.3) > 0.3
    # looking at the wall: nothing free in the arc
    assert carrot_goal(sdf, (0.0, 0.0, -np.pi / 2), cfg) is None


def test_carrot_known_only_is_not_pushed_aside_by_ground_never_seen() -> None:
    """Never-seen ground 0.8 m right of the arc's axis (the camera has not looked there yet):
    ranked on the costmap the carrot keeps 1 m from it, left of the axis; ranked on the known
    obstacles it stays on the axis, on a seen cell that still keeps ``robot_radius`` from the
    unknown. A known obstacle still pushes it aside."""
    m = open_field()
    _, ys = m.cell_centers()
    m.layers["traversability"][:, ys < -0.8] = np.nan
    base = PlannerConfig(carrot_clearance=1.0, carrot_known_only=False)
    known_only = PlannerConfig(carrot_clearance=1.0, carrot_known_only=True)
    pose = np.zeros(3)

    def carrot(cfg: PlannerConfig) -> np.ndarray:
        planner = LocalPlanner(cfg)
        planner.step(m, pose, DT, heading=0.0)
        assert planner.goal is not None
        return planner.goal

    assert carrot(base)[1] > 0.1
    on_axis = carrot(known_only)
    assert abs(on_axis[1]) <= 0.1
    sdf = SignedDistanceField.from_map(m, known_only, pose[:2])
    assert sdf.at(on_axis[None, :])[0] > known_only.robot_radius
    block(m, (0.0, 4.0), (0.3, 4.0))  # a known obstacle 0.3 m left of the axis
    assert carrot(known_only)[1] < 0.0


def test_carrot_mode_drives_along_the_corridor_centre() -> None:
    m = open_field()
    m.layers["traversability"][:] = 0.0
    block(m, (-2.0, 6.0), (-0.7, 1.3), 1.0)
    cfg = PlannerConfig()
    poses, _ = drive(LocalPlanner(cfg), m, None, 40)
    assert poses[-1, 0] > 2.0  # made progress
    assert abs(poses[-1, 1] - 0.3) < 0.15  # moved to the centre line
    sdf = SignedDistanceField.from_map(m, cfg)
    assert sdf.at(poses[:, :2]).min() >= cfg.robot_radius


def test_tall_grass_blocks_the_slope_baseline_not_wvn() -> None:
    m = open_field()
    xs, _ = m.cell_centers()
    grass = (xs > 1.2) & (xs < 2.0)
    rng = np.random.default_rng(3)
    m.layers["elevation"][grass, :] = rng.uniform(0.45, 0.75, (grass.sum(), m.n))
    m.layers["traversability"][grass, :] = 0.85  # WVN learned grass is walkable
    add_geometric_layers(m)
    wvn, _ = drive(LocalPlanner(PlannerConfig(layer="traversability")), m, (3.5, 0.0), 80)
    assert np.hypot(*(wvn[-1, :2] - (3.5, 0.0))) <= 0.3
    geo_cfg = PlannerConfig(layer="geometric_slope")
    geo, _ = drive(LocalPlanner(geo_cfg), m, (3.5, 0.0), 80)
    assert geo[:, 0].max() < 1.2 - geo_cfg.robot_radius + 0.1  # stopped before the grass


def test_bad_inputs() -> None:
    planner = LocalPlanner()
    sdf = SignedDistanceField.from_map(open_field(), planner.cfg)
    with pytest.raises(InputError, match=r"\(x, y, yaw\)"):
        planner.command(sdf, (0.0, 0.0), DT, (1.0, 0.0))
    with pytest.raises(InputError, match="dt"):
        planner.command(sdf, (0.0, 0.0, 0.0), 0.0, (1.0, 0.0))


def test_footprint_discs_cover_the_body_box() -> None:
    cfg = PlannerConfig(footprint_discs=3, footprint_margin=0.1)
    offsets, radius = footprint_discs(cfg, (0.8, 0.3))
    assert offsets == pytest.approx([-0.8 / 3, 0.0, 0.8 / 3])
    assert radius == pytest.approx(np.hypot(0.4 / 3, 0.15) + 0.1)
    # every point of the box lies within radius - margin of a disc centre
    x, y = np.meshgrid(np.linspace(-0.4, 0.4, 41), np.linspace(-0.15, 0.15, 7))
    reach = np.min(np.hypot(x[..., None] - offsets, y[..., None]), axis=-1)
    assert reach.max() <= radius - 0.1 + 1e-9
    assert footprint_discs(cfg, None) == (pytest.approx([0.0]), cfg.robot_radius)
    one = PlannerConfig(footprint_discs=1)
    assert footprint_discs(one, (0.8, 0.3)) == (pytest.approx([0.0]), one.robot_radius)
    with pytest.raises(InputError, match="body length and width"):
        footprint_discs(cfg, (0.8, 0.0))


def test_a_long_narrow_body_passes_a_gap_its_disc_does_not() -> None:
    """A wall across the way with a 0.76 m gap: the 0.4 m disc cannot pass it (0.8 m), the
    0.8 x 0.3 m body's three discs (0.35 m with the default margin) can, and every point of the
    box keeps clear of the wall on the way."""
    m = open_field()
    block(m, (1.5, 1.9), (-9.0, -0.38))
    block(m, (1.5, 1.9), (0.38, 9.0))
    goal = (4.0, 0.0)
    disc = PlannerConfig(footprint_discs=1, recovery_behaviours=())
    poses, _ = drive(LocalPlanner(disc, body=(0.8, 0.3)), m, goal, 150)
    assert np.hypot(poses[:, 0] - 4.0, poses[:, 1]).min() > disc.goal_tolerance
    assert poses[:, 0].max() < 1.5  # stayed before the wall
    body = PlannerConfig(footprint_discs=3, recovery_behaviours=())
    planner = LocalPlanner(body, body=(0.8, 0.3))
    poses, _ = drive(planner, m, goal, 150)
    assert np.hypot(poses[:, 0] - 4.0, poses[:, 1]).min() <= body.goal_tolerance
    sdf = SignedDistanceField.from_map(m, body)
    x, y = np.meshgrid(np.linspace(-0.4, 0.4, 9), np.linspace(-0.15, 0.15, 4))
    c, s_ = np.cos(poses[:, 2, None]), np.sin(poses[:, 2, None])
    px = poses[:, 0, None] + c * x.ravel() - s_ * y.ravel()
    py = poses[:, 1, None] + s_ * x.ravel() + c * y.ravel()
    assert sdf.at(np.stack([px, py], axis=-1)).min() > 0.0


def test_carrot_clearance_keeps_to_the_asked_direction_where_all_is_clear() -> None:
    """An obstacle 1.5 m left of the arc's axis: the farthest cell from it lies right of the
    axis; with 1 m of clearance counted as enough, the carrot stays on the axis, and where the
    obstacle is nearer than that it still moves away."""
    m = open_field()
    block(m, (0.0, 4.0), (1.5, 4.0))
    sdf = SignedDistanceField.from_map(m, PlannerConfig(), (0.0, 0.0))
    free = carrot_goal(sdf, (0.0, 0.0, 0.0), PlannerConfig(carrot_clearance=None))
    assert free is not None and free[1] < -0.5
    capped = PlannerConfig(carrot_clearance=1.0)
    on_axis = carrot_goal(sdf, (0.0, 0.0, 0.0), capped)
    assert on_axis is not None and abs(on_axis[1]) <= 0.1
    block(m, (0.0, 4.0), (0.7, 1.5))  # the obstacle now 0.7 m from the axis
    sdf = SignedDistanceField.from_map(m, capped, (0.0, 0.0))
    away = carrot_goal(sdf, (0.0, 0.0, 0.0), capped)
    assert away is not None and away[1] < -0.2 and sdf.at(away[None, :])[0] >= 1.0 - 0.1
    with pytest.raises(ConfigError, match="carrot_clearance"):
        PlannerConfig(carrot_clearance=0.3)


def trunk_at_front_right() -> LocalMap:
    """One obstacle cell (centre (0.45, -0.15)) 0.28 m from the cell of the front disc's centre
    of a robot at the origin facing +x: nearer than the discs' 0.35 m."""
    m = open_field()
    block(m, (0.41, 0.49), (-0.19, -0.11))
    return m


def disc_distance(planner: LocalPlanner, poses: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    """Distance from the nearest footprint disc's centre to ``xy`` at each pose, m (not
    quantised to the map's cells)."""
    axis = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=-1)
    centres = poses[:, None, :2] + planner.disc_offsets[None, :, None] * axis[:, None, :]
    return np.hypot(centres[..., 0] - xy[0], centres[..., 1] - xy[1]).min(axis=1)


@pytest.mark.parametrize("guarded", [True, False])
def test_a_body_too_close_to_a_trunk_turns_no_nearer_to_it(guarded: bool) -> None:
    cfg = PlannerConfig(median_size=1, guarded_turns=guarded)
    planner = LocalPlanner(cfg, body=(0.8, 0.3))
    m = trunk_at_front_right()
    sdf = SignedDistanceField.from_map(m, cfg)
    start = float(planner._body_distance(sdf, np.zeros((1, 1, 3)))[0, 0])
    assert start < planner.disc_radius  # every rollout collides by the old rule
    assert not planner.turn_clear(sdf, np.zeros(3), -1.0)  # the front corner swings into it
    assert planner.turn_clear(sdf, np.zeros(3), 1.0)
    poses, _ = drive(planner, m, (0.0, -3.0), 30)  # the goal lies to the right
    d = disc_distance(planner, poses, (0.45, -0.15))
    if guarded:  # slides left while it turns right, then goes
        assert d.min() >= d[0] - 1e-3
        assert poses[-1, 1] < -0.5
    else:  # the blind turn toward the goal swings the front disc nearer
        assert d.min() < d[0] - 0.02
