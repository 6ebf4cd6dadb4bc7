"""The offline path on real frames: RUGD images with a given supervision image ``S``.

``python -m wvn.eval.rugd_offline`` runs the leave-one-sequence-out protocol of
:mod:`wvn.eval.offline` (train on six sequences, test on the seventh, every fold, seeds 0-2):
the protocol every choice is measured with (docs/QUALITY.md). ``--protocol fixed-split`` runs the
older split below, kept for comparison; it tests on later frames of sequences seen in training,
so it flatters the model.

Fixed split (``--protocol fixed-split``):

- the 12 RUGD frames of ``shared/data/rugd``; train on 8, test on 4 (the fixed split of
  :mod:`wvn.eval.feature_study`: each test frame is a later frame of a sequence seen in training);
- ``S`` of a training frame = its traversable ground truth (:func:`wvn.io.rugd.traversable_mask`)
  inside a bottom-centre trapezoid (:func:`wvn.eval.feature_study.path_trapezoid`): the robot's
  path ahead. It enters the mission graph through :meth:`WVNPipeline.add_labelled_image`, the same
  path online supervision takes: per-segment mean of ``S`` over touched pixels, others 0;
- up to ``steps`` learning steps of the full method (confidence-weighted loss, adaptive
  threshold; ``learning.max_epochs`` may stop it earlier: ``learning_steps`` is what it took);
- metrics on the test frames, void pixels excluded: pixel accuracy of the thresholded mask over
  whole frames (the paper's metric), pixel accuracy and AUROC of the traversability score over the
  lower half of each frame (where ground and obstacles mix), and, for scale, the best fixed
  horizon line chosen on the training frames.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from wvn.config import WVNConfig, load_config_dict, merge_dicts
from wvn.eval.feature_study import TEST_FRAMES, TRAIN_FRAMES, path_trapezoid
from wvn.eval.metrics import auroc, pixel_accuracy
from wvn.eval.visualize import overlay_panel, write_png
from wvn.io.rugd import RugdDataset, traversable_mask, valid_mask
from wvn.pipeline import WVNPipeline

__all__ = ["best_horizon_row", "run_rugd_offline"]


def best_horizon_row(gts: list[NDArray[np.bool_]], valids: list[NDArray[np.bool_]]) -> float:
    """The fraction of the image height below which "traversable" scores best on ``gts``."""
    fractions = np.linspace(0.0, 1.0, 101)
    scores = []
    for f in fractions:
        acc = []
        for gt, valid in zip(gts, valids, strict=True):
            pred = np.zeros_like(gt)
            pred[round(f * gt.shape[0]) :] = True
            acc.append(pixel_accuracy(pred, gt, valid))
        scores.append(np.mean(acc))
    return float(fractions[int(np.argmax(scores))])


def _mean(values: Iterable[float]) -> float:
    """Mean of per-frame scores."""
    return statistics.fmean(values)


def run_rugd_offline(
    root: str | Path,
    cfg: WVNConfig | None = None,
    steps: int = 200,
    out_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Train on :data:`TRAIN_FRAMES` with trapezoid supervision, evaluate on :data:`TEST_FRAMES`."""
    cfg = cfg or WVNConfig()
    ds = RugdDataset(root)
    pipe = WVNPipeline(cfg)
    t0 = time.perf_counter()
    train_gt, train_valid = [], []
    for name in TRAIN_FRAMES:
        sample = ds[name]
        h, w = sample.class_ids.shape
        gt = traversable_mask(sample.class_ids)
        S = (gt & path_trapezoid(h, w)).astype(np.float32)
        pipe.add_labelled_image(sample.image, S)
        train_gt.append(gt)
        train_valid.append(valid_mask(sample.class_ids))
    history = pipe.train(steps)
    horizon = best_horizon_row(train_gt, train_valid)
    per_frame: list[dict[str, Any]] = []
    lower_scores, lower_labels = [], []
    for name in TEST_FRAMES:
        sample = ds[name]
        gt = traversable_mask(sample.class_ids)
        valid = valid_mask(sample.class_ids)
        pred = pipe.predict(sample.image)
        h = gt.shape[0]
        lower = np.zeros_like(valid)
        lower[h // 2 :] = True
        horizon_pred = np.zeros_like(gt)
        horizon_pred[round(horizon * h) :] = True
        per_frame.append(
            {
                "frame": name,
                "pixel_accuracy": pixel_accuracy(pred.traversable, gt, valid),
                "pixel_accuracy_lower_half": pixel_accuracy(pred.traversable, gt, valid & lower),
                "horizon_baseline_accuracy": pixel_accuracy(horizon_pred, gt, valid),
            }
        )
        lower_scores.append(pred.traversability[valid & lower])
        lower_labels.append(gt[valid & lower])
        if out_dir is not None:
            gt_img = np.where(valid, gt.astype(np.uint8), 255).astype(np.uint8)
            panel = overlay_panel(
                sample.image, pred.traversability, pred.confidence, gt_img, pred.threshold
            )
            small = cv2.resize(panel, (panel.shape[1] // 2, panel.shape[0] // 2))
            write_png(Path(out_dir) / f"rugd_{name}.png", np.asarray(small, dtype=np.uint8))
    result: dict[str, Any] = {
        "backbone": cfg.backbone.name,
        "input_size": list(cfg.backbone.input_size),
        "steps": steps,
        "learning_steps": len(history),
        "threshold": float(pipe.learner.threshold),
        "pixel_accuracy": _mean(f["pixel_accuracy"] for f in per_frame),
        "pixel_accuracy_lower_half": _mean(f["pixel_accuracy_lower_half"] for f in per_frame),
        "auroc_lower_half": auroc(np.concatenate(lower_scores), np.concatenate(lower_labels)),
        "horizon_baseline_accuracy": _mean(f["horizon_baseline_accuracy"] for f in per_frame),
        "horizon_row_fraction": horizon,
        "frames": per_frame,
        "seconds": time.perf_counter() - t0,
    }
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "rugd_offline.json").write_text(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> int:
    # --help goes on to the chosen protocol's own parser
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], add_help=False)
    parser.add_argument(
        "--protocol",
        choices=["leave-sequence-out", "fixed-split"],
        default="leave-sequence-out",
        help="leave-sequence-out (default; python -m wvn.eval.offline with its options) or the "
        "old fixed split",
    )
    known, rest = parser.parse_known_args(argv)
    if known.protocol == "leave-sequence-out":
        from wvn.eval.offline import main as offline_main

        return offline_main(["--dataset", "rugd", *rest])
    return _fixed_split_main(rest)


def _fixed_split_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description="RUGD fixed split (8 train, 4 test frames)")
    parser.add_argument("--root", default="../shared/data/rugd", help="RUGD folder")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument(
        "--backbone",
        action="append",
        default=None,
        help="backbone name(s), default: efficientnet_lite0 and classical",
    )
    parser.add_argument("--seeds", type=int, default=1, help="repeat with seeds 0..N-1")
    parser.add_argument("--out", default=None, help="folder for overlays and JSON")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    results = []
    for name in args.backbone or ["efficientnet_lite0", "classical"]:
        for seed in range(args.seeds):
            cfg = load_config_dict(
                merge_dicts({"backbone": {"name": name}}, {"learning": {"seed": seed}})
            )
            out = Path(args.out) / name if args.out else None
            r = run_rugd_offline(args.root, cfg, args.steps, out)
            r["seed"] = seed
            results.append(r)
            print(
                f"{name:20s} seed {seed}: acc {r['pixel_accuracy']:.3f}  "
                f"acc_lower {r['pixel_accuracy_lower_half']:.3f}  "
                f"auroc_lower {r['auroc_lower_half']:.3f}  "
                f"horizon {r['horizon_baseline_accuracy']:.3f}  thr {r['threshold']:.2f}"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
