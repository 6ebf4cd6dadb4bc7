"""``wvn bench`` end to end on a tiny configuration (the real run takes ~2 minutes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wvn.errors import ConfigError, InputError
from wvn.eval.bench import BENCH_STAGES, MISSION_NODES, TARGETS, run_bench

TINY = {
    "backbone": {"input_size": [64, 64]},
    "segmentation": {"n_segments": 20},
    "graph": {"n_sup": 10},
    "learning": {"max_steps_per_second": 50.0},
}


def test_bench_writes_every_key_and_the_table(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench.json"
    result = run_bench(
        backbone="classical",
        frames=10,
        json_path=out,
        presets=("realtime",),
        overrides=TINY,
        rate_hz=50.0,
        progress=True,
    )
    err = capsys.readouterr().err
    assert "wvn bench: 100%" in err and f"{len(BENCH_STAGES)}/{len(BENCH_STAGES)}" in err
    assert all(f"realtime: {stage}" in err for stage in BENCH_STAGES)
    saved = json.loads(out.read_text())
    assert saved["markdown"] == result["markdown"]
    for key in (
        "backbone_ms",
        "step_ms",
        "step_hz",
        "overhead_ratio",
        "learn_steps_per_s",
        "step_hz_while_learning",
        "learn_steps_per_s_while_inferring",
        "mission_mb_7000_nodes",
        "graph_interaction_ms",
        "segmentation_ms",
        "pooling_ms",
        "heads_ms",
        "learn_step_ms",
        "decode_resize_ms",
    ):
        assert isinstance(saved[key], float) and saved[key] >= 0.0, key
    assert saved["preset_input_size"] == [64, 64]
    assert saved["mission_nodes_per_frame"] == 1.0  # the worst case: a node every frame
    assert saved["step_hz"] == pytest.approx(1e3 / saved["step_ms"], rel=0.5)
    assert saved["overhead_ratio"] == pytest.approx(
        (saved["step_ms"] - saved["backbone_ms"]) / saved["backbone_ms"]
    )
    # 7000 nodes of 20 segments x 54 fp16 features: at least the features, at most 4x them
    floor = MISSION_NODES * saved["n_segments"] * 54 * 2 / 2**20
    assert floor < saved["mission_mb_7000_nodes"] < 4 * floor + 30
    assert 10.0 <= saved["learn_steps_per_s"] <= 55.0  # throttled at 50 steps/s
    paced = saved["paced"]
    assert paced["rate_hz"] == 50.0 and paced["step_hz"] <= 50.0 + 1e-9
    assert paced["graph_interactions_per_node"] > 0.0
    assert saved["inference_cpu_ms"] > 0.0 and saved["step_cpu_ms"] > 0.0
    assert saved["path_overhead_ratio"] == pytest.approx(
        (saved["step_ms"] - saved["backbone_in_step_ms"]) / saved["backbone_in_step_ms"]
    )
    assert set(saved["targets"]) == set(TARGETS)
    assert all(isinstance(t["met"], bool) for t in saved["targets"].values())
    m = saved["machine"]
    assert m["torch"] and m["logical_cpus"] >= 1 and m["torch_threads"] == 1
    table = saved["markdown"].splitlines()
    assert table[0].startswith("| stage") and "realtime 64x64" in table[0]
    assert any(line.startswith("| backbone |") for line in table)
    assert any(line.startswith("| mission graph, 7000 nodes (MB) |") for line in table)


def test_bench_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="--backbone must be one of"):
        run_bench(backbone="resnet50")
    with pytest.raises(ConfigError, match="frames must be >= 10, got 3"):
        run_bench(frames=3)
    with pytest.raises(ConfigError, match="presets must be among"):
        run_bench(presets=("fast",))


def test_a_json_path_that_cannot_be_written_fails_before_measuring(tmp_path: Path, capsys) -> None:
    from wvn.cli import EXIT_ERROR, main

    (tmp_path / "file").write_text("")
    bad = str(tmp_path / "file" / "bench.json")
    for extra in ([], ["--runtime", "torch"]):
        args = ["bench", "--backbone", "classical", "--frames", "10", "--json", bad, *extra]
        assert main(args) == EXIT_ERROR
        captured = capsys.readouterr()
        assert f"cannot create --json {bad}" in captured.err and "is not a folder" in captured.err
        assert "wvn bench:" not in captured.err and captured.out == ""  # no stage was run
    with pytest.raises(InputError, match="is a folder, not a file"):
        run_bench(backbone="classical", frames=10, json_path=tmp_path)


def test_wvn_bench_quiet_prints_only_the_table(tmp_path: Path, capsys) -> None:
    """``wvn bench --quiet``: no progress on stderr; the table on stdout, every number in --json."""
    from wvn.cli import main

    out = tmp_path / "bench.json"
    rc = main(["bench", "--backbone", "classical", "--frames", "10", "--quiet", "--json", str(out)])
    captured = capsys.readouterr()
    assert rc == 0
    assert captured.err == ""
    saved = json.loads(out.read_text())
    assert captured.out.strip() == saved["markdown"].strip()
    assert captured.out.startswith("| stage") and "realtime 224x224" in captured.out
