"""``wvn demo`` over worlds and seeds: one table per world of the held-out scores.

Protocol. The seeds of each world are split once, before any of the report seeds was run:

- :data:`TUNING_SEEDS` are the only worlds on which anything is looked at or chosen (the
  demonstration route, the simulator's physics, every configuration value, every diagnosis).
- :data:`REPORT_SEEDS` (the same for every world) were fixed before any of them was looked at,
  and are run only to report the final numbers, with everything already chosen. They are the
  default of ``--seeds``; pass ``--seeds`` with tuning seeds while developing.

Usage::

    python -m wvn.eval.worlds --world hilly --seeds 1 2 --out out/worlds [--set key=value ...]
    python -m wvn.eval.worlds --world hilly forest grass-lake --json out/worlds.json

Runs :func:`wvn.sim.demo.run_demo` per (world, seed), one after the other (each writes its
outputs to ``OUT/WORLD_sSEED``), prints one table per world (per seed, mean and worst of pixel
accuracy, horizon baseline, best-threshold accuracy, AUROC, lower-half AUROC, and the fraction
of tall grass, mud and water pixels predicted traversable) and writes every metric to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "COLUMNS",
    "REPORT_SEEDS",
    "SPENT_SEEDS",
    "TUNING_SEEDS",
    "aggregate",
    "format_table",
    "main",
    "parse_args",
    "row_of",
    "run_worlds",
]

REPORT_SEEDS: tuple[int, ...] = (120, 121, 122, 123, 124)
"""Seeds the project's numbers are reported on, for every world; fixed (docs/QUALITY.md) before
any was run, never used for a choice. The earlier lists, 10-14, 20-24, 30-34, 40-44, 50-54,
60-64, 70-74, 80-84, 90-94 and 110-114, were spent on 2026-12-15, 2026-12-17 (three times),
2026-12-23, 2026-12-24 (twice) and 2026-12-25 (three times; 90-94 and 110-114 on candidate
configurations). 100-102 are the studies' test seeds (``wvn eval``)."""

SPENT_SEEDS: tuple[int, ...] = (
    *(10, 11, 12, 13, 14),
    *(20, 21, 22, 23, 24),
    *(30, 31, 32, 33, 34),
    *(40, 41, 42, 43, 44),
    *(50, 51, 52, 53, 54),
    *(60, 61, 62, 63, 64),
    *(70, 71, 72, 73, 74),
    *(80, 81, 82, 83, 84),
    *(90, 91, 92, 93, 94),
    *(110, 111, 112, 113, 114),
)
"""Report seeds already run once: looked at, so no longer held out (neither tuning nor report)."""

TUNING_SEEDS: dict[str, tuple[int, ...]] = {
    "hilly": (0, 1, 2),
    "forest": (0, 3),
    "grass-lake": (0, 1, 200, 201, 202, 203),
}
"""Seeds every choice (route, physics, configuration) is made and diagnosed on, per world
(grass-lake 200-203 added on 2026-12-25: two seeds could not tell one route rule from another)."""

WORLDS = ("hilly", "forest", "grass-lake")

COLUMNS: tuple[tuple[str, str, bool], ...] = (
    ("pixel_accuracy", "acc", True),
    ("horizon_baseline_accuracy", "horizon", True),
    ("pixel_accuracy_best_threshold", "acc@best thr", True),
    ("auroc", "AUROC", True),
    ("auroc_lower_half", "AUROC low", True),
    ("tall_grass", "tall grass trav", True),
    ("mud", "mud trav", False),
    ("water", "water trav", False),
)
"""``(key, header, higher is better)`` of the table's columns; the class columns are the class's
``traversable_rate`` (tall grass should be high, mud and water low): the worst row takes each
column's worst value."""

_CLASS_COLUMNS = ("tall_grass", "mud", "water")


def row_of(metrics: Mapping[str, Any]) -> dict[str, float | None]:
    """The table's values of one run's ``metrics.json`` (``None`` where missing)."""
    per_class = metrics.get("per_class") or {}
    row: dict[str, float | None] = {}
    for key, _, _ in COLUMNS:
        if key in _CLASS_COLUMNS:
            value = (per_class.get(key) or {}).get("traversable_rate")
        else:
            value = metrics.get(key)
        row[key] = None if value is None or not math.isfinite(value) else float(value)
    return row


def aggregate(rows: Sequence[Mapping[str, float | None]]) -> dict[str, dict[str, float | None]]:
    """``{"mean": ..., "worst": ...}`` per column over ``rows`` (missing values skipped; worst is
    the minimum where higher is better, else the maximum)."""
    mean: dict[str, float | None] = {}
    worst: dict[str, float | None] = {}
    for key, _, higher in COLUMNS:
        values = [float(v) for r in rows if (v := r.get(key)) is not None]
        mean[key] = sum(values) / len(values) if values else None
        worst[key] = (min(values) if higher else max(values)) if values else None
    return {"mean": mean, "worst": worst}


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def format_table(world: str, per_seed: Mapping[int, Mapping[str, Any]]) -> str:
    """Markdown table of one world: a row per seed (its ``metrics.json``), then mean and worst."""
    rows = {seed: row_of(m) for seed, m in per_seed.items()}
    agg = aggregate(list(rows.values()))
    header = ["world", "seed", *(h for _, h, _ in COLUMNS)]
    lines = ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]

    def line(label: str, row: Mapping[str, float | None]) -> str:
        return f"| {world} | {label} | " + " | ".join(_cell(row[k]) for k, _, _ in COLUMNS) + " |"

    lines += [line(str(seed), row) for seed, row in rows.items()]
    if len(rows) > 1:
        lines += [line("**mean**", agg["mean"]), line("worst", agg["worst"])]
    return "\n".join(lines)


def run_worlds(
    worlds: Sequence[str],
    seeds: Sequence[int],
    out_dir: str | Path,
    overrides: Mapping[str, Any] | None = None,
    config: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the demo per ``(world, seed)`` in turn; ``{"worlds": {world: {"seeds": {seed:
    metrics}, "mean": ..., "worst": ...}}, "overrides": ...}``."""
    from wvn.config import load_config
    from wvn.sim.demo import run_demo

    cfg = load_config(config, dict(overrides or {}))
    result: dict[str, Any] = {"overrides": dict(overrides or {}), "worlds": {}}
    for world in worlds:
        per_seed: dict[int, dict[str, Any]] = {}
        for seed in seeds:
            out = Path(out_dir) / f"{world}_s{seed}"
            per_seed[seed] = run_demo(cfg, world=world, seed=seed, out_dir=out, progress=progress)
        agg = aggregate([row_of(m) for m in per_seed.values()])
        result["worlds"][world] = {"seeds": per_seed, **agg}
        print(format_table(world, per_seed), flush=True)
    return result


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line arguments (see the module's docstring)."""
    p = argparse.ArgumentParser(
        prog="python -m wvn.eval.worlds", description=__doc__.split("\n")[0]
    )
    p.add_argument("--world", nargs="+", choices=WORLDS, default=list(WORLDS), help="worlds")
    p.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=list(REPORT_SEEDS),
        help=f"world seeds (default: the report seeds {list(REPORT_SEEDS)}; tune on "
        f"{ {w: list(s) for w, s in TUNING_SEEDS.items()} })",
    )
    p.add_argument("--out", default="out/worlds", help="output folder (one subfolder per run)")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration file")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--json", type=Path, default=None, help="write every metric here")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    from wvn.cli import parse_overrides

    args = parse_args(argv)
    result = run_worlds(
        args.world,
        args.seeds,
        args.out,
        parse_overrides(args.set),
        args.config,
        progress=not args.quiet,
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
