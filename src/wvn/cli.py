"""Command line: ``wvn demo``, ``wvn nav``, ``wvn record``, ``wvn run LOG``, ``wvn bench``,
``wvn config``, ``wvn eval STUDY`` (the paper's offline studies, :mod:`wvn.eval.studies`).

Each subcommand is one typed function returning an exit code. Options that are parameters of the
system come from the configuration, not from flags of their own. The configuration is built in
layers, each overriding the keys it names in the ones before (nested keys one by one): the
defaults, then ``--preset NAME``, then ``--config FILE``, then each ``--set section.key=value`` in
the order given; a command's own flags (``--world``, ``--seed``, ``--task``, ``--method``) win
over all of them.
``--set key=`` (nothing after ``=``) sets an empty string (an empty topic name:
that topic is not read); ``--set key=null`` sets ``None``.

Exit codes: 0 success; 2 an error (bad option, configuration, input or path; the message names
it); 3 ``wvn run`` finished but learned nothing or skipped most of its input (``--allow-empty``
accepts such a run); 4 ``wvn run DIR`` (a folder of logs) ran every log and at least one failed
(named in ``DIR``'s summary).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from wvn import __version__
from wvn.config import (
    PRESETS,
    ViewConfig,
    WVNConfig,
    config_to_dict,
    load_config_dict,
    merge_dicts,
    read_config_file,
)
from wvn.errors import ConfigError, InputError, WVNError
from wvn.paths import check_output_folder

__all__ = ["EXIT_EMPTY", "EXIT_ERROR", "EXIT_FAILED", "build_parser", "main", "parse_overrides"]

EXIT_ERROR = 2
"""Exit code of a run stopped by an error (also argparse's for a bad option)."""
EXIT_EMPTY = 3
"""Exit code of a ``wvn run`` that learned nothing or skipped most of its input."""
EXIT_FAILED = 4
"""Exit code of a ``wvn run DIR`` (a folder of logs) where at least one log failed."""

_PRECEDENCE = (
    "Configuration layers, later ones overriding the keys they name: defaults, --preset, "
    "--config, then each --set in order."
)


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["learning.lr=5e-4", ...]`` -> nested dict (values parsed as YAML scalars).

    An empty value (``topics.image=``) is the empty string, not ``None`` (write ``null`` for that).
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        key, raw = item.split("=", 1)
        if not key or any(not p for p in key.split(".")):
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item!r}: {p} was set to a value before")
        try:
            node[parts[-1]] = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: the value is not valid YAML: {exc}") from exc
    return out


def _layers(args: argparse.Namespace, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The merged configuration mapping: preset, file, ``--set``, then ``extra`` (the values of a
    command's own flags, such as ``--world``, which win as ``wvn demo``'s do)."""
    data: dict[str, Any] = {}
    if getattr(args, "preset", None):
        data = merge_dicts(data, PRESETS[args.preset])
    if getattr(args, "config", None) is not None:
        data = merge_dicts(data, read_config_file(args.config))
    data = merge_dicts(data, parse_overrides(getattr(args, "set", None) or []))
    return merge_dicts(data, extra) if extra else data


def _config(args: argparse.Namespace, extra: dict[str, Any] | None = None) -> WVNConfig:
    return load_config_dict(_layers(args, extra))


def _cmd_run(args: argparse.Namespace) -> int:
    from wvn.replay_folder import is_log_folder

    if is_log_folder(args.log):
        return _cmd_run_folder(args)
    if args.jobs is not None or args.ray is not None:
        raise InputError(
            f"--jobs and --ray spread a folder of logs; {args.log} is one log (run it alone)"
        )
    return _cmd_run_one(args)


def _cmd_run_one(args: argparse.Namespace) -> int:
    """``wvn run LOG``: one log."""
    from wvn.replay import empty_reason, mission_config, replay

    given = bool(args.preset or args.config is not None or args.set)
    # a resumed mission keeps its configuration: options given must agree with it
    cfg = mission_config(args.out) if args.resume and not given else _config(args)
    metrics = replay(
        args.log, args.out, cfg, progress=not args.quiet, resume=args.resume, view=_view(args, cfg)
    )
    print(json.dumps({k: v for k, v in metrics.items() if k != "overlays"}, indent=2))
    reason = empty_reason(metrics, cfg.replay)
    if reason is not None and not args.allow_empty:
        print(f"wvn run: {reason} (--allow-empty accepts such a run)", file=sys.stderr)
        return EXIT_EMPTY
    return 0


def _cmd_run_folder(args: argparse.Namespace) -> int:
    """``wvn run DIR``: every log of the folder, an independent job each (docs/STUDIES.md)."""
    from wvn.jobs import default_jobs, runner_from_args
    from wvn.replay_folder import find_logs, replay_folder, summary_markdown

    if args.resume:
        raise InputError(
            f"--resume continues one log's mission; {args.log} is a folder of logs (resume "
            "each with `wvn run DIR/NAME --out OUT/NAME --resume`)"
        )
    cfg = _config(args)
    cfg = dataclasses.replace(cfg, view=_view(args, cfg))
    check_output_folder(args.out, "--out")
    n_logs = len(find_logs(args.log))
    with runner_from_args(args, min(default_jobs(), n_logs)) as runner:
        summary = replay_folder(args.log, args.out, cfg, runner, progress=not args.quiet)
    print(summary_markdown(summary), end="")
    return _folder_exit(summary, args.allow_empty)


def _folder_exit(summary: dict[str, Any], allow_empty: bool) -> int:
    """Exit code of ``wvn run DIR``: 4 if a log failed, else 3 if one was empty (unless
    ``allow_empty``), else 0; the failed and empty logs are named on stderr."""
    for r in summary["rows"]:
        if r["status"] != "ok":
            why = r.get("error") or r.get("reason")
            print(f"wvn run: {r['name']}: {r['status']}: {why}", file=sys.stderr)
    if summary["error"]:
        print(f"wvn run: {summary['error']} of {summary['logs']} logs failed", file=sys.stderr)
        return EXIT_FAILED
    if summary["empty"] and not allow_empty:
        print(
            f"wvn run: {summary['empty']} of {summary['logs']} logs learned nothing or skipped "
            "most images (--allow-empty accepts such runs)",
            file=sys.stderr,
        )
        return EXIT_EMPTY
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    sim = {k: v for k, v in (("world", args.world), ("seed", args.seed)) if v is not None}
    cfg = _config(args, {"sim": sim})
    duration = cfg.sim.demo_duration if args.duration is None else args.duration
    if not duration > 0:
        raise InputError(f"--duration must be > 0 s, got {duration}")
    if args.out.exists():
        raise InputError(f"--out {args.out} exists already; wvn record only creates new bags")
    check_output_folder(args.out, "--out")  # its parents: before the world is built
    from wvn.sim import build_world, record_demonstration

    world = build_world(cfg.sim.world, cfg.sim.seed, cfg.sim)
    counts = record_demonstration(
        args.out, world, cfg, duration, compressed=args.compressed, progress=not args.quiet
    )
    print(json.dumps({"bag": str(args.out), "messages": counts}, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from wvn.sim.demo import run_demo

    cfg = _config(args)
    cfg = dataclasses.replace(cfg, view=_view(args, cfg))
    metrics = run_demo(
        cfg, world=args.world, seed=args.seed, out_dir=Path(args.out), progress=not args.quiet
    )
    print(json.dumps(metrics, indent=2))
    return 0


def _cmd_nav(args: argparse.Namespace) -> int:
    from wvn.sim.nav_tasks import run_nav

    nav = {k: v for k, v in (("task", args.task), ("method", args.method)) if v is not None}
    cfg = _config(args, {"nav": nav} if nav else None)
    metrics = run_nav(
        cfg, world=args.world, seed=args.seed, out_dir=Path(args.out), progress=not args.quiet
    )
    print(json.dumps({k: v for k, v in metrics.items() if not k.startswith("per_")}, indent=2))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from wvn.eval.bench import run_bench

    overrides = parse_overrides(args.set or []) or None
    if overrides is not None:
        load_config_dict(overrides)  # a bad key or value is named before anything is timed

    if args.runtime:
        from wvn.eval.bench_runtimes import run_runtime_bench

        compared = run_runtime_bench(
            args.runtime,
            device=args.device,
            backbone=args.backbone,
            frames=args.frames,
            json_path=args.json,
            overrides=overrides,
            progress=not args.quiet,
        )
        print(compared["markdown"])
        return 0
    result = run_bench(
        device=args.device,
        backbone=args.backbone,
        frames=args.frames,
        json_path=args.json,
        overrides=overrides,
        progress=not args.quiet,
    )
    print(result["markdown"])
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    from wvn.config_doc import commented_yaml

    if args.check is not None:
        try:
            load_config_dict(read_config_file(args.check))
        except ConfigError as exc:
            raise ConfigError(f"{args.check}: {exc}") from exc
        print(f"{args.check}: a valid wvn configuration")
        return 0
    cfg = _config(args)
    print(commented_yaml(cfg) if not args.plain else _plain_yaml(cfg), end="")
    return 0


def _plain_yaml(cfg: WVNConfig) -> str:
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def _common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("configuration", _PRECEDENCE)
    g.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None,
        help="named configuration, the first layer over the defaults",
    )
    g.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="YAML configuration file (see `wvn config`); overrides the preset's keys",
    )
    g.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one value (YAML scalar; repeatable, last wins); `KEY=` is the empty "
        "string (empty topic: not read), `KEY=null` is None",
    )


def _add_view(p: argparse.ArgumentParser, mcap: bool = False) -> None:
    """The live view's flags (docs/VIEW.md); they override the ``view`` section."""
    g = p.add_argument_group("live view", "rerun view and exported outputs (docs/VIEW.md)")
    g.add_argument(
        "--view",
        choices=("none", "rerun"),
        default=None,
        help="rerun: log images, predictions, graphs and footprints to rerun, live to the viewer "
        "at view.url or to --view-rrd (pip install -e '.[view]'; default: view.backend)",
    )
    g.add_argument("--view-rrd", metavar="FILE", default=None, help="write the view to FILE.rrd")
    if mcap:
        g.add_argument(
            "--mcap",
            action="store_true",
            help="also write the outputs as an MCAP bag OUT/outputs (Foxglove, ros2 bag play)",
        )


def _view(args: argparse.Namespace, cfg: WVNConfig) -> ViewConfig:
    """``cfg.view`` with the flags of :func:`_add_view` applied."""
    v = cfg.view
    if args.view is not None:
        v = dataclasses.replace(v, backend=args.view)
    if args.view_rrd is not None:
        v = dataclasses.replace(v, rrd=args.view_rrd, backend="rerun")
    if getattr(args, "mcap", False):
        v = dataclasses.replace(v, mcap=True)
    return v


def _quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def _add_demo(sub: Any) -> None:
    demo = sub.add_parser("demo", help="learn online in a simulated field world and evaluate")
    _common(demo)
    demo.add_argument(
        "--world",
        default=None,
        help="world preset: hilly, forest, grass-lake or flat (default: sim.world, hilly)",
    )
    demo.add_argument("--seed", type=int, default=None, help="world seed (default: sim.seed, 0)")
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    _add_view(demo)
    _quiet(demo)
    demo.set_defaults(func=_cmd_demo)


def _add_nav(sub: Any) -> None:
    nav = sub.add_parser(
        "nav",
        help="demonstrate, then let the robot drive itself on what it learned (closed loop)",
        description="A `wvn demo` demonstration with online learning, then the closed loop: the "
        "planner's twist drives the simulated robot on the local map's layer of --method, the "
        "learner keeps learning. Writes metrics.json, topdown.png and camera_strip.png to --out "
        "(docs/NAV.md). Task and method settings are in the nav section of the configuration.",
    )
    _common(nav)
    nav.add_argument(
        "--task",
        choices=["goals", "path"],
        default=None,
        help="goals: point-to-point goals behind trees and bushes; path: follow the dirt path "
        "with the smart carrot (default: nav.task, goals)",
    )
    nav.add_argument(
        "--method",
        choices=["wvn", "geometric-slope", "geometric-step"],
        default=None,
        help="map layer the planner uses (default: nav.method, wvn)",
    )
    nav.add_argument(
        "--world",
        default=None,
        help="world preset: hilly, forest, grass-lake or flat (default: sim.world, hilly)",
    )
    nav.add_argument("--seed", type=int, default=None, help="world seed (default: sim.seed, 0)")
    nav.add_argument("--out", default="out/nav", help="output folder (default: out/nav)")
    _quiet(nav)
    nav.set_defaults(func=_cmd_nav)


def _add_record(sub: Any) -> None:
    rec = sub.add_parser(
        "record",
        help="record a simulated demonstration to a ROS 2 bag (MCAP) that `wvn run` replays",
        description="Drive the demonstration route of a simulated world and record it with the "
        "topics of docs/LOG_FORMAT.md (camera info before each image). Then: "
        "`wvn run BAG --out DIR`.",
    )
    _common(rec)
    rec.add_argument(
        "--world",
        default=None,
        help="world preset: hilly, forest, grass-lake or flat (default: sim.world, hilly)",
    )
    rec.add_argument("--seed", type=int, default=None, help="world seed (default: sim.seed, 0)")
    rec.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds to record (default: sim.demo_duration, 120)",
    )
    rec.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="BAG",
        help="bag folder to create (must not exist)",
    )
    rec.add_argument(
        "--compressed", action="store_true", help="JPEG CompressedImage instead of raw rgb8 Image"
    )
    _quiet(rec)
    rec.set_defaults(func=_cmd_record)


def _add_run(sub: Any) -> None:
    from wvn.jobs import add_job_arguments

    run = sub.add_parser(
        "run",
        help="replay a recorded log (or a folder of logs) through the online loop",
        description="Replay a log through the online loop; writes overlays, metrics.json, "
        "checkpoint.pt and the persisted mission (mission.db, snapshots every "
        "persistence.snapshot_every s of log time; --resume continues it) to --out. Exit 3 "
        "when the run learned nothing or skipped more than replay.max_skipped_fraction of its "
        "images. With LOG a folder of logs (not a bag itself), each log is replayed alone into "
        "--out/NAME, --jobs at once (or on Ray), with --out/summary.json and summary.md; exit 4 "
        "when a log failed, 3 when none failed but one was empty (docs/STUDIES.md).",
    )
    _common(run)
    run.add_argument(
        "log",
        type=Path,
        help="ROS 2 bag folder (MCAP/sqlite3), ROS 1 .bag, or a folder of such logs",
    )
    run.add_argument("--out", required=True, type=Path, help="output folder")
    run.add_argument(
        "--resume",
        action="store_true",
        help="continue the mission persisted in --out (mission.db) from its last snapshot, "
        "after a crash or a kill; the log must be the same, the configuration is the mission's",
    )
    run.add_argument(
        "--allow-empty",
        action="store_true",
        help="exit 0 even when nothing was learned or most images were skipped",
    )
    add_job_arguments(run, "the CPUs of this machine, at most one per log; a folder of logs only")
    _add_view(run, mcap=True)
    _quiet(run)
    run.set_defaults(func=_cmd_run)


def _add_bench(sub: Any) -> None:
    bench = sub.add_parser("bench", help="per-stage timings, throughput beside learning, memory")
    bench.add_argument("--device", default="cpu", help="torch device: cpu or cuda (default: cpu)")
    bench.add_argument(
        "--backbone",
        default="efficientnet_lite0",
        help="efficientnet_lite0/1/2, vit_s8_random (ViT-S/8 shape, random weights), classical",
    )
    bench.add_argument(
        "--frames", type=int, default=30, help="frames timed per measurement (default: 30)"
    )
    bench.add_argument(
        "--json", type=Path, default=None, metavar="FILE", help="also write the results as JSON"
    )
    bench.add_argument(
        "--runtime",
        nargs="+",
        default=None,
        metavar="R",
        help="compare these backbone.runtime values side by side instead (torch first: the "
        "reference), e.g. --runtime torch onnxruntime openvino",
    )
    bench.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one value in every preset measured (YAML scalar; repeatable, last wins), "
        "e.g. --set backbone.input_size=[64,64]",
    )
    _quiet(bench)
    bench.set_defaults(func=_cmd_bench)


def _add_config(sub: Any) -> None:
    cfg = sub.add_parser(
        "config",
        help="print the effective configuration as commented YAML, or check a file",
        description="Print the configuration (defaults, --preset, --config, --set) as YAML with "
        "each key's meaning and unit as a comment; the output loads back with --config.",
    )
    _common(cfg)
    cfg.add_argument(
        "--check",
        type=Path,
        default=None,
        metavar="FILE",
        help="validate FILE alone: exit 0 if it loads, 2 with the offending key if not",
    )
    cfg.add_argument("--plain", action="store_true", help="YAML without the comments")
    cfg.set_defaults(func=_cmd_config)


def _add_eval(sub: Any) -> None:
    from wvn.eval.studies.runner import add_arguments

    ev = sub.add_parser(
        "eval",
        help="rerun the paper's offline studies (Tab. II-IV, Fig. 9-10) on the worlds and RUGD",
        description="Tables (markdown), numbers (JSON) and figures (PNG) of a study in --out; "
        "see docs/STUDIES.md.",
    )
    _common(ev)
    add_arguments(ev)
    ev.set_defaults(func=_cmd_eval)


def _cmd_eval(args: argparse.Namespace) -> int:
    from wvn.eval.studies.runner import run

    return run(args, _layers(args))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wvn",
        description="Wild Visual Navigation: online self-supervised traversability learning",
        epilog="Exit codes: 0 success, 2 error, 3 `wvn run` learned nothing or skipped most of "
        "its input, 4 `wvn run DIR` (a folder of logs): a log failed.",
    )
    parser.add_argument("--version", action="version", version=f"wvn {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_demo, _add_nav, _add_record, _add_run, _add_bench, _add_config, _add_eval):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except WVNError as exc:
        print(f"wvn: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    return code


if __name__ == "__main__":
    raise SystemExit(main())
