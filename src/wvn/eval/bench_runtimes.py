"""``wvn bench --runtime R [R ...]``: the backbone runtimes side by side on the same frames.

For each preset and each runtime (``backbone.runtime``), a pipeline is built (the same weights:
random ones are seeded) and measured like the main benchmark's loop: the backbone alone (mean
ms, the runtimes interleaved call by call on the same resized frames, so a machine whose speed
drifts slows all alike), the whole step ``add_image`` back to back with no learner and with the
background learner training (mean ms and frames/s), the overhead ratio ``(step_ms -
backbone_ms) / backbone_ms``, the backbone's speed-up over torch, and the largest absolute
difference of its dense features from torch's on the frames. ``ran_as`` is the runtime that
actually ran (torch where export, loading or the start check failed, see
:mod:`wvn.features.backbones.runtime`).
"""

from __future__ import annotations

import gc
import json
import os
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import PRESETS, load_config_dict, merge_dicts
from wvn.errors import ConfigError
from wvn.eval.bench import (
    _BENCH_PRESETS,
    _backbone_overrides,
    _build_pipeline,
    _decode,
    _drive,
    _frames,
    _machine,
    _Robot,
    _stage_bar,
    _sync,
    _with_and_without_learner,
)
from wvn.features.backbones import check_device
from wvn.features.extractor import FeatureExtractor, resize_image
from wvn.paths import check_output_file
from wvn.pipeline import WVNPipeline

__all__ = ["RUNTIMES", "RUNTIME_STAGES", "run_runtime_bench"]

RUNTIMES: tuple[str, ...] = ("torch", "onnxruntime", "openvino", "tensorrt", "auto")
"""The values of ``backbone.runtime``."""
RUNTIME_STAGES = ("build", "backbone", "loop")
"""The phases of one preset's comparison, as the progress bar names them."""


def _check_runtimes(runtimes: Sequence[str]) -> None:
    if not runtimes or any(r not in RUNTIMES for r in runtimes):
        raise ConfigError(f"--runtime must be among {list(RUNTIMES)}, got {list(runtimes)}")


def _pipelines(
    data: dict[str, Any], runtimes: Sequence[str], random_init: bool
) -> dict[str, WVNPipeline]:
    """One pipeline per runtime, from the configuration mapping ``data``."""
    return {
        rt: _build_pipeline(
            load_config_dict(merge_dicts(data, {"backbone": {"runtime": rt}})), random_init
        )
        for rt in runtimes
    }


def _backbone_ms(
    extractors: dict[str, FeatureExtractor], smalls: list[NDArray[np.uint8]], frames: int
) -> dict[str, float]:
    """Mean backbone ms per runtime, the runtimes interleaved call by call."""
    samples: dict[str, list[float]] = {rt: [] for rt in extractors}
    for ex in extractors.values():  # warm-up
        ex.dense(smalls[0])
        ex.dense(smalls[-1])
    for i in range(frames):
        for rt, ex in extractors.items():
            t0 = time.perf_counter()
            ex.dense(smalls[i % len(smalls)])
            _sync(ex.backbone_cfg.device)
            samples[rt].append((time.perf_counter() - t0) * 1e3)
    return {rt: statistics.mean(s) for rt, s in samples.items()}


def _feature_diff(
    extractors: dict[str, FeatureExtractor], smalls: list[NDArray[np.uint8]]
) -> dict[str, float]:
    """Largest abs difference of each runtime's dense features from the first one's (torch)."""
    ref_ex = next(iter(extractors.values()))
    refs = [ref_ex.dense(s) for s in smalls[:8]]
    return {
        rt: max(float((ex.dense(s) - r).abs().max()) for s, r in zip(smalls, refs, strict=False))
        for rt, ex in extractors.items()
    }


def _loop(pipe: WVNPipeline, rgbs: list[NDArray[np.uint8]], frames: int) -> dict[str, float]:
    """Warm up, then the step back to back with no learner and with it training."""
    robot = _Robot(1.02 * pipe.cfg.graph.d_mis)
    _drive(pipe, robot, rgbs[: min(20, len(rgbs))])
    pipe.train(20)
    _drive(pipe, robot, rgbs[:5])
    feed = [rgbs[i % len(rgbs)] for i in range(frames)]
    res = _with_and_without_learner(pipe, robot, feed, None)
    keys = ("step_ms", "step_hz", "step_ms_while_learning", "step_hz_while_learning")
    out = {k: float(res[k]) for k in keys}
    out["learn_steps_per_s_while_inferring"] = float(res["learn_steps_per_s_while_inferring"])
    return out


def _compare(
    data: dict[str, Any],
    runtimes: Sequence[str],
    jpegs: list[bytes],
    frames: int,
    random_init: bool,
    stage: Any,
) -> dict[str, Any]:
    """The runtimes of one configuration side by side (rows keyed by runtime)."""
    stage(RUNTIME_STAGES[0])
    pipes = _pipelines(data, runtimes, random_init)
    size = next(iter(pipes.values())).cfg.backbone.input_size
    rgbs = [_decode(j) for j in jpegs]
    smalls = [resize_image(r, size) for r in rgbs]
    extractors = {rt: p.extractor for rt, p in pipes.items()}
    stage(RUNTIME_STAGES[1])
    backbone = _backbone_ms(extractors, smalls, frames)
    diffs = _feature_diff(extractors, smalls)
    stage(RUNTIME_STAGES[2])
    rows: dict[str, dict[str, Any]] = {}
    for rt, pipe in pipes.items():
        row: dict[str, Any] = {"ran_as": pipe.extractor.backbone.runtime}
        row.update(_loop(pipe, rgbs, frames))
        row["backbone_ms"] = backbone[rt]
        row["overhead_ratio"] = (row["step_ms"] - backbone[rt]) / backbone[rt]
        row["max_abs_diff_vs_first"] = diffs[rt]
        rows[rt] = row
    first = rows[runtimes[0]]
    for row in rows.values():
        row["backbone_speedup_vs_first"] = first["backbone_ms"] / row["backbone_ms"]
    del pipes, extractors
    gc.collect()
    return {"preset_input_size": list(size), "runtimes": rows}


_COLUMNS: list[tuple[str, str, str]] = [
    ("backbone ms", "backbone_ms", "{:.1f}"),
    ("backbone speed-up", "backbone_speedup_vs_first", "{:.2f}x"),
    ("step ms, no learner", "step_ms", "{:.1f}"),
    ("step Hz, no learner", "step_hz", "{:.1f}"),
    ("step ms, learner training", "step_ms_while_learning", "{:.1f}"),
    ("step Hz, learner training", "step_hz_while_learning", "{:.1f}"),
    ("learn steps/s beside inference", "learn_steps_per_s_while_inferring", "{:.0f}"),
    ("overhead ratio", "overhead_ratio", "{:.3f}"),
    ("max abs diff vs first", "max_abs_diff_vs_first", "{:.1e}"),
]


def _markdown(result: dict[str, Any]) -> str:
    """One table per preset, a row per runtime; then the machine."""
    lines: list[str] = []
    head = " | ".join(c for c, _, _ in _COLUMNS)
    for name in result["presets"]:
        r = result[name]
        lines += [
            f"{name} {'x'.join(map(str, r['preset_input_size']))}:",
            "",
            f"| runtime (ran as) | {head} |",
            "|---|" + "---:|" * len(_COLUMNS),
        ]
        for rt, row in r["runtimes"].items():
            vals = " | ".join(fmt.format(row[key]) for _, key, fmt in _COLUMNS)
            lines.append(f"| {rt} ({row['ran_as']}) | {vals} |")
        lines.append("")
    m = result["machine"]
    lines.append(
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs; torch {m['torch']}; backbone "
        f"{result['backbone']} on {result['device']}; at start: 1-min load average "
        f"{m.get('load_average_1min_start')}, two-thread speedup {m.get('two_thread_speedup')}."
    )
    return "\n".join(lines)


def run_runtime_bench(
    runtimes: Sequence[str],
    device: str = "cpu",
    backbone: str = "efficientnet_lite0",
    frames: int = 30,
    json_path: str | Path | None = None,
    presets: Sequence[str] = _BENCH_PRESETS,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Compare backbone runtimes side by side for each preset (see the module docstring).

    The first runtime is the reference of the speed-up and feature difference (put ``torch``
    first). Returns ``{preset: {"preset_input_size", "runtimes": {runtime: row}}}`` plus
    ``presets``, ``machine``, ``backbone``, ``device`` and ``markdown``.

    Raises:
        InputError: ``json_path`` is a folder or cannot be written.
        ConfigError: an unknown runtime, backbone or preset, ``frames < 10``, or a device torch
            cannot use here.
    """
    _check_runtimes(runtimes)
    if frames < 10:
        raise ConfigError(f"frames must be >= 10, got {frames}")
    if not presets or any(p not in PRESETS for p in presets):
        raise ConfigError(f"presets must be among {sorted(PRESETS)}, got {list(presets)}")
    check_device(device)
    json_file = None if json_path is None else check_output_file(json_path, "--json")
    bb, random_init = _backbone_overrides(backbone, device)
    out: dict[str, Any] = {"presets": list(presets), "machine": _machine()}
    jpegs = _frames(min(frames, 40))
    bar = _stage_bar(len(presets), progress)
    bar.total = len(presets) * len(RUNTIME_STAGES)  # its stages, not the main benchmark's
    for name in presets:
        data = merge_dicts(merge_dicts(PRESETS[name], {"backbone": bb}), overrides or {})

        def stage(what: str, preset: str = name) -> None:
            bar.set_postfix_str(f"{preset}: {what}")
            bar.update(1)

        out[name] = _compare(data, list(runtimes), jpegs, frames, random_init, stage)
    bar.close()
    if hasattr(os, "getloadavg"):
        out["machine"]["load_average_1min_end"] = round(os.getloadavg()[0], 2)
    out.update(backbone=backbone, device=device)
    out["markdown"] = _markdown(out)
    if json_file is not None:
        json_file.parent.mkdir(parents=True, exist_ok=True)
        json_file.write_text(json.dumps(out, indent=2))
    return out
