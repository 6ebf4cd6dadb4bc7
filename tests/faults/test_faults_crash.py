"""A mission that survives ``kill -9``: ``wvn run`` is killed with SIGKILL at random moments,
three times, and ``wvn run --resume`` continues it each time.

The log is a real MCAP bag written by the test with :class:`wvn.io.BagWriter` (the walk of
``fault_world``). After each kill the store must be intact (SQLite's integrity check, a
snapshot that loads) and hold exactly the uninterrupted run's mission nodes up to its snapshot,
among them every node older than 1 s of log time before the kill; the resumed model must
predict exactly as the uninterrupted run's model did at the same snapshot. After the last
resume the mission must end exactly as the uninterrupted run did: the same model, threshold,
loss history, mission graph and counters (nothing learned lost, nothing counted twice).

The kill's log time is bounded from what the killed process wrote: its progress bar, redrawn at
every image (``TQDM_MININTERVAL=0``, ``TQDM_MINITERS=1`` in its environment), counts the images
it has begun; a run that counted ``n`` had not begun image ``n + 1`` (the snapshot taken before
that image aside), so the log time it had reached was at most that image's stamp.
"""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from fault_world import CAMERA, PROBE, SPEED, H, W, config, pose, render

import wvn
from wvn import WVNPipeline
from wvn.cli import main
from wvn.config import WVNConfig, config_to_dict
from wvn.io import BagWriter
from wvn.mission_store import STORE_NAME, MissionStore

pytestmark = [pytest.mark.faults, pytest.mark.slow]

RATE = 20.0
SAMPLES = 360
"""18 s of walk: 90 images (every 4th sample, 0.2 s apart), 30 snapshots (0.6 s apart)."""
IMAGE_T = [0.01 + i / RATE for i in range(0, SAMPLES, 4)]
"""The images' log times."""
CFG = config(persistence={"snapshot_every": 0.5})
"""Snapshots every 0.5 s of log time: taken at the first image that far past the previous one,
so 0.6 s apart, and a kill loses at most 0.6 s of log. (With ``snapshot_every`` 1 s a gap can
reach 1.2 s, ``snapshot_every`` plus an image period: ``t - last >= 1.0`` fails by float
rounding for the stamps 2.01 and 1.01 s; that would break the 1 s promise checked here.)"""


def record(path: Path, cfg: WVNConfig) -> Path:
    """The walk as a ROS 2 bag: static camera transform, command, odometry, camera info and a
    raw image every 4th sample (at ``IMAGE_T``)."""
    topics = cfg.topics
    twist = [SPEED, 0, 0, 0, 0, 0]
    with BagWriter(path, topics) as bag:
        bag.write_static_transform(0.0, topics.base_frame, topics.camera_frame, CAMERA.T_base_cam)
        for i in range(SAMPLES):
            t = 0.01 + i / RATE
            T = pose(SPEED * t)
            bag.write_command(t, twist)
            bag.write_odometry(t, T, twist)
            if i % 4 == 0:
                bag.write_camera_info(t, CAMERA.K, H, W)
                bag.write_image(t, render(T, seed=i))
    return path


def snapshots(out: Path) -> int:
    """Snapshots committed to the store in ``out`` so far (0 before it exists)."""
    db = out / STORE_NAME
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0) as conn:
            row = conn.execute("SELECT MAX(seq) FROM snapshots").fetchone()
    except sqlite3.OperationalError:  # the schema is not committed yet
        return 0
    return int(row[0] or 0)


def start(args: list[str], stderr: Path) -> subprocess.Popen[bytes]:
    """``wvn run ARGS`` as a child process, its progress bar (stderr) redrawn at every image."""
    src = str(Path(wvn.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]),
           "TQDM_MININTERVAL": "0", "TQDM_MINITERS": "1"}  # fmt: skip
    with stderr.open("wb") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "wvn.cli", "run", *args], stdout=subprocess.DEVNULL,
            stderr=err, env=env,
        )  # fmt: skip


def kill_after(proc: subprocess.Popen[bytes], out: Path, target: int, fraction: float) -> None:
    """SIGKILL ``proc`` once the store in ``out`` holds ``target`` snapshots, ``fraction`` of
    the wall time between its last two snapshots later: a random moment between snapshots on a
    machine of any speed."""
    deadline = time.monotonic() + 240.0
    reached = {}  # snapshot count -> when it was first seen
    while (n := snapshots(out)) < target:
        reached.setdefault(n, time.monotonic())
        assert proc.poll() is None, f"wvn run ended (rc {proc.returncode}) before the kill"
        assert time.monotonic() < deadline, "no snapshot progress within 240 s"
        time.sleep(0.002)
    now = time.monotonic()
    interval = now - reached.get(target - 1, now)
    time.sleep(fraction * interval)
    assert proc.poll() is None, "wvn run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(30) == -signal.SIGKILL


def reached_at_most(stderr: Path) -> float:
    """The latest log time the killed run can have reached: the stamp of the image after the
    last one its progress bar counted (module docstring)."""
    counts = re.findall(rf"(\d+)/{len(IMAGE_T)} \[", stderr.read_text(errors="replace"))
    assert counts, "the killed run wrote no progress"
    n = int(counts[-1])
    assert n < len(IMAGE_T), "the killed run had begun its last image"
    return IMAGE_T[n]


def check_intact(
    out: Path, reference: WVNPipeline, steps: dict[float, Path], reached: float
) -> None:
    """The store after a kill: SQLite-intact, its snapshot loads, it holds exactly the
    uninterrupted run's mission nodes up to the snapshot's time, among them every node older
    than 1 s before ``reached`` (the kill's log time at most), and the resumed model predicts as
    the uninterrupted run's did at that snapshot (``steps``: its checkpoints by snapshot time)."""
    with sqlite3.connect(out / STORE_NAME) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    store = MissionStore.open(out)
    last = store.last_snapshot()
    store.close()
    assert last is not None
    t_snap = float(last["mission_t"])
    pipe = WVNPipeline.resume(out, auto=False)
    try:
        # a snapshot is taken before the image at its time is handled
        ref_nodes = [n for n in reference.mission_graph.nodes() if n.t < t_snap]
        got = pipe.mission_graph.nodes()
        assert [n.id for n in got] == [n.id for n in ref_nodes]
        for a, b in zip(got, ref_nodes, strict=True):
            np.testing.assert_array_equal(a.features.numpy(), b.features.numpy())
            np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam)
        older = [n.id for n in reference.mission_graph.nodes() if n.t < reached - 1.0]
        assert older, "the kill came too early to check anything"
        missing = sorted(set(older) - {n.id for n in got})
        assert not missing, f"killed at log t <= {reached:.2f} s, resumed from {t_snap:.2f} s"
        # the model as persisted: it predicts as the uninterrupted run's did at that snapshot
        assert t_snap in steps, f"the uninterrupted run took no snapshot at {t_snap} s"
        want = WVNPipeline.from_checkpoint(steps[t_snap])
        p, q = pipe.predict(PROBE), want.predict(PROBE)
        np.testing.assert_array_equal(p.traversability, q.traversability)
        np.testing.assert_array_equal(p.confidence, q.confidence)
        assert p.threshold == q.threshold
        assert pipe.learner.steps == want.learner.steps > 0
        assert pipe.learner.history == want.learner.history
    finally:
        pipe.close()
        assert pipe.store is not None
        pipe.store.close()


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The bag, its configuration file, and the uninterrupted run's results: its folder, and a
    checkpoint of its pipeline at each snapshot (by the snapshot's log time)."""
    tmp = tmp_path_factory.mktemp("crash")
    bag = record(tmp / "bag", CFG)
    cfg_path = tmp / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(config_to_dict(CFG)))
    ref = tmp / "reference"
    steps: dict[float, Path] = {}
    snapshot = WVNPipeline.snapshot

    def snapshot_and_save(pipe: WVNPipeline, *args: Any, **kwargs: Any) -> Any:
        info = snapshot(pipe, *args, **kwargs)
        steps[kwargs["mission_t"]] = tmp / "reference_steps" / f"{len(steps):03d}.pt"
        pipe.save(steps[kwargs["mission_t"]])
        return info

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(WVNPipeline, "snapshot", snapshot_and_save)
        args = ["run", str(bag), "--out", str(ref), "--config", str(cfg_path), "--quiet"]
        assert main(args) == 0
    return {"tmp": tmp, "bag": bag, "cfg": cfg_path, "ref": ref, "steps": steps}


def test_sigkill_three_times_then_resume_ends_as_the_uninterrupted_run(
    walk: dict[str, Any],
) -> None:
    rng = np.random.default_rng(11)
    tmp, ref = walk["tmp"], walk["ref"]
    reference = WVNPipeline.resume(ref, auto=False)
    out = tmp / "killed"
    args = [str(walk["bag"]), "--out", str(out), "--config", str(walk["cfg"])]
    for kill in range(3):
        # a few snapshots past those the store holds already (a fast machine writes many
        # between a kill's target and the kill)
        target = snapshots(out) + int(rng.integers(7, 11) if kill == 0 else rng.integers(4, 7))
        err = tmp / f"stderr_{kill}.txt"
        proc = start([*args, "--resume"] if kill else args, err)
        kill_after(proc, out, target, float(rng.uniform(0.0, 1.0)))
        check_intact(out, reference, walk["steps"], reached_at_most(err))
    proc = start([*args, "--resume"], tmp / "stderr_final.txt")
    assert proc.wait(240) == 0, (tmp / "stderr_final.txt").read_text()[-2000:]

    got, want = (json.loads((d / "metrics.json").read_text()) for d in (out, ref))
    for key in ("images", "odometry_samples", "mission_nodes", "supervised_mission_nodes",
                "learning_steps", "threshold", "skipped_images", "rejected_inputs",
                "pixel_accuracy"):  # fmt: skip
        assert got.get(key) == want.get(key), key
    a = WVNPipeline.from_checkpoint(out / "checkpoint.pt")
    b = WVNPipeline.from_checkpoint(ref / "checkpoint.pt")
    np.testing.assert_array_equal(a.predict(PROBE).traversability, b.predict(PROBE).traversability)
    assert a.learner.history == b.learner.history and a.learner.threshold == b.learner.threshold
    resumed = WVNPipeline.resume(out, auto=False)
    for x, y in zip(resumed.mission_graph.nodes(), reference.mission_graph.nodes(), strict=True):
        assert x.id == y.id
        np.testing.assert_array_equal(x.labels, y.labels)
        np.testing.assert_array_equal(x.features.numpy(), y.features.numpy())
    assert resumed.supervision_graph.track()[1].tolist() == (
        reference.supervision_graph.track()[1].tolist()
    )


def test_resume_refuses_another_log_and_another_configuration(walk: dict[str, Any]) -> None:
    tmp, ref = walk["tmp"], walk["ref"]
    short = tmp / "short_bag"
    with BagWriter(short, CFG.topics) as bag:
        bag.write_odometry(0.1, pose(0.0), np.zeros(6))
        bag.write_command(0.1, np.zeros(6))
        bag.write_camera_info(0.1, CAMERA.K, H, W)
        bag.write_image(0.1, render(pose(0.0)))
    assert main(["run", str(short), "--out", str(ref), "--resume", "--quiet"]) == 2
    other = tmp / "other.yaml"
    other.write_text(yaml.safe_dump(config_to_dict(config(learning={"lr": 0.5}))))
    bag = str(walk["bag"])
    assert main(["run", bag, "--out", str(ref), "--resume", "--config", str(other)]) == 2
    # without --resume a folder that holds a mission is not overwritten
    assert main(["run", bag, "--out", str(ref), "--config", str(walk["cfg"])]) == 2
    assert main(["run", bag, "--out", str(tmp / "nothing"), "--resume"]) == 2
