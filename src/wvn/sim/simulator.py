"""A ground robot in a simulated world: velocity tracking, odometry, and camera frames.

The robot is a box of the configured footprint on three planar joints (x, y slides and a yaw
hinge) and a z slide that keeps it on the terrain. A controller pushes it toward the commanded
twist with a saturated force, so its velocity-tracking error comes from physics: the box stops
against a trunk or a rock (their contacts push back harder than the controller can), mud and
water add heavy linear damping, tall grass a little, and slopes pull it downhill. Nothing is a
label lookup.

Frames are rendered offscreen (``MUJOCO_GL``, see :mod:`wvn.sim`) from the robot's camera or from
any pose: RGB, metric depth, per-pixel terrain classes and the ground-truth traversability image.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from types import TracebackType

import mujoco
import numpy as np
from numpy.typing import NDArray

from wvn.config import WVNConfig
from wvn.errors import WVNError
from wvn.geometry import CameraInfo, check_pose, check_vector, yaw_of
from wvn.sim.camera import OPTICAL_TO_MUJOCO, backproject, sim_camera
from wvn.sim.terrain import TerrainClass, classes_to_gt
from wvn.sim.worlds import CAMERA_NAME, GROUND_GEOM, World, vertical_fov_deg

__all__ = ["Frame", "RenderError", "Simulator", "gl_backend", "robot_mjcf"]

FloatArray = NDArray[np.float64]
_GRAVITY = 9.81
_GROUND = 254  # class-image value of ground pixels before the class map is looked up


class RenderError(WVNError):
    """Offscreen rendering could not start (no usable OpenGL backend)."""


def gl_backend() -> str:
    """Module of the OpenGL context class MuJoCo uses (``mujoco.egl``, ``mujoco.osmesa``, ...)."""
    try:
        from mujoco.rendering.classic import gl_context

        return str(gl_context.GLContext.__module__)
    except (ImportError, AttributeError):
        return "unknown"


@dataclass(frozen=True)
class Frame:
    """One rendered camera frame.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 image.
        depth: ``(H, W)`` float32 z-depth along the optical axis, m; ``inf`` where sky.
        classes: ``(H, W)`` uint8 :class:`TerrainClass` of each pixel.
        gt: ``(H, W)`` uint8 ground truth: 1 traversable, 0 untraversable, 255 unknown (sky).
        camera: intrinsics and mounting (``T_base_cam``) of the image.
        T_world_base: ``(4, 4)`` true pose of the base the frame was rendered from.
        t: simulation time, s.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    classes: NDArray[np.uint8]
    gt: NDArray[np.uint8]
    camera: CameraInfo
    T_world_base: FloatArray
    t: float


def robot_mjcf(cfg: WVNConfig) -> tuple[str, str]:
    """``(body XML, actuator XML)`` of the robot: a footprint-sized box on planar joints.

    The base origin sits ``robot.base_to_ground`` above the ground; the box spans 0.1-0.5 m above
    the ground. It collides with obstacles (``contype = conaffinity = 2``) and is in geom group 3,
    which the camera does not draw.
    """
    r, s = cfg.robot, cfg.sim
    body = f"""<body name="robot">
<joint name="robot_x" type="slide" axis="1 0 0"/>
<joint name="robot_y" type="slide" axis="0 1 0"/>
<joint name="robot_z" type="slide" axis="0 0 1" armature="1e6"/>
<joint name="robot_yaw" type="hinge" axis="0 0 1"/>
<geom name="robot_body" type="box" size="{r.length / 2} {r.width / 2} 0.2"
 pos="0 0 {0.3 - r.base_to_ground}" mass="{s.robot_mass}" group="3" contype="2" conaffinity="2"
 friction="0.6 0.005 0.0001" rgba="0.9 0.5 0.1 1"/>
</body>"""
    return body, ""


def _contact_points(cfg: WVNConfig) -> tuple[FloatArray, FloatArray]:
    """Where the ground acts on the robot, in the base frame: its centre (``sim.ground_contact``
    ``centre``), or a 3 x 3 grid spanning its footprint (``footprint``: the legs or wheels are
    spread over it, so a robot with its front in mud is held by the mud in proportion)."""
    if cfg.sim.ground_contact == "centre":
        return np.zeros(1), np.zeros(1)
    hl, hw = 0.5 * cfg.robot.length, 0.5 * cfg.robot.width
    gx, gy = np.meshgrid(np.linspace(-hl, hl, 3), np.linspace(-hw, hw, 3))
    return gx.ravel(), gy.ravel()


class Simulator:
    """Owns a world's ``mujoco.MjModel``, ``MjData`` and offscreen renderer.

    Args:
        world: the world to simulate (see :func:`wvn.sim.build_world`).
        cfg: configuration; ``cfg.sim`` (controller, noise, camera) and ``cfg.robot`` (footprint).

    Example:
        >>> sim = Simulator(build_world("flat"), WVNConfig())   # doctest: +SKIP
        >>> sim.step(np.array([0.5, 0.0, 0.0]), 1.0)            # doctest: +SKIP
        >>> frame = sim.render()                                # doctest: +SKIP
    """

    def __init__(self, world: World, cfg: WVNConfig | None = None) -> None:
        self.world = world
        self.cfg = cfg or WVNConfig()
        body, actuators = robot_mjcf(self.cfg)
        self.model = mujoco.MjModel.from_xml_string(
            world.compose(body, actuators), dict(world.assets)
        )
        self.data = mujoco.MjData(self.model)
        self.camera: CameraInfo = sim_camera(self.cfg.sim)
        jid = {
            n: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, f"robot_{n}")
            for n in ["x", "y", "z", "yaw"]
        }
        self._q = {n: int(self.model.jnt_qposadr[j]) for n, j in jid.items()}
        self._v = {n: int(self.model.jnt_dofadr[j]) for n, j in jid.items()}
        self._cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        self._body_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "robot_body")
        # this configuration's camera and timestep win over those the world was built with
        s = self.cfg.sim
        self.model.cam_fovy[self._cam_id] = vertical_fov_deg(
            s.hfov_deg, s.image_height, s.image_width
        )
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, s.image_width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, s.image_height)
        self.model.opt.timestep = s.timestep
        self._geom_class = np.full(self.model.ngeom, TerrainClass.SKY, dtype=np.uint8)
        for name, cls in world.geom_classes.items():
            self._geom_class[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)] = cls
        self._geom_class[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, GROUND_GEOM)] = (
            _GROUND
        )
        self._damping_of_class = np.zeros(len(TerrainClass) + 1)  # the last: anything else
        self._damping_of_class[int(TerrainClass.MUD)] = s.mud_damping
        self._damping_of_class[int(TerrainClass.WATER)] = s.water_damping
        self._damping_of_class[int(TerrainClass.TALL_GRASS)] = s.tall_grass_damping
        self._contacts = _contact_points(self.cfg)
        self._renderer: mujoco.Renderer | None = None
        self._rng = np.random.default_rng(s.seed)
        self._drift = np.zeros(2)
        self.reset()

    # ------------------------------------------------------------------ physics
    def reset(self, T_world_base: FloatArray | None = None) -> None:
        """Place the robot at rest at ``T_world_base`` (its x, y, yaw; ``None``: the route's start)
        on the terrain, rewind time to 0 and restart the odometry noise."""
        T = self.world.start if T_world_base is None else check_pose(T_world_base, "T_world_base")
        mujoco.mj_resetData(self.model, self.data)
        q = self.data.qpos
        q[self._q["x"]], q[self._q["y"]], q[self._q["yaw"]] = T[0, 3], T[1, 3], yaw_of(T)
        q[self._q["z"]] = self._base_height(T[0, 3], T[1, 3])
        self._rng = np.random.default_rng(self.cfg.sim.seed)
        self._drift = np.zeros(2)
        mujoco.mj_forward(self.model, self.data)

    def place(self, T_world_base: FloatArray) -> None:
        """Put the robot at rest at ``T_world_base`` (its x, y, yaw) on the terrain without
        rewinding time or the odometry noise (an operator carrying it back, an intervention)."""
        T = check_pose(T_world_base, "T_world_base")
        q, v = self.data.qpos, self.data.qvel
        q[self._q["x"]], q[self._q["y"]], q[self._q["yaw"]] = T[0, 3], T[1, 3], yaw_of(T)
        q[self._q["z"]] = self._base_height(T[0, 3], T[1, 3])
        v[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def in_contact(self) -> bool:
        """Whether the robot's body touches an obstacle (a trunk, bush or rock) now."""
        return bool(self._body_contacts().any())

    def _body_contacts(self) -> NDArray[np.bool_]:
        """Which of the current contacts (``data.contact[:ncon]``) involve the robot's body."""
        ncon = int(self.data.ncon)
        return (np.asarray(self.data.contact.geom[:ncon]) == self._body_geom).any(axis=1)

    def contact_bodies(self) -> list[str]:
        """Kinds of the obstacles the robot's body touches now, sorted, each once: the geom's
        name without its numbers (``fir_trunk``, ``tree_trunk``, ``bush``, ``rock``); empty when
        it touches none."""
        mine = self._body_contacts()
        pairs = np.asarray(self.data.contact.geom[: len(mine)])[mine].reshape(-1, 2)
        others = np.where(pairs[:, 0] == self._body_geom, pairs[:, 1], pairs[:, 0])
        kinds = set()
        for g in others:
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or "unnamed"
            kinds.add(re.sub(r"_+", "_", re.sub(r"\d+", "", name)).strip("_") or "unnamed")
        return sorted(kinds)

    def contact_points(self) -> NDArray[np.float64]:
        """World ``(x, y)`` of the points where the robot's body touches obstacles now,
        ``(N, 2)`` (empty when it touches none)."""
        mine = self._body_contacts()
        pos = np.asarray(self.data.contact.pos[: len(mine)]).reshape(-1, 3)
        return np.array(pos[mine, :2], dtype=np.float64)

    def _base_height(self, x: float, y: float) -> float:
        ground = float(self.world.height_at(x, y))
        level = self.world.layout.water_level
        if level is not None and int(self.world.class_at(x, y)) == TerrainClass.WATER:
            ground = max(ground, level)  # wades at the surface
        return ground + self.cfg.robot.base_to_ground

    def step(self, command: FloatArray, dt: float) -> None:
        """Advance the physics by ``dt`` seconds while tracking ``command`` = ``(vx, vy, wz)``
        (base frame, m/s and rad/s); ``dt`` is rounded to whole physics steps (at least one)."""
        cmd = check_vector(command, 3, "command")
        n = max(1, round(dt / self.model.opt.timestep))
        for _ in range(n):
            self._substep(cmd)

    def _ground_damping(self, x: float, y: float, c: float, sn: float) -> float:
        """Linear damping, N per m/s, of the ground under the robot at ``(x, y)`` heading
        ``(cos, sin)``: the mean over its contact points (``sim.ground_contact``)."""
        px, py = self._contacts
        cls = self.world.class_at(x + c * px - sn * py, y + sn * px + c * py)
        cls = np.minimum(np.asarray(cls, np.intp), len(self._damping_of_class) - 1)
        return float(self._damping_of_class[cls].mean())

    def _substep(self, cmd: FloatArray) -> None:
        s, m, d = self.cfg.sim, self.model, self.data
        qx, qy, qyaw, qz = (self._q[k] for k in ("x", "y", "yaw", "z"))
        vx, vy, vyaw, vz = (self._v[k] for k in ("x", "y", "yaw", "z"))
        x, y, yaw = d.qpos[qx], d.qpos[qy], d.qpos[qyaw]
        c, sn = math.cos(yaw), math.sin(yaw)
        target = np.array([c * cmd[0] - sn * cmd[1], sn * cmd[0] + c * cmd[1]])
        force = s.kv_linear * (target - d.qvel[[vx, vy]])
        norm = float(np.hypot(*force))
        if norm > s.max_force:
            force *= s.max_force / norm
        torque = float(np.clip(s.kv_angular * (cmd[2] - d.qvel[vyaw]), -s.max_torque, s.max_torque))
        damping = self._ground_damping(x, y, c, sn)
        m.dof_damping[vx] = m.dof_damping[vy] = (
            damping  # implicit in the integrator: stable when large
        )
        m.dof_damping[vyaw] = 0.05 * damping
        e = 0.2
        hx = self.world.height_at(np.array([x + e, x - e, x, x]), np.array([y, y, y + e, y - e]))
        slope = np.array([hx[0] - hx[1], hx[2] - hx[3]]) / (2 * e)
        d.qfrc_applied[[vx, vy]] = force - s.robot_mass * _GRAVITY * np.clip(slope, -0.5, 0.5)
        d.qfrc_applied[vyaw] = torque
        x0, y0 = x, y
        mujoco.mj_step(m, d)
        d.qpos[qz] = self._base_height(d.qpos[qx], d.qpos[qy])
        d.qvel[vz] = 0.0
        if s.position_drift > 0:
            travelled = math.hypot(d.qpos[qx] - x0, d.qpos[qy] - y0)
            self._drift += self._rng.normal(0.0, s.position_drift * math.sqrt(travelled), 2)

    @property
    def time(self) -> float:
        """Simulation time, s."""
        return float(self.data.time)

    def pose(self) -> FloatArray:
        """True ``T_world_base`` ``(4, 4)`` of the robot."""
        q = self.data.qpos
        yaw = q[self._q["yaw"]]
        T = np.eye(4)
        T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
        T[:3, 3] = q[self._q["x"]], q[self._q["y"]], q[self._q["z"]]
        return T

    def twist(self) -> FloatArray:
        """True twist ``(6,)`` of the base in the base frame: ``(vx, vy, vz, wx, wy, wz)``."""
        v = self.data.qvel
        yaw = self.data.qpos[self._q["yaw"]]
        c, s = math.cos(yaw), math.sin(yaw)
        wx, wy = v[self._v["x"]], v[self._v["y"]]
        return np.array([c * wx + s * wy, -s * wx + c * wy, 0.0, 0.0, 0.0, v[self._v["yaw"]]])

    def odometry(self) -> tuple[FloatArray, FloatArray]:
        """Odometry as a state estimator reports it: ``T_world_base`` ``(4, 4)`` (with drift), the
        measured twist ``(6,)`` in the base frame (with white noise of ``sim.twist_noise``)."""
        T = self.pose()
        T[:2, 3] += self._drift
        twist = self.twist()
        if self.cfg.sim.twist_noise > 0:
            twist[[0, 1, 5]] += self._rng.normal(0.0, self.cfg.sim.twist_noise, 3)
        return T, twist

    # ---------------------------------------------------------------- rendering
    def _get_renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self.camera.height, self.camera.width)
            except Exception as exc:  # backend failures surface as many exception types
                raise RenderError(
                    f"offscreen rendering failed with MuJoCo's GL backend {gl_backend()!r}: {exc}. "
                    "MuJoCo picks its backend from MUJOCO_GL when it is first imported: import "
                    "wvn.sim before mujoco, or export MUJOCO_GL=egl (or osmesa); the Debian Mesa "
                    "packages of tools/setup.sh provide both"
                ) from exc
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return self._renderer

    def render(self) -> Frame:
        """The robot camera's frame at the current state."""
        return self._render(self.pose())

    def render_from(self, T_world_base: FloatArray) -> Frame:
        """The frame the robot camera would see with the base at ``T_world_base`` ``(4, 4)``; the
        simulation state is left untouched (held-out viewpoints)."""
        return self._render(check_pose(T_world_base, "T_world_base"))

    def _render(self, T_world_base: FloatArray) -> Frame:
        r = self._get_renderer()
        T_world_cam = T_world_base @ self.camera.T_base_cam
        self.data.cam_xpos[self._cam_id] = T_world_cam[:3, 3]
        self.data.cam_xmat[self._cam_id] = (T_world_cam[:3, :3] @ OPTICAL_TO_MUJOCO).ravel()
        r.update_scene(self.data, camera=self._cam_id)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        depth = r.render().copy()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        is_geom = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        classes = np.full(seg.shape[:2], TerrainClass.SKY, dtype=np.uint8)
        classes[is_geom] = self._geom_class[seg[..., 0][is_geom]]
        depth[~is_geom] = np.inf
        rows, cols = np.nonzero(classes == _GROUND)
        if len(rows):
            pts = backproject(self.camera.K, rows, cols, depth[rows, cols].astype(np.float64))
            world = pts @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
            classes[rows, cols] = self.world.class_at(world[:, 0], world[:, 1])
        return Frame(
            rgb=rgb,
            depth=depth,
            classes=classes,
            gt=classes_to_gt(classes),
            camera=self.camera,
            T_world_base=T_world_base.copy(),
            t=self.time,
        )

    def close(self) -> None:
        """Free the renderer's OpenGL context (the simulator can still step)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
