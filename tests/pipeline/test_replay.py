"""`wvn run LOG --out DIR` on a real MCAP bag written in the test (the analytic world of
test_pipeline), through the CLI entry point."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml
from test_pipeline import CAMERA, T_BASE_CAM, pose, render, small_config

from wvn.cli import main
from wvn.config import config_to_dict
from wvn.io import BagWriter


def record(path: Path, cfg, distance: float = 5.0, speed: float = 0.5, rate: float = 20.0) -> int:
    """Write a walk along the path; returns the number of images."""
    topics = cfg.topics
    images = 0
    with BagWriter(path, topics) as bag:
        bag.write_static_transform(0.0, topics.base_frame, topics.camera_frame, T_BASE_CAM)
        for i in range(int(distance / speed * rate)):
            t = 0.01 + i / rate
            T = pose(speed * t)
            bag.write_command(t, [speed, 0, 0, 0, 0, 0])
            bag.write_odometry(t, T, [speed, 0, 0, 0, 0, 0])
            if i % 4 == 0:
                img, gt = render(T, seed=i)
                bag.write_camera_info(t, CAMERA.K, CAMERA.height, CAMERA.width)
                bag.write_image(t, img, compressed=True)
                bag.write_ground_truth(t, np.where(gt == 1, 255, 0).astype(np.uint8))
                images += 1
    return images


def test_wvn_run_replays_a_bag(tmp_path: Path, capsys) -> None:
    cfg = small_config(replay={"overlay_every": 5, "steps_per_image": 10})
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    n_images = record(tmp_path / "walk", cfg)
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "walk"), "--out", str(out), "--config", str(cfg_path)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["images"] == n_images
    assert metrics["mission_nodes"] >= 10
    assert metrics["supervised_mission_nodes"] >= 5
    assert metrics["learning_steps"] > 100
    assert metrics["ground_truth_frames"] == n_images
    # the late frames were predicted by a model that learned the path
    assert metrics["pixel_accuracy"] > 0.6
    assert len(list(out.glob("overlay_*.png"))) == n_images // 5
    assert (out / "checkpoint.pt").is_file()
    assert '"images"' in capsys.readouterr().out


def test_wvn_run_reports_a_missing_log(tmp_path: Path, capsys) -> None:
    assert main(["run", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "nope" in capsys.readouterr().err


def test_run_overlay_gets_the_ground_truth_that_follows_its_image(tmp_path: Path) -> None:
    import cv2

    from wvn.replay import _PendingOverlay

    class Pred:
        traversability = np.linspace(0, 1, 48 * 64, dtype=np.float32).reshape(48, 64)
        confidence = np.full((48, 64), 0.5, np.float32)
        threshold = 0.0017

    image = np.full((48, 64, 3), 100, np.uint8)
    overlay = _PendingOverlay(tmp_path)
    overlay.hold(1.0, "with_gt.png", image, Pred(), None)
    overlay.add_ground_truth(2.0, np.zeros((48, 64), np.uint8))  # another image's: kept waiting
    assert not (tmp_path / "with_gt.png").exists()
    overlay.add_ground_truth(1.0, np.full((48, 64), 255, np.uint8))  # written on its arrival
    overlay.hold(3.0, "without.png", image, Pred(), None)
    overlay.flush()
    with_gt, without = (cv2.imread(str(tmp_path / n)) for n in ("with_gt.png", "without.png"))
    assert with_gt is not None and without is not None
    assert with_gt.shape[0] == without.shape[0]
    assert with_gt.shape[1] == round(without.shape[1] * 4 / 3)  # the ground-truth column
