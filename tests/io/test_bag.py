"""Real bags written in tmp_path (ROS 2 MCAP and sqlite3, ROS 1) read back through read_log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from wvn.config import TopicsConfig
from wvn.errors import ConfigError, InputError
from wvn.io import (
    BagWriter,
    CameraInfoEvent,
    CommandEvent,
    GroundTruthEvent,
    ImageEvent,
    LogError,
    LogNotFoundError,
    MessageDecodeError,
    MissingTopicError,
    OdometryEvent,
    TransformEvent,
    log_summary,
    read_log,
)
from wvn.io.messages import compressed_image_msg, image_msg, odometry_msg

TOPICS = TopicsConfig()
ROS2 = get_typestore(Stores.ROS2_JAZZY)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
K = np.array([[40.0, 0.0, 16.5], [0.0, 41.0, 12.25], [0.0, 0.0, 1.0]])
H, W = 24, 32


def image_at(k: int) -> np.ndarray:
    """A smooth colour image with a little noise, different for each ``k``."""
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([xx * 6 + 10 * k, yy * 8, 200 - 5 * k + 0 * xx], axis=2)
    noise = np.random.default_rng(k).integers(-4, 5, (H, W, 3))
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def pose_at(k: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.01 * k, -0.02 * k, 0.3 * k]).as_matrix()
    T[:3, 3] = [0.1 * k, -0.05 * k, 0.001 * k]
    return T


def twist_at(k: int) -> np.ndarray:
    return np.array([0.5, 0.01 * k, 0.0, 0.0, 0.0, -0.1 * k])


def mask_at(k: int) -> np.ndarray:
    mask = np.full((H, W), 128, np.uint8)
    mask[k:, :] = 255
    mask[:, :k] = 0
    return mask


T_BASE_CAM = np.array([[0.0, 0, 1, 0.4], [-1, 0, 0, 0], [0, -1, 0, 0.6], [0, 0, 0, 1]])


def write_full_log(path: Path, compressed: bool | str = False) -> None:
    """Images and ground truth at 2 Hz, odometry and command at 10 Hz, one static transform."""
    with BagWriter(path, TOPICS) as bag:
        bag.write_static_transform(0.0, "base", "camera", T_BASE_CAM)
        for k in range(10):
            t = k / 10
            bag.write_odometry(t, pose_at(k), twist_at(k))
            bag.write_command(t, twist_at(k) + 0.1)
            if k % 5 == 0:
                bag.write_camera_info(t, K, H, W)
                bag.write_image(t, image_at(k), compressed=compressed)  # type: ignore[arg-type]
                bag.write_ground_truth(t, mask_at(k))
        assert bag.counts[TOPICS.odometry] == 10


@pytest.fixture(scope="module")
def full_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "full"
    write_full_log(path)
    return path


def test_mcap_roundtrip_of_every_message_kind(full_log: Path) -> None:
    assert (full_log / "metadata.yaml").is_file() and list(full_log.glob("*.mcap"))
    events = list(read_log(full_log, TOPICS))
    times = [e.t for e in events]
    assert times == sorted(times)
    by_type: dict[type, list] = {}
    for e in events:
        by_type.setdefault(type(e), []).append(e)
    counts = {cls.__name__: len(v) for cls, v in by_type.items()}
    assert counts == {
        "TransformEvent": 1,
        "OdometryEvent": 10,
        "CommandEvent": 10,
        "CameraInfoEvent": 2,
        "ImageEvent": 2,
        "GroundTruthEvent": 2,
    }
    for k, odo in enumerate(by_type[OdometryEvent]):
        assert isinstance(odo, OdometryEvent) and odo.t == k / 10
        np.testing.assert_allclose(odo.T_world_base, pose_at(k), atol=1e-12)
        np.testing.assert_array_equal(odo.twist, twist_at(k))
    for k, cmd in enumerate(by_type[CommandEvent]):
        assert isinstance(cmd, CommandEvent) and cmd.t == k / 10
        np.testing.assert_array_equal(cmd.twist, twist_at(k) + 0.1)
    for k, img, info, gt in zip(
        (0, 5),
        by_type[ImageEvent],
        by_type[CameraInfoEvent],
        by_type[GroundTruthEvent],
        strict=True,
    ):
        assert isinstance(img, ImageEvent) and img.t == k / 10 and img.frame_id == "camera"
        np.testing.assert_array_equal(img.image, image_at(k))
        assert isinstance(info, CameraInfoEvent) and (info.height, info.width) == (H, W)
        np.testing.assert_array_equal(info.K, K)
        assert isinstance(gt, GroundTruthEvent)
        np.testing.assert_array_equal(gt.mask, mask_at(k))
    [tf] = by_type[TransformEvent]
    assert isinstance(tf, TransformEvent) and (tf.parent, tf.child) == ("base", "camera")
    np.testing.assert_allclose(tf.T, T_BASE_CAM, atol=1e-12)


def test_counts_and_summary(full_log: Path) -> None:
    expected = {
        TOPICS.image: 2,
        TOPICS.camera_info: 2,
        TOPICS.odometry: 10,
        TOPICS.command: 10,
        TOPICS.ground_truth: 2,
        TOPICS.tf_static: 1,
    }
    assert log_summary(full_log) == dict(sorted(expected.items()))
    assert log_summary(full_log, TOPICS) == expected
    assert read_log(full_log, TOPICS).counts == expected
    only_odo = TopicsConfig(image="/other/image")
    assert log_summary(full_log, only_odo)["/other/image"] == 0


def test_bare_mcap_file_and_partial_iteration(full_log: Path) -> None:
    [mcap] = full_log.glob("*.mcap")
    with read_log(mcap, TOPICS) as reader:
        first = next(reader)
    assert isinstance(first, TransformEvent)
    n = sum(1 for _ in read_log(mcap, TOPICS, required=()))
    assert n == 27


def test_bag_directory_without_metadata(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag", TOPICS) as bag:
        for k in range(3):
            bag.write_odometry(k / 10, pose_at(k), twist_at(k))
    (tmp_path / "bag" / "metadata.yaml").unlink()
    assert len(list(read_log(tmp_path / "bag", TOPICS, required=("odometry",)))) == 3


@pytest.mark.parametrize(("fmt", "tol"), [("jpeg", 4.0), ("png", 0.0)])
def test_compressed_images(tmp_path: Path, fmt: str, tol: float) -> None:
    write_full_log(tmp_path / "bag", compressed=fmt)
    images = [e for e in read_log(tmp_path / "bag", TOPICS) if isinstance(e, ImageEvent)]
    assert [e.t for e in images] == [0.0, 0.5]
    for k, e in zip((0, 5), images, strict=True):
        assert e.image.shape == (H, W, 3)
        assert np.abs(e.image.astype(int) - image_at(k)).mean() <= tol


def test_sqlite3_storage(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "db", TOPICS, storage="sqlite3") as bag:
        bag.write_odometry(1.0, pose_at(2), twist_at(2))
    assert list((tmp_path / "db").glob("*.db3"))
    [odo] = read_log(tmp_path / "db", TOPICS, required=("odometry",))
    assert isinstance(odo, OdometryEvent) and odo.t == 1.0
    np.testing.assert_allclose(odo.T_world_base, pose_at(2), atol=1e-12)


def test_ros1_bag(tmp_path: Path) -> None:
    path = tmp_path / "log.bag"
    with Writer1(path) as bag:
        img_conn = bag.add_connection(TOPICS.image, "sensor_msgs/msg/Image", typestore=ROS1)
        odo_conn = bag.add_connection(TOPICS.odometry, "nav_msgs/msg/Odometry", typestore=ROS1)
        for k in range(4):
            t = 1.0 + k / 10
            odo = odometry_msg(ROS1, t, pose_at(k), twist_at(k), "world", "base")
            bag.write(odo_conn, int(t * 1e9), ROS1.serialize_ros1(odo, "nav_msgs/msg/Odometry"))
            if k % 2 == 0:
                img = image_msg(ROS1, t, image_at(k), "camera")
                bag.write(img_conn, int(t * 1e9), ROS1.serialize_ros1(img, "sensor_msgs/msg/Image"))
    events = list(read_log(path, TOPICS, required=("image", "odometry")))
    assert [e.t for e in events] == sorted(e.t for e in events)
    odos = [e for e in events if isinstance(e, OdometryEvent)]
    assert [e.t for e in odos] == [1.0, 1.1, 1.2, 1.3]
    assert [e.t for e in events if isinstance(e, ImageEvent)] == [1.0, 1.2]
    for k, e in enumerate(odos):
        np.testing.assert_allclose(e.T_world_base, pose_at(k), atol=1e-12)
        np.testing.assert_array_equal(e.twist, twist_at(k))
    imgs = [e for e in events if isinstance(e, ImageEvent)]
    for k, img in zip((0, 2), imgs, strict=True):
        np.testing.assert_array_equal(img.image, image_at(k))
    assert log_summary(path) == {TOPICS.image: 2, TOPICS.odometry: 4}


# ----------------------------------------------------------------------------- bad messages
def write_raw(path: Path, items: list[tuple[str, str, float, object]]) -> None:
    """Write (topic, msgtype, log time, message) with rosbags directly, bypassing BagWriter."""
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
        conns = {}
        for topic, msgtype, t, msg in items:
            if topic not in conns:
                conns[topic] = bag.add_connection(topic, msgtype, typestore=ROS2)
            bag.write(conns[topic], round(t * 1e9), ROS2.serialize_cdr(msg, msgtype))


def test_corrupt_compressed_image_raises_or_is_skipped(tmp_path: Path) -> None:
    ctype = "sensor_msgs/msg/CompressedImage"
    msgs = [compressed_image_msg(ROS2, 1.0 + k, image_at(k), "camera", "png") for k in range(3)]
    msgs[1].data = np.frombuffer(b"not an image at all", np.uint8)
    write_raw(tmp_path / "bag", [(TOPICS.image, ctype, 1.0 + k, m) for k, m in enumerate(msgs)])

    reader = read_log(tmp_path / "bag", TOPICS, required=("image",))
    first = next(reader)
    assert isinstance(first, ImageEvent) and first.t == 1.0
    with pytest.raises(
        MessageDecodeError, match=r"/wvn/camera/image at t=2\.000000000 s.*corrupt"
    ) as info:
        next(reader)
    assert (info.value.topic, info.value.t) == (TOPICS.image, 2.0)
    assert isinstance(info.value, InputError)

    reader = read_log(tmp_path / "bag", TOPICS, required=("image",), on_error="skip")
    images = list(reader)
    assert [e.t for e in images] == [1.0, 3.0]
    np.testing.assert_array_equal(images[1].image, image_at(2))  # type: ignore[union-attr]
    assert reader.skipped == 1 and reader.errors[0].t == 2.0


def test_unknown_encoding_names_encoding_and_topic(tmp_path: Path) -> None:
    msg = image_msg(ROS2, 1.0, image_at(0), "camera")
    msg.encoding = "yuv422"
    write_raw(tmp_path / "bag", [(TOPICS.image, "sensor_msgs/msg/Image", 1.0, msg)])
    with pytest.raises(
        InputError, match=r"/wvn/camera/image .*unsupported image encoding 'yuv422'"
    ):
        list(read_log(tmp_path / "bag", TOPICS, required=("image",)))
    reader = read_log(tmp_path / "bag", TOPICS, required=("image",), on_error="skip")
    assert list(reader) == [] and reader.skipped == 1


def test_wrong_message_type_on_a_topic(tmp_path: Path) -> None:
    msg = image_msg(ROS2, 1.0, image_at(0), "camera")
    write_raw(tmp_path / "bag", [(TOPICS.odometry, "sensor_msgs/msg/Image", 1.0, msg)])
    with pytest.raises(
        LogError, match=r"/wvn/odometry .*carries sensor_msgs/msg/Image; expected nav_msgs"
    ):
        read_log(tmp_path / "bag", TOPICS, required=())


def test_reorder_window_sorts_by_stamp(tmp_path: Path) -> None:
    # the image (stamp 1.00) arrives after the odometry (stamp 1.05): transport latency
    odo = odometry_msg(ROS2, 1.05, pose_at(0), twist_at(0), "world", "base")
    img = image_msg(ROS2, 1.0, image_at(0), "camera")
    later = odometry_msg(ROS2, 3.0, pose_at(1), twist_at(1), "world", "base")
    write_raw(
        tmp_path / "bag",
        [
            (TOPICS.odometry, "nav_msgs/msg/Odometry", 1.06, odo),
            (TOPICS.image, "sensor_msgs/msg/Image", 1.1, img),
            (TOPICS.odometry, "nav_msgs/msg/Odometry", 3.0, later),
        ],
    )
    req = ("image", "odometry")
    assert [e.t for e in read_log(tmp_path / "bag", TOPICS, required=req)] == [1.0, 1.05, 3.0]
    no_window = TopicsConfig(reorder_window=0.0)
    assert [e.t for e in read_log(tmp_path / "bag", no_window, required=req)] == [1.05, 1.0, 3.0]


# ------------------------------------------------------------------------------ bad logs, API
def test_missing_topic_lists_what_the_log_has(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag", TOPICS) as bag:
        for k in range(3):
            bag.write_odometry(k / 10, pose_at(k), twist_at(k))
    with pytest.raises(MissingTopicError, match=r"image \(/wvn/camera/image\).*command") as info:
        read_log(tmp_path / "bag", TOPICS)
    assert "it has: /wvn/odometry (nav_msgs/msg/Odometry, 3)" in str(info.value)
    assert len(list(read_log(tmp_path / "bag", TOPICS, required=("odometry",)))) == 3


def test_absent_path_and_existing_output(tmp_path: Path) -> None:
    with pytest.raises(LogNotFoundError, match="does not exist"):
        read_log(tmp_path / "nope", TOPICS)
    with pytest.raises(FileNotFoundError):
        log_summary(tmp_path / "nope.bag")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match=r"no metadata\.yaml and 0"):
        read_log(tmp_path / "empty", TOPICS)
    with pytest.raises(LogError, match="exists already"):
        BagWriter(tmp_path / "empty", TOPICS)


def test_writer_rejects_mixed_image_types_and_bad_inputs(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag", TOPICS) as bag:
        bag.write_image(0.0, image_at(0))
        with pytest.raises(InputError, match="already carries sensor_msgs/msg/Image"):
            bag.write_image(0.1, image_at(1), compressed=True)
        with pytest.raises(InputError, match=r"\(H, W, 3\)"):
            bag.write_image(0.1, image_at(1)[:, :, 0])
        with pytest.raises(InputError, match=">= 0"):
            bag.write_command(-1.0, np.zeros(6))
    with pytest.raises(LogError, match="closed"):
        bag.write_command(1.0, np.zeros(6))
    assert log_summary(tmp_path / "bag") == {TOPICS.image: 1}


def test_writer_keeps_the_log_when_the_recorder_fails(tmp_path: Path) -> None:
    with (
        pytest.raises(RuntimeError, match="simulator crashed"),
        BagWriter(tmp_path / "bag", TOPICS) as bag,
    ):
        bag.write_odometry(0.5, pose_at(1), twist_at(1))
        raise RuntimeError("simulator crashed")
    [odo] = read_log(tmp_path / "bag", TOPICS, required=("odometry",))
    assert isinstance(odo, OdometryEvent) and odo.t == 0.5


def test_bad_reader_options(full_log: Path) -> None:
    with pytest.raises(ConfigError, match="on_error must be"):
        read_log(full_log, TOPICS, on_error="ignore")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="required topics must be among"):
        read_log(full_log, TOPICS, required=("lidar",))
    with pytest.raises(ConfigError, match="same topic"):
        read_log(full_log, TopicsConfig(ground_truth=TOPICS.image))
