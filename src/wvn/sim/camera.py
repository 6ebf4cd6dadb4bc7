"""The simulated camera: mounting, intrinsics, MuJoCo's camera frame, and per-pixel classes.

wvn's camera frame is the optical frame (z forward, x right, y down); a MuJoCo camera looks along
its -z axis with y up and x right. The two share x, and ``R_world_mjcam = R_world_cam @
diag(1, -1, -1)``. MuJoCo's frustum is centred, so ``K`` has its principal point at
``(W / 2, H / 2)``: pixel ``(row i, column j)`` covers ``[j, j + 1) x [i, i + 1)`` in the
continuous coordinates that :func:`wvn.geometry.project` returns.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from wvn.config import SimConfig
from wvn.geometry import CameraInfo

__all__ = [
    "OPTICAL_TO_MUJOCO",
    "backproject",
    "camera_extrinsic",
    "sim_camera",
]

FloatArray = NDArray[np.float64]

OPTICAL_TO_MUJOCO = np.diag([1.0, -1.0, -1.0])
"""``R_cam_mjcam``: from MuJoCo's camera frame (looks along -z, y up) to the optical frame."""


def camera_extrinsic(position: tuple[float, float, float], pitch_deg: float) -> FloatArray:
    """``T_base_cam`` ``(4, 4)`` of a forward camera at ``position`` tilted down by ``pitch_deg``.

    The optical axis (z) is the base's x axis pitched down; image x points to the base's right
    (-y); image y points down.
    """
    p = math.radians(pitch_deg)
    z = np.array([math.cos(p), 0.0, -math.sin(p)])
    x = np.array([0.0, -1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = position
    return T


def sim_camera(cfg: SimConfig) -> CameraInfo:
    """The simulated camera: centred pinhole of ``cfg``'s size and horizontal FoV, on its mount."""
    T = camera_extrinsic(cfg.camera_position, cfg.camera_pitch_deg)
    return CameraInfo.from_fov(cfg.image_height, cfg.image_width, cfg.hfov_deg, T)


def backproject(
    K: FloatArray, rows: NDArray[np.int64], cols: NDArray[np.int64], depth: FloatArray
) -> FloatArray:
    """Camera-frame points ``(N, 3)`` seen at pixel centres ``(rows, cols)``, z-depths ``(N,)``."""
    x = (cols + 0.5 - K[0, 2]) / K[0, 0] * depth
    y = (rows + 0.5 - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth], axis=1)
