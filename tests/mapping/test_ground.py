"""The flat-ground model of wvn.mapping.ground: rays meet the robot's ground plane."""

from __future__ import annotations

import numpy as np

from wvn.config import MapConfig
from wvn.geometry import CameraInfo
from wvn.mapping.ground import fuse_on_ground_plane, ground_plane_points
from wvn.mapping.local_map import LocalMap

T_BASE_CAM = np.array(  # forward-looking optical frame 0.6 m above the base
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAM = CameraInfo.from_fov(40, 60, 90.0, T_BASE_CAM)


def pose(x: float, y: float, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_points_lie_on_the_ground_and_project_back_to_their_pixels() -> None:
    T_wb = pose(2.0, -1.0, 0.3)
    T_wc = T_wb @ T_BASE_CAM
    pts, rows, cols = ground_plane_points(CAM.K, T_wc, T_wb, (40, 60), 4, 0.3, 10.0)
    assert len(pts) > 0
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-9)  # 0.3 m below a base 0.3 m up
    assert np.all(rows >= 20)  # the upper half looks above the horizon: no hit
    cam = (np.linalg.inv(T_wc) @ np.c_[pts, np.ones(len(pts))].T)[:3]
    uv = (CAM.K @ cam)[:2] / cam[2]
    np.testing.assert_allclose(uv[0], cols + 0.5, atol=1e-6)
    np.testing.assert_allclose(uv[1], rows + 0.5, atol=1e-6)


def test_the_range_limits_the_points() -> None:
    T_wb = pose(0.0, 0.0)
    pts, _, _ = ground_plane_points(CAM.K, T_wb @ T_BASE_CAM, T_wb, (40, 60), 2, 0.0, 3.0, 1.0)
    dist = np.linalg.norm(pts - (T_wb @ T_BASE_CAM)[:3, 3], axis=1)
    assert dist.min() >= 1.0 and dist.max() <= 3.0


def test_fusing_paints_the_cells_ahead_with_the_image_values() -> None:
    m = LocalMap(MapConfig(size=8.0, resolution=0.5, ray_stride=2, max_range=5.0))
    trav = np.zeros((40, 60), np.float32)
    trav[:, 30:] = 1.0  # the right half of the image: the robot's right, y < 0
    T_wb = pose(10.0, 5.0)
    assert fuse_on_ground_plane(m, trav, CAM.K, T_wb @ T_BASE_CAM, T_wb, 0.0) > 0
    np.testing.assert_allclose(m.center, (10.25, 5.25))  # recentred on the robot
    xs, ys = m.cell_centers()
    layer = m.layers["traversability"]
    known = ~np.isnan(layer)
    assert not known[xs < 10.0].any()  # nothing behind the camera
    right = known & (ys[None, :] < 4.9)
    left = known & (ys[None, :] > 5.1)
    assert right.any() and left.any()
    assert np.all(layer[right] == 1.0) and np.all(layer[left] == 0.0)
