"""SE(2) local planner on the signed distance field, and the smart carrot (paper IV-B, IV-C).

The planner (after Mattamala et al. 2022, which also plans on an SDF) scores constant body twists
``(vx, vy, wz)``, each rolled out for ``planner.horizon`` s: a rollout that passes nearer than
``robot_radius`` to an obstacle is refused; the others cost ``w_goal`` times their end's distance to
the goal plus ``w_clearance`` times their mean missing clearance (``clearance - sdf`` where
positive). The best twist is commanded within the velocity and acceleration limits. When every
rollout collides the robot turns in place toward the goal.

The smart carrot picks, in an arc ahead of the robot (``carrot_*``), the free cell farthest from
all obstacles (the nearer of equals to the arc's axis, then the farther ahead), so the robot keeps
to the middle of the traversable space; it is re-chosen whenever the SDF changes. With a global
goal (point-to-point), the goal itself is used.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from wvn.config import PlannerConfig
from wvn.errors import InputError
from wvn.geometry import FloatArray
from wvn.mapping.local_map import LocalMap
from wvn.planning.costmap import SignedDistanceField

__all__ = ["LocalPlanner", "carrot_goal", "rollout", "wrap_angle"]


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


def rollout(pose: ArrayLike, twists: FloatArray, dt: float, steps: int) -> FloatArray:
    """Poses ``(C, steps, 3)`` reached from SE(2) ``pose`` by constant body twists ``(C, 3)``,
    integrated with ``steps`` Euler steps of ``dt`` s (the first entry is after one step)."""
    x, y, yaw = _pose(pose)
    vx, vy, wz = twists[:, 0:1], twists[:, 1:2], twists[:, 2:3]
    headings = yaw + wz * dt * np.arange(steps)[None, :]  # heading at the start of each step
    dx = (vx * np.cos(headings) - vy * np.sin(headings)) * dt
    dy = (vx * np.sin(headings) + vy * np.cos(headings)) * dt
    return np.stack(
        [x + np.cumsum(dx, axis=1), y + np.cumsum(dy, axis=1), headings + wz * dt], axis=-1
    )


def carrot_goal(sdf: SignedDistanceField, pose: ArrayLike, cfg: PlannerConfig) -> FloatArray | None:
    """Smart carrot: the world ``(x, y)`` of the cell in the forward arc with the largest signed
    distance (ties: nearest the arc's axis, then farthest ahead); ``None`` if no cell of the arc
    keeps ``robot_radius`` from obstacles."""
    x, y, yaw = _pose(pose)
    xs, ys = sdf.cell_centers()
    dx, dy = xs[:, None] - x, ys[None, :] - y
    dist = np.hypot(dx, dy)
    off_axis = np.abs(wrap_angle(np.arctan2(dy, dx) - yaw))
    arc = (dist >= cfg.carrot_min_distance) & (dist <= cfg.carrot_max_distance)
    ok = arc & (off_axis <= cfg.carrot_half_angle) & (sdf.values > cfg.robot_radius)
    if not ok.any():
        return None
    values = np.minimum(sdf.values, 1e6)  # inf (no obstacle) compares equal
    i, j = np.nonzero(ok)
    order = np.lexsort((-dist[i, j], np.round(off_axis[i, j], 9), -values[i, j]))
    best = order[0]
    return np.array([xs[i[best]], ys[j[best]]])


class LocalPlanner:
    """Twist toward a local goal that keeps clearance, within the velocity and acceleration
    limits; keeps the last commanded twist."""

    def __init__(self, cfg: PlannerConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else PlannerConfig()
        self.twist = np.zeros(3)
        """Last commanded body twist ``(vx, vy, wz)``, m/s and rad/s."""
        self.goal: FloatArray | None = None
        """Last local goal (the global goal, or the smart carrot), world ``(x, y)``."""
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
        """Forget the commanded twist and the goal (the robot stands)."""
        self.twist = np.zeros(3)
        self.goal = None

    def step(
        self,
        local_map: LocalMap,
        pose: ArrayLike,
        dt: float,
        goal: ArrayLike | None = None,
    ) -> FloatArray:
        """One planning cycle: SDF of the map's ``planner.layer``, the local goal (``goal``,
        world ``(x, y)``, in point-to-point mode, else the smart carrot) and the twist."""
        p = _pose(pose)
        sdf = SignedDistanceField.from_map(local_map, self.cfg, p[:2])
        if goal is not None:
            self.goal = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        else:
            self.goal = carrot_goal(sdf, p, self.cfg)
        return self.command(sdf, p, dt, self.goal)

    def command(
        self, sdf: SignedDistanceField, pose: ArrayLike, dt: float, goal: ArrayLike | None
    ) -> FloatArray:
        """The twist for the next ``dt`` s toward ``goal`` (``None``: stop) on ``sdf``."""
        if not dt > 0:
            raise InputError(f"dt must be > 0, got {dt}")
        p = _pose(pose)
        desired = np.zeros(3)
        if goal is not None:
            g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
            if np.hypot(*(g - p[:2])) > self.cfg.goal_tolerance:
                desired = self._best_twist(sdf, p, g)
        self.twist = self._limit(desired, dt)
        return self.twist.copy()

    def _best_twist(
        self, sdf: SignedDistanceField, pose: FloatArray, goal: FloatArray
    ) -> FloatArray:
        c = self.cfg
        poses = rollout(pose, self.candidates, c.horizon / c.rollout_steps, c.rollout_steps)
        d = sdf.at(poses[..., :2])
        safe = d.min(axis=1) > c.robot_radius
        if not safe.any():
            bearing = float(wrap_angle(np.arctan2(*(goal - pose[:2])[::-1]) - pose[2]))
            return np.array([0.0, 0.0, np.copysign(c.max_wz, bearing)])
        to_goal = np.hypot(*(poses[:, -1, :2] - goal).T)
        missing = np.clip(c.clearance - d, 0.0, None).mean(axis=1)
        cost = np.where(safe, c.w_goal * to_goal + c.w_clearance * missing, np.inf)
        return np.asarray(self.candidates[int(np.argmin(cost))], dtype=np.float64)

    def _limit(self, desired: FloatArray, dt: float) -> FloatArray:
        c = self.cfg
        vmax = np.array([c.max_vx, c.max_vy, c.max_wz])
        amax = np.array([c.max_ax, c.max_ay, c.max_alpha]) * dt
        target = np.clip(desired, -vmax, vmax)
        return np.clip(self.twist + np.clip(target - self.twist, -amax, amax), -vmax, vmax)
