"""End-to-end tests of the online loop on a tiny analytic world.

The world: a flat ground plane with a brown, speckled path strip along the x axis (|y| < 0.6 m)
in green, speckled grass; a red wall of "trees" far ahead. The robot walks along the path with a
forward camera; the footprints land on the path, so after learning the path must score high and
the rest low.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from wvn import CameraInfo, InputError, WVNConfig, WVNPipeline
from wvn.config import load_config_dict
from wvn.errors import CheckpointError
from wvn.supervision.volume import VolumeLabels

H, W = 96, 128
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)
PATH_HALF_WIDTH = 0.6


def pose(x: float, y: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[1, 3] = x, y
    return T


def ground_rays(T_world_base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera centre, world rays ``(H, W, 3)`` with camera z = 1, and each ray's parameter (the
    z-depth) at the ground plane z = 0, seen from ``T_world_base``."""
    T_wc = T_world_base @ T_BASE_CAM
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    K = CAMERA.K
    rays_c = np.stack(
        [(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)], -1
    )
    rays_w = rays_c @ T_wc[:3, :3].T
    origin = T_wc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -origin[2] / rays_w[..., 2]
    return origin, rays_w, s


def render(T_world_base: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """RGB image and ground truth (1 path, 0 grass/wall) seen from ``T_world_base``."""
    rng = np.random.default_rng(seed)
    origin, rays_w, s = ground_rays(T_world_base)
    ground = (s > 0) & (s < 12.0)
    hit = origin + s[..., None] * rays_w
    on_path = ground & (np.abs(hit[..., 1]) < PATH_HALF_WIDTH)
    img = np.zeros((H, W, 3))
    img[...] = (170, 40, 40)  # wall / trees
    img[ground] = (60, 150, 50)  # grass
    img[on_path] = (150, 110, 70)  # dirt path
    img += rng.normal(0, 12, img.shape)
    gt = on_path.astype(np.uint8)
    return np.clip(img, 0, 255).astype(np.uint8), gt


def small_config(**sections: dict) -> WVNConfig:
    base = {
        "backbone": {"name": "classical", "input_size": [H, W]},
        "segmentation": {"n_segments": 60},
        "graph": {"n_sup": 40, "d_sup": 0.1, "d_mis": 0.3},
        "robot": {"length": 0.8, "width": 0.5},
        # the paper's bottleneck and no dropout: the classical features of this analytic world
        # (the defaults are tuned for EfficientNet-Lite2 features, docs/QUALITY.md)
        "learning": {"hidden": [256, 32], "dropout": 0.0},
    }
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return load_config_dict(base)


def walk(
    pipe: WVNPipeline,
    distance: float,
    speed: float = 0.5,
    rate: float = 20.0,
    image_every: int = 4,
    train_per_image: int = 0,
    extract_ahead: bool = False,
) -> list:
    """Walk along the path; ``extract_ahead``: each image's features come from
    :meth:`WVNPipeline.extract` in a worker thread, submitted one image ahead."""
    results = []
    n = int(distance / speed * rate)
    ahead: dict[int, Future] = {}
    pool = ThreadPoolExecutor(1) if extract_ahead else None
    for i in range(n):
        t = i / rate
        T = pose(speed * t)
        pipe.add_proprioception(t, T, [speed, 0, 0], [speed, 0, 0])
        if i % image_every == 0:
            img, _ = render(T, seed=i)
            extracted = None
            if pool is not None:
                for j in (i, i + image_every):  # this image (first only) and the next one
                    if j not in ahead and j < n:
                        ahead[j] = pool.submit(pipe.extract, render(pose(speed * j / rate), j)[0])
                extracted = ahead.pop(i).result()
            results.append(pipe.add_image(t, img, CAMERA, T, extracted=extracted))
            if train_per_image:
                pipe.train(train_per_image)
    return results


def test_online_loop_learns_the_path() -> None:
    pipe = WVNPipeline(small_config())
    results = walk(pipe, distance=6.0, train_per_image=10)
    nodes = [r.mission_node for r in results if r.mission_node is not None]
    assert len(nodes) >= 15
    supervised = [n for n in pipe.mission_graph.nodes() if n.supervised]
    assert len(supervised) >= 8
    assert pipe.learner.steps >= 100
    img, gt = render(pose(2.0), seed=999)
    pred = pipe.predict(img)
    assert pred.traversability.shape == (H, W)
    lower = slice(H // 2, H)
    path_score = pred.traversability[lower][gt[lower] == 1].mean()
    grass_score = pred.traversability[lower][gt[lower] == 0].mean()
    assert path_score > grass_score + 0.3
    wall_conf = pred.confidence[: H // 4].mean()
    path_conf = pred.confidence[lower][gt[lower] == 1].mean()
    assert path_conf > wall_conf
    acc = (pred.traversable == gt.astype(bool)).mean()
    assert acc > 0.85


def test_labels_come_from_the_footprints_ahead() -> None:
    pipe = WVNPipeline(small_config())
    walk(pipe, distance=4.0)
    first = pipe.mission_graph.nodes()[0]
    assert first.supervised
    seg = first.segments if first.segments is not None else None
    # labels are the mean of S over touched segments: positive only where the path is
    _, gt = render(first.T_world_base, seed=0)
    assert seg is None or seg.shape == (H, W)
    if seg is not None:
        labelled = np.flatnonzero(first.labels > 0)
        frac_on_path = np.array([gt[seg == s].mean() for s in labelled])
        assert frac_on_path.mean() > 0.6


def test_bad_inputs_are_rejected_and_nothing_is_lost() -> None:
    pipe = WVNPipeline(small_config())
    walk(pipe, distance=3.0, train_per_image=5)
    n_nodes, n_sup, steps = len(pipe.mission_graph), len(pipe.supervision_graph), pipe.learner.steps
    img, _ = render(pose(3.0))
    bad_pose = pose(3.0)
    bad_pose[0, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        pipe.add_proprioception(100.0, bad_pose, [0.5, 0, 0], [0.5, 0, 0])
    with pytest.raises(InputError, match="NaN"):
        pipe.add_image(100.0, img, CAMERA, bad_pose)
    with pytest.raises(InputError, match="camera info is missing"):
        pipe.add_image(100.0, img, None, pose(3.0))
    with pytest.raises(InputError, match=r"empty or too small"):
        pipe.add_image(100.0, np.zeros((0, 0, 3), np.uint8), CAMERA, pose(3.0))
    with pytest.raises(InputError, match=r"shape \(H, W, 3\)"):
        pipe.add_image(100.0, np.zeros((H, W), np.uint8), CAMERA, pose(3.0))
    with pytest.raises(InputError, match="camera info says"):
        pipe.add_image(100.0, img[:50], CAMERA, pose(3.0))
    with pytest.raises(InputError, match="v_command"):
        pipe.add_proprioception(100.0, pose(3.0), [0.5, 0, 0], [np.inf, 0, 0])
    with pytest.raises(InputError, match=r"backwards|older"):
        pipe.add_proprioception(0.0, pose(3.1), [0.5, 0, 0], [0.5, 0, 0])
    assert (len(pipe.mission_graph), len(pipe.supervision_graph), pipe.learner.steps) == (
        n_nodes,
        n_sup,
        steps,
    )
    pipe.train(2)
    assert pipe.learner.steps == steps + 2


def test_features_extracted_ahead_in_a_thread_give_the_same_run() -> None:
    plain, ahead = WVNPipeline(small_config()), WVNPipeline(small_config())
    walk(plain, distance=3.0, train_per_image=5)
    walk(ahead, distance=3.0, train_per_image=5, extract_ahead=True)
    assert ahead.learner.steps == plain.learner.steps > 0
    img, _ = render(pose(2.0), seed=5)
    p, q = plain.predict(img), ahead.predict(img)
    np.testing.assert_array_equal(p.traversability, q.traversability)
    np.testing.assert_array_equal(p.confidence, q.confidence)


def test_features_of_another_image_or_backbone_are_refused() -> None:
    pipe = WVNPipeline(small_config())
    walk(pipe, distance=3.0, train_per_image=5)
    state = (len(pipe.mission_graph), len(pipe.supervision_graph), pipe.learner.steps)
    img, _ = render(pose(3.0), seed=1)
    other, _ = render(pose(3.2), seed=2)
    with pytest.raises(InputError, match="not of this image"):
        pipe.add_image(10.0, img, CAMERA, pose(3.0), extracted=pipe.extract(other))
    smaller = WVNPipeline(small_config(backbone={"input_size": [H // 2, W // 2]}))
    with pytest.raises(InputError, match="not of this image"):
        pipe.add_image(10.0, img, CAMERA, pose(3.0), extracted=smaller.extract(img))
    with pytest.raises(InputError, match="ExtractedFeatures"):
        pipe.add_image(10.0, img, CAMERA, pose(3.0), extracted=np.zeros((4, 4)))
    with pytest.raises(InputError, match="empty or too small"):
        pipe.extract(np.zeros((0, 0, 3), np.uint8))
    assert (len(pipe.mission_graph), len(pipe.supervision_graph), pipe.learner.steps) == state
    res = pipe.add_image(10.0, img, CAMERA, pose(3.0), extracted=pipe.extract(img))
    assert res.prediction.traversability.shape == (H, W)


def test_save_load_gives_identical_predictions(tmp_path: Path) -> None:
    pipe = WVNPipeline(small_config())
    walk(pipe, distance=3.0, train_per_image=5)
    img, _ = render(pose(1.0), seed=5)
    before = pipe.predict(img)
    path = tmp_path / "wvn.pt"
    pipe.save(path)
    again = WVNPipeline.from_checkpoint(path)
    after = again.predict(img)
    np.testing.assert_array_equal(before.traversability, after.traversability)
    np.testing.assert_array_equal(before.confidence, after.confidence)
    assert before.threshold == after.threshold
    other = WVNPipeline(small_config(backbone={"input_size": [64, 64]}))
    with pytest.raises(CheckpointError, match="written for backbone"):
        other.load(path)
    written = pipe.cfg.backbone.image_standardize
    relative = WVNPipeline(small_config(backbone={"image_standardize": 1.0 - written}))
    with pytest.raises(CheckpointError, match=rf"image_standardize {written}"):
        relative.load(path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="truncated"):
        again.load(path)
    np.testing.assert_array_equal(again.predict(img).traversability, after.traversability)


def test_offline_path_with_given_supervision() -> None:
    pipe = WVNPipeline(small_config())
    for i in range(6):
        img, gt = render(pose(0.5 * i), seed=i)
        S = np.zeros((H, W), np.float32)
        S[H // 2 :][gt[H // 2 :] == 1] = 1.0  # a human mask of the path, lower half only
        node = pipe.add_labelled_image(img, S)
        assert node.supervised
    pipe.train(150)
    img, gt = render(pose(1.3), seed=50)
    pred = pipe.predict(img)
    lower = slice(H // 2, H)
    assert (
        pred.traversability[lower][gt[lower] == 1].mean()
        > pred.traversability[lower][gt[lower] == 0].mean() + 0.3
    )
    with pytest.raises(InputError, match="supervision must have shape"):
        pipe.add_labelled_image(img, np.zeros((10, 10)))


def test_max_epochs_bounds_learning_until_new_nodes_are_supervised() -> None:
    """``learning.max_epochs`` 20 with 4 supervised images and batch 8: learning waits once 80
    node samples are drawn (20 of 4-node batches), and goes on, for the same budget per node,
    when two more images arrive; without the bound every step is taken."""
    pipe = WVNPipeline(small_config(learning={"max_epochs": 20.0, "batch_size": 8}))

    def add(i: int) -> None:
        img, gt = render(pose(0.5 * i), seed=i)
        pipe.add_labelled_image(img, (gt == 1).astype(np.float32))

    for i in range(4):
        add(i)
    assert not pipe.epochs_spent()
    assert len(pipe.train(100)) == 20
    assert pipe.learner.steps == 20 and pipe.epochs_spent()
    assert pipe.train(5) == []
    for i in range(4, 6):
        add(i)
    assert not pipe.epochs_spent()
    pipe.train(100)
    assert pipe.learner.steps == 20 + 40 // 6 + 1  # 120 samples in all: 6-node batches
    pipe.reset()
    assert not pipe.epochs_spent()
    free = WVNPipeline(small_config(learning={"max_epochs": None}))
    img, gt = render(pose(0.0))
    free.add_labelled_image(img, (gt == 1).astype(np.float32))
    assert len(free.train(200)) == 200 and not free.epochs_spent()


def test_background_learning_while_inferring() -> None:
    pipe = WVNPipeline(small_config())
    walk(pipe, distance=2.0)
    pipe.start_learning()
    try:
        img, _ = render(pose(1.0))
        import time

        deadline = time.monotonic() + 10.0
        while pipe.learner.steps < 30 and time.monotonic() < deadline:
            pipe.predict(img)
        assert pipe.learner.steps >= 30
        pipe.pause_learning()
        time.sleep(0.05)
        s = pipe.learner.steps
        time.sleep(0.2)
        assert pipe.learner.steps == s
        pipe.resume_learning()
    finally:
        pipe.stop_learning()


def ground_depth(T_world_base: np.ndarray) -> np.ndarray:
    """z-depth of the analytic world's ground plane seen from ``T_world_base`` (inf above it and
    beyond the wall at 12 m, like :func:`render`)."""
    s = ground_rays(T_world_base)[2]
    return np.where((s > 0) & (s < 12.0), s, np.inf)


def test_depth_images_label_by_the_swept_volume() -> None:
    pipe = WVNPipeline(small_config(graph={"swept_volume": True}))
    speed, rate = 0.5, 20.0
    for i in range(int(4.0 / speed * rate)):
        t = i / rate
        T = pose(speed * t)
        pipe.add_proprioception(t, T, [speed, 0, 0], [speed, 0, 0])
        if i % 4 == 0:
            img, _ = render(T, seed=i)
            pipe.add_image(t, img, CAMERA, T, depth=ground_depth(T))
    first = pipe.mission_graph.nodes()[0]
    assert first.supervised and first.segments is not None
    _, gt = render(first.T_world_base, seed=0)
    labelled = np.flatnonzero(first.labels > 0)
    assert np.mean([gt[first.segments == s].mean() for s in labelled]) > 0.6
    newest = pipe.mission_graph.nodes()[-1]
    assert isinstance(pipe.mission_graph.relabel_state(newest), VolumeLabels)
    # on this open, flat ground the footprint labels about the same segments
    off = WVNPipeline(small_config(graph={"swept_volume": False}))
    walk(off, distance=4.0)
    a, b = set(labelled), set(np.flatnonzero(off.mission_graph.nodes()[0].labels > 0))
    assert len(a & b) / len(a | b) > 0.5


def test_a_depth_image_of_the_wrong_size_is_rejected() -> None:
    pipe = WVNPipeline(small_config())
    img, _ = render(pose(0.0))
    with pytest.raises(InputError, match="depth must have the image's shape"):
        pipe.add_image(0.0, img, CAMERA, pose(0.0), depth=np.ones((H, W + 1)))
    assert len(pipe.mission_graph) == 0


@pytest.mark.parametrize("lag", [0.0, 3.0])
def test_hindsight_smoothing_keeps_a_slow_stretch_on_its_own_footprints(lag: float) -> None:
    # The robot crawls at 0.1 m/s between x = 2 and 2.5 m; commanded 0.8 m/s throughout.
    pipe = WVNPipeline(small_config(score={"smoother_lag": lag}, graph={"n_sup": 100}))
    t, x = 0.0, 0.0
    while x < 6.0:
        v = 0.1 if 2.0 <= x < 2.5 else 0.8
        pipe.add_proprioception(t, pose(x), [v, 0.0, 0.0], [0.8, 0.0, 0.0])
        t, x = t + 0.02, x + 0.02 * v
    poses, scores = pipe.supervision_graph.track()
    at = poses[:, 0, 3]
    slow, after = scores[(at >= 2.1) & (at < 2.45)], scores[(at >= 2.5) & (at < 3.0)]
    assert slow.mean() < 0.7
    if lag:  # in hindsight the good ground after the slow stretch scores as good ground
        assert after.mean() > 0.9
    else:  # the causal filter's ~1 s lag puts the low score on the next half metre
        assert after.mean() < 0.85
