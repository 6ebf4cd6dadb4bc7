"""Reprojection of footprints into camera views and per-segment labels (paper III-C)."""

from __future__ import annotations

import numpy as np
import pytest

from wvn.config import RobotConfig
from wvn.errors import InputError
from wvn.supervision.footprint import footprint_polygon, footprint_track
from wvn.supervision.reprojection import (
    backproject,
    clip_polygon_near,
    project_world,
    reproject_track,
    segment_labels,
)

# Optical frame looking along world +x from 1 m above the ground (x right = world -y, y down).
T_FORWARD = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]]
)


def _K(f: float, h: int, w: int) -> np.ndarray:
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _pose(x: float, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def test_projection_round_trip() -> None:
    rng = np.random.default_rng(0)
    K = np.array([[320.0, 0.5, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    T = np.eye(4)
    T[:3, :3] = q * np.sign(np.linalg.det(q))
    T[:3, 3] = rng.normal(size=3)
    pts_cam = np.column_stack(
        [rng.uniform(-2, 2, 50), rng.uniform(-2, 2, 50), rng.uniform(0.5, 9, 50)]
    )
    pts = pts_cam @ T[:3, :3].T + T[:3, 3]
    uv, depth = project_world(pts, K, T)
    np.testing.assert_allclose(depth, pts_cam[:, 2])
    np.testing.assert_allclose(backproject(uv, depth, K, T), pts, atol=1e-9)
    # a point behind the camera has no pixel
    uv_back, d_back = project_world(T[:3, :3] @ [0.0, 0.0, -1.0] + T[:3, 3], K, T)
    assert np.isnan(uv_back).all() and d_back[0] == pytest.approx(-1.0)


def test_footprint_two_metres_ahead_lands_bottom_centre() -> None:
    h, w, f = 480, 480, 300.0
    K = _K(f, h, w)
    L, W = 0.8, 0.5
    poly = footprint_polygon(_pose(2.0), L, W, 0.0)
    S, touched = reproject_track(poly[None], [0.7], K, T_FORWARD, h, w)
    rows, cols = np.nonzero(touched)
    assert cols.mean() == pytest.approx((w - 1) / 2, abs=1.0)  # centred
    assert rows.min() > h / 2 + 0.25 * h / 2  # in the bottom part, below the horizon
    # rows span f h / X for X in [1.6, 2.4]
    assert rows.min() == pytest.approx((h - 1) / 2 + f / 2.4, abs=1.5)
    assert rows.max() == pytest.approx((h - 1) / 2 + f / 1.6, abs=1.5)
    # analytic image area of a ground rectangle: f^2 h W / 2 (1/X1^2 - 1/X2^2)
    area = f**2 * 1.0 * W / 2 * (1 / 1.6**2 - 1 / 2.4**2)
    assert touched.sum() == pytest.approx(area, rel=0.03)
    assert np.all(S[touched] == np.float32(0.7)) and np.all(S[~touched] == 0.0)


def test_near_plane_clipping_no_wraparound() -> None:
    h, w = 240, 320
    K = _K(200.0, h, w)
    # a ribbon from 3 m behind the camera to 3 m ahead, and the same one starting at 0.5 m ahead
    # (the ground between 0.05 m and 0.5 m is below the field of view)
    long = np.array([[-3.0, 0.3, 0.0], [-3.0, -0.3, 0.0], [3.0, -0.3, 0.0], [3.0, 0.3, 0.0]])
    visible = long.copy()
    visible[:2, 0] = 0.5
    _, t_long = reproject_track(long[None], [1.0], K, T_FORWARD, h, w)
    _, t_vis = reproject_track(visible[None], [1.0], K, T_FORWARD, h, w)
    assert t_vis.sum() > 500
    np.testing.assert_array_equal(t_long, t_vis)
    # fully behind the camera: nothing
    behind = long.copy()
    behind[2:, 0] = -1.0
    _, t_behind = reproject_track(behind[None], [1.0], K, T_FORWARD, h, w)
    assert not t_behind.any()


def test_clip_polygon_near() -> None:
    sq = np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    out = clip_polygon_near(sq, 0.5)
    assert out.shape == (4, 3) and np.all(out[:, 2] >= 0.5 - 1e-12)
    assert sorted(out[:, 2].tolist()) == [0.5, 0.5, 1.0, 1.0]
    assert clip_polygon_near(sq, 2.0).shape == (0, 3)


def _down_camera(height: float) -> np.ndarray:
    """Optical frame at ``height`` above the origin looking straight down (x = world x)."""
    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
    T[2, 3] = height
    return T


def _ground_polygon(uv: list[tuple[float, float]], K: np.ndarray, T: np.ndarray) -> np.ndarray:
    return backproject(np.array(uv), np.full(len(uv), T[2, 3]), K, T)


def test_labels_of_footprint_covering_one_quadrant() -> None:
    h = w = 64
    K, T = _K(64.0, h, w), _down_camera(2.0)
    segments = np.zeros((h, w), np.int64)
    segments[:32, 32:] = 1
    segments[32:, :32] = 2
    segments[32:, 32:] = 3
    # bottom-right quadrant: pixel centres 32..63, edges halfway to the neighbours, beyond the image
    quad = _ground_polygon([(31.5, 31.5), (80.0, 31.5), (80.0, 80.0), (31.5, 80.0)], K, T)
    assert np.allclose(quad[:, 2], 0.0)
    S, touched = reproject_track(quad[None], [0.8], K, T, h, w)
    np.testing.assert_array_equal(touched, segments == 3)
    np.testing.assert_allclose(segment_labels(S, touched, segments, 4), [0.0, 0.0, 0.0, 0.8])
    # add the left half of quadrant 2 with score 0.4: its label is the mean over touched pixels
    half = _ground_polygon([(-10.0, 31.5), (15.5, 31.5), (15.5, 80.0), (-10.0, 80.0)], K, T)
    S, touched = reproject_track(np.stack([quad, half]), [0.8, 0.4], K, T, h, w)
    assert touched[32:, :16].all() and not touched[32:, 16:32].any()
    np.testing.assert_allclose(segment_labels(S, touched, segments, 4), [0.0, 0.0, 0.4, 0.8])


@pytest.mark.parametrize(
    ("overlap", "order", "expected"),
    [("min", [0, 1], 0.2), ("max", [0, 1], 0.8), ("last", [0, 1], 0.8), ("last", [1, 0], 0.2)],
)
def test_overlap_rules(overlap: str, order: list[int], expected: float) -> None:
    h = w = 40
    K, T = _K(40.0, h, w), _down_camera(1.0)
    a = _ground_polygon([(5.0, 5.0), (25.0, 5.0), (25.0, 25.0), (5.0, 25.0)], K, T)
    b = _ground_polygon([(15.0, 15.0), (35.0, 15.0), (35.0, 35.0), (15.0, 35.0)], K, T)
    polys, scores = np.stack([a, b])[order], np.array([0.2, 0.8])[order]
    S, touched = reproject_track(polys, scores, K, T, h, w, overlap=overlap)  # type: ignore[arg-type]
    assert S[20, 20] == pytest.approx(expected)  # overlap
    assert S[8, 8] == pytest.approx(0.2) and S[32, 32] == pytest.approx(0.8)
    assert not touched[2, 38]


def test_track_of_a_walk_labels_the_path_segments() -> None:
    """The robot walks 3 m straight ahead of the camera: the path's segments get its score."""
    h, w = 96, 128
    K = _K(80.0, h, w)
    robot = RobotConfig(length=0.8, width=0.4, base_to_ground=0.0)
    poses = np.stack([_pose(0.5 + 0.1 * i) for i in range(31)])
    polys, scores = footprint_track(poses, np.full(31, 0.9), robot)
    S, touched = reproject_track(polys, scores, K, T_FORWARD, h, w)
    grid = (np.arange(h)[:, None] // 24) * 4 + np.arange(w)[None, :] // 32  # 4 x 4 cells
    labels = segment_labels(S, touched, grid, 16)
    bottom_centre = [13, 14]
    assert np.allclose(labels[bottom_centre], 0.9)
    assert np.all(labels[:4] == 0.0)  # the top row sees the sky
    assert labels[[12, 15]].max() == 0.0  # bottom corners: grass beside the path


def test_segment_labels_known_values_and_errors() -> None:
    S = np.array([[0.2, 0.4, 0.0], [1.0, 0.0, 0.0]], np.float32)
    touched = np.array([[True, True, False], [True, False, False]])
    seg = np.array([[0, 0, 0], [1, 2, 2]], np.uint8)
    np.testing.assert_allclose(segment_labels(S, touched, seg, 4), [0.3, 1.0, 0.0, 0.0])
    assert segment_labels(S, touched, seg, 4).dtype == np.float32
    with pytest.raises(InputError, match=r"segment ids must lie in \[0, 2\)"):
        segment_labels(S, touched, seg, 2)
    with pytest.raises(InputError, match="share one"):
        segment_labels(S, touched[:1], seg, 4)
    with pytest.raises(InputError, match="integer ids"):
        segment_labels(S, touched, seg.astype(float), 4)


def test_reproject_track_errors() -> None:
    K, T = _K(40.0, 40, 40), _down_camera(1.0)
    poly = np.zeros((1, 4, 3))
    with pytest.raises(InputError, match=r"scores must have shape \(1,\)"):
        reproject_track(poly, [0.5, 0.5], K, T, 40, 40)
    with pytest.raises(InputError, match=r"shape \(M, P>=3, 3\)"):
        reproject_track(np.zeros((1, 2, 3)), [0.5], K, T, 40, 40)
    bad = T.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="T_world_cam contains NaN"):
        reproject_track(poly, [0.5], K, bad, 40, 40)
    with pytest.raises(InputError, match="overlap must be"):
        reproject_track(poly, [0.5], K, T, 40, 40, overlap="mean")  # type: ignore[arg-type]
    S, touched = reproject_track(np.zeros((0, 4, 3)), [], K, T, 40, 40)
    assert S.shape == (40, 40) and not touched.any()
