"""Latency and throughput of the ``wvn-ros2`` node with real rclpy (docs/ROS2.md, "Numbers").

The node runs in its own process (``python -m wvn.ros`` with a ``--params-file``), as on a
robot, on a private ``ROS_DOMAIN_ID`` limited to localhost. This process plays either a robot
walking along a path in a small analytic world (odometry and command at 20 Hz, images at
``--rate``), or, with ``--bag``, a log recorded in a simulated world (``wvn record``) at its real
rate (camera info, images, odometry, command, with the log's stamps; the camera extrinsic from
its static transform). The latency of an image is the time from its publication here to the
arrival of its traversability image (transport both ways, decoding, waiting for the worker,
inference, encoding); its latency from the stamp also counts any delay in publishing it after
the moment its stamp stands for (playback falling behind). Throughput: traversability images
received per second; the learning steps per second and the node's own receive-to-publish
latency come from its diagnostics topic.

Usage:
    python benchmarks/ros_latency.py [--preset realtime] [--rate 10] [--duration 20]
        [--size 360 480] [--bag BAG] [--no-learn] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo as CameraInfoMsg
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from wvn.config import PRESETS, TopicsConfig, load_config_dict, merge_dicts
from wvn.geometry import CameraInfo
from wvn.io.bag import read_log
from wvn.io.messages import (
    CameraInfoEvent,
    CommandEvent,
    ImageEvent,
    OdometryEvent,
    TransformEvent,
    pose_to_ros,
)

T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.4], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
SPEED, ODOM_RATE = 0.5, 20.0
TOPICS = {
    "image": "/bench/image",
    "camera_info": "/bench/camera_info",
    "odometry": "/bench/odom",
    "command": "/bench/cmd_vel",
    "traversability": "/bench/traversability",
    "diagnostics": "/bench/diagnostics",
}


def render(camera: CameraInfo, x: float, rng: np.random.Generator) -> np.ndarray:
    """RGB view from the base at ``(x, 0)``: a brown path ``|y| < 0.6`` m in grass, red sky."""
    h, w = camera.height, camera.width
    T = camera.T_base_cam.copy()
    T[0, 3] += x
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    K = camera.K
    rays = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)])
    rays_w = np.moveaxis(rays, 0, -1) @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -T[2, 3] / rays_w[..., 2]
    ground = (s > 0) & (s < 15.0)
    hit_y = T[1, 3] + s * rays_w[..., 1]
    img = np.empty((h, w, 3))
    img[...] = (170, 40, 40)
    img[ground] = (60, 150, 50)
    img[ground & (np.abs(hit_y) < 0.6)] = (150, 110, 70)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def header(t: float, frame: str) -> Header:
    h = Header(frame_id=frame)
    ns = round(t * 1e9)
    h.stamp.sec, h.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
    return h


def key(h: Header) -> tuple[int, int]:
    return int(h.stamp.sec), int(h.stamp.nanosec)


class Driver(Node):
    """Publishes the walk and records the node's traversability images and diagnostics."""

    def __init__(self, context: Any) -> None:
        super().__init__("wvn_bench_driver", context=context)
        qos = qos_profile_sensor_data
        self.pub_image = self.create_publisher(Image, TOPICS["image"], qos)
        self.pub_info = self.create_publisher(CameraInfoMsg, TOPICS["camera_info"], qos)
        self.pub_odom = self.create_publisher(Odometry, TOPICS["odometry"], qos)
        self.pub_cmd = self.create_publisher(TwistStamped, TOPICS["command"], qos)
        self.sent: dict[tuple[int, int], float] = {}
        self.due: dict[tuple[int, int], float] = {}
        self.latencies: list[float] = []
        self.stamp_latencies: list[float] = []
        self.arrivals: list[float] = []
        self.diagnostics: dict[str, str] = {}
        self.lock = threading.Lock()
        self.create_subscription(Image, TOPICS["traversability"], self._on_trav, 50)
        self.create_subscription(DiagnosticArray, TOPICS["diagnostics"], self._on_diag, 10)

    def _on_trav(self, msg: Image) -> None:
        now = time.monotonic()
        with self.lock:
            sent = self.sent.get(key(msg.header))
            if sent is not None:
                self.latencies.append(now - sent)
                self.stamp_latencies.append(now - self.due[key(msg.header)])
                self.arrivals.append(now)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics = {kv.key: kv.value for kv in msg.status[0].values}

    def ready(self) -> bool:
        pubs = (self.pub_image, self.pub_info, self.pub_odom, self.pub_cmd)
        return all(p.get_subscription_count() > 0 for p in pubs) and (
            self.count_publishers(TOPICS["traversability"]) > 0
        )

    def command(self, t: float, twist: np.ndarray) -> None:
        cmd = TwistStamped(header=header(t, "base"))
        tw = cmd.twist
        tw.linear.x, tw.linear.y, tw.linear.z = (float(v) for v in twist[:3])
        tw.angular.x, tw.angular.y, tw.angular.z = (float(v) for v in twist[3:])
        self.pub_cmd.publish(cmd)

    def odometry(self, t: float, T: np.ndarray, twist: np.ndarray) -> None:
        odom = Odometry(header=header(t, "world"), child_frame_id="base")
        p, q = pose_to_ros(T)
        pose = odom.pose.pose
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        o = pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        tw = odom.twist.twist
        tw.linear.x, tw.linear.y, tw.linear.z = (float(v) for v in twist[:3])
        tw.angular.x, tw.angular.y, tw.angular.z = (float(v) for v in twist[3:])
        self.pub_odom.publish(odom)

    def camera_info(self, t: float, K: np.ndarray, height: int, width: int) -> None:
        info = CameraInfoMsg(header=header(t, "camera"), height=height, width=width)
        info.k = [float(v) for v in K.reshape(-1)]
        self.pub_info.publish(info)

    def image(self, t: float, rgb: np.ndarray, due: float | None = None) -> None:
        """Publish an image stamped ``t``; ``due``: the monotonic time its stamp stands for (when
        the camera took it, under real-rate playback), default now."""
        h = header(t, "camera")
        hh, ww = rgb.shape[:2]
        msg = Image(header=h, height=hh, width=ww, encoding="rgb8", step=3 * ww, data=rgb.tobytes())
        with self.lock:
            self.sent[key(h)] = now = time.monotonic()
            self.due[key(h)] = now if due is None else due
        self.pub_image.publish(msg)


Step = tuple[float, str, Any]
"""A playback step: time since the start (s), what to publish, its event."""


def walk_steps(args: argparse.Namespace, camera: CameraInfo) -> list[Step]:
    """The analytic walk: odometry and command at 20 Hz, an image every ``1 / rate`` s."""
    rng = np.random.default_rng(0)
    frames = [render(camera, 0.0, rng) for _ in range(8)]  # noise varies, scene moves slowly
    twist = np.array([SPEED, 0, 0, 0, 0, 0], dtype=np.float64)
    every = max(1, round(ODOM_RATE / args.rate))
    steps: list[Step] = []
    for k in range(int((args.warmup + args.duration) * ODOM_RATE)):
        t = k / ODOM_RATE
        T = np.eye(4)
        T[0, 3] = SPEED * t
        steps += [
            (t, "command", CommandEvent(t, twist)),
            (t, "odometry", OdometryEvent(t, T, twist)),
        ]
        if k % every == 0:
            info = CameraInfoEvent(t, camera.K, camera.height, camera.width, "camera")
            steps += [
                (t, "camera_info", info),
                (t, "image", ImageEvent(t, frames[k % 8], "camera")),
            ]
    return steps


BAG_EVENTS = {CameraInfoEvent: "camera_info", ImageEvent: "image", OdometryEvent: "odometry",
              CommandEvent: "command"}  # fmt: skip


def bag_steps(path: Path, limit: float) -> tuple[list[Step], np.ndarray]:
    """The log's events up to ``limit`` s after its first, and its camera extrinsic."""
    steps: list[Step] = []
    T_base_cam = T_BASE_CAM
    t0: float | None = None
    topics = TopicsConfig()
    for ev in read_log(path, topics):
        if isinstance(ev, TransformEvent):
            if (ev.parent, ev.child) == (topics.base_frame, topics.camera_frame):
                T_base_cam = ev.T
            continue
        kind = BAG_EVENTS.get(type(ev))
        if kind is None:
            continue
        t0 = ev.t if t0 is None else t0
        if ev.t - t0 > limit:
            break
        steps.append((ev.t - t0, kind, ev))
    return steps, T_base_cam


def play(driver: Driver, step: Step, t0: float | None = None) -> None:
    """Publish one playback step; ``t0``: the monotonic start of the playback (images then
    carry the time their stamp was due, for the latency from the stamp)."""
    offset, kind, ev = step
    if kind == "command":
        driver.command(ev.t, ev.twist)
    elif kind == "odometry":
        driver.odometry(ev.t, ev.T_world_base, ev.twist)
    elif kind == "camera_info":
        driver.camera_info(ev.t, ev.K, ev.height, ev.width)
    else:
        driver.image(ev.t, ev.image, None if t0 is None else t0 + offset)


def write_params(path: Path, preset: str, learn: bool, T_base_cam: np.ndarray) -> None:
    """A ``--params-file`` with the preset's sections, the topics and the camera mounting."""
    extra = {"topics": TOPICS, "camera": {"T_base_cam": T_base_cam.reshape(-1).tolist()}}
    cfg = merge_dicts(PRESETS[preset], extra)
    load_config_dict(cfg)  # checked here: the node would stop on the same error
    path.write_text(yaml.safe_dump({"wvn_bench": {"ros__parameters": {"learn": learn, **cfg}}}))


def start_node(params: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "wvn.ros", "--ros-args", "--params-file", str(params),
           "-r", "__node:=wvn_bench"]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def run(args: argparse.Namespace) -> dict[str, Any]:
    domain = int(os.environ.get("WVN_BENCH_ROS_DOMAIN_ID", 100 + os.getpid() % 50))
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if args.bag is not None:
        steps, T_base_cam = bag_steps(args.bag, args.warmup + args.duration)
    else:
        camera = CameraInfo.from_fov(args.size[0], args.size[1], 90.0, T_BASE_CAM)
        steps, T_base_cam = walk_steps(args, camera), T_BASE_CAM
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "params.yaml"
        write_params(params, args.preset, not args.no_learn, T_base_cam)
        proc = start_node(params, env)
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx, domain_id=domain)
        driver = Driver(ctx)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(driver)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            return measure(args, driver, proc, steps)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
            executor.shutdown()
            driver.destroy_node()
            rclpy.shutdown(context=ctx)


def _ms(stat: Any, seconds: np.ndarray) -> float | None:
    """``stat`` of ``seconds`` in ms (1 decimal), ``None`` when empty."""
    return round(float(stat(seconds)) * 1e3, 1) if seconds.size else None


def wait_ready(driver: Driver, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 120.0
    while not driver.ready():
        if proc.poll() is not None:
            err = proc.stderr.read().decode() if proc.stderr else ""
            raise SystemExit(f"the node exited with status {proc.returncode}: {err[-2000:]}")
        if time.monotonic() > deadline:
            raise SystemExit("the node did not come up within 120 s")
        time.sleep(0.05)


def measure(
    args: argparse.Namespace, driver: Driver, proc: subprocess.Popen[bytes], steps: list[Step]
) -> dict[str, Any]:
    wait_ready(driver, proc)
    t0 = time.monotonic()
    n_images = n_warm = 0
    for step in steps:
        time.sleep(max(0.0, t0 + step[0] - time.monotonic()))
        play(driver, step, t0)
        if step[1] == "image":
            n_images += 1
            n_warm += step[0] < args.warmup
    time.sleep(2.0)  # the last predictions and one more diagnostics message
    elapsed = time.monotonic() - t0
    with driver.lock:
        lat = np.array(driver.latencies, dtype=np.float64)
        from_stamp = np.array(driver.stamp_latencies, dtype=np.float64)
        arrivals = np.array(driver.arrivals, dtype=np.float64)
        diag = dict(driver.diagnostics)
    warm = np.searchsorted(arrivals, t0 + args.warmup)  # predictions after the warm-up
    keep, window, stamped = lat[warm:], arrivals[warm:], from_stamp[warm:]
    rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
    return {
        "source": str(args.bag) if args.bag else f"analytic walk {args.size[0]}x{args.size[1]}",
        "preset": args.preset,
        "input_rate_hz": round((n_images - n_warm) / args.duration, 2),
        "duration_s": args.duration,
        "learning": not args.no_learn,
        "images_published": n_images,
        "predictions_received": int(lat.size),
        "output_rate_hz": round(rate, 2),
        "latency_ms_median": round(float(np.median(keep)) * 1e3, 1) if keep.size else None,
        "latency_ms_p95": round(float(np.percentile(keep, 95)) * 1e3, 1) if keep.size else None,
        "latency_ms_max": round(float(keep.max()) * 1e3, 1) if keep.size else None,
        "stamp_latency_ms_median": _ms(np.median, stamped),
        "stamp_latency_ms_p95": _ms(lambda x: np.percentile(x, 95), stamped),
        "node_latency_ms_median": _float(diag.get("latency_ms_median")),
        "node_images_processed": _int(diag.get("images_processed")),
        "node_images_dropped_stale": _int(diag.get("images_dropped_stale")),
        "learning_steps": _int(diag.get("learning_steps")),
        "learning_steps_per_s": round((_int(diag.get("learning_steps")) or 0) / elapsed, 2),
        "threshold": _float(diag.get("threshold")),
        "cpu_count": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def _float(v: str | None) -> float | None:
    return None if v is None else float(v)


def _int(v: str | None) -> int | None:
    return None if v is None else int(v)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--preset", default="realtime", choices=sorted(PRESETS))
    p.add_argument("--rate", type=float, default=10.0, help="image rate, Hz")
    p.add_argument("--duration", type=float, default=20.0, help="measured seconds")
    p.add_argument("--warmup", type=float, default=3.0, help="seconds before measuring")
    p.add_argument("--size", type=int, nargs=2, default=(360, 480), metavar=("H", "W"))
    p.add_argument("--bag", type=Path, help="replay this log (wvn record) at its real rate")
    p.add_argument("--no-learn", action="store_true", help="inference only")
    p.add_argument("--json", type=Path, help="also write the numbers to this file")
    args = p.parse_args()
    result = run(args)
    for key, value in result.items():
        print(f"{key:28s} {value}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
