"""Footprint polygons and the footprint track of the supervision graph (paper III-C)."""

from __future__ import annotations

import numpy as np
import pytest

from wvn.config import RobotConfig
from wvn.errors import InputError
from wvn.supervision.footprint import footprint_polygon, footprint_track


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, z]
    return T


def _signed_area_xy(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_footprint_polygon_identity() -> None:
    poly = footprint_polygon(np.eye(4), length=0.8, width=0.4, ground_offset=0.5)
    np.testing.assert_allclose(
        poly, [[0.4, -0.2, -0.5], [0.4, 0.2, -0.5], [-0.4, 0.2, -0.5], [-0.4, -0.2, -0.5]]
    )
    assert _signed_area_xy(poly) == pytest.approx(0.8 * 0.4)  # counter-clockwise from above


def test_footprint_polygon_follows_pose() -> None:
    poly = footprint_polygon(_pose(1.0, 2.0, 0.5, yaw=np.pi / 2), 0.8, 0.4, ground_offset=0.5)
    assert np.allclose(poly[:, 2], 0.0)  # on the ground
    front = poly[:2].mean(axis=0)
    np.testing.assert_allclose(front, [1.0, 2.4, 0.0], atol=1e-12)  # robot faces world +y


def test_footprint_polygon_rejects_nan_pose() -> None:
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(InputError, match="T_world_base contains NaN"):
        footprint_polygon(T, 0.8, 0.4, 0.0)


def test_footprint_track_interleaves_rects_and_ribbons() -> None:
    robot = RobotConfig(length=0.8, width=0.4, base_to_ground=0.0)
    poses = np.stack([_pose(0.1 * i, 0.0, 0.0) for i in range(3)])
    polys, scores = footprint_track(poses, np.array([0.9, 0.5, 0.1]), robot)
    assert polys.shape == (5, 4, 3)
    np.testing.assert_allclose(scores, [0.9, 0.5, 0.5, 0.1, 0.1])  # ribbons: newer end's score
    np.testing.assert_allclose(polys[0], footprint_polygon(poses[0], 0.8, 0.4, 0.0))
    # ribbon 0 -> 1: left_0, right_0, right_1, left_1
    np.testing.assert_allclose(
        polys[1], [[0.0, 0.2, 0.0], [0.0, -0.2, 0.0], [0.1, -0.2, 0.0], [0.1, 0.2, 0.0]], atol=1e-12
    )
    assert polys[..., 0].min() == pytest.approx(-0.4) and polys[..., 0].max() == pytest.approx(0.6)


def test_footprint_track_ground_offset_and_turning() -> None:
    robot = RobotConfig(length=0.6, width=0.3, base_to_ground=0.45)
    poses = np.stack([_pose(np.cos(a), np.sin(a), 0.45, yaw=a + np.pi / 2) for a in (0.0, 0.2)])
    polys, _ = footprint_track(poses, np.ones(2), robot)
    assert np.allclose(polys[..., 2], 0.0)
    ribbon = polys[1]
    # on a left turn around the origin the left side points lie on the inner circle
    np.testing.assert_allclose(np.linalg.norm(ribbon[[0, 3], :2], axis=1), 0.85)
    np.testing.assert_allclose(np.linalg.norm(ribbon[[1, 2], :2], axis=1), 1.15)


def test_footprint_track_edge_cases_and_errors() -> None:
    robot = RobotConfig()
    polys, scores = footprint_track(np.zeros((0, 4, 4)), np.zeros(0), robot)
    assert polys.shape == (0, 4, 3) and scores.shape == (0,)
    polys, scores = footprint_track(np.eye(4)[None], [0.3], robot)
    assert polys.shape == (1, 4, 3) and scores.tolist() == [0.3]
    with pytest.raises(InputError, match=r"scores must have shape \(2,\)"):
        footprint_track(np.stack([np.eye(4)] * 2), [0.3], robot)
    with pytest.raises(InputError, match=r"lie in \[0, 1\]"):
        footprint_track(np.eye(4)[None], [1.5], robot)
    bad = np.stack([np.eye(4)] * 2)
    bad[1, 1, 3] = np.inf
    with pytest.raises(InputError, match=r"T_world_base\[1\] contains NaN or infinite"):
        footprint_track(bad, [0.3, 0.3], robot)
    with pytest.raises(InputError, match=r"shape \(N, 4, 4\)"):
        footprint_track(np.eye(4), [0.3], robot)
