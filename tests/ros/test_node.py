"""The ``wvn-ros2`` node with real rclpy: topics, stamps, services, drops (docs/ROS2.md).

A test node publishes a short walk along a path in a tiny analytic world (as in
tests/pipeline/test_pipeline.py) on a private ROS_DOMAIN_ID, discovery limited to localhost.
Every wait is bounded: the executor spins until a condition holds or a deadline passes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("sensor_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("std_srvs.srv", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("visualization_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("diagnostic_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")

import cv2  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import TransformStamped, TwistStamped  # noqa: E402
from nav_msgs.msg import OccupancyGrid, Odometry  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo as CameraInfoMsg  # noqa: E402
from sensor_msgs.msg import CompressedImage, Image  # noqa: E402
from std_msgs.msg import Float32, Header  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from wvn import CameraInfo  # noqa: E402
from wvn.errors import ConfigError  # noqa: E402
from wvn.ros.convert import image_array  # noqa: E402
from wvn.ros.node import STATIC_TRANSFORM_QOS, WVNNode, camera_topics  # noqa: E402

H, W = 48, 64
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)
RATE, SPEED, IMAGE_EVERY = 20.0, 0.5, 4
WAIT_S = 20.0
DOMAIN_ID = int(os.environ.get("WVN_TEST_ROS_DOMAIN_ID", 60 + os.getpid() % 40))


def render(x: float, seed: int, T_base_cam: np.ndarray = T_BASE_CAM) -> np.ndarray:
    """RGB view from the base at ``(x, 0)``: a brown path |y| < 0.6 m in grass, red trees."""
    rng = np.random.default_rng(seed)
    T_wc = T_base_cam.copy()
    T_wc[0, 3] += x
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    K = CAMERA.K
    rays = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)])
    rays_w = np.moveaxis(rays, 0, -1) @ T_wc[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -T_wc[2, 3] / rays_w[..., 2]
    ground = (s > 0) & (s < 12.0)
    hit_y = T_wc[1, 3] + s * rays_w[..., 1]
    img = np.zeros((H, W, 3))
    img[...] = (170, 40, 40)
    img[ground] = (60, 150, 50)
    img[ground & (np.abs(hit_y) < 0.6)] = (150, 110, 70)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def write_config(path: Path, **sections: dict[str, Any]) -> Path:
    cfg: dict[str, Any] = {
        "backbone": {"name": "classical", "input_size": [H, W]},
        "segmentation": {"n_segments": 40},
        "graph": {"n_sup": 40, "d_sup": 0.1, "d_mis": 0.3},
        "robot": {"length": 0.8, "width": 0.5},
        "learning": {"hidden": [64, 16], "dropout": 0.0},
        "camera": {"T_base_cam": T_BASE_CAM.reshape(-1).tolist()},
        "topics": {
            "image": "/test/image",
            "traversability": "/test/traversability",
            "publish_period": 0.2,
        },
        "map": {"size": 4.0, "resolution": 0.2, "update_rate": 100.0},
    }
    for name, values in sections.items():
        cfg[name] = {**cfg.get(name, {}), **values}
    path.write_text(yaml.safe_dump(cfg))
    return path


def private_topics(prefix: str) -> dict[str, Any]:
    """Every topic under ``prefix``: a node alive beside the module's robot must not hear the
    robot's messages nor speak on its topics (an idle node's queues fill up and are read later)."""
    names = ("image", "compressed_image", "camera_info", "odometry", "command", "traversability",
             "confidence", "mask", "overlay", "score", "supervision_path", "mission_path",
             "footprints", "local_map", "diagnostics", "static_transforms")  # fmt: skip
    return {name: f"{prefix}/{name}" for name in names}


def header(t: float, frame: str) -> Header:
    h = Header(frame_id=frame)
    h.stamp.sec, h.stamp.nanosec = int(t), round((t - int(t)) * 1e9)
    return h


def image_msg(t: float, rgb: np.ndarray, encoding: str = "rgb8") -> Image:
    h, w = rgb.shape[:2]
    data = rgb.tobytes() if encoding == "rgb8" else rgb[..., ::-1].tobytes()
    return Image(
        header=header(t, "camera"), height=h, width=w, encoding=encoding, step=3 * w, data=data
    )


@dataclass
class Walked:
    """The shared robot's outputs and counters right after the module's walk, for the tests
    that check the walk itself in whatever order the tests run."""

    out: dict[str, list[Any]]
    images_processed: int
    odometry_processed: int
    dropped: dict[str, int]
    mission_nodes: int


class Robot:
    """The test side: publishes sensor data to a :class:`WVNNode` and records its outputs."""

    walked: Walked
    """Set by the ``robot`` fixture after its walk."""

    def __init__(self, context: Any, node: WVNNode, name: str) -> None:
        self.wvn = node
        self.closed = False
        self.last_step = -1
        """Newest step index (stamp ``i / RATE``) published or reserved with :meth:`later`."""
        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(node)
        topics = node.cfg.topics
        qos = qos_profile_sensor_data
        create = self.node.create_publisher
        cams = camera_topics(topics)
        self.pub_images = [create(Image, c.image, qos) for c in cams]
        self.pub_compressed = [create(CompressedImage, c.compressed_image, qos) for c in cams]
        self.pub_infos = [create(CameraInfoMsg, c.camera_info, qos) for c in cams]
        self.pub_image, self.pub_info = self.pub_images[0], self.pub_infos[0]
        self.pub_odom = create(Odometry, topics.odometry, qos)
        self.pub_cmd = create(TwistStamped, topics.command, qos)
        self.pub_tf = create(TransformStamped, topics.static_transforms, STATIC_TRANSFORM_QOS)
        self.cam_out: list[dict[str, list[Any]]] = []
        for c in cams:
            out: dict[str, list[Any]] = {"trav": [], "conf": [], "mask": [], "overlay": []}
            for key, topic in (("trav", c.traversability), ("conf", c.confidence),
                               ("mask", c.mask), ("overlay", c.overlay)):  # fmt: skip
                self.node.create_subscription(Image, topic, out[key].append, 100)
            self.cam_out.append(out)
        self.out: dict[str, list[Any]] = dict(self.cam_out[0])
        for key, typ, topic in (
            ("score", Float32, topics.score),
            ("supervision", PathMsg, topics.supervision_path),
            ("mission", PathMsg, topics.mission_path),
            ("footprints", MarkerArray, topics.footprints),
            ("map", OccupancyGrid, topics.local_map),
            ("diagnostics", DiagnosticArray, topics.diagnostics),
        ):
            self.out[key] = []
            self.node.create_subscription(typ, topic, self.out[key].append, 100)
        self.spin_until(lambda: self._matched(), "discovery")

    def _matched(self) -> bool:
        pubs = (
            *self.pub_images,
            *self.pub_compressed,
            *self.pub_infos,
            self.pub_odom,
            self.pub_cmd,
            self.pub_tf,
        )
        outputs = [p for c in self.wvn.cameras for p in c.publishers.values()]
        outputs += [self.wvn.pub_score, self.wvn.pub_diagnostics, self.wvn.pub_map]
        # both ends of every connection: a reader not yet matched loses best-effort messages
        readers = [*self.wvn.subscriptions, *self.node.subscriptions]
        return (
            all(p.get_subscription_count() > 0 for p in pubs)
            and all(p is not None and p.get_subscription_count() > 0 for p in outputs)
            and all(r.get_publisher_count() > 0 for r in readers)
        )

    def spin_until(self, cond: Callable[[], bool], what: str, timeout: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def later(self, n: int = 1) -> int:
        """The first of ``n`` step indices after every stamp published so far, reserved: a test
        on a shared node stamps its messages after those of the tests before it, whatever their
        order (the node drops stamps that go back in time)."""
        self.last_step += n
        return self.last_step - n + 1

    def publish_odometry(self, t: float, x: float) -> None:
        self.last_step = max(self.last_step, round(t * RATE))
        cmd = TwistStamped(header=header(t, "base"))
        cmd.twist.linear.x = SPEED
        self.pub_cmd.publish(cmd)
        self.spin_until(lambda: self.wvn._command is not None, "the command")
        odom = Odometry(header=header(t, "world"), child_frame_id="base")
        odom.pose.pose.position.x = x
        odom.pose.pose.orientation.w = 1.0
        odom.twist.twist.linear.x = SPEED
        n = self.wvn.stats.odometry_processed + sum(self.wvn.stats.dropped.values())
        self.pub_odom.publish(odom)
        self.spin_until(
            lambda: self.wvn.stats.odometry_processed + sum(self.wvn.stats.dropped.values()) > n,
            f"odometry at t={t}",
        )

    def publish_image(self, msg: Image | CompressedImage, cam: int = 0) -> None:
        info = CameraInfoMsg(header=msg.header, height=H, width=W)
        info.k = CAMERA.K.reshape(-1).tolist()
        self.pub_infos[cam].publish(info)
        self.spin_until(lambda: self.wvn.cameras[cam].info is not None, "the camera info")
        out = self.cam_out[cam]
        n = len(out["trav"]) + self.wvn.stats.dropped.get("image", 0)
        pub = self.pub_compressed[cam] if isinstance(msg, CompressedImage) else self.pub_images[cam]
        pub.publish(msg)
        self.spin_until(
            lambda: (
                len(out["trav"]) + self.wvn.stats.dropped.get("image", 0) > n
                and all(len(out[k]) >= len(out["trav"]) for k in ("conf", "mask", "overlay"))
            ),
            "the prediction",
        )

    def walk(self, steps: int, start: int = 0) -> None:
        for i in range(start, start + steps):
            t = i / RATE
            self.publish_odometry(t, SPEED * t)
            if i % IMAGE_EVERY == 0:
                self.publish_image(image_msg(t, render(SPEED * t, seed=i)))

    def call(self, srv_type: Any, name: str, request: Any) -> Any:
        client = self.node.create_client(srv_type, f"/{self.wvn.get_name()}/{name}")
        self.spin_until(client.service_is_ready, f"service {name}")
        future = client.call_async(request)
        self.spin_until(future.done, f"the reply of {name}")
        self.node.destroy_client(client)
        return future.result()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.executor.remove_node(self.wvn)
        self.wvn.destroy_node()
        self.node.destroy_node()
        self.executor.shutdown()


@pytest.fixture(scope="module")
def context() -> Iterator[Any]:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    yield ctx
    rclpy.shutdown(context=ctx)


def make_node(
    context: Any, config: Path, ckpt: Path, learn: bool = True, name: str = "wvn"
) -> WVNNode:
    """A node under test; every live node needs its own ``name``: a service request reaches
    every server of that name (a reset meant for one node would reset them all)."""
    params = [
        Parameter("config", value=str(config)),
        Parameter("checkpoint_path", value=str(ckpt)),
        Parameter("learn", value=learn),
    ]
    return WVNNode(name, context=context, parameter_overrides=params)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("ros")
    return write_config(d / "wvn.yaml"), d / "wvn.pt"


@pytest.fixture(scope="module")
def robot(context: Any, files: tuple[Path, Path]) -> Iterator[Robot]:
    """One node and robot shared by the module's tests; none of them may close it."""
    r = Robot(context, make_node(context, *files), "robot")
    r.walk(WALK_STEPS)
    stats = r.wvn.stats
    r.spin_until(lambda: r.wvn.wait_idle(0.0), "the walk's last image")
    r.spin_until(
        lambda: (
            len(r.out["score"]) >= stats.odometry_processed
            and len(r.out["map"]) >= stats.images_processed
        ),
        "every score and map of the walk",
    )
    r.walked = Walked(
        {key: list(msgs) for key, msgs in r.out.items()},
        stats.images_processed,
        stats.odometry_processed,
        dict(stats.dropped),
        len(r.wvn.pipeline.mission_graph),
    )
    yield r
    r.close()


WALK_STEPS = int(2.4 / SPEED * RATE)
"""Steps of the shared robot's walk (2.4 m)."""


def test_outputs_carry_the_input_stamps_and_sizes(robot: Robot) -> None:
    walked = robot.walked
    out = walked.out
    n_images = len(range(0, WALK_STEPS, IMAGE_EVERY))
    assert len(out["trav"]) == len(out["conf"]) == n_images
    assert walked.images_processed == n_images
    for k, msg in enumerate(out["trav"]):
        t = k * IMAGE_EVERY / RATE
        assert msg.header.frame_id == "camera"
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
            header(t, "").stamp.sec,
            header(t, "").stamp.nanosec,
        )
        assert (msg.encoding, msg.height, msg.width) == ("32FC1", H, W)
        trav = image_array(msg)
        assert trav.dtype == np.float32 and np.all((trav >= 0) & (trav <= 1))
    conf, mask = out["conf"][-1], out["mask"][-1]
    assert conf.header == out["trav"][-1].header == mask.header
    assert (mask.encoding, mask.height, mask.width) == ("mono8", H, W)
    assert set(np.unique(image_array(mask))) <= {0, 255}
    assert len(out["score"]) == walked.odometry_processed == WALK_STEPS
    assert all(0.0 <= s.data <= 1.0 for s in out["score"])
    assert walked.dropped == {}
    assert walked.mission_nodes >= 5


@pytest.mark.faults
def test_malformed_images_are_dropped_and_the_node_keeps_publishing(robot: Robot) -> None:
    t = robot.later() / RATE
    robot.publish_odometry(t, SPEED * t)
    dropped = dict(robot.wvn.stats.dropped)
    rgb = render(SPEED * t, seed=1)
    n = len(robot.out["trav"])
    bad_encoding = image_msg(t, rgb)
    bad_encoding.encoding = "yuv422"
    robot.publish_image(bad_encoding)
    robot.publish_image(image_msg(t, rgb[: H // 2]))  # not the camera info's size
    bad_stamp = image_msg(t, rgb)
    bad_stamp.header.stamp.nanosec = 1_500_000_000
    robot.publish_image(bad_stamp)
    assert robot.wvn.stats.dropped == {**dropped, "image": dropped.get("image", 0) + 3}
    assert len(robot.out["trav"]) == n
    robot.publish_image(image_msg(t, rgb, encoding="bgr8"))
    assert len(robot.out["trav"]) == n + 1
    assert robot.out["trav"][-1].header.stamp.sec == int(t)


@pytest.mark.faults
def test_a_nan_pose_is_dropped(robot: Robot) -> None:
    stats = robot.wvn.stats
    processed, dropped = stats.odometry_processed, stats.dropped.get("odometry", 0)
    i = robot.later(2)
    odom = Odometry(header=header(i / RATE, "world"))
    odom.pose.pose.position.x = float("nan")
    odom.pose.pose.orientation.w = 1.0
    robot.pub_odom.publish(odom)
    robot.spin_until(lambda: stats.dropped.get("odometry", 0) == dropped + 1, "the drop")
    robot.publish_odometry((i + 1) / RATE, SPEED * (i + 1) / RATE)
    assert stats.odometry_processed == processed + 1


def test_only_the_newest_waiting_image_is_processed(robot: Robot) -> None:
    stats, n = robot.wvn.stats, len(robot.out["trav"])
    received, stale = stats.images_received, stats.images_dropped_stale
    i = robot.later(3)
    stamps = [(i + k) / RATE for k in range(3)]
    with robot.wvn._pipe_lock:  # inference busy: images pile up
        for k, t in enumerate(stamps, start=received + 1):
            robot.pub_image.publish(image_msg(t, render(SPEED * t, seed=3)))
            robot.spin_until(lambda k=k: stats.images_received == k, f"image at t={t}")
    robot.spin_until(
        lambda: len(robot.out["trav"]) - n + stats.images_dropped_stale - stale == 3, "outputs"
    )
    assert stats.images_dropped_stale - stale >= 1
    assert robot.out["trav"][-1].header.stamp == header(stamps[-1], "").stamp


def test_pause_and_resume_learning(robot: Robot) -> None:
    robot.spin_until(lambda: robot.wvn.steps > 0, "a learning step")
    res = robot.call(SetBool, "set_learning", SetBool.Request(data=False))
    assert res.success and "paused" in res.message
    steps = robot.wvn.steps
    deadline = time.monotonic() + 0.5
    robot.spin_until(lambda: time.monotonic() > deadline, "half a second")
    assert robot.wvn.steps == steps
    res = robot.call(SetBool, "set_learning", SetBool.Request(data=True))
    assert res.success and "resumed" in res.message
    robot.spin_until(lambda: robot.wvn.steps > steps, "learning to resume")


def compressed_msg(t: float, rgb: np.ndarray, fmt: str) -> CompressedImage:
    ok, buf = cv2.imencode(f".{fmt}", rgb[..., ::-1])
    assert ok
    return CompressedImage(header=header(t, "camera"), format=fmt, data=buf.tobytes())


def test_compressed_images_are_decoded_and_an_overlay_is_published(robot: Robot) -> None:
    assert robot.call(SetBool, "set_learning", SetBool.Request(data=False)).success
    try:
        t = robot.later() / RATE
        robot.publish_odometry(t, SPEED * t)
        rgb = render(SPEED * t, seed=6)
        robot.publish_image(image_msg(t, rgb))  # may become a mission node: updates statistics
        robot.publish_image(image_msg(t, rgb))
        raw = image_array(robot.out["trav"][-1])
        robot.publish_image(compressed_msg(t, rgb, "png"))  # lossless: the same prediction
        np.testing.assert_array_equal(image_array(robot.out["trav"][-1]), raw)
        robot.publish_image(compressed_msg(t, rgb, "jpeg"))
        jpeg = robot.out["trav"][-1]
        assert (jpeg.height, jpeg.width, jpeg.header.stamp.sec) == (H, W, int(t))
        dropped = robot.wvn.stats.dropped.get("image", 0)
        robot.publish_image(CompressedImage(header=header(t, "camera"), format="jpeg", data=b"xx"))
        assert robot.wvn.stats.dropped["image"] == dropped + 1
    finally:
        assert robot.call(SetBool, "set_learning", SetBool.Request(data=True)).success
    overlay = robot.out["overlay"][-1]
    assert (overlay.encoding, overlay.height, overlay.width) == ("rgb8", H, W)
    assert overlay.header == robot.out["trav"][-1].header
    pixels = np.frombuffer(bytes(overlay.data), np.uint8).reshape(H, W, 3)
    assert not np.array_equal(pixels, rgb)  # the colours are blended in


def latest(robot: Robot, key: str, after: float) -> Any:
    """The first message on ``key`` stamped after ``after`` (the node's clock, s)."""

    def fresh() -> bool:
        if not robot.out[key]:
            return False
        msg = robot.out[key][-1]
        return convert_stamp((msg.markers[0] if key == "footprints" else msg).header) > after

    robot.spin_until(fresh, f"a {key} message")
    return robot.out[key][-1]


def convert_stamp(h: Header) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def now(robot: Robot) -> float:
    return robot.wvn.get_clock().now().nanoseconds * 1e-9


def test_graphs_footprints_and_the_local_map_are_published(robot: Robot) -> None:
    t0 = now(robot)
    sup = latest(robot, "supervision", t0)
    pipeline = robot.wvn.pipeline
    assert sup.header.frame_id == "world"
    assert len(sup.poses) == len(pipeline.supervision_graph) >= 10
    xs = [p.pose.position.x for p in sup.poses]
    assert xs == sorted(xs) and xs[-1] > xs[0] + 1.0
    mission = latest(robot, "mission", t0)
    assert len(mission.poses) == len(pipeline.mission_graph) >= 5
    (marker,) = latest(robot, "footprints", t0).markers
    n_polygons = 2 * len(sup.poses) - 1
    assert marker.type == Marker.TRIANGLE_LIST and len(marker.points) == 6 * n_polygons
    assert all(abs(c.r + c.g - 1.0) < 1e-6 for c in marker.colors)
    grid = robot.walked.out["map"][-1]  # the map at the end of the walk from x = 0
    assert (grid.info.width, grid.info.height) == (20, 20)
    assert grid.info.resolution == pytest.approx(0.2)
    occ = np.array(grid.data, dtype=np.int16).reshape(20, 20)  # rows: y, columns: x
    assert set(np.unique(occ)) - {-1} <= set(range(101)) and np.sum(occ >= 0) > 10
    xs_cells = grid.info.origin.position.x + (np.nonzero(occ >= 0)[1] + 0.5) * 0.2
    # the walk started at x = 0; the camera (0.3 m ahead, 0.6 m up, 36.9 deg half vertical
    # field of view) first sees the ground 0.3 + 0.6 / tan(36.9 deg) = 1.1 m ahead
    assert grid.info.origin.position.x < 1.0 and xs_cells.min() > 1.1 - 0.2


def test_diagnostics_report_rates_drops_steps_and_threshold(robot: Robot) -> None:
    robot.walk(8, start=robot.later(8))
    t0 = now(robot)
    diag = latest(robot, "diagnostics", t0)
    (status,) = diag.status
    values = {kv.key: kv.value for kv in status.values}
    stats = robot.wvn.stats
    assert status.name == "wvn: pipeline"
    assert int(values["images_processed"]) == stats.images_processed
    assert int(values.get("dropped.image", 0)) == stats.dropped.get("image", 0)
    assert int(values["learning_steps"]) > 0 and values["learning"] == "running"
    assert 0.0 <= float(values["threshold"]) <= 1.0
    assert float(values["latency_ms_median"]) > 0.0
    for key in ("image_rate_hz", "prediction_rate_hz", "learning_steps_per_s"):
        assert float(values[key]) >= 0.0


def test_every_config_key_is_a_parameter(robot: Robot) -> None:
    node = robot.wvn
    assert node.get_parameter("graph.d_mis").value == 0.3  # from the YAML file
    assert list(node.get_parameter("backbone.input_size").value) == [H, W]
    assert node.get_parameter("learning.lr").value == 1e-3  # a default
    assert node.get_parameter("backbone.weights").value is None
    assert node.has_parameter("planner.carrot_half_angle")
    res = node.set_parameters([Parameter("graph.d_mis", value=1.0)])
    assert not res[0].successful  # read at start only
    assert node.cfg.graph.d_mis == 0.3


@pytest.mark.faults
def test_an_unknown_config_key_is_rejected_with_its_name(context: Any, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("graph:\n  d_miss: 0.3\n")
    with pytest.raises(ConfigError, match="d_miss"):
        make_node(context, bad, tmp_path / "x.pt", name="wvn_bad")


def test_reset_forgets_the_mission(context: Any, tmp_path: Path) -> None:
    config = write_config(tmp_path / "reset.yaml", topics=private_topics("/reset"))
    node = make_node(context, config, tmp_path / "reset.pt", learn=False, name="wvn_reset")
    r = Robot(context, node, "robot3")
    try:
        r.walk(12)
        assert len(r.wvn.pipeline.mission_graph) > 0
        assert r.call(Trigger, "reset", Trigger.Request()).success
        assert len(r.wvn.pipeline.mission_graph) == 0
        r.walk(4)  # the clock restarts: the same stamps are accepted again
        assert r.wvn.stats.dropped == {}
    finally:
        r.close()


@pytest.mark.faults
def test_main_exits_2_on_a_bad_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from wvn.ros.main import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN_ID))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    bad = tmp_path / "bad.yaml"
    bad.write_text("topics:\n  imagee: /x\n")
    assert main(["wvn-ros2", "--ros-args", "-p", f"config:={bad}"]) == 2
    assert main(["wvn-ros2", "--ros-args", "-p", "graph.d_miss:=0.3"]) == 2
    assert "unknown parameter(s): graph.d_miss" in capsys.readouterr().err


def test_help_prints_the_usage_and_starts_no_node(capsys: pytest.CaptureFixture[str]) -> None:
    import subprocess
    import sys

    from wvn.ros.main import main

    assert main(["wvn-ros2", "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: wvn-ros2")
    for text in ("--ros-args", "config:=FILE", "checkpoint_path:=FILE", "learn:=false",
                 "SECTION.KEY:=VALUE", "--params-file", "__node:=NAME", "exit status"):  # fmt: skip
        assert text in out
    assert not rclpy.ok()  # the default context was never initialised
    # the console script's module: prints and exits at once (a started node would spin)
    done = subprocess.run(
        [sys.executable, "-m", "wvn.ros", "--help"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and done.stdout.startswith("usage: wvn-ros2")
    assert "SECTION.KEY:=VALUE" in done.stdout


@pytest.mark.faults
def test_unknown_arguments_are_refused_with_the_usage(capsys: pytest.CaptureFixture[str]) -> None:
    from wvn.ros.main import main

    assert main(["wvn-ros2", "--verbose"]) == 2
    assert "unrecognized arguments: --verbose" in capsys.readouterr().err
    assert main(["wvn-ros2", "--ros-args", "--bogus"]) == 2
    assert "unknown ROS arguments: ['--bogus']" in capsys.readouterr().err


def test_camera_frames_default_to_the_camera_namespaces() -> None:
    from wvn.config import TopicsConfig
    from wvn.ros.node import camera_frames

    assert camera_frames(TopicsConfig()) == ["camera"]
    assert camera_frames(TopicsConfig(cameras=("/front", "/left"))) == [
        "front/camera",
        "left/camera",
    ]
    frames = ("front_optical", "left_optical")
    assert camera_frames(TopicsConfig(cameras=("/f", "/l"), camera_frames=frames)) == list(frames)
    with pytest.raises(ConfigError, match=r"topics\.camera_frames .* \(2\), got \['x'\]"):
        camera_frames(TopicsConfig(cameras=("/f", "/l"), camera_frames=("x",)))
    with pytest.raises(ConfigError, match=r"topics\.camera_frames"):
        camera_frames(TopicsConfig(cameras=("/f", "/l"), camera_frames=("x", "x")))


def test_parameters_override_the_file_and_unknown_ones_are_rejected(
    context: Any, files: tuple[Path, Path]
) -> None:
    def node(*params: Parameter) -> WVNNode:
        base = [Parameter("config", value=str(files[0])), Parameter("learn", value=False)]
        return WVNNode("wvn_params", context=context, parameter_overrides=[*base, *params])

    n = node(Parameter("graph.d_mis", value=0.5), Parameter("learning.lr", value=1))
    try:
        assert (n.cfg.graph.d_mis, n.cfg.learning.lr) == (0.5, 1.0)
        assert n.cfg.backbone.name == "classical"  # the file still counts
    finally:
        n.destroy_node()
    with pytest.raises(ConfigError, match=r"graph\.d_miss"):
        node(Parameter("graph.d_miss", value=0.5))
    with pytest.raises(ConfigError, match=r"graph\.d_mis"):
        node(Parameter("graph.d_mis", value="far"))


def test_a_params_file_with_the_config_sections_configures_the_node(tmp_path: Path) -> None:
    cfg = yaml.safe_load(write_config(tmp_path / "c.yaml").read_text())
    cfg["graph"]["d_sup"] = 0.25
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"wvn_file": {"ros__parameters": cfg}}))
    ctx = rclpy.context.Context()
    args = ["wvn-ros2", "--ros-args", "--params-file", str(params)]
    rclpy.init(context=ctx, args=args, domain_id=DOMAIN_ID)
    try:
        n = WVNNode("wvn_file", context=ctx, parameter_overrides=[Parameter("learn", value=False)])
        try:
            assert n.cfg.graph.d_sup == 0.25 and n.cfg.backbone.input_size == (H, W)
            assert n.cfg.topics.image == "/test/image"
        finally:
            n.destroy_node()
        bad = tmp_path / "bad.yaml"
        bad.write_text(
            yaml.safe_dump({"wvn_file": {"ros__parameters": {"robot": {"lenght": 1.0}}}})
        )
        ctx2 = rclpy.context.Context()
        rclpy.init(context=ctx2, args=["x", "--ros-args", "--params-file", str(bad)],
                   domain_id=DOMAIN_ID)  # fmt: skip
        try:
            with pytest.raises(ConfigError, match=r"robot\.lenght"):
                WVNNode("wvn_file", context=ctx2)
        finally:
            rclpy.shutdown(context=ctx2)
    finally:
        rclpy.shutdown(context=ctx)


T_BACK_CAM = np.array(  # looking left, mounted on the side
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.2], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)


def test_two_cameras_feed_one_learner_and_share_inference(context: Any, tmp_path: Path) -> None:
    extrinsics = np.concatenate([T_BASE_CAM.reshape(-1), T_BACK_CAM.reshape(-1)]).tolist()
    config = write_config(
        tmp_path / "two.yaml",
        topics={**private_topics("/two"), "cameras": ["/front", "/left"]},
        camera={"T_base_cams": extrinsics},
    )
    r = Robot(context, make_node(context, config, tmp_path / "two.pt", name="wvn_two"), "robot_two")
    try:
        for i in range(0, 40):
            t = i / RATE
            r.publish_odometry(t, SPEED * t)
            if i % IMAGE_EVERY == 0:
                order = (0, 1) if (i // IMAGE_EVERY) % 2 == 0 else (1, 0)
                for cam in order:
                    T = (T_BASE_CAM, T_BACK_CAM)[cam]
                    r.publish_image(
                        image_msg(t, render(SPEED * t, seed=i + cam, T_base_cam=T)), cam
                    )
        assert [len(o["trav"]) for o in r.cam_out] == [10, 10]
        assert [c.processed for c in r.wvn.cameras] == [10, 10]
        assert r.cam_out[1]["trav"][-1].header.stamp.sec == 1
        mounts = {
            tuple(np.round(np.linalg.inv(n.T_world_base) @ n.T_world_cam, 6).reshape(-1))
            for n in r.wvn.pipeline.mission_graph.nodes()
        }
        assert len(mounts) == 2  # mission nodes from both cameras
        stale, received = r.wvn.stats.images_dropped_stale, r.wvn.stats.images_received
        n0, n1 = (len(o["trav"]) for o in r.cam_out)
        with r.wvn._pipe_lock:  # inference busy: camera 0 floods, camera 1 sends one image
            frames = [(0, image_msg(2.0 + k / RATE, render(1.0, seed=k))) for k in range(3)]
            frames.append((1, image_msg(2.0, render(1.0, seed=9, T_base_cam=T_BACK_CAM))))
            for k, (cam, msg) in enumerate(frames, start=received + 1):
                r.pub_images[cam].publish(msg)
                r.spin_until(lambda k=k: r.wvn.stats.images_received == k, f"image {k}")
        r.spin_until(lambda: len(r.cam_out[1]["trav"]) > n1, "camera 1's prediction")
        r.spin_until(lambda: len(r.cam_out[0]["trav"]) > n0, "camera 0's prediction")
        assert r.wvn.stats.images_dropped_stale - stale >= 1
    finally:
        r.close()


def transform_msg(parent: str, child: str, T: np.ndarray) -> TransformStamped:
    from scipy.spatial.transform import Rotation

    msg = TransformStamped(header=header(0.0, parent), child_frame_id=child)
    tr, q = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in T[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) for v in Rotation.from_matrix(T[:3, :3]).as_quat())
    return msg


def pitched(deg: float, xyz: tuple[float, float, float]) -> np.ndarray:
    """Pose rotated ``deg`` about y (nose down for deg > 0) and translated by ``xyz``."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    T = np.array([[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0], [0.0, 0.0, 0.0, 1.0]])
    T[:3, 3] = xyz
    return T


T_BASE_MOUNT = pitched(10.0, (0.2, 0.0, 0.5))  # a mast, tilted 10 degrees down
T_MOUNT_CAM = T_BASE_CAM.copy()
T_MOUNT_CAM[:3, 3] = (0.05, 0.0, 0.2)
T_TF_CAM = T_BASE_MOUNT @ T_MOUNT_CAM  # what the static transforms give


def mission_mounts(node: WVNNode) -> list[np.ndarray]:
    """``T_base_cam`` of each mission node, oldest first."""
    nodes = sorted(node.pipeline.mission_graph.nodes(), key=lambda n: n.t)
    return [np.linalg.inv(n.T_world_base) @ n.T_world_cam for n in nodes]


def test_static_transforms_replace_the_configured_extrinsic(context: Any, tmp_path: Path) -> None:
    topics = {**private_topics("/tf"), "base_frame": "base", "camera_frame": "camera_optical"}
    config = write_config(tmp_path / "tf.yaml", topics=topics)
    # published before the node exists: transient local, as tf2 latches /tf_static
    early = Node("tf_early", context=context)
    pub = early.create_publisher(
        TransformStamped, topics["static_transforms"], STATIC_TRANSFORM_QOS
    )
    pub.publish(transform_msg("base", "mast", T_BASE_MOUNT))  # no chain to the camera yet
    r = Robot(context, make_node(context, config, tmp_path / "tf.pt", name="wvn_tf"), "robot_tf")
    try:
        node = r.wvn
        r.spin_until(lambda: len(node._transforms) == 1, "the latched transform")
        assert node.cameras[0].extrinsic_source == "config"
        np.testing.assert_allclose(node.extrinsic(), T_BASE_CAM)
        r.walk(24)
        n_before, steps = len(node.pipeline.mission_graph), node.steps
        assert n_before >= 2
        r.pub_tf.publish(transform_msg("mast", "camera_optical", T_MOUNT_CAM))
        r.spin_until(lambda: node.cameras[0].extrinsic_source != "config", "the new extrinsic")
        np.testing.assert_allclose(node.extrinsic(), T_TF_CAM, atol=1e-9)
        for i in range(24, 48):  # the world seen from the new mounting
            t = i / RATE
            r.publish_odometry(t, SPEED * t)
            if i % IMAGE_EVERY == 0:
                r.publish_image(image_msg(t, render(SPEED * t, seed=i, T_base_cam=T_TF_CAM)))
        mounts = mission_mounts(node)
        assert len(mounts) >= n_before + 2  # nothing learned is lost
        for k, mount in enumerate(mounts):
            np.testing.assert_allclose(mount, T_BASE_CAM if k < n_before else T_TF_CAM, atol=1e-6)
        r.spin_until(lambda: node.steps > steps, "learning to go on")
        assert node.stats.dropped == {}
    finally:
        r.close()
        early.destroy_node()


@pytest.mark.faults
def test_a_bad_static_transform_is_refused_and_counted(context: Any, tmp_path: Path) -> None:
    config = write_config(tmp_path / "badtf.yaml", topics=private_topics("/badtf"))
    r = Robot(context, make_node(context, config, tmp_path / "b.pt", name="wvn_badtf"), "robot_b")
    try:
        node = r.wvn
        nan = transform_msg("base", "camera", T_TF_CAM)
        nan.transform.translation.y = float("nan")
        scaled = transform_msg("base", "camera", T_TF_CAM)
        scaled.transform.rotation.w *= 1.2  # |q| != 1
        bad = [
            nan,
            scaled,
            transform_msg("camera", "base", np.linalg.inv(T_TF_CAM)),  # the base has no parent
            transform_msg("", "camera", T_TF_CAM),  # no parent frame
            transform_msg("camera", "camera", np.eye(4)),
        ]
        for k, msg in enumerate(bad, start=1):
            r.pub_tf.publish(msg)
            r.spin_until(lambda k=k: node.stats.dropped.get("transform", 0) == k, f"drop {k}")
        assert len(node._transforms) == 0
        np.testing.assert_allclose(node.extrinsic(), T_BASE_CAM)  # the configured one stays
        r.pub_tf.publish(transform_msg("base", "mast", T_BASE_MOUNT))
        r.pub_tf.publish(transform_msg("mast", "camera", T_MOUNT_CAM))
        r.spin_until(lambda: node.cameras[0].extrinsic_source != "config", "the good chain")
        r.pub_tf.publish(transform_msg("camera", "mast", np.eye(4)))  # mast lies above camera
        r.spin_until(lambda: node.stats.dropped["transform"] == len(bad) + 1, "the loop's drop")
        np.testing.assert_allclose(node.extrinsic(), T_TF_CAM, atol=1e-9)  # the chain stays
        r.walk(8)  # the node keeps running
        assert node.stats.images_processed == 2 and set(node.stats.dropped) == {"transform"}
        t0 = now(r)
        (status,) = latest(r, "diagnostics", t0).status
        values = {kv.key: kv.value for kv in status.values}
        assert int(values["dropped.transform"]) == node.stats.dropped["transform"]
        assert values["camera0.extrinsic"] == "static_transforms"
    finally:
        r.close()


def write_world_bag(path: Path, topics: Any, seconds: float) -> list[int]:
    """The analytic walk as a ROS 2 bag (wvn's BagWriter, as ``wvn record`` writes); returns
    the image stamps in ns."""
    from wvn.io.bag import BagWriter

    stamps: list[int] = []
    twist = [SPEED, 0.0, 0.0, 0.0, 0.0, 0.0]
    with BagWriter(path, topics) as bag:
        for i in range(int(seconds * RATE)):
            t = 1.0 + i / RATE
            T = np.eye(4)
            T[0, 3] = SPEED * (t - 1.0)
            bag.write_command(t, twist)
            bag.write_odometry(t, T, twist)
            if i % IMAGE_EVERY == 0:
                bag.write_camera_info(t, CAMERA.K, H, W)
                bag.write_image(t, render(T[0, 3], seed=i))
                stamps.append(round(t * 1e9))
    return stamps


def play_bag(robot: Robot, path: Path) -> None:
    """Publish the bag's serialized messages as they are, at the log's rate (as ros2 bag play)."""
    from rosbags.highlevel import AnyReader

    topics = robot.wvn.cfg.topics
    pubs = {topics.image: robot.pub_image, topics.camera_info: robot.pub_info,
            topics.odometry: robot.pub_odom, topics.command: robot.pub_cmd}  # fmt: skip
    with AnyReader([path]) as reader:
        messages = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    start, t0 = time.monotonic(), messages[0][1]
    for topic, t_ns, raw in messages:
        due = start + (t_ns - t0) * 1e-9
        while time.monotonic() < due:
            robot.executor.spin_once(timeout_sec=0.002)
        pubs[topic].publish(raw)
        for _ in range(3):  # take what arrived even when behind the log's clock
            robot.executor.spin_once(timeout_sec=0.0)


def test_a_bag_replayed_at_its_rate_through_real_publishers(context: Any, tmp_path: Path) -> None:
    config = write_config(tmp_path / "bag.yaml", topics=private_topics("/bag"))
    r = Robot(context, make_node(context, config, tmp_path / "bag.pt", name="wvn_bag"), "robot_bag")
    try:
        stamps = write_world_bag(tmp_path / "walk", r.wvn.cfg.topics, seconds=3.0)
        t_start = time.monotonic()
        play_bag(r, tmp_path / "walk")
        played = time.monotonic() - t_start
        stats = r.wvn.stats
        n_odometry = int(3.0 * RATE)
        r.spin_until(  # the last messages may still be on their way
            lambda: stats.odometry_processed + stats.dropped.get("odometry", 0) == n_odometry,
            "every odometry message",
            timeout=5.0,
        )
        r.spin_until(lambda: r.wvn.wait_idle(0.0), "the node to finish")
        r.spin_until(lambda: len(r.out["trav"]) >= stats.images_processed, "the outputs")
        # at the start only: odometry before the first command, an image before the first
        # odometry or camera info (each topic is its own stream)
        assert stats.dropped.get("odometry", 0) <= 1 and stats.dropped.get("image", 0) <= 1
        taken = stats.images_processed + stats.dropped.get("image", 0)
        assert taken + stats.images_dropped_stale == stats.images_received  # each one counted
        assert stats.images_received <= len(stamps)
        assert stats.images_processed >= len(stamps) // 2  # keeps up with 5 Hz at 48x64
        out = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in r.out["trav"]]
        assert out == sorted(out) and set(out) <= set(stamps)  # stamps kept, order kept
        assert all((m.height, m.width, m.encoding) == (H, W, "32FC1") for m in r.out["trav"])
        log_s = stamps[-1] * 1e-9 - 1.0
        assert log_s - 0.05 <= played <= log_s + 1.5  # paced by the log (a loaded host lags)
    finally:
        r.close()


def test_extrinsics_must_match_the_cameras() -> None:
    from wvn.config import load_config_dict

    with pytest.raises(ConfigError, match=r"camera\.T_base_cams"):
        load_config_dict(
            {"topics": {"cameras": ["/a", "/b"]}, "camera": {"T_base_cams": [0.0] * 16}}
        )
    with pytest.raises(ConfigError, match=r"topics\.cameras"):
        load_config_dict({"topics": {"cameras": ["/a", "/a"]}})


def test_save_then_load_into_a_fresh_node_predicts_the_same(context: Any, tmp_path: Path) -> None:
    # its own nodes and topics: closing the module's robot would break the tests after it
    config = write_config(tmp_path / "save.yaml", topics=private_topics("/save"))
    ckpt = tmp_path / "save.pt"
    first = Robot(context, make_node(context, config, ckpt, name="wvn_save"), "robot_save")
    try:
        first.walk(48)
        first.spin_until(lambda: first.wvn.steps > 0, "a learning step")
        assert first.call(SetBool, "set_learning", SetBool.Request(data=False)).success
        t = 50 / RATE
        probe = image_msg(t, render(1.0, seed=5))
        first.publish_odometry(t, SPEED * t)
        first.publish_image(probe)  # may become a mission node: updates statistics
        first.publish_image(probe)
        before = image_array(first.out["trav"][-1])
        res = first.call(Trigger, "save_checkpoint", Trigger.Request())
        assert res.success, res.message
        assert ckpt.is_file()
    finally:
        first.close()

    fresh = Robot(
        context, make_node(context, config, ckpt, learn=False, name="wvn_fresh"), "robot_fresh"
    )
    try:
        fresh.publish_odometry(t, SPEED * t)
        fresh.publish_image(probe)
        untrained = image_array(fresh.out["trav"][-1])
        assert not np.array_equal(untrained, before)
        res = fresh.call(Trigger, "load_checkpoint", Trigger.Request())
        assert res.success, res.message
        fresh.publish_image(probe)
        np.testing.assert_array_equal(image_array(fresh.out["trav"][-1]), before)
    finally:
        fresh.close()


def persisted_node(context: Any, tmp_path: Path, name: str, **persistence: Any) -> WVNNode:
    """A node keeping its mission in ``tmp_path/mission`` on its own topics."""
    config = write_config(
        tmp_path / f"{name}.yaml",
        topics=private_topics("/persist"),
        persistence={"directory": str(tmp_path / "mission"), **persistence},
    )
    return make_node(context, config, tmp_path / "p.pt", learn=False, name=name)


def test_a_stopped_node_resumes_its_mission(context: Any, tmp_path: Path) -> None:
    first = Robot(context, persisted_node(context, tmp_path, "wvn_persist"), "robot_p1")
    try:
        assert not first.wvn.resumed
        assert (tmp_path / "mission" / "mission.db").is_file()  # snapshotted at start
        first.walk(48)
        with first.wvn._pipe_lock:
            assert len(first.wvn.pipeline.train(20)) > 0
        t = 50 / RATE
        probe = image_msg(t, render(1.25, seed=7))
        first.publish_odometry(t, 1.25)
        first.publish_image(probe)  # may become a mission node: updates statistics
        first.publish_image(probe)
        before = image_array(first.out["trav"][-1])
        nodes, steps = len(first.wvn.pipeline.mission_graph), first.wvn.steps
        threshold = first.wvn.pipeline.learner.threshold
        assert nodes >= 3 and steps > 0
    finally:
        first.close()  # the last snapshot

    second = Robot(context, persisted_node(context, tmp_path, "wvn_persist2"), "robot_p2")
    try:
        assert second.wvn.resumed
        assert len(second.wvn.pipeline.mission_graph) == nodes
        assert second.wvn.steps == steps
        assert second.wvn.pipeline.learner.threshold == threshold
        t2 = 52 / RATE  # the mission's clock goes on: later stamps only
        second.publish_odometry(t2, 1.25)
        second.publish_image(image_msg(t2, render(1.25, seed=7)))
        np.testing.assert_array_equal(image_array(second.out["trav"][-1]), before)
        res = second.call(Trigger, "snapshot", Trigger.Request())
        assert res.success and f"{nodes} mission nodes" in res.message, res.message
    finally:
        second.close()


def test_a_persisted_mission_is_not_resumed_against_the_configuration(
    context: Any, tmp_path: Path
) -> None:
    persisted_node(context, tmp_path, "wvn_keep").destroy_node()
    with pytest.raises(ConfigError, match=r"persistence\.resume is false"):
        persisted_node(context, tmp_path, "wvn_keep2", resume=False)
    other = write_config(
        tmp_path / "other.yaml",
        graph={"d_mis": 0.5},
        persistence={"directory": str(tmp_path / "mission")},
    )
    with pytest.raises(ConfigError, match=r"differs in graph\.d_mis"):
        make_node(context, other, tmp_path / "p.pt", learn=False, name="wvn_keep3")


def test_the_node_logs_its_view_to_a_rerun_recording(context: Any, tmp_path: Path) -> None:
    pytest.importorskip("rerun", reason="rerun-sdk absent: pip install -e '.[view]'")
    from rerun.chunk import RrdReader

    from wvn.view.rerun_sink import TIMELINE, entity_paths

    rrd = tmp_path / "node.rrd"
    config = write_config(
        tmp_path / "view.yaml",
        topics=private_topics("/view"),
        view={"backend": "rerun", "rrd": str(rrd)},
    )
    r = Robot(context, make_node(context, config, tmp_path / "v.pt", name="wvn_view"), "robot_v")
    try:
        r.walk(24)
        t_last = 20 / RATE
        r.spin_until(lambda: len(r.out["map"]) > 0, "the local map")
        deadline = time.monotonic() + 3 * r.wvn.cfg.topics.publish_period
        r.spin_until(lambda: time.monotonic() > deadline, "graphs to be logged")
        n = r.wvn.stats.images_processed
        scores = r.wvn.stats.odometry_processed
        mask = image_array(r.out["mask"][-1])
    finally:
        r.close()  # flushes and closes the recording
    rows: dict[str, int] = {}
    times: dict[str, list[int]] = {}
    last_mask: np.ndarray | None = None
    for chunk in RrdReader(rrd).stream().collect().stream():
        path = chunk.entity_path.lstrip("/")
        rows[path] = rows.get(path, 0) + chunk.num_rows
        batch = chunk.to_record_batch()
        if TIMELINE in chunk.timeline_names:
            times.setdefault(path, []).extend(batch.column(TIMELINE).cast("int64").to_pylist())
        if path == "camera0/mask":
            buf = batch.column("SegmentationImage:buffer").to_pylist()[-1][0]
            last_mask = np.frombuffer(bytes(buf), np.uint8).reshape(H, W)
    assert set(entity_paths(1, local_map=True)) <= set(rows)
    assert rows["camera0/traversability"] == rows["world/camera0/image"] == n == 6
    assert rows["plots/score"] == scores
    assert rows["world/local_map"] >= 1 and rows["world/mission_graph"] >= 1
    assert max(times["camera0/traversability"]) == round(t_last * 1e9)  # image stamps
    assert last_mask is not None
    np.testing.assert_array_equal(last_mask * 255, mask)  # what the node published
