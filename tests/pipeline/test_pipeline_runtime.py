"""Runtime options of the pipeline: threads, parallel segmentation, background graph interaction,
and the polygon culling in front of the reprojection. None of them may change a result."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
import torch

from wvn import CameraInfo, WVNConfig, WVNPipeline
from wvn.config import BackboneConfig, SegmentationConfig, load_config_dict
from wvn.errors import ConfigError
from wvn.features.extractor import FeatureExtractor, FeatureStandardizer, resize_image
from wvn.pipeline import _visible_polygons
from wvn.supervision import footprint_track, reproject_track

H, W = 64, 80
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
CAMERA = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)


def pose(x: float, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


def image(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W, 3), np.uint8)
    img[: H // 3] = (170, 40, 40)
    img[H // 3 :] = (60, 150, 50)
    img[H // 3 :, W // 3 : 2 * W // 3] = (150, 110, 70)
    return np.clip(img + rng.normal(0, 10, img.shape), 0, 255).astype(np.uint8)


def config(**runtime: object) -> WVNConfig:
    return load_config_dict(
        {
            "backbone": {"name": "classical", "input_size": [H, W]},
            "segmentation": {"n_segments": 30},
            # reach n_sup * d_sup = 3 m (the paper's): the walk leaves nodes behind to freeze
            "graph": {"n_sup": 30, "d_sup": 0.1, "d_mis": 0.2, "reproject_range": None},
            "runtime": dict(runtime),
        }
    )


def walk(pipe: WVNPipeline, frames: int, flush: bool, start: int = 0) -> None:
    """Curved walk, 4 proprioceptive samples per frame, a mission node per frame."""
    t = 0.1 * start
    for k in range(start, start + frames):
        for j in range(4):
            s = 0.21 * (k + (j + 1) / 4)
            t += 0.025
            v = 0.6 + 0.3 * np.sin(3 * s)
            pipe.add_proprioception(t, pose(s, 0.05 * s * s, 0.1 * s), [v, 0, 0], [0.8, 0, 0])
        pipe.add_image(t, image(k), CAMERA, pose(s, 0.05 * s * s, 0.1 * s))
        if flush:
            assert pipe.flush(timeout=10.0)


def labels(pipe: WVNPipeline) -> list[np.ndarray]:
    return [n.labels for n in pipe.mission_graph.nodes()]


def test_background_graph_interaction_gives_the_inline_labels() -> None:
    inline = WVNPipeline(config(graph_interaction="inline"))
    background = WVNPipeline(config(graph_interaction="background"))
    walk(inline, 25, flush=False)
    walk(background, 25, flush=True)
    a, b = labels(inline), labels(background)
    assert len(a) == len(b) == 25
    assert sum(bool(np.any(x > 0)) for x in a) >= 10
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert background.relabelled_total == inline.relabelled_total > 0
    frozen = [n.frozen for n in background.mission_graph.nodes()]
    assert frozen == [n.frozen for n in inline.mission_graph.nodes()] and any(frozen)


def test_background_worker_encodes_the_mission_images() -> None:
    inline = WVNPipeline(config(graph_interaction="inline"))
    background = WVNPipeline(config(graph_interaction="background"))
    walk(inline, 6, flush=False)
    walk(background, 6, flush=True)
    for a, b in zip(inline.mission_graph.nodes(), background.mission_graph.nodes(), strict=True):
        assert a.image is not None and a.image == b.image  # same bytes, encoded off the path
        decoded = cv2.imdecode(np.frombuffer(b.image, np.uint8), cv2.IMREAD_COLOR)
        assert decoded.shape == (H, W, 3)
    # a frame already at the input size is not resized: the node must not alias its buffer
    frame = resize_image(image(50), (H, W))
    pipe = WVNPipeline(config(graph_interaction="background"))
    pipe.add_image(0.0, frame, CAMERA, pose(0.0))
    frame[:] = 0
    assert pipe.flush(timeout=10.0)
    node = pipe.mission_graph.nodes()[0]
    assert node.image is not None
    decoded = cv2.imdecode(np.frombuffer(node.image, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.mean() > 40  # the frame as it was, not the zeroed buffer
    pipe.close()


def test_background_results_settle_after_flush_and_close_stops_the_worker() -> None:
    pipe = WVNPipeline(config(graph_interaction="background"))
    walk(pipe, 20, flush=False)
    assert pipe.flush(timeout=10.0)
    assert sum(n.supervised for n in pipe.mission_graph.nodes()) >= 8
    assert 1 <= pipe.graph_interactions <= 20  # requests may coalesce
    worker = pipe._graph_thread
    assert worker is not None and worker.is_alive()
    pipe.close()
    assert not worker.is_alive()
    before = pipe.relabelled_total
    walk(pipe, 3, flush=True, start=20)  # a new worker starts on demand
    assert pipe.relabelled_total > before
    pipe.close()


def test_culling_polygons_changes_no_pixel() -> None:
    rng = np.random.default_rng(3)
    poses = np.stack([pose(0.1 * i, 0.02 * i * i, 0.05 * i) for i in range(30)])
    polygons, scores = footprint_track(poses, rng.uniform(0.1, 1.0, 30), load_config_dict({}).robot)
    views = [
        pose(x, y, yaw) @ T_BASE_CAM for x, y, yaw in [(-1, 0, 0), (0.5, 0, 0.3), (1.5, 0.2, 0)]
    ]
    views.append(pose(4.0, 0.0, np.pi) @ T_BASE_CAM)  # looking back along the track
    keep = _visible_polygons(polygons, np.stack([CAMERA.K] * 4), np.stack(views), H, W)
    assert keep.shape == (4, len(scores))
    assert (~keep).sum() > 10  # some polygons are culled (under and behind the cameras)
    for T, k in zip(views, keep, strict=True):
        for overlap in ("min", "max"):
            S, touched = reproject_track(polygons, scores, CAMERA.K, T, H, W, overlap=overlap)
            if k.any():
                S2, t2 = reproject_track(polygons[k], scores[k], CAMERA.K, T, H, W, overlap)
            else:
                S2, t2 = np.zeros_like(S), np.zeros_like(touched)
            np.testing.assert_array_equal(touched, t2)
            np.testing.assert_array_equal(S, S2)
    assert not keep[0].all() and keep[0].any()


def test_parallel_segmentation_gives_the_same_features() -> None:
    bcfg = BackboneConfig(name="classical", input_size=(H, W))
    scfg = SegmentationConfig(n_segments=30)
    serial = FeatureExtractor(bcfg, scfg)
    parallel = FeatureExtractor(bcfg, scfg, backbone=serial.backbone, parallel_segmentation=True)
    for seed in range(3):
        a, b = serial(image(seed)), parallel(image(seed))
        assert torch.equal(a.segments, b.segments)
        assert torch.equal(a.features, b.features)
    assert set(parallel.last_timings) == {
        "resize",
        "backbone",
        "segmentation",
        "pooling",
        "segmentation_cpu",
    }
    assert all(v >= 0 for v in parallel.last_timings.values())


def test_pipeline_sets_the_inference_thread_count() -> None:
    try:
        torch.set_num_threads(2)
        WVNPipeline(config(num_threads=1))
        assert torch.get_num_threads() == 1
        seen: list[int] = []
        pipe = WVNPipeline(config(num_threads=1))

        def other_thread() -> None:
            torch.set_num_threads(2)
            pipe.predict(image(0))
            seen.append(torch.get_num_threads())

        t = threading.Thread(target=other_thread)
        t.start()
        t.join()
        assert seen == [1]
    finally:
        torch.set_num_threads(1)


def test_runtime_config_is_validated() -> None:
    with pytest.raises(ConfigError, match=r"runtime.num_threads must be >= 1 or None, got 0"):
        config(num_threads=0)
    with pytest.raises(ConfigError, match=r"runtime.graph_interaction must be one of"):
        config(graph_interaction="later")


def test_resize_through_an_integer_factor_matches_the_area_filter() -> None:
    import cv2

    rng = np.random.default_rng(0)
    noise = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    big = np.asarray(cv2.GaussianBlur(noise, (0, 0), 2.0), dtype=np.uint8)
    out = resize_image(big, (224, 224))
    ref = cv2.resize(big, (224, 224), interpolation=cv2.INTER_AREA)
    assert out.shape == (224, 224, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(float) - ref).mean() < 1.0
    assert resize_image(big, (480, 640)) is big
    assert resize_image(big, (240, 320)).shape == (240, 320, 3)


def test_frozen_standardizer_statistics_are_computed_once_and_reset_on_load() -> None:
    std = FeatureStandardizer(3, warmup=2)
    rng = np.random.default_rng(1)
    data = rng.normal(2.0, 3.0, (100, 3))
    for half in (data[:50], data[50:]):
        std.observe(torch.from_numpy(half))
    std.observe(torch.full((50, 3), 100.0))  # frozen: ignored
    mean, sd = std.stats()
    assert std.stats()[0] is mean  # cached once frozen
    np.testing.assert_allclose(mean.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(sd.numpy(), data.std(0), rtol=1e-4)
    other = FeatureStandardizer(3, warmup=2)
    other.load_state_dict(FeatureStandardizer(3, warmup=2).state_dict())
    assert torch.equal(other.stats()[0], torch.zeros(3))
    other.load_state_dict(std.state_dict())
    assert torch.equal(other.stats()[1], sd)
