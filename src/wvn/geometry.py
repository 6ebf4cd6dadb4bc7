"""Rigid transforms, pinhole projection and input checks shared by every box.

Conventions, used everywhere in wvn:
- poses are ``(4, 4)`` homogeneous matrices ``T_a_b`` mapping points in frame ``b`` to frame ``a``;
  the robot pose is ``T_world_base`` (x forward, y left, z up), the camera extrinsic ``T_base_cam``;
- the camera frame is the optical frame (z forward, x right, y down);
- ``K`` is the ``(3, 3)`` pinhole matrix of the image as given (before any resize).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError

__all__ = [
    "CameraInfo",
    "check_image",
    "check_pose",
    "check_vector",
    "invert",
    "project",
    "transform_points",
    "yaw_of",
]

FloatArray = NDArray[np.float64]


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)


def check_pose(pose: object, name: str = "pose") -> FloatArray:
    """Return ``pose`` as a ``(4, 4)`` float64 array, or raise :class:`InputError`.

    Rejects wrong shapes, non-finite entries, a non-orthonormal rotation and a bad last row.
    """
    arr = np.asarray(pose, dtype=np.float64)
    if arr.shape != (4, 4):
        raise InputError(f"{name} must be a (4, 4) homogeneous matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} contains NaN or infinite values: {arr.tolist()}")
    # plain max-abs tests: np.allclose costs ~10x more, and poses are checked several times per
    # frame on the inference path
    if np.abs(arr[3] - _LAST_ROW).max() > 1e-6:
        raise InputError(f"{name} last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    rot = arr[:3, :3]
    if np.abs(rot @ rot.T - _EYE3).max() > 1e-4:
        raise InputError(f"{name} rotation block is not orthonormal")
    return arr


def check_vector(vec: object, size: int, name: str) -> FloatArray:
    """Return ``vec`` as a finite float64 ``(size,)`` array, or raise :class:`InputError`."""
    raw = np.asarray(vec, dtype=np.float64)
    arr = raw.reshape(-1)
    if arr.shape != (size,):
        raise InputError(f"{name} must have {size} values, got shape {raw.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values: {arr.tolist()}")
    return arr


def check_image(
    image: object, name: str = "image", max_pixels: int | None = None
) -> NDArray[np.uint8]:
    """Return an RGB image as a contiguous, writable ``(H, W, 3)`` uint8 array, or raise
    :class:`InputError`.

    Float images in ``[0, 1]`` are accepted and converted. A read-only array is copied (torch
    cannot share it). ``max_pixels`` bounds ``H * W`` before anything is converted or resized.
    """
    if image is None:
        raise InputError(f"{name} is None; expected an (H, W, 3) uint8 RGB array")
    try:
        arr = np.asarray(image)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} is not an array ({type(image).__name__}): {exc}") from exc
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{name} must have shape (H, W, 3), got {arr.shape}")
    if arr.shape[0] < 8 or arr.shape[1] < 8:
        raise InputError(f"{name} is empty or too small: shape {arr.shape}, need at least 8x8")
    if max_pixels is not None and arr.shape[0] * arr.shape[1] > max_pixels:
        raise InputError(
            f"{name} of {arr.shape[1]}x{arr.shape[0]} = {arr.shape[0] * arr.shape[1]} pixels is "
            f"larger than limits.max_image_pixels={max_pixels}"
        )
    if arr.dtype == np.uint8:
        out = np.ascontiguousarray(arr)
        return out if out.flags.writeable else out.copy()
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{name} contains NaN or infinite values")
        if arr.min() < 0.0 or arr.max() > 1.0:
            raise InputError(f"float {name} must lie in [0, 1], got [{arr.min()}, {arr.max()}]")
        return np.ascontiguousarray((arr * 255.0 + 0.5).astype(np.uint8))
    raise InputError(f"{name} must be uint8 or float in [0, 1], got dtype {arr.dtype}")


def invert(T: FloatArray) -> FloatArray:
    """Inverse of a rigid transform ``(4, 4)``."""
    out = np.eye(4)
    rot = T[:3, :3]
    out[:3, :3] = rot.T
    out[:3, 3] = -rot.T @ T[:3, 3]
    return out


def transform_points(T: FloatArray, points: FloatArray) -> FloatArray:
    """Apply ``T`` ``(4, 4)`` to ``points`` ``(N, 3)``; returns ``(N, 3)``."""
    return points @ T[:3, :3].T + T[:3, 3]


def yaw_of(T: FloatArray) -> float:
    """Heading (rotation about z) of a pose ``(4, 4)`` in radians."""
    return float(np.arctan2(T[1, 0], T[0, 0]))


def project(
    K: FloatArray, points_cam: FloatArray, min_depth: float = 1e-3
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Project camera-frame points ``(N, 3)`` with pinhole ``K`` ``(3, 3)``.

    Returns pixel coordinates ``(N, 2)`` as (u, v) = (column, row) and a mask ``(N,)`` of the points
    in front of the camera (depth > ``min_depth``). Points behind the camera get NaN pixels.
    """
    depth = points_cam[:, 2]
    valid = depth > min_depth
    uv = np.full((points_cam.shape[0], 2), np.nan)
    p = points_cam[valid] @ K.T
    uv[valid] = p[:, :2] / p[:, 2:3]
    return uv, valid


@dataclass(frozen=True)
class CameraInfo:
    """Intrinsics and mounting of one camera.

    Attributes:
        K: ``(3, 3)`` pinhole matrix for images of size ``height x width``.
        height: image rows.
        width: image columns.
        T_base_cam: ``(4, 4)`` pose of the optical frame in the robot base frame.
    """

    K: FloatArray
    height: int
    width: int
    T_base_cam: FloatArray

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise InputError(f"camera K must be a finite (3, 3) matrix, got {np.shape(self.K)}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise InputError(
                f"camera focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}"
            )
        if self.height <= 0 or self.width <= 0:
            raise InputError(f"camera size must be positive, got {self.height}x{self.width}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_base_cam", check_pose(self.T_base_cam, "T_base_cam"))

    def scaled(self, height: int, width: int) -> CameraInfo:
        """The same camera for images resized to ``height x width``."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return CameraInfo(K=K, height=height, width=width, T_base_cam=self.T_base_cam)

    @staticmethod
    def from_fov(height: int, width: int, hfov_deg: float, T_base_cam: FloatArray) -> CameraInfo:
        """A centred pinhole camera with square pixels and horizontal field of view ``hfov_deg``."""
        f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2.0)
        K = np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
        return CameraInfo(K=K, height=height, width=width, T_base_cam=T_base_cam)
