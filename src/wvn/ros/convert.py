"""Conversions between ROS 2 messages and the arrays :class:`wvn.WVNPipeline` takes.

The decoders of :mod:`wvn.io.messages` read rclpy messages as they read rosbags ones (same field
names); this module adds the encoders of the node's outputs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from wvn.errors import InputError

__all__ = ["float_image", "image_array", "mono8_image", "stamp_seconds"]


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
    arr = np.ascontiguousarray(np.where(mask, 255, 0).astype(np.uint8))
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
