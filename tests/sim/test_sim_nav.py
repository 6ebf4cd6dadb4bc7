"""The closed loop (``wvn nav``) in real MuJoCo worlds, and its pieces on hand-made inputs."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.cli import main
from wvn.config import MapConfig, NavConfig, SimConfig, WVNConfig, load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.mapping import LocalMap
from wvn.pipeline import WVNPipeline
from wvn.sim import Simulator, WorldObject, build_world, sim_camera
from wvn.sim.demo import teach
from wvn.sim.nav import EventMonitor, NavLoop, calibrated, layer_mark, without_overhangs
from wvn.sim.nav_tasks import (
    REASONS,
    Goal,
    PathTracker,
    ProgressWatch,
    drive_to_goals,
    footprint_radius,
    place_goals,
)

pytestmark = pytest.mark.sim

TREE = WorldObject("tree", 3.0, 0.0, 0.2)
"""A trunk on the straight line from the flat world's start (0, 0) to the goal (6, 0)."""


def _small(**extra: dict) -> dict:
    """Frames, backbone input and demonstration small enough for a test."""
    data: dict = {
        "sim": {
            "demo_duration": 3.0,
            "image_height": 96,
            "image_width": 96,
            "texture_size": 256,
            "n_held_out": 2,
            "twist_noise": 0.0,
        },
        "demo": {"input_size": [128, 128], "steps_per_frame": 4, "eval_every": 10},
        "segmentation": {"n_segments": 60},
        "nav": {"steps_per_frame": 2, "strip_frames": 3},
    }
    for k, v in extra.items():
        data.setdefault(k, {}).update(v)
    return data


def _pose(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = x, y
    return T


# --------------------------------------------------------------------------- pieces
def test_calibration_sends_the_learner_threshold_to_the_planner_threshold() -> None:
    t = np.array([0.0, 0.01, 0.02, 0.5, 1.0])
    out = calibrated(t, threshold=0.02, planner_threshold=0.5)
    assert out == pytest.approx([0.0, 0.25, 0.5, 0.5 + 0.48 / 0.98 * 0.5, 1.0])
    grid = np.linspace(0, 1, 101)
    assert np.all(np.diff(calibrated(grid, 0.3, 0.6)) >= 0)  # monotone
    with pytest.raises(InputError, match="threshold must lie in"):
        calibrated(t, 0.0, 0.5)


def test_points_above_the_height_limit_are_dropped_from_the_depth() -> None:
    cfg = SimConfig(image_height=32, image_width=32)
    cam = sim_camera(cfg)
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = cam.T_base_cam[:3, :3]  # level base at the origin, camera height 0
    depth = np.full((32, 32), 3.0)
    out = without_overhangs(depth, cam, T_world_cam, ground_z=0.0, max_height=0.5)
    # the height of each pixel's point, computed the long way
    u, v = np.meshgrid(np.arange(32) + 0.5, np.arange(32) + 0.5)
    rays = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1],
                     np.ones_like(u)], axis=-1)  # fmt: skip
    z = (rays * 3.0) @ T_world_cam[:3, :3].T[:, 2]
    assert np.array_equal(np.isinf(out), z > 0.5)
    assert 0 < np.isinf(out).sum() < out.size
    assert np.all(out[~np.isinf(out)] == 3.0)


def test_event_monitor_counts_collisions_with_a_gap_and_stalls_after_their_time() -> None:
    m = EventMonitor(NavConfig(collision_gap=1.0, stall_speed=0.1, stall_time=2.0))
    contact = [True, True, False, False, True] + [False] * 10 + [True]
    hits = [m.update(0.1 * k, c, 0.0, 0.0).collision for k, c in enumerate(contact)]
    # the contact at 0.4 s is less than 1 s after the one at 0.1 s: the same collision
    assert hits.count(True) == 2 and hits[0] and hits[-1]
    m = EventMonitor(NavConfig(stall_speed=0.1, stall_time=2.0))
    stalls = [m.update(0.1 * k, False, 0.5, 0.02).stall for k in range(41)]
    assert stalls.index(True) == 20 and m.stalls == 2
    m = EventMonitor(NavConfig(stall_speed=0.1, stall_time=2.0))
    assert not any(m.update(0.1 * k, False, 0.15, 0.0).stall for k in range(50))  # slow command


def test_path_tracker_follows_a_circle_forward_and_places_off_obstacles() -> None:
    theta = np.linspace(0, 2 * np.pi, 629, endpoint=False)
    path = 10.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)  # counter-clockwise
    blocking = np.array([[0.0, 10.0, 0.3]])  # a trunk on the path at 90 deg
    tr = PathTracker(path, blocking)
    assert tr.update(np.array([11.5, 0.0])) == pytest.approx(1.5, abs=1e-6)
    # the chord to the point 3 m (0.3 rad) ahead on the circle turns by half that angle
    assert tr.bearing(np.array([10.0, 0.0]), 3.0) == pytest.approx(math.pi / 2 + 0.15, abs=0.01)
    for a in np.linspace(0.0, 1.5, 16):  # drive around toward the trunk
        tr.update(10.0 * np.array([math.cos(a), math.sin(a)]))
    T = tr.pose_ahead(0.0, clearance=0.7)
    assert math.hypot(T[0, 3], T[1, 3] - 10.0) - 0.3 >= 0.7  # not on the trunk
    assert T[0, 3] < 0.0  # beyond it, in the direction of travel
    with pytest.raises(InputError, match="dirt path"):
        PathTracker(np.zeros((0, 2)))


def test_goals_hide_behind_obstacles_and_are_reproducible() -> None:
    world = build_world("forest", 0, SimConfig(texture_size=256, n_held_out=0))
    cfg = NavConfig()
    start = world.start[:2, 3]
    goals = place_goals(world, start, cfg, seed=0)
    assert len(goals) == cfg.n_goals
    p = start
    for g in goals:
        c, r = np.array(g.obstacle[:2]), g.obstacle[2]
        # the object lies across the straight line, the goal is behind it at the set distance
        d = g.xy - p
        s = float(np.clip((c - p) @ d / (d @ d), 0.0, 1.0))
        assert np.hypot(*(p + s * d - c)) <= r + 1e-9 and 0.0 < s < 1.0
        assert cfg.goal_distance[0] <= np.hypot(*d) <= cfg.goal_distance[1] + 1e-9
        assert g.hidden_by in cfg.goal_kinds
        for o in world.objects:
            if o.kind in ("tree", "fir", "bush", "rock"):
                assert np.hypot(o.x - g.xy[0], o.y - g.xy[1]) - footprint_radius(o) >= 1.2 - 1e-9
        p = g.xy
    again = place_goals(world, start, cfg, seed=0)
    assert all(np.array_equal(a.xy, b.xy) for a, b in zip(goals, again, strict=True))
    other = place_goals(world, start, cfg, seed=1)
    assert not all(np.array_equal(a.xy, b.xy) for a, b in zip(goals, other, strict=True))
    with pytest.raises(InputError, match="no chain of 8 goals"):
        place_goals(world, start, NavConfig(goal_distance=(0.5, 1.0)), seed=0)


def test_nav_config_names_a_bad_value() -> None:
    with pytest.raises(ConfigError, match=r"nav\.goal_kinds"):
        load_config_dict({"nav": {"goal_kinds": ["lake"]}})
    with pytest.raises(ConfigError, match=r"nav\.method"):
        load_config_dict({"nav": {"method": "lidar"}})


# --------------------------------------------------------------------------- physics
def test_contact_with_a_trunk_is_a_collision_and_place_keeps_the_clock() -> None:
    cfg = WVNConfig(
        sim=SimConfig(texture_size=256, twist_noise=0.0, n_held_out=0),
        nav=NavConfig(trace_every=1.0),
    )
    sim = Simulator(build_world("flat", 0, cfg.sim, extra_objects=[TREE]), cfg)
    monitor = EventMonitor(cfg.nav)
    events = []
    for _ in range(70):  # 7 s at 1 m/s into the trunk 3 m ahead (a 4 s stall from ~2.6 s)
        sim.step(np.array([1.0, 0.0, 0.0]), 0.1)
        speed = float(np.hypot(*sim.twist()[:2]))
        events.append(monitor.update(sim.time, sim.in_contact(), 1.0, speed))
    first = [e.collision for e in events].index(True)
    assert 1.5 < 0.1 * (first + 1) < 3.0  # it reaches the trunk after ~2.4 m
    assert monitor.collisions == 1 and monitor.stalls == 1
    assert sim.in_contact() and sim.contact_bodies() == ["tree_trunk"]  # pressed against it
    points = sim.contact_points()  # on the trunk's surface, 0.2 m from its axis at (3, 0)
    assert len(points) >= 1
    np.testing.assert_allclose(np.hypot(points[:, 0] - 3.0, points[:, 1]), 0.2, atol=0.02)
    # the loop records it: one tick of a fresh loop begins pressed against the trunk; without a
    # pipeline the wvn layer it plans on was never filled, so the trunk was not seen there
    loop = NavLoop(sim, None, overview=False)
    loop.trace = io.StringIO()
    loop._trace_next = math.inf  # the schedule aside: only an event writes a line
    assert loop.step(goal=(6.0, 0.0)).collision
    [record] = loop.collisions
    assert record.bodies == ["tree_trunk"] and record.layer_mark == "unknown"
    assert not loop.step(goal=(6.0, 0.0)).collision  # still pressed: the same collision
    [line] = [json.loads(x) for x in loop.trace.getvalue().splitlines()]
    assert line["collision"] and line["bodies"] == ["tree_trunk"]
    t = sim.time
    sim.place(_pose(-2.0, 0.0))
    assert sim.time == t and not sim.in_contact() and sim.contact_bodies() == []
    assert sim.contact_points().shape == (0, 2)
    assert np.allclose(sim.pose()[:2, 3], [-2.0, 0.0]) and np.allclose(sim.twist(), 0.0)


def test_layer_mark_tells_an_obstacle_seen_from_one_missed() -> None:
    m = LocalMap(MapConfig(size=4.0, resolution=0.1), center=(0.0, 0.0))
    trav = m.layers["traversability"]
    xs, ys = m.cell_centers()
    trav[np.abs(xs) < 1.0, :] = 0.9  # seen ground, x in (-1, 1)
    trav[(np.abs(xs[:, None] - 0.5) < 0.06) & (np.abs(ys[None, :]) < 0.06)] = 0.1  # a trunk
    assert layer_mark(m, "traversability", [[0.5, 0.0]], 0.5, 0.1) == "obstacle"
    assert layer_mark(m, "traversability", [[0.5, 0.5]], 0.5, 0.1) == "traversable"
    assert layer_mark(m, "traversability", [[1.5, 0.0]], 0.5, 0.1) == "unknown"  # never seen
    assert layer_mark(m, "traversability", np.zeros((0, 2)), 0.5, 0.1) == "unknown"
    # two contacts, one at the trunk: it was seen
    assert layer_mark(m, "traversability", [[0.5, 0.5], [0.55, 0.0]], 0.5, 0.1) == "obstacle"
    gated = trav.copy()
    gated[(np.abs(xs[:, None] - 0.5) < 0.06) & (np.abs(ys[None, :] - 0.5) < 0.06)] = 0.0
    assert layer_mark(m, "traversability", [[0.5, 0.5]], 0.5, 0.1, gated) == "obstacle"
    with pytest.raises(InputError, match="layer must be one of"):
        layer_mark(m, "height", [[0.0, 0.0]], 0.5, 0.1)
    with pytest.raises(InputError, match=r"points must be \(N, 2\)"):
        layer_mark(m, "traversability", [0.0, 0.0], 0.5, 0.1)


# --------------------------------------------------------------------------- the loop
@pytest.mark.parametrize("method", ["geometric-step", "geometric-slope"])
def test_geometric_loop_drives_around_a_trunk_to_a_goal_behind_it(method: str) -> None:
    cfg = load_config_dict(_small(nav={"method": method, "strip_frames": 3}))
    sim = Simulator(build_world("flat", 0, cfg.sim, extra_objects=[TREE]), cfg)
    loop = NavLoop(sim, None, overview=False)  # geometry alone: no pipeline
    goal = np.array([6.0, 0.0])
    ys = []
    for _ in range(200):
        loop.step(goal=goal)
        ys.append(sim.pose()[1, 3])
        if np.hypot(*(loop.pose2d()[:2] - goal)) <= cfg.planner.goal_tolerance:
            break
    assert np.hypot(*(sim.pose()[:2, 3] - goal)) < 0.45
    assert loop.monitor.collisions == 0
    assert max(np.abs(ys)) > TREE.radius + 0.4  # it went around the trunk
    assert loop.local_map.layers[loop.layer].shape == (80, 80)
    assert loop.recoveries == []  # it was never stuck


def _traced_drive(trace: bool) -> tuple[NavLoop, list[tuple[float, np.ndarray, np.ndarray]]]:
    """40 ticks of the geometric loop around :data:`TREE` (with twist noise), traced or not."""
    cfg = load_config_dict(
        _small(nav={"method": "geometric-step", "trace_every": 0.5}, sim={"twist_noise": 0.05})
    )
    sim = Simulator(build_world("flat", 0, cfg.sim, extra_objects=[TREE]), cfg)
    loop = NavLoop(sim, None, overview=False)
    loop.trace = io.StringIO() if trace else None
    poses = []
    for _ in range(40):
        loop.step(goal=np.array([6.0, 0.0]))
        poses.append((round(loop.sim_time, 3), sim.pose()[:2, 3].copy(), loop.command.copy()))
    sim.close()
    return loop, poses


def test_trace_has_a_line_every_trace_every_seconds_with_what_the_planner_saw() -> None:
    loop, poses = _traced_drive(True)
    assert loop.trace is not None
    lines = [json.loads(line) for line in loop.trace.getvalue().splitlines()]
    # the first tick, then on the half seconds: 0.1, 0.5, 1.0, ... 4.0
    assert [line["t"] for line in lines] == pytest.approx([loop.dt, *(0.5 * np.arange(1, 9))])
    by_t = {t: (xy, cmd) for t, xy, cmd in poses}
    for line in lines:
        xy, cmd = by_t[line["t"]]
        np.testing.assert_allclose(line["pose"][:2], xy, atol=1e-3)
        np.testing.assert_allclose(line["command"], cmd, atol=1e-3)
        assert line["goal"] == [6.0, 0.0] and line["heading"] is None
        assert line["sdf"] is not None and line["sdf"] > 0.0  # never inside an obstacle
        assert not line["collision"] and line["bodies"] == []
    # tracing draws no noise of its own: the run is the same without it
    _, untraced = _traced_drive(False)
    for (t, xy, cmd), (t2, xy2, cmd2) in zip(poses, untraced, strict=True):
        assert t == t2 and np.array_equal(xy, xy2) and np.array_equal(cmd, cmd2)


WALL = [WorldObject("tree", 1.0, float(y), 0.15) for y in np.arange(-2.0, 2.01, 0.35)]
"""A row of trunks 1 m ahead of the flat world's start, 4 m wide, gaps narrower than the robot."""


def _before_the_wall(behaviours: list[str], ticks: int) -> tuple[NavLoop, np.ndarray]:
    """The geometric loop toward (4, 0) behind :data:`WALL` for ``ticks``; the yaws driven."""
    planner = {"recovery_behaviours": behaviours}
    cfg = load_config_dict(_small(nav={"method": "geometric-step"}, planner=planner))
    sim = Simulator(build_world("flat", 0, cfg.sim, extra_objects=WALL), cfg)
    loop = NavLoop(sim, None, overview=False)
    yaws = []
    for _ in range(ticks):
        loop.step(goal=np.array([4.0, 0.0]))
        yaws.append(loop.pose2d()[2])
    sim.close()
    return loop, np.unwrap(yaws)


def test_loop_standing_before_a_row_of_trunks_runs_each_recovery_once() -> None:
    # the camera sees the trunks and little ground: standing still is all the planner keeps
    still, yaws = _before_the_wall([], 120)
    assert still.distance < 0.05 and np.ptp(yaws) < 0.05 and still.recoveries == []
    loop, yaws = _before_the_wall(["spin", "back_up", "relax"], 250)
    names = [e.behaviour for e in loop.recoveries]
    assert names == ["spin", "back_up", "relax"]  # each once: it does not get around the row
    window = loop.planner.cfg.recovery_window
    assert loop.recoveries[0].t == pytest.approx(window, abs=0.15)
    assert np.ptp(yaws) > 0.5  # the spin turned the robot through the simulator's controller
    assert loop.monitor.collisions == 0 and loop.monitor.stalls == 0
    assert loop.planner.recovery.counts() == {"spin": 1, "back_up": 1, "relax": 1}
    assert loop.planner.recovery.exhausted


def test_closed_loop_after_a_demonstration_learns_on_and_reaches_a_free_goal() -> None:
    cfg = load_config_dict(_small())
    sim = Simulator(build_world("flat", 0, cfg.sim), cfg)
    pipe = WVNPipeline(cfg)
    taught = teach(sim, pipe, progress=False)
    nodes, steps = len(pipe.mission_graph), pipe.learner.steps
    assert taught.frames == 6 and steps > 0
    loop = NavLoop(sim, pipe)
    p = loop.pose2d()
    goal = p[:2] + 3.0 * np.array([math.cos(p[2]), math.sin(p[2])])  # open meadow ahead
    [out] = drive_to_goals(loop, [Goal(goal, "none", (0.0, 0.0, 0.0))])
    assert out.reached and out.collisions == 0 and out.seconds < 10.0 and out.recoveries == 0
    assert pipe.learner.steps > steps and len(pipe.mission_graph) > nodes  # it learns on
    trav = loop.local_map.layers["traversability"]
    assert np.isfinite(trav).sum() > 200  # the map got the predictions
    assert loop.frames.items and loop.ground_seconds["short_grass"] == pytest.approx(out.seconds)


def test_wvn_nav_path_task_writes_metrics_and_figures(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(json.dumps(_small(nav={"path_length": 4.0, "strip_frames": 2})))
    out = tmp_path / "nav"
    args = ["nav", "--config", str(cfg), "--task", "path", "--method", "geometric-step"]
    assert main([*args, "--world", "forest", "--seed", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "wvn nav path: 100%" in err and "4/4 m driven" in err  # the bar, in metres
    m = json.loads((out / "metrics.json").read_text())
    assert m["task"] == "path" and m["method"] == "geometric-step" and m["world"] == "forest"
    assert m["distance_m"] >= 4.0 and m["layer"] == "geometric_step"
    assert m["interventions"] == len(m["per_intervention"])
    assert tuple(m["intervention_reasons"]) == REASONS  # "stuck" counted beside the others
    assert m["recoveries"] == sum(m["recovery_behaviours"].values())
    assert set(m["recovery_behaviours"]) == {"spin", "back_up", "relax"}
    assert sum(m["collisions_by_body"].values()) >= m["collisions"]  # each touched >= 1 kind
    assert len(m["per_collision"]) == m["collisions"] == sum(m["collisions_by_layer_mark"].values())
    marks = {c["layer_mark"] for c in m["per_collision"]}
    assert marks <= {"obstacle", "traversable", "unknown"}
    assert (out / "topdown.png").stat().st_size > 10_000
    assert (out / "camera_strip.png").stat().st_size > 10_000
    assert main(["nav", "--config", str(cfg), "--task", "path", "--world", "flat", "--out",
                 str(tmp_path / "flat"), "--quiet"]) == 2  # fmt: skip


def test_wvn_nav_progress_names_its_units_and_quiet_hides_it(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(json.dumps(_small(nav={"n_goals": 1, "goal_timeout": 4.0, "strip_frames": 2})))
    args = ["nav", "--config", str(cfg), "--task", "goals", "--world", "forest", "--seed", "1"]
    assert main([*args, "--out", str(tmp_path / "loud")]) == 0
    captured = capsys.readouterr()
    err = captured.err
    # the demonstration in simulated seconds, then the goals attempted, one line per goal
    assert "wvn demo forest/1: 100%" in err and "3.0/3.0 simulated s" in err
    assert "held-out pixel acc=" in err
    assert "wvn nav goals: 100%" in err and "1/1 goals" in err
    assert "wvn nav: goal 1/1 behind a " in err and "simulated s" in err and "recoveries" in err
    metrics = json.loads(captured.out)
    assert metrics["goals"] == 1 and metrics["recoveries"] >= 0
    quiet = ["--method", "geometric-step", "--quiet"]  # no demonstration to learn: quick
    assert main([*args, *quiet, "--out", str(tmp_path / "quiet")]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and json.loads(captured.out)["goals"] == 1
    written = json.loads((tmp_path / "quiet" / "metrics.json").read_text())
    assert written["per_goal"][0]["recoveries"] == written["recoveries"]  # the one goal's
    (tmp_path / "file").write_text("")
    assert main([*args, *quiet, "--out", str(tmp_path / "file" / "nav")]) == 2
    assert "file exists and is not a folder" in capsys.readouterr().err


def test_progress_watch_calls_a_robot_stuck_that_drives_under_a_metre_in_its_window() -> None:
    watch = ProgressWatch(seconds=30.0)
    assert not watch.stuck(0.0, 0.0)  # the window starts
    assert not watch.stuck(29.9, 0.5)  # not yet a whole window
    assert watch.stuck(30.0, 0.9)  # 0.9 m in 30 s: stuck
    assert not watch.stuck(60.0, 5.0)  # 4.1 m in the next window
    watch.reset()
    assert not watch.stuck(61.0, 5.0) and not watch.stuck(90.0, 5.5)
    assert watch.stuck(91.0, 5.9)  # 0.9 m from 61 s to 91 s
