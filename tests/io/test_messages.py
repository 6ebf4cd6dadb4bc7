"""Conversions between numpy records and ROS messages (no bag files involved)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from wvn.errors import InputError
from wvn.io.messages import (
    CommandEvent,
    ImageEvent,
    TransformEvent,
    camera_info_from_msg,
    camera_info_msg,
    compressed_image_msg,
    events_from_msg,
    image_from_msg,
    image_msg,
    mask_from_msg,
    mask_msg,
    normalize_msgtype,
    ns_to_seconds,
    odometry_from_msg,
    odometry_msg,
    pose_from_ros,
    pose_to_ros,
    seconds_to_ns,
    stamp_ns,
    tf_message,
    transforms_from_msg,
    twist_from_msg,
    twist_stamped_msg,
)

ROS2 = get_typestore(Stores.ROS2_JAZZY)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"


def rgb_image(h: int = 12, w: int = 16, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def random_pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3) * 10
    return T


def raw_image(encoding: str, pixels: np.ndarray, pad: int = 0) -> Any:
    """A sensor_msgs/Image with ``pad`` junk bytes at the end of each row."""
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    padded = np.concatenate([rows, np.full((h, pad), 77, np.uint8)], axis=1)
    base = image_msg(ROS2, 1.0, np.zeros((8, 8, 3), np.uint8), "cam")
    cls = ROS2.types[IMAGE]
    return cls(
        header=base.header,
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=padded.shape[1],
        data=padded.reshape(-1),
    )


def roundtrip(msg: Any, msgtype: str) -> Any:
    return ROS2.deserialize_cdr(ROS2.serialize_cdr(msg, msgtype), msgtype)


# -------------------------------------------------------------------------------------- time
@pytest.mark.parametrize("t", [0.0, 0.3, 1.1, 12.000000001, 1_700_000_000.25])
def test_seconds_ns_roundtrip_is_exact(t: float) -> None:
    ns = seconds_to_ns(t)
    assert ns_to_seconds(ns) == t
    assert seconds_to_ns(0.3) == 300_000_000
    assert seconds_to_ns(12.000000001) == 12_000_000_001


@pytest.mark.parametrize(
    ("t", "match"), [(-0.5, ">= 0"), (float("nan"), "finite"), (3e9, "2\\*\\*31")]
)
def test_seconds_to_ns_rejects_bad_times(t: float, match: str) -> None:
    with pytest.raises(InputError, match=match):
        seconds_to_ns(t)


def test_stamp_of_header_and_headerless_messages() -> None:
    msg = twist_stamped_msg(ROS2, 3.000000007, np.zeros(6), "base")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 7)
    assert stamp_ns(msg) == 3_000_000_007
    assert stamp_ns(msg.twist) == 0
    assert normalize_msgtype("sensor_msgs/Image") == IMAGE
    assert normalize_msgtype(IMAGE) == IMAGE


# -------------------------------------------------------------------------------------- poses
@pytest.mark.parametrize("seed", range(5))
def test_pose_roundtrip(seed: int) -> None:
    T = random_pose(seed)
    p, q = pose_to_ros(T)
    assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_array_equal(p, T[:3, 3])
    np.testing.assert_allclose(pose_from_ros(p, q), T, atol=1e-12)


def test_pose_from_unnormalised_quaternion_and_zero_quaternion() -> None:
    half = np.sqrt(0.5)
    T = pose_from_ros([1, 2, 3], [0, 0, 2 * half, 2 * half])  # 90 deg about z, norm 2
    np.testing.assert_allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    with pytest.raises(InputError, match="non-zero quaternion"):
        pose_from_ros([0, 0, 0], [0, 0, 0, 0])


def test_pose_to_ros_rejects_non_rigid() -> None:
    with pytest.raises(InputError, match="orthonormal"):
        pose_to_ros(np.diag([2.0, 1.0, 1.0, 1.0]), "T_world_base")


# ------------------------------------------------------------------------------------- images
@pytest.mark.parametrize("pad", [0, 5])
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_raw_colour_encodings_decode_to_rgb(encoding: str, pad: int) -> None:
    rgb = rgb_image()
    alpha = np.full((*rgb.shape[:2], 1), 200, np.uint8)
    pixels = {
        "rgb8": rgb,
        "bgr8": rgb[:, :, ::-1],
        "rgba8": np.concatenate([rgb, alpha], axis=2),
        "bgra8": np.concatenate([rgb[:, :, ::-1], alpha], axis=2),
    }[encoding]
    msg = roundtrip(raw_image(encoding, np.ascontiguousarray(pixels), pad), IMAGE)
    out = image_from_msg(msg, IMAGE)
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, rgb)


def test_mono8_decodes_to_grey_rgb() -> None:
    grey = rgb_image()[:, :, 0]
    out = image_from_msg(raw_image("mono8", grey, pad=3), IMAGE)
    np.testing.assert_array_equal(out, np.stack([grey] * 3, axis=2))


def test_image_msg_is_rgb8_and_roundtrips() -> None:
    rgb = rgb_image(10, 9)
    msg = roundtrip(image_msg(ROS2, 2.5, rgb, "camera"), IMAGE)
    assert (msg.encoding, msg.height, msg.width, msg.step) == ("rgb8", 10, 9, 27)
    assert msg.header.frame_id == "camera"
    np.testing.assert_array_equal(image_from_msg(msg, IMAGE), rgb)


def test_unknown_encoding_names_it() -> None:
    msg = raw_image("yuv422", rgb_image()[:, :, :2])
    with pytest.raises(InputError, match="unsupported image encoding 'yuv422'"):
        image_from_msg(msg, IMAGE)


def test_truncated_raw_image_is_rejected() -> None:
    msg = raw_image("rgb8", rgb_image())
    msg.data = msg.data[:-1]
    with pytest.raises(InputError, match="bytes"):
        image_from_msg(msg, IMAGE)


def test_png_roundtrip_is_exact_and_jpeg_close() -> None:
    rgb = rgb_image()
    png = roundtrip(compressed_image_msg(ROS2, 1.0, rgb, "camera", "png"), COMPRESSED)
    assert png.format == "rgb8; png compressed bgr8"
    np.testing.assert_array_equal(image_from_msg(png, COMPRESSED), rgb)

    yy, xx = np.mgrid[0:24, 0:32]
    smooth = np.stack([xx * 8, yy * 10, 128 + 0 * xx], axis=2).astype(np.uint8)
    jpg = compressed_image_msg(ROS2, 1.0, smooth, "camera", "jpeg", quality=95)
    assert jpg.format == "rgb8; jpeg compressed bgr8"
    out = image_from_msg(jpg, COMPRESSED)
    assert out.shape == smooth.shape
    assert np.abs(out.astype(int) - smooth).mean() < 3.0


def test_compressed_rgb8_bytes_are_not_swapped() -> None:
    rgb = rgb_image()
    _, buf = cv2.imencode(".png", rgb)  # the RGB bytes stored as they are
    msg = compressed_image_msg(ROS2, 1.0, rgb, "camera", "png")
    msg.format, msg.data = "rgb8; png compressed rgb8", buf.reshape(-1)
    np.testing.assert_array_equal(image_from_msg(msg, COMPRESSED), rgb)


def test_corrupt_and_unsupported_compressed_images() -> None:
    msg = compressed_image_msg(ROS2, 1.0, rgb_image(), "camera", "jpeg")
    msg.data = np.random.default_rng(1).integers(0, 256, 64, dtype=np.uint8)
    with pytest.raises(InputError, match="corrupt compressed image"):
        image_from_msg(msg, COMPRESSED)
    msg.format = "16UC1; compressedDepth rvl"
    with pytest.raises(InputError, match="unsupported compressed image format"):
        image_from_msg(msg, COMPRESSED)


def test_mask_roundtrip_and_encoding_check() -> None:
    mask = np.array([[0, 128, 255], [255, 255, 0]], np.uint8)
    msg = roundtrip(mask_msg(ROS2, 1.0, mask, "camera"), IMAGE)
    assert msg.encoding == "mono8"
    np.testing.assert_array_equal(mask_from_msg(msg), mask)
    with pytest.raises(InputError, match="uint8"):
        mask_msg(ROS2, 1.0, mask.astype(np.float32), "camera")
    with pytest.raises(InputError, match="ground-truth encoding 'rgb8'"):
        mask_from_msg(image_msg(ROS2, 1.0, rgb_image(), "camera"))


# ------------------------------------------------------------------------- geometry messages
@pytest.mark.parametrize("ts", [ROS2, ROS1], ids=["ros2", "ros1"])
def test_camera_info_roundtrip_both_ros_versions(ts: object) -> None:
    K = np.array([[400.0, 0.0, 160.5], [0.0, 410.0, 120.25], [0.0, 0.0, 1.0]])
    msg = camera_info_msg(ts, 1.0, K, 240, 320, "camera")
    K2, h, w = camera_info_from_msg(msg)
    np.testing.assert_array_equal(K2, K)
    assert (h, w) == (240, 320)
    with pytest.raises(InputError, match="positive"):
        camera_info_msg(ts, 1.0, K, 0, 320, "camera")


def test_odometry_roundtrip() -> None:
    T, twist = random_pose(3), np.array([0.5, -0.1, 0.02, 0.01, -0.03, 0.4])
    msg = roundtrip(odometry_msg(ROS2, 4.0, T, twist, "world", "base"), "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("world", "base")
    T2, twist2 = odometry_from_msg(msg)
    np.testing.assert_allclose(T2, T, atol=1e-12)
    np.testing.assert_array_equal(twist2, twist)
    with pytest.raises(InputError, match="twist must have 6 values"):
        odometry_msg(ROS2, 4.0, T, twist[:3], "world", "base")


def test_tf_message_roundtrip_and_frame_check() -> None:
    T = random_pose(4)
    msg = roundtrip(tf_message(ROS2, 0.5, "base", "camera", T), "tf2_msgs/msg/TFMessage")
    [(ns, parent, child, T2)] = transforms_from_msg(msg)
    assert (ns, parent, child) == (500_000_000, "base", "camera")
    np.testing.assert_allclose(T2, T, atol=1e-12)
    with pytest.raises(InputError, match="two different frame ids"):
        tf_message(ROS2, 0.5, "base", "base", T)


# ------------------------------------------------------------------------------------ events
def test_events_from_msg_stamps_and_types() -> None:
    twist = np.arange(6, dtype=float)
    stamped = twist_stamped_msg(ROS2, 2.0, twist, "base")
    [ev] = events_from_msg("command", "geometry_msgs/TwistStamped", stamped, 9_000_000_000)
    assert isinstance(ev, CommandEvent) and ev.t == 2.0
    np.testing.assert_array_equal(ev.twist, twist)
    # an unstamped Twist takes the log time
    [ev] = events_from_msg("command", "geometry_msgs/msg/Twist", stamped.twist, 9_000_000_000)
    assert ev.t == 9.0
    np.testing.assert_array_equal(twist_from_msg(stamped.twist), twist)
    # a zero-stamped static transform takes the log time too
    tf = tf_message(ROS2, 0.0, "base", "camera", np.eye(4))
    [tev] = events_from_msg("tf_static", "tf2_msgs/msg/TFMessage", tf, 1_500_000_000)
    assert isinstance(tev, TransformEvent) and (tev.t, tev.parent, tev.child) == (
        1.5,
        "base",
        "camera",
    )
    [iev] = events_from_msg("image", IMAGE, image_msg(ROS2, 1.0, rgb_image(), "cam0"), 0)
    assert isinstance(iev, ImageEvent) and iev.frame_id == "cam0"
    with pytest.raises(InputError, match="odometry topic must carry nav_msgs/msg/Odometry"):
        events_from_msg("odometry", "geometry_msgs/msg/TwistStamped", stamped, 0)
