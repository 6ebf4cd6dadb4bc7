"""``wvn nav``: a demonstration, then the robot drives itself on what it learned (paper V).

Tasks (``nav.task``), each after ``wvn demo``'s demonstration (:func:`~wvn.sim.demo.teach`):

- ``goals``: ``nav.n_goals`` point-to-point goals, visited in turn, each hidden behind an object
  of ``nav.goal_kinds`` seen from the previous goal (:func:`place_goals`). A goal is reached when
  the odometry is within ``planner.goal_tolerance`` of it, given up after ``nav.goal_timeout`` s
  or a stall (the robot is then carried back to where it set out toward it). Reported: goals
  reached, collisions, stalls, the planner's recoveries, time per goal.
- ``path``: follow the world's dirt path for ``nav.path_length`` m with the smart carrot
  (:func:`follow_path`): the carrot's arc is centred on the bearing to the path point
  ``nav.path_lookahead`` m ahead, the SDF picks the goal inside it. Leaving the path by more than
  ``nav.max_path_deviation``, a collision or a stall is an *intervention*: the robot is put back
  on the path ahead and the count goes up. Reported: interventions per 500 m.

The geometric baselines need no learning: unless ``nav.teach_baselines``, they drive the
demonstration's route without camera or pipeline (the same physics: they start where ``wvn``
does) and plan on the depth alone.

Outputs in ``out_dir``: ``metrics.json``, ``topdown.png`` (:mod:`wvn.sim.nav_plots`) and
``camera_strip.png``.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import NavConfig, WVNConfig
from wvn.errors import InputError
from wvn.geometry import FloatArray
from wvn.paths import check_output_folder, prepare_output
from wvn.pipeline import WVNPipeline
from wvn.sim.demo import Teaching, demo_config, demonstration_operator, teach
from wvn.sim.diagnostics import finite_or_none
from wvn.sim.layout import BLOCKING_KINDS, WorldObject
from wvn.sim.nav import NavLoop, TickEvents
from wvn.sim.operator import demonstrate
from wvn.sim.simulator import Simulator
from wvn.sim.terrain import TerrainClass
from wvn.sim.worlds import World, build_world

__all__ = [
    "REASONS",
    "Goal",
    "GoalOutcome",
    "Intervention",
    "PathTracker",
    "ProgressWatch",
    "drive_to_goals",
    "follow_path",
    "footprint_radius",
    "place_goals",
    "run_nav",
]

_FOOTPRINT = {"bush": 1.1, "tall_grass": 1.3}
"""Ground footprint of an object as a multiple of its radius (bushes are clusters of ellipsoids,
grass patches have wobbly borders); trunks and rocks: their radius."""
_OFF_GROUND = (int(TerrainClass.MUD), int(TerrainClass.WATER))


def footprint_radius(o: WorldObject) -> float:
    """Radius of the ground an object covers, m (a tree's: its trunk)."""
    return _FOOTPRINT.get(o.kind, 1.0) * o.radius


def _blocking(world: World) -> NDArray[np.float64]:
    """``(B, 3)`` centre and footprint radius of the world's blocking objects."""
    rows = [(o.x, o.y, footprint_radius(o)) for o in world.objects if o.kind in BLOCKING_KINDS]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def _clearance(blocking: NDArray[np.float64], xy: FloatArray) -> float:
    """Distance from ``xy`` to the nearest blocking footprint's edge, m (inf without any)."""
    if not len(blocking):
        return math.inf
    return float(np.min(np.hypot(blocking[:, 0] - xy[0], blocking[:, 1] - xy[1]) - blocking[:, 2]))


@dataclass(frozen=True)
class Goal:
    """A goal of the ``goals`` task and what hides it."""

    xy: FloatArray
    hidden_by: str
    """Kind of the object on the straight line from the previous goal."""
    obstacle: tuple[float, float, float]
    """Centre and footprint radius of that object, m."""


def _goal_behind(
    world: World, p: FloatArray, o: WorldObject, cfg: NavConfig, blocking: NDArray[np.float64]
) -> FloatArray | None:
    """The goal ``nav.goal_behind`` past ``o`` on the ray from ``p``, if it fits the rules."""
    c = np.array([o.x, o.y])
    d = float(np.hypot(*(c - p)))
    e = footprint_radius(o)
    if d <= e + 1.0:  # the robot must start outside the object
        return None
    g = c + (c - p) / d * (e + cfg.goal_behind)
    lo, hi = cfg.goal_distance
    half = world.size / 2 - 3.0
    if not lo <= d + e + cfg.goal_behind <= hi or np.any(np.abs(g) > half):
        return None
    if int(world.class_at(g[0], g[1])) in _OFF_GROUND:
        return None
    return g if _clearance(blocking, g) >= cfg.goal_clearance else None


def _candidates(
    world: World,
    p: FloatArray,
    hides: list[WorldObject],
    used: set[int],
    cfg: NavConfig,
    blocking: NDArray[np.float64],
    rng: np.random.Generator,
) -> list[tuple[int, FloatArray]]:
    """The goals that fit from ``p``, in the order they are tried: the half nearest the world's
    centre shuffled first (so that the chain does not run into a corner), then the rest."""
    fits = [
        (i, g)
        for i, o in enumerate(hides)
        if i not in used
        for g in [_goal_behind(world, p, o, cfg, blocking)]
        if g is not None
    ]
    fits.sort(key=lambda f: float(np.hypot(*f[1])))
    inner, outer = fits[: (len(fits) + 1) // 2], fits[(len(fits) + 1) // 2 :]
    return [inner[k] for k in rng.permutation(len(inner))] + [
        outer[k] for k in rng.permutation(len(outer))
    ]


def place_goals(world: World, start: FloatArray, cfg: NavConfig, seed: int) -> list[Goal]:
    """``cfg.n_goals`` goals, each behind an object of ``cfg.goal_kinds`` (never one twice) on
    the straight line from the previous goal (the first: from ``start``, world ``(x, y)``),
    ``cfg.goal_distance`` from it, off mud and water, ``cfg.goal_clearance`` from every blocking
    object; drawn with a generator seeded by ``seed`` (:func:`_candidates`' order, backtracking
    where a chain runs out of candidates).

    Raises:
        InputError: no chain of ``cfg.n_goals`` goals fits.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 9]))
    blocking = _blocking(world)
    hides = [o for o in world.objects if o.kind in cfg.goal_kinds]
    origin = np.asarray(start, dtype=np.float64)[:2]
    chain: list[tuple[int, FloatArray]] = []
    stack = [_candidates(world, origin, hides, set(), cfg, blocking, rng)]
    for _ in range(20000):
        if len(chain) == cfg.n_goals:
            break
        if not stack:
            break
        if not stack[-1]:
            stack.pop()
            if chain:
                chain.pop()
            continue
        i, g = stack[-1].pop(0)
        chain.append((i, g))
        used = {j for j, _ in chain}
        stack.append(_candidates(world, g, hides, used, cfg, blocking, rng))
    if len(chain) < cfg.n_goals:
        raise InputError(
            f"no chain of {cfg.n_goals} goals behind {'/'.join(cfg.goal_kinds)} fits world "
            f"{world.preset} {world.seed} from ({origin[0]:.1f}, {origin[1]:.1f}) with "
            f"nav.goal_distance {cfg.goal_distance} m; widen it or change nav.goal_kinds"
        )
    return [
        Goal(g, str(hides[i].kind), (hides[i].x, hides[i].y, footprint_radius(hides[i])))
        for i, g in chain
    ]


@dataclass(frozen=True)
class GoalOutcome:
    """How one goal went."""

    goal: tuple[float, float]
    hidden_by: str
    reached: bool
    end: str
    """``reached``, ``timeout`` or ``stall``."""
    seconds: float
    """Simulated time spent on the goal, s."""
    distance: float
    """Distance driven toward it, m."""
    straight_line: float
    """Straight-line distance from where the robot started toward it, m."""
    collisions: int
    recoveries: int
    """Recovery behaviours the planner ran toward it."""


def _drive_to(loop: NavLoop, goal: Goal) -> GoalOutcome:
    """Drive toward ``goal`` until it is reached, the robot stalls (it is then carried back to
    where it set out, facing the goal: stuck in mud or water it could attempt nothing more) or
    ``nav.goal_timeout`` passes."""
    t0, d0, c0 = loop.sim_time, loop.distance, loop.monitor.collisions
    r0 = len(loop.recoveries)
    start = loop.sim.pose()[:2, 3].copy()
    back = _facing(start, goal.xy)
    tol, timeout = loop.planner.cfg.goal_tolerance, loop.cfg.nav.goal_timeout
    end = ""
    while not end:
        events = loop.step(goal=goal.xy)
        if float(np.hypot(*(loop.pose2d()[:2] - goal.xy))) <= tol:
            end = "reached"
        elif events.stall:
            end = "stall"
            loop.place(back)
        elif loop.sim_time - t0 >= timeout:
            end = "timeout"
    return GoalOutcome(
        goal=(float(goal.xy[0]), float(goal.xy[1])),
        hidden_by=goal.hidden_by,
        reached=end == "reached",
        end=end,
        seconds=loop.sim_time - t0,
        distance=loop.distance - d0,
        straight_line=float(np.hypot(*(goal.xy - start))),
        collisions=loop.monitor.collisions - c0,
        recoveries=len(loop.recoveries) - r0,
    )


def _facing(xy: FloatArray, target: FloatArray) -> FloatArray:
    """Ground pose ``(4, 4)`` at ``xy`` facing ``target``."""
    yaw = math.atan2(target[1] - xy[1], target[0] - xy[0])
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = xy[:2]
    return T


def _bar(total: float, desc: str, bar_format: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total, desc=desc, bar_format=bar_format, disable=not enabled, dynamic_ncols=True
    )


_GOALS_BAR = "{desc}: {percentage:3.0f}%|{bar}| {n}/{total} goals [{elapsed}<{remaining}{postfix}]"
"""Progress bar layout of :func:`drive_to_goals`: goals attempted."""
_PATH_BAR = (
    "{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} m driven [{elapsed}<{remaining}"
    "{postfix}]"
)
"""Progress bar layout of :func:`follow_path`: metres driven along the path."""


def drive_to_goals(loop: NavLoop, goals: list[Goal], progress: bool = False) -> list[GoalOutcome]:
    """Drive to each goal in turn (the next one from wherever the last attempt ended); with
    ``progress``, a bar of the goals attempted on stderr and one line per goal."""
    outcomes: list[GoalOutcome] = []
    bar = _bar(len(goals), "wvn nav goals", _GOALS_BAR, progress)
    try:
        for k, goal in enumerate(goals):
            out = _drive_to(loop, goal)
            outcomes.append(out)
            if progress:
                bar.write(
                    f"wvn nav: goal {k + 1}/{len(goals)} behind a {goal.hidden_by}: {out.end} "
                    f"after {out.seconds:.1f} simulated s, {out.collisions} collisions, "
                    f"{out.recoveries} recoveries",
                    file=sys.stderr,
                )
            reached = sum(o.reached for o in outcomes)
            bar.set_postfix_str(
                f"reached={reached}, collisions={sum(o.collisions for o in outcomes)}",
                refresh=False,
            )
            bar.update(1)
    finally:
        bar.close()
    return outcomes


class PathTracker:
    """Where the robot is along a closed path: its nearest point (searched forward from the last
    one, so progress never jumps across the loop), the deviation, poses on the path.

    Args:
        path: ``(P, 2)`` closed centre line, evenly spaced, m.
        blocking: ``(B, 3)`` centres and footprint radii of obstacles a placement keeps off, m.

    Raises:
        InputError: ``path`` is not ``(P, 2)`` with ``P >= 3`` (the ``flat`` world has none).
    """

    def __init__(self, path: FloatArray, blocking: NDArray[np.float64] | None = None) -> None:
        pts = np.asarray(path, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise InputError(
                f"the path task needs a world with a dirt path, got a path of shape "
                f"{pts.shape} (the flat world has none)"
            )
        self.path = pts
        self.spacing = float(np.mean(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        self.blocking = np.zeros((0, 3)) if blocking is None else blocking
        self.i: int | None = None

    def _steps(self, metres: float) -> int:
        return round(metres / self.spacing)

    def update(self, xy: FloatArray) -> float:
        """Track the robot at world ``xy``; returns its distance to the path's centre line, m."""
        n = len(self.path)
        if self.i is None:
            idx = np.arange(n)
        else:
            idx = (self.i + np.arange(-self._steps(1.0), self._steps(6.0))) % n
        d = np.hypot(self.path[idx, 0] - xy[0], self.path[idx, 1] - xy[1])
        self.i = int(idx[int(np.argmin(d))])
        return float(d.min())

    def point_ahead(self, metres: float) -> FloatArray:
        """The path point ``metres`` ahead of the tracked one."""
        assert self.i is not None, "update() first"
        return self.path[(self.i + self._steps(metres)) % len(self.path)]

    def bearing(self, xy: FloatArray, lookahead: float) -> float:
        """World bearing from ``xy`` to the path point ``lookahead`` m ahead, rad."""
        q = self.point_ahead(lookahead) - np.asarray(xy)[:2]
        return math.atan2(q[1], q[0])

    def pose_ahead(self, metres: float, clearance: float) -> FloatArray:
        """Ground pose ``(4, 4)`` on the path ``metres`` (or more, in 0.5 m steps, until
        ``clearance`` from every obstacle) ahead, facing along it; the tracker moves there."""
        assert self.i is not None, "update() first"
        n = len(self.path)
        k = self.i + self._steps(metres)
        for _ in range(40):
            if _clearance(self.blocking, self.path[k % n]) >= clearance:
                break
            k += self._steps(0.5)
        p, q = self.path[k % n], self.path[(k + 2) % n]
        yaw = math.atan2(q[1] - p[1], q[0] - p[0])
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:2, 3] = p
        self.i = k % n
        return T


@dataclass(frozen=True)
class Intervention:
    """The robot put back on the path."""

    xy: tuple[float, float]
    """Where it was, m."""
    t: float
    """Simulated time since the task began, s."""
    reason: str
    """``left the path``, ``collision``, ``stall`` or ``stuck``."""


REASONS = ("left the path", "collision", "stall", "stuck")
"""Why an intervention of the ``path`` task put the robot back (:class:`Intervention`)."""


@dataclass
class ProgressWatch:
    """Whether a robot is stuck: it drove less than ``metres`` in the last ``seconds``."""

    seconds: float
    metres: float = 1.0
    _since: tuple[float, float] | None = None

    def stuck(self, t: float, distance: float) -> bool:
        """At time ``t`` s with ``distance`` m driven so far; each window starts anew."""
        if self._since is None:
            self._since = (t, distance)
            return False
        t0, d0 = self._since
        if t - t0 < self.seconds:
            return False
        self._since = (t, distance)
        return distance - d0 < self.metres

    def reset(self) -> None:
        """Start a new window at the next call (the robot was put elsewhere)."""
        self._since = None


def _reason(events: TickEvents, off: bool, stuck: bool) -> str:
    """Why the robot must be put back this tick, or ``""``."""
    if events.collision:
        return "collision"
    if events.stall:
        return "stall"
    return "left the path" if off else "stuck" if stuck else ""


def follow_path(loop: NavLoop, tracker: PathTracker, progress: bool = False) -> list[Intervention]:
    """Follow ``tracker``'s path with the smart carrot for ``nav.path_length`` m (or at most
    ``path_length / path_speed`` s), putting the robot back on the path at each intervention;
    with ``progress``, a bar of the metres driven on stderr."""
    nav = loop.cfg.nav
    clearance = loop.planner.cfg.robot_radius + 0.3
    loop.place(tracker.pose_ahead(0.0, clearance))
    out: list[Intervention] = []
    watch = ProgressWatch(nav.path_stuck_time)
    bar = _bar(nav.path_length, "wvn nav path", _PATH_BAR, progress)
    try:
        while loop.distance < nav.path_length and loop.sim_time < nav.path_length / nav.path_speed:
            xy = loop.pose2d()[:2]
            events = loop.step(heading=tracker.bearing(xy, nav.path_lookahead))
            true_xy = loop.sim.pose()[:2, 3]
            off = tracker.update(true_xy) > nav.max_path_deviation
            reason = _reason(events, off, watch.stuck(loop.sim_time, loop.distance))
            if reason:
                out.append(
                    Intervention((float(true_xy[0]), float(true_xy[1])), loop.sim_time, reason)
                )
                loop.place(tracker.pose_ahead(1.0, clearance))
                watch.reset()
                bar.set_postfix_str(f"interventions={len(out)}", refresh=False)
            bar.update(min(loop.distance, nav.path_length) - bar.n)
    finally:
        bar.close()
    return out


def _goals_metrics(goals: list[Goal], outcomes: list[GoalOutcome]) -> dict[str, Any]:
    reached = [o for o in outcomes if o.reached]
    return {
        "goals": len(goals),
        "goals_reached": len(reached),
        "collisions": sum(o.collisions for o in outcomes),
        "seconds_per_reached_goal": finite_or_none(
            float(np.mean([o.seconds for o in reached])) if reached else math.nan
        ),
        "per_goal": [asdict(o) for o in outcomes],
    }


def _path_metrics(loop: NavLoop, interventions: list[Intervention]) -> dict[str, Any]:
    per500 = len(interventions) / loop.distance * 500.0 if loop.distance > 0 else math.nan
    return {
        "path_length_goal_m": loop.cfg.nav.path_length,
        "interventions": len(interventions),
        "interventions_per_500m": finite_or_none(per500),
        "intervention_reasons": {r: sum(i.reason == r for i in interventions) for r in REASONS},
        "collisions": loop.monitor.collisions,
        "per_intervention": [asdict(i) for i in interventions],
    }


def _counts(values: Iterable[str]) -> dict[str, int]:
    """How often each value occurs, sorted by value."""
    return dict(sorted(Counter(values).items()))


def _common_metrics(
    cfg: WVNConfig, loop: NavLoop, taught: Teaching | None, walls: tuple[float, float]
) -> dict[str, Any]:
    demo_wall, nav_wall = walls
    acc = taught.held_out.pixel_accuracy if taught is not None else math.nan
    return {
        "task": cfg.nav.task,
        "method": cfg.nav.method,
        "layer": loop.layer,
        "world": cfg.sim.world,
        "seed": cfg.sim.seed,
        "demo_seconds": cfg.sim.demo_duration,
        "held_out_pixel_accuracy": finite_or_none(acc),
        "learning_steps_demo": taught.learning_steps if taught is not None else 0,
        "learning_steps_total": loop.pipe.learner.steps if loop.pipe is not None else 0,
        "nav_sim_seconds": loop.sim_time,
        "distance_m": loop.distance,
        "stalls": loop.monitor.stalls,
        # a collision touching two kinds of obstacle counts in both
        "collisions_by_body": _counts(k for c in loop.collisions for k in c.bodies),
        "collisions_by_layer_mark": _counts(c.layer_mark for c in loop.collisions),
        "per_collision": [asdict(c) for c in loop.collisions],
        "recoveries": len(loop.recoveries),
        "recovery_behaviours": loop.planner.recovery.counts(),
        "ground_seconds": {k: round(v, 2) for k, v in sorted(loop.ground_seconds.items())},
        "wall_seconds_demo": demo_wall,
        "wall_seconds_nav": nav_wall,
        "real_time_factor_nav": loop.sim_time / nav_wall if nav_wall > 0 else None,
        "sim_m_per_wall_s": loop.distance / nav_wall if nav_wall > 0 else None,
    }


def _run_task(
    cfg: WVNConfig, loop: NavLoop, progress: bool
) -> tuple[dict[str, Any], list[Goal], list[Intervention]]:
    world = loop.sim.world
    if cfg.nav.task == "goals":
        goals = place_goals(world, loop.sim.pose()[:2, 3], cfg.nav, cfg.sim.seed)
        return _goals_metrics(goals, drive_to_goals(loop, goals, progress)), goals, []
    tracker = PathTracker(world.layout.path, _blocking(world))
    tracker.update(loop.sim.pose()[:2, 3])
    interventions = follow_path(loop, tracker, progress)
    return _path_metrics(loop, interventions), [], interventions


def _demonstration(
    sim: Simulator, progress: bool
) -> tuple[WVNPipeline | None, Teaching | None, FloatArray]:
    """The demonstration: taught into a new pipeline for ``wvn`` (and with
    ``nav.teach_baselines``), else its route driven without camera or pipeline; returns the
    pipeline, what it was taught and the ``(N, 2)`` demonstration's odometry positions."""
    cfg = sim.cfg
    if cfg.nav.method == "wvn" or cfg.nav.teach_baselines:
        pipe = WVNPipeline(cfg)
        taught = teach(sim, pipe, progress)
        return pipe, taught, taught.trajectory
    operator = demonstration_operator(sim.world, cfg)
    trajectory = [s.T_world_base[:2, 3] for s in demonstrate(sim, operator, render=False)]
    return None, None, np.asarray(trajectory, dtype=np.float64).reshape(-1, 2)


def run_nav(
    cfg: WVNConfig | None = None,
    world: str | None = None,
    seed: int | None = None,
    out_dir: str | Path = "out/nav",
    progress: bool = True,
) -> dict[str, Any]:
    """Demonstration with online learning, then ``cfg.nav.task`` with ``cfg.nav.method``;
    writes ``metrics.json``, ``topdown.png`` and ``camera_strip.png`` under ``out_dir`` (and
    ``trace.jsonl`` with ``nav.trace_every``).

    Raises:
        InputError: unknown world, no dirt path (``path`` task in ``flat``), no goal fits,
            ``out_dir`` is a file or cannot be created.
        RenderError: no offscreen OpenGL backend.
    """
    from wvn.sim.nav_plots import write_camera_strip, write_topdown

    cfg = demo_config(cfg or WVNConfig(), world, seed)
    out = check_output_folder(out_dir)
    wld = build_world(cfg.sim.world, cfg.sim.seed, cfg.sim)
    if cfg.nav.task == "path":
        PathTracker(wld.layout.path)  # fails before the demonstration, not after
    prepare_output(out)
    sim = Simulator(wld, cfg)
    try:
        wall0 = time.perf_counter()
        pipe, taught, demo = _demonstration(sim, progress)
        wall1 = time.perf_counter()
        loop = NavLoop(sim, pipe)
        with contextlib.ExitStack() as stack:
            if cfg.nav.trace_every > 0:
                loop.trace = stack.enter_context((out / "trace.jsonl").open("w"))
            metrics, goals, interventions = _run_task(cfg, loop, progress)
        walls = (wall1 - wall0, time.perf_counter() - wall1)
        metrics = {**_common_metrics(cfg, loop, taught, walls), **metrics}
        write_topdown(out / "topdown.png", loop, metrics, goals, interventions, demo)
        write_camera_strip(out / "camera_strip.png", loop.frames.items, cfg.nav.strip_frames)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        return metrics
    finally:
        sim.close()
