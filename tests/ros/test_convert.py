"""The node's message encoders (wvn.ros.convert): layouts a viewer relies on."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("visualization_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")
pytest.importorskip("diagnostic_msgs.msg", reason="ROS 2 wheels absent: pip install -e '.[ros]'")

from std_msgs.msg import Header

from wvn.ros.convert import (
    diagnostic_array,
    footprint_markers,
    occupancy_grid,
    overlay_rgb,
    path_msg,
)


def test_the_occupancy_grid_is_row_major_in_y_with_x_fastest() -> None:
    trav = np.full((4, 3), np.nan)  # axis 0: x (4 cells), axis 1: y (3 cells)
    trav[3, 0] = 1.0  # largest x, smallest y
    trav[0, 2] = 0.25  # smallest x, largest y
    grid = occupancy_grid(Header(frame_id="world"), trav, np.array([1.0, -2.0]), 0.5)
    assert (grid.info.width, grid.info.height) == (4, 3)
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == (1.0, -2.0)
    data = np.array(grid.data).reshape(3, 4)  # rows: y, columns: x
    assert data[0, 3] == 0 and data[2, 0] == 75
    assert np.sum(data == -1) == 10


def test_a_path_keeps_order_poses_and_stamps() -> None:
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = (1.0, 2.0, 0.5)
    c, s = np.cos(0.5), np.sin(0.5)
    T[1, :2, :2] = [[c, -s], [s, c]]
    msg = path_msg(Header(frame_id="world"), T, np.array([1.25, 2.5]))
    second = msg.poses[1]
    assert (second.header.stamp.sec, second.header.stamp.nanosec) == (2, 500_000_000)
    assert second.header.frame_id == "world"
    p, q = second.pose.position, second.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 0.5)
    assert q.z == pytest.approx(np.sin(0.25)) and q.w == pytest.approx(np.cos(0.25))


def test_footprint_colours_follow_the_scores() -> None:
    quads = np.zeros((2, 4, 3))
    quads[:, :, 0] = [0, 1, 1, 0]
    quads[:, :, 1] = [0, 0, 1, 1]
    (marker,) = footprint_markers(Header(), quads, np.array([0.0, 1.0])).markers
    assert len(marker.points) == 12
    assert [c.g for c in marker.colors] == [0.0] * 6 + [1.0] * 6
    assert [c.r for c in marker.colors] == [1.0] * 6 + [0.0] * 6
    (empty,) = footprint_markers(Header(), np.zeros((0, 4, 3)), np.zeros(0)).markers
    assert empty.action == empty.DELETE


def test_the_overlay_blends_and_outlines_the_mask() -> None:
    rgb = np.full((10, 10, 3), 100, np.uint8)
    trav = np.zeros((10, 10), np.float32)
    trav[:, 5:] = 1.0
    out = overlay_rgb(rgb, trav, trav >= 0.5)
    assert out.shape == rgb.shape and out.dtype == np.uint8
    assert np.all(out[:, 4:6] == 255)  # the boundary
    assert not np.array_equal(out[:, 0], out[:, 9])  # blue low, red high


def test_diagnostic_values_are_strings() -> None:
    msg = diagnostic_array(Header(), "wvn: pipeline", 1, "2 dropped", {"a": 0.123456, "b": 3})
    (status,) = msg.status
    assert status.level == b"\x01" and status.message == "2 dropped"
    assert [(kv.key, kv.value) for kv in status.values] == [("a", "0.1235"), ("b", "3")]
