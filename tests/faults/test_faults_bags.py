"""Faults in recorded logs, through ``wvn run`` (the CLI entry point) on real MCAP bags.

Each bag is the walk of ``fault_world`` with one fault injected, written with rosbags' writer
and the project's message builders. Each case asserts the counter or error, and that the model
the run wrote equals the clean run's where the fault should have changed nothing.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fault_world import (
    CAMERA,
    PROBE,
    TS,
    H,
    Message,
    W,
    config,
    pose,
    render,
    walk_messages,
    write_bag,
)

from wvn import WVNPipeline
from wvn.cli import main
from wvn.config import WVNConfig, config_to_dict
from wvn.io import messages as m

pytestmark = pytest.mark.faults

CFG = config()
TOPICS = CFG.topics


def run(tmp: Path, msgs: list[Message], cfg: WVNConfig = CFG, name: str = "bag") -> dict[str, Any]:
    """``wvn run`` on the bag of ``msgs``; returns metrics.json (the exit code must be 0; a run
    that skips most of its images would exit 3, which ``--allow-empty`` turns off here: these
    tests assert the skips themselves, from the metrics)."""
    bag = write_bag(tmp / name, msgs)
    cfg_path = tmp / f"{name}.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    out = tmp / f"{name}_out"
    assert (
        main(["run", str(bag), "--out", str(out), "--config", str(cfg_path), "--allow-empty"]) == 0
    )
    metrics: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    metrics["out"] = out
    return metrics


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    metrics = run(tmp_path_factory.mktemp("clean"), walk_messages(TOPICS))
    assert metrics["learning_steps"] > 0 and metrics["images"] == 15
    pred = WVNPipeline.from_checkpoint(metrics["out"] / "checkpoint.pt").predict(PROBE)
    metrics["prediction"] = pred.traversability
    return metrics


def assert_same_model(metrics: dict[str, Any], clean: dict[str, Any]) -> None:
    """The run learned exactly what the clean run learned."""
    for key in ("images", "mission_nodes", "supervised_mission_nodes", "learning_steps"):
        assert metrics[key] == clean[key], key
    pred = WVNPipeline.from_checkpoint(metrics["out"] / "checkpoint.pt").predict(PROBE)
    np.testing.assert_array_equal(pred.traversability, clean["prediction"])


def frame(msgs: list[Message], k: int, role: str = "image") -> int:
    """Index of the ``k``-th message on ``role``'s topic."""
    topic = getattr(TOPICS, role)
    return [i for i, msg in enumerate(msgs) if msg[1] == topic][k]


def insert_after(msgs: list[Message], i: int, role: str, msgtype: str, msg: Any) -> None:
    """Insert ``msg`` on ``role``'s topic, logged 1 ms after message ``i``."""
    msgs.insert(i + 1, (msgs[i][0] + 0.001, getattr(TOPICS, role), m.MSGTYPES[msgtype], msg))


def image_msg_with(t: float, **fields: Any) -> Any:
    good = m.compressed_image_msg(TS, t, render(pose(1.0)), TOPICS.camera_frame, "png", 90)
    return dataclasses.replace(good, **fields)


BAD_IMAGES = {
    "garbage_bytes": ({"data": np.frombuffer(b"\x00garbage" * 50, np.uint8)}, "corrupt"),
    "truncated_png": (None, "corrupt"),
    "empty_data": ({"data": np.zeros(0, np.uint8)}, "corrupt"),
    "wrong_format": ({"format": "bmp"}, "unsupported compressed image format 'bmp'"),
}


@pytest.mark.parametrize("kind", sorted(BAD_IMAGES))
def test_undecodable_image_is_skipped_and_counted(tmp_path, clean, caplog, kind: str) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 5)
    t = msgs[i][0] + 0.001
    fields, reason = BAD_IMAGES[kind]
    if fields is None:
        data = bytes(msgs[i][3].data)
        fields = {"data": np.frombuffer(data[: len(data) // 2], np.uint8)}
    insert_after(msgs, i, "image", "compressed_image", image_msg_with(t, **fields))
    with caplog.at_level(logging.WARNING, logger="wvn.io.bag"):
        metrics = run(tmp_path, msgs)
    assert metrics["skipped_messages"] == 1
    assert f"{TOPICS.image} at t=" in caplog.text and reason in caplog.text
    assert_same_model(metrics, clean)


def test_oversized_message_is_dropped_with_a_warning_and_counted(tmp_path, clean, caplog) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 3)
    t = msgs[i][0] + 0.001
    padded = np.concatenate([msgs[i][3].data, np.zeros(200_000, np.uint8)])
    insert_after(msgs, i, "image", "compressed_image", image_msg_with(t, data=padded))
    cfg = config(limits={"max_message_bytes": 100_000})
    with caplog.at_level(logging.WARNING, logger="wvn.io.bag"):
        metrics = run(tmp_path, msgs, cfg)
    assert metrics["oversized_messages"] == {TOPICS.image: 1}
    assert metrics["skipped_messages"] == 0
    assert "larger than limits.max_message_bytes=100000" in caplog.text
    assert_same_model(metrics, clean)


def test_image_with_too_many_pixels_is_not_decoded(tmp_path, clean, caplog) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 2)
    t = msgs[i][0] + 0.001
    big = np.zeros((8 * H, 8 * W, 3), np.uint8)  # a few kB of PNG, 196608 pixels decoded
    insert_after(msgs, i, "image", "compressed_image",
                 m.compressed_image_msg(TS, t, big, TOPICS.camera_frame, "png", 90))  # fmt: skip
    cfg = config(limits={"max_image_pixels": 4 * H * W})
    with caplog.at_level(logging.WARNING, logger="wvn.io.bag"):
        metrics = run(tmp_path, msgs, cfg)
    assert metrics["skipped_messages"] == 1
    assert "512x384 = 196608 pixels is larger than limits.max_image_pixels=12288" in caplog.text
    assert_same_model(metrics, clean)


def test_zero_camera_info_is_skipped(tmp_path, clean, caplog) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 4, "camera_info")
    zero = dataclasses.replace(msgs[i][3], k=np.zeros(9))
    insert_after(msgs, i, "camera_info", "camera_info", zero)
    with caplog.at_level(logging.WARNING, logger="wvn.io.bag"):
        metrics = run(tmp_path, msgs)
    assert metrics["skipped_messages"] == 1
    assert TOPICS.camera_info in caplog.text
    assert_same_model(metrics, clean)


def test_images_before_any_valid_camera_info_are_skipped(tmp_path) -> None:
    msgs = walk_messages(TOPICS)
    for k in range(3):  # the first three camera infos are all zeros
        i = frame(msgs, k, "camera_info")
        msgs[i] = (*msgs[i][:3], dataclasses.replace(msgs[i][3], k=np.zeros(9)))
    metrics = run(tmp_path, msgs)
    assert metrics["skipped_messages"] == 3
    assert metrics["skipped_images"] == {"no camera info yet": 3}
    assert metrics["images"] == 12 and metrics["learning_steps"] > 0


def test_inconsistent_camera_info_skips_the_images_with_the_reason(tmp_path) -> None:
    msgs = walk_messages(TOPICS)
    for k in range(15):
        i = frame(msgs, k, "camera_info")
        big = m.camera_info_msg(TS, msgs[i][0], CAMERA.scaled(2 * H, 2 * W).K, 2 * H, 2 * W,
                                TOPICS.camera_frame)  # fmt: skip
        msgs[i] = (*msgs[i][:3], big)
    metrics = run(tmp_path, msgs)
    assert metrics["images"] == 0
    assert metrics["skipped_images"] == {"image is 64x48 but camera info says 128x96": 15}


def test_missing_camera_info_topic_is_a_clear_error(tmp_path, capsys) -> None:
    msgs = [msg for msg in walk_messages(TOPICS) if msg[1] != TOPICS.camera_info]
    bag = write_bag(tmp_path / "bag", msgs)
    assert main(["run", str(bag), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"lacks the topic(s) camera_info ({TOPICS.camera_info})" in err
    assert "Traceback" not in err


def odometry(t: float, T: np.ndarray, twist: list[float]) -> Any:
    return m.odometry_msg(TS, t, T, twist, TOPICS.world_frame, TOPICS.base_frame)


def test_nan_odometry_is_skipped(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 20, "odometry")
    nan = odometry(msgs[i][0] + 0.001, pose(1.0), [0.5, 0, 0, 0, 0, 0])
    nan.pose.pose.position.x = float("nan")
    insert_after(msgs, i, "odometry", "odometry", nan)
    metrics = run(tmp_path, msgs)
    assert metrics["skipped_messages"] == 1
    assert_same_model(metrics, clean)


def test_absurd_odometry_twist_is_rejected_and_counted(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 20, "odometry")
    t = msgs[i][0] + 0.001
    insert_after(msgs, i, "odometry", "odometry", odometry(t, pose(0.5 * t), [1e6, 0, 0, 0, 0, 0]))
    metrics = run(tmp_path, msgs)
    assert metrics["rejected_inputs"] == {
        "InputError: v_measured is beyond limits.max_speed=10 m/s": 1
    }
    assert_same_model(metrics, clean)


def test_late_messages_within_the_reorder_window_change_nothing(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    late = {TOPICS.image, TOPICS.camera_info}
    for i, msg in enumerate(msgs):  # camera messages arrive 0.3 s late (window 0.5 s)
        if msg[1] in late:
            msgs[i] = (msg[0] + 0.3, *msg[1:])
    msgs.sort(key=lambda msg: msg[0])
    assert_same_model(run(tmp_path, msgs), clean)


def test_messages_written_out_of_order_change_nothing(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    rng = np.random.default_rng(0)
    for i in rng.choice(np.arange(1, len(msgs) - 1), size=40, replace=False):
        if msgs[i][0] != msgs[i + 1][0]:  # file order differs from log-time order
            msgs[i], msgs[i + 1] = msgs[i + 1], msgs[i]
    assert_same_model(run(tmp_path, msgs), clean)


def test_message_later_than_the_window_is_rejected_as_going_backwards(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 30, "odometry")
    t = msgs[i][0]
    late = (t + 2.0, TOPICS.odometry, m.MSGTYPES["odometry"],
            odometry(t + 0.001, pose(0.5 * t), [0.5, 0, 0, 0, 0, 0]))  # fmt: skip
    msgs.append(late)
    msgs.sort(key=lambda msg: msg[0])
    metrics = run(tmp_path, msgs)
    [(reason, count)] = metrics["rejected_inputs"].items()
    assert reason == "InputError: timestamp went backwards" and count == 1
    assert_same_model(metrics, clean)


def test_a_stamp_far_in_the_future_is_rejected(tmp_path, clean) -> None:
    msgs = walk_messages(TOPICS)
    i = frame(msgs, 10, "odometry")
    t = msgs[i][0] + 0.001
    insert_after(
        msgs, i, "odometry", "odometry", odometry(1e6, pose(0.5 * t), [0.5, 0, 0, 0, 0, 0])
    )
    metrics = run(tmp_path, msgs)
    [(reason, count)] = metrics["rejected_inputs"].items()
    assert reason.startswith("InputError: timestamp jumped ahead by more than") and count == 1
    assert_same_model(metrics, clean)


def test_duplicated_messages_still_learn(tmp_path, clean) -> None:
    msgs = [msg for msg in walk_messages(TOPICS) for _ in (0, 1)]
    metrics = run(tmp_path, msgs)
    assert metrics["odometry_samples"] == 2 * clean["odometry_samples"]
    assert metrics["images"] == 2 * clean["images"] and metrics["rejected_inputs"] == {}
    assert metrics["learning_steps"] > clean["learning_steps"]
    pred = WVNPipeline.from_checkpoint(metrics["out"] / "checkpoint.pt").predict(PROBE)
    assert np.isfinite(pred.traversability).all()


def test_out_pointing_at_a_file_is_a_clear_error(tmp_path, capsys) -> None:
    bag = write_bag(tmp_path / "bag", walk_messages(TOPICS, n=8))
    target = tmp_path / "results.txt"
    target.write_text("keep me")
    assert main(["run", str(bag), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert f"output folder {target} exists and is not a folder" in err
    assert "Traceback" not in err and "FileExistsError" not in err
    assert target.read_text() == "keep me"
