"""Swept-volume supervision: boxes, depth points, occlusion, and the pipeline path with depth."""

from __future__ import annotations

import numpy as np
import pytest

from wvn import InputError
from wvn.config import RobotConfig
from wvn.supervision.footprint import footprint_track
from wvn.supervision.reprojection import project_world, reproject_track
from wvn.supervision.volume import VolumeLabels, depth_points, swept_volume_scores

ROBOT = RobotConfig(length=0.8, width=0.4, height=0.5, ground_margin=0.1)


def yaw_pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def test_points_inside_the_box_get_its_score_others_inf() -> None:
    pts = np.array(
        [
            [0.3, 0.1, 0.0],  # on the ground under the body
            [0.3, 0.1, 0.45],  # grass blade inside the body's height
            [0.3, 0.1, 0.55],  # above the body
            [0.3, 0.1, -0.15],  # below the ground margin
            [0.3, 0.25, 0.2],  # beside the body (width 0.4)
            [0.45, 0.0, 0.2],  # ahead of the body (length 0.8)
        ]
    )
    out = swept_volume_scores(pts, np.eye(4)[None], np.array([0.7]), ROBOT)
    np.testing.assert_allclose(out[:2], 0.7, rtol=1e-6)
    assert np.isinf(out[2:]).all()


def test_boxes_follow_the_pose_and_overlaps_take_the_lowest_score() -> None:
    # turned by 90 degrees the box is 0.8 long along world y
    turned = yaw_pose(2.0, 0.0, np.pi / 2)
    pts = np.array([[2.0, 0.35, 0.2], [2.35, 0.0, 0.2]])
    out = swept_volume_scores(pts, turned[None], np.array([0.9]), ROBOT)
    assert out[0] == pytest.approx(0.9) and np.isinf(out[1])
    poses = np.stack([yaw_pose(0.0, 0.0, 0.0), yaw_pose(0.3, 0.0, 0.0)])
    both = swept_volume_scores(np.array([[0.2, 0.0, 0.1]]), poses, np.array([0.9, 0.2]), ROBOT)
    assert both[0] == pytest.approx(0.2)


def test_base_to_ground_moves_the_box_down() -> None:
    raised = RobotConfig(length=0.8, width=0.4, height=0.5, ground_margin=0.1, base_to_ground=0.5)
    pts = np.array([[0.0, 0.0, -0.45], [0.0, 0.0, 0.05]])  # just above the ground / above body
    out = swept_volume_scores(pts, np.eye(4)[None], np.array([1.0]), raised)
    assert out[0] == pytest.approx(1.0) and np.isinf(out[1])


def test_bad_tracks_are_rejected() -> None:
    with pytest.raises(InputError, match=r"\(M, 4, 4\)"):
        swept_volume_scores(np.zeros((1, 3)), np.eye(4), np.array([1.0]), ROBOT)
    with pytest.raises(InputError, match="lie in"):
        swept_volume_scores(np.zeros((1, 3)), np.eye(4)[None], np.array([1.5]), ROBOT)
    with pytest.raises(InputError, match="NaN"):
        swept_volume_scores(np.zeros((1, 3)), np.full((1, 4, 4), np.nan), np.array([1.0]), ROBOT)


# a camera 0.6 m above the ground looking along world x, pitched down 20 degrees
H, W = 60, 80
K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 40.0, (H - 1) / 2], [0.0, 0.0, 1.0]])


def camera_pose(pitch_deg: float = 20.0) -> np.ndarray:
    p = np.radians(pitch_deg)
    # optical axes (x right, y down, z forward) in world: forward = (cos p, 0, -sin p)
    z = np.array([np.cos(p), 0.0, -np.sin(p)])
    x = np.array([0.0, -1.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = [0.0, 0.0, 0.6]
    return T


def ground_depth(T_wc: np.ndarray) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_w = rays @ T_wc[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -T_wc[2, 3] / rays_w[..., 2]
    return np.where(s > 0, s, np.inf)


def test_depth_points_invert_the_projection() -> None:
    T_wc = camera_pose()
    depth = ground_depth(T_wc)
    pts, rows, cols = depth_points(depth, K, T_wc, stride=3)
    assert pts.shape[0] == rows.size == cols.size > 100
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-9)  # all on the ground plane
    uv, z = project_world(pts, K, T_wc)
    np.testing.assert_allclose(uv, np.stack([cols, rows], axis=1), atol=1e-6)
    np.testing.assert_allclose(z, depth[rows, cols], rtol=1e-9)
    # sky (inf) and invalid (0, NaN) depths give no point
    bad = depth.copy()
    bad[:, :10] = 0.0
    bad[:, 10:20] = np.nan
    assert depth_points(bad, K, T_wc, 1)[0].shape[0] < depth_points(depth, K, T_wc, 1)[0].shape[0]
    with pytest.raises(InputError, match="stride"):
        depth_points(depth, K, T_wc, 0)
    with pytest.raises(InputError, match=r"\(H, W\)"):
        depth_points(depth[None], K, T_wc, 1)


def track(n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    poses = np.stack([yaw_pose(1.5 + 0.1 * i, 0.0, 0.0) for i in range(n)])
    return poses, np.full(n, 0.95)


def labelled_pixels(depth: np.ndarray) -> np.ndarray:
    """Pixels the swept volume of :func:`track` labels in the view, as an (H, W) bool image."""
    T_wc = camera_pose()
    pts, rows, cols = depth_points(depth, K, T_wc, stride=1)
    vol = VolumeLabels(pts, rows, cols)
    vol.update(*track(), ROBOT)
    seg = (np.arange(H * W).reshape(H, W)).astype(np.int64)  # one segment per pixel
    _, hit = vol.segment_labels(seg, H * W)
    return hit.reshape(H, W)


def test_min_coverage_needs_that_share_of_a_segments_points_in_the_volume() -> None:
    T_wc = camera_pose()
    pts, rows, cols = depth_points(ground_depth(T_wc), K, T_wc, stride=1)
    vol = VolumeLabels(pts, rows, cols)
    vol.update(*track(), ROBOT)
    inside = labelled_pixels(ground_depth(T_wc))
    # segment 0: the labelled pixels and as many other ground pixels; segment 1: the labelled
    # pixels' top row and the rest of the image (a sliver of it inside the volume)
    seg = np.ones((H, W), np.int64)
    r, c = np.nonzero(inside)
    seg[inside] = 0
    top = r == r.min()
    seg[r[top], c[top]] = 1
    has_point = np.zeros((H, W), bool)
    has_point[rows, cols] = True
    others = np.flatnonzero((has_point & ~inside).ravel())[: int(inside.sum())]
    seg.ravel()[others] = 0
    labels, hit = vol.segment_labels(seg, 2)
    assert hit.tolist() == [True, True]
    labels, hit = vol.segment_labels(seg, 2, min_coverage=0.4)
    assert hit.tolist() == [True, False] and labels[0] == pytest.approx(0.95) and labels[1] == 0
    _, hit = vol.segment_labels(seg, 2, min_coverage=0.6)
    assert not hit.any()


def test_volume_labels_the_track_on_open_ground_like_the_footprint() -> None:
    T_wc = camera_pose()
    hit = labelled_pixels(ground_depth(T_wc))
    polys, scores = footprint_track(*track(), ROBOT)
    _, touched = reproject_track(polys, scores, K, T_wc, H, W)
    assert hit.sum() > 50
    # on open ground both label the same pixels, up to the polygon borders
    assert (hit & touched).sum() / (hit | touched).sum() > 0.8


def test_an_occluder_in_front_of_the_track_is_not_labelled() -> None:
    T_wc = camera_pose()
    depth = ground_depth(T_wc)
    # a wall 1.0 m in front of the camera covering the middle of the view (it hides the track)
    depth[:, 25:55] = np.minimum(depth[:, 25:55], 1.0)
    hit = labelled_pixels(depth)
    polys, scores = footprint_track(*track(), ROBOT)
    _, touched = reproject_track(polys, scores, K, T_wc, H, W)
    assert touched[:, 25:55].sum() > 20  # the footprint paints the wall with the path's score
    assert not hit[:, 25:55].any()  # the volume does not


def test_tall_grass_inside_the_body_height_is_labelled() -> None:
    T_wc = camera_pose()
    depth = ground_depth(T_wc)
    # a vertical sheet of grass blades 2.0 m ahead across the track, 0.8 m tall
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_w = rays @ T_wc[:3, :3].T
    s = (2.0 - T_wc[0, 3]) / rays_w[..., 0]
    z = T_wc[2, 3] + s * rays_w[..., 2]
    y = s * rays_w[..., 1]
    blade = (s > 0) & (z > 0) & (z < 0.8) & (np.abs(y) < 0.6) & (s < depth)
    depth = np.where(blade, s, depth)
    hit = labelled_pixels(depth)
    in_body = blade & (z < ROBOT.height) & (np.abs(y) < ROBOT.width / 2 - 0.02)
    above = blade & (z > ROBOT.height + 0.02)
    assert in_body.sum() > 10 and hit[in_body].mean() > 0.95
    assert above.sum() > 5 and not hit[above].any()
