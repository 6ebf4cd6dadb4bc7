"""Threshold rules in a world: one demonstration, then every rule read off the same mission nodes.

Runs the demonstration of ``wvn demo`` (same world, seed and configuration), then computes the
threshold of each candidate rule from the final model's scores on *all* mission nodes and scores
it on the held-out views, beside the pipeline's own threshold and the best threshold for the
views (an oracle). A study tool for choosing a rule on tuning seeds; it prints one JSON line.

    python benchmarks/threshold_study_worlds.py --world hilly --seed 0 --set demo.mud_entry=0.5
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

import numpy as np
import torch
from sklearn.metrics import roc_curve

from wvn.cli import parse_overrides
from wvn.config import WVNConfig, load_config
from wvn.eval.metrics import best_threshold_accuracy
from wvn.learning.threshold import log_odds_midpoint, threshold_at_fpr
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
from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN
from wvn.sim.worlds import build_world

Rule = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], float]


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(p, 1e-6, 1 - 1e-6)
    return np.log(q / (1 - q))


def _sig(z: float) -> float:
    return float(1 / (1 + np.exp(-z)))


def youden(s: np.ndarray, y: np.ndarray) -> float:
    fpr, tpr, thr = roc_curve(y, s)
    return float(thr[int(np.argmax(tpr - fpr))])


def otsu_logodds(s: np.ndarray) -> float:
    z = np.sort(_logit(s))
    best, arg = -1.0, 0.0
    for c in np.quantile(z, np.linspace(0.02, 0.98, 97)):
        a, b = z[z < c], z[z >= c]
        if a.size and b.size:
            v = a.size * b.size * (a.mean() - b.mean()) ** 2
            if v > best:
                best, arg = v, c
    return _sig(float(arg))


def rules() -> dict[str, Rule]:
    """name -> f(scores, labels, confidence, positive) -> threshold."""

    def neg_all(s, lab, c, pos):
        return s[~pos]

    def neg_lowc(s, lab, c, pos):
        return s[(~pos) & (c < 0.5)]

    return {
        "midpoint_all": lambda s, lab, c, pos: log_odds_midpoint(s[pos], neg_all(s, lab, c, pos)),
        "midpoint_weighted": lambda s, lab, c, pos: log_odds_midpoint(
            s[pos], s[~pos], np.where(lab[~pos] == 0, 1.0 - c[~pos], 1.0)
        ),
        "midpoint_lowconf": lambda s, lab, c, pos: log_odds_midpoint(
            s[pos], neg_lowc(s, lab, c, pos)
        ),
        "midpoint_q10pos_all": lambda s, lab, c, pos: _sig(
            0.5 * (np.quantile(_logit(s[pos]), 0.1) + np.median(_logit(neg_all(s, lab, c, pos))))
        ),
        "roc_fpr15_lowconf": lambda s, lab, c, pos: threshold_at_fpr(
            np.concatenate([s[pos], neg_lowc(s, lab, c, pos)]),
            np.r_[np.ones(pos.sum()), np.zeros(((~pos) & (c < 0.5)).sum())].astype(int),
            0.15,
        ),
        "youden_lowconf": lambda s, lab, c, pos: youden(
            np.concatenate([s[pos], neg_lowc(s, lab, c, pos)]),
            np.r_[np.ones(pos.sum()), np.zeros(((~pos) & (c < 0.5)).sum())].astype(int),
        ),
        "youden_all": lambda s, lab, c, pos: youden(s, pos.astype(int)),
        "elkan_noto": lambda s, lab, c, pos: 0.5 * float(s[pos].mean()),
        "otsu_logodds": lambda s, lab, c, pos: otsu_logodds(s),
        "pos_q05": lambda s, lab, c, pos: float(np.quantile(s[pos], 0.05)),
        "pos_q20": lambda s, lab, c, pos: float(np.quantile(s[pos], 0.2)),
        "fixed_0.5": lambda s, lab, c, pos: 0.5,
        # negatives measured by the robot: supervised segments where it was slowed (label < 0.5)
        "slowed_fpr05": lambda s, lab, c, pos: _slowed_fpr(s, lab, pos, 0.05),
        "slowed_fpr15": lambda s, lab, c, pos: _slowed_fpr(s, lab, pos, 0.15),
        "midpoint_slowed": lambda s, lab, c, pos: log_odds_midpoint(
            s[pos], s[(lab != 0) & (lab < 0.5)]
        ),
    }


def _slowed_fpr(s: np.ndarray, lab: np.ndarray, pos: np.ndarray, fpr: float) -> float:
    slowed = (lab != 0) & (lab < 0.5) & ~pos
    keep = pos | slowed
    return threshold_at_fpr(s[keep], pos[keep].astype(int), fpr)


def mission_scores(pipe: WVNPipeline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nodes = [n for n in pipe.mission_graph.nodes() if n.supervised]
    feats = torch.cat([n.features.float() for n in nodes])
    labels = np.concatenate([n.labels for n in nodes])
    out = pipe.learner.predict(pipe.extractor.normalize(feats))
    return (
        out.traversability.float().numpy().astype(np.float64),
        labels.astype(np.float64),
        out.confidence.float().numpy().astype(np.float64),
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", default="hilly")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument(
        "--save",
        help="also write the scores to this .npz (mission s, lab, c; views vs, vc, vy, vk)",
    )
    args = ap.parse_args()
    cfg = load_config(None, parse_overrides(args.set)) if args.set else WVNConfig()
    cfg = demo_config(cfg, args.world, args.seed)
    wld = build_world(cfg.sim.world, cfg.sim.seed, cfg.sim)
    sim = Simulator(wld, cfg)
    pipe = WVNPipeline(cfg)
    evaluate = _Evaluator(pipe, _held_out(sim, wld, pipe), 0)
    _demonstrate(sim, pipe, demonstration_operator(wld, cfg), evaluate, progress=False)
    sim.close()
    s, lab, c = mission_scores(pipe)
    preds = [
        pipe.learner.predict(pipe.extractor.normalize(v.extracted.features)) for v in evaluate.views
    ]
    travs = [
        to_pixels(p.traversability.float().numpy(), v.extracted.segments, v.gt.shape)
        for p, v in zip(preds, evaluate.views, strict=True)
    ]
    confs = [
        to_pixels(p.confidence.float().numpy(), v.extracted.segments, v.gt.shape)
        for p, v in zip(preds, evaluate.views, strict=True)
    ]
    known = [v.gt != GT_UNKNOWN for v in evaluate.views]
    vs = np.concatenate([t[k] for t, k in zip(travs, known, strict=True)])
    vc = np.concatenate([c[k] for c, k in zip(confs, known, strict=True)])
    vk = np.concatenate([v.classes[k] for v, k in zip(evaluate.views, known, strict=True)])
    vy = np.concatenate(
        [v.gt[k] == GT_TRAVERSABLE for v, k in zip(evaluate.views, known, strict=True)]
    )
    if args.save:
        np.savez_compressed(args.save, s=s, lab=lab, c=c, vs=vs, vc=vc, vy=vy, vk=vk)
    best, best_thr = best_threshold_accuracy(vs, vy)
    result: dict[str, object] = {
        "world": args.world,
        "seed": args.seed,
        "set": args.set,
        "steps": pipe.learner.steps,
        "oracle": [round(best, 4), round(best_thr, 4)],
        "pipeline": [
            round(float(((vs >= pipe.learner.threshold) == vy).mean()), 4),
            round(pipe.learner.threshold, 4),
        ],
    }
    for pl in (0.0, 0.5):
        pos = (lab != 0) & (lab >= pl)
        for name, rule in rules().items():
            try:
                thr = float(rule(s, lab, c, pos))
            except Exception as e:
                result[f"{name}@{pl}"] = str(e)[:60]
                continue
            result[f"{name}@{pl}"] = [round(float(((vs >= thr) == vy).mean()), 4), round(thr, 4)]
    print(json.dumps(result))


if __name__ == "__main__":
    main()
