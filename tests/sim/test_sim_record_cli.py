"""`wvn record` then `wvn run`: the recorded bag replays with no frame skipped (camera info comes
before the first image), progress on stderr for both (none with --quiet), errors before any work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported; skips without mujoco

from wvn.cli import EXIT_ERROR, main
from wvn.config import TopicsConfig
from wvn.io.bag import read_log
from wvn.io.messages import CameraInfoEvent, ImageEvent

pytestmark = pytest.mark.sim

SMALL = {
    "sim": {"texture_size": 128, "image_height": 64, "image_width": 64, "camera_rate": 5.0},
    "backbone": {"name": "classical", "input_size": [64, 64]},
    "segmentation": {"n_segments": 30},
    "learning": {"hidden": [64, 16], "dropout": 0.0},
    "replay": {"steps_per_image": 5, "overlay_every": 0},
}
"""A fast configuration: 64x64 frames at 5 Hz, classical features, 30 segments."""


@pytest.fixture
def cfg_path(tmp_path: Path) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL))
    return path


def _record(bag: Path, cfg_path: Path, *extra: str) -> int:
    args = ["record", "--world", "flat", "--seed", "1", "--duration", "3", "--out", str(bag)]
    return main([*args, "--config", str(cfg_path), *extra])


def test_record_then_run_round_trips(tmp_path: Path, cfg_path: Path, capsys) -> None:
    assert _record(tmp_path / "bag", cfg_path) == 0
    captured = capsys.readouterr()
    assert "wvn record: 100%" in captured.err and "3.0/3.0 simulated s" in captured.err
    counts = json.loads(captured.out)["messages"]
    assert counts["/wvn/camera/image"] == counts["/wvn/camera/camera_info"] == 15
    events = list(read_log(tmp_path / "bag", TopicsConfig()))
    first_image = next(i for i, e in enumerate(events) if isinstance(e, ImageEvent))
    assert any(isinstance(e, CameraInfoEvent) for e in events[:first_image])

    assert main(["run", str(tmp_path / "bag"), "--out", str(tmp_path / "out"),
                 "--config", str(cfg_path)]) == 0  # fmt: skip
    captured = capsys.readouterr()
    metrics = json.loads(captured.out)
    assert metrics["images"] == 15 and metrics["skipped_images"] == {}
    assert metrics["ground_truth_frames"] == 15 and metrics["learning_steps"] > 0
    assert "wvn run: 100%" in captured.err and "15/15" in captured.err


def test_record_quiet_and_errors(tmp_path: Path, cfg_path: Path, capsys) -> None:
    assert _record(tmp_path / "bag", cfg_path, "--quiet", "--compressed") == 0
    captured = capsys.readouterr()
    assert "wvn record" not in captured.err and "%|" not in captured.err
    assert json.loads(captured.out)["bag"] == str(tmp_path / "bag")
    assert _record(tmp_path / "bag", cfg_path) == EXIT_ERROR
    assert "exists already" in capsys.readouterr().err
    assert _record(tmp_path / "b2", cfg_path, "--world", "moon") == EXIT_ERROR
    assert "sim.world" in capsys.readouterr().err
    assert _record(tmp_path / "b3", cfg_path, "--duration", "0") == EXIT_ERROR
    assert "--duration" in capsys.readouterr().err
    assert not (tmp_path / "b2").exists() and not (tmp_path / "b3").exists()
    (tmp_path / "file").write_text("")
    assert _record(tmp_path / "file" / "bag", cfg_path) == EXIT_ERROR
    assert "cannot create --out" in capsys.readouterr().err


def test_own_flags_win_over_set(tmp_path: Path, cfg_path: Path, capsys) -> None:
    # --set names a world that does not exist and 99 s: --world and --duration override both
    sets = ["--set", "sim.world=moon", "--set", "sim.demo_duration=99", "--quiet"]
    assert _record(tmp_path / "bag", cfg_path, *sets) == 0  # --world flat --duration 3
    assert json.loads(capsys.readouterr().out)["messages"]["/wvn/camera/image"] == 15
    # and --set wins over --config: the file's 5 Hz camera becomes 2 Hz
    assert _record(tmp_path / "b2", cfg_path, "--set", "sim.camera_rate=2.0", "--quiet") == 0
    assert json.loads(capsys.readouterr().out)["messages"]["/wvn/camera/image"] == 6
