"""Supervision graph: ring buffer of footprint nodes spaced by d_sup (paper III-C)."""

from __future__ import annotations

import numpy as np
import pytest

from wvn.config import GraphConfig
from wvn.errors import InputError
from wvn.graphs import SupervisionGraph


def _at(x: float, y: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, 0.0]
    return T


def test_ring_buffer_evicts_oldest_by_count() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=5, d_sup=0.1))
    for i in range(12):
        assert g.add(float(i), _at(0.1 * i), 0.05 * i)
    assert len(g) == 5
    poses, scores = g.track()
    assert poses.shape == (5, 4, 4)
    np.testing.assert_allclose(poses[:, 0, 3], [0.7, 0.8, 0.9, 1.0, 1.1])  # oldest first
    np.testing.assert_allclose(scores, [0.35, 0.40, 0.45, 0.50, 0.55])
    assert g.length == pytest.approx(0.4)


def test_no_node_when_moved_less_than_d_sup_and_pessimistic_score() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=10, d_sup=0.1))
    assert g.add(0.0, _at(0.0), 0.9)
    # standing / stuck: small motion, the score drops; no node, the last keeps the minimum
    assert not g.add(0.1, _at(0.05), 0.3)
    assert not g.add(0.2, _at(0.03, 0.05), 0.6)
    assert len(g) == 1 and g.track()[1].tolist() == [0.3]
    # distance is measured from the last node, not the last sample
    assert not g.add(0.3, _at(0.0999), 0.8)
    assert g.add(0.4, _at(0.1001), 0.8)
    assert len(g) == 2 and g.track()[1].tolist() == [0.3, 0.8]


def test_bad_input_keeps_state() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=10, d_sup=0.1))
    for i in range(3):
        g.add(float(i), _at(0.2 * i), 0.9)
    before = g.track()
    bad = _at(1.0)
    bad[1, 3] = np.nan
    with pytest.raises(InputError, match="T_world_base contains NaN"):
        g.add(5.0, bad, 0.5)
    with pytest.raises(InputError, match="timestamp went backwards"):
        g.add(1.5, _at(1.0), 0.5)
    with pytest.raises(InputError, match=r"score must be a finite number in \[0, 1\]"):
        g.add(5.0, _at(1.0), float("nan"))
    with pytest.raises(InputError, match=r"score must be a finite number in \[0, 1\]"):
        g.add(5.0, _at(1.0), 1.2)
    with pytest.raises(InputError, match="timestamp must be finite"):
        g.add(float("inf"), _at(1.0), 0.5)
    after = g.track()
    np.testing.assert_array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])
    # a rejected backwards sample did not move the clock: t = 2.5 is still accepted
    assert g.add(2.5, _at(1.0), 0.5)


def test_track_is_a_copy_and_reset() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=4, d_sup=0.1))
    pose = _at(0.0)
    g.add(0.0, pose, 1.0)
    pose[0, 3] = 99.0  # the caller's array changes later
    poses, _ = g.track()
    poses[0, 0, 3] = -5.0
    assert g.track()[0][0, 0, 3] == 0.0
    g.reset()
    assert len(g) == 0 and g.track()[0].shape == (0, 4, 4)
    assert g.add(-1.0, _at(0.0), 1.0)  # time restarts after reset


def test_revise_rescores_each_node_from_its_own_samples() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=10, d_sup=0.1))
    for i in range(4):  # nodes at t = 0, 1, 2, 3 with the causal scores
        g.add(float(i), _at(0.1 * i), 0.5)
    t = np.array([0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    # samples 0.5 and 1.0 final; the rest provisional
    assert g.revise(t, [0.9, 0.2, 0.6, 0.95, 0.9, 0.8], n_final=2) == 4
    np.testing.assert_allclose(g.track()[1], [0.9, 0.2, 0.9, 0.8])
    # a later pass raises a provisional score, never below a final one
    assert g.revise(t[2:], [0.99, 0.99, 0.99, 0.99], n_final=4) == 3
    np.testing.assert_allclose(g.track()[1], [0.9, 0.2, 0.99, 0.99])
    assert g.revise(np.array([3.5]), [1.0], n_final=0) == 1
    np.testing.assert_allclose(g.track()[1], [0.9, 0.2, 0.99, 0.99])  # node 3's final is 0.99


def test_revise_ignores_samples_older_than_the_track_and_checks_input() -> None:
    g = SupervisionGraph(GraphConfig(n_sup=2, d_sup=0.1))
    for i in range(3):  # the node at t = 0 is evicted
        g.add(float(i), _at(0.1 * i), 0.5)
    assert g.revise(np.array([0.5]), [0.0], n_final=1) == 0
    np.testing.assert_allclose(g.track()[1], [0.5, 0.5])
    with pytest.raises(InputError, match="one length"):
        g.revise(np.array([1.0, 2.0]), [0.5], n_final=0)
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        g.revise(np.array([1.0]), [1.5], n_final=0)
    np.testing.assert_allclose(g.track()[1], [0.5, 0.5])
