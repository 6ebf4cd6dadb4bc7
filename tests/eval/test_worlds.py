"""The worlds table: aggregation and formatting on fabricated metrics, the command line's
arguments, and one run with run_demo stubbed out (no simulation)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from wvn.cli import parse_overrides
from wvn.errors import ConfigError
from wvn.eval import worlds
from wvn.eval.worlds import (
    REPORT_SEEDS,
    SPENT_SEEDS,
    TUNING_SEEDS,
    aggregate,
    format_table,
    parse_args,
    row_of,
)


def fake(acc: float, tall: float | None = 0.9, mud: float = 0.2) -> dict[str, Any]:
    per_class: dict[str, Any] = {"mud": {"traversable_rate": mud, "fraction": 0.1}}
    if tall is not None:
        per_class["tall_grass"] = {"traversable_rate": tall, "fraction": 0.2}
    return {
        "pixel_accuracy": acc,
        "horizon_baseline_accuracy": 0.8,
        "pixel_accuracy_best_threshold": acc + 0.01,
        "auroc": 0.9,
        "auroc_lower_half": None,
        "per_class": per_class,
    }


def test_report_and_tuning_seeds_are_disjoint() -> None:
    assert REPORT_SEEDS == (120, 121, 122, 123, 124)  # fixed in docs/QUALITY.md before any was run
    assert set(TUNING_SEEDS) == {"hilly", "forest", "grass-lake"}
    for seeds in TUNING_SEEDS.values():
        assert not set(seeds) & (set(REPORT_SEEDS) | set(SPENT_SEEDS))
    assert not set(SPENT_SEEDS) & set(REPORT_SEEDS)


def test_rows_and_aggregates() -> None:
    r = row_of(fake(0.85, tall=None, mud=0.3))
    assert r["pixel_accuracy"] == 0.85 and r["auroc_lower_half"] is None
    assert r["tall_grass"] is None and r["mud"] == 0.3 and r["water"] is None
    agg = aggregate([row_of(fake(0.8, 0.9, 0.1)), row_of(fake(0.9, 0.7, 0.3))])
    assert agg["mean"]["pixel_accuracy"] == pytest.approx(0.85)
    assert agg["worst"]["pixel_accuracy"] == pytest.approx(0.8)
    assert agg["worst"]["tall_grass"] == pytest.approx(0.7)  # higher is better: min
    assert agg["worst"]["mud"] == pytest.approx(0.3)  # lower is better: max
    assert agg["mean"]["auroc_lower_half"] is None and agg["worst"]["water"] is None


def test_table_has_a_row_per_seed_then_mean_and_worst() -> None:
    table = format_table("hilly", {1: fake(0.8), 2: fake(0.9)})
    lines = table.splitlines()
    assert lines[0].startswith("| world | seed | acc |") and len(lines) == 6
    assert lines[2].startswith("| hilly | 1 | 0.800 |")
    assert "**mean** | 0.850" in lines[4] and "worst | 0.800" in lines[5]
    assert lines[2].count("|") == lines[0].count("|")
    assert len(format_table("forest", {0: fake(0.8)}).splitlines()) == 3  # one seed: no aggregate


def test_arguments_default_to_the_report_seeds() -> None:
    a = parse_args([])
    assert a.seeds == list(REPORT_SEEDS) and a.world == ["hilly", "forest", "grass-lake"]
    a = parse_args(["--world", "hilly", "--seeds", "1", "2", "--set", "sim.mud_damping=9"])
    assert a.world == ["hilly"] and a.seeds == [1, 2] and a.set == ["sim.mud_damping=9"]
    with pytest.raises(SystemExit):
        parse_args(["--world", "moon"])
    assert parse_overrides(["sim.mud_damping=9", "demo.detour_kinds=[mud]"]) == {
        "sim": {"mud_damping": 9},
        "demo": {"detour_kinds": ["mud"]},
    }
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        parse_overrides(["sim.mud_damping"])


def test_main_runs_each_world_and_seed_in_turn(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calls: list[tuple[str, int, float]] = []

    def run_demo(cfg: Any, world: str, seed: int, out_dir: Path, progress: bool) -> dict:
        calls.append((world, seed, cfg.sim.mud_damping))
        return fake(0.8 + 0.01 * seed)

    import wvn.sim.demo

    monkeypatch.setattr(wvn.sim.demo, "run_demo", run_demo)
    out = tmp_path / "w.json"
    argv = ["--world", "hilly", "forest", "--seeds", "1", "2", "--quiet", "--json", str(out)]
    assert worlds.main([*argv, "--out", str(tmp_path), "--set", "sim.mud_damping=9"]) == 0
    assert calls == [("hilly", 1, 9.0), ("hilly", 2, 9.0), ("forest", 1, 9.0), ("forest", 2, 9.0)]
    printed = capsys.readouterr().out
    assert "| hilly | 2 | 0.820 |" in printed and "| forest | **mean** | 0.815 |" in printed
    data = json.loads(out.read_text())
    assert data["worlds"]["hilly"]["mean"]["pixel_accuracy"] == pytest.approx(0.815)
    assert data["worlds"]["forest"]["seeds"]["2"]["pixel_accuracy"] == pytest.approx(0.82)
    assert data["overrides"] == {"sim": {"mud_damping": 9}}
