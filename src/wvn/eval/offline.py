"""Offline validation on real labelled frames, on scenes the learner has never seen.

Protocol (``python -m wvn.eval.offline --dataset rugd``, docs/QUALITY.md):

- frames are grouped: a RUGD frame by its sequence (``trail-3_00001`` -> ``trail-3``), a YCOR
  frame by its block of the sorted frame list (:func:`contiguous_blocks`: neighbouring frames of a
  drive look alike, so a random split would test on near-copies of training frames);
- leave one group out: the learner trains on every other group's frames and is tested on the
  held-out group's; results are averaged over the folds and the seeds;
- the supervision image ``S`` of a training frame is its traversable ground truth inside a
  bottom-centre trapezoid (:func:`path_trapezoid`, the robot's path ahead), fed through
  :meth:`WVNPipeline.add_labelled_image`, the path online supervision takes;
- the full method learns for the largest of ``steps``; the model is scored at each of them;
- metrics over the test frames' labelled pixels at half resolution (predictions are constant
  over segments, so this loses nothing): pixel accuracy at the pipeline's own threshold (the
  paper's metric), pixel accuracy at the best threshold for the test frames (an oracle, for
  diagnosis only: how much is lost to the threshold), AUROC over whole frames and over their lower
  half, the fixed horizon line chosen on the training frames, and per-class traversable rates.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.config import WVNConfig, load_config_dict, merge_dicts
from wvn.errors import InputError
from wvn.eval.feature_study import path_trapezoid
from wvn.eval.metrics import auroc, best_threshold_accuracy
from wvn.features.backbones import Backbone, build_backbone
from wvn.features.extractor import ExtractedFeatures, FeatureExtractor
from wvn.pipeline import Prediction, WVNPipeline

__all__ = [
    "DATASETS",
    "LabelledFrame",
    "Scores",
    "contiguous_blocks",
    "horizon_row",
    "leave_one_group_out",
    "load_frames",
    "path_trapezoid",
    "run_fold",
    "run_protocol",
    "summarize",
]


@dataclass(frozen=True)
class LabelledFrame:
    """A labelled image and the group (sequence or block) it belongs to."""

    name: str
    group: str
    image: NDArray[np.uint8]
    """``(H, W, 3)`` uint8 RGB."""
    class_ids: NDArray[np.uint8]
    """``(H, W)`` class ids into ``class_names``."""
    traversable: NDArray[np.bool_]
    """``(H, W)`` ground-truth traversability."""
    valid: NDArray[np.bool_]
    """``(H, W)`` labelled pixels (void excluded)."""
    class_names: tuple[str, ...]


def contiguous_blocks(names: Sequence[str], n_blocks: int) -> list[str]:
    """Group of each of the sorted ``names``: ``block{k}`` for ``n_blocks`` contiguous blocks."""
    if not 1 <= n_blocks <= len(names):
        raise InputError(f"n_blocks must lie in [1, {len(names)}], got {n_blocks}")
    edges = np.linspace(0, len(names), n_blocks + 1).round().astype(int)
    group = np.searchsorted(edges, np.arange(len(names)), side="right") - 1
    return [f"block{int(g)}" for g in group]


def _rugd_frames(root: Path) -> list[LabelledFrame]:
    from wvn.io.rugd import RUGD_CLASSES, RugdDataset, traversable_mask, valid_mask

    ds = RugdDataset(root)
    frames = []
    for name in ds.names:
        s = ds[name]
        frames.append(
            LabelledFrame(
                name=name,
                group=name.rsplit("_", 1)[0],
                image=s.image,
                class_ids=s.class_ids.astype(np.uint8),
                traversable=traversable_mask(s.class_ids),
                valid=valid_mask(s.class_ids),
                class_names=RUGD_CLASSES,
            )
        )
    return frames


YCOR_BLOCKS = 5
"""Contiguous blocks the sorted YCOR frames are split into (one fold each)."""


def _ycor_frames(root: Path) -> list[LabelledFrame]:
    from wvn.io.ycor import YcorDataset

    ds = YcorDataset(root)
    groups = contiguous_blocks(ds.names, YCOR_BLOCKS)
    frames = []
    for name, group in zip(ds.names, groups, strict=True):
        s = ds[name]
        frames.append(
            LabelledFrame(
                name=name,
                group=group,
                image=s.image,
                class_ids=s.class_ids.astype(np.uint8),
                traversable=s.traversable,
                valid=s.valid,
                class_names=s.colormap.names,
            )
        )
    return frames


DATASETS: dict[str, tuple[str, Callable[[Path], list[LabelledFrame]]]] = {
    "rugd": ("../shared/data/rugd", _rugd_frames),
    "ycor": ("../shared/data/ycor", _ycor_frames),
}
"""Dataset name -> (default root, loader)."""

PAIRS: dict[str, tuple[str, str]] = {
    "ycor": ("traversable_grass", "non_traversable_low_vegetation")
}
"""Per dataset, the two classes whose confusion the method exists to resolve: grass a vehicle
drives through against low vegetation it cannot (their accuracy is reported alone)."""


def load_frames(dataset: str, root: str | Path | None = None) -> list[LabelledFrame]:
    """The labelled frames of ``dataset`` (``rugd`` or ``ycor``) under ``root``."""
    if dataset not in DATASETS:
        raise InputError(f"dataset must be one of {sorted(DATASETS)}, got {dataset!r}")
    default, loader = DATASETS[dataset]
    return loader(Path(root or default))


def leave_one_group_out(frames: Sequence[LabelledFrame]) -> list[tuple[str, list[int], list[int]]]:
    """``(held-out group, training indices, test indices)`` per group, in order of appearance."""
    groups = list(dict.fromkeys(f.group for f in frames))
    if len(groups) < 2:
        raise InputError(f"leave-one-group-out needs >= 2 groups, got {groups}")
    return [
        (
            g,
            [i for i, f in enumerate(frames) if f.group != g],
            [i for i, f in enumerate(frames) if f.group == g],
        )
        for g in groups
    ]


# --- metrics ------------------------------------------------------------------------------------


def horizon_row(frames: Sequence[LabelledFrame]) -> float:
    """The fraction of the image height below which "traversable" scores best on ``frames``."""
    fractions = np.linspace(0.0, 1.0, 101)
    correct = np.zeros(fractions.size)
    total = 0
    for f in frames:
        h = f.traversable.shape[0]
        pos = (f.traversable & f.valid).sum(1)  # per row
        neg = (~f.traversable & f.valid).sum(1)
        cut = np.round(fractions * h).astype(int)
        neg_above = np.concatenate([[0], np.cumsum(neg)])[cut]
        pos_below = pos.sum() - np.concatenate([[0], np.cumsum(pos)])[cut]
        correct += neg_above + pos_below
        total += int(f.valid.sum())
    return float(fractions[int(np.argmax(correct / max(total, 1)))])


@dataclass
class Scores:
    """Scores of one model on the test frames of one fold, at one step count."""

    steps: int
    threshold: float
    pixel_accuracy: float
    pixel_accuracy_best_threshold: float
    auroc: float
    auroc_lower_half: float
    horizon_baseline_accuracy: float
    class_traversable_rate: dict[str, float]
    """Per class present: fraction of its pixels predicted traversable."""
    pair_accuracy: float | None
    """Accuracy over the pixels of the dataset's :data:`PAIRS` classes (``None``: no pair)."""


def _half(a: NDArray[Any]) -> NDArray[Any]:
    return a[::2, ::2]


def score_frames(
    frames: Sequence[LabelledFrame],
    traversability: Sequence[NDArray[np.float32]],
    threshold: float,
    horizon: float,
    steps: int,
    pair: tuple[str, str] | None = None,
) -> Scores:
    """:class:`Scores` of per-pixel ``traversability`` (full size) on ``frames``."""
    s_all, y_all, lower_s, lower_y, h_correct = [], [], [], [], 0
    cls_all = []
    for f, trav in zip(frames, traversability, strict=True):
        valid, gt, cls, t = _half(f.valid), _half(f.traversable), _half(f.class_ids), _half(trav)
        h = valid.shape[0]
        lower = np.zeros_like(valid)
        lower[h // 2 :] = True
        s_all.append(t[valid])
        y_all.append(gt[valid])
        cls_all.append(cls[valid])
        lower_s.append(t[valid & lower])
        lower_y.append(gt[valid & lower])
        rows = np.arange(h)[:, None] >= round(horizon * h)
        h_correct += int(((rows == gt) & valid).sum())
    s, y, c = np.concatenate(s_all), np.concatenate(y_all), np.concatenate(cls_all)
    pred = s >= threshold
    names = frames[0].class_names
    rates = {names[k]: float(pred[c == k].mean()) for k in np.unique(c)}
    pair_acc = None
    if pair is not None:
        ids = [names.index(n) for n in pair]
        keep = np.isin(c, ids)
        pair_acc = float((pred[keep] == y[keep]).mean()) if keep.any() else None
    return Scores(
        steps=steps,
        threshold=float(threshold),
        pixel_accuracy=float((pred == y).mean()),
        pixel_accuracy_best_threshold=best_threshold_accuracy(s, y)[0],
        auroc=auroc(s, y),
        auroc_lower_half=auroc(np.concatenate(lower_s), np.concatenate(lower_y)),
        horizon_baseline_accuracy=h_correct / max(int(s.size), 1),
        class_traversable_rate=rates,
        pair_accuracy=pair_acc,
    )


# --- runs ---------------------------------------------------------------------------------------


class _CachedExtractor(FeatureExtractor):
    """A :class:`FeatureExtractor` whose output for an image is computed once and shared.

    The backbone is frozen and deterministic, so every fold and seed sees the same features; the
    feature standardiser stays per pipeline (each pipeline gets its own extractor).
    """

    def __init__(
        self, cfg: WVNConfig, backbone: Backbone, cache: dict[bytes, ExtractedFeatures]
    ) -> None:
        super().__init__(cfg.backbone, cfg.segmentation, backbone=backbone)
        self._cache = cache

    def __call__(self, image: NDArray[np.uint8]) -> ExtractedFeatures:
        key = hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = super().__call__(image)
        return hit


def write_overlays(
    out_dir: Path, tag: str, frames: Sequence[LabelledFrame], preds: Sequence[Prediction]
) -> None:
    """One PNG per frame: image | traversability (threshold contour) | confidence | ground truth,
    with colour bars and the ground-truth key, panels at most 320 px wide."""
    from wvn.eval.visualize import overlay_panel, write_png

    for f, p in zip(frames, preds, strict=True):
        gt = np.where(f.valid, f.traversable.astype(np.uint8), 255).astype(np.uint8)
        title = f"{f.name} ({tag})"
        panel = overlay_panel(f.image, p.traversability, p.confidence, gt, p.threshold, title)
        write_png(out_dir / f"{tag}_{f.name}.png", panel)


def run_fold(
    frames: Sequence[LabelledFrame],
    train: Sequence[int],
    test: Sequence[int],
    cfg: WVNConfig,
    steps: Sequence[int],
    extractor: FeatureExtractor | None = None,
    pair: tuple[str, str] | None = None,
    overlay_dir: Path | None = None,
) -> list[Scores]:
    """Train on ``frames[train]`` with trapezoid supervision; score ``frames[test]`` after each of
    the (increasing) ``steps``; with ``overlay_dir``, write overlays of the test frames there."""
    pipe = WVNPipeline(cfg, extractor=extractor)
    for i in train:
        f = frames[i]
        S = (f.traversable & path_trapezoid(*f.traversable.shape)).astype(np.float32)
        pipe.add_labelled_image(f.image, S)
    horizon = horizon_row([frames[i] for i in train])
    test_frames = [frames[i] for i in test]
    out = []
    for n in sorted(steps):
        pipe.train(n - pipe.learner.steps)
        preds = [pipe.predict(f.image) for f in test_frames]
        trav = [p.traversability for p in preds]
        out.append(score_frames(test_frames, trav, preds[0].threshold, horizon, n, pair))
        if overlay_dir is not None:
            write_overlays(overlay_dir, f"step{n:05d}", test_frames, preds)
    pipe.close()
    return out


def run_protocol(
    dataset: str,
    cfg: WVNConfig | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    steps: Sequence[int] = (200, 2000),
    root: str | Path | None = None,
    frames: Sequence[LabelledFrame] | None = None,
    progress: Callable[[str], None] | None = None,
    out_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Leave-one-group-out over ``dataset`` for every seed; returns per-fold scores and means.

    With ``out_dir``, overlays of every held-out frame at every step count of the first seed are
    written there."""
    cfg = cfg or WVNConfig()
    frames = list(frames) if frames is not None else load_frames(dataset, root)
    backbone = build_backbone(cfg.backbone)
    cache: dict[bytes, ExtractedFeatures] = {}
    pair = PAIRS.get(dataset)
    runs = []
    t0 = time.perf_counter()
    for seed in seeds:
        scfg = load_config_dict(
            merge_dicts(dataclasses.asdict(cfg), {"learning": {"seed": int(seed)}})
        )
        for group, train, test in leave_one_group_out(frames):
            extractor = _CachedExtractor(scfg, backbone, cache)
            overlays = Path(out_dir) if out_dir is not None and seed == seeds[0] else None
            for s in run_fold(frames, train, test, scfg, steps, extractor, pair, overlays):
                runs.append({"seed": int(seed), "fold": group, **dataclasses.asdict(s)})
                if progress is not None:
                    progress(_row(runs[-1]))
    return {
        "dataset": dataset,
        "backbone": cfg.backbone.name,
        "layers": list(cfg.backbone.layers),
        "input_size": list(cfg.backbone.input_size),
        "seeds": [int(s) for s in seeds],
        "folds": list(dict.fromkeys(f.group for f in frames)),
        "runs": runs,
        "summary": summarize(runs),
        "seconds": time.perf_counter() - t0,
    }


SUMMARY_KEYS = (
    "pixel_accuracy",
    "pixel_accuracy_best_threshold",
    "horizon_baseline_accuracy",
    "auroc",
    "auroc_lower_half",
    "pair_accuracy",
    "threshold",
)


def summarize(runs: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per step count, each metric's mean over every fold and seed (``KEY``) and its lowest
    fold mean over the seeds (``KEY_worst_fold``), so one bad held-out group stays visible."""
    out: dict[str, dict[str, float]] = {}
    for n in sorted({r["steps"] for r in runs}):
        rs = [r for r in runs if r["steps"] == n]
        row: dict[str, float] = {}
        for k in SUMMARY_KEYS:
            vals = [r[k] for r in rs if r[k] is not None and np.isfinite(r[k])]
            if not vals:
                continue
            row[k] = float(np.mean(vals))
            per_fold: dict[str, list[float]] = {}
            for r in rs:
                if r[k] is not None and np.isfinite(r[k]):
                    per_fold.setdefault(r["fold"], []).append(r[k])
            row[f"{k}_worst_fold"] = float(min(np.mean(v) for v in per_fold.values()))
        out[str(n)] = row
    return out


def _row(r: dict[str, Any]) -> str:
    pair = "" if r["pair_accuracy"] is None else f"  pair {r['pair_accuracy']:.3f}"
    return (
        f"seed {r['seed']} {r['fold']:>10s} step {r['steps']:5d}: acc {r['pixel_accuracy']:.3f} "
        f"(best-thr {r['pixel_accuracy_best_threshold']:.3f}, horizon "
        f"{r['horizon_baseline_accuracy']:.3f})  auroc {r['auroc']:.3f}  lower "
        f"{r['auroc_lower_half']:.3f}  thr {r['threshold']:.3f}{pair}"
    )


def format_summary(result: dict[str, Any]) -> str:
    """A Markdown table of :func:`summarize`'s output."""
    lines = [
        "| steps | acc (pipeline thr) | acc (best thr, oracle) | horizon | AUROC | AUROC lower "
        "| pair acc | threshold |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n, row in result["summary"].items():

        def cell(k: str, row: dict[str, float] = row) -> str:
            if k not in row:
                return "-"
            return f"{row[k]:.3f} ({row[f'{k}_worst_fold']:.3f})"

        lines.append(
            f"| {n} | {cell('pixel_accuracy')} | {cell('pixel_accuracy_best_threshold')} | "
            f"{cell('horizon_baseline_accuracy')} | {cell('auroc')} | {cell('auroc_lower_half')} "
            f"| {cell('pair_accuracy')} | {row.get('threshold', float('nan')):.3f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from wvn.cli import parse_overrides

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", choices=sorted(DATASETS), default="rugd")
    parser.add_argument("--root", default=None, help="dataset folder (default ../shared/data/X)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, nargs="+", default=[200, 2000])
    parser.add_argument("--config", default=None, help="YAML configuration file")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--json", default=None, help="write every run and the summary here")
    parser.add_argument("--out", default=None, help="folder for overlays (first seed)")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    args = parser.parse_args(argv)
    from wvn.config import load_config

    cfg = load_config(args.config, parse_overrides(args.set))
    result = run_protocol(
        args.dataset,
        cfg,
        args.seeds,
        args.steps,
        args.root,
        progress=None if args.quiet else print,
        out_dir=args.out,
    )
    print(format_summary(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
