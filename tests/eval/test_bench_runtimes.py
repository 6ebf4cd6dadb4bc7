"""``wvn bench --runtime``: the backbone runtimes side by side, on a tiny configuration."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wvn.cli import build_parser
from wvn.errors import ConfigError
from wvn.eval.bench_runtimes import RUNTIME_STAGES, run_runtime_bench

TINY = {
    "backbone": {"input_size": [64, 64]},
    "segmentation": {"n_segments": 20},
    "graph": {"n_sup": 10},
    "learning": {"max_steps_per_second": 50.0},
}


def test_runtimes_side_by_side(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("onnxruntime")
    over = {**TINY, "backbone": {**TINY["backbone"], "runtime_cache_dir": str(tmp_path / "c")}}
    out = tmp_path / "rt.json"
    result = run_runtime_bench(
        ["torch", "onnxruntime"],
        frames=10,
        json_path=out,
        presets=("realtime",),
        overrides=over,
        progress=True,
    )
    err = capsys.readouterr().err
    assert all(f"realtime: {stage}" in err for stage in RUNTIME_STAGES)
    rows = result["realtime"]["runtimes"]
    assert list(rows) == ["torch", "onnxruntime"]
    assert rows["torch"]["ran_as"] == "torch" and rows["onnxruntime"]["ran_as"] == "onnxruntime"
    assert rows["torch"]["backbone_speedup_vs_first"] == 1.0
    assert rows["torch"]["max_abs_diff_vs_first"] == 0.0
    assert 0 < rows["onnxruntime"]["max_abs_diff_vs_first"] <= 2e-4
    for row in rows.values():
        for key in ("backbone_ms", "step_ms", "step_hz_while_learning"):
            assert row[key] > 0, key
        # step and backbone are timed in separate loops: on a loaded machine the step can come
        # out faster than the backbone alone, so only the ratio's definition is checked here
        ratio = (row["step_ms"] - row["backbone_ms"]) / row["backbone_ms"]
        assert row["overhead_ratio"] == pytest.approx(ratio)
    assert "| onnxruntime (onnxruntime) |" in result["markdown"]
    assert json.loads(out.read_text())["markdown"] == result["markdown"]


def test_runtime_bench_rejects_bad_arguments() -> None:
    with pytest.raises(ConfigError, match="--runtime"):
        run_runtime_bench(["tflite"])
    with pytest.raises(ConfigError, match="--runtime"):
        run_runtime_bench([])
    with pytest.raises(ConfigError, match="frames"):
        run_runtime_bench(["torch"], frames=3)


def test_cli_parses_runtime_list() -> None:
    args = build_parser().parse_args(["bench", "--runtime", "torch", "openvino"])
    assert args.runtime == ["torch", "openvino"]
    assert build_parser().parse_args(["bench"]).runtime is None
