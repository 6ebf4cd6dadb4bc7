"""``wvn eval STUDY``: run a study's jobs (serially or over local processes) and write its
table, numbers and figure.

Outputs in ``--out`` per study: ``STUDY.md`` (the paper-layout table and every metric),
``STUDY.json`` (every row of every job, the aggregate, the sizes, the configuration, the wall
time) and ``STUDY.png`` (bars for Tab. II-IV, the 3 x 3 matrices of Fig. 9, the heatmaps of
Fig. 10). Jobs are spread over ``--jobs`` processes (``concurrent.futures``, ``spawn``) or Ray
tasks (``--ray``), :mod:`wvn.jobs`; each job is deterministic given its seed and rows are kept
in job order, so the numbers are the same as a serial run's.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from wvn.config import WVNConfig, load_config_dict, merge_dicts
from wvn.errors import InputError
from wvn.eval.studies.jobs import (
    QUICK_CONFIG,
    QUICK_PARAMS,
    RUGD,
    STUDIES,
    Job,
    StudyParams,
    backbone_variant,
    data_jobs,
    describe,
    run_job,
    study_jobs,
    uses_rugd,
)
from wvn.eval.studies.report import aggregate, figure, markdown
from wvn.eval.worlds import REPORT_SEEDS
from wvn.jobs import (
    JobRunner,
    add_job_arguments,
    default_jobs,
    make_runner,
    run_in_order,
    runner_from_args,
)
from wvn.paths import check_output_folder

__all__ = ["RESERVED_SEEDS", "WORLDS", "add_arguments", "params_from_args", "run", "run_study"]

WORLDS = ("hilly", "forest", "grass-lake")

RESERVED_SEEDS = REPORT_SEEDS
"""The next report seeds of docs/QUALITY.md (:data:`wvn.eval.worlds.REPORT_SEEDS`): fixed before
any was run, run only for a final report (``--report-seeds`` allows them)."""


def _run_all(
    jobs: Sequence[Job], runner: JobRunner, desc: str, progress: bool
) -> list[list[dict[str, Any]]]:
    """Every job's rows, in job order (the first job to fail raises its error)."""
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=desc, disable=not progress, unit="job", dynamic_ncols=True)

    def done(i: int) -> None:
        bar.set_postfix_str(describe(jobs[i]), refresh=False)
        bar.update(1)

    try:
        return run_in_order(runner, run_job, jobs, done)
    finally:
        bar.close()


def _backbone_info(
    cfg_dict: dict[str, Any], p: StudyParams, worlds: Sequence[str]
) -> dict[str, Any]:
    """Per feature-study backbone: parameter count and seconds per image (median of 3 of the
    first world's held-out views after one warm-up call, this machine, one thread)."""
    import torch

    from wvn.eval.studies.data import _extractor, record_world

    rec, _ = record_world(load_config_dict(cfg_dict), worlds[0], p.world_seed, Path(p.cache_dir))
    out: dict[str, Any] = {}
    for v in p.backbones:
        d, random_init = backbone_variant(cfg_dict, v)
        ex = _extractor(load_config_dict(d), random_init)
        params = sum(t.numel() for t in getattr(ex.backbone, "parameters", lambda: [])())
        times = []
        with torch.inference_mode():
            ex(np.ascontiguousarray(rec.view_rgb[0]))  # warm-up: lazy initialisation
            for rgb in rec.view_rgb[:3]:
                t0 = time.perf_counter()
                ex(np.ascontiguousarray(rgb))
                times.append(time.perf_counter() - t0)
        out[v] = {"params": int(params), "seconds_per_image": float(np.median(times))}
    return out


def _caption(
    study: str, worlds: Sequence[str], p: StudyParams, cfg: WVNConfig, seconds: float
) -> str:
    parts = []
    if worlds:
        test = (
            f"{cfg.sim.n_held_out} held-out views of each of the unseen world seeds "
            f"{', '.join(map(str, p.test_seeds))}"
            if p.test_seeds
            else f"its {cfg.sim.n_held_out} held-out views"
        )
        parts.append(
            f"worlds {', '.join(worlds)} (trained on world seed {p.world_seed}, "
            f"{cfg.sim.demo_duration:g} s demonstration, {cfg.sim.image_height}x"
            f"{cfg.sim.image_width} px renders; tested on {test})"
        )
    if uses_rugd(study, p):
        parts.append("RUGD leave one sequence out")
    data = ", ".join(parts)
    b = cfg.backbone
    steps = f"{p.steps} steps"
    if study == "speed":
        steps = f"{p.speed_steps} steps scored every {p.speed_every}"
    elif study == "adaptation":
        steps += (
            f", then {p.adapt_steps} on the first {100 * p.adapt_fraction:g} % of the test world"
        )
    return (
        f"{data}; backbone {b.name} {list(b.layers)} at {b.input_size[0]}x{b.input_size[1]}"
        f"; {p.seeds} model seeds (mean ± std); {steps}; wall {seconds:.0f} s."
    )


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def run_study(
    study: str,
    worlds: Sequence[str],
    cfg: WVNConfig,
    p: StudyParams,
    out_dir: Path,
    n_jobs: int = 1,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    runner: JobRunner | None = None,
) -> dict[str, Any]:
    """Run ``study`` and write ``STUDY.md``, ``STUDY.json`` and ``STUDY.png`` to ``out_dir``;
    the JSON's content. Jobs run with ``runner`` if given, else over ``n_jobs`` local processes
    made for this study (``n_jobs <= 1``: in this process)."""
    if runner is not None:
        return _study(study, worlds, cfg, p, out_dir, progress, log, runner)
    with make_runner(max(1, n_jobs)) as own:
        return _study(study, worlds, cfg, p, out_dir, progress, log, own)


def _study(
    study: str,
    worlds: Sequence[str],
    cfg: WVNConfig,
    p: StudyParams,
    out_dir: Path,
    progress: bool,
    log: Callable[[str], None] | None,
    runner: JobRunner,
) -> dict[str, Any]:
    if study not in STUDIES:
        raise InputError(f"study must be one of {STUDIES} or all, got {study!r}")
    t0 = time.perf_counter()
    record, feats = data_jobs(study, worlds, cfg, p)
    _run_all(record, runner, f"{study}: recording", progress)
    _run_all(feats, runner, f"{study}: features", progress)
    jobs = study_jobs(study, worlds, cfg, p)
    rows = [r for rs in _run_all(jobs, runner, f"{study}: jobs", progress) for r in rs]
    agg = aggregate(rows)
    seconds = time.perf_counter() - t0
    extra: dict[str, Any] = {"caption": _caption(study, worlds, p, cfg, seconds)}
    if study == "features" and worlds:
        extra["backbones"] = _backbone_info(jobs[0].config, p, worlds)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = markdown(study, agg, extra)
    (out_dir / f"{study}.md").write_text(md)
    figure(study, agg, out_dir / f"{study}.png")
    result = {
        "study": study,
        "worlds": list(worlds),
        "rugd": uses_rugd(study, p),
        "params": asdict(p),
        "config": jobs[0].config if jobs else {},
        "rows": rows,
        "summary": agg,
        "extra": extra,
        "wall_seconds": seconds,
        "jobs": runner.workers,
        "backend": runner.backend,
    }
    (out_dir / f"{study}.json").write_text(json.dumps(_clean(result), indent=1))
    if log is not None:
        log(md)
    return result


# --- command line -------------------------------------------------------------------------------

_FLAGS: dict[str, str] = {
    "steps": "learning steps of every MLP",
    "world_seed": "world seed of the recordings (the worlds' report seeds are reserved)",
    "test_seeds": "world seeds whose held-out views are the worlds' test split (never driven); "
    "none: the recording seed's own views",
    "train_fraction": "share of the demonstration that trains (the rest: SELF validation)",
    "max_train_segments": "training segments (drawn per seed) for RF/SVM; 0: all",
    "rf_trees": "trees of the random forest",
    "adapt_steps": "steps of the short adaptation in the test world (adaptation)",
    "adapt_fraction": "share of the test world's demonstration the adaptation sees",
    "speed_steps": "learning steps of the speed study",
    "speed_every": "the speed study scores every N steps",
    "speed_fractions": "shares of the training demonstration of the speed study",
    "backbones": "feature-study backbones, NAME, NAME:random (random weights) or NAME@pixel "
    "(per-pixel features, 16 x 16 px blocks instead of superpixels)",
    "feature_objectives": "objectives of the feature study (trav: the paper's; also wvn ...)",
    "rugd_studies": "studies with a RUGD row (of methods, objective, features)",
    "rugd_root": "RUGD folder (rows of Tab. II-IV); the default's rows are skipped when it is "
    "missing, a folder given must exist",
    "cache_dir": "cache of recordings and features",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``wvn eval``'s own flags (the configuration flags are added by :mod:`wvn.cli`)."""
    p.add_argument("study", choices=[*STUDIES, "all"], help="which study (all: every one)")
    p.add_argument(
        "--worlds",
        nargs="*",
        choices=WORLDS,
        default=list(WORLDS),
        help="worlds (none: RUGD alone, for methods, objective and features)",
    )
    p.add_argument("--seeds", type=int, default=None, help="model seeds (default 5; quick 2)")
    p.add_argument("--out", type=Path, default=Path("out/eval"), help="output folder")
    p.add_argument("--quick", action="store_true", help="every study on tiny sizes (CI)")
    add_job_arguments(p, "the CPUs of this machine")
    p.add_argument("--no-rugd", action="store_true", help="worlds only")
    p.add_argument(
        "--report-seeds",
        action="store_true",
        help=f"allow the reserved report seeds {list(RESERVED_SEEDS)}",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    defaults = StudyParams()
    for f in fields(StudyParams):
        if f.name in ("seeds", "shared_trainings"):
            continue
        flag = "--" + f.name.replace("_", "-")
        value = getattr(defaults, f.name)
        if isinstance(value, tuple):
            kind: Any = {"speed_fractions": float, "test_seeds": int}.get(f.name, str)
            n = "*" if f.name == "test_seeds" else "+"
            p.add_argument(flag, nargs=n, type=kind, default=None, help=_FLAGS[f.name])
        else:
            kind = int if isinstance(value, int) else float if isinstance(value, float) else str
            p.add_argument(
                flag, type=kind, default=None, help=f"{_FLAGS[f.name]} (default {value})"
            )


def params_from_args(args: argparse.Namespace) -> StudyParams:
    """:class:`StudyParams` of the flags (``--quick`` sizes first, then explicit flags)."""
    values: dict[str, Any] = dict(QUICK_PARAMS) if args.quick else {}
    for f in fields(StudyParams):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = tuple(v) if isinstance(v, list) else v
    if args.no_rugd:
        values["rugd_root"] = None
    elif args.rugd_root is not None and not Path(args.rugd_root).is_dir():
        raise InputError(
            f"--rugd-root {args.rugd_root} is not a folder (leave it out for the default, whose "
            "rows are skipped when it is missing, or give --no-rugd)"
        )
    p = StudyParams(**values)
    reserved = sorted({p.world_seed, *p.test_seeds} & set(RESERVED_SEEDS))
    if reserved and not args.report_seeds:
        raise InputError(
            f"world seed {reserved[0]} is a reserved report seed {list(RESERVED_SEEDS)} "
            "(docs/QUALITY.md); pass --report-seeds only for the final report"
        )
    if p.world_seed in p.test_seeds:
        raise InputError(
            f"test seed {p.world_seed} is the recording's world seed: its views are not unseen "
            "(give other --test-seeds, or none for the recording's own views)"
        )
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be >= 1, got {args.jobs}")
    return p


def _studies(study: str, worlds: Sequence[str], p: StudyParams) -> list[str]:
    """The studies ``study`` (or ``all``) runs with ``worlds``: adaptation needs two worlds, the
    speed study one, the others a world or RUGD (``all`` drops those that cannot run)."""
    needs = {s: 1 for s in STUDIES} | {"adaptation": 2}
    rugd = {s for s in STUDIES if uses_rugd(s, p)}
    ok = [s for s in STUDIES if len(worlds) >= needs[s] or s in rugd]
    if study != "all":
        if study not in ok:
            raise InputError(
                f"wvn eval {study} needs {needs[study]} world(s) or RUGD rows, got worlds "
                f"{list(worlds)} (RUGD: {sorted(rugd) or 'none'})"
            )
        return [study]
    if not ok:
        raise InputError("no study can run: give --worlds or the RUGD frames")
    return ok


def run(args: argparse.Namespace, layers: dict[str, Any]) -> int:
    """Run ``wvn eval`` with the configuration mapping ``layers`` (defaults, preset, file,
    ``--set``); with ``--quick`` the tiny renderer goes under those layers."""
    cfg = load_config_dict(merge_dicts(QUICK_CONFIG, layers) if args.quick else layers)
    p = params_from_args(args)
    studies = _studies(args.study, args.worlds, p)
    check_output_folder(args.out, "--out")  # before the jobs, not after them
    check_output_folder(p.cache_dir, "--cache-dir")
    with runner_from_args(args, default_jobs()) as runner, _shared_trainings(p, studies) as p:
        for study in studies:
            result = run_study(
                study, args.worlds, cfg, p, args.out, progress=not args.quiet, runner=runner
            )
            print((args.out / f"{study}.md").read_text(), flush=True)
            print(
                f"wvn eval {study}: {result['wall_seconds']:.0f} s, wrote {args.out}/{study}.md"
                " /.json /.png",
                file=sys.stderr,
            )
    return 0


@contextlib.contextmanager
def _shared_trainings(p: StudyParams, studies: Sequence[str]) -> Iterator[StudyParams]:
    """``p`` with a folder of this run's own under the cache for the trainings its studies
    share (:attr:`StudyParams.shared_trainings`), removed at the end; ``p`` for one study."""
    if len(studies) < 2:
        yield p
        return
    Path(p.cache_dir).mkdir(parents=True, exist_ok=True)
    folder = tempfile.mkdtemp(prefix="trainings-", dir=p.cache_dir)
    try:
        yield dataclasses.replace(p, shared_trainings=folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


__all__ += ["RUGD"]
