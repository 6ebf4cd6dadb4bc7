"""Recovery behaviours of the local planner when it is stuck (after nav2's spin and back-up).

The planner is *stuck* when its progress toward the local goal (per control tick, how much its
cost-to-go to the goal then in force, the shortest path length around obstacles, fell) sums to
less than ``planner.recovery_progress`` m over ``planner.recovery_window`` s (nav2's progress
checker, on progress rather than displacement), or when it seeks a smart carrot and finds none.
The typical case is standing still by choice: the one rollout left that keeps ``robot_radius``
from every obstacle and unknown cell. Stuck, it runs the next behaviour of
``planner.recovery_behaviours`` whose precondition holds, skipping the others:

- ``spin``: turn in place toward the most open direction (:func:`open_heading`: known free ground
  counts twice, ground never seen once, so the robot turns to a way out or to look where one may
  be) for at most ``recovery_spin_time`` s; skipped unless that way is ``robot_radius`` more open
  than straight ahead (:func:`openness`); with a turn check (the planner's ``guarded_turns``)
  also skipped, or ended, when the body's discs would not stay clear over the turn ahead.
- ``back_up``: reverse ``recovery_backup_distance`` m at ``recovery_backup_speed``, only while
  every point on the way keeps ``robot_radius`` from obstacles (:func:`free_behind`), for at most
  twice the time it should take.
- ``relax``: for ``recovery_relax_time`` s the planner plans (and picks the carrot) on the field
  of the known obstacles alone, unknown cells being free there, and a rollout must only keep
  ``recovery_unknown_clearance`` from unknown cells (``robot_radius`` from known obstacles, as
  always).

When a behaviour ends the progress watch starts afresh, and the next time the robot is stuck the
next behaviour runs. After the last one the recovery is *exhausted* and the planner plans as usual
(a goal then times out) until the stuck spell ends: the robot is ``recovery_progress`` nearer the
goal than where it first got stuck (measured on the current cost-to-go, also during ``relax``), a
new global goal comes or the planner is reset; the sequence then starts over. So a stuck spell
runs each behaviour at most once, and every behaviour ends.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from wvn.config import PlannerConfig
from wvn.geometry import FloatArray
from wvn.planning.costmap import SignedDistanceField

__all__ = [
    "BEHAVIOURS",
    "KnownField",
    "Recovery",
    "RecoveryEvent",
    "TurnCheck",
    "free_behind",
    "open_heading",
    "openness",
    "reach",
]

TurnCheck = Callable[[SignedDistanceField, FloatArray, float], bool]
"""Whether the body may turn in place from an SE(2) pose toward a world heading on a field."""
KnownField = Callable[[], SignedDistanceField]
"""Gives the field of the known obstacles alone (unknown cells free), computed when needed."""
BEHAVIOURS = ("spin", "back_up", "relax")
"""The recovery behaviours, in the default order."""

_DIRECTIONS = 32
"""Headings :func:`open_heading` compares."""
_SPIN_TOLERANCE = math.pi / _DIRECTIONS
"""A spin ends within this of its heading, rad (half the spacing of the headings compared)."""


def _wrap(a: ArrayLike) -> FloatArray:
    """Angle(s) wrapped to ``[-pi, pi)``, as :func:`wvn.planning.wrap_angle` (whose module imports
    this one)."""
    return np.asarray((np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def _samples(length: float, resolution: float) -> FloatArray:
    """Distances ``(n,)`` along a ray every half cell, the last one ``length``."""
    step = resolution / 2.0
    n = max(1, math.ceil(length / step))
    return np.minimum(np.arange(1, n + 1) * step, length)


def reach(
    sdf: SignedDistanceField, xy: FloatArray, headings: FloatArray, cfg: PlannerConfig
) -> FloatArray:
    """How far, m, the ray from world ``xy`` along each world heading ``(k,)`` keeps
    ``robot_radius`` from obstacles (in half cells, up to ``carrot_max_distance``)."""
    s = _samples(cfg.carrot_max_distance, sdf.resolution)
    unit = np.stack([np.cos(headings), np.sin(headings)], axis=1)
    blocked = sdf.at(xy[:2] + s[None, :, None] * unit[:, None, :]) < cfg.robot_radius
    return np.where(blocked.any(axis=1), s[blocked.argmax(axis=1)] - s[0], s[-1])


def openness(
    sdf: SignedDistanceField,
    known: SignedDistanceField,
    xy: FloatArray,
    headings: FloatArray,
    cfg: PlannerConfig,
) -> FloatArray:
    """How open each world heading ``(k,)`` is from world ``xy``, m: its :func:`reach` on ``sdf``
    (unknown cells are obstacles) plus that on ``known`` (the known obstacles alone), so known
    free ground counts twice and ground never seen, which turning toward shows, once."""
    return reach(sdf, xy, headings, cfg) + reach(known, xy, headings, cfg)


def open_heading(
    sdf: SignedDistanceField,
    known: SignedDistanceField,
    pose: FloatArray,
    toward: float,
    cfg: PlannerConfig,
) -> float:
    """World heading, rad, of the most open of 32 directions from SE(2) ``pose`` (:func:`openness`
    in whole cells); ties: the one nearest the world heading ``toward``."""
    headings = _wrap(np.arange(_DIRECTIONS) * (2.0 * np.pi / _DIRECTIONS))
    cells = np.floor(openness(sdf, known, pose, headings, cfg) / sdf.resolution + 1e-9)
    off = np.abs(_wrap(headings - toward))
    return float(headings[np.lexsort((off, -cells))[0]])


def free_behind(
    sdf: SignedDistanceField, pose: FloatArray, distance: float, cfg: PlannerConfig
) -> bool:
    """Whether every point up to ``distance`` m straight behind SE(2) ``pose`` keeps
    ``robot_radius`` from obstacles."""
    if distance <= 0.0:
        return True
    back = -np.array([math.cos(pose[2]), math.sin(pose[2])])
    points = pose[:2] + _samples(distance, sdf.resolution)[:, None] * back
    return bool((sdf.at(points) >= cfg.robot_radius).all())


def _progress(
    sdf: SignedDistanceField,
    before: FloatArray,
    now: FloatArray,
    goal: FloatArray,
    cost_to_go: FloatArray | None,
) -> float:
    """How much nearer ``goal`` the robot came from ``before`` to ``now`` (world ``(x, y)``), m:
    along the ``cost_to_go`` grid on ``sdf``'s cells where it is finite at both, else on the
    straight line."""
    points = np.stack([before, now])
    straight = np.hypot(points[:, 0] - goal[0], points[:, 1] - goal[1])
    if cost_to_go is not None:
        path = sdf.lookup(cost_to_go, points, straight)
        if np.isfinite(path).all():
            return float(path[0] - path[1])
    return float(straight[0] - straight[1])


@dataclass(frozen=True)
class RecoveryEvent:
    """A recovery behaviour that began."""

    t: float
    """Planner time (the sum of the ``dt`` it was given), s."""
    behaviour: str
    """``spin``, ``back_up`` or ``relax``."""
    xy: tuple[float, float]
    """Where the robot was, world m."""


class Recovery:
    """The progress watch and the recovery behaviours of one planner (see the module)."""

    def __init__(self, cfg: PlannerConfig, turn_clear: TurnCheck | None = None) -> None:
        self.cfg = cfg
        self.turn_clear = turn_clear
        """Checks the turn ahead of a ``spin`` (``None``: unchecked)."""
        self.clock = 0.0
        """Planner time: the sum of the ``dt`` of every update, s."""
        self.active: str | None = None
        """The behaviour in progress (``None``: the planner plans as usual)."""
        self.events: list[RecoveryEvent] = []
        """Every behaviour that began, in order (kept over resets)."""
        self._next = 0
        self._spell: FloatArray | None = None
        """Where the robot got stuck first since it last progressed (``None``: not stuck)."""
        self._since = 0.0
        self._progress = 0.0
        self._last: FloatArray | None = None
        self._ends = 0.0
        self._heading = 0.0
        self._origin = np.zeros(2)
        self._facing = np.zeros(2)

    @property
    def relaxing(self) -> bool:
        """The ``relax`` behaviour is in progress: plan on the known obstacles alone."""
        return self.active == "relax"

    @property
    def exhausted(self) -> bool:
        """Every behaviour of the sequence was tried since the robot last progressed."""
        return self._next >= len(self.cfg.recovery_behaviours)

    def counts(self) -> dict[str, int]:
        """Behaviours that began, by name (every one of :data:`BEHAVIOURS`, zeros included)."""
        return {b: sum(e.behaviour == b for e in self.events) for b in BEHAVIOURS}

    def reset(self) -> None:
        """Stop the behaviour in progress and start the sequence over (the events stay)."""
        self.active = None
        self._next, self._spell = 0, None
        self._restart_watch(None)

    def update(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        goal: FloatArray | None,
        toward: float,
        dt: float,
        cost_to_go: FloatArray | None = None,
        known: KnownField | None = None,
    ) -> FloatArray | None:
        """Advance by ``dt`` s at SE(2) ``pose`` with the local ``goal`` (``None``: a carrot
        sought, none found) whose world bearing is ``toward``, rad; ``cost_to_go``: the
        planner's grid toward ``goal`` on ``sdf``'s cells (progress is measured on it, else on
        the straight line); ``known``: gives the field of the known obstacles alone (``None``:
        ``sdf`` has no unknown cells). Returns the twist the behaviour in progress commands, or
        ``None`` when the planner plans (relaxed if :attr:`relaxing`)."""
        self.clock += dt
        if self.active is not None and self._finished(sdf, pose):
            self.active = None
            self._restart_watch(pose)
        if self.active in (None, "relax") and self._watch(sdf, pose, goal, cost_to_go):
            self._start_next(sdf, pose, toward, known)
        return self._twist(pose)

    def _restart_watch(self, pose: FloatArray | None) -> None:
        self._since, self._progress = self.clock, 0.0
        self._last = None if pose is None else pose[:2].copy()

    def _watch(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        goal: FloatArray | None,
        cost_to_go: FloatArray | None,
    ) -> bool:
        """Add this tick's progress; whether the robot is stuck (the watch then restarts)."""
        if goal is not None and self._last is not None:
            self._progress += _progress(sdf, self._last, pose[:2], goal, cost_to_go)
        self._last = pose[:2].copy()
        near = goal is not None and float(np.hypot(*(pose[:2] - goal))) <= self.cfg.goal_tolerance
        if near or self._progress >= self.cfg.recovery_progress:
            if near or self._left_spell(sdf, pose, goal, cost_to_go):
                self._next, self._spell = 0, None  # the sequence starts over
            self._restart_watch(pose)
            return False
        if self.clock - self._since < self.cfg.recovery_window - 1e-9:
            return False
        self._restart_watch(pose)
        if self.active is None and self._spell is None:
            self._spell = pose[:2].copy()
        return self.active is None

    def _left_spell(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        goal: FloatArray | None,
        cost_to_go: FloatArray | None,
    ) -> bool:
        """Whether the robot is ``recovery_progress`` nearer ``goal`` than where it got stuck
        (undoing a back-up is no way out)."""
        if self._spell is None or goal is None:
            return self._spell is None
        gain = _progress(sdf, self._spell, pose[:2], goal, cost_to_go)
        return gain >= self.cfg.recovery_progress

    def _start_next(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        toward: float,
        known: KnownField | None,
    ) -> None:
        sequence = self.cfg.recovery_behaviours
        while self._next < len(sequence):
            behaviour = sequence[self._next]
            self._next += 1
            if self._begin(behaviour, sdf, pose, toward, known):
                self.active = behaviour
                xy = (float(pose[0]), float(pose[1]))
                self.events.append(RecoveryEvent(self.clock, behaviour, xy))
                return

    def _begin(
        self,
        behaviour: str,
        sdf: SignedDistanceField,
        pose: FloatArray,
        toward: float,
        known: KnownField | None,
    ) -> bool:
        """Set up ``behaviour``; ``False`` when its precondition fails (it is skipped)."""
        c = self.cfg
        if behaviour == "spin":
            field = sdf if known is None else known()
            self._heading = open_heading(sdf, field, pose, toward, c)
            self._ends = self.clock + c.recovery_spin_time
            there, here = openness(sdf, field, pose, np.array([self._heading, pose[2]]), c)
            return bool(there >= here + c.robot_radius) and self._turn_clear(sdf, pose)
        if behaviour == "back_up":
            self._origin = pose[:2].copy()
            self._facing = np.array([math.cos(pose[2]), math.sin(pose[2])])
            self._ends = self.clock + 2.0 * c.recovery_backup_distance / c.recovery_backup_speed
            return free_behind(sdf, pose, c.recovery_backup_distance, c)
        self._ends = self.clock + c.recovery_relax_time
        return True

    def _finished(self, sdf: SignedDistanceField, pose: FloatArray) -> bool:
        if self.clock >= self._ends - 1e-9:
            return True
        if self.active == "spin":
            done = abs(float(_wrap(self._heading - pose[2]))) <= _SPIN_TOLERANCE
            return done or not self._turn_clear(sdf, pose)
        if self.active == "back_up":
            travelled = float((self._origin - pose[:2]) @ self._facing)
            left = self.cfg.recovery_backup_distance - travelled
            return left <= 0.0 or not free_behind(sdf, pose, left, self.cfg)
        return False

    def _turn_clear(self, sdf: SignedDistanceField, pose: FloatArray) -> bool:
        return self.turn_clear is None or self.turn_clear(sdf, pose, self._heading)

    def _twist(self, pose: FloatArray) -> FloatArray | None:
        c = self.cfg
        if self.active == "spin":
            error = float(_wrap(self._heading - pose[2]))
            rate = min(c.max_wz, math.sqrt(2.0 * c.max_alpha * abs(error)))
            return np.array([0.0, 0.0, math.copysign(rate, error)])
        if self.active == "back_up":
            return np.array([-c.recovery_backup_speed, 0.0, 0.0])
        return None
