"""Crash and resume: ``wvn run`` killed with SIGKILL at random moments, then ``--resume``.

Writes a bag of the soak world (``soak.py``: the circle route, 20 Hz odometry, 5 Hz images) with
:class:`wvn.io.BagWriter`, replays it once uninterrupted, then replays it again killing the
process with SIGKILL ``--kills`` times (each a random delay after a random number of snapshots)
and resuming it after each kill. For every kill it reports how much mission was lost: the log
time the run had reached minus the time of the snapshot it resumed from, and
the mission nodes of the uninterrupted run in that gap. The log time reached at the kill is
estimated from the wall time since the last snapshot and the replay rate over the last five
snapshots (the store records both); the progress bar's last value is printed too but lags. At
the end it checks that the resumed run's model and counters equal the uninterrupted run's.

Usage:
    python benchmarks/crash.py [--seconds 40] [--kills 3] [--snapshot-every 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from soak import CAMERA, IMAGE_EVERY, RATE, H, W, World, soak_config

import wvn
from wvn import WVNPipeline
from wvn.config import WVNConfig, config_to_dict
from wvn.io import BagWriter
from wvn.mission_store import STORE_NAME, MissionStore


def record(path: Path, cfg: WVNConfig, seconds: float, seed: int) -> None:
    world = World(60.0, seed)
    topics = cfg.topics
    twist = world.twist()
    with BagWriter(path, topics) as bag:
        bag.write_static_transform(0.0, topics.base_frame, topics.camera_frame, CAMERA.T_base_cam)
        for i in range(int(seconds * RATE)):
            t = 0.01 + i / RATE
            T = world.pose(t)
            bag.write_command(t, twist)
            bag.write_odometry(t, T, twist)
            if i % IMAGE_EVERY == 0:
                bag.write_camera_info(t, CAMERA.K, H, W)
                bag.write_image(t, world.render(T))


def start(args: list[str], stderr: Path) -> subprocess.Popen[bytes]:
    src = str(Path(wvn.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    with stderr.open("wb") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "wvn.cli", "run", *args],
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=env,
        )


def snapshots(out: Path) -> int:
    db = out / STORE_NAME
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0) as conn:
            row = conn.execute("SELECT MAX(seq) FROM snapshots").fetchone()
    except sqlite3.OperationalError:
        return 0
    return int(row[0] or 0)


def last_snapshot_time(out: Path) -> float:
    store = MissionStore.open(out)
    try:
        last = store.last_snapshot()
    finally:
        store.close()
    assert last is not None
    return float(last["mission_t"])


def log_rate(out: Path) -> tuple[float, float]:
    """Wall time of the last snapshot, and log seconds replayed per wall second over the last
    five snapshots (from the store's ``snapshots`` table)."""
    with sqlite3.connect(out / STORE_NAME) as conn:
        rows = conn.execute(
            "SELECT mission_t, wall FROM snapshots ORDER BY seq DESC LIMIT 5"
        ).fetchall()
    (t1, w1), (t0, w0) = rows[0], rows[-1]
    return w1, (t1 - t0) / (w1 - w0) if w1 > w0 else float("nan")


def reached(stderr: Path) -> float | None:
    """The last log time the progress bar showed (it lags: a lower bound)."""
    found = re.findall(r"log t=([0-9.]+) s", stderr.read_text(errors="replace"))
    return float(found[-1]) if found else None


def kill_once(args: list[str], out: Path, target: int, delay: float, err: Path) -> dict[str, Any]:
    """Start (or resume) the run, SIGKILL it ``delay`` s after snapshot ``target``."""
    t0 = time.perf_counter()
    proc = start(args, err)
    while snapshots(out) < target:
        if proc.poll() is not None:
            raise SystemExit(f"wvn run ended (rc {proc.returncode}) before snapshot {target}")
        time.sleep(0.02)
    time.sleep(delay)
    if proc.poll() is not None:
        raise SystemExit("wvn run finished before the kill; use a longer --seconds")
    killed_at = time.time()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(out / STORE_NAME) as conn:
        intact = conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    t_snap = last_snapshot_time(out)
    t_reached = reached(err)
    wall_last, rate = log_rate(out)
    return {
        "wall_s_alive": time.perf_counter() - t0,
        "killed_after_snapshot": target,
        "resumes_from_log_t": t_snap,
        "reached_log_t": t_reached,
        "lost_log_s": (killed_at - wall_last) * rate,
        "lost_log_s_progress_bar": None if t_reached is None else max(0.0, t_reached - t_snap),
        "sqlite_integrity_ok": intact,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=40.0, help="simulated seconds of the bag")
    p.add_argument("--kills", type=int, default=3)
    p.add_argument("--snapshot-every", type=float, default=1.0, help="s of log time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    cfg = soak_config(100000, a.snapshot_every)
    with tempfile.TemporaryDirectory(prefix="wvn-crash-") as tmp_dir:
        tmp = Path(tmp_dir)
        record(tmp / "bag", cfg, a.seconds, a.seed)
        (tmp / "cfg.yaml").write_text(yaml.safe_dump(config_to_dict(cfg)))
        base = [str(tmp / "bag"), "--config", str(tmp / "cfg.yaml")]
        t0 = time.perf_counter()
        ref = start([*base, "--out", str(tmp / "ref"), "--quiet"], tmp / "ref.txt")
        assert ref.wait() == 0, (tmp / "ref.txt").read_text()[-2000:]
        ref_wall = time.perf_counter() - t0
        reference = WVNPipeline.resume(tmp / "ref", auto=False)
        node_t = np.array([n.t for n in reference.mission_graph.nodes()])
        args, target, kills = [*base, "--out", str(tmp / "run")], 0, []
        per_kill = int(a.seconds / a.snapshot_every / (a.kills + 2))
        for k in range(a.kills):
            target += int(rng.integers(max(1, per_kill // 2), per_kill + 1))
            run_args = [*args, "--resume"] if k else args
            kill = kill_once(run_args, tmp / "run", target, float(rng.uniform(0, 1)),
                             tmp / f"err{k}.txt")  # fmt: skip
            lost_until = kill["resumes_from_log_t"] + kill["lost_log_s"]
            gap = (node_t >= kill["resumes_from_log_t"]) & (node_t < lost_until)
            kill["mission_nodes_lost"] = int(gap.sum())
            kills.append(kill)
            print(json.dumps(kill), flush=True)
        t0 = time.perf_counter()
        final = start([*args, "--resume", "--quiet"], tmp / "final.txt")
        assert final.wait() == 0, (tmp / "final.txt").read_text()[-2000:]
        final_wall = time.perf_counter() - t0
        want = json.loads((tmp / "ref" / "metrics.json").read_text())
        got = json.loads((tmp / "run" / "metrics.json").read_text())
        keys = ("images", "mission_nodes", "supervised_mission_nodes", "learning_steps",
                "threshold")  # fmt: skip
        x = WVNPipeline.from_checkpoint(tmp / "run" / "checkpoint.pt")
        y = WVNPipeline.from_checkpoint(tmp / "ref" / "checkpoint.pt")
        probe = World(60.0, 99).render(World(60.0, 99).pose(3.0))
        same_model = bool(
            np.array_equal(x.predict(probe).traversability, y.predict(probe).traversability)
            and x.learner.history == y.learner.history
        )
    lost = [k["lost_log_s"] for k in kills]
    summary = {
        "bag_seconds": a.seconds,
        "snapshot_every_s": a.snapshot_every,
        "uninterrupted_wall_s": ref_wall,
        "final_resume_wall_s": final_wall,
        "kills": kills,
        "lost_log_s_mean": float(np.mean(lost)) if lost else None,
        "lost_log_s_max": float(np.max(lost)) if lost else None,
        "same_counters": {k: got[k] == want[k] for k in keys},
        "same_model_and_history": same_model,
    }
    print(json.dumps(summary, indent=2))
    if a.json is not None:
        a.json.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
