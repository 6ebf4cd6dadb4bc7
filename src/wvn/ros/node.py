"""The ``wvn-ros2`` node: :class:`wvn.WVNPipeline` on a ROS 2 robot (docs/ROS2.md).

Thread model: the executor's callbacks only decode and queue messages; one worker thread feeds
the pipeline (odometry samples in order, then the newest image: older images still waiting are
dropped and counted), and the pipeline's learner trains in its own thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from numpy.typing import NDArray
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo as CameraInfoMsg
from sensor_msgs.msg import Image
from std_msgs.msg import Float32
from std_srvs.srv import SetBool, Trigger

from wvn.config import WVNConfig, load_config
from wvn.errors import CheckpointError, InputError
from wvn.geometry import CameraInfo
from wvn.io.messages import camera_info_from_msg, image_from_msg, odometry_from_msg, twist_from_msg
from wvn.pipeline import WVNPipeline
from wvn.ros.convert import float_image, mono8_image, stamp_seconds

__all__ = ["NodeStats", "WVNNode"]

THROTTLE_S = 5.0
"""Seconds between two warnings about dropped messages of one kind."""

IMAGE_QOS = QoSProfile(
    depth=1,
    reliability=qos_profile_sensor_data.reliability,
    history=qos_profile_sensor_data.history,
    durability=qos_profile_sensor_data.durability,
)
"""Sensor data (best effort, volatile), keeping only the newest image."""


@dataclass
class NodeStats:
    """Counters of what the node did with its inputs."""

    images_received: int = 0
    images_processed: int = 0
    images_dropped_stale: int = 0
    """Images replaced by a newer one before inference took them."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Messages dropped as malformed or unusable, by reason (``image``, ``odometry``, ...)."""
    odometry_processed: int = 0


@dataclass
class _OdometrySample:
    t: float
    T_world_base: NDArray[np.float64]
    v_measured: NDArray[np.float64]
    v_command: NDArray[np.float64]


class WVNNode(Node):
    """Online traversability learning and inference on ROS topics.

    Parameters: ``config`` (YAML path, empty: defaults), ``checkpoint_path`` (save/load services),
    ``learn`` (start the learning thread, default true).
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
        self.cfg: WVNConfig = load_config(config_path or None)
        self.pipeline = WVNPipeline(self.cfg)
        self.stats = NodeStats()
        self._T_base_cam = np.asarray(self.cfg.camera.T_base_cam, np.float64).reshape(4, 4)
        self._camera: CameraInfo | None = None
        self._command: NDArray[np.float64] | None = None
        self._pose: NDArray[np.float64] | None = None
        self._cv = threading.Condition()
        self._odometry: list[_OdometrySample] = []
        self._image: Image | None = None
        self._stop = False
        self._busy = False
        self._pipe_lock = threading.Lock()
        self._make_interfaces()
        if learn:
            self.pipeline.start_learning()
        self._worker = threading.Thread(target=self._run, name="wvn-ros-worker", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ wiring
    def _make_interfaces(self) -> None:
        topics = self.cfg.topics
        sensor = qos_profile_sensor_data
        self.create_subscription(Image, topics.image, self._on_image, IMAGE_QOS)
        self.create_subscription(CameraInfoMsg, topics.camera_info, self._on_camera_info, sensor)
        self.create_subscription(Odometry, topics.odometry, self._on_odometry, sensor)
        self.create_subscription(TwistStamped, topics.command, self._on_command, sensor)
        self.pub_traversability = self.create_publisher(Image, topics.traversability, 1)
        self.pub_confidence = self.create_publisher(Image, topics.confidence, 1)
        self.pub_mask = self.create_publisher(Image, topics.mask, 1)
        self.pub_score = self.create_publisher(Float32, topics.score, 10)
        self.create_service(Trigger, "~/save_checkpoint", self._srv_save)
        self.create_service(Trigger, "~/load_checkpoint", self._srv_load)
        self.create_service(SetBool, "~/set_learning", self._srv_set_learning)
        self.create_service(Trigger, "~/reset", self._srv_reset)

    def _drop(self, kind: str, reason: str) -> None:
        self.stats.dropped[kind] = self.stats.dropped.get(kind, 0) + 1
        self.get_logger().warning(
            f"dropped {kind} message ({self.stats.dropped[kind]} so far): {reason}",
            throttle_duration_sec=THROTTLE_S,
        )

    # ------------------------------------------------------------------ callbacks
    def _on_camera_info(self, msg: CameraInfoMsg) -> None:
        try:
            K, h, w = camera_info_from_msg(msg)
            self._camera = CameraInfo(K=K, height=h, width=w, T_base_cam=self._T_base_cam)
        except InputError as exc:
            self._drop("camera_info", str(exc))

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

    def _on_image(self, msg: Image) -> None:
        with self._cv:
            self.stats.images_received += 1
            if self._image is not None:
                self.stats.images_dropped_stale += 1
            self._image = msg
            self._cv.notify()

    # ------------------------------------------------------------------ worker
    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._stop or bool(self._odometry) or self._image)
                if self._stop:
                    return
                samples, self._odometry = self._odometry, []
                image, self._image = self._image, None
                self._busy = True
            try:
                with self._pipe_lock:
                    for sample in samples:
                        self._feed(sample)
                    if image is not None:
                        self._infer(image)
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

    def _infer(self, msg: Image) -> None:
        if self._pose is None:
            self._drop("image", f"no odometry on {self.cfg.topics.odometry} yet")
            return
        try:
            rgb = image_from_msg(msg, "sensor_msgs/msg/Image", self.cfg.limits.max_image_pixels)
            result = self.pipeline.add_image(
                stamp_seconds(msg.header), rgb, self._camera, self._pose
            )
        except InputError as exc:
            self._drop("image", str(exc))
            return
        pred = result.prediction
        self.pub_traversability.publish(float_image(msg.header, pred.traversability))
        self.pub_confidence.publish(float_image(msg.header, pred.confidence))
        self.pub_mask.publish(mono8_image(msg.header, pred.traversable))
        self.stats.images_processed += 1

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
        res.success, res.message = True, "mission and model reset"
        return res

    # ------------------------------------------------------------------ life cycle
    @property
    def steps(self) -> int:
        """Learning steps taken so far."""
        return int(self.pipeline.learner.steps)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no queued input is left unprocessed; ``True`` if so within ``timeout`` s."""
        with self._cv:
            return self._cv.wait_for(
                lambda: not (self._odometry or self._image or self._busy), timeout
            )

    def destroy_node(self) -> None:
        """Stop the worker and the learner, then destroy the node."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._worker.join(timeout=10.0)
        self.pipeline.stop_learning()
        self.pipeline.close()
        super().destroy_node()
