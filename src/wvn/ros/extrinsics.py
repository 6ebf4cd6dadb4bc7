"""Camera extrinsics from static transforms (``topics.static_transforms``, docs/ROS2.md).

The node reads ``geometry_msgs/TransformStamped`` messages, one static transform each (tf2's
``/tf_static`` carries ``tf2_msgs/TFMessage``, whose Python type no PyPI wheel provides). The
transforms form a tree rooted at the base frame; a camera's extrinsic ``T_base_cam`` is the chain
of transforms from the base frame down to the camera's optical frame. Nothing here needs rclpy:
:func:`transform_from_msg` reads the message's fields only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.geometry import check_pose
from wvn.io.messages import pose_from_ros

__all__ = [
    "MAX_FRAMES",
    "QUATERNION_TOLERANCE",
    "StaticTransform",
    "TransformTree",
    "transform_from_msg",
]

QUATERNION_TOLERANCE = 1e-3
"""Largest accepted ``| |q| - 1 |`` of a transform's rotation quaternion (tf2 itself refuses
quaternions that are not normalised); within it the quaternion is normalised."""

MAX_FRAMES = 256
"""Frames a :class:`TransformTree` holds at most (a robot's static tree has tens)."""


@dataclass(frozen=True)
class StaticTransform:
    """``T_parent_child``: the pose of frame ``child`` in frame ``parent``, ``(4, 4)``."""

    parent: str
    child: str
    T: NDArray[np.float64]


def transform_from_msg(msg: Any) -> StaticTransform:
    """A ``geometry_msgs/TransformStamped`` as a :class:`StaticTransform`.

    Raises:
        InputError: an empty frame id, a frame that is its own parent, a non-finite value, or a
            quaternion whose norm is off 1 by more than :data:`QUATERNION_TOLERANCE`.
    """
    parent, child = str(msg.header.frame_id), str(msg.child_frame_id)
    if not parent or not child or parent == child:
        raise InputError(f"a transform needs two different frame ids, got {parent!r} -> {child!r}")
    tr, q = msg.transform.translation, msg.transform.rotation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    name = f"transform {parent} -> {child}"
    if np.all(np.isfinite(quat)) and abs(float(np.linalg.norm(quat)) - 1.0) > QUATERNION_TOLERANCE:
        raise InputError(
            f"{name}: rotation quaternion has norm {np.linalg.norm(quat):.6g}, expected 1 "
            f"(within {QUATERNION_TOLERANCE})"
        )
    T = pose_from_ros([tr.x, tr.y, tr.z], quat, name)  # raises on NaN and inf
    return StaticTransform(parent, child, T)


class TransformTree:
    """Static transforms rooted at one frame; the newest transform of a child frame counts (as
    in tf2, a child has one parent).

    Args:
        root: the frame every chain starts from (the base frame).
    """

    def __init__(self, root: str) -> None:
        if not root:
            raise InputError("the root frame of a transform tree needs a name")
        self.root = root
        self._parents: dict[str, StaticTransform] = {}
        """child frame -> its transform from its parent."""

    def __len__(self) -> int:
        return len(self._parents)

    def add(self, tf: StaticTransform) -> None:
        """Add ``tf``, replacing an earlier transform of the same child frame.

        Raises:
            InputError: the child is the root, the transform would close a loop (the parent
                lies below the child), or the tree is full (:data:`MAX_FRAMES`); the tree is
                then unchanged.
        """
        if tf.child == self.root:
            raise InputError(
                f"transform {tf.parent} -> {tf.child}: {self.root} is the root frame (the base), "
                "it has no parent"
            )
        if tf.child not in self._parents and len(self._parents) >= MAX_FRAMES:
            raise InputError(f"transform {tf.parent} -> {tf.child}: more than {MAX_FRAMES} frames")
        frame: str | None = tf.parent  # the tree has no loop, so this walk up ends
        while frame is not None:
            if frame == tf.child:
                raise InputError(
                    f"transform {tf.parent} -> {tf.child} closes a loop: {tf.parent} lies below "
                    f"{tf.child}"
                )
            above = self._parents.get(frame)
            frame = above.parent if above is not None else None
        self._parents[tf.child] = tf

    def lookup(self, frame: str) -> NDArray[np.float64] | None:
        """``T_root_frame`` ``(4, 4)``, or ``None`` when no chain leads from the root to
        ``frame``."""
        T = np.eye(4)
        while frame != self.root:
            tf = self._parents.get(frame)
            if tf is None:
                return None
            T = tf.T @ T
            frame = tf.parent
        return check_pose(T, "chained transform")
