"""Command line: ``wvn demo``, ``wvn run LOG``, ``wvn bench``, ``wvn config``.

Each subcommand is one typed function returning an exit code. Options that are parameters of the
system come from the configuration (``--config FILE`` and ``--set section.key=value``), not from
flags of their own.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from wvn.config import PRESETS, WVNConfig, config_to_dict, load_config, merge_dicts
from wvn.errors import ConfigError, WVNError

__all__ = ["main", "parse_overrides"]


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``["learning.lr=5e-4", ...]`` -> nested dict (values parsed as YAML scalars)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects section.key=value, got {item!r}")
        key, raw = item.split("=", 1)
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return out


def _config(args: argparse.Namespace) -> WVNConfig:
    overrides: dict[str, Any] = {}
    if getattr(args, "preset", None):
        overrides = dict(PRESETS[args.preset])
    overrides = merge_dicts(overrides, parse_overrides(args.set or []))
    return load_config(args.config, overrides)


def _cmd_run(args: argparse.Namespace) -> int:
    from wvn.replay import replay

    metrics = replay(args.log, args.out, _config(args))
    print(json.dumps({k: v for k, v in metrics.items() if k != "overlays"}, indent=2))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from wvn.sim.demo import run_demo

    cfg = _config(args)
    metrics = run_demo(
        cfg, world=args.world, seed=args.seed, out_dir=Path(args.out), progress=not args.quiet
    )
    print(json.dumps(metrics, indent=2))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from wvn.eval.bench import run_bench

    result = run_bench(
        device=args.device, backbone=args.backbone, frames=args.frames, json_path=args.json
    )
    print(result["markdown"])
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    print(yaml.safe_dump(config_to_dict(_config(args)), sort_keys=False))
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, help="YAML configuration file")
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="named configuration")
    p.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one configuration value",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wvn", description="Wild Visual Navigation")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="learn online in a simulated field world and evaluate")
    _common(demo)
    demo.add_argument(
        "--world",
        default=None,
        help="world preset: hilly, forest, grass-lake or flat (default: sim.world, hilly)",
    )
    demo.add_argument("--seed", type=int, default=None, help="world seed (default: sim.seed, 0)")
    demo.add_argument("--out", default="out/demo", help="output folder")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="replay a recorded log through the online loop")
    _common(run)
    run.add_argument("log", type=Path, help="ROS 2 bag folder (MCAP/sqlite3) or ROS 1 .bag")
    run.add_argument("--out", required=True, type=Path, help="output folder")
    run.set_defaults(func=_cmd_run)

    bench = sub.add_parser("bench", help="per-stage timings, throughput beside learning, memory")
    bench.add_argument("--device", default="cpu")
    bench.add_argument(
        "--backbone",
        default="efficientnet_lite0",
        help="efficientnet_lite0/1/2, vit_s8_random (ViT-S/8 shape, random weights), classical",
    )
    bench.add_argument("--frames", type=int, default=30)
    bench.add_argument("--json", type=Path, default=None)
    bench.set_defaults(func=_cmd_bench)

    cfg = sub.add_parser("config", help="print the effective configuration as YAML")
    _common(cfg)
    cfg.set_defaults(func=_cmd_config)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except WVNError as exc:
        print(f"wvn: error: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    raise SystemExit(main())
