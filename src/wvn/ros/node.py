"""The ``wvn-ros2`` node: :class:`wvn.WVNPipeline` on a ROS 2 robot (docs/ROS2.md).

Thread model: the executor's callbacks only queue messages (decoding odometry, commands and
camera infos, which are small); one worker thread decodes the images and feeds
the pipeline (odometry samples in order, then the newest image of the next camera in turn:
older images still waiting are dropped and counted), and the pipeline's learner trains in its
own thread, so inference never waits for a learning step. Static transforms (the cameras'
extrinsics) arrive in the executor's thread and replace a camera's extrinsic between two images.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped, TwistStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from numpy.typing import NDArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo as CameraInfoMsg
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float32, Header
from std_srvs.srv import SetBool, Trigger
from visualization_msgs.msg import MarkerArray

from wvn.config import TopicsConfig, WVNConfig, config_to_dict
from wvn.errors import CheckpointError, ConfigError, InputError, WVNError
from wvn.geometry import CameraInfo
from wvn.io.messages import camera_info_from_msg, image_from_msg, odometry_from_msg, twist_from_msg
from wvn.mapping.ground import fuse_on_ground_plane
from wvn.mapping.local_map import LocalMap
from wvn.pipeline import Prediction, WVNPipeline
from wvn.ros.convert import (
    diagnostic_array,
    float_image,
    footprint_markers,
    mono8_image,
    occupancy_grid,
    overlay_rgb,
    path_msg,
    rgb8_image,
    stamp_seconds,
)
from wvn.ros.extrinsics import TransformTree, transform_from_msg
from wvn.ros.params import declare_config
from wvn.supervision.footprint import footprint_track
from wvn.view import MapView, graph_view, open_outputs

__all__ = [
    "CameraTopics",
    "NodeStats",
    "WVNNode",
    "camera_extrinsics",
    "camera_frames",
    "camera_topics",
    "mission_pipeline",
]

THROTTLE_S = 5.0
"""Seconds between two warnings about dropped messages of one kind."""

LATENCY_WINDOW = 200
"""Processed images whose latencies the diagnostics summarise."""

IMAGE_QOS = QoSProfile(
    depth=1,
    reliability=qos_profile_sensor_data.reliability,
    history=qos_profile_sensor_data.history,
    durability=qos_profile_sensor_data.durability,
)
"""Sensor data (best effort, volatile), keeping only the newest image."""

SAMPLE_QOS = QoSProfile(
    depth=50,
    reliability=qos_profile_sensor_data.reliability,
    history=qos_profile_sensor_data.history,
    durability=qos_profile_sensor_data.durability,
)
"""Sensor data for odometry and commands: every sample counts, so 50 are kept (2.5 s at 20 Hz)
while the executor is busy."""

STATIC_TRANSFORM_QOS = QoSProfile(
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Static transforms as tf2 latches ``/tf_static``: reliable and transient local, so a node
started after the publisher still gets every transform (one per message: up to 100 kept)."""

_MSGTYPES = {Image: "sensor_msgs/msg/Image", CompressedImage: "sensor_msgs/msg/CompressedImage"}


@dataclass
class NodeStats:
    """Counters of what the node did with its inputs."""

    images_received: int = 0
    images_processed: int = 0
    images_dropped_stale: int = 0
    """Images replaced by a newer one of the same camera before inference took them."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Messages dropped as malformed or unusable, by reason (``image``, ``odometry``, ...)."""
    odometry_processed: int = 0
    latencies: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    """Seconds from receiving an image to publishing its prediction, the newest last."""


@dataclass(frozen=True)
class CameraTopics:
    """Topics of one camera."""

    image: str
    compressed_image: str
    camera_info: str
    traversability: str
    confidence: str
    mask: str
    overlay: str


def camera_topics(topics: TopicsConfig) -> list[CameraTopics]:
    """One entry per camera: ``topics.cameras`` namespaces, or the single camera's topics."""
    if not topics.cameras:
        return [
            CameraTopics(topics.image, topics.compressed_image, topics.camera_info,
                         topics.traversability, topics.confidence, topics.mask, topics.overlay)
        ]  # fmt: skip
    return [
        CameraTopics(f"{ns}/image", f"{ns}/image/compressed", f"{ns}/camera_info",
                     f"{ns}/traversability", f"{ns}/confidence", f"{ns}/traversable",
                     f"{ns}/overlay")
        for ns in (c.rstrip("/") for c in topics.cameras)
    ]  # fmt: skip


def camera_frames(topics: TopicsConfig) -> list[str]:
    """The optical frame id of each camera of :func:`camera_topics` (``topics.camera_frames``).

    Raises:
        ConfigError: ``topics.camera_frames`` does not name one frame per camera, or repeats one.
    """
    if not topics.cameras:
        frames = list(topics.camera_frames) or [topics.camera_frame]
        n = 1
    else:
        n = len(topics.cameras)
        frames = list(topics.camera_frames) or [
            f"{ns.strip('/')}/{topics.camera_frame}" for ns in topics.cameras
        ]
    if len(frames) != n or len(set(frames)) != n or not all(frames):
        raise ConfigError(
            f"topics.camera_frames must name one distinct frame per camera ({n}), got "
            f"{list(topics.camera_frames)}"
        )
    return frames


def camera_extrinsics(cfg: WVNConfig) -> list[NDArray[np.float64]]:
    """``(4, 4)`` base-to-optical-frame pose of each camera of :func:`camera_topics`."""
    n = max(1, len(cfg.topics.cameras))
    flat = cfg.camera.T_base_cams or cfg.camera.T_base_cam * n
    return [np.asarray(flat[16 * i : 16 * i + 16], np.float64).reshape(4, 4) for i in range(n)]


@dataclass
class _Frame:
    msg: Image | CompressedImage
    received: float
    """``time.monotonic()`` at arrival."""


@dataclass
class _Camera:
    index: int
    topics: CameraTopics
    frame: str
    """Optical frame id, as the static transforms name it."""
    T_base_cam: NDArray[np.float64]
    publishers: dict[str, Publisher]
    extrinsic_source: Literal["config", "static_transforms"] = "config"
    info: CameraInfo | None = None
    pending: _Frame | None = None
    processed: int = 0


@dataclass
class _OdometrySample:
    t: float
    T_world_base: NDArray[np.float64]
    v_measured: NDArray[np.float64]
    v_command: NDArray[np.float64]


class WVNNode(Node):
    """Online traversability learning and inference on ROS topics.

    Parameters: ``config`` (YAML path, empty: defaults), ``checkpoint_path`` (save/load services),
    ``learn`` (start the learning thread, default true), and every configuration key
    (:mod:`wvn.ros.params`).
    """

    def __init__(
        self,
        node_name: str = "wvn",
        *,
        context: Context | None = None,
        parameter_overrides: list[Parameter] | None = None,
    ) -> None:
        super().__init__(node_name, context=context, parameter_overrides=parameter_overrides)
        config_path = str(self.declare_parameter("config", "").value)
        self.declare_parameter("checkpoint_path", "")
        learn = bool(self.declare_parameter("learn", True).value)
        try:
            self.cfg: WVNConfig = declare_config(self, config_path)
            frames = camera_frames(self.cfg.topics)
            self.outputs = open_outputs(self.cfg, "wvn_ros2")  # the rerun view, if asked for
            self.pipeline, self.resumed = mission_pipeline(self.cfg)
        except WVNError:
            super().destroy_node()  # no half-built node left in the graph
            raise
        self.stats = NodeStats()
        self.local_map = LocalMap(self.cfg.map) if self.cfg.topics.local_map else None
        self._command: NDArray[np.float64] | None = None
        self._pose: NDArray[np.float64] | None = None
        self._cv = threading.Condition()
        self._drop_lock = threading.Lock()
        self._warned: dict[str, float] = {}
        """Kind of dropped message -> ``time.monotonic()`` of its last warning."""
        self._odometry: list[_OdometrySample] = []
        self._stop = False
        self._busy = False
        self._last_camera = -1
        self._pipe_lock = threading.Lock()
        self._last_status = (time.monotonic(), 0, 0, 0, 0)
        self._camera_lock = threading.Lock()  # a camera's extrinsic and camera info change as one
        self._transforms = TransformTree(self.cfg.topics.base_frame)
        per_camera = zip(
            camera_topics(self.cfg.topics), frames, camera_extrinsics(self.cfg), strict=True
        )
        self.cameras = [self._make_camera(i, *c) for i, c in enumerate(per_camera)]
        self._make_interfaces()
        if learn:
            self.pipeline.start_learning()
        self._worker = threading.Thread(target=self._run, name="wvn-ros-worker", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ wiring
    def _make_camera(
        self, index: int, topics: CameraTopics, frame: str, T: NDArray[np.float64]
    ) -> _Camera:
        pubs = {
            key: self.create_publisher(Image, getattr(topics, key), 1)
            for key in ("traversability", "confidence", "mask", "overlay")
        }
        cam = _Camera(index, topics, frame, T, pubs)
        self.create_subscription(Image, topics.image, lambda m: self._on_image(cam, m), IMAGE_QOS)
        if topics.compressed_image:
            self.create_subscription(
                CompressedImage, topics.compressed_image, lambda m: self._on_image(cam, m),
                IMAGE_QOS,
            )  # fmt: skip
        self.create_subscription(
            CameraInfoMsg, topics.camera_info, lambda m: self._on_camera_info(cam, m),
            qos_profile_sensor_data,
        )  # fmt: skip
        return cam

    def _make_interfaces(self) -> None:
        topics = self.cfg.topics
        self.create_subscription(Odometry, topics.odometry, self._on_odometry, SAMPLE_QOS)
        self.create_subscription(TwistStamped, topics.command, self._on_command, SAMPLE_QOS)
        if topics.static_transforms:
            self.create_subscription(
                TransformStamped, topics.static_transforms, self._on_static_transform,
                STATIC_TRANSFORM_QOS,
            )  # fmt: skip
        self.pub_score = self.create_publisher(Float32, topics.score, 10)
        self.pub_supervision = self.create_publisher(PathMsg, topics.supervision_path, 1)
        self.pub_mission = self.create_publisher(PathMsg, topics.mission_path, 1)
        self.pub_footprints = self.create_publisher(MarkerArray, topics.footprints, 1)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, topics.diagnostics, 10)
        self.pub_map = (
            self.create_publisher(OccupancyGrid, topics.local_map, 1) if topics.local_map else None
        )
        self.create_service(Trigger, "~/save_checkpoint", self._srv_save)
        self.create_service(Trigger, "~/load_checkpoint", self._srv_load)
        self.create_service(SetBool, "~/set_learning", self._srv_set_learning)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_service(Trigger, "~/snapshot", self._srv_snapshot)
        self.create_timer(topics.publish_period, self._publish_status)

    def _drop(self, kind: str, reason: str) -> None:
        """Count a dropped message of ``kind`` and warn, at most once per :data:`THROTTLE_S` per
        kind (rclpy's own throttle is per call site, so it would hide the other kinds)."""
        now = time.monotonic()
        with self._drop_lock:
            n = self.stats.dropped[kind] = self.stats.dropped.get(kind, 0) + 1
            warn = now - self._warned.get(kind, -np.inf) >= THROTTLE_S
            if warn:
                self._warned[kind] = now
        if warn:
            self.get_logger().warning(f"dropped {kind} message ({n} so far): {reason}")

    # ------------------------------------------------------------------ callbacks
    def _on_camera_info(self, cam: _Camera, msg: CameraInfoMsg) -> None:
        try:
            K, h, w = camera_info_from_msg(msg)
            with self._camera_lock:
                cam.info = CameraInfo(K=K, height=h, width=w, T_base_cam=cam.T_base_cam)
        except InputError as exc:
            self._drop("camera_info", str(exc))

    def _on_static_transform(self, msg: TransformStamped) -> None:
        """Add a static transform; a camera whose chain from the base frame it completes or
        changes takes the chain as its extrinsic for the images that follow (the mission nodes
        already taken keep theirs, nothing learned is reset)."""
        try:
            self._transforms.add(transform_from_msg(msg))
            chains = [self._transforms.lookup(cam.frame) for cam in self.cameras]
        except InputError as exc:
            self._drop("transform", str(exc))
            return
        for cam, T in zip(self.cameras, chains, strict=True):
            first = cam.extrinsic_source == "config"
            if T is None or (not first and np.allclose(T, cam.T_base_cam)):
                continue
            with self._camera_lock:
                cam.T_base_cam, cam.extrinsic_source = T, "static_transforms"
                if cam.info is not None:
                    i = cam.info
                    cam.info = CameraInfo(K=i.K, height=i.height, width=i.width, T_base_cam=T)
            self.get_logger().info(
                f"camera {cam.index} ({cam.frame}): extrinsic T_{self.cfg.topics.base_frame}_cam "
                f"from {self.cfg.topics.static_transforms} "
                f"{'replaces the configured one' if first else 'changed'}: "
                f"{np.round(T, 4).tolist()}"
            )

    def _on_command(self, msg: TwistStamped) -> None:
        try:
            self._command = twist_from_msg(msg)
        except InputError as exc:
            self._drop("command", str(exc))

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            T, twist = odometry_from_msg(msg)
        except InputError as exc:
            self._drop("odometry", str(exc))
            return
        if self._command is None:
            self._drop("odometry", f"no command on {self.cfg.topics.command} yet")
            return
        sample = _OdometrySample(stamp_seconds(msg.header), T, twist, self._command)
        with self._cv:
            self._odometry.append(sample)
            self._cv.notify()

    def _on_image(self, cam: _Camera, msg: Image | CompressedImage) -> None:
        with self._cv:
            self.stats.images_received += 1
            if cam.pending is not None:
                self.stats.images_dropped_stale += 1
            cam.pending = _Frame(msg, time.monotonic())
            self._cv.notify()

    # ------------------------------------------------------------------ worker
    def _has_work(self) -> bool:
        return self._stop or bool(self._odometry) or any(c.pending for c in self.cameras)

    def _take_frame(self) -> tuple[_Camera, _Frame] | None:
        """The waiting image of the next camera after the last served (round robin)."""
        n = len(self.cameras)
        for k in range(1, n + 1):
            cam = self.cameras[(self._last_camera + k) % n]
            if cam.pending is not None:
                frame, cam.pending = cam.pending, None
                self._last_camera = cam.index
                return cam, frame
        return None

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(self._has_work)
                if self._stop:
                    return
                samples, self._odometry = self._odometry, []
                taken = self._take_frame()
                self._busy = True
            try:
                with self._pipe_lock:
                    for sample in samples:
                        self._feed(sample)
                    if taken is not None:
                        self._infer(*taken)
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def _feed(self, s: _OdometrySample) -> None:
        try:
            score = self.pipeline.add_proprioception(s.t, s.T_world_base, s.v_measured, s.v_command)
        except InputError as exc:
            self._drop("odometry", str(exc))
            return
        self._pose = s.T_world_base
        self.stats.odometry_processed += 1
        self.pub_score.publish(Float32(data=float(score)))
        if self.outputs:
            self.outputs.score(s.t, float(score))

    def _decode(self, cam: _Camera, msg: Image | CompressedImage) -> NDArray[np.uint8]:
        """The RGB image of ``msg``, checked against the stamp and the camera info."""
        if self._pose is None:
            raise InputError(f"no odometry on {self.cfg.topics.odometry} yet")
        stamp = msg.header.stamp
        if stamp.sec < 0 or stamp.nanosec >= 1_000_000_000:
            raise InputError(f"image stamp {stamp.sec} s {stamp.nanosec} ns is not a valid time")
        rgb = image_from_msg(msg, _MSGTYPES[type(msg)], self.cfg.limits.max_image_pixels)
        if cam.info is None:
            raise InputError(f"no camera info on {cam.topics.camera_info} yet")
        return rgb

    def _infer(self, cam: _Camera, frame: _Frame) -> None:
        msg = frame.msg
        try:
            rgb = self._decode(cam, msg)
            info = cam.info  # one camera info (and extrinsic) for this image
            assert info is not None  # _decode checked it, and it is never unset
            pose = self._pose
            result = self.pipeline.add_image(stamp_seconds(msg.header), rgb, info, pose)
        except InputError as exc:
            self._drop("image", str(exc))
            return
        pred = result.prediction
        self._publish_prediction(cam, msg.header, rgb, pred)
        if self.outputs and pose is not None:
            self.outputs.image(stamp_seconds(msg.header), cam.index, rgb, pred, info, pose)
        self.stats.latencies.append(time.monotonic() - frame.received)
        self.stats.images_processed += 1
        cam.processed += 1
        if self.local_map is not None and pose is not None:
            self._update_map(info, msg.header, pred, pose)

    def _publish_prediction(
        self, cam: _Camera, header: Header, rgb: NDArray[np.uint8], pred: Prediction
    ) -> None:
        pubs = cam.publishers
        pubs["traversability"].publish(float_image(header, pred.traversability))
        pubs["confidence"].publish(float_image(header, pred.confidence))
        pubs["mask"].publish(mono8_image(header, pred.traversable))
        if pubs["overlay"].get_subscription_count() > 0:
            overlay = overlay_rgb(rgb, pred.traversability, pred.traversable)
            pubs["overlay"].publish(rgb8_image(header, overlay))

    def _update_map(
        self, info: CameraInfo, header: Header, pred: Prediction, pose: NDArray[np.float64]
    ) -> None:
        assert self.local_map is not None and self.pub_map is not None
        if not self.local_map.due(stamp_seconds(header)):
            return
        fuse_on_ground_plane(
            self.local_map, pred.traversability, info.K, pose @ info.T_base_cam, pose,
            self.cfg.robot.base_to_ground,
        )  # fmt: skip
        m = self.local_map
        grid_header = Header(stamp=header.stamp, frame_id=self.cfg.topics.world_frame)
        origin = m.origin_index.astype(np.float64) * m.resolution
        self.pub_map.publish(
            occupancy_grid(grid_header, m.layers["traversability"], origin, m.resolution)
        )
        if self.outputs:
            z = float(pose[2, 3]) - self.cfg.robot.base_to_ground
            view = MapView(m.layers["traversability"].copy(), origin, m.resolution, z)
            self.outputs.local_map(stamp_seconds(header), view)

    # ------------------------------------------------------------------ status
    def _publish_status(self) -> None:
        header = Header(frame_id=self.cfg.topics.world_frame)
        header.stamp = self.get_clock().now().to_msg()
        self._publish_graphs(header)
        self._view_graphs()
        self.pub_diagnostics.publish(self._diagnostics(header))

    def _view_graphs(self) -> None:
        """The graphs to the rerun view, at the mission time (the stamp of the newest image)."""
        t = self.pipeline.mission_time
        if self.outputs and t is not None:
            self.outputs.graphs(t, graph_view(self.pipeline, self.cfg))

    def _publish_graphs(self, header: Header) -> None:
        """The graphs and footprints, each only while someone subscribes (the mission graph can
        hold thousands of nodes)."""
        nodes = self.pipeline.supervision_graph.nodes()  # one snapshot for path and footprints
        poses = np.array([n.T_world_base for n in nodes]).reshape(-1, 4, 4)
        if self.pub_supervision.get_subscription_count() > 0:
            stamps = np.array([n.t for n in nodes])
            self.pub_supervision.publish(path_msg(header, poses, stamps))
        if self.pub_footprints.get_subscription_count() > 0:
            scores = np.array([n.score for n in nodes], dtype=np.float64)
            polygons, poly_scores = footprint_track(poses, scores, self.cfg.robot)
            self.pub_footprints.publish(footprint_markers(header, polygons, poly_scores))
        if self.pub_mission.get_subscription_count() > 0:
            mission = self.pipeline.mission_graph.nodes()
            m_poses = np.array([n.T_world_base for n in mission]).reshape(-1, 4, 4)
            self.pub_mission.publish(path_msg(header, m_poses, np.array([n.t for n in mission])))

    def status(self) -> dict[str, Any]:
        """Counters, rates since the previous call, latencies and learning state."""
        now = time.monotonic()
        t0, received0, processed0, steps0, dropped0 = self._last_status
        dt = max(now - t0, 1e-9)
        s = self.stats
        dropped = sum(s.dropped.values()) + s.images_dropped_stale
        self._last_status = (now, s.images_received, s.images_processed, self.steps, dropped)
        lat = np.array(s.latencies, dtype=np.float64) * 1e3
        values: dict[str, Any] = {
            "image_rate_hz": (s.images_received - received0) / dt,
            "prediction_rate_hz": (s.images_processed - processed0) / dt,
            "learning_steps": self.steps,
            "learning_steps_per_s": (self.steps - steps0) / dt,
            "learning": self._learning_state(),
            "threshold": float(self.pipeline.learner.threshold),
            "images_received": s.images_received,
            "images_processed": s.images_processed,
            "images_dropped_stale": s.images_dropped_stale,
            "odometry_processed": s.odometry_processed,
            "mission_nodes": len(self.pipeline.mission_graph),
            "supervision_nodes": len(self.pipeline.supervision_graph),
            "latency_ms_median": float(np.median(lat)) if lat.size else float("nan"),
            "latency_ms_p95": float(np.percentile(lat, 95)) if lat.size else float("nan"),
            "new_drops": dropped - dropped0,
        }
        values.update({f"dropped.{k}": v for k, v in sorted(s.dropped.items())})
        values.update({f"camera{c.index}.images_processed": c.processed for c in self.cameras})
        values.update({f"camera{c.index}.extrinsic": c.extrinsic_source for c in self.cameras})
        return values

    def _learning_state(self) -> str:
        learner = self.pipeline.learner
        if not learner.running:
            return "stopped"
        return "paused" if learner.paused else "running"

    def _diagnostics(self, header: Header) -> DiagnosticArray:
        values = self.status()
        new = int(values["new_drops"])
        level = 1 if new else 0
        message = f"{new} messages dropped since the last status" if new else "ok"
        return diagnostic_array(header, f"{self.get_name()}: pipeline", level, message, values)

    # ------------------------------------------------------------------ services
    def _checkpoint_path(self) -> Path | None:
        value = str(self.get_parameter("checkpoint_path").value)
        return Path(value) if value else None

    def _srv_save(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        return self._checkpoint_service(res, "save")

    def _srv_load(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        return self._checkpoint_service(res, "load")

    def _checkpoint_service(
        self, res: Trigger.Response, action: Literal["save", "load"]
    ) -> Trigger.Response:
        """Save or load the pipeline at the ``checkpoint_path`` parameter, answering in ``res``."""
        path = self._checkpoint_path()
        if path is None:
            res.success, res.message = False, "parameter checkpoint_path is empty"
            return res
        try:
            with self._pipe_lock:
                getattr(self.pipeline, action)(path)
        except (OSError, CheckpointError) as exc:
            res.success, res.message = False, f"cannot {action} {path}: {exc}"
            return res
        res.success, res.message = True, f"{'saved' if action == 'save' else 'loaded'} {path}"
        return res

    def _srv_set_learning(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        if req.data:
            self.pipeline.resume_learning()
        else:
            self.pipeline.pause_learning()
        res.success = True
        res.message = f"learning {'resumed' if req.data else 'paused'} at step {self.steps}"
        return res

    def _srv_reset(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        with self._pipe_lock:
            self.pipeline.reset()
            self._pose = None
            if self.local_map is not None:
                self.local_map = LocalMap(self.cfg.map)
        res.success, res.message = True, "mission and model reset"
        return res

    def _srv_snapshot(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        if self.pipeline.store is None:
            res.success, res.message = False, "parameter persistence.directory is empty"
            return res
        try:
            with self._pipe_lock:
                info = self.pipeline.snapshot(mission_t=self.pipeline.mission_time)
        except WVNError as exc:
            res.success, res.message = False, f"cannot snapshot the mission: {exc}"
            return res
        res.success = True
        res.message = f"snapshot of {info.nodes} mission nodes in {self.cfg.persistence.directory}"
        return res

    # ------------------------------------------------------------------ life cycle
    def extrinsic(self, camera: int = 0) -> NDArray[np.float64]:
        """``(4, 4)`` pose of camera ``camera``'s optical frame in the base frame, as the next
        image will use it (the configured one until a static transform replaces it)."""
        with self._camera_lock:
            return self.cameras[camera].T_base_cam.copy()

    @property
    def steps(self) -> int:
        """Learning steps taken so far."""
        return int(self.pipeline.learner.steps)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no queued input is left unprocessed; ``True`` if so within ``timeout`` s."""
        with self._cv:
            return self._cv.wait_for(
                lambda: not (self._odometry or self._busy or any(c.pending for c in self.cameras)),
                timeout,
            )

    def destroy_node(self) -> None:
        """Stop the worker and the learner, then destroy the node."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._worker.join(timeout=10.0)
        self.pipeline.stop_learning()
        self._final_snapshot()
        self.pipeline.close()
        self.outputs.close()
        super().destroy_node()

    def _final_snapshot(self) -> None:
        """The mission's last snapshot, at shutdown (a failure is logged: the previous stays)."""
        store = self.pipeline.store
        if store is None:
            return
        try:
            self.pipeline.snapshot(mission_t=self.pipeline.mission_time)
        except WVNError as exc:
            self.get_logger().error(f"cannot write the last snapshot of the mission: {exc}")
        finally:
            store.close()
            self.pipeline.store = None


_RESUME_FREE = ("topics", "view", "persistence.resume")
"""Configuration sections and keys in which a resumed mission may differ from the node's."""


def _differing_keys(a: WVNConfig, b: WVNConfig) -> list[str]:
    """Dotted keys whose values differ between ``a`` and ``b``, :data:`_RESUME_FREE` aside."""
    da, db = config_to_dict(a), config_to_dict(b)
    keys = [f"{sec}.{k}" for sec in da for k in da[sec] if da[sec][k] != db.get(sec, {}).get(k)]
    return [k for k in keys if k.split(".")[0] not in _RESUME_FREE and k not in _RESUME_FREE]


def mission_pipeline(cfg: WVNConfig) -> tuple[WVNPipeline, bool]:
    """The node's pipeline and whether it continues a persisted mission.

    Without ``persistence.directory`` a fresh pipeline; with it, the mission stored there
    (``persistence.resume``) or a new one persisted there, snapshotted at once so that a node
    killed before its first image still restarts.

    Raises:
        ConfigError: the folder holds a mission and ``persistence.resume`` is false, or the
            mission's configuration differs from ``cfg`` (the keys named).
        MissionStoreError: the store cannot be created, or the mission not read back.
    """
    from wvn.mission_store import STORE_NAME, has_mission

    folder = cfg.persistence.directory
    if not folder:
        return WVNPipeline(cfg), False
    if not has_mission(folder):
        pipe = WVNPipeline(cfg)
        pipe.persist(folder, auto=True)
        pipe.snapshot()
        return pipe, False
    if not cfg.persistence.resume:
        raise ConfigError(
            f"persistence.directory {folder} holds a mission ({STORE_NAME}) and "
            "persistence.resume is false: set it true to continue it, or choose another folder"
        )
    pipe = WVNPipeline.resume(folder, auto=True)
    differ = _differing_keys(cfg, pipe.cfg)
    if differ:
        assert pipe.store is not None
        pipe.store.close()
        raise ConfigError(
            f"the mission in persistence.directory {folder} was learned with another "
            f"configuration: it differs in {', '.join(differ[:8])} (use the mission's values, or "
            "another folder)"
        )
    return pipe, True
