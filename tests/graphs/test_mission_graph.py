"""Mission graph: compact storage of training data, relabelling, sampling, persistence (III-C)."""

from __future__ import annotations

import io
import threading

import cv2
import numpy as np
import pytest
import torch

from wvn.config import GraphConfig
from wvn.errors import InputError
from wvn.graphs import MissionGraph, MissionNode


def _at(x: float, y: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, 0.0]
    return T


def _node(
    i: int,
    x: float,
    n: int = 4,
    e: int = 8,
    labels: np.ndarray | None = None,
    segments: np.ndarray | None = None,
    features: torch.Tensor | None = None,
    image: bytes | None = None,
) -> MissionNode:
    if segments is None:
        segments = np.arange(16, dtype=np.int64).reshape(4, 4) % n
    return MissionNode(
        id=i,
        t=float(i),
        T_world_base=_at(x),
        T_world_cam=_at(x) @ _at(0.3),
        K=np.eye(3),
        segments=segments,
        features=features if features is not None else torch.full((n, e), float(i)),
        labels=labels if labels is not None else np.zeros(n, np.float32),
        image=image,
    )


def _jpeg(h: int, w: int, seed: int = 0) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (9, 9), 3)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()


def test_node_is_stored_compactly() -> None:
    big = torch.randn(10, 300)
    node = _node(0, 0.0, n=4, e=300, features=big[2:6], segments=np.full((8, 8), 3, np.int64))
    assert node.features.dtype == torch.float16 and node.features.shape == (4, 300)
    # the view's 10-row storage is not kept alive
    assert node.features.untyped_storage().nbytes() == 4 * 300 * 2
    assert node.segments is not None and node.segments.dtype == np.uint8
    assert node.labels.dtype == np.float32 and not node.supervised
    wide = _node(1, 0.0, n=300, e=2, segments=np.arange(300).reshape(15, 20))
    assert wide.segments is not None and wide.segments.dtype == np.uint16
    assert node.payload_bytes() == 4 * 300 * 2 + 4 * 4 + 2 * 128 + 72 + 64


def test_node_validation() -> None:
    eye, f23 = _at(0.0), torch.zeros(2, 3)
    bad = _at(0.0)
    bad[0, 3] = np.nan
    with pytest.raises(InputError, match="T_world_base contains NaN"):
        MissionNode(0, 0.0, bad, _at(0.0), np.eye(3), None, torch.zeros(2, 3), np.zeros(2))
    with pytest.raises(InputError, match=r"labels must have shape \(2,\)"):
        MissionNode(0, 0.0, _at(0.0), _at(0.0), np.eye(3), None, torch.zeros(2, 3), np.zeros(3))
    with pytest.raises(InputError, match=r"segment ids must lie in \[0, 2\)"):
        MissionNode(0, 0.0, eye, eye, np.eye(3), np.full((2, 2), 5), f23, np.zeros(2))
    with pytest.raises(InputError, match="features contain NaN"):
        MissionNode(0, 0.0, eye, eye, np.eye(3), None, torch.full((2, 3), 1e6), np.zeros(2))


def test_should_add_and_add() -> None:
    g = MissionGraph(GraphConfig(d_mis=0.2))
    assert g.should_add(_at(0.0))
    g.add(_node(0, 0.0))
    assert not g.should_add(_at(0.19))
    assert g.should_add(_at(0.2))
    assert g.should_add(_at(0.0, 0.25))
    with pytest.raises(InputError, match="T_world_base contains NaN"):
        g.should_add(np.full((4, 4), np.nan))
    with pytest.raises(InputError, match="id 0 is already in the graph"):
        g.add(_node(0, 5.0))
    assert len(g) == 1 and not g.should_add(_at(0.1))  # the rejected node changed nothing


def test_relabel_sample_and_range() -> None:
    g = MissionGraph(GraphConfig())
    for i in range(10):
        g.add(_node(i, 0.2 * i))
    assert g.num_valid == 0 and g.sample(4, np.random.default_rng(0)) == []
    ids = [n.id for n in g.nodes_in_range([1.0, 0.0, 0.0], 0.45)]
    assert ids == [3, 4, 5, 6, 7]
    for i in (2, 5, 7):
        node = g.get(i)
        assert node is not None
        old = node.labels
        g.update_labels(node, [0.0, 0.9, 0.0, 0.0])
        # replaced, not written in place
        assert node.supervised and node.labels is not old and old.sum() == 0
    assert g.num_valid == 3
    rng = np.random.default_rng(0)
    for _ in range(20):
        batch = g.sample(2, rng)
        assert len(batch) == 2 and len({n.id for n in batch}) == 2
        assert {n.id for n in batch} <= {2, 5, 7}
    assert sorted(n.id for n in g.sample(8, rng)) == [2, 5, 7]
    a = [n.id for n in g.sample(2, np.random.default_rng(3))]
    assert a == [n.id for n in g.sample(2, np.random.default_rng(3))]  # seeded
    node5 = g.get(5)
    assert node5 is not None
    g.update_labels(node5, np.zeros(4))  # no longer valid
    assert g.num_valid == 2 and 5 not in {n.id for n in g.sample(8, rng)}
    assert g.num_ever_valid == 3  # node 5 was valid once
    g.update_labels(node5, [0.0, 0.9, 0.0, 0.0])
    assert g.num_valid == 3 and g.num_ever_valid == 3  # and is not counted twice
    with pytest.raises(InputError, match=r"lie in \[0, 1\]"):
        g.update_labels(node5, [0.0, 2.0, 0.0, 0.0])
    with pytest.raises(InputError, match="not in this graph"):
        g.update_labels(_node(99, 0.0), np.zeros(4))


def test_freeze_drops_relabelling_data() -> None:
    jpeg = _jpeg(96, 128)
    g = MissionGraph(GraphConfig(thumbnail_size=0))
    g.add(_node(0, 0.0, image=jpeg, labels=np.array([0, 0.5, 0, 0], np.float32)))
    node = g.nodes()[0]
    before = g.memory_bytes()
    g.freeze(node)
    assert node.frozen and node.segments is None and node.image is None
    assert node.features.shape == (4, 8) and node.labels[1] == pytest.approx(0.5)
    assert g.memory_bytes() == before - 16 - len(jpeg)
    assert g.num_valid == 1  # still trainable
    # with thumbnails: a small JPEG that still decodes
    g2 = MissionGraph(GraphConfig(thumbnail_size=32))
    g2.add(_node(0, 0.0, image=jpeg))
    g2.freeze(g2.nodes()[0])
    thumb = g2.nodes()[0].image
    assert thumb is not None and len(thumb) < len(jpeg)
    decoded = cv2.imdecode(np.frombuffer(thumb, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (24, 32, 3)


def test_image_attached_later_follows_the_node_state() -> None:
    jpeg = _jpeg(96, 128)
    g = MissionGraph(GraphConfig(thumbnail_size=32, max_mission_nodes=2))
    for i in range(3):
        g.add(_node(i, 0.2 * i))
    evicted, frozen, active = _node(0, 0.0), *g.nodes()
    g.freeze(frozen)
    for node in (evicted, frozen, active):
        g.set_image(node, jpeg)
    assert evicted.image is None  # not in the graph (a same-id stranger): left alone
    assert active.image == jpeg
    assert frozen.image is not None and len(frozen.image) < len(jpeg)  # the thumbnail
    assert cv2.imdecode(np.frombuffer(frozen.image, np.uint8), cv2.IMREAD_COLOR).shape == (
        24,
        32,
        3,
    )


def test_freeze_out_of_range_and_eviction() -> None:
    g = MissionGraph(GraphConfig(max_mission_nodes=6))
    for i in range(10):
        g.add(_node(i, 0.2 * i, labels=np.full(4, 0.5, np.float32)))
    assert len(g) == 6 and [n.id for n in g.nodes()] == [4, 5, 6, 7, 8, 9]
    assert g.num_valid == 6 and g.num_ever_valid == 10  # evicted nodes still count as data
    assert [n.id for n in g.nodes_in_range([0.6, 0.0, 0.0], 0.25)] == [4]  # 3 was evicted
    assert g.should_add(_at(2.0)) and not g.should_add(_at(1.9))
    frozen = g.freeze_out_of_range([1.8, 0.0, 0.0], 0.45)
    assert frozen == 3  # ids 4, 5, 6 are farther than 0.45 m
    assert [n.frozen for n in g.nodes()] == [True, True, True, False, False, False]
    assert g.freeze_out_of_range([1.8, 0.0, 0.0], 0.45) == 0


def test_memory_of_a_1400_m_mission() -> None:
    """7000 nodes (1.4 km at d_mis = 0.2 m), n = 100, E = 200 float16: fits 300 MiB once the
    nodes out of reprojection range are frozen (and not 300 MiB + 1.4 GB of segmentations)."""
    n, e, size = 100, 200, 448
    g = MissionGraph(GraphConfig(d_mis=0.2))
    # synthetic payloads shared between nodes keep the test fast; memory_bytes counts each node
    features = torch.zeros(n, e, dtype=torch.float16)
    segments = (np.arange(size * size).reshape(size, size) % n).astype(np.uint8)
    jpeg = _jpeg(32, 32)
    labels = np.zeros(n, np.float32)
    labels[:10] = 0.9
    reach = 3.0  # n_sup * d_sup
    for i in range(7000):
        pose = _at(0.2 * i)
        assert g.should_add(pose)
        g.add(
            MissionNode(i, 0.1 * i, pose, pose, np.eye(3), segments, features, labels, image=jpeg)
        )
        g.freeze_out_of_range(pose[:3, 3], reach)
    assert len(g) == 7000 and g.num_valid == 7000
    in_range = sum(not nd.frozen for nd in g.nodes())
    assert in_range == 16  # 0, 0.2, ..., 3.0 m behind the robot
    total = g.memory_bytes()
    assert total < 300 * 2**20, total
    # features dominate: 7000 * 100 * 200 * 2 B = 280 MB; per node < 3 kB besides them
    feats = 7000 * n * e * 2
    assert feats < total < feats + 7000 * 3000 + in_range * (segments.nbytes + len(jpeg))


def test_concurrent_sampling_while_adding() -> None:
    g = MissionGraph(GraphConfig())
    errors: list[BaseException] = []
    stop = threading.Event()

    seen = [0]
    labelled = np.array([0.0, 0.0, 0.7, 0.0], np.float32)

    def learner() -> None:
        rng = np.random.default_rng(1)
        try:
            while not stop.is_set():
                for node in g.sample(8, rng):
                    # the main thread may relabel a node right after it was sampled, but a
                    # label vector is never seen half written
                    labels = node.labels
                    assert labels.shape == (4,)
                    assert np.array_equal(labels, labelled) or not labels.any()
                    seen[0] += 1
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=learner)
    thread.start()
    try:
        for i in range(400):
            g.add(_node(i, 0.2 * i))
            g.update_labels(g.nodes()[-1], labelled if i % 2 else np.zeros(4))
            if i > 3:
                old = g.get(i - 3)
                assert old is not None
                g.update_labels(old, np.zeros(4))
            g.freeze_out_of_range([0.2 * i, 0.0, 0.0], 0.5)
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not errors, errors
    assert seen[0] > 0
    assert g.num_valid == 2  # 397 and 399: labelled, and not yet 3 steps old
    assert all(n.supervised for n in g.sample(8, np.random.default_rng(0)))


def test_state_dict_round_trip_weights_only() -> None:
    g = MissionGraph(GraphConfig(thumbnail_size=0))
    jpeg = _jpeg(24, 24)
    for i in range(5):
        g.add(_node(i, 0.2 * i, image=jpeg, labels=np.array([0, 0, i / 10, 0], np.float32)))
        g.nodes()[-1].far_ground = np.array([i % 2 == 0, True, False, False]) if i < 4 else None
    g.freeze(g.nodes()[0])
    buf = io.BytesIO()
    torch.save(g.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    h = MissionGraph(GraphConfig())
    h.load_state_dict(state)
    assert len(h) == 5 and h.num_valid == g.num_valid == 4
    for a, b in zip(g.nodes(), h.nodes(), strict=True):
        assert a.id == b.id and a.t == b.t and a.frozen == b.frozen and a.image == b.image
        np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        np.testing.assert_array_equal(a.labels, b.labels)
        assert torch.equal(a.features, b.features)
        assert (a.far_ground is None) == (b.far_ground is None)
        if a.far_ground is not None:
            np.testing.assert_array_equal(a.far_ground, b.far_ground)
        if a.segments is not None:
            assert b.segments is not None
            np.testing.assert_array_equal(a.segments, b.segments)
            assert b.segments.dtype == np.uint8
    assert not h.should_add(_at(0.85)) and h.should_add(_at(1.0))
    with pytest.raises(InputError, match="version 1"):
        h.load_state_dict({"version": 7, "nodes": []})
    with pytest.raises(InputError, match="malformed mission graph state"):
        h.load_state_dict({"version": 1, "nodes": [{"id": 1}]})
    assert len(h) == 5  # unchanged after the failed loads
    for d in state["nodes"]:
        del d["far_ground"]  # as written before 2026-12-23
    h.load_state_dict(state)
    assert all(n.far_ground is None for n in h.nodes())
