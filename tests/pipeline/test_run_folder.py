"""`wvn run DIR` over a folder of logs: each log replayed into OUT/NAME with the results of
running it alone (in this process, over 2 processes, on a local Ray), one summary, a bad log
reported without stopping the others (exit 4), empty ones exit 3; and the job runners."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from test_pipeline import small_config
from test_replay import record
from test_run_cli import _still

from wvn.cli import EXIT_EMPTY, EXIT_ERROR, EXIT_FAILED, main
from wvn.config import config_to_dict
from wvn.jobs import ProcessRunner, RayRunner, SerialRunner, error_text, make_runner
from wvn.learning.checkpoint import load_checkpoint
from wvn.replay_folder import find_logs, is_log_folder

WALKS = {"a": {"distance": 2.0}, "b": {"distance": 2.0, "speed": 0.4}}
"""Two small logs that differ (their learned models do too)."""


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A folder of two good logs and one that is not a bag, the configuration, and each good
    log's outputs when it is run alone (``wvn run LOG``)."""
    root = tmp_path_factory.mktemp("fleet")
    cfg = small_config(replay={"overlay_every": 0, "steps_per_image": 5})
    cfg_path = root / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(cfg)))
    folder = root / "logs"
    folder.mkdir()
    for name, walk in WALKS.items():
        record(folder / name, cfg, **walk)
    (folder / "broken.mcap").write_bytes(b"not a bag")
    (folder / "notes.txt").write_text("not a log: left out")
    for name in WALKS:
        args = ["run", str(folder / name), "--out", str(root / "alone" / name)]
        assert main([*args, "--config", str(cfg_path), "--quiet"]) == 0
    return {"root": root, "folder": folder, "cfg": cfg_path}


def _metrics(out: Path) -> dict[str, Any]:
    m = json.loads((out / "metrics.json").read_text())
    return {k: v for k, v in m.items() if k != "wall_seconds"}


def _assert_same_as_alone(logs: dict[str, Path], out: Path) -> None:
    """Every good log's metrics and learned weights equal those of its run alone."""
    for name in WALKS:
        alone = logs["root"] / "alone" / name
        assert _metrics(out / name) == _metrics(alone), name
        assert _metrics(out / name)["learning_steps"] > 0
        got = load_checkpoint(out / name / "checkpoint.pt")["learner"]["model"]
        want = load_checkpoint(alone / "checkpoint.pt")["learner"]["model"]
        assert got.keys() == want.keys()
        assert all(torch.equal(got[k], want[k]) for k in want), name
    a, b = (load_checkpoint(out / n / "checkpoint.pt")["learner"]["model"] for n in WALKS)
    assert any(not torch.equal(a[k], b[k]) for k in a)  # the two logs learned different models


def _run_folder(logs: dict[str, Path], out: Path, *extra: str) -> int:
    args = ["run", str(logs["folder"]), "--out", str(out), "--config", str(logs["cfg"])]
    return main([*args, "--quiet", *extra])


@pytest.mark.parametrize(
    ("jobs", "backend"), [("1", "serial"), pytest.param("2", "processes", marks=pytest.mark.slow)]
)
def test_a_folder_of_logs_equals_each_log_alone(
    logs: dict[str, Path], jobs: str, backend: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = logs["root"] / f"jobs{jobs}"
    assert _run_folder(logs, out, "--jobs", jobs) == EXIT_FAILED  # broken.mcap failed
    captured = capsys.readouterr()
    _assert_same_as_alone(logs, out)
    summary = json.loads((out / "summary.json").read_text())
    assert [r["name"] for r in summary["rows"]] == ["a", "b", "broken.mcap"]
    assert [r["status"] for r in summary["rows"]] == ["ok", "ok", "error"]
    assert (summary["ok"], summary["empty"], summary["error"]) == (2, 0, 1)
    assert (summary["backend"], summary["workers"]) == (backend, int(jobs))
    bad = summary["rows"][2]
    assert bad["error"].startswith("LogError: cannot read log") and "broken.mcap" in bad["error"]
    written = json.loads((out / "a" / "metrics.json").read_text())
    assert summary["rows"][0]["metrics"] == {k: v for k, v in written.items() if k != "overlays"}
    assert not (out / "broken.mcap" / "metrics.json").exists()
    # the table on stdout (and in summary.md), the failed log and the count on stderr
    assert captured.out == (out / "summary.md").read_text()
    assert "| a | ok | 20 |" in captured.out and "| broken.mcap | error |" in captured.out
    assert "wvn run: broken.mcap: error: LogError" in captured.err
    assert "wvn run: 1 of 3 logs failed" in captured.err


@pytest.mark.slow
def test_a_folder_on_a_local_ray_equals_each_log_alone(logs: dict[str, Path]) -> None:
    pytest.importorskip("ray")
    out = logs["root"] / "ray"
    assert _run_folder(logs, out, "--ray", "local", "--jobs", "2") == EXIT_FAILED
    _assert_same_as_alone(logs, out)
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["backend"], summary["workers"]) == ("ray", 2)
    assert [r["status"] for r in summary["rows"]] == ["ok", "ok", "error"]
    assert summary["rows"][2]["error"].startswith("LogError: cannot read log")


def test_empty_logs_exit_3_unless_allowed(tmp_path: Path, capsys) -> None:
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(small_config(replay={"overlay_every": 0}))))
    folder = tmp_path / "logs"
    folder.mkdir()
    _still(folder / "parked", 3)  # standing still: nothing learned
    args = ["run", str(folder), "--config", str(cfg_path), "--quiet", "--jobs", "1"]
    assert main([*args, "--out", str(tmp_path / "o")]) == EXIT_EMPTY
    err = capsys.readouterr().err
    assert "wvn run: parked: empty: no learning step in 3 images" in err
    assert "1 of 1 logs learned nothing" in err and "--allow-empty" in err
    row = json.loads((tmp_path / "o" / "summary.json").read_text())["rows"][0]
    assert (row["status"], row["metrics"]["images"]) == ("empty", 3)
    assert main([*args, "--out", str(tmp_path / "o2"), "--allow-empty"]) == 0
    # the folder's outputs hold missions now: refused before any log is replayed
    assert main([*args, "--out", str(tmp_path / "o2")]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "1 output folder(s) hold a mission" in err and str(tmp_path / "o2" / "parked") in err


def test_folder_options_are_checked(tmp_path: Path, capsys) -> None:
    record(tmp_path / "one", small_config(), distance=0.5)
    out = ["--out", str(tmp_path / "o"), "--quiet"]
    assert main(["run", str(tmp_path / "one"), *out, "--jobs", "2"]) == EXIT_ERROR
    assert "--jobs and --ray spread a folder of logs" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["run", str(tmp_path / "empty"), *out]) == EXIT_ERROR
    assert "is a folder with no log" in capsys.readouterr().err
    assert main(["run", str(tmp_path), *out, "--resume"]) == EXIT_ERROR
    assert "--resume continues one log's mission" in capsys.readouterr().err
    assert main(["run", str(tmp_path), *out, "--view-rrd", str(tmp_path / "v.rrd")]) == 2
    assert "the live view" in capsys.readouterr().err
    assert main(["run", str(tmp_path), *out, "--jobs", "0"]) == EXIT_ERROR
    assert "--jobs must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o" / "one").exists()  # nothing replayed


def test_which_folders_are_folders_of_logs(tmp_path: Path) -> None:
    record(tmp_path / "bag", small_config(), distance=0.5)  # a ROS 2 bag folder: one log
    assert not is_log_folder(tmp_path / "bag")
    assert is_log_folder(tmp_path)
    lost = tmp_path / "lost"  # a bag whose metadata.yaml was lost: one log still
    lost.mkdir()
    next((tmp_path / "bag").glob("*.mcap")).rename(lost / "x.mcap")
    assert not is_log_folder(lost)
    (tmp_path / "r1.bag").write_bytes(b"")
    (tmp_path / ".hidden").mkdir()
    assert [p.name for p in find_logs(tmp_path)] == ["bag", "lost", "r1.bag"]


# --- the job runners ----------------------------------------------------------------------------


def _outcomes(runner: Any) -> list[Any]:
    with runner:
        done = sorted(runner.imap(math.sqrt, [4.0, -1.0, 9.0]), key=lambda o: o.index)
    return [o.value if o.ok else error_text(o.error) for o in done]


WANT = [2.0, "ValueError: math domain error", 3.0]
"""A failing job is its outcome; the others still give theirs."""


def test_serial_and_process_runners_keep_going_past_a_failed_job() -> None:
    assert _outcomes(SerialRunner()) == WANT
    assert _outcomes(ProcessRunner(2)) == WANT
    assert isinstance(make_runner(1), SerialRunner) and make_runner(3).workers == 3


@pytest.mark.slow
def test_ray_runner_keeps_going_past_a_failed_job() -> None:
    pytest.importorskip("ray")
    assert _outcomes(RayRunner("local", num_cpus=1)) == WANT
