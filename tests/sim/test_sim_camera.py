"""The simulated camera: optical frame, projection of a known object, depth, ground truth."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.config import CameraConfig, SimConfig, WVNConfig
from wvn.geometry import invert, project, transform_points
from wvn.sim import (
    GT_TRAVERSABLE,
    GT_UNKNOWN,
    GT_UNTRAVERSABLE,
    Simulator,
    TerrainClass,
    WorldObject,
    build_world,
    camera_extrinsic,
    classes_to_gt,
)
from wvn.sim.camera import backproject

pytestmark = pytest.mark.sim

TREE = WorldObject("tree", 3.0, 0.0, 0.25)
H, W = 96, 128


def _pose(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = x, y
    return T


@pytest.fixture(scope="module")
def sim() -> Simulator:
    cfg = WVNConfig(sim=SimConfig(texture_size=256, image_height=H, image_width=W, n_held_out=0))
    with Simulator(build_world("flat", 0, cfg.sim, extra_objects=[TREE]), cfg) as s:
        yield s


def test_extrinsic_is_the_optical_frame_of_a_forward_camera() -> None:
    level = camera_extrinsic((0.4, 0.0, 0.6), 0.0)
    assert np.allclose(level, np.array(CameraConfig().T_base_cam).reshape(4, 4))
    p = np.radians(20.0)
    T = camera_extrinsic((0.1, 0.2, 0.5), 20.0)
    assert np.allclose(T[:3, 2], [np.cos(p), 0.0, -np.sin(p)])  # optical axis: forward, down
    assert np.allclose(T[:3, 0], [0.0, -1.0, 0.0])  # image x: the robot's right
    assert T[2, 1] < 0  # image y points down
    assert np.allclose(T[:3, 3], [0.1, 0.2, 0.5])


def test_frame_layout_and_camera_info(sim: Simulator) -> None:
    frame = sim.render()
    assert frame.rgb.shape == (H, W, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (H, W) and frame.depth.dtype == np.float32
    assert frame.gt.shape == (H, W) and frame.gt.dtype == np.uint8
    assert frame.camera is sim.camera
    assert (frame.camera.height, frame.camera.width) == (H, W)
    assert frame.camera.K[0, 0] == pytest.approx(
        W / 2 / np.tan(np.radians(sim.cfg.sim.hfov_deg) / 2)
    )
    assert frame.camera.K[0, 2] == W / 2 and frame.camera.K[1, 2] == H / 2
    assert np.array_equal(frame.gt, classes_to_gt(frame.classes))
    assert set(np.unique(frame.gt)) <= {GT_TRAVERSABLE, GT_UNTRAVERSABLE, GT_UNKNOWN}


def test_a_known_trunk_projects_where_K_and_the_extrinsic_say(sim: Simulator) -> None:
    T = _pose(-1.0, -0.8, 0.7)  # the trunk appears well right of the image centre
    frame = sim.render_from(T)
    T_cam_world = invert(T @ frame.camera.T_base_cam)
    tree = (frame.classes == TerrainClass.TREE) & (frame.depth < 6.0)
    for z in (0.3, 0.6, 0.9):
        uv, ok = project(
            frame.camera.K, transform_points(T_cam_world, np.array([[TREE.x, TREE.y, z]]))
        )
        assert ok[0] and uv[0, 0] > 0.7 * W
        row = int(uv[0, 1])
        cols = np.flatnonzero(tree[row])
        assert len(cols) >= 3
        assert (cols.min() + cols.max() + 1) / 2 == pytest.approx(uv[0, 0], abs=1.0)
    # the trunk meets the ground where its foot projects (the foot is on the flat ground, z = 0)
    foot, _ = project(
        frame.camera.K,
        transform_points(T_cam_world, np.array([[TREE.x - TREE.radius, TREE.y, 0.0]])),
    )
    col = int(foot[0, 0])
    lowest = np.flatnonzero(tree[:, col - 1 : col + 2].any(axis=1)).max() + 1
    assert lowest == pytest.approx(foot[0, 1], abs=1.5)


def test_ground_truth_marks_a_tree_straight_ahead(sim: Simulator) -> None:
    frame = sim.render_from(_pose(0.0, 0.0))
    K, c = frame.camera.K, W // 2
    T_cam_world = invert(frame.camera.T_base_cam)
    foot = transform_points(T_cam_world, np.array([[TREE.x - TREE.radius, 0.0, 0.0]]))
    u, v_foot = project(K, foot)[0][0]
    centre = frame.gt[: int(v_foot) - 1, c - 2 : c + 2]
    assert u == pytest.approx(W / 2, abs=0.5)
    assert np.all(centre == GT_UNTRAVERSABLE)  # trunk and crown fill the centre columns
    assert np.all(frame.gt[int(v_foot) + 2 :, c - 2 : c + 2] == GT_TRAVERSABLE)  # meadow in front
    assert np.all(frame.gt[:5, :5] == GT_UNKNOWN)  # sky in the corner
    assert np.all(frame.gt[-5:] == GT_TRAVERSABLE)
    assert np.isinf(frame.depth[0, 0])


def test_depth_backprojects_onto_the_ground(sim: Simulator) -> None:
    T = _pose(2.0, 9.0, 2.0)
    frame = sim.render_from(T)
    rows, cols = np.nonzero(frame.classes == TerrainClass.SHORT_GRASS)
    assert len(rows) > H * W // 3
    pts = backproject(frame.camera.K, rows, cols, frame.depth[rows, cols].astype(np.float64))
    world = transform_points(T @ frame.camera.T_base_cam, pts)
    assert np.abs(world[:, 2]).max() < 0.01


def test_render_from_leaves_the_robot_where_it_is(sim: Simulator) -> None:
    sim.reset(_pose(-2.0, 1.0, 0.3))
    before = sim.pose()
    away = sim.render_from(_pose(5.0, 5.0, 1.0))
    assert np.array_equal(sim.pose(), before)
    here = sim.render()
    assert np.array_equal(here.rgb, sim.render_from(before).rgb)
    assert not np.array_equal(here.rgb, away.rgb)
    assert np.array_equal(here.T_world_base, before)
