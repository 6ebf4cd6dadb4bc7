"""Faults at the Python API (WVNPipeline): bad images, camera infos, poses, twists and times.

Each case asserts the error (type and what the message names) and that the pipeline which got
the bad input still equals a twin that did not, and both go on predicting and learning alike.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from fault_world import (
    CAMERA,
    PROBE,
    SPEED,
    H,
    W,
    assert_same_state,
    assert_unharmed,
    config,
    drive,
    pose,
    reference,
    render,
    sample,
    trained,
)

from wvn import CameraInfo, InputError, WVNPipeline

pytestmark = pytest.mark.faults

T_NOW, POSE_NOW = sample(60)
IMG = render(POSE_NOW, seed=60)
TWIST = [SPEED, 0.0, 0.0]


@pytest.fixture
def pipe() -> WVNPipeline:
    """A pipeline trained on 60 samples of the walk (compared with its twin's snapshots)."""
    return trained()


def _nan_pose() -> np.ndarray:
    T = pose(3.0)
    T[1, 3] = np.nan
    return T


def _inf_pose() -> np.ndarray:
    T = pose(3.0)
    T[0, 0] = np.inf
    return T


def _skewed_pose() -> np.ndarray:
    T = pose(3.0)
    T[:3, :3] = [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    return T


def _corrupt_bits() -> np.ndarray:
    img = IMG.copy().reshape(-1)
    return img[: img.size - 7]  # a buffer that no longer holds H x W x 3 pixels


IMAGE_FAULTS = {
    "corrupt_buffer": (_corrupt_bits(), r"must have shape \(H, W, 3\)"),
    "grey_2d": (IMG[..., 0], r"must have shape \(H, W, 3\)"),
    "rgba": (np.dstack([IMG, IMG[..., :1]]), r"must have shape \(H, W, 3\), got \(48, 64, 4\)"),
    "empty": (np.zeros((0, 0, 3), np.uint8), r"empty or too small"),
    "truncated_rows": (IMG[:3], r"empty or too small: shape \(3, 64, 3\)"),
    "none": (None, r"image is None"),
    "uint16": (IMG.astype(np.uint16) * 256, r"uint8 or float in \[0, 1\], got dtype uint16"),
    "int64": (IMG.astype(np.int64), r"got dtype int64"),
    "string": ("not an image", r"must have shape \(H, W, 3\)"),
    "ragged_list": ([[1, 2, 3], [4, 5]], r"image is not an array"),
    "float_out_of_range": (IMG.astype(np.float32), r"float image must lie in \[0, 1\]"),
    "float_nan": (np.full((H, W, 3), np.nan, np.float32), r"NaN or infinite"),
}


@pytest.mark.parametrize("kind", sorted(IMAGE_FAULTS))
def test_bad_image_is_refused_and_nothing_changes(pipe, kind: str) -> None:
    image, message = IMAGE_FAULTS[kind]
    with pytest.raises(InputError, match=message):
        pipe.add_image(T_NOW, image, CAMERA, POSE_NOW)
    with pytest.raises(InputError, match=message):
        pipe.predict(image)
    assert_unharmed(pipe)


def test_oversized_image_is_refused_before_any_resize() -> None:
    cfg = config(limits={"max_image_pixels": H * W})
    pipe = trained(cfg)
    big = np.zeros((2 * H, 2 * W, 3), np.uint8)
    big_camera = CAMERA.scaled(2 * H, 2 * W)
    with pytest.raises(InputError, match=r"128x96 = 12288 pixels .*limits\.max_image_pixels=3072"):
        pipe.add_image(T_NOW, big, big_camera, POSE_NOW)
    with pytest.raises(InputError, match=r"limits\.max_image_pixels"):
        pipe.predict(big)
    assert_unharmed(pipe)


def test_read_only_image_gives_no_torch_warning_and_the_same_prediction(pipe) -> None:
    frozen = PROBE.copy()
    frozen.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch's "not writable" UserWarning would fail here
        out = pipe.predict(frozen)
    np.testing.assert_array_equal(out.traversability, pipe.predict(PROBE).traversability)


CAMERA_FAULTS = {
    "missing": (lambda: None, r"camera info is missing"),
    "zero_K": (lambda: CameraInfo(np.zeros((3, 3)), H, W, CAMERA.T_base_cam), r"focal lengths"),
    "zero_size": (lambda: CameraInfo(CAMERA.K, 0, 0, CAMERA.T_base_cam), r"size must be positive"),
    "nan_K": (lambda: CameraInfo(np.full((3, 3), np.nan), H, W, CAMERA.T_base_cam), r"finite"),
    "inconsistent_size": (
        lambda: CameraInfo(CAMERA.K, 2 * H, 2 * W, CAMERA.T_base_cam),
        r"image is 64x48 but camera info says 128x96",
    ),
}


@pytest.mark.parametrize("kind", sorted(CAMERA_FAULTS))
def test_bad_camera_info_is_refused(pipe, kind: str) -> None:
    make, message = CAMERA_FAULTS[kind]
    with pytest.raises(InputError, match=message):
        pipe.add_image(T_NOW, IMG, make(), POSE_NOW)
    assert_unharmed(pipe)


POSE_FAULTS = {
    "nan": (_nan_pose, r"T_world_base contains NaN or infinite"),
    "inf": (_inf_pose, r"T_world_base contains NaN or infinite"),
    "not_rigid": (_skewed_pose, r"rotation block is not orthonormal"),
    "wrong_shape": (lambda: np.eye(3), r"\(4, 4\) homogeneous matrix, got shape \(3, 3\)"),
    "absurd_far": (lambda: pose(1e12), r"beyond limits\.max_position=1e\+06 m"),
    "absurd_huge": (lambda: pose(1e300, -1e300), r"beyond limits\.max_position"),
}


@pytest.mark.parametrize("kind", sorted(POSE_FAULTS))
def test_bad_pose_is_refused_everywhere(pipe, kind: str) -> None:
    make, message = POSE_FAULTS[kind]
    with pytest.raises(InputError, match=message):
        pipe.add_proprioception(T_NOW, make(), TWIST, TWIST)
    with pytest.raises(InputError, match=message):
        pipe.add_image(T_NOW, IMG, CAMERA, make())
    assert_unharmed(pipe)


TWIST_FAULTS = {
    "nan": ([np.nan, 0, 0], r"v_measured contains NaN or infinite"),
    "inf": ([0, -np.inf, 0], r"v_measured contains NaN or infinite"),
    "absurd_speed": ([1e200, 0, 0], r"v_measured is beyond limits\.max_speed=10 m/s"),
    "fast_but_finite": ([300.0, 400.0, 0], r"planar speed 500 m/s"),
    "absurd_yaw_rate": ([0.5, 0, 1e6], r"v_measured is beyond limits\.max_yaw_rate=10 rad/s"),
    "wrong_size": ([0.5, 0], r"v_measured must have 3 values"),
    "six_dof_absurd": ([0.5, 0, 0, 0, 0, 1e9], r"max_yaw_rate"),
}


@pytest.mark.parametrize("kind", sorted(TWIST_FAULTS))
def test_bad_twist_never_reaches_the_score_filter(pipe, kind: str) -> None:
    twist, message = TWIST_FAULTS[kind]
    with pytest.raises(InputError, match=message):
        pipe.add_proprioception(T_NOW, POSE_NOW, twist, TWIST)
    with pytest.raises(InputError, match=message.replace("v_measured", "v_command")):
        pipe.add_proprioception(T_NOW, POSE_NOW, TWIST, twist)
    assert np.isfinite(pipe.scorer.error) and pipe.scorer.score == reference(pipe.cfg)[0].score
    assert_unharmed(pipe)


def test_absurd_twist_below_the_overflow_is_refused_too(pipe) -> None:
    """1e6 m/s does not overflow, but would hold the score at 0 for many seconds."""
    with pytest.raises(InputError, match=r"limits\.max_speed"):
        pipe.add_proprioception(T_NOW, POSE_NOW, [1e6, 0, 0], TWIST)
    assert_unharmed(pipe)
    assert pipe.scorer.score > 0.9


@pytest.mark.parametrize("t", ["abc", None, [1.0, 2.0], {"t": 1}, b"12", np.nan, np.inf])
def test_non_numeric_or_non_finite_timestamp_is_an_input_error(pipe, t: object) -> None:
    with pytest.raises(InputError, match=r"timestamp must be (a number of seconds|finite)"):
        pipe.add_proprioception(t, POSE_NOW, TWIST, TWIST)  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"timestamp must be (a number of seconds|finite)"):
        pipe.add_image(t, IMG, CAMERA, POSE_NOW)  # type: ignore[arg-type]
    assert_unharmed(pipe)


def test_time_going_backwards_is_refused(pipe) -> None:
    with pytest.raises(InputError, match=r"timestamp went backwards: got t=1\.0"):
        pipe.add_proprioception(1.0, POSE_NOW, TWIST, TWIST)
    assert_unharmed(pipe)


def test_duplicated_timestamps_are_taken_and_stay_finite(pipe) -> None:
    t_last, T_last = sample(59)
    for _ in range(5):
        s = pipe.add_proprioception(t_last, T_last, TWIST, [0.0, 0, 0])
        assert 0.0 <= s <= 1.0
    assert np.isfinite(pipe.scorer.error)
    steps = pipe.learner.steps
    drive(pipe, 60, 20)
    assert pipe.learner.steps > steps
    assert np.isfinite(pipe.predict(PROBE).traversability).all()


def test_single_forward_time_glitch_cannot_lock_out_later_samples(pipe) -> None:
    with pytest.raises(InputError, match=r"jumped ahead by more than limits\.max_time_jump=10 s"):
        pipe.add_proprioception(1e9, POSE_NOW, TWIST, TWIST)
    assert_unharmed(pipe)  # the normal samples after the glitch are all taken


def test_a_confirmed_clock_jump_is_followed(pipe) -> None:
    with pytest.raises(InputError, match=r"max_time_jump"):
        pipe.add_proprioception(1000.0, POSE_NOW, TWIST, TWIST)
    pipe.add_proprioception(1000.05, POSE_NOW, TWIST, TWIST)  # confirms the new clock
    pipe.add_proprioception(1000.1, POSE_NOW, TWIST, TWIST)
    with pytest.raises(InputError, match=r"backwards"):
        pipe.add_proprioception(5.0, POSE_NOW, TWIST, TWIST)


def test_pose_jump_restarts_the_footprint_track(pipe) -> None:
    assert len(pipe.supervision_graph) > 5
    far = pose(SPEED * T_NOW, 200.0)  # an odometry reset: 200 m sideways
    pipe.add_proprioception(T_NOW, far, TWIST, TWIST)
    assert pipe.track_restarts == 1
    assert len(pipe.supervision_graph) == 1  # no footprint ribbon spans the jump
    assert pipe.supervision_graph.length == 0.0
    nodes = len(pipe.mission_graph)
    pipe.add_image(T_NOW, IMG, CAMERA, far)
    assert len(pipe.mission_graph) == nodes + 1
    assert np.isfinite(pipe.predict(PROBE).traversability).all()


def test_bad_input_before_any_data_leaves_a_fresh_pipeline_fresh() -> None:
    pipe, twin = WVNPipeline(config()), WVNPipeline(config())
    with pytest.raises(InputError):
        pipe.add_proprioception(0.0, pose(0.0), [1e200, 0, 0], TWIST)
    with pytest.raises(InputError):
        pipe.add_proprioception("0.0", pose(0.0), TWIST, TWIST)  # type: ignore[arg-type]
    drive(pipe, 0, 60)
    drive(twin, 0, 60)
    assert_same_state(pipe, twin)
