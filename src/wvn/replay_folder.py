"""``wvn run DIR --out OUT`` for a folder of logs: each log an independent replay.

Every log of ``DIR`` (:func:`find_logs`) is replayed by :func:`wvn.replay.replay` through its
own fresh pipeline into ``OUT/NAME`` (``NAME``: the log's name in ``DIR``), as
``wvn run DIR/NAME --out OUT/NAME`` would, so its results are those of running it alone. The
replays are the independent jobs of a :class:`~wvn.jobs.JobRunner` (local processes or Ray).
A log that fails (unreadable, missing topics, ...) is reported with its error and the others go
on; ``OUT/summary.json`` and ``OUT/summary.md`` give every log's status and metrics.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wvn.config import WVNConfig, config_to_dict, load_config_dict
from wvn.errors import InputError
from wvn.jobs import JobRunner, Outcome, error_text

__all__ = [
    "LOG_SUFFIXES",
    "BagJob",
    "find_logs",
    "is_log_folder",
    "replay_folder",
    "run_bag",
    "summary_markdown",
]

LOG_SUFFIXES = (".bag", ".mcap", ".db3")
"""Files that are logs (ROS 1 bags, bare MCAP / sqlite3 storage files)."""

STATUSES = ("ok", "empty", "error")
"""A log's status: replayed and learned; replayed but empty (``wvn run``'s exit 3: nothing
learned, or most images skipped); failed (its error is named)."""


def is_log_folder(path: Path) -> bool:
    """Whether ``path`` is a folder of logs rather than one log.

    One log is a file, a ROS 2 bag folder (``metadata.yaml``), or a folder without metadata
    holding one storage file and no folder (a bag whose metadata was lost,
    :func:`wvn.io.read_log`). Any other folder is a folder of logs.
    """
    if not path.is_dir() or (path / "metadata.yaml").exists():
        return False
    entries = [p for p in path.iterdir() if not p.name.startswith(".")]
    storage = [p for p in entries if p.is_file() and p.suffix in (".mcap", ".db3")]
    return not (len(storage) == 1 and not any(p.is_dir() for p in entries))


def find_logs(folder: Path) -> list[Path]:
    """The logs of ``folder``, sorted by name: every sub-folder (a bag folder; one that is not
    will be reported as failed) and every ``.bag``, ``.mcap`` or ``.db3`` file; hidden entries
    and other files are left out.

    Raises:
        InputError: ``folder`` holds no log.
    """
    logs = sorted(
        p
        for p in folder.iterdir()
        if not p.name.startswith(".") and (p.is_dir() or p.suffix in LOG_SUFFIXES)
    )
    if not logs:
        raise InputError(
            f"log {folder} is a folder with no log: expected a ROS 2 bag folder (metadata.yaml), "
            f"a {', '.join(LOG_SUFFIXES)} file, or a folder of such logs"
        )
    return logs


@dataclass(frozen=True)
class BagJob:
    """One log's replay (plain values: it travels to a worker process or a Ray node)."""

    name: str
    log: str
    out: str
    config: dict[str, Any]
    """The full configuration mapping (:func:`~wvn.config.config_to_dict`)."""


def run_bag(job: BagJob) -> dict[str, Any]:
    """Replay one log into its output folder; its summary row, never an exception: a log that
    fails gives ``status="error"`` and the error, so that the other logs go on."""
    from wvn.replay import empty_reason, replay

    row: dict[str, Any] = {"name": job.name, "log": job.log, "out": job.out}
    t0 = time.perf_counter()
    try:
        cfg = load_config_dict(job.config)
        metrics = replay(job.log, job.out, cfg)
    except Exception as exc:  # any failure of this log is its row; the others go on
        return row | {"status": "error", "error": error_text(exc), "seconds": _since(t0)}
    reason = empty_reason(metrics, cfg.replay)
    metrics = {k: v for k, v in metrics.items() if k != "overlays"}
    status = "ok" if reason is None else "empty"
    return row | {"status": status, "reason": reason, "seconds": _since(t0), "metrics": metrics}


def _since(t0: float) -> float:
    return time.perf_counter() - t0


def bag_jobs(logs: list[Path], out: Path, cfg: WVNConfig, absolute: bool = False) -> list[BagJob]:
    """One job per log, writing to ``out/NAME`` (absolute paths with ``absolute``: for Ray,
    whose workers may run in another folder)."""
    data = config_to_dict(cfg)

    def path(p: Path) -> str:
        return str(p.resolve()) if absolute else str(p)

    return [BagJob(log.name, path(log), path(out / log.name), data) for log in logs]


def check_outputs(jobs: list[BagJob]) -> None:
    """Raise :class:`InputError` if a log's output folder holds a mission already (named), before
    any replay starts."""
    from wvn.mission_store import STORE_NAME, has_mission
    from wvn.paths import check_output_folder

    taken = []
    for job in jobs:
        check_output_folder(job.out, f"the output folder of {job.name}")
        if has_mission(Path(job.out)):
            taken.append(job.out)
    if taken:
        raise InputError(
            f"{len(taken)} output folder(s) hold a mission ({STORE_NAME}) already: "
            f"{', '.join(taken[:5])}; choose a new --out (or resume each log alone with "
            "`wvn run LOG --out OUT/NAME --resume`)"
        )


def replay_folder(
    folder: Path,
    out: Path,
    cfg: WVNConfig,
    runner: JobRunner,
    progress: bool = False,
) -> dict[str, Any]:
    """Replay every log of ``folder`` into ``out/NAME`` with ``runner``; write and return the
    summary (``out/summary.json``, ``out/summary.md``), rows in the logs' order.

    Raises:
        InputError: ``folder`` holds no log, ``out`` cannot be created, a log's output folder
            holds a mission already, or the live view is asked for (it shows one log).
    """
    if cfg.view.backend != "none":
        raise InputError(
            "the live view (--view rerun, --view-rrd, view.backend) shows one log; with a folder "
            "of logs use --mcap (each log's outputs as an MCAP bag in OUT/NAME/outputs)"
        )
    jobs = bag_jobs(find_logs(folder), out, cfg, absolute=runner.backend == "ray")
    check_outputs(jobs)
    t0 = time.perf_counter()
    rows = _run_bags(jobs, runner, progress)
    summary = _summary(folder, rows, runner, _since(t0))
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(summary_markdown(summary))
    return summary


def _run_bags(jobs: list[BagJob], runner: JobRunner, progress: bool) -> list[dict[str, Any]]:
    """Every job's row in job order (a job whose worker died: an error row)."""
    from tqdm import tqdm

    rows: list[dict[str, Any]] = [{} for _ in jobs]
    bar = tqdm(total=len(jobs), desc="wvn run", unit="log", disable=not progress)
    try:
        for done in runner.imap(run_bag, jobs):
            rows[done.index] = _row(jobs[done.index], done)
            bar.set_postfix_str(f"{jobs[done.index].name}: {rows[done.index]['status']}")
            bar.update(1)
    finally:
        bar.close()
    return rows


def _row(job: BagJob, done: Outcome[dict[str, Any]]) -> dict[str, Any]:
    if done.error is None and done.value is not None:
        return done.value
    error = error_text(done.error) if done.error is not None else "the job returned nothing"
    return {"name": job.name, "log": job.log, "out": job.out, "status": "error", "error": error}


def _summary(
    folder: Path, rows: list[dict[str, Any]], runner: JobRunner, seconds: float
) -> dict[str, Any]:
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in STATUSES}
    return {
        "folder": str(folder),
        "logs": len(rows),
        **counts,
        "backend": runner.backend,
        "workers": runner.workers,
        "wall_seconds": seconds,
        "rows": rows,
    }


_COLUMNS: tuple[tuple[str, str, Callable[[Any], str]], ...] = (
    ("images", "images", str),
    ("mission nodes", "mission_nodes", str),
    ("supervised", "supervised_mission_nodes", str),
    ("learning steps", "learning_steps", str),
    ("pixel acc", "pixel_accuracy", lambda v: f"{v:.3f}"),
    ("AUROC", "auroc", lambda v: f"{v:.3f}"),
    ("wall s", "wall_seconds", lambda v: f"{v:.1f}"),
)


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary as a markdown table, one row per log (errors and reasons in the last column)."""
    head = ["log", "status", *(c[0] for c in _COLUMNS), "error / reason"]
    lines = [
        f"# wvn run {summary['folder']}: {summary['logs']} logs, {summary['ok']} ok, "
        f"{summary['empty']} empty, {summary['error']} failed ({summary['backend']}, "
        f"{summary['workers']} workers, {summary['wall_seconds']:.1f} s)",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in summary["rows"]:
        m = r.get("metrics", {})
        cells = [_cell(m.get(key), fmt) for _, key, fmt in _COLUMNS]
        note = (r.get("error") or r.get("reason") or "").replace("|", "/")
        lines.append("| " + " | ".join([r["name"], r["status"], *cells, note]) + " |")
    return "\n".join(lines) + "\n"


def _cell(value: Any, fmt: Callable[[Any], str]) -> str:
    return "" if value is None else fmt(value)
