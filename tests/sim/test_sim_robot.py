"""Velocity tracking comes from physics: trees stop the robot, mud drags it, tall grass does not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.config import SimConfig, WVNConfig
from wvn.errors import ConfigError, InputError
from wvn.sim import Simulator, TerrainClass, WorldObject, build_world
from wvn.supervision.score import TraversabilityScorer, velocity_error

pytestmark = pytest.mark.sim

TREE = WorldObject("tree", 2.5, 0.0, 0.2)
GRASS = WorldObject("tall_grass", 0.0, 6.0, 2.0, 1.2)
MUD = WorldObject("mud", 0.0, -6.0, 2.0)


def _pose(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = x, y
    return T


@pytest.fixture(scope="module")
def sim() -> Simulator:
    """A flat meadow with one lane per test: a tree, a tall-grass patch, a mud patch."""
    cfg = WVNConfig(sim=SimConfig(texture_size=256, twist_noise=0.0, n_held_out=0))
    world = build_world("flat", 0, cfg.sim, extra_objects=[TREE, GRASS, MUD])
    return Simulator(world, cfg)


def _drive(sim: Simulator, start: np.ndarray, seconds: float, v: float = 1.0):
    """Command ``v`` m/s straight ahead at 10 Hz; (x, measured vx, score, class) per tick."""
    sim.reset(start)
    scorer = TraversabilityScorer(sim.cfg.score)
    cmd = np.array([v, 0.0, 0.0])
    rows = []
    for _ in range(round(seconds * 10)):
        sim.step(cmd, 0.1)
        T, twist = sim.odometry()
        score = scorer.update(sim.time, cmd, twist[[0, 1, 5]])
        rows.append((T[0, 3], twist[0], score, int(sim.world.class_at(T[0, 3], T[1, 3]))))
    return np.array(rows)


def test_robot_pushed_into_a_tree_stops_and_its_score_falls(sim: Simulator) -> None:
    rows = _drive(sim, _pose(0.0, 0.0), 5.0)
    x, vx, score = rows[:, 0], rows[:, 1], rows[:, 2]
    assert score[5] > 0.9  # free driving at 0.5 s
    front = TREE.x - TREE.radius - sim.cfg.robot.length / 2
    assert x[-1] < front + 0.05  # the trunk holds it
    assert x[-1] > front - 0.3  # and it got there
    assert abs(vx[-1]) < 0.05
    assert velocity_error([1.0, 0.0], [vx[-1], 0.0]) > 0.45
    assert score[-1] < 0.1


def test_robot_keeps_its_speed_through_tall_grass(sim: Simulator) -> None:
    rows = _drive(sim, _pose(-4.0, GRASS.y), 8.0)
    inside = rows[:, 3] == TerrainClass.TALL_GRASS
    assert inside.sum() > 25  # about 3 s in the grass
    assert rows[inside, 1].min() > 0.9
    assert rows[:, 2][10:].min() > 0.9
    assert rows[-1, 0] > GRASS.x + GRASS.radius  # through and out


def test_mud_slows_the_robot_hard(sim: Simulator) -> None:
    rows = _drive(sim, _pose(-4.0, MUD.y), 6.0)
    inside = rows[:, 3] == TerrainClass.MUD
    assert inside.sum() > 10
    settled = rows[inside][5:]
    assert settled[:, 1].max() < 0.15  # held near 0.08 m/s under a 1 m/s command
    assert settled[-1, 2] < 0.1  # Eq. 1-2: the score labels it untraversable


def test_footprint_contact_holds_a_robot_by_the_share_of_it_in_mud(sim: Simulator) -> None:
    """``sim.ground_contact``: at the centre, mud acts only once the base's centre is in it; over
    the footprint, the front row of contacts in mud already holds the robot back."""
    cfg = dataclasses.replace(
        sim.cfg, sim=dataclasses.replace(sim.cfg.sim, ground_contact="footprint")
    )
    spread = Simulator(sim.world, cfg)
    edge = MUD.x - MUD.radius
    half = sim.cfg.robot.length / 2
    for s, fast in ((sim, True), (spread, False)):
        rows = _drive(s, _pose(-4.0, MUD.y), 4.0)
        front_in = (rows[:, 0] > edge - half + 0.1) & (rows[:, 3] != TerrainClass.MUD)
        assert front_in.sum() >= (1 if fast else 3)
        vx = rows[front_in, 1]
        assert (vx.min() > 0.9) if fast else (vx[2:].max() < 0.4)
        inside = rows[rows[:, 3] == TerrainClass.MUD]
        assert inside[-1, 1] < 0.15  # both are held in the mud
    with pytest.raises(ConfigError, match=r"sim\.ground_contact must be one of"):
        SimConfig(ground_contact="legs")  # type: ignore[arg-type]


def test_yaw_rate_and_lateral_commands_are_tracked_in_the_base_frame(sim: Simulator) -> None:
    sim.reset(_pose(10.0, 10.0, yaw=np.pi / 2))
    for _ in range(20):
        sim.step(np.array([0.0, 0.5, 0.3]), 0.1)
    twist = sim.twist()
    assert twist[1] == pytest.approx(0.5, abs=0.03)
    assert twist[0] == pytest.approx(0.0, abs=0.03)
    assert twist[5] == pytest.approx(0.3, abs=0.03)


def test_odometry_noise_and_reset() -> None:
    cfg = WVNConfig(sim=SimConfig(texture_size=128, twist_noise=0.05, n_held_out=0))
    sim = Simulator(build_world("flat", 0, cfg.sim), cfg)
    sim.reset(_pose(1.0, 2.0, yaw=1.0))
    T, _ = sim.odometry()
    assert np.allclose(T[:3, 3], [1.0, 2.0, 0.0])
    assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(1.0)
    twists = np.array([sim.odometry()[1] for _ in range(400)])
    assert twists[:, [0, 1, 5]].std(axis=0) == pytest.approx([0.05] * 3, rel=0.2)
    assert np.all(twists[:, 2:5] == 0.0)
    assert np.all(sim.twist() == 0.0)  # the true twist of a robot at rest
    sim.reset(_pose(-3.0, 0.0))  # reset restarts the seeded noise
    sim.odometry()
    assert np.array_equal(np.array([sim.odometry()[1] for _ in range(400)]), twists)


def test_step_rejects_a_malformed_command(sim: Simulator) -> None:
    with pytest.raises(InputError, match="command must have 3 values"):
        sim.step(np.zeros(2), 0.1)
    with pytest.raises(InputError, match="T_world_base must be a"):
        sim.reset(np.eye(3))
