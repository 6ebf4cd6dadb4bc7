"""The ``wvn-ros2`` node with real rclpy: topics, stamps, services, drops (docs/ROS2.md).

A test node publishes a short walk along a path in a tiny analytic world (as in
tests/pipeline/test_pipeline.py) on a private ROS_DOMAIN_ID, discovery limited to localhost.
Every wait is bounded: the executor spins until a condition holds or a deadline passes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("sensor_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("std_srvs.srv", reason="ROS 2 wheels absent: pip install -e '.[ros]'")

from geometry_msgs.msg import TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo as CameraInfoMsg  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import Float32, Header  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from wvn import CameraInfo  # noqa: E402
from wvn.errors import ConfigError  # noqa: E402
from wvn.ros.convert import image_array  # noqa: E402
from wvn.ros.node import WVNNode  # noqa: E402

H, W = 48, 64
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)
RATE, SPEED, IMAGE_EVERY = 20.0, 0.5, 4
WAIT_S = 20.0
DOMAIN_ID = int(os.environ.get("WVN_TEST_ROS_DOMAIN_ID", 60 + os.getpid() % 40))


def render(x: float, seed: int) -> np.ndarray:
    """RGB view from the base at ``(x, 0)``: a brown path |y| < 0.6 m in grass, red trees."""
    rng = np.random.default_rng(seed)
    T_wc = T_BASE_CAM.copy()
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


def write_config(path: Path) -> Path:
    cfg = {
        "backbone": {"name": "classical", "input_size": [H, W]},
        "segmentation": {"n_segments": 40},
        "graph": {"n_sup": 40, "d_sup": 0.1, "d_mis": 0.3},
        "robot": {"length": 0.8, "width": 0.5},
        "learning": {"hidden": [64, 16], "dropout": 0.0},
        "camera": {"T_base_cam": T_BASE_CAM.reshape(-1).tolist()},
        "topics": {"image": "/test/image", "traversability": "/test/traversability"},
    }
    path.write_text(yaml.safe_dump(cfg))
    return path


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


class Robot:
    """The test side: publishes sensor data to a :class:`WVNNode` and records its outputs."""

    def __init__(self, context: Any, node: WVNNode, name: str) -> None:
        self.wvn = node
        self.closed = False
        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(node)
        topics = node.cfg.topics
        qos = qos_profile_sensor_data
        self.pub_image = self.node.create_publisher(Image, topics.image, qos)
        self.pub_info = self.node.create_publisher(CameraInfoMsg, topics.camera_info, qos)
        self.pub_odom = self.node.create_publisher(Odometry, topics.odometry, qos)
        self.pub_cmd = self.node.create_publisher(TwistStamped, topics.command, qos)
        self.out: dict[str, list[Any]] = {"trav": [], "conf": [], "mask": [], "score": []}
        for key, typ, topic in (
            ("trav", Image, topics.traversability),
            ("conf", Image, topics.confidence),
            ("mask", Image, topics.mask),
            ("score", Float32, topics.score),
        ):
            self.node.create_subscription(typ, topic, self.out[key].append, 100)
        self.spin_until(lambda: self._matched(), "discovery")

    def _matched(self) -> bool:
        pubs = (self.pub_image, self.pub_info, self.pub_odom, self.pub_cmd)
        return all(p.get_subscription_count() > 0 for p in pubs) and all(
            self.node.count_publishers(t) > 0
            for t in (self.wvn.cfg.topics.traversability, self.wvn.cfg.topics.score)
        )

    def spin_until(self, cond: Callable[[], bool], what: str, timeout: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def publish_odometry(self, t: float, x: float) -> None:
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

    def publish_image(self, msg: Image) -> None:
        info = CameraInfoMsg(header=msg.header, height=H, width=W)
        info.k = CAMERA.K.reshape(-1).tolist()
        self.pub_info.publish(info)
        self.spin_until(lambda: self.wvn.cameras[0].info is not None, "the camera info")
        n = len(self.out["trav"]) + self.wvn.stats.dropped.get("image", 0)
        self.pub_image.publish(msg)
        self.spin_until(
            lambda: (
                len(self.out["trav"]) + self.wvn.stats.dropped.get("image", 0) > n
                and len(self.out["mask"]) >= len(self.out["trav"])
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


def make_node(context: Any, config: Path, ckpt: Path, learn: bool = True) -> WVNNode:
    params = [
        Parameter("config", value=str(config)),
        Parameter("checkpoint_path", value=str(ckpt)),
        Parameter("learn", value=learn),
    ]
    return WVNNode("wvn", context=context, parameter_overrides=params)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("ros")
    return write_config(d / "wvn.yaml"), d / "wvn.pt"


@pytest.fixture(scope="module")
def robot(context: Any, files: tuple[Path, Path]) -> Iterator[Robot]:
    r = Robot(context, make_node(context, *files), "robot")
    r.walk(int(2.4 / SPEED * RATE))
    yield r
    r.close()


def test_outputs_carry_the_input_stamps_and_sizes(robot: Robot) -> None:
    n_images = len(range(0, int(2.4 / SPEED * RATE), IMAGE_EVERY))
    assert len(robot.out["trav"]) == len(robot.out["conf"]) == n_images
    assert robot.wvn.stats.images_processed == n_images
    for k, msg in enumerate(robot.out["trav"]):
        t = k * IMAGE_EVERY / RATE
        assert msg.header.frame_id == "camera"
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (
            header(t, "").stamp.sec,
            header(t, "").stamp.nanosec,
        )
        assert (msg.encoding, msg.height, msg.width) == ("32FC1", H, W)
        trav = image_array(msg)
        assert trav.dtype == np.float32 and np.all((trav >= 0) & (trav <= 1))
    conf, mask = robot.out["conf"][-1], robot.out["mask"][-1]
    assert conf.header == robot.out["trav"][-1].header == mask.header
    assert (mask.encoding, mask.height, mask.width) == ("mono8", H, W)
    assert set(np.unique(image_array(mask))) <= {0, 255}
    assert len(robot.out["score"]) == robot.wvn.stats.odometry_processed
    assert all(0.0 <= s.data <= 1.0 for s in robot.out["score"])
    assert robot.wvn.stats.dropped == {}
    assert len(robot.wvn.pipeline.mission_graph) >= 5


def test_malformed_images_are_dropped_and_the_node_keeps_publishing(robot: Robot) -> None:
    t = 100 / RATE
    robot.publish_odometry(t, SPEED * t)
    rgb = render(SPEED * t, seed=1)
    n = len(robot.out["trav"])
    bad_encoding = image_msg(t, rgb)
    bad_encoding.encoding = "yuv422"
    robot.publish_image(bad_encoding)
    robot.publish_image(image_msg(t, rgb[: H // 2]))  # not the camera info's size
    assert robot.wvn.stats.dropped == {"image": 2}
    assert len(robot.out["trav"]) == n
    robot.publish_image(image_msg(t, rgb, encoding="bgr8"))
    assert len(robot.out["trav"]) == n + 1
    assert robot.out["trav"][-1].header.stamp.sec == int(t)


def test_a_nan_pose_is_dropped(robot: Robot) -> None:
    processed = robot.wvn.stats.odometry_processed
    odom = Odometry(header=header(101 / RATE, "world"))
    odom.pose.pose.position.x = float("nan")
    odom.pose.pose.orientation.w = 1.0
    robot.pub_odom.publish(odom)
    robot.spin_until(lambda: robot.wvn.stats.dropped.get("odometry", 0) == 1, "the drop")
    robot.publish_odometry(102 / RATE, SPEED * 102 / RATE)
    assert robot.wvn.stats.odometry_processed == processed + 1


def test_only_the_newest_waiting_image_is_processed(robot: Robot) -> None:
    stats, n = robot.wvn.stats, len(robot.out["trav"])
    received, stale = stats.images_received, stats.images_dropped_stale
    stamps = [103 / RATE, 104 / RATE, 105 / RATE]
    with robot.wvn._pipe_lock:  # inference busy: images pile up
        for k, t in enumerate(stamps, start=received + 1):
            robot.pub_image.publish(image_msg(t, render(SPEED * t, seed=3)))
            robot.spin_until(lambda k=k: stats.images_received == k, f"image at t={t}")
    robot.spin_until(
        lambda: len(robot.out["trav"]) - n + stats.images_dropped_stale - stale == 3, "outputs"
    )
    assert stats.images_dropped_stale - stale >= 1
    last = robot.out["trav"][-1].header.stamp
    assert (last.sec, last.nanosec) == (5, 250_000_000)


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


def test_save_then_load_into_a_fresh_node_predicts_the_same(
    robot: Robot, context: Any, files: tuple[Path, Path]
) -> None:
    assert robot.call(SetBool, "set_learning", SetBool.Request(data=False)).success
    t = 110 / RATE
    probe = image_msg(t, render(1.0, seed=5))
    robot.publish_odometry(t, SPEED * t)
    robot.publish_image(probe)
    before = image_array(robot.out["trav"][-1])
    res = robot.call(Trigger, "save_checkpoint", Trigger.Request())
    assert res.success, res.message
    assert files[1].is_file()
    robot.close()

    fresh = Robot(context, make_node(context, files[0], files[1], learn=False), "robot2")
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


def test_an_unknown_config_key_is_rejected_with_its_name(context: Any, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("graph:\n  d_miss: 0.3\n")
    with pytest.raises(ConfigError, match="d_miss"):
        make_node(context, bad, tmp_path / "x.pt")


def test_reset_forgets_the_mission(context: Any, files: tuple[Path, Path]) -> None:
    r = Robot(context, make_node(context, files[0], files[1], learn=False), "robot3")
    try:
        r.walk(12)
        assert len(r.wvn.pipeline.mission_graph) > 0
        assert r.call(Trigger, "reset", Trigger.Request()).success
        assert len(r.wvn.pipeline.mission_graph) == 0
        r.walk(4)  # the clock restarts: the same stamps are accepted again
        assert r.wvn.stats.dropped == {}
    finally:
        r.close()


def test_main_exits_2_on_a_bad_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from wvn.ros.main import main

    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN_ID))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    bad = tmp_path / "bad.yaml"
    bad.write_text("topics:\n  imagee: /x\n")
    assert main(["wvn-ros2", "--ros-args", "-p", f"config:={bad}"]) == 2
