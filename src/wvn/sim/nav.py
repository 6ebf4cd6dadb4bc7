"""The closed loop in a simulated world (paper IV): predict, map, plan, drive, keep learning.

One :meth:`NavLoop.step` is one control tick. On camera ticks the frame goes through
:meth:`WVNPipeline.add_image` (prediction, mission node), ``nav.steps_per_frame`` learning steps
follow in this thread, and the frame's depth (overhangs above ``nav.max_point_height`` dropped)
is fused into the robot-centric :class:`~wvn.mapping.LocalMap` with the predicted traversability
at the same points. The traversability is *calibrated* first (:func:`calibrated`): a monotone
piecewise-linear map that sends the learner's threshold to ``planner.threshold``, so that the
planner's obstacles are the learner's untraversable pixels. Every tick feeds the odometry and the
command in force to :meth:`WVNPipeline.add_proprioception`, plans on the SDF of the method's layer
(:data:`METHOD_LAYERS`) toward a global goal or the smart carrot, and steps the physics with the
twist through the simulator's own controller, so mud, slopes and obstacles act on the robot.
When the robot makes no progress the planner runs its recovery behaviours
(:mod:`wvn.planning.recovery`: spin, back up, relax), listed in :attr:`NavLoop.recoveries`.

:class:`EventMonitor` counts collisions (the robot's body touching a trunk, bush or rock,
contacts closer than ``nav.collision_gap`` s apart being one) and stalls (commanded at least
``2 * nav.stall_speed`` but moving slower than ``nav.stall_speed`` for ``nav.stall_time`` s).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal, TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import NavConfig, WVNConfig
from wvn.errors import InputError
from wvn.geometry import CameraInfo, FloatArray, yaw_of
from wvn.mapping import LocalMap, add_geometric_layers
from wvn.pipeline import Prediction, WVNPipeline
from wvn.planning import LocalPlanner, RecoveryEvent, SignedDistanceField, planning_layer
from wvn.sim.diagnostics import CLASS_NAMES
from wvn.sim.simulator import Frame, Simulator

__all__ = [
    "METHOD_LAYERS",
    "CollisionRecord",
    "EventMonitor",
    "LayerMark",
    "NavFrame",
    "NavLoop",
    "TickEvents",
    "calibrated",
    "layer_mark",
    "without_overhangs",
]

METHOD_LAYERS = {
    "wvn": "traversability",
    "geometric-slope": "geometric_slope",
    "geometric-step": "geometric_step",
}
"""Map layer the planner plans on for each ``nav.method``."""


def calibrated(
    traversability: ArrayLike, threshold: float, planner_threshold: float
) -> NDArray[np.float64]:
    """Traversability in ``[0, 1]`` mapped monotonically, piecewise linearly, so that 0 stays 0,
    1 stays 1 and the learner's ``threshold`` becomes ``planner_threshold``.

    Raises:
        InputError: a threshold outside ``(0, 1)``.
    """
    for name, v in (("threshold", threshold), ("planner_threshold", planner_threshold)):
        if not 0.0 < v < 1.0:
            raise InputError(f"{name} must lie in (0, 1), got {v}")
    t = np.clip(np.asarray(traversability, dtype=np.float64), 0.0, 1.0)
    low = t * (planner_threshold / threshold)
    high = planner_threshold + (t - threshold) * ((1.0 - planner_threshold) / (1.0 - threshold))
    return np.where(t < threshold, low, high)


def without_overhangs(
    depth: ArrayLike, camera: CameraInfo, T_world_cam: ArrayLike, ground_z: float, max_height: float
) -> NDArray[np.float64]:
    """``depth`` ``(H, W)`` with ``inf`` (no return) where the point lies more than
    ``max_height`` above ``ground_z`` (the ground under the robot), m."""
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != (camera.height, camera.width):
        raise InputError(
            f"depth must be ({camera.height}, {camera.width}) like the camera, got {d.shape}"
        )
    T = np.asarray(T_world_cam, dtype=np.float64)
    K = camera.K
    u = (np.arange(camera.width) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(camera.height) + 0.5 - K[1, 2]) / K[1, 1]
    # world z of the pixel's point: the third row of R times (u, v, 1) * depth
    dz = T[2, 0] * u[None, :] + T[2, 1] * v[:, None] + T[2, 2]
    with np.errstate(invalid="ignore"):
        z = T[2, 3] + dz * d
        return np.where(z - ground_z > max_height, np.inf, d)


@dataclass(frozen=True)
class TickEvents:
    """What one control tick brought."""

    collision: bool = False
    """A new collision began."""
    stall: bool = False
    """A stall of ``nav.stall_time`` s completed."""


def _num(v: float) -> float | None:
    """``v`` to 4 decimals for a JSON line; ``None`` for inf and NaN (not JSON)."""
    f = float(v)
    return round(f, 4) if math.isfinite(f) else None


@dataclass
class EventMonitor:
    """Counts collisions and stalls from the contact state and the commanded and measured speed."""

    cfg: NavConfig
    collisions: int = 0
    stalls: int = 0
    _last_contact: float | None = None
    _stalled_since: float | None = None

    def update(self, t: float, contact: bool, commanded: float, measured: float) -> TickEvents:
        """The events at simulation time ``t`` s: ``contact`` with an obstacle, ``commanded`` and
        ``measured`` planar speeds, m/s."""
        collision = False
        if contact:
            last = self._last_contact
            collision = last is None or t - last > self.cfg.collision_gap
            self._last_contact = t
            self.collisions += int(collision)
        slow = commanded >= 2.0 * self.cfg.stall_speed and measured < self.cfg.stall_speed
        stall = False
        if not slow:
            self._stalled_since = None
        elif self._stalled_since is None:
            self._stalled_since = t
        elif t - self._stalled_since >= self.cfg.stall_time:
            stall = True
            self.stalls += 1
            self._stalled_since = t  # a stall going on counts again after stall_time
        return TickEvents(collision=collision, stall=stall)

    def clear(self) -> None:
        """Forget a stall in progress (the robot was put elsewhere)."""
        self._stalled_since = None


LayerMark = Literal["obstacle", "traversable", "unknown"]
"""How a map layer had the ground where the robot touched an obstacle."""


def layer_mark(
    local_map: LocalMap,
    layer: str,
    points: ArrayLike,
    threshold: float,
    radius: float,
    values: FloatArray | None = None,
) -> LayerMark:
    """How ``layer`` marks the cells within ``radius`` m of world ``points`` ``(N, 2)``:
    ``obstacle`` if any seen cell is below ``threshold``, else ``traversable`` if any is seen,
    else ``unknown`` (also for no points, or points outside the map). It tells a collision the
    layer saw coming (a planning miss) from one it did not (a perception miss). ``values``:
    the layer as the planner sees it (:func:`wvn.planning.planning_layer`), if not the layer.

    Raises:
        InputError: an unknown layer or points not ``(N, 2)``.
    """
    if layer not in local_map.layers:
        raise InputError(f"layer must be one of {sorted(local_map.layers)}, got {layer!r}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"points must be (N, 2) world (x, y), got shape {pts.shape}")
    xs, ys = local_map.cell_centers()
    near = np.zeros((local_map.n, local_map.n), dtype=bool)
    for x, y in pts:
        near |= np.hypot(xs[:, None] - x, ys[None, :] - y) <= radius
    grid = local_map.layers[layer] if values is None else values
    seen = grid[near][np.isfinite(grid[near])]
    if (seen < threshold).any():
        return "obstacle"
    return "traversable" if seen.size else "unknown"


@dataclass(frozen=True)
class CollisionRecord:
    """One collision of the closed loop, as it began."""

    t: float
    """Simulated seconds the loop had driven, s."""
    xy: tuple[float, float]
    """The robot's true position, m."""
    bodies: list[str]
    """Kinds of the obstacles touched (:meth:`Simulator.contact_bodies`)."""
    layer_mark: LayerMark
    """How the planner's layer had the ground within a cell of the contact points
    (:func:`layer_mark`)."""


@dataclass(frozen=True)
class NavFrame:
    """A camera frame of the closed loop with the prediction it got."""

    t: float
    rgb: NDArray[np.uint8]
    traversability: NDArray[np.float32] | None
    """``(H, W)`` predicted traversability (uncalibrated); ``None`` without a pipeline."""
    threshold: float | None
    depth: NDArray[np.float32] | None = None
    """``(H, W)`` the depth fused (overhangs dropped), kept where there is no prediction, m."""


@dataclass
class _Thinned:
    """At most ``2 * keep`` items spread evenly over everything offered (every ``stride``-th)."""

    keep: int
    items: list[NavFrame] = field(default_factory=list)
    stride: int = 1
    offered: int = 0

    def offer(self, item: NavFrame) -> None:
        if self.keep > 0 and self.offered % self.stride == 0:
            self.items.append(item)
            if len(self.items) >= 2 * self.keep:
                self.items = self.items[::2]
                self.stride *= 2
        self.offered += 1


class NavLoop:
    """The closed loop of one robot: ``sim`` drives, ``pipe`` predicts and learns.

    Args:
        sim: the simulator (its ``cfg`` is the loop's configuration).
        pipe: the pipeline, taught or not; ``None``: no prediction and no learning (the geometric
            baselines need only the depth), the map's traversability layer stays unknown.
        overview: also fuse into a map of the whole world (for the top-down plot).
    """

    def __init__(self, sim: Simulator, pipe: WVNPipeline | None, overview: bool = True) -> None:
        cfg: WVNConfig = sim.cfg
        self.sim, self.pipe, self.cfg = sim, pipe, cfg
        xy = sim.pose()[:2, 3]
        self.local_map = LocalMap(cfg.map, center=xy)
        size = sim.world.size + cfg.map.size
        self.overview = LocalMap(dataclasses.replace(cfg.map, size=size)) if overview else None
        layer = METHOD_LAYERS[cfg.nav.method]
        self.planner = LocalPlanner(
            dataclasses.replace(cfg.planner, layer=layer),  # type: ignore[arg-type]
            body=(cfg.robot.length, cfg.robot.width),
        )
        self.monitor = EventMonitor(cfg.nav)
        self.command = np.zeros(3)
        self.dt = 1.0 / cfg.sim.control_rate
        self._every = max(1, round(cfg.sim.control_rate / cfg.sim.camera_rate))
        self._tick = 0
        self.frames = _Thinned(cfg.nav.strip_frames)
        self.trajectory: list[FloatArray] = [sim.pose()[:2, 3].copy()]
        """True positions after each tick, m (NaN rows separate the pieces of a run cut by a
        :meth:`place`)."""
        self.distance = 0.0
        """Distance driven (true positions, teleports excluded), m."""
        self.sim_time = 0.0
        """Simulated seconds driven by the loop."""
        self.local_goal: FloatArray | None = None
        self.collisions: list[CollisionRecord] = []
        """Each collision as it began, with how the planner's layer had the contact."""
        self.ground_seconds: dict[str, float] = {}
        """Simulated seconds the robot's centre spent on each ground class (``CLASS_NAMES``)."""
        self.trace: TextIO | None = None
        """Where :meth:`trace_line` goes every ``nav.trace_every`` s (``None``: nowhere)."""
        self._trace_next = 0.0

    @property
    def collision_xy(self) -> list[FloatArray]:
        """Where each collision began, m."""
        return [np.array(c.xy) for c in self.collisions]

    @property
    def layer(self) -> str:
        return self.planner.cfg.layer

    @property
    def recoveries(self) -> list[RecoveryEvent]:
        """The planner's recovery behaviours so far (planner time: the loop's ``sim_time``)."""
        return self.planner.recovery.events

    def pose2d(self) -> FloatArray:
        """Odometry SE(2) pose ``(x, y, yaw)``."""
        T, _ = self.sim.odometry()
        return np.array([T[0, 3], T[1, 3], yaw_of(T)])

    def step(self, goal: ArrayLike | None = None, heading: float | None = None) -> TickEvents:
        """One control tick toward world ``goal`` ``(x, y)``; without one, toward the smart carrot
        in the arc around ``heading`` (rad; default the robot's)."""
        sim = self.sim
        t = sim.time
        T, twist = sim.odometry()
        if self.pipe is not None:
            self.pipe.add_proprioception(t, T, twist, self.command)
        self.local_map.move_to(T[:2, 3])
        if self._tick % self._every == 0:
            self._on_frame(t, T)
        self._tick += 1
        pose = np.array([T[0, 3], T[1, 3], yaw_of(T)])
        self.command = self.planner.step(self.local_map, pose, self.dt, goal, heading)
        self.local_goal = self.planner.goal
        before = sim.pose()[:2, 3]
        sim.step(self.command, self.dt)
        after = sim.pose()[:2, 3]
        self.distance += float(np.hypot(*(after - before)))
        self.sim_time += self.dt
        self.trajectory.append(after.copy())
        ground = CLASS_NAMES[int(sim.world.class_at(after[0], after[1]))]
        self.ground_seconds[ground] = self.ground_seconds.get(ground, 0.0) + self.dt
        measured = float(np.hypot(*sim.twist()[:2]))
        commanded = float(np.hypot(*self.command[:2]))
        events = self.monitor.update(sim.time, sim.in_contact(), commanded, measured)
        if events.collision:
            self._record_collision(after)
        self._trace(events, pose, heading)
        return events

    def _trace(self, events: TickEvents, odometry: FloatArray, heading: float | None) -> None:
        every = self.cfg.nav.trace_every
        if self.trace is None or every <= 0:
            return
        if self.sim_time + 1e-9 >= self._trace_next or events.collision or events.stall:
            self.trace.write(json.dumps(self.trace_line(events, odometry, heading)) + "\n")
            while self._trace_next <= self.sim_time + 1e-9:
                self._trace_next += every

    def trace_line(
        self, events: TickEvents, odometry: FloatArray, heading: float | None
    ) -> dict[str, Any]:
        """One line of the trace: simulated ``t`` s; ``pose`` (true) and ``odometry``
        ``(x, y, yaw)``, m and rad; ``command`` the body twist ``(vx, vy, wz)``; ``heading`` the
        bearing asked in carrot mode, rad; ``goal`` the local goal, m; ``recovery`` the behaviour
        running; ``sdf`` the planner's signed distance at the robot and ``sdf_goal`` at the goal,
        m; ``collision`` / ``stall`` this tick's events and ``bodies`` the bodies touched."""
        T = self.sim.pose()
        field, goal = self.planner.field, self.planner.goal

        def at(xy: ArrayLike | None) -> float | None:
            if field is None or xy is None:
                return None
            return _num(field.at(np.asarray(xy, dtype=np.float64)[None, :2])[0])

        return {
            "t": round(self.sim_time, 3),
            "pose": [_num(T[0, 3]), _num(T[1, 3]), _num(yaw_of(T))],
            "odometry": [_num(v) for v in odometry],
            "command": [_num(v) for v in self.command],
            "heading": None if heading is None else _num(heading),
            "goal": None if goal is None else [_num(v) for v in goal],
            "recovery": self.planner.recovery.active,
            "sdf": at(odometry),
            "sdf_goal": at(goal),
            "collision": events.collision,
            "stall": events.stall,
            "bodies": list(self.collisions[-1].bodies) if events.collision else [],
        }

    def _record_collision(self, xy: FloatArray) -> None:
        """Record the collision that began with the robot at true ``xy``."""
        bodies = self.sim.contact_bodies()
        points = self.sim.contact_points()
        cfg, m = self.planner.cfg, self.local_map
        values = planning_layer(m, cfg)
        mark = layer_mark(m, self.layer, points, cfg.threshold, m.resolution, values)
        where = (float(xy[0]), float(xy[1]))
        self.collisions.append(CollisionRecord(self.sim_time, where, bodies, mark))

    def _on_frame(self, t: float, T_world_base: FloatArray) -> None:
        """Predict and store the frame, learn, and fuse its depth and traversability."""
        frame = self.sim.render()
        pred, trav = self._predict(t, frame, T_world_base)
        novel = self.planner.cfg.novel_obstacles  # the gate is the confidence layer's only reader
        confidence = pred.confidence if pred is not None and novel else None
        T_world_cam = T_world_base @ frame.camera.T_base_cam
        ground = float(T_world_base[2, 3]) - self.cfg.robot.base_to_ground
        depth = without_overhangs(
            frame.depth, frame.camera, T_world_cam, ground, self.cfg.nav.max_point_height
        )
        for m in (self.local_map, self.overview):
            if m is not None:
                m.fuse_depth(
                    depth, frame.camera.K, T_world_cam, traversability=trav, confidence=confidence
                )
        add_geometric_layers(self.local_map)
        if pred is None:
            self.frames.offer(
                NavFrame(
                    t,
                    frame.rgb,
                    None,
                    None,
                    np.where(np.isfinite(depth), depth, np.nan).astype(np.float32),
                )
            )
        else:
            self.frames.offer(NavFrame(t, frame.rgb, pred.traversability, pred.threshold, None))

    def _predict(
        self, t: float, frame: Frame, T_world_base: FloatArray
    ) -> tuple[Prediction | None, FloatArray | None]:
        """The pipeline's prediction of ``frame`` (stored, then learned from) and its calibrated
        traversability; ``(None, None)`` without a pipeline."""
        if self.pipe is None:
            return None, None
        res = self.pipe.add_image(t, frame.rgb, frame.camera, T_world_base, depth=frame.depth)
        self.pipe.train(self.cfg.nav.steps_per_frame)
        pred = res.prediction
        threshold = float(np.clip(pred.threshold, 1e-6, 1 - 1e-6))
        return pred, calibrated(pred.traversability, threshold, self.cfg.planner.threshold)

    def place(self, T_world_base: FloatArray) -> None:
        """Carry the robot to ``T_world_base`` (an intervention): it stands there, the planner
        and the footprint track start afresh (no footprint spans the jump); the map stays."""
        self.sim.place(T_world_base)
        self.planner.reset()
        self.command = np.zeros(3)
        if self.pipe is not None:
            self.pipe.supervision_graph.reset()
        self.monitor.clear()
        self.trajectory.append(np.full(2, np.nan))
        self.trajectory.append(self.sim.pose()[:2, 3].copy())

    def overview_layers(self) -> dict[str, FloatArray]:
        """The whole-world map's layers with the geometric baselines (empty without it)."""
        if self.overview is None:
            return {}
        add_geometric_layers(self.overview)
        return self.overview.layers

    def overview_sdf(self) -> SignedDistanceField | None:
        """SDF of the whole-world map's planning layer (unknown cells as the planner sees them)."""
        if self.overview is None:
            return None
        self.overview_layers()
        return SignedDistanceField.from_map(self.overview, self.planner.cfg)
