"""Conversions between ROS 2 messages and the arrays :class:`wvn.WVNPipeline` takes.

The decoders of :mod:`wvn.io.messages` read rclpy messages as they read rosbags ones (same field
names); this module adds the encoders of the node's outputs.
"""

from __future__ import annotations

import array

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import OccupancyGrid, Path
from numpy.typing import NDArray
from sensor_msgs.msg import Image
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from wvn.errors import InputError
from wvn.io.messages import pose_to_ros
from wvn.view.arrays import footprint_triangles, occupancy_values, overlay_rgb

__all__ = [
    "diagnostic_array",
    "float_image",
    "footprint_markers",
    "image_array",
    "mono8_image",
    "occupancy_grid",
    "overlay_rgb",
    "path_msg",
    "rgb8_image",
    "stamp_seconds",
]


def stamp_seconds(header: Header) -> float:
    """Header stamp in seconds."""
    return int(header.stamp.sec) + int(header.stamp.nanosec) * 1e-9


def float_image(header: Header, values: NDArray[np.float32]) -> Image:
    """A ``32FC1`` little-endian image with ``header`` from an ``(H, W)`` float array."""
    arr = np.ascontiguousarray(values, dtype="<f4")
    if arr.ndim != 2:
        raise InputError(f"a 32FC1 image needs an (H, W) array, got shape {arr.shape}")
    h, w = arr.shape
    return Image(
        header=header,
        height=h,
        width=w,
        encoding="32FC1",
        is_bigendian=0,
        step=4 * w,
        data=arr.tobytes(),
    )


def mono8_image(header: Header, mask: NDArray[np.bool_]) -> Image:
    """A ``mono8`` image with ``header``: 255 where ``mask``, else 0."""
    arr = np.ascontiguousarray(mask, dtype=np.uint8) * np.uint8(255)
    h, w = arr.shape
    return Image(
        header=header,
        height=h,
        width=w,
        encoding="mono8",
        is_bigendian=0,
        step=w,
        data=arr.tobytes(),
    )


def image_array(msg: Image) -> NDArray[np.float32] | NDArray[np.uint8]:
    """A ``32FC1`` or ``mono8`` image as an ``(H, W)`` array (for tests and tools)."""
    raw = bytes(msg.data)
    if msg.encoding == "32FC1":
        dtype = np.dtype(">f4" if msg.is_bigendian else "<f4")
        rows = np.frombuffer(raw, np.uint8).reshape(msg.height, msg.step)[:, : 4 * msg.width]
        return (
            np.ascontiguousarray(rows).view(dtype).reshape(msg.height, msg.width).astype(np.float32)
        )
    if msg.encoding == "mono8":
        rows = np.frombuffer(raw, np.uint8).reshape(msg.height, msg.step)
        return rows[:, : msg.width].copy()
    raise InputError(f"unsupported encoding {msg.encoding!r}; expected 32FC1 or mono8")


def rgb8_image(header: Header, rgb: NDArray[np.uint8]) -> Image:
    """An ``rgb8`` image with ``header`` from an ``(H, W, 3)`` uint8 array."""
    arr = np.ascontiguousarray(rgb, dtype=np.uint8)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"an rgb8 image needs an (H, W, 3) array, got shape {arr.shape}")
    h, w = arr.shape[:2]
    return Image(
        header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w,
        data=arr.tobytes(),
    )  # fmt: skip


def pose_stamped(header: Header, T: NDArray[np.float64]) -> PoseStamped:
    """A ``(4, 4)`` pose as ``geometry_msgs/PoseStamped``."""
    p, q = pose_to_ros(T)
    pose = Pose(
        position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    return PoseStamped(header=header, pose=pose)


def path_msg(header: Header, poses: NDArray[np.float64], stamps: NDArray[np.float64]) -> Path:
    """``nav_msgs/Path`` of ``(N, 4, 4)`` poses, each stamped with its time (s)."""
    out = Path(header=header)
    for T, t in zip(poses, stamps, strict=True):
        h = Header(frame_id=header.frame_id)
        h.stamp.sec, h.stamp.nanosec = _split_seconds(float(t))
        out.poses.append(pose_stamped(h, T))
    return out


def _split_seconds(t: float) -> tuple[int, int]:
    sec = int(np.floor(t))
    return sec, min(round((t - sec) * 1e9), 999_999_999)


def footprint_markers(
    header: Header, polygons: NDArray[np.float64], scores: NDArray[np.float64]
) -> MarkerArray:
    """The footprint polygons ``(M, 4, 3)`` as one ``TRIANGLE_LIST`` marker (two triangles per
    polygon), each coloured by its score: red 0 to green 1."""
    marker = Marker(header=header, ns="wvn_footprints", id=0, type=Marker.TRIANGLE_LIST)
    marker.action = Marker.ADD if len(polygons) else Marker.DELETE
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = 1.0
    points, colours = footprint_triangles(polygons, scores)
    marker.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
    marker.colors = [ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))
                     for r, g, b, a in colours]  # fmt: skip
    return MarkerArray(markers=[marker])


def occupancy_grid(
    header: Header, traversability: NDArray[np.float64], origin_xy: NDArray[np.float64],
    resolution: float,
) -> OccupancyGrid:  # fmt: skip
    """A local map's traversability layer ``(n, n)`` (axis 0 along world x, NaN unknown) as
    ``nav_msgs/OccupancyGrid``: occupancy ``round(100 (1 - traversability))``, -1 unknown."""
    occ = occupancy_values(traversability)
    grid = OccupancyGrid(header=header)
    grid.info.resolution = float(resolution)
    grid.info.width, grid.info.height = int(occ.shape[0]), int(occ.shape[1])
    grid.info.origin.position.x, grid.info.origin.position.y = (float(v) for v in origin_xy)
    grid.info.origin.orientation.w = 1.0
    # OccupancyGrid is row-major with x fastest: row = y index, column = x index
    grid.data = array.array("b", np.ascontiguousarray(occ.T).tobytes())
    return grid


def diagnostic_array(
    header: Header, name: str, level: int, message: str, values: dict[str, object]
) -> DiagnosticArray:
    """One ``DiagnosticStatus`` (``level`` OK 0, WARN 1, ERROR 2) with ``values`` as strings."""
    status = DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id="wvn",
        values=[KeyValue(key=k, value=_text(v)) for k, v in values.items()],
    )  # fmt: skip
    return DiagnosticArray(header=header, status=[status])


def _text(v: object) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)
