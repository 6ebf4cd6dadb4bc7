"""The footprints' reach in a mission image (``wvn.supervision.reach``) and how the learner treats
the ground beyond it (``learning.far_ground``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from wvn import CameraInfo, WVNConfig, WVNPipeline
from wvn.config import load_config_dict
from wvn.errors import InputError
from wvn.learning.losses import traversability_loss
from wvn.supervision.reach import far_ground_segments, ground_distance

# x forward, y left, z up (base) <- optical z forward, x right, y down; 0.5 m above the base
LEVEL = np.array([[0.0, 0.0, 1.0, 0.2], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.5], [0, 0, 0, 1]])


def _camera(h: int = 40, w: int = 60, T: np.ndarray = LEVEL) -> CameraInfo:
    return CameraInfo.from_fov(h, w, 90.0, T)


def test_ground_distance_is_where_each_ray_meets_the_plane() -> None:
    cam = _camera()
    d = ground_distance(cam.K, cam.T_base_cam, 0.1, (40, 60))  # camera 0.6 m above the ground
    f, cy = cam.K[1, 1], cam.K[1, 2]
    for row in (21, 25, 39):
        down = (row + 0.5 - cy) / f  # ray (1, 0, -down) in the base frame, centre column
        assert d[row, 30] == pytest.approx(0.2 + 0.6 / down, rel=1e-3)
        assert d[row, 0] > d[row, 30]  # off-centre rays travel farther
    assert np.all(np.isinf(d[:20]))  # the horizon is the middle row: above it, no ground
    assert np.all(np.diff(d[21:, 30]) < 0)  # nearer the lower it looks


def test_a_ray_along_the_image_centre_gives_no_numerical_warning() -> None:
    cam = _camera(41, 61)  # odd sizes: a pixel column and row on the optical axis
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = ground_distance(cam.K, cam.T_base_cam, 0.1, (41, 61))
    assert np.isinf(d[20, 30]) and np.isfinite(d[40, 30])


def test_a_camera_tilted_down_sees_ground_above_its_centre() -> None:
    a = np.deg2rad(20.0)  # pitch down: the optical axis turns toward the image y (down)
    R = LEVEL[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    T = LEVEL.copy()
    T[:3, :3] = R
    d = ground_distance(_camera().K, T, 0.0, (40, 60))
    assert np.isfinite(d[15, 30])  # above the image centre, still below the horizon
    assert d[20, 30] == pytest.approx(0.2 + 0.5 / np.tan(a), rel=0.05)


def test_far_ground_segments_take_the_majority_of_their_pixels() -> None:
    distance = np.array([[np.inf, np.inf, 9.0, 9.0], [8.0, 7.0, 2.0, 1.0]])
    segments = np.array([[0, 0, 1, 1], [1, 2, 2, 3]])
    far = far_ground_segments(segments, distance, 6.0, 5)
    # 0: above the horizon (not far ground); 1: all beyond; 2: half beyond; 3: near; 4: empty
    np.testing.assert_array_equal(far, [False, True, False, False, False])
    with pytest.raises(InputError, match="same shape"):
        far_ground_segments(segments, distance[:1], 6.0, 5)
    with pytest.raises(InputError, match="reach"):
        far_ground_segments(segments, distance, 0.0, 5)


def test_ignored_segments_have_no_weight_in_l_trav() -> None:
    pred = torch.tensor([0.8, 0.6, 0.4, 0.9])
    target = torch.tensor([0.0, 0.0, 0.0, 1.0])
    conf = torch.tensor([0.5, 0.0, 0.0, 1.0])
    ignored = torch.tensor([False, True, False, True])  # the last is supervised: it counts
    full = traversability_loss(pred, target, conf)
    less = traversability_loss(pred, target, conf, ignored=ignored)
    assert full - less == pytest.approx(0.6**2 / 4)
    assert less == pytest.approx((0.5 * 0.8**2 + 0.4**2 + 0.1**2) / 4)
    with pytest.raises(InputError, match="ignored"):
        traversability_loss(pred, target, conf, ignored=torch.ones(3, dtype=torch.bool))


def _pipeline(far_ground: str) -> WVNPipeline:
    cfg = load_config_dict(
        {
            "backbone": {"name": "classical", "input_size": [40, 60]},
            "segmentation": {"method": "grid", "n_segments": 96},
            "learning": {"far_ground": far_ground},
        }
    )
    return WVNPipeline(cfg)


def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (40, 60, 3), dtype=np.uint8)


def test_mission_nodes_mark_their_far_ground_and_the_batch_ignores_it() -> None:
    pipe = _pipeline("ignored")
    cam = _camera()
    pipe.add_image(0.0, _image(0), cam, np.eye(4))
    (node,) = pipe.mission_graph.nodes()
    assert node.far_ground is not None and node.far_ground.shape == node.labels.shape
    # a 6 m reach at 0.5 m height: the rows just under the horizon are far, the bottom ones not
    seg = node.segments
    assert node.far_ground[seg[20:23]].any() and not node.far_ground[seg[30:]].any()
    assert not node.far_ground[seg[:20]].any()  # sky above the horizon stays a negative
    labels = np.zeros_like(node.labels)
    labels[seg[-1, 0]] = 1.0  # a supervised segment, so the node can train
    pipe.mission_graph.update_labels(node, labels)
    batch = pipe._batch_source(1, np.random.default_rng(0))
    assert batch is not None and batch.ignored is not None
    np.testing.assert_array_equal(batch.ignored, node.far_ground)
    assert _pipeline("negative")._batch_source(1, np.random.default_rng(0)) is None
    other = _pipeline("negative")
    other.add_image(0.0, _image(0), cam, np.eye(4))
    other.mission_graph.update_labels(other.mission_graph.nodes()[0], labels)
    assert other._batch_source(1, np.random.default_rng(0)).ignored is None


def test_labelled_images_have_no_far_ground_and_far_ground_is_checked() -> None:
    pipe = _pipeline("ignored")
    mask = np.zeros((40, 60), bool)
    mask[30:] = True
    node = pipe.add_labelled_image(_image(1), mask.astype(np.float32))
    assert node.far_ground is None  # no camera: nothing is far
    with pytest.raises(InputError, match="far_ground"):
        type(node)(0, 0.0, np.eye(4), np.eye(4), np.eye(3), None, node.features, node.labels,
                   far_ground=np.zeros(3, bool))  # fmt: skip


def test_far_ground_is_documented_in_the_config() -> None:
    assert WVNConfig().learning.far_ground == "ignored"
    assert WVNConfig().graph.reproject_range == 6.0
