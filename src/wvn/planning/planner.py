"""SE(2) local planner on the signed distance field, and the smart carrot (paper IV-B, IV-C).

The planner (after Mattamala et al. 2022, which also plans on an SDF) scores candidate body twists
``(vx, vy, wz)``, each rolled out for ``planner.horizon`` s from the last commanded twist, reaching
its candidate at the largest accelerations as the commanded twist will. A rollout that passes
nearer than ``robot_radius`` to an obstacle is refused (with ``footprint_discs > 1`` and the
body's size: one on which any disc of the body's footprint, :func:`footprint_discs`, would
overlap one). The others cost ``w_goal`` times the least
cost-to-go along them (shortest path length to the goal through the cells ``robot_radius``, or
the footprint discs' radius if smaller, from obstacles, so convex obstacles make no local
minimum), plus ``w_time`` times the time to that
point, plus ``w_clearance`` times their mean missing clearance (``clearance - sdf`` where
positive), plus ``w_heading`` times the angle between their end heading and the goal. The best
twist is commanded within the velocity and acceleration limits, slowed to stop at the goal. When
every rollout collides the robot turns in place toward the goal (with ``guarded_turns``: only if
the body's discs stay clear over the turn, else it stands, and a body already too close may take
the rollouts that bring it no nearer). When it makes no progress toward
its local goal (standing still is often the one rollout left), :meth:`LocalPlanner.step` runs the
recovery behaviours of :mod:`wvn.planning.recovery`: spin, back up, relax.

The smart carrot picks, in an arc ahead of the robot (``carrot_*``), the free cell farthest from
all obstacles (the nearer of equals to the arc's axis, then the farther ahead), so the robot keeps
to the middle of the traversable space; it is re-chosen whenever the SDF changes. With a global
goal (point-to-point), the goal itself is used.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from numpy.typing import ArrayLike

from wvn.config import PlannerConfig
from wvn.errors import InputError
from wvn.geometry import FloatArray
from wvn.mapping.local_map import LocalMap
from wvn.planning.costmap import SignedDistanceField
from wvn.planning.recovery import Recovery

__all__ = ["LocalPlanner", "carrot_goal", "footprint_discs", "rollout", "wrap_angle"]


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Angle(s) wrapped to ``[-pi, pi)``."""
    return np.asarray((np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi, dtype=np.float64)


def _pose(pose: ArrayLike) -> FloatArray:
    arr = np.asarray(pose, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(
            f"pose must be a finite SE(2) (x, y, yaw), got {np.asarray(pose).tolist()}"
        )
    return arr


def rollout(
    pose: ArrayLike,
    twists: FloatArray,
    dt: float,
    steps: int,
    start: FloatArray | None = None,
    accel: FloatArray | None = None,
) -> FloatArray:
    """Poses ``(C, steps, 3)`` reached from SE(2) ``pose`` by body twists ``(C, 3)``, integrated
    with ``steps`` Euler steps of ``dt`` s (the first entry is after one step). With ``start`` and
    ``accel`` ``(3,)``, each twist is reached from ``start`` at the largest accelerations."""
    x, y, yaw = _pose(pose)
    k = np.arange(1, steps + 1)[None, :]
    if start is not None and accel is not None:
        change = np.clip(
            (twists - start)[:, None, :], -accel * dt * k[..., None], accel * dt * k[..., None]
        )
        v = start + change  # (C, steps, 3)
    else:
        v = np.broadcast_to(twists[:, None, :], (len(twists), steps, 3))
    vx, vy, wz = v[..., 0], v[..., 1], v[..., 2]
    headings = yaw + np.cumsum(wz * dt, axis=1)
    before = headings - wz * dt  # heading at the start of each step
    dx = (vx * np.cos(before) - vy * np.sin(before)) * dt
    dy = (vx * np.sin(before) + vy * np.cos(before)) * dt
    return np.stack([x + np.cumsum(dx, axis=1), y + np.cumsum(dy, axis=1), headings], axis=-1)


def footprint_discs(
    cfg: PlannerConfig, body: tuple[float, float] | None
) -> tuple[FloatArray, float]:
    """Offsets along the body's x axis, m, and radius of the discs the rollouts check: one disc
    of ``robot_radius`` without ``body`` (length, width, m) or with ``footprint_discs`` 1; else
    ``footprint_discs`` discs that cover the ``length x width`` box, each ``footprint_margin``
    wider.

    Raises:
        InputError: a body length or width that is not > 0.
    """
    n = cfg.footprint_discs
    if body is None or n == 1:
        return np.zeros(1), cfg.robot_radius
    length, width = (float(v) for v in body)
    if not (length > 0 and width > 0):
        raise InputError(f"body length and width must be > 0 m, got {length} and {width}")
    part = length / n
    offsets = -0.5 * length + part * (np.arange(n) + 0.5)
    return offsets, math.hypot(0.5 * part, 0.5 * width) + cfg.footprint_margin


def carrot_goal(
    sdf: SignedDistanceField,
    pose: ArrayLike,
    cfg: PlannerConfig,
    rank: SignedDistanceField | None = None,
) -> FloatArray | None:
    """Smart carrot: the world ``(x, y)`` of the cell in the forward arc with the largest signed
    distance, up to ``carrot_clearance`` (ties: nearest the arc's axis, then farthest ahead);
    ``None`` if no cell of the arc keeps ``robot_radius`` from obstacles. The cells that keep it
    are those of ``sdf``; ``rank`` (same grid; default ``sdf``) gives the distances they are
    ranked by (e.g. those of the known obstacles alone, :attr:`PlannerConfig.carrot_known_only`)."""
    x, y, yaw = _pose(pose)
    xs, ys = sdf.cell_centers()
    dx, dy = xs[:, None] - x, ys[None, :] - y
    dist = np.hypot(dx, dy)
    off_axis = np.abs(wrap_angle(np.arctan2(dy, dx) - yaw))
    arc = (dist >= cfg.carrot_min_distance) & (dist <= cfg.carrot_max_distance)
    ok = arc & (off_axis <= cfg.carrot_half_angle) & (sdf.values > cfg.robot_radius)
    if not ok.any():
        return None
    cap = 1e6 if cfg.carrot_clearance is None else cfg.carrot_clearance
    ranked = sdf if rank is None else rank
    values = np.minimum(ranked.values, cap)  # inf (no obstacle) compares equal
    i, j = np.nonzero(ok)
    order = np.lexsort((-dist[i, j], np.round(off_axis[i, j], 9), -values[i, j]))
    best = order[0]
    return np.array([xs[i[best]], ys[j[best]]])


class LocalPlanner:
    """Twist toward a local goal that keeps clearance, within the velocity and acceleration
    limits; keeps the last commanded twist.

    Args:
        cfg: the planner's settings.
        body: the robot's footprint ``(length, width)``, m, for ``footprint_discs > 1``
            (``robot.length``, ``robot.width``); ``None``: the disc of ``robot_radius``.
    """

    def __init__(
        self, cfg: PlannerConfig | None = None, body: tuple[float, float] | None = None
    ) -> None:
        self.cfg = cfg if cfg is not None else PlannerConfig()
        self.disc_offsets, self.disc_radius = footprint_discs(self.cfg, body)
        """The footprint the rollouts check: disc centres along the body's x axis, m, and
        their radius, m (the cost-to-go keeps the smaller of it and ``robot_radius``)."""
        self._passage = min(self.cfg.robot_radius, self.disc_radius)
        self.twist = np.zeros(3)
        """Last commanded body twist ``(vx, vy, wz)``, m/s and rad/s."""
        self.goal: FloatArray | None = None
        """Last local goal (the global goal, or the smart carrot), world ``(x, y)``."""
        self.field: SignedDistanceField | None = None
        """The signed distance field the last cycle planned on."""
        self.recovery = Recovery(self.cfg, self.turn_clear if self.cfg.guarded_turns else None)
        """What :meth:`step` does when stuck, and the behaviours it ran (``recovery.events``)."""
        self._global: FloatArray | None = None
        self._known = dataclasses.replace(self.cfg, unknown_is_obstacle=False)
        """The configuration of the field of the known obstacles alone (the recoveries')."""
        c = self.cfg
        grid = np.meshgrid(
            np.linspace(0.0, c.max_vx, c.n_vx),
            np.linspace(-c.max_vy, c.max_vy, c.n_vy) if c.n_vy > 1 else np.zeros(1),
            np.linspace(-c.max_wz, c.max_wz, c.n_wz) if c.n_wz > 1 else np.zeros(1),
            indexing="ij",
        )
        self.candidates = np.stack([g.ravel() for g in grid], axis=1)
        """Candidate body twists ``(C, 3)``."""

    def reset(self) -> None:
        """Forget the commanded twist, the goal and any recovery in progress (the robot stands;
        the recovery's events stay)."""
        self.twist = np.zeros(3)
        self.goal = None
        self._global = None
        self.recovery.reset()

    def step(
        self,
        local_map: LocalMap,
        pose: ArrayLike,
        dt: float,
        goal: ArrayLike | None = None,
        heading: float | None = None,
    ) -> FloatArray:
        """One planning cycle: SDF of the map's ``planner.layer``, the local goal (``goal``,
        world ``(x, y)``, in point-to-point mode, else the smart carrot in the arc around the
        world ``heading``, rad, by default the robot's) and the twist, or the twist of a recovery
        behaviour when the robot is stuck (:mod:`wvn.planning.recovery`)."""
        if not dt > 0:
            raise InputError(f"dt must be > 0, got {dt}")
        p = _pose(pose)
        sdf = SignedDistanceField.from_map(local_map, self.cfg, p[:2])
        relax = self.recovery.relaxing

        @functools.cache
        def known() -> SignedDistanceField:
            return SignedDistanceField.from_map(local_map, self._known, p[:2])

        field = known() if relax else sdf
        self.field = field
        axis = float(p[2]) if heading is None else float(heading)
        rank = known() if goal is None and self.cfg.carrot_known_only else None
        self.goal = self._local_goal(field, p, goal, axis, rank)
        grid = self._cost_to_go(field, p, self.goal)
        toward = axis if self.goal is None else math.atan2(*(self.goal - p[:2])[::-1])
        twist = self.recovery.update(sdf, p, self.goal, toward, dt, grid, known)
        if twist is None:
            return self._command(field, p, dt, self.goal, grid, sdf if relax else None)
        self.twist = self._limit(twist, dt)
        return self.twist.copy()

    def _local_goal(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        goal: ArrayLike | None,
        axis: float,
        rank: SignedDistanceField | None = None,
    ) -> FloatArray | None:
        """The global ``goal`` (a new one starts the recovery sequence over), else the smart
        carrot in the arc around ``axis`` (ranked on ``rank``, see :func:`carrot_goal`)."""
        if goal is None:
            self._global = None
            return carrot_goal(sdf, (pose[0], pose[1], axis), self.cfg, rank)
        g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        if self._global is None or float(np.hypot(*(g - self._global))) > self.cfg.goal_tolerance:
            self.recovery.reset()
        self._global = g
        return g

    def command(
        self, sdf: SignedDistanceField, pose: ArrayLike, dt: float, goal: ArrayLike | None
    ) -> FloatArray:
        """The twist for the next ``dt`` s toward ``goal`` (``None``: stop) on ``sdf``: one
        planning cycle without the smart carrot and without recovery."""
        g = None if goal is None else np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        return self._command(sdf, _pose(pose), dt, g, None)

    def _cost_to_go(
        self, sdf: SignedDistanceField, pose: FloatArray, goal: FloatArray | None
    ) -> FloatArray | None:
        """Cost-to-go grid toward ``goal`` (``None`` without a goal or within its tolerance)."""
        if goal is None or float(np.hypot(*(goal - pose[:2]))) <= self.cfg.goal_tolerance:
            return None
        return sdf.cost_to_go(goal, self._passage, pose[:2])

    def _command(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        dt: float,
        goal: FloatArray | None,
        grid: FloatArray | None,
        unknown: SignedDistanceField | None = None,
    ) -> FloatArray:
        """:meth:`command` with the cost-to-go ``grid`` toward ``goal`` if already computed;
        with the field ``unknown`` counting unknown cells as obstacles (the ``relax`` recovery),
        rollouts also keep ``recovery_unknown_clearance`` in it."""
        if not dt > 0:
            raise InputError(f"dt must be > 0, got {dt}")
        desired = np.zeros(3)
        if goal is not None:
            distance = float(np.hypot(*(goal - pose[:2])))
            if distance > self.cfg.goal_tolerance:
                if grid is None:
                    grid = sdf.cost_to_go(goal, self._passage, pose[:2])
                desired = self._best_twist(sdf, pose, goal, grid, unknown)
                # slow down so as to stop at the goal
                speed = float(np.hypot(*desired[:2]))
                stop = np.sqrt(2.0 * min(self.cfg.max_ax, self.cfg.max_ay) * distance)
                if speed > stop:
                    desired[:2] *= stop / speed
        self.twist = self._limit(desired, dt)
        return self.twist.copy()

    def _best_twist(
        self,
        sdf: SignedDistanceField,
        pose: FloatArray,
        goal: FloatArray,
        grid: FloatArray,
        unknown: SignedDistanceField | None,
    ) -> FloatArray:
        c = self.cfg
        accel = np.array([c.max_ax, c.max_ay, c.max_alpha])
        dt = c.horizon / c.rollout_steps
        poses = rollout(pose, self.candidates, dt, c.rollout_steps, self.twist, accel)
        d = sdf.at(poses[..., :2])
        floor = self.disc_radius
        if c.guarded_turns:  # already too close: no nearer than now
            floor = min(floor, float(self._body_distance(sdf, pose[None, None])[0, 0]) - 1e-9)
        safe = self._body_distance(sdf, poses).min(axis=1) >= floor
        if unknown is not None:
            safe &= unknown.at(poses[..., :2]).min(axis=1) >= c.recovery_unknown_clearance
        ctg = sdf.lookup(
            grid, poses[..., :2], np.hypot(poses[..., 0] - goal[0], poses[..., 1] - goal[1])
        )
        safe &= np.isfinite(ctg).all(axis=1)
        if not safe.any():
            bearing = float(wrap_angle(np.arctan2(*(goal - pose[:2])[::-1]) - pose[2]))
            if c.guarded_turns and not self.turn_clear(sdf, pose, pose[2] + bearing):
                return np.zeros(3)
            return np.array([0.0, 0.0, np.copysign(c.max_wz, bearing)])
        ctg = np.where(np.isfinite(ctg), ctg, 1e9)
        closest = ctg.argmin(axis=1)
        to_goal = ctg.min(axis=1)
        missing = np.clip(c.clearance - d, 0.0, None).mean(axis=1)
        end = poses[:, -1]
        bearing = np.arctan2(goal[1] - end[:, 1], goal[0] - end[:, 0])
        heading = np.abs(wrap_angle(bearing - end[:, 2])) * np.minimum(1.0, to_goal)
        cost = (
            c.w_goal * to_goal
            + c.w_time * (closest + 1) * dt
            + c.w_clearance * missing
            + c.w_heading * heading
        )
        cost = np.where(safe, cost, np.inf)
        return np.asarray(self.candidates[int(np.argmin(cost))], dtype=np.float64)

    def turn_clear(self, sdf: SignedDistanceField, pose: ArrayLike, heading: float) -> bool:
        """Whether the footprint discs keep their radius from obstacles (or, if the body is
        already nearer, come no nearer) over the next ``guard_turn`` rad of a turn in place from
        SE(2) ``pose`` toward the world ``heading`` (the shorter way)."""
        p = _pose(pose)
        turn = float(wrap_angle(heading - p[2]))
        angle = math.copysign(min(abs(turn), self.cfg.guard_turn), turn)
        n = max(1, math.ceil(abs(angle) / 0.05))
        yaws = p[2] + np.linspace(0.0, angle, n + 1)
        poses = np.stack([np.full_like(yaws, p[0]), np.full_like(yaws, p[1]), yaws], axis=-1)
        d = self._body_distance(sdf, poses[None])[0]
        return bool(d[1:].min() >= min(self.disc_radius, float(d[0]) - 1e-9))

    def _body_distance(self, sdf: SignedDistanceField, poses: FloatArray) -> FloatArray:
        """Least signed distance over the footprint's disc centres at rollout ``poses``
        ``(C, T, 3)``: ``(C, T)``."""
        if len(self.disc_offsets) == 1 and self.disc_offsets[0] == 0.0:
            return sdf.at(poses[..., :2])
        axis = np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1)
        centres = poses[..., None, :2] + self.disc_offsets[:, None] * axis[..., None, :]
        return sdf.at(centres).min(axis=-1)

    def _limit(self, desired: FloatArray, dt: float) -> FloatArray:
        c = self.cfg
        vmax = np.array([c.max_vx, c.max_vy, c.max_wz])
        amax = np.array([c.max_ax, c.max_ay, c.max_alpha]) * dt
        target = np.clip(desired, -vmax, vmax)
        return np.clip(self.twist + np.clip(target - self.twist, -amax, amax), -vmax, vmax)
