"""Recovery behaviours of the local planner (spin, back up, relax) on hand-made maps, in
kinematic rollouts of the real planner: stuck by choice, it gets out; in the open it never
recovers; a hopeless spell tries each behaviour once and ends."""

from __future__ import annotations

import itertools
from typing import Literal

import numpy as np
import pytest

from wvn.config import MapConfig, PlannerConfig, load_config_dict
from wvn.errors import ConfigError
from wvn.mapping import LocalMap
from wvn.planning import LocalPlanner, SignedDistanceField, rollout, wrap_angle

DT = 0.1
NONE: tuple[Literal["spin", "back_up", "relax"], ...] = ()
"""``planner.recovery_behaviours`` of a planner that never recovers (the planner before them)."""


def open_field(center: tuple[float, float] = (0.0, 0.0)) -> LocalMap:
    m = LocalMap(MapConfig(size=8.0, resolution=0.1), center=center)
    m.layers["traversability"][:] = 1.0
    return m


def block(m: LocalMap, x: tuple[float, float], y: tuple[float, float], value: float = 0.0) -> None:
    xs, ys = m.cell_centers()
    sel = (xs[:, None] > x[0]) & (xs[:, None] < x[1]) & (ys[None, :] > y[0]) & (ys[None, :] < y[1])
    m.layers["traversability"][sel] = value


def pocket() -> LocalMap:
    """Known walls left, right and ahead of the robot at the origin facing +x; open behind."""
    m = open_field()
    block(m, (-1.0, 0.9), (0.55, 0.85))
    block(m, (-1.0, 0.9), (-0.85, -0.55))
    block(m, (0.55, 0.85), (-0.85, 0.85))
    return m


def drive(
    planner: LocalPlanner,
    m: LocalMap,
    goal: tuple[float, float] | None,
    steps: int,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the planner's twist from ``start``; returns the poses and the twists."""
    pose = np.asarray(start, dtype=np.float64)
    poses, twists = [pose], []
    for _ in range(steps):
        twist = planner.step(m, pose, DT, goal)
        pose = rollout(pose, twist[None, :], DT, 1)[0, -1]
        poses.append(pose)
        twists.append(twist)
    return np.array(poses), np.array(twists)


def behaviours(planner: LocalPlanner) -> list[str]:
    return [e.behaviour for e in planner.recovery.events]


def known_clearance(m: LocalMap, poses: np.ndarray) -> float:
    """Least distance of the poses to a known obstacle (unknown cells free), m."""
    sdf = SignedDistanceField.from_map(m, PlannerConfig(unknown_is_obstacle=False))
    return float(sdf.at(poses[:, :2]).min())


def reached(poses: np.ndarray, goal: tuple[float, float], tol: float) -> bool:
    return bool((np.hypot(poses[:, 0] - goal[0], poses[:, 1] - goal[1]) <= tol).any())


def test_a_dead_end_is_left_by_a_spin_and_the_goal_behind_its_wall_reached() -> None:
    goal = (2.5, 0.0)
    still, twists = drive(
        LocalPlanner(PlannerConfig(recovery_behaviours=NONE)), pocket(), goal, 150
    )
    assert not still.any() and not twists.any()  # without recovery it stands still for good
    cfg = PlannerConfig()
    planner = LocalPlanner(cfg)
    poses, _ = drive(planner, pocket(), goal, 250)
    assert behaviours(planner) == ["spin"]
    [spin] = planner.recovery.events
    assert spin.t == pytest.approx(cfg.recovery_window) and spin.xy == (0.0, 0.0)
    moved = int(np.flatnonzero(np.hypot(poses[:, 0], poses[:, 1]) > 1e-6)[0])
    assert moved > round(cfg.recovery_window / DT)  # it stood still, then turned in place
    assert abs(wrap_angle(poses[moved, 2])) > np.pi / 2  # toward the open side behind it
    assert reached(poses, goal, cfg.goal_tolerance)
    assert known_clearance(pocket(), poses) >= cfg.robot_radius - 1e-9


def test_back_up_reverses_straight_when_the_cells_behind_are_free() -> None:
    cfg = PlannerConfig(recovery_behaviours=("back_up",))
    planner = LocalPlanner(cfg)
    poses, twists = drive(planner, pocket(), (2.5, 0.0), 200)
    assert behaviours(planner) == ["back_up"]
    back = twists[:, 0] < 0
    assert np.all(twists[back, 0] >= -cfg.recovery_backup_speed - 1e-12)
    assert np.all(twists[back, 1:] == 0.0)  # straight back, no turn
    travelled = -poses[:, 0].min()
    assert cfg.recovery_backup_distance <= travelled <= cfg.recovery_backup_distance + 0.05
    assert np.abs(poses[:, 1:]).max() == 0.0
    # it was all the sequence had: nothing more was tried
    assert planner.recovery.exhausted and planner.recovery.active is None
    # walled in behind as well, there is no back-up to try
    m = pocket()
    block(m, (-0.85, -0.55), (-0.85, 0.85))
    boxed = LocalPlanner(cfg)
    poses, _ = drive(boxed, m, (2.5, 0.0), 100)
    assert behaviours(boxed) == [] and not poses.any()


def test_a_wall_of_unknown_cells_ahead_is_turned_from_to_the_free_side_in_carrot_mode() -> None:
    m = open_field()
    xs, _ = m.cell_centers()
    m.layers["traversability"][xs > 0.3, :] = np.nan  # never seen ahead: no carrot in the arc
    still, _ = drive(LocalPlanner(PlannerConfig(recovery_behaviours=NONE)), m, None, 100)
    assert not still.any()
    cfg = PlannerConfig()
    planner = LocalPlanner(cfg)
    poses, _ = drive(planner, m, None, 150)
    assert behaviours(planner) == ["spin"]
    assert planner.recovery.events[0].t == pytest.approx(cfg.recovery_window)
    assert np.hypot(*poses[-1, :2]) > 2.0  # it drove off on the known side
    assert poses[:, 0].max() < 0.3 + 1e-9  # never into the cells it had not seen


def test_relax_crosses_unseen_ground_and_keeps_off_the_known_obstacle() -> None:
    m = open_field()
    m.layers["traversability"][:] = np.nan  # nothing seen but the ground at the robot's feet
    block(m, (1.0, 1.6), (0.47, 1.0))  # a known obstacle 0.5 m beside the straight line
    goal = (3.0, 0.0)
    cfg = PlannerConfig(blind_radius=0.5)
    without = LocalPlanner(PlannerConfig(blind_radius=0.5, recovery_behaviours=NONE))
    still, _ = drive(without, m, goal, 150)
    assert not still.any()
    planner = LocalPlanner(cfg)
    poses, _ = drive(planner, m, goal, 300)
    # no direction is more open, nothing behind is free: spin and back-up are skipped
    assert set(behaviours(planner)) == {"relax"}
    first = planner.recovery.events[0]
    assert first.t == pytest.approx(cfg.recovery_window)
    assert reached(poses, goal, cfg.goal_tolerance)
    assert known_clearance(m, poses) >= cfg.robot_radius - 1e-9
    # what let it go is the smaller clearance to unknown cells: at robot_radius it stays put
    strict = LocalPlanner(PlannerConfig(blind_radius=0.5, recovery_unknown_clearance=0.4))
    poses, _ = drive(strict, m, goal, 150)
    assert behaviours(strict) == ["relax"] and not poses.any()


def test_a_boxed_in_robot_tries_each_behaviour_once_then_stands() -> None:
    m = open_field()
    block(m, (-1.9, 0.85), (-0.85, 0.85))
    block(m, (-1.6, 0.55), (-0.55, 0.55), 1.0)  # a closed box, the robot at its front end
    cfg = PlannerConfig()
    planner = LocalPlanner(cfg)
    poses, _ = drive(planner, m, (3.0, 0.0), 500)
    assert behaviours(planner) == ["spin", "back_up", "relax"]
    assert planner.recovery.counts() == {"spin": 1, "back_up": 1, "relax": 1}
    times = [e.t for e in planner.recovery.events]
    assert times[0] == pytest.approx(cfg.recovery_window)
    assert all(b - a >= cfg.recovery_window - 1e-9 for a, b in itertools.pairwise(times))
    assert times[-1] < 30.0 and planner.recovery.exhausted  # 20 s more with nothing tried
    assert planner.recovery.active is None and not planner.twist.any()
    assert known_clearance(m, poses) >= cfg.robot_radius - 1e-9
    # a new goal starts the sequence over (the events stay)
    planner.step(m, poses[-1], DT, (-3.0, 3.0))
    assert not planner.recovery.exhausted and len(planner.recovery.events) == 3


def test_a_reset_stops_the_behaviour_in_progress_and_starts_the_sequence_over() -> None:
    cfg = PlannerConfig(recovery_behaviours=("spin",))
    planner = LocalPlanner(cfg)
    steps = round(cfg.recovery_window / DT) + 5
    poses, _ = drive(planner, pocket(), (2.5, 0.0), steps)
    assert planner.recovery.active == "spin" and poses[-1, 2] != 0.0
    planner.reset()  # carried back: it stands, the spell is over
    assert planner.recovery.active is None and not planner.twist.any()
    assert not planner.recovery.exhausted
    drive(planner, pocket(), (2.5, 0.0), steps)
    assert behaviours(planner) == ["spin", "spin"]


@pytest.mark.parametrize("goal", [(3.0, 0.0), (-3.0, 0.5), (0.0, 3.0)])
def test_in_the_open_the_planner_never_recovers(goal: tuple[float, float]) -> None:
    cfg = PlannerConfig()
    planner = LocalPlanner(cfg)
    poses, _ = drive(planner, open_field(), goal, 200)  # it waits at the goal 10 s or more
    assert reached(poses, goal, cfg.goal_tolerance)
    assert planner.recovery.events == [] and not planner.recovery.exhausted


def test_detours_and_the_carrot_in_a_corridor_never_recover() -> None:
    m = open_field((2.0, 0.0))
    block(m, (1.5, 2.1), (-0.6, 0.6))  # a tree on the straight line to the goal
    planner = LocalPlanner()
    poses, _ = drive(planner, m, (4.0, 0.0), 150)
    assert reached(poses, (4.0, 0.0), planner.cfg.goal_tolerance) and planner.recovery.events == []
    m = open_field((2.0, 0.0))
    m.layers["traversability"][:] = 0.0
    block(m, (-2.0, 6.0), (-0.7, 1.3), 1.0)
    planner = LocalPlanner()
    poses, _ = drive(planner, m, None, 40)
    assert poses[-1, 0] > 2.0 and planner.recovery.events == []


def test_recovery_keys_name_a_bad_value() -> None:
    with pytest.raises(ConfigError, match=r"planner\.recovery_behaviours"):
        load_config_dict({"planner": {"recovery_behaviours": ["spin", "pray"]}})
    with pytest.raises(ConfigError, match=r"planner\.recovery_unknown_clearance"):
        PlannerConfig(recovery_unknown_clearance=0.5, robot_radius=0.4)
    with pytest.raises(ConfigError, match=r"planner\.recovery_window"):
        PlannerConfig(recovery_window=0.0)
    cfg = load_config_dict({"planner": {"recovery_behaviours": []}})
    assert cfg.planner.recovery_behaviours == ()


def narrow_dead_end() -> LocalMap:
    """Known walls 0.45 m left and right of a robot at the origin facing +x and 0.65 m ahead:
    its 0.8 x 0.3 m body cannot turn round there with its discs' margin."""
    m = open_field()
    block(m, (-1.5, 0.9), (0.45, 0.85))
    block(m, (-1.5, 0.9), (-0.85, -0.45))
    block(m, (0.65, 0.95), (-0.85, 0.85))
    return m


@pytest.mark.parametrize("guarded", [True, False])
def test_a_spin_with_a_turn_check_stops_before_the_body_swings_into_a_wall(guarded: bool) -> None:
    cfg = PlannerConfig(guarded_turns=guarded)
    planner = LocalPlanner(cfg, body=(0.8, 0.3))
    m = narrow_dead_end()
    poses, _ = drive(planner, m, (2.5, 0.0), 300)
    assert behaviours(planner)[0] == "spin"
    sdf = SignedDistanceField.from_map(m, cfg)
    nearest = float(planner._body_distance(sdf, poses[None])[0].min())
    if guarded:  # a start, then the turn ahead is not clear: it ends; back-up and relax follow
        assert np.abs(poses[:, 2]).max() < 0.5
        assert behaviours(planner) == ["spin", "back_up", "relax"]
        assert nearest > 0.25
    else:  # the turn swings the discs' centres to within 0.2 m of the walls' cells
        assert np.abs(poses[:, 2]).max() > np.pi / 2
        assert nearest <= 0.2 + 1e-9
