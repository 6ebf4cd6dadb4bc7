"""Progress through the command line: `wvn demo` (its held-out views rendered, the
demonstration, the final evaluation and the files written), `wvn bench` and `wvn run DIR` (a
folder of logs) draw their bars on stderr; `--quiet` hides them and keeps the results on stdout."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from wvn import CameraInfo
from wvn.cli import main
from wvn.config import TopicsConfig
from wvn.eval.bench import BENCH_STAGES
from wvn.io import BagWriter

TINY_DEMO = [
    *("--set", "sim.demo_duration=2.0", "--set", "sim.n_held_out=2"),
    *("--set", "sim.image_height=64", "--set", "sim.image_width=64"),
    *("--set", "sim.texture_size=128", "--set", "demo.input_size=[64, 64]"),
    *("--set", "demo.n_overlays=0", "--set", "segmentation.n_segments=30"),
]
"""A demo of 2 simulated seconds, 2 held-out views, 64x64 frames and no overlay: 4 files."""


def _bar_order(err: str, bars: list[str]) -> list[int]:
    """Where each bar first reaches 100 % in ``err`` (-1: never)."""
    return [err.find(f"{bar}: 100%") for bar in bars]


@pytest.mark.sim
def test_demo_bars_on_stderr_in_order_and_quiet_hides_them(tmp_path: Path, capsys) -> None:
    pytest.importorskip("wvn.sim")  # sets MUJOCO_GL before mujoco is imported
    args = ["demo", *TINY_DEMO, "--world", "forest", "--seed", "3"]
    loud = tmp_path / "loud"
    assert main([*args, "--out", str(loud)]) == 0
    captured = capsys.readouterr()
    err = captured.err
    bars = [
        "wvn demo: rendering 2 held-out views",
        "wvn demo forest/3",
        "wvn demo: evaluating on 2 held-out views",
        f"wvn demo: writing {loud}",
    ]
    where = _bar_order(err, bars)
    assert -1 not in where, dict(zip(bars, where, strict=True))
    assert where == sorted(where)  # rendered, demonstrated, evaluated, written: in this order
    assert "2.0/2.0 simulated s" in err and "held-out pixel acc=" in err
    assert err.count("2/2 [") >= 2 and re.search(r"view/s|s/view", err)  # both count views
    assert "4/4 [" in err and re.search(r"file/s|s/file", err)  # the files written ...
    assert "curve.json]" in err  # ... each named as it is done
    assert json.loads(captured.out)["held_out_views"] == 2
    quiet = tmp_path / "quiet"
    assert main([*args, "--out", str(quiet), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert json.loads(captured.out)["held_out_views"] == 2
    assert (quiet / "curve.json").is_file()


@pytest.mark.slow
def test_bench_bar_on_stderr(capsys) -> None:
    """A tiny `wvn bench` (two presets, five stages each, 64 x 64 input through `--set`;
    `--quiet` is tested in tests/eval/test_bench.py)."""
    tiny = [
        "--set", "backbone.input_size=[64,64]",
        "--set", "segmentation.n_segments=20",
        "--set", "learning.max_steps_per_second=50",
    ]  # fmt: skip
    assert main(["bench", "--backbone", "classical", "--frames", "10", *tiny]) == 0
    captured = capsys.readouterr()
    n = 2 * len(BENCH_STAGES)
    assert "wvn bench: 100%" in captured.err and f"{n}/{n} [" in captured.err
    assert "stage" in captured.err
    assert all(f"default: {stage}" in captured.err for stage in BENCH_STAGES)
    assert captured.out.startswith("| stage")  # the table stays on stdout
    assert "default 64x64" in captured.out  # the overrides reached the presets


def test_bench_set_names_a_bad_key_before_timing(capsys) -> None:
    assert main(["bench", "--set", "backbone.nope=1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err


H, W = 48, 64
T_BASE_CAM = np.array(
    [[0.0, 0.0, 1.0, 0.3], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
)
"""A forward camera 0.6 m up (x forward, y left, z up in the base frame)."""


def _walk(path: Path, seed: int, images: int = 20) -> None:
    """A log: the robot drives 0.5 m/s straight ahead, odometry and commands at 20 Hz, a
    camera frame of seeded noise (with its camera info) every fourth message."""
    topics = TopicsConfig()
    camera = CameraInfo.from_fov(H, W, 90.0, T_BASE_CAM)
    rng = np.random.default_rng(seed)
    twist = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    with BagWriter(path, topics) as bag:
        bag.write_static_transform(0.0, topics.base_frame, topics.camera_frame, T_BASE_CAM)
        for i in range(4 * images):
            t = 0.01 + i / 20.0
            T = np.eye(4)
            T[0, 3] = 0.5 * t
            bag.write_command(t, twist)
            bag.write_odometry(t, T, twist)
            if i % 4 == 0:
                bag.write_camera_info(t, camera.K, H, W)
                bag.write_image(t, rng.integers(0, 256, (H, W, 3), dtype=np.uint8))


def test_run_folder_bar_on_stderr_and_quiet_hides_it(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "logs"
    folder.mkdir()
    for seed, name in enumerate(("a", "b")):
        _walk(folder / name, seed)
    small = ["--set", "backbone.name=classical", "--set", f"backbone.input_size=[{H}, {W}]"]
    small += ["--set", "segmentation.n_segments=30", "--set", "replay.overlay_every=0"]
    small += ["--set", "replay.steps_per_image=2"]
    args = ["run", str(folder), *small, "--jobs", "1"]
    assert main([*args, "--out", str(tmp_path / "loud")]) == 0
    captured = capsys.readouterr()
    assert "wvn run: 100%" in captured.err and "2/2 [" in captured.err and "log" in captured.err
    assert "b: ok" in captured.err  # the last log done, with its status
    assert "| a |" in captured.out and "| b |" in captured.out  # the summary table on stdout
    assert main([*args, "--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "wvn run" not in captured.err and "%|" not in captured.err
    assert captured.out == (tmp_path / "quiet" / "summary.md").read_text()
