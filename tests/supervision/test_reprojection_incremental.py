"""Incremental auxiliary images (AuxiliaryImage) and the graph interaction built on them.

Each must give, bit for bit, what reprojecting the whole current footprint track gives.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

import wvn.pipeline
from wvn import CameraInfo, WVNPipeline
from wvn.config import GraphConfig, RobotConfig, load_config_dict
from wvn.errors import InputError
from wvn.graphs import MissionGraph, MissionNode, SupervisionGraph
from wvn.supervision import footprint_track
from wvn.supervision.reprojection import (
    AuxiliaryImage,
    reproject_track,
    segment_labels,
    update_auxiliary_images,
)

H, W = 60, 80
PITCH = np.deg2rad(15.0)
# optical frame 0.6 m up, 0.4 m ahead of the base, pitched down: sees the ground ahead
_R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_R_PITCH = np.array(
    [[np.cos(PITCH), 0.0, np.sin(PITCH)], [0.0, 1.0, 0.0], [-np.sin(PITCH), 0.0, np.cos(PITCH)]]
)
T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = _R_PITCH @ _R
T_BASE_CAM[:3, 3] = (0.4, 0.0, 0.6)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)


def pose(x: float, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


def walk(seed: int, n: int = 90) -> list[tuple[np.ndarray, float, float]]:
    """(pose, measured speed, commanded speed) every 5 cm: a winding path, a stuck phase (pushing,
    not moving), then a tight circle (radius 0.5 m) on which footprints still in view of nodes
    in range leave the ring buffer."""
    rng = np.random.default_rng(seed)
    x = y = yaw = 0.0
    out = []
    for i in range(n):
        stuck = 40 <= i < 48
        if not stuck:
            turn = 0.1 if i >= 60 else 0.05 * np.sin(0.08 * i + seed)
            yaw += turn + rng.normal(0.0, 0.01)
            x, y = x + 0.05 * np.cos(yaw), y + 0.05 * np.sin(yaw)
        v = 0.0 if stuck else float(rng.uniform(0.3, 0.8))
        out.append((pose(x, y, yaw), v, 0.8))
    return out


def track_at(samples: list[tuple[np.ndarray, float, float]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Footprint polygons and scores of a supervision graph after each sample."""
    g = SupervisionGraph(GraphConfig(n_sup=12, d_sup=0.1))
    rng = np.random.default_rng(1)
    out = []
    for k, (T, v, _) in enumerate(samples):
        g.add(0.1 * k, T, float(np.clip(v + rng.normal(0.0, 0.2), 0.0, 1.0)))
        poses, scores = g.track()
        out.append(footprint_track(poses, scores, RobotConfig(length=0.6, width=0.4)))
    return out


@pytest.mark.parametrize("overlap", ["min", "max", "last"])
def test_update_equals_reprojecting_the_whole_track(overlap: Any) -> None:
    tracks = track_at(walk(0))
    samples = walk(0)
    # views placed along the walk: each sees the track grow ahead, then leave the ring buffer
    views = [samples[i][0] @ T_BASE_CAM for i in (5, 20, 35, 50)]
    images = [AuxiliaryImage(CAMERA.K, T, H, W, overlap) for T in views]
    filled = np.zeros(len(views), int)
    totals = np.zeros(len(views), int)
    for polygons, scores in tracks:
        for k, (T, img) in enumerate(zip(views, images, strict=True)):
            filled[k] += img.update(polygons, scores)
            totals[k] += len(scores)
            S, touched = reproject_track(polygons, scores, CAMERA.K, T, H, W, overlap)
            np.testing.assert_array_equal(img.touched, touched)
            np.testing.assert_array_equal(img.S, S)
            assert img.S.dtype == np.float32
    assert all(img.touched.any() for img in images)
    if overlap == "min":  # fills a small part of what the full recomputation fills
        assert filled.sum() < 0.5 * totals.sum()
    else:
        np.testing.assert_array_equal(filled, totals)


def test_min_fills_only_new_and_lowered_polygons_and_restarts_when_one_leaves() -> None:
    poses = np.stack([pose(1.0), pose(1.5), pose(2.0)])
    polygons, scores = footprint_track(poses, [0.9, 0.8, 0.7], RobotConfig())
    T = pose(0.0) @ T_BASE_CAM
    img = AuxiliaryImage(CAMERA.K, T, H, W)
    assert img.update(polygons[:3], scores[:3]) == 3
    assert img.update(polygons[:3], scores[:3]) == 0  # nothing new
    lowered = scores[:5].copy()
    lowered[2] = 0.2  # the newest node's score drops (a stuck robot)
    assert img.update(polygons[:5], lowered) == 3  # two new polygons and the lowered one
    raised = lowered.copy()
    raised[2] = 0.95  # a min cannot forget: repaint all
    assert img.update(polygons[:5], raised) == 5
    assert img.update(polygons[2:5], raised[2:5]) == 3  # the oldest left the track: repaint
    S, touched = reproject_track(polygons[2:5], raised[2:5], CAMERA.K, T, H, W)
    np.testing.assert_array_equal(img.S, S)
    np.testing.assert_array_equal(img.touched, touched)
    assert img.update(np.zeros((0, 4, 3)), []) == 0
    assert not img.touched.any() and not img.S.any()


def test_batch_of_views_equals_each_alone_and_labels_equal_segment_labels() -> None:
    tracks = track_at(walk(2, 40))
    samples = walk(2, 40)
    views = [samples[i][0] @ T_BASE_CAM for i in (0, 4, 12)]
    views.append(pose(3.0, 0.0, np.pi) @ T_BASE_CAM)  # looking back along the track
    batch = [AuxiliaryImage(CAMERA.K, T, H, W) for T in views]
    alone = [AuxiliaryImage(CAMERA.K, T, H, W) for T in views]
    rng = np.random.default_rng(0)
    seg = rng.integers(0, 30, (H, W))
    for polygons, scores in tracks[::3]:
        got = update_auxiliary_images(batch, [polygons] * 4, [scores] * 4)
        assert got == [img.update(polygons, scores) for img in alone]
        for a, b in zip(batch, alone, strict=True):
            np.testing.assert_array_equal(a.S, b.S)
            labels, hit = a.segment_labels(seg, 32)
            np.testing.assert_array_equal(labels, segment_labels(a.S, a.touched, seg, 32))
            np.testing.assert_array_equal(hit, np.bincount(seg[a.touched], minlength=32) > 0)
    assert batch[0].touched.any() and batch[0].nbytes >= H * W * 4
    assert update_auxiliary_images([], [], []) == []


def test_min_coverage_leaves_segments_touched_at_their_edge_unlabelled() -> None:
    """A footprint straddling two segments labels the one it covers mostly, not the other."""
    polygons, _ = track_at(walk(2, 40))[20]
    aux = AuxiliaryImage(CAMERA.K, pose(0.0) @ T_BASE_CAM, H, W)
    aux.update(polygons, np.full(len(polygons), 0.8))
    touched = aux.touched
    rows, cols = np.flatnonzero(touched.any(axis=1)), np.flatnonzero(touched.any(axis=0))
    # segment 0: the touched pixels; 2: a block of the rows they span that reaches 2 columns into
    # the footprint's left edge; 1: everything else
    seg = np.where(touched, 0, 1)
    seg[rows[0] : rows[-1] + 1, max(cols[0] - 20, 0) : cols[0] + 2] = 2
    share = np.bincount(seg[touched], minlength=3) / np.bincount(seg.ravel(), minlength=3)
    assert share[0] > 0.5 and 0.0 < share[2] < 0.25 and share[1] == 0.0
    labels, hit = aux.segment_labels(seg, 3)
    assert hit.tolist() == [True, False, True]
    labels, hit = aux.segment_labels(seg, 3, min_coverage=0.3)
    assert hit.tolist() == [True, False, False]
    assert labels[0] == pytest.approx(0.8) and labels[2] == 0.0
    seg[0, 0] = 0  # one untouched pixel: segment 0 is no longer covered wholly
    labels, hit = aux.segment_labels(seg, 3, min_coverage=1.0 - 0.5 / (seg == 0).sum())
    assert not hit.any() and not labels.any()


@pytest.mark.parametrize("overlap", ["min", "last"])
def test_kept_footprints_stay_painted_after_leaving_the_track(overlap: Any) -> None:
    """``keep``: S is that of every polygon any update gave the view, not the current track's.

    A low-scored stretch (stuck in mud) is painted, then leaves the ring buffer while a high-scored
    footprint reaching over the same pixels is painted: without ``keep`` those pixels turn high,
    with it the lowest score stays, and the state survives a round trip through its arrays."""
    robot = RobotConfig(length=0.8, width=0.4)
    T_view = pose(0.0) @ T_BASE_CAM
    poses = np.stack([pose(x) for x in (1.0, 1.1, 1.2, 1.5, 1.8)])
    low = footprint_track(poses[:3], [0.1, 0.1, 0.1], robot)  # stuck at 1.0-1.2 m
    later = footprint_track(poses[3:], [0.9, 0.9], robot)  # the ring buffer moved on
    img = {k: AuxiliaryImage(CAMERA.K, T_view, H, W, overlap, keep=k) for k in (False, True)}
    for aux in img.values():
        aux.update(*low)
        assert aux.touched.any() and aux.S[aux.touched].max() == pytest.approx(0.1)
        aux.update(*later)
    S_track = reproject_track(*later, CAMERA.K, T_view, H, W, overlap)[0]
    assert np.array_equal(img[False].S, S_track)  # the paper: the current track only
    kept = img[True]
    both = np.concatenate([low[0], later[0]]), np.concatenate([low[1], later[1]])
    assert np.array_equal(kept.S, reproject_track(*both, CAMERA.K, T_view, H, W, overlap)[0])
    assert (kept.touched & ~img[False].touched).sum() > 10  # the stuck stretch stays painted
    low_under_high = (S_track > 0.5) & (kept.S < 0.5)  # the high footprint's rear half
    assert low_under_high.sum() > 10 if overlap == "min" else not low_under_high.any()
    back = AuxiliaryImage.from_arrays(kept.to_arrays())
    assert back.keep and np.array_equal(back.S, kept.S)
    back.update(*footprint_track(poses[3:], [0.9, 0.9], robot))
    assert np.array_equal(back.S, kept.S)  # nothing new, nothing lost
    old = {k: v for k, v in img[False].to_arrays().items() if k != "keep"}
    assert not AuxiliaryImage.from_arrays(old).keep  # states written before the option


def test_auxiliary_image_errors() -> None:
    T = pose(0.0) @ T_BASE_CAM
    with pytest.raises(InputError, match="overlap must be"):
        AuxiliaryImage(CAMERA.K, T, H, W, "mean")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="image size must be positive"):
        AuxiliaryImage(CAMERA.K, T, 0, W)
    img = AuxiliaryImage(CAMERA.K, T, H, W)
    poly = np.zeros((1, 4, 3))
    with pytest.raises(InputError, match=r"scores must have shape \(1,\)"):
        img.update(poly, [0.5, 0.5])
    with pytest.raises(InputError, match="need one track per view, got 1 views, 2 polygon"):
        update_auxiliary_images([img], [poly, poly], [[0.5]])
    before = img.update(footprint_track(np.stack([pose(1.0)]), [0.5], RobotConfig())[0], [0.5])
    assert before == 1 and img.touched.any()
    with pytest.raises(InputError, match="polygons_world contains NaN"):
        update_auxiliary_images(
            [img, img], [np.zeros((0, 4, 3)), np.full((1, 4, 3), np.nan)], [[], [0.5]]
        )
    assert img.touched.any()  # a bad track changes no view
    other = AuxiliaryImage(CAMERA.K, T, H + 1, W)
    with pytest.raises(InputError, match="views must share size and near plane"):
        update_auxiliary_images([img, other], [poly, poly], [[0.5], [0.5]])


def _node(graph: MissionGraph, i: int, T: np.ndarray, seg: np.ndarray) -> MissionNode:
    n = int(seg.max()) + 1
    node = MissionNode(
        id=i,
        t=float(i),
        T_world_base=T,
        T_world_cam=T @ T_BASE_CAM,
        K=CAMERA.K,
        segments=seg,
        features=torch.zeros(n, 2),
        labels=np.zeros(n, np.float32),
    )
    graph.add(node)
    return node


def test_mission_graph_keeps_relabel_state_until_freeze_or_eviction() -> None:
    """Eviction takes the oldest frozen node first (it can never be relabelled), else the
    oldest node; its relabel state goes with it."""
    g = MissionGraph(GraphConfig(max_mission_nodes=2))
    seg = np.zeros((H, W), np.int64)
    a, b = _node(g, 0, pose(0.0), seg), _node(g, 1, pose(1.0), seg)
    base = g.memory_bytes()
    img = AuxiliaryImage(CAMERA.K, a.T_world_cam, H, W)
    g.set_relabel_state(a, img)
    g.set_relabel_state(b, AuxiliaryImage(CAMERA.K, b.T_world_cam, H, W))
    assert g.relabel_state(a) is img
    assert g.memory_bytes() == base + 2 * H * W * 4
    g.freeze(b)
    assert g.relabel_state(b) is None
    g.set_relabel_state(b, img)  # ignored: frozen
    assert g.relabel_state(b) is None
    c = _node(g, 2, pose(2.0), seg)  # evicts b, the oldest frozen node, before the older a
    assert g.get(b.id) is None and g.relabel_state(a) is img
    _node(g, 3, pose(3.0), seg)  # none frozen: evicts the oldest, a, with its state
    assert g.get(a.id) is None and g.relabel_state(a) is None and g.get(c.id) is c
    assert g.memory_bytes() < base + H * W * 4


@pytest.mark.parametrize("overlap", ["min", "last"])
def test_pipeline_labels_equal_the_full_recomputation(overlap: str, monkeypatch: Any) -> None:
    """A turning walk with a stuck phase: after every new mission node, every node's labels equal
    those of reprojecting the whole track into each node in range (the merge included)."""
    cfg = load_config_dict(
        {
            "backbone": {"name": "classical", "input_size": [H, W]},
            "graph": {
                "n_sup": 12,
                "d_sup": 0.1,
                "d_mis": 0.2,
                "overlap": overlap,
                "reproject_range": None,  # n_sup * d_sup = 1.2 m: nodes freeze on the walk
            },
            "robot": {"length": 0.6, "width": 0.4},
        }
    )
    pipe = WVNPipeline(cfg)
    filled: list[int] = []
    real = wvn.pipeline.update_auxiliary_images

    def recording(*args: Any) -> list[int]:
        out = real(*args)
        filled.extend(out)
        return out

    monkeypatch.setattr(wvn.pipeline, "update_auxiliary_images", recording)
    rng = np.random.default_rng(5)
    cells = rng.uniform((0, 0), (H, W), (25, 2))
    v, u = np.mgrid[0:H, 0:W]
    seg = ((v[..., None] - cells[:, 0]) ** 2 + (u[..., None] - cells[:, 1]) ** 2).argmin(-1)
    reference: dict[int, np.ndarray] = {}
    relabelled = full = 0
    for k, (T, v_meas, v_cmd) in enumerate(walk(3, 110)):
        pipe.add_proprioception(0.05 * k, T, [v_meas, 0, 0], [v_cmd, 0, 0])
        if not pipe.mission_graph.should_add(T):
            continue
        node = _node(pipe.mission_graph, k, T, np.roll(seg, k, axis=1))
        reference[node.id] = node.labels.copy()
        poses, scores = pipe.supervision_graph.track()
        if len(scores) >= 2:
            polygons, poly_scores = footprint_track(poses, scores, cfg.robot)
            for m in pipe.mission_graph.nodes_in_range(T[:3, 3], pipe.reproject_range):
                if m.segments is None:
                    continue
                S, touched = reproject_track(
                    polygons,
                    poly_scores,
                    m.K,
                    m.T_world_cam,
                    H,
                    W,
                    overlap,  # type: ignore[arg-type]
                )
                n = m.features.shape[0]
                hit = np.bincount(m.segments[touched], minlength=n) > 0
                labels = segment_labels(S, touched, m.segments, n)
                reference[m.id] = np.where(hit, labels, reference[m.id])
                relabelled += bool(hit.any())
                full += len(poly_scores)
        pipe._update_labels(T)
        for m in pipe.mission_graph.nodes():
            np.testing.assert_array_equal(m.labels, reference[m.id])
            if m.frozen:
                assert pipe.mission_graph.relabel_state(m) is None
    assert pipe.relabelled_total == relabelled > 0
    assert sum(m.frozen for m in pipe.mission_graph.nodes()) > 5
    assert any(m.labels.min() < m.labels.max() for m in pipe.mission_graph.nodes())
    # the full recomputation fills every polygon of the track into every node in range
    assert 0 < sum(filled) < (0.2 if overlap == "min" else 1.0) * full


def test_pipeline_keeps_footprints_that_left_the_ring_buffer() -> None:
    """``graph.keep_footprints``: after every new mission node, each node's labels equal those of
    reprojecting every footprint any track in its relabelling window held (lowest score per
    polygon), and on this walk some labels differ from the current-track rule's."""
    base = {
        "backbone": {"name": "classical", "input_size": [H, W]},
        "graph": {"n_sup": 12, "d_sup": 0.1, "d_mis": 0.2, "reproject_range": None},
        "robot": {"length": 0.6, "width": 0.4},
    }
    kept = WVNPipeline(
        load_config_dict({**base, "graph": {**base["graph"], "keep_footprints": True}})
    )
    plain = WVNPipeline(load_config_dict(base))
    rng = np.random.default_rng(5)
    cells = rng.uniform((0, 0), (H, W), (25, 2))
    v, u = np.mgrid[0:H, 0:W]
    seg = ((v[..., None] - cells[:, 0]) ** 2 + (u[..., None] - cells[:, 1]) ** 2).argmin(-1)
    seen: dict[int, dict[bytes, float]] = {}  # node id -> polygon -> lowest score painted
    segs: dict[int, np.ndarray] = {}
    differ = False
    for k, (T, v_meas, v_cmd) in enumerate(walk(3, 110)):
        for pipe in (kept, plain):
            pipe.add_proprioception(0.05 * k, T, [v_meas, 0, 0], [v_cmd, 0, 0])
        if not kept.mission_graph.should_add(T):
            continue
        node = _node(kept.mission_graph, k, T, np.roll(seg, k, axis=1))
        _node(plain.mission_graph, k, T, np.roll(seg, k, axis=1))
        segs[node.id] = np.roll(seg, k, axis=1)
        seen[node.id] = {}
        poses, scores = kept.supervision_graph.track()
        if len(scores) >= 2:
            polygons, poly_scores = footprint_track(poses, scores, kept.cfg.robot)
            for m in kept.mission_graph.nodes_in_range(T[:3, 3], kept.reproject_range):
                if m.segments is not None:
                    for p, s in zip(polygons, poly_scores, strict=True):
                        seen[m.id][p.tobytes()] = min(seen[m.id].get(p.tobytes(), 1.0), s)
        in_range = [m for m in kept.mission_graph.nodes() if m.segments is not None]
        kept._update_labels(T)
        plain._update_labels(T)
        for m in in_range:
            if not seen[m.id]:
                continue
            polys = np.stack([np.frombuffer(p).reshape(-1, 3) for p in seen[m.id]])
            S, touched = reproject_track(
                polys, np.array(list(seen[m.id].values())), m.K, m.T_world_cam, H, W
            )
            n = m.features.shape[0]
            hit = np.bincount(segs[m.id][touched], minlength=n) > 0
            expected = np.where(hit, segment_labels(S, touched, segs[m.id], n), 0.0)
            np.testing.assert_allclose(m.labels, expected, atol=1e-6)
            differ |= not np.array_equal(m.labels, plain.mission_graph.get(m.id).labels)
    assert differ
