"""Learning variants in a world on one demonstration's mission nodes, retrained from scratch.

Runs the demonstration of ``wvn demo`` once (same world, seed and ``--set`` configuration), then
trains a fresh learner per variant (``--variant "key=value key=value"``, learning options only:
the features stay those of the demonstration) on the frozen mission graph for as many steps as
the demonstration took, and scores each on the held-out views: accuracy at its own threshold,
at the best threshold (an oracle), AUROC and the share of each class predicted traversable.
The ``online`` row is the demonstration's own learner, which learned while the graph grew; the
``retrain`` rows see the whole graph from the first step, so they are a proxy for choosing
learning options on tuning seeds, to be confirmed with ``wvn demo``. Prints one JSON line.

    python benchmarks/retrain_study_worlds.py --world hilly --seed 1 \\
        --variant "" --variant "learning.slowed_weight=10"
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from wvn.cli import parse_overrides
from wvn.config import WVNConfig, load_config
from wvn.eval.metrics import auroc, best_threshold_accuracy
from wvn.learning.learner import Learner
from wvn.pipeline import WVNPipeline
from wvn.sim.demo import (
    _demonstrate,
    _Evaluator,
    _held_out,
    demo_config,
    demonstration_operator,
    to_pixels,
)
from wvn.sim.simulator import Simulator
from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN, TerrainClass
from wvn.sim.worlds import build_world

CLASSES = ("DIRT_PATH", "SHORT_GRASS", "TALL_GRASS", "MUD", "WATER", "BUSH", "ROCK", "TREE")


def _config(sets: list[str], world: str, seed: int) -> WVNConfig:
    cfg = load_config(None, parse_overrides(sets)) if sets else WVNConfig()
    return demo_config(cfg, world, seed)


def _scores(learner: Learner, pipe: WVNPipeline, evaluate: _Evaluator) -> dict[str, Any]:
    """Scores of ``learner`` on the held-out views (pixels pooled over views)."""
    s, y, k = [], [], []
    for v in evaluate.views:
        out = learner.predict(pipe.extractor.normalize(v.extracted.features))
        trav = to_pixels(out.traversability.float().numpy(), v.extracted.segments, v.gt.shape)
        known = v.gt != GT_UNKNOWN
        s.append(trav[known])
        y.append(v.gt[known] == GT_TRAVERSABLE)
        k.append(v.classes[known])
    vs, vy, vk = np.concatenate(s), np.concatenate(y), np.concatenate(k)
    thr = float(learner.threshold)
    best, best_thr = best_threshold_accuracy(vs, vy)
    row: dict[str, Any] = {
        "acc": round(float(((vs >= thr) == vy).mean()), 4),
        "oracle": round(float(best), 4),
        "auroc": round(float(auroc(vs, vy)), 4),
        "thr": round(thr, 3),
        "oracle_thr": round(float(best_thr), 3),
    }
    for name in CLASSES:
        m = vk == int(TerrainClass[name])
        if m.any():
            row[name.lower()] = round(float((vs[m] >= thr).mean()), 3)
    return row


def _supervision(pipe: WVNPipeline) -> dict[str, Any]:
    labels = np.concatenate([n.labels for n in pipe.mission_graph.nodes()])
    sup = labels != 0
    return {
        "segments": int(labels.size),
        "supervised": int(sup.sum()),
        "slowed": int((sup & (labels < 0.5)).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="hilly")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="configuration of the demo")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        help='space-separated learning overrides of one retrained variant ("" = the same)',
    )
    args = ap.parse_args()
    cfg = _config(args.set, args.world, args.seed)
    wld = build_world(cfg.sim.world, cfg.sim.seed, cfg.sim)
    sim = Simulator(wld, cfg)
    pipe = WVNPipeline(cfg)
    evaluate = _Evaluator(pipe, _held_out(sim, wld, pipe), 0)
    _demonstrate(sim, pipe, demonstration_operator(wld, cfg), evaluate, progress=False)
    sim.close()
    steps = pipe.learner.steps
    result: dict[str, Any] = {
        "world": args.world,
        "seed": args.seed,
        "set": args.set,
        "steps": steps,
        "supervision": _supervision(pipe),
        "online": _scores(pipe.learner, pipe, evaluate),
    }
    for variant in args.variant:
        vcfg = _config(args.set + variant.split(), args.world, args.seed)
        learner = Learner(vcfg, pipe.extractor.feature_dim, pipe._batch_source)
        for _ in range(steps):
            learner.step()
        result[f"retrain[{variant}]"] = _scores(learner, pipe, evaluate)
        print(json.dumps({variant: result[f"retrain[{variant}]"]}), flush=True)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
