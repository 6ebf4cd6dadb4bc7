"""`wvn run`: progress on stderr (none with --quiet), inputs checked before the model loads, and
exit 3 for a run that learned nothing or skipped most of its images (0 with --allow-empty)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_pipeline import CAMERA, T_BASE_CAM, pose, render, small_config
from test_replay import record

from wvn.cli import EXIT_EMPTY, EXIT_ERROR, main
from wvn.config import config_to_dict
from wvn.io import BagWriter


@pytest.fixture
def cfg_path(tmp_path: Path) -> Path:
    cfg = small_config(replay={"overlay_every": 0, "steps_per_image": 5})
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    return path


def _run(log: Path, out: Path, cfg_path: Path, *extra: str) -> int:
    return main(["run", str(log), "--out", str(out), "--config", str(cfg_path), *extra])


def _still(path: Path, images: int, info_size: tuple[int, int] | None = None) -> None:
    """A robot standing still (nothing to learn from); camera info of ``info_size`` (h, w)."""
    topics = small_config().topics
    h, w = info_size or (CAMERA.height, CAMERA.width)
    with BagWriter(path, topics) as bag:
        bag.write_static_transform(0.0, topics.base_frame, topics.camera_frame, T_BASE_CAM)
        for i in range(images):
            t = 0.01 + i * 0.2
            bag.write_odometry(t, pose(0.0), np.zeros(6))
            bag.write_command(t, np.zeros(6))
            bag.write_camera_info(t, CAMERA.K, h, w)
            bag.write_image(t, render(pose(0.0), seed=i)[0])


def test_progress_on_stderr_and_quiet(tmp_path: Path, cfg_path: Path, capsys) -> None:
    n_images = record(tmp_path / "walk", small_config(), distance=1.0)
    assert _run(tmp_path / "walk", tmp_path / "a", cfg_path) == 0
    captured = capsys.readouterr()
    assert "wvn run: 100%" in captured.err and "frame" in captured.err
    assert "learning steps=" in captured.err and "pixel acc vs log GT (last 10)=" in captured.err
    assert json.loads(captured.out)["skipped_images"] == {}
    # --quiet: the same run, no bar; stdout keeps the metrics
    assert _run(tmp_path / "walk", tmp_path / "b", cfg_path, "--quiet") == 0
    captured = capsys.readouterr()
    assert "wvn run" not in captured.err and "%|" not in captured.err
    assert json.loads(captured.out)["images"] == n_images


def test_skipped_images_exit_3_unless_allowed(tmp_path: Path, cfg_path: Path, capsys) -> None:
    _still(tmp_path / "log", 4, info_size=(48, 64))  # camera info does not match the images
    assert _run(tmp_path / "log", tmp_path / "o", cfg_path, "--quiet") == EXIT_EMPTY
    captured = capsys.readouterr()
    reason = [line for line in captured.err.splitlines() if line.startswith("wvn run:")]
    assert len(reason) == 1 and "skipped 4 of 4 images" in reason[0]
    assert json.loads(captured.out)["images"] == 0
    assert (tmp_path / "o" / "metrics.json").is_file()
    assert _run(tmp_path / "log", tmp_path / "o2", cfg_path, "--quiet", "--allow-empty") == 0


def test_nothing_learned_exit_3(tmp_path: Path, cfg_path: Path, capsys) -> None:
    _still(tmp_path / "log", 3)
    assert _run(tmp_path / "log", tmp_path / "o", cfg_path, "--quiet") == EXIT_EMPTY
    err = capsys.readouterr().err
    assert "no learning step in 3 images" in err and "--allow-empty" in err


def test_inputs_checked_before_the_model_loads(tmp_path: Path, capsys) -> None:
    # a model that cannot load: had it been built first, the error would name its weights
    dino = ["--set", "backbone.name=dino_vits8", "--set", f"backbone.weights={tmp_path}/no.pth"]
    assert main(["run", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), *dino]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "log" in err and "nope" in err and "does not exist" in err
    record(tmp_path / "walk", small_config(), distance=0.5)
    (tmp_path / "file").write_text("")
    assert main(["run", str(tmp_path / "walk"), "--out", str(tmp_path / "file"), *dino]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    # a topic set empty is not read (nor required); a required one that is absent is named
    assert main(["run", str(tmp_path / "walk"), "--out", str(tmp_path / "o"), *dino,
                 "--set", "topics.odometry=/elsewhere"]) == 2  # fmt: skip
    assert "/elsewhere" in capsys.readouterr().err


def test_empty_topic_is_not_read(tmp_path: Path, cfg_path: Path, capsys) -> None:
    n_images = record(tmp_path / "walk", small_config(), distance=1.0)
    empty = ["--set", "topics.ground_truth=", "--set", "topics.command="]
    assert _run(tmp_path / "walk", tmp_path / "o", cfg_path, "--quiet", *empty) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["images"] == n_images and "ground_truth_frames" not in metrics
