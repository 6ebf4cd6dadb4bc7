"""The demonstration: an operator driving the route, held-out test views, a fixed-horizon baseline.

Like the paper's human teleoperation, :class:`DemonstrationOperator` drives the world's route
(along the dirt path, off it through tall grass, around trees) with pure pursuit;
:func:`demonstrate` runs it and yields commands, odometry and frames at their rates.
:func:`held_out_views` gives test viewpoints with tall grass, mud, trees, bushes, rocks or water
on the ground ahead, where a fixed horizon line (:func:`horizon_baseline`, traversable below one
image row) is wrong.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from wvn.config import SimConfig
from wvn.errors import InputError
from wvn.geometry import CameraInfo, check_pose, yaw_of
from wvn.sim.simulator import Frame, Simulator
from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN, GT_UNTRAVERSABLE
from wvn.sim.worlds import World

__all__ = [
    "DemonstrationOperator",
    "Glance",
    "SimSample",
    "best_horizon_row",
    "demonstrate",
    "held_out_views",
    "horizon_baseline",
    "horizon_row",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Glance:
    """A stop on the route to show the robot something: at route point ``index`` (first lap),
    turn on the spot to face ``target`` ``(x, y)``, m, and hold still for ``hold`` seconds.

    With ``wade_to`` (a later route point), the operator then drives on to it (into ground that
    slows the robot, where the velocity-error score labels it) and backs straight out to the
    hold point: turning on the spot in that ground would score well, the command having no
    forward speed to miss. The route then goes on from ``index``'s mirror across ``wade_to``
    (the spur's way back)."""

    index: int
    target: tuple[float, float]
    hold: float
    wade_to: int | None = None


_FACING = 0.08
"""Heading error, rad, under which a glance counts as facing its target."""
_TURN_TIMEOUT = 15.0
"""Seconds a glance turns toward its target, wades or backs out at most (then goes on)."""
_BACK_SPEED = 1.0
"""Backing out of a wade, as a fraction of the operator's speed."""


def _heading_error(T: FloatArray, target: FloatArray) -> float:
    """Yaw, rad in ``[-pi, pi]``, that turns the base at ``T`` ``(4, 4)`` to face ``target``."""
    d = target - T[:2, 3]
    return math.remainder(math.atan2(d[1], d[0]) - yaw_of(T), math.tau)


class DemonstrationOperator:
    """Pure-pursuit driver of a closed route (it keeps lapping), stopping for its glances.

    Args:
        route: ``(M, 2)`` closed loop of evenly spaced points, m.
        speed: forward speed on straight stretches, m/s (slower in tight turns).
        lookahead: distance ahead along the route that it steers toward, m.
        max_yaw_rate: largest commanded yaw rate, rad/s.
        glances: stops on the first lap (:class:`Glance`), in any order.

    Raises:
        InputError: ``route`` is not ``(M, 2)`` with ``M >= 3``, or a glance's index is not a
            route point.
    """

    def __init__(
        self,
        route: FloatArray,
        speed: float = 0.8,
        lookahead: float = 1.0,
        max_yaw_rate: float = 0.8,
        glances: Sequence[Glance] = (),
    ) -> None:
        route = np.asarray(route, dtype=np.float64)
        if route.ndim != 2 or route.shape[1] != 2 or len(route) < 3:
            raise InputError(f"route must be (M, 2) with M >= 3 points, got shape {route.shape}")
        bad = [
            g.index
            for g in glances
            if not 0 <= g.index < len(route)
            or (g.wade_to is not None and not g.index < g.wade_to <= (len(route) + g.index) // 2)
        ]
        if bad:
            raise InputError(
                f"glance indices must lie in [0, {len(route)}), with wade_to after them and "
                f"their mirror on the route, got the glances at {bad}"
            )
        self.route = route
        self.glances = sorted(glances, key=lambda g: g.index)
        self._glance = 0  # the next glance
        self._phase = "wait"  # of the next glance: wait, turn, hold, wade, back
        self._since = 0.0  # when the phase began
        self.speed = speed
        self.max_yaw_rate = max_yaw_rate
        spacing = float(np.mean(np.linalg.norm(np.diff(route, axis=0), axis=1)))
        self._ahead = max(1, round(lookahead / spacing))
        self._window = max(5, round(3.0 / spacing))
        self.lookahead = lookahead
        self._i: int | None = None
        self._laps = 0

    @classmethod
    def for_world(cls, world: World, cfg: SimConfig | None = None) -> DemonstrationOperator:
        """The operator of ``world``'s route with ``cfg``'s speed, lookahead and yaw-rate limit."""
        cfg = cfg or SimConfig()
        return cls(world.route, cfg.demo_speed, cfg.lookahead, cfg.max_yaw_rate)

    @property
    def progress(self) -> float:
        """Distance driven along the route, m (laps included; 0 before the first command)."""
        if self._i is None:
            return 0.0
        length = float(
            np.sum(np.linalg.norm(np.diff(self.route, axis=0, append=self.route[:1]), axis=1))
        )
        return self._laps * length + self._i / len(self.route) * length

    @property
    def glances_begun(self) -> int:
        """Glances begun so far, the one in progress included (they run in route order)."""
        return self._glance + (self._phase != "wait")

    def _enter(self, phase: str, t: float) -> None:
        self._phase, self._since = phase, t

    def _glancing(self, t: float, T: FloatArray) -> FloatArray | None:
        """The twist of a glance in progress, else ``None`` (pure pursuit); starts the next glance
        once the route point it waits for is reached (first lap only)."""
        if self._glance >= len(self.glances) or self._laps > 0 or self._i is None:
            return None
        g = self.glances[self._glance]
        late = t - self._since > _TURN_TIMEOUT
        if self._phase == "wait":
            if self._i < g.index:
                return None
            self._enter("turn", t)
        if self._phase == "turn":
            err = _heading_error(T, np.asarray(g.target))
            if abs(err) >= _FACING and not late:
                wz = math.copysign(min(self.max_yaw_rate, max(0.2, 1.5 * abs(err))), err)
                return np.array([0.0, 0.0, wz])
            self._enter("hold", t)
        if self._phase == "hold":
            if t - self._since < g.hold:
                return np.zeros(3)
            self._enter("wade" if g.wade_to is not None else "done", t)
        if g.wade_to is not None:
            hold_point, wet_end = self.route[g.index], self.route[g.wade_to]
            along = wet_end - hold_point
            ahead = float((T[:2, 3] - hold_point) @ along / (along @ along))  # 0 hold, 1 end
        if self._phase == "wade":
            if ahead < 1.0 and not late:  # straight on to the wet end
                err = _heading_error(T, wet_end)
                wz = float(np.clip(2.0 * err, -self.max_yaw_rate, self.max_yaw_rate))
                return np.array([self.speed, 0.0, wz])
            self._enter("back", t)
        if self._phase == "back":
            assert g.wade_to is not None
            if ahead > 0.0 and not late:  # still past the hold point
                return np.array([-_BACK_SPEED * self.speed, 0.0, 0.0])
            self._i = 2 * g.wade_to - g.index  # the hold point's mirror on the way back
        self._glance += 1
        self._enter("wait", t)
        return self._glancing(t, T)

    def command(self, t: float, T_world_base: FloatArray) -> FloatArray:
        """Twist ``(vx, vy, wz)`` (base frame) for the robot at ``T_world_base`` ``(4, 4)``.

        Between glances the operator is time-invariant (``t``, the simulation time, times a
        glance's hold); progress along the route only moves forward, so it never cuts a loop
        short.
        """
        T = check_pose(T_world_base, "T_world_base")
        p = T[:2, 3]
        m = len(self.route)
        if self._i is None:
            self._i = int(np.argmin(np.linalg.norm(self.route - p, axis=1)))
        else:
            idx = (self._i + np.arange(self._window)) % m
            best = int(idx[np.argmin(np.linalg.norm(self.route[idx] - p, axis=1))])
            if best < self._i:
                self._laps += 1
            self._i = best
        glancing = self._glancing(t, T)
        if glancing is not None:
            return glancing
        target = self.route[(self._i + self._ahead) % m] - p
        yaw = yaw_of(T)
        c, s = math.cos(yaw), math.sin(yaw)
        bx, by = c * target[0] + s * target[1], -s * target[0] + c * target[1]
        alpha = math.atan2(by, bx)
        if abs(alpha) > math.pi / 2:  # facing away: turn on the spot
            return np.array([0.0, 0.0, math.copysign(self.max_yaw_rate, alpha)])
        v = self.speed * max(0.3, math.cos(alpha))
        wz = float(
            np.clip(
                2.0 * v * math.sin(alpha) / max(math.hypot(bx, by), 1e-6),
                -self.max_yaw_rate,
                self.max_yaw_rate,
            )
        )
        return np.array([v, 0.0, wz])


@dataclass(frozen=True)
class SimSample:
    """One control tick of a simulated run.

    Attributes:
        t: simulation time, s.
        command: ``(3,)`` twist ``(vx, vy, wz)`` commanded from ``t`` on (base frame).
        T_world_base: ``(4, 4)`` odometry pose at ``t``.
        twist: ``(6,)`` measured twist at ``t`` in the base frame.
        frame: the camera frame at ``t`` on camera ticks, else ``None``.
    """

    t: float
    command: FloatArray
    T_world_base: FloatArray
    twist: FloatArray
    frame: Frame | None


def demonstrate(
    sim: Simulator,
    operator: DemonstrationOperator,
    duration: float | None = None,
    control_rate: float | None = None,
    camera_rate: float | None = None,
    render: bool = True,
) -> Iterator[SimSample]:
    """Drive ``operator``'s route in ``sim`` from its current state and yield every control tick.

    Rates and duration default to ``sim.cfg.sim`` (``demo_duration``, ``control_rate``,
    ``camera_rate``); frames come every ``round(control_rate / camera_rate)`` ticks. The operator
    steers from the true pose, as a person watching the robot would; the samples carry the
    odometry.
    """
    s = sim.cfg.sim
    duration = s.demo_duration if duration is None else duration
    control_rate = s.control_rate if control_rate is None else control_rate
    camera_rate = s.camera_rate if camera_rate is None else camera_rate
    if not control_rate > 0 or not camera_rate > 0:
        raise InputError(
            f"rates must be > 0, got control_rate={control_rate}, camera_rate={camera_rate}"
        )
    dt = 1.0 / control_rate
    every = max(1, round(control_rate / camera_rate))
    for k in range(round(duration * control_rate)):
        t = sim.time
        T, twist = sim.odometry()
        command = operator.command(t, sim.pose())
        frame = sim.render() if render and k % every == 0 else None
        yield SimSample(t=t, command=command, T_world_base=T, twist=twist, frame=frame)
        sim.step(command, dt)


def held_out_views(world: World, base_to_ground: float = 0.0) -> list[FloatArray]:
    """Held-out test poses ``T_world_base`` ``(4, 4)`` of ``world`` (see :attr:`Layout.held_out`).

    Each looks from up to a few metres at tall grass, mud, a tree, a bush, a rock or the lake,
    from a spot off the obstacles; the base sits ``base_to_ground`` above the ground.
    """
    views = []
    for T in world.layout.held_out:
        V = T.copy()
        V[2, 3] += base_to_ground
        views.append(V)
    return views


def horizon_row(camera: CameraInfo) -> float:
    """Image row (continuous) where the horizon of a level base projects in ``camera``."""
    forward = camera.T_base_cam[:3, :3].T @ np.array([1.0, 0.0, 0.0])
    if forward[2] <= 1e-9:
        raise InputError(
            f"the camera does not look forward: optical axis . base x = {forward[2]:.3f}"
        )
    return float(camera.K[1, 2] + camera.K[1, 1] * forward[1] / forward[2])


def horizon_baseline(height: int, width: int, row: float) -> NDArray[np.uint8]:
    """Fixed-horizon prediction ``(height, width)``: 1 (traversable) on pixel rows whose centre lies
    below ``row``, 0 above."""
    if height < 1 or width < 1:
        raise InputError(f"image size must be positive, got {height}x{width}")
    below = (np.arange(height) + 0.5) > row
    return np.repeat(
        np.where(below, GT_TRAVERSABLE, GT_UNTRAVERSABLE).astype(np.uint8)[:, None], width, axis=1
    )


def best_horizon_row(gts: Sequence[NDArray[np.uint8]]) -> int:
    """The horizon row (0..H) whose :func:`horizon_baseline` scores the highest pixel accuracy over
    the known pixels of ground-truth images ``(H, W)`` (1 traversable, 0 untraversable, 255
    unknown).

    Raises:
        InputError: no images, or images of different sizes.
    """
    if not gts:
        raise InputError("best_horizon_row needs at least one ground-truth image, got none")
    shapes = {np.shape(g) for g in gts}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise InputError(
            f"ground-truth images must all be (H, W) of one size, got shapes {sorted(shapes)}"
        )
    stack = np.stack(gts)
    trav = ((stack == GT_TRAVERSABLE).sum(axis=(0, 2))).astype(np.float64)
    untrav = ((stack != GT_TRAVERSABLE) & (stack != GT_UNKNOWN)).sum(axis=(0, 2)).astype(np.float64)
    # row r: rows < r predicted untraversable, rows >= r traversable
    correct = np.concatenate([[0.0], np.cumsum(untrav)]) + np.concatenate(
        [np.cumsum(trav[::-1])[::-1], [0.0]]
    )
    return int(np.argmax(correct))
