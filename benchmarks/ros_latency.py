"""Latency and throughput of the ``wvn-ros2`` node with real rclpy (docs/ROS2.md, "Numbers").

The node runs in its own process (``python -m wvn.ros`` with a ``--params-file``), as on a
robot; this process plays a robot walking along a path in a small analytic world (odometry and
command at 20 Hz, images at ``--rate``), on a private ``ROS_DOMAIN_ID`` limited to localhost.
Each image is stamped with the wall clock when it is published, so the latency is the time from
the image's stamp to the arrival of its traversability image here (transport both ways,
decoding, inference, encoding). Throughput: traversability images received per second; the
learning steps per second and the node's own receive-to-publish latency come from its
diagnostics topic.

Usage:
    python benchmarks/ros_latency.py [--preset realtime] [--rate 10] [--duration 20]
        [--size 360 480] [--no-learn] [--json out.json]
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

from wvn.config import PRESETS, load_config_dict, merge_dicts
from wvn.geometry import CameraInfo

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


def stamp_now() -> Header:
    h = Header(frame_id="camera")
    ns = time.time_ns()
    h.stamp.sec, h.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
    return h


def seconds(h: Header) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


class Driver(Node):
    """Publishes the walk and records the node's traversability images and diagnostics."""

    def __init__(self, context: Any, camera: CameraInfo) -> None:
        super().__init__("wvn_bench_driver", context=context)
        qos = qos_profile_sensor_data
        self.camera = camera
        self.pub_image = self.create_publisher(Image, TOPICS["image"], qos)
        self.pub_info = self.create_publisher(CameraInfoMsg, TOPICS["camera_info"], qos)
        self.pub_odom = self.create_publisher(Odometry, TOPICS["odometry"], qos)
        self.pub_cmd = self.create_publisher(TwistStamped, TOPICS["command"], qos)
        self.latencies: list[float] = []
        self.arrivals: list[float] = []
        self.diagnostics: dict[str, str] = {}
        self.lock = threading.Lock()
        self.create_subscription(Image, TOPICS["traversability"], self._on_trav, 50)
        self.create_subscription(DiagnosticArray, TOPICS["diagnostics"], self._on_diag, 10)

    def _on_trav(self, msg: Image) -> None:
        now = time.time()
        with self.lock:
            self.latencies.append(now - seconds(msg.header))
            self.arrivals.append(now)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics = {kv.key: kv.value for kv in msg.status[0].values}

    def ready(self) -> bool:
        pubs = (self.pub_image, self.pub_info, self.pub_odom, self.pub_cmd)
        return all(p.get_subscription_count() > 0 for p in pubs) and (
            self.count_publishers(TOPICS["traversability"]) > 0
        )

    def odometry(self, t: float) -> None:
        h = stamp_now()
        h.frame_id = "base"
        cmd = TwistStamped(header=h)
        cmd.twist.linear.x = SPEED
        self.pub_cmd.publish(cmd)
        odom = Odometry(header=h, child_frame_id="base")
        odom.header.frame_id = "world"
        odom.pose.pose.position.x = SPEED * t
        odom.pose.pose.orientation.w = 1.0
        odom.twist.twist.linear.x = SPEED
        self.pub_odom.publish(odom)

    def image(self, rgb: np.ndarray) -> None:
        h = stamp_now()
        info = CameraInfoMsg(header=h, height=self.camera.height, width=self.camera.width)
        info.k = self.camera.K.reshape(-1).tolist()
        self.pub_info.publish(info)
        hh, ww = rgb.shape[:2]
        self.pub_image.publish(
            Image(header=h, height=hh, width=ww, encoding="rgb8", step=3 * ww, data=rgb.tobytes())
        )


def write_params(path: Path, preset: str, learn: bool) -> None:
    """A ``--params-file`` with the preset's sections, the topics and the camera mounting."""
    extra = {"topics": TOPICS, "camera": {"T_base_cam": T_BASE_CAM.reshape(-1).tolist()}}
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
    camera = CameraInfo.from_fov(args.size[0], args.size[1], 90.0, T_BASE_CAM)
    rng = np.random.default_rng(0)
    frames = [render(camera, 0.0, rng) for _ in range(8)]  # noise varies, scene moves slowly
    with tempfile.TemporaryDirectory() as tmp:
        params = Path(tmp) / "params.yaml"
        write_params(params, args.preset, not args.no_learn)
        proc = start_node(params, env)
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx, domain_id=domain)
        driver = Driver(ctx, camera)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(driver)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        try:
            return measure(args, driver, proc, frames)
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
            executor.shutdown()
            driver.destroy_node()
            rclpy.shutdown(context=ctx)


def measure(
    args: argparse.Namespace, driver: Driver, proc: subprocess.Popen[bytes], frames: list[Any]
) -> dict[str, Any]:
    deadline = time.monotonic() + 120.0
    while not driver.ready():
        if proc.poll() is not None:
            err = proc.stderr.read().decode() if proc.stderr else ""
            raise SystemExit(f"the node exited with status {proc.returncode}: {err[-2000:]}")
        if time.monotonic() > deadline:
            raise SystemExit("the node did not come up within 120 s")
        time.sleep(0.05)
    t_walk, period, every = 0.0, 1.0 / ODOM_RATE, max(1, round(ODOM_RATE / args.rate))
    warmup_end = args.warmup
    n_images = n_warm = 0
    t0 = time.monotonic()
    k = 0
    while t_walk < args.warmup + args.duration:
        driver.odometry(t_walk)
        if k % every == 0:
            driver.image(frames[k % len(frames)])
            n_images += 1
            if t_walk < warmup_end:
                n_warm += 1
        k += 1
        t_walk = k * period
        time.sleep(max(0.0, t0 + t_walk - time.monotonic()))
    time.sleep(2.0)  # the last predictions and one more diagnostics message
    with driver.lock:
        lat = np.array(driver.latencies, dtype=np.float64)
        arrivals = np.array(driver.arrivals, dtype=np.float64)
        diag = dict(driver.diagnostics)
    keep = lat[n_warm:] if lat.size > n_warm else lat
    window = arrivals[n_warm:] if arrivals.size > n_warm + 1 else arrivals
    rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
    return {
        "preset": args.preset,
        "image_size": list(args.size),
        "input_rate_hz": args.rate,
        "duration_s": args.duration,
        "learning": not args.no_learn,
        "images_published": n_images,
        "predictions_received": int(lat.size),
        "output_rate_hz": round(rate, 2),
        "latency_ms_median": round(float(np.median(keep)) * 1e3, 1) if keep.size else None,
        "latency_ms_p95": round(float(np.percentile(keep, 95)) * 1e3, 1) if keep.size else None,
        "latency_ms_max": round(float(keep.max()) * 1e3, 1) if keep.size else None,
        "node_latency_ms_median": _float(diag.get("latency_ms_median")),
        "node_images_dropped_stale": _int(diag.get("images_dropped_stale")),
        "learning_steps": _int(diag.get("learning_steps")),
        "learning_steps_per_s": _float(diag.get("learning_steps_per_s")),
        "threshold": _float(diag.get("threshold")),
        "cpu_count": os.cpu_count(),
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
