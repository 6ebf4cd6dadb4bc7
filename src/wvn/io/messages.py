"""Conversions between wvn records (numpy arrays, events) and standard ROS messages.

Builders (``*_msg``) take a ``rosbags`` typestore, so the same code makes ROS 2 (CDR) and ROS 1
messages; decoders (``*_from_msg``) only read the standard field names, so they accept messages
deserialised by ``rosbags`` from any bag and live ``rclpy`` messages alike.

Conventions (see ``docs/LOG_FORMAT.md``): images are ``(H, W, 3)`` uint8 RGB; ``nav_msgs/Odometry``
carries ``T_world_base`` (header frame = world, child frame = base) and the measured twist in the
base frame; twists are ``(6,)`` ``(vx, vy, vz, wx, wy, wz)``; ``tf2_msgs/TFMessage`` transforms
are ``T_parent_child``; ground truth is a mono8 image, 255 traversable, 0 untraversable,
128 unknown.

Example:
    >>> from rosbags.typesys import Stores, get_typestore
    >>> ts = get_typestore(Stores.ROS2_JAZZY)
    >>> msg = twist_stamped_msg(ts, 1.5, [0.3, 0, 0, 0, 0, 0.1], "base")
    >>> twist_from_msg(msg)[[0, 5]].tolist(), stamp_ns(msg)
    ([0.3, 0.1], 1500000000)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from wvn.errors import InputError
from wvn.geometry import check_image, check_pose, check_vector

__all__ = [
    "ACCEPTED",
    "IMAGE_ENCODINGS",
    "MSGTYPES",
    "CameraInfoEvent",
    "CommandEvent",
    "Event",
    "GroundTruthEvent",
    "ImageEvent",
    "OdometryEvent",
    "Role",
    "TransformEvent",
    "camera_info_from_msg",
    "camera_info_msg",
    "compressed_image_msg",
    "compressed_image_size",
    "events_from_msg",
    "image_from_msg",
    "image_msg",
    "mask_from_msg",
    "mask_msg",
    "normalize_msgtype",
    "ns_to_seconds",
    "odometry_from_msg",
    "odometry_msg",
    "pose_from_ros",
    "pose_to_ros",
    "seconds_to_ns",
    "stamp_ns",
    "tf_message",
    "transforms_from_msg",
    "twist_from_msg",
    "twist_stamped_msg",
]

FloatArray = NDArray[np.float64]
Msg = Any
"""A ROS message object (rosbags dataclass or rclpy message); only standard field names are read."""

Role = Literal["image", "camera_info", "odometry", "command", "ground_truth", "tf_static"]
"""What a topic carries for wvn: a topic field name of :class:`wvn.config.TopicsConfig`."""

IMAGE_ENCODINGS: dict[str, int] = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
"""Raw ``sensor_msgs/Image`` encodings read as RGB, with their channel count."""

MSGTYPES: dict[str, str] = {
    "image": "sensor_msgs/msg/Image",
    "compressed_image": "sensor_msgs/msg/CompressedImage",
    "camera_info": "sensor_msgs/msg/CameraInfo",
    "odometry": "nav_msgs/msg/Odometry",
    "command": "geometry_msgs/msg/TwistStamped",
    "ground_truth": "sensor_msgs/msg/Image",
    "tf_static": "tf2_msgs/msg/TFMessage",
}
"""Message type written for each role."""

ACCEPTED: dict[str, tuple[str, ...]] = {
    "image": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "odometry": ("nav_msgs/msg/Odometry",),
    "command": ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist"),
    "ground_truth": ("sensor_msgs/msg/Image",),
    "tf_static": ("tf2_msgs/msg/TFMessage",),
}
"""Message types read for each role."""

_MAX_NS = (2**31 - 1) * 10**9
"""ROS 2 ``builtin_interfaces/Time.sec`` is int32."""


# --------------------------------------------------------------------------------------- records
# eq=False: events hold arrays, so field-wise == would be ambiguous; they compare by identity.
@dataclass(frozen=True, eq=False)
class ImageEvent:
    """A camera image. ``image``: ``(H, W, 3)`` uint8 RGB."""

    t: float
    image: NDArray[np.uint8]
    frame_id: str


@dataclass(frozen=True, eq=False)
class CameraInfoEvent:
    """Intrinsics of the images of ``frame_id``. ``K``: ``(3, 3)``."""

    t: float
    K: FloatArray
    height: int
    width: int
    frame_id: str


@dataclass(frozen=True, eq=False)
class OdometryEvent:
    """Robot state. ``T_world_base``: ``(4, 4)``; ``twist``: ``(6,)`` measured, base frame."""

    t: float
    T_world_base: FloatArray
    twist: FloatArray


@dataclass(frozen=True, eq=False)
class CommandEvent:
    """Commanded twist ``(6,)`` ``(vx, vy, vz, wx, wy, wz)`` in the base frame."""

    t: float
    twist: FloatArray


@dataclass(frozen=True, eq=False)
class GroundTruthEvent:
    """Traversability ground truth ``(H, W)`` uint8: 255 traversable, 0 not, 128 unknown."""

    t: float
    mask: NDArray[np.uint8]


@dataclass(frozen=True, eq=False)
class TransformEvent:
    """A static transform ``T`` ``(4, 4)`` = ``T_parent_child``."""

    t: float
    parent: str
    child: str
    T: FloatArray


Event = (
    ImageEvent | CameraInfoEvent | OdometryEvent | CommandEvent | GroundTruthEvent | TransformEvent
)


# ------------------------------------------------------------------------------------------ time
def seconds_to_ns(t: float) -> int:
    """Time in seconds to integer nanoseconds (nearest), exact for any float seconds.

    Raises:
        InputError: ``t`` is not finite, negative, or beyond the int32 seconds of ROS 2 time.
    """
    if not isinstance(t, int | float | np.floating | np.integer) or not math.isfinite(t):
        raise InputError(f"time must be a finite number of seconds, got {t!r}")
    if t < 0:
        raise InputError(f"time must be >= 0 s, got {t}")
    sec = math.floor(t)
    ns = sec * 10**9 + round((float(t) - sec) * 1e9)
    if ns > _MAX_NS:
        raise InputError(f"time must be below 2**31 s (ROS time), got {t}")
    return ns


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds to seconds (correctly rounded)."""
    return ns / 10**9


def stamp_ns(msg: Msg) -> int:
    """Header stamp of ``msg`` in ns; 0 for messages without a header."""
    header = getattr(msg, "header", None)
    if header is None:
        return 0
    stamp = header.stamp
    return int(stamp.sec) * 10**9 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))


def normalize_msgtype(msgtype: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


# ------------------------------------------------------------------------------------- builders
def _names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def _header(ts: Any, t: float, frame_id: str) -> Msg:
    header_cls = ts.types["std_msgs/msg/Header"]
    sec, nanosec = divmod(seconds_to_ns(t), 10**9)
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    if "seq" in _names(header_cls):  # ROS 1
        return header_cls(seq=0, stamp=stamp, frame_id=frame_id)
    return header_cls(stamp=stamp, frame_id=frame_id)


def _vector3(ts: Any, v: FloatArray) -> Msg:
    return ts.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _twist(ts: Any, twist: object) -> Msg:
    v = check_vector(twist, 6, "twist")
    return ts.types["geometry_msgs/msg/Twist"](
        linear=_vector3(ts, v[:3]), angular=_vector3(ts, v[3:])
    )


def pose_to_ros(T: object, name: str = "pose") -> tuple[FloatArray, FloatArray]:
    """``(4, 4)`` pose -> translation ``(3,)``, quaternion ``(4,)`` ``(x, y, z, w)``, ``w >= 0``."""
    arr = check_pose(T, name)
    q = Rotation.from_matrix(arr[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return arr[:3, 3].copy(), q


def pose_from_ros(translation: object, quaternion: object, name: str = "pose") -> FloatArray:
    """Translation ``(3,)`` and quaternion ``(4,)`` ``(x, y, z, w)`` -> ``(4, 4)`` pose.

    Raises:
        InputError: non-finite values or a zero quaternion.
    """
    p = check_vector(translation, 3, f"{name} position")
    q = check_vector(quaternion, 4, f"{name} orientation")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise InputError(f"{name} orientation must be a non-zero quaternion, got {q.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    T[:3, 3] = p
    return T


def _pose_msg(ts: Any, T: object, name: str) -> Msg:
    p, q = pose_to_ros(T, name)
    return ts.types["geometry_msgs/msg/Pose"](
        position=ts.types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=ts.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def image_msg(ts: Any, t: float, image: object, frame_id: str) -> Msg:
    """``sensor_msgs/Image`` rgb8 from an ``(H, W, 3)`` RGB image (uint8, or float in [0, 1])."""
    img = check_image(image)
    h, w, _ = img.shape
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, t, frame_id),
        height=h,
        width=w,
        encoding="rgb8",
        is_bigendian=0,
        step=3 * w,
        data=img.reshape(-1),
    )


def compressed_image_msg(
    ts: Any,
    t: float,
    image: object,
    frame_id: str,
    fmt: Literal["jpeg", "png"] = "jpeg",
    quality: int = 90,
) -> Msg:
    """``sensor_msgs/CompressedImage`` from an ``(H, W, 3)`` RGB image.

    The format string follows ``image_transport``: ``"rgb8; jpeg compressed bgr8"``.
    """
    img = check_image(image)
    if fmt not in ("jpeg", "png"):
        raise InputError(f"compressed image format must be 'jpeg' or 'png', got {fmt!r}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", img[:, :, ::-1], params)
    if not ok:
        raise InputError(f"OpenCV could not encode a {img.shape} image as {fmt}")
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, t, frame_id), format=f"rgb8; {fmt} compressed bgr8", data=buf.reshape(-1)
    )


def mask_msg(ts: Any, t: float, mask: object, frame_id: str) -> Msg:
    """``sensor_msgs/Image`` mono8 from an ``(H, W)`` uint8 mask."""
    arr = np.asarray(mask)
    if arr.ndim != 2 or arr.dtype != np.uint8:
        raise InputError(
            f"mask must be an (H, W) uint8 array, got shape {arr.shape} dtype {arr.dtype}"
        )
    h, w = arr.shape
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, t, frame_id),
        height=h,
        width=w,
        encoding="mono8",
        is_bigendian=0,
        step=w,
        data=np.ascontiguousarray(arr).reshape(-1),
    )


def _check_K(K: object, height: int, width: int) -> FloatArray:
    arr = np.asarray(K, dtype=np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise InputError(f"camera K must be a finite (3, 3) matrix, got shape {arr.shape}")
    if int(height) <= 0 or int(width) <= 0:
        raise InputError(f"camera size must be positive, got {height}x{width}")
    if not (arr[0, 0] > 0 and arr[1, 1] > 0):
        raise InputError(
            f"camera focal lengths must be positive, got fx={arr[0, 0]}, fy={arr[1, 1]}"
        )
    return arr


def camera_info_msg(ts: Any, t: float, K: object, height: int, width: int, frame_id: str) -> Msg:
    """``sensor_msgs/CameraInfo`` of an undistorted pinhole camera (``plumb_bob``, zero ``D``)."""
    k = _check_K(K, height, width)
    cls = ts.types["sensor_msgs/msg/CameraInfo"]
    upper = "K" in _names(cls)  # ROS 1 spells the matrices in capitals
    P = np.zeros((3, 4))
    P[:, :3] = k
    mats = {"d": np.zeros(5), "k": k.reshape(-1), "r": np.eye(3).reshape(-1), "p": P.reshape(-1)}
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return cls(
        header=_header(ts, t, frame_id),
        height=int(height),
        width=int(width),
        distortion_model="plumb_bob",
        binning_x=0,
        binning_y=0,
        roi=roi,
        **{(n.upper() if upper else n): v for n, v in mats.items()},
    )


def odometry_msg(
    ts: Any, t: float, T_world_base: object, twist: object, world_frame: str, base_frame: str
) -> Msg:
    """``nav_msgs/Odometry``: pose ``T_world_base`` ``(4, 4)``, measured twist ``(6,)`` in the base
    frame; covariances are zero (unknown)."""
    return ts.types["nav_msgs/msg/Odometry"](
        header=_header(ts, t, world_frame),
        child_frame_id=base_frame,
        pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose_msg(ts, T_world_base, "T_world_base"), covariance=np.zeros(36)
        ),
        twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](
            twist=_twist(ts, twist), covariance=np.zeros(36)
        ),
    )


def twist_stamped_msg(ts: Any, t: float, twist: object, frame_id: str) -> Msg:
    """``geometry_msgs/TwistStamped`` from a ``(6,)`` twist."""
    return ts.types["geometry_msgs/msg/TwistStamped"](
        header=_header(ts, t, frame_id), twist=_twist(ts, twist)
    )


def tf_message(ts: Any, t: float, parent: str, child: str, T: object) -> Msg:
    """``tf2_msgs/TFMessage`` holding one transform ``T_parent_child`` ``(4, 4)``."""
    if not parent or not child or parent == child:
        raise InputError(f"a transform needs two different frame ids, got {parent!r} -> {child!r}")
    p, q = pose_to_ros(T, f"T_{parent}_{child}")
    transform = ts.types["geometry_msgs/msg/Transform"](
        translation=_vector3(ts, p),
        rotation=ts.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    stamped = ts.types["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, t, parent), child_frame_id=child, transform=transform
    )
    return ts.types["tf2_msgs/msg/TFMessage"](transforms=[stamped])


# ------------------------------------------------------------------------------------- decoders
def _bytes(data: object) -> NDArray[np.uint8]:
    if isinstance(data, bytes | bytearray | memoryview):
        return np.frombuffer(data, dtype=np.uint8)
    return np.asarray(data, dtype=np.uint8).reshape(-1)


def _raw_pixels(msg: Msg, channels: int) -> NDArray[np.uint8]:
    """``(H, W, C)`` view of a raw image, honouring row padding (``step``)."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = _bytes(msg.data)
    if h <= 0 or w <= 0 or step < w * channels or data.size < h * step:
        raise InputError(
            f"{msg.encoding} image of {h}x{w} needs step >= {w * channels} and {h * step} bytes, "
            f"got step {step} and {data.size} bytes"
        )
    return data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)


def _check_pixels(height: int, width: int, max_pixels: int | None, what: str) -> None:
    if max_pixels is not None and height * width > max_pixels:
        raise InputError(
            f"{what} of {width}x{height} = {height * width} pixels is larger than "
            f"limits.max_image_pixels={max_pixels}; not decoded"
        )


def compressed_image_size(data: bytes | NDArray[np.uint8]) -> tuple[int, int] | None:
    """``(height, width)`` read from a PNG or JPEG header without decoding; ``None`` if the
    header is not found (the decoder then reports the image as corrupt)."""
    b = bytes(data[:65536]) if not isinstance(data, bytes) else data[:65536]
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24:
        return int.from_bytes(b[20:24], "big"), int.from_bytes(b[16:20], "big")
    if b[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            i += 2
            continue
        length = int.from_bytes(b[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # start of frame
            return int.from_bytes(b[i + 5 : i + 7], "big"), int.from_bytes(b[i + 7 : i + 9], "big")
        i += 2 + length
    return None


def image_from_msg(msg: Msg, msgtype: str, max_pixels: int | None = None) -> NDArray[np.uint8]:
    """``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or ``sensor_msgs/CompressedImage``
    (jpeg, png) -> ``(H, W, 3)`` uint8 RGB (a new array).

    ``max_pixels`` bounds ``H * W``, read from the message fields or the PNG/JPEG header before
    anything is decoded.

    Raises:
        InputError: unsupported encoding or format, inconsistent size, too many pixels, or
            undecodable data.
    """
    if normalize_msgtype(msgtype) == "sensor_msgs/msg/CompressedImage":
        fmt = str(msg.format).lower()
        if fmt and "jpeg" not in fmt and "jpg" not in fmt and "png" not in fmt:
            raise InputError(
                f"unsupported compressed image format {msg.format!r}; expected jpeg or png"
            )
        size = compressed_image_size(_bytes(msg.data)[:65536])
        if size is not None:
            _check_pixels(size[0], size[1], max_pixels, f"compressed image ({msg.format!r})")
        data = _bytes(msg.data)
        if data.size == 0:
            raise InputError(f"corrupt compressed image ({msg.format!r}): no data")
        try:
            decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
        except cv2.error as exc:
            raise InputError(f"corrupt compressed image ({msg.format!r}): {exc}") from exc
        if decoded is None:
            raise InputError(
                f"corrupt compressed image ({msg.format!r}, {_bytes(msg.data).size} bytes)"
            )
        # image_transport compresses colour images as bgr8; a few writers store rgb8 bytes instead
        rgb = decoded if "compressed rgb8" in fmt else decoded[:, :, ::-1]
        return np.ascontiguousarray(rgb)
    encoding = str(msg.encoding)
    if encoding not in IMAGE_ENCODINGS:
        raise InputError(
            f"unsupported image encoding {encoding!r}; expected one of {list(IMAGE_ENCODINGS)}"
        )
    _check_pixels(int(msg.height), int(msg.width), max_pixels, f"{encoding} image")
    px = _raw_pixels(msg, IMAGE_ENCODINGS[encoding])
    if encoding == "mono8":
        return np.repeat(px, 3, axis=2)
    rgb = px[:, :, 2::-1] if encoding.startswith("bgr") else px[:, :, :3]
    return np.ascontiguousarray(rgb)


def mask_from_msg(msg: Msg) -> NDArray[np.uint8]:
    """mono8 (or 8UC1) ``sensor_msgs/Image`` -> ``(H, W)`` uint8 (a new array)."""
    if msg.encoding not in ("mono8", "8UC1"):
        raise InputError(f"unsupported ground-truth encoding {msg.encoding!r}; expected 'mono8'")
    return _raw_pixels(msg, 1)[:, :, 0].copy()


def camera_info_from_msg(msg: Msg) -> tuple[FloatArray, int, int]:
    """``sensor_msgs/CameraInfo`` -> ``K`` ``(3, 3)``, height, width."""
    k = getattr(msg, "k", None)
    k = msg.K if k is None else k
    arr = np.asarray(k, dtype=np.float64).reshape(-1)
    if arr.size != 9:
        raise InputError(f"CameraInfo K must have 9 values, got {arr.size}")
    return (
        _check_K(arr.reshape(3, 3), msg.height, msg.width).copy(),
        int(msg.height),
        int(msg.width),
    )


def _vec(v: Msg) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def twist_from_msg(msg: Msg) -> FloatArray:
    """``geometry_msgs/TwistStamped``, ``Twist`` or ``TwistWithCovariance`` -> ``(6,)``."""
    tw = msg
    while hasattr(tw, "twist"):
        tw = tw.twist
    return check_vector(_vec(tw.linear) + _vec(tw.angular), 6, "twist")


def odometry_from_msg(msg: Msg) -> tuple[FloatArray, FloatArray]:
    """``nav_msgs/Odometry`` -> ``T_world_base`` ``(4, 4)``, twist ``(6,)`` (base frame)."""
    pose = msg.pose.pose
    o = pose.orientation
    T = pose_from_ros(_vec(pose.position), [o.x, o.y, o.z, o.w], "odometry pose")
    return T, twist_from_msg(msg.twist)


def transforms_from_msg(msg: Msg) -> list[tuple[int, str, str, FloatArray]]:
    """``tf2_msgs/TFMessage`` -> ``(stamp_ns, parent, child, T_parent_child)`` per transform."""
    out = []
    for ts in msg.transforms:
        tr, q = ts.transform.translation, ts.transform.rotation
        T = pose_from_ros(_vec(tr), [q.x, q.y, q.z, q.w], f"transform {ts.child_frame_id}")
        out.append((stamp_ns(ts), str(ts.header.frame_id), str(ts.child_frame_id), T))
    return out


def events_from_msg(
    role: Role, msgtype: str, msg: Msg, log_time_ns: int, max_pixels: int | None = None
) -> list[Event]:
    """The wvn events in one message on a topic of ``role``.

    Event times are header stamps; messages without a header, or with a zero stamp, take
    ``log_time_ns`` (the bag's receive time). ``max_pixels`` bounds images (not decoded beyond).

    Raises:
        InputError: ``msgtype`` is not read for ``role``, or the message cannot be decoded.
    """
    msgtype = normalize_msgtype(msgtype)
    if msgtype not in ACCEPTED[role]:
        raise InputError(f"{role} topic must carry {' or '.join(ACCEPTED[role])}, got {msgtype}")

    def when(ns: int) -> float:
        return ns_to_seconds(ns or log_time_ns)

    if role == "tf_static":
        return [
            TransformEvent(when(ns), parent, child, T)
            for ns, parent, child, T in transforms_from_msg(msg)
        ]
    t = when(stamp_ns(msg))
    if role == "image":
        return [ImageEvent(t, image_from_msg(msg, msgtype, max_pixels), str(msg.header.frame_id))]
    if role == "camera_info":
        K, h, w = camera_info_from_msg(msg)
        return [CameraInfoEvent(t, K, h, w, str(msg.header.frame_id))]
    if role == "odometry":
        T, twist = odometry_from_msg(msg)
        return [OdometryEvent(t, T, twist)]
    if role == "command":
        return [CommandEvent(t, twist_from_msg(msg))]
    return [GroundTruthEvent(t, mask_from_msg(msg))]
