"""Proxy feature study on RUGD frames: which backbone layers and input size to use (Study 3).

Protocol (all fixed, deterministic):

- data: the 12 RUGD frames of ``shared/data/rugd``, resized to ``S x S`` (``S`` = 224 or 448)
  like the pipeline's ``backbone.input_size``; labels resized nearest-neighbour;
- split: train on 8, test on 4 (:data:`TRAIN_FRAMES`, :data:`TEST_FRAMES`). The test frames are
  the later frame (``_02001``) of four sequences whose earlier frame is in training, as a robot
  tested further along the route it learned on;
- segments: SLIC (``n_segments=100, compactness=10, start_label=0``) on the resized image;
  per-segment features = mean of the backbone's dense features bilinearly up-sampled to the
  image, standardised per channel with the mean and deviation of the training images' dense
  features (as the pipeline's ``FeatureStandardizer``; standardising before or after the mean is
  the same affine map);
- self-supervision: a bottom-centre trapezoid, the robot's path ahead (:func:`path_trapezoid`).
  A segment it touches is labelled with the traversable fraction of its pixels inside the
  trapezoid; all other segments get 0, as in the paper (III-C);
- classifier: logistic regression (``C`` = :data:`LOGREG_C`) on the soft labels, each segment
  once as positive with weight ``y`` and once as negative with weight ``1 - y``, both classes
  reweighted to equal total weight so that 0.5 is a meaningful threshold. Two objectives:
  ``trav`` is the paper's Study 3 setting (plain regression on the labels, confidence 1);
  ``wvn`` weights each negative by ``1 - confidence``, the confidence being the paper's
  Gaussian of the reconstruction error (III-D.1, ``k_sigma = 2``) with a rank-8 PCA of the
  positive segments standing in for the auto-encoder (:func:`positive_confidence`): unlabelled
  segments that look like the path stop counting as untraversable;
- metrics, on the lower half of each test frame, void pixels excluded: pixel accuracy at
  threshold 0.5 and AUROC (the pixels of the 4 frames pooled); ``acc_all`` is the accuracy over
  whole frames. For scale: calling every lower-half pixel traversable scores 0.91 accuracy, and
  the 4 test frames hold ~240 segments, so differences below ~3 points are within noise.

Two splits: ``fixed`` is the 8/4 split above; ``loso`` leaves one sequence out at a time (7
folds, every frame tested once, on a place not seen in training).

Result of ``python -m wvn.eval.feature_study`` (deterministic; ~2 min on 2 shared cores).
``acc auroc`` per split and objective; ``acc_all`` = whole-frame accuracy (fixed, trav)::

    variant          size    E   map  fixed-trav   fixed-wvn   loso-trav    loso-wvn acc_all
    lite0[5]          224  112 14x14 0.399 0.812 0.513 0.814 0.521 0.811 0.649 0.826   0.682
    lite0[4+5]        224  192 14x14 0.369 0.782 0.486 0.777 0.484 0.813 0.617 0.830   0.667
    lite0[6]          224  192   7x7 0.454 0.740 0.563 0.804 0.483 0.802 0.577 0.836   0.719
    lite0[3]          224   40 28x28 0.564 0.777 0.726 0.816 0.647 0.849 0.753 0.871   0.748
    lite0[2+3]/s8     224   64 28x28 0.492 0.776 0.630 0.811 0.621 0.841 0.717 0.860   0.712
    lite0[3+4]        224  120 28x28 0.365 0.731 0.533 0.733 0.527 0.796 0.648 0.820   0.649
    lite0[3+5]        224  152 28x28 0.398 0.810 0.496 0.814 0.517 0.817 0.620 0.828   0.682
    lite0[3+5]/s16    224  152 14x14 0.404 0.796 0.500 0.809 0.516 0.825 0.641 0.838   0.684
    lite0[2+3+5]/s8   224  176 28x28 0.385 0.806 0.500 0.815 0.517 0.819 0.625 0.832   0.675
    classical         224   54 28x28 0.594 0.815 0.746 0.861 0.591 0.786 0.716 0.799   0.764
    lite0[5]          448  112 28x28 0.545 0.794 0.609 0.825 0.609 0.839 0.679 0.855   0.763
    lite0[4+5]        448  192 28x28 0.473 0.799 0.578 0.815 0.534 0.819 0.661 0.848   0.722
    lite0[6]          448  192 14x14 0.461 0.765 0.649 0.840 0.508 0.802 0.654 0.848   0.723
    lite0[3]          448   40 56x56 0.580 0.809 0.701 0.844 0.643 0.838 0.792 0.857   0.758
    lite0[2+3]/s8     448   64 56x56 0.511 0.798 0.651 0.829 0.599 0.821 0.733 0.843   0.731
    lite0[3+4]        448  120 56x56 0.490 0.785 0.631 0.787 0.561 0.826 0.702 0.839   0.726
    lite0[3+5]        448  152 56x56 0.500 0.795 0.607 0.825 0.565 0.823 0.664 0.846   0.735
    lite0[3+5]/s16    448  152 28x28 0.493 0.801 0.595 0.823 0.558 0.822 0.659 0.845   0.732
    lite0[2+3+5]/s8   448  176 56x56 0.500 0.797 0.605 0.824 0.547 0.814 0.656 0.841   0.735
    classical         448   54 56x56 0.592 0.784 0.851 0.796 0.601 0.777 0.757 0.804   0.762

``lite0[3+5]`` is stages 3 and 5 concatenated at stride 8, ``/s16`` the same pooled to stride 16.
Without the per-channel standardisation (``--no-standardize-too``, fixed split) accuracy drops
in all 32 cells and AUROC in 30, e.g. ``lite0[5]`` at 448 px, trav: 0.477 / 0.706 instead of
0.545 / 0.794; the classical features fall to AUROC 0.54-0.56. Backbone time per 448 px image
(one thread, best of 7, interleaved in one run on a loaded machine): stage 3 only 43 ms, stage 5
58 ms, stages 3+5 75 ms, classical 34 ms; a random-init DINO ViT-S/8 ~4.1 s (~100x stage 3).

Choice (``BackboneConfig`` defaults): **layers (3,), i.e. stage 3, 40 channels at stride 8;
input 448 px.** Stage 3 is the best EfficientNet-Lite0 variant in all 8 accuracy cells (size x
split x objective) and has the best AUROC in 6 of them (0.1 point behind in a seventh, 3.5
behind stage 5 at 224 px, fixed, trav); its lower-half accuracy beats the stride-16 stage-5
baseline (``lite0[5]``) by 3-21 points, and on unseen places (``loso``) it beats the classical
features in every cell: colour statistics transfer worse. Adding the deeper, more semantic
stages (multi-scale ``3+5``, ``2+3+5``, ``3+4``) does not help on this proxy; with ~500
training segments the extra 80-150 channels presumably add more variance than signal. Stage 3
is also the cheapest: the trunk stops after block 4, and a mission node stores 100 x 40 float16
= 8 kB (7000 nodes: 56 MB). 448 px stays the default (quality preset) because on the
same-route split it gains ~3 AUROC points over 224 px for stage 3; on unseen places 224 px is
about 1 point better, so the 224 px ``realtime`` preset loses little. The proxy favours
low-level cues (RUGD labels grass and dirt traversable, trees and bushes not, and the classical
colour/texture baseline is competitive), so re-run it with the DINO checkpoints (``--vit``) when
they are available; the accuracy at 0.5 is also sensitive to the positive-unlabelled labels
(compare the ``trav`` and ``wvn`` columns), the AUROC much less.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from skimage.segmentation import slic
from sklearn.linear_model import LogisticRegression
from sklearn.metrics import roc_auc_score

from wvn.config import BackboneConfig
from wvn.errors import InputError
from wvn.features.backbones import Backbone, build_backbone
from wvn.io.rugd import RugdDataset, traversable_mask, valid_mask

__all__ = [
    "LOGREG_C",
    "TEST_FRAMES",
    "TRAIN_FRAMES",
    "Objective",
    "Split",
    "StudyResult",
    "Variant",
    "default_variants",
    "fit_soft_logreg",
    "format_table",
    "main",
    "path_trapezoid",
    "positive_confidence",
    "run_study",
    "segment_labels",
    "segment_means",
]

TRAIN_FRAMES: tuple[str, ...] = (
    "creek_00001", "park-2_00501", "trail-11_00001", "trail-3_00001",
    "trail-4_00001", "trail-6_00001", "trail-6_02001", "village_00003",
)  # fmt: skip
"""The 8 training frames."""
TEST_FRAMES: tuple[str, ...] = ("park-2_02001", "trail-11_02001", "trail-3_02001", "trail-4_02001")
"""The 4 test frames: later frames of sequences seen in training."""

LOGREG_C = 0.1
"""Inverse L2 regularisation strength of the logistic regression (standardised features)."""
PCA_RANK = 8
"""Rank of the PCA whose reconstruction error stands in for the auto-encoder's (``wvn``)."""
K_SIGMA = 2.0
"""Width of the confidence Gaussian in positive-error deviations (paper III-D.1)."""
N_SEGMENTS = 100
COMPACTNESS = 10.0

Objective = Literal["trav", "wvn"]
Split = Literal["fixed", "loso"]


@dataclass(frozen=True)
class Variant:
    """One backbone setting of the study."""

    name: str
    """Backbone name (``BackboneConfig.name``)."""
    layers: tuple[int, ...] = (5,)
    """EfficientNet-Lite stages (ignored by the other backbones)."""
    stride: int | None = None
    """``BackboneConfig.feature_stride``."""
    weights: str | None = None
    """Local weight file (the ViT backbones)."""

    @property
    def label(self) -> str:
        """Short name for tables, e.g. ``lite0[3+5]/s16``."""
        if self.name.startswith("efficientnet_lite"):
            layers = "+".join(str(s) for s in self.layers)
            short = self.name.removeprefix("efficientnet_")
            return f"{short}[{layers}]" + (f"/s{self.stride}" if self.stride else "")
        return self.name

    def config(self, size: int) -> BackboneConfig:
        """The backbone configuration of this variant at input size ``size x size``."""
        return BackboneConfig(
            name=self.name,  # type: ignore[arg-type]
            weights=self.weights,
            input_size=(size, size),
            layers=self.layers,
            feature_stride=self.stride,
        )


@dataclass
class StudyResult:
    """Scores of one variant at one input size, split, objective and standardisation setting."""

    variant: str
    size: int
    split: str
    """``fixed`` (the 8/4 split) or ``loso`` (leave one sequence out, all 12 frames tested)."""
    objective: str
    standardize: bool
    feature_dim: int
    feature_map: tuple[int, int]
    pixel_accuracy: float
    """Accuracy at threshold 0.5 over the lower half of the test frames."""
    auroc: float
    """AUROC over the lower half of the test frames (pixels pooled)."""
    pixel_accuracy_full: float
    """Accuracy at threshold 0.5 over whole test frames."""
    ms_per_image: float
    """Fastest of a few timed backbone calls on one image (relative only: shared CPUs)."""
    per_frame_accuracy: dict[str, float] = field(default_factory=dict)
    """Lower-half accuracy of each test frame."""


def default_variants() -> list[Variant]:
    """EfficientNet-Lite0 layer combinations (E <= 192) and the classical baseline."""
    lite: list[tuple[tuple[int, ...], int | None]] = [
        ((5,), None), ((4, 5), None), ((6,), None), ((3,), None), ((2, 3), 8),
        ((3, 4), None), ((3, 5), None), ((3, 5), 16), ((2, 3, 5), 8),
    ]  # fmt: skip
    return [Variant("efficientnet_lite0", layers, stride) for layers, stride in lite] + [
        Variant("classical")
    ]


def path_trapezoid(height: int, width: int) -> NDArray[np.bool_]:
    """``(H, W)`` bool mask of the robot's path ahead: a bottom-centre trapezoid.

    The bottom edge spans the central 40 % of the last row, the top edge the central 10 % at
    60 % of the height (about where the ground meets the trees in RUGD frames).
    """
    rows = np.arange(height)[:, None] + 0.5
    cols = np.arange(width)[None, :] + 0.5
    top = 0.6 * height
    t = np.clip((rows - top) / (height - top), 0.0, 1.0)
    half_width = (0.05 + 0.15 * t) * width
    return (rows >= top) & (np.abs(cols - width / 2) <= half_width)


def segment_means(
    features: torch.Tensor, segments: NDArray[np.integer], n: int
) -> NDArray[np.float64]:
    """Per-segment means ``(n, E)`` of features ``(E, h, w)`` up-sampled to ``segments`` ``(H, W)``.

    Raises:
        InputError: ``segments`` holds a label outside ``[0, n)``.
    """
    if segments.min() < 0 or segments.max() >= n:
        raise InputError(
            f"segment labels must lie in [0, {n}), got [{segments.min()}, {segments.max()}]"
        )
    h, w = segments.shape
    dense = F.interpolate(
        features[None].float(), size=(h, w), mode="bilinear", align_corners=False
    )[0]
    flat = dense.reshape(dense.shape[0], -1).T.double()
    idx = torch.from_numpy(segments.reshape(-1).astype(np.int64))
    sums = torch.zeros(n, flat.shape[1], dtype=torch.float64).index_add_(0, idx, flat)
    counts = torch.bincount(idx, minlength=n).clamp(min=1).double()
    return (sums / counts[:, None]).numpy()


def segment_labels(
    segments: NDArray[np.integer],
    traversable: NDArray[np.bool_],
    valid: NDArray[np.bool_],
    path: NDArray[np.bool_],
    n: int,
) -> NDArray[np.float64]:
    """``(n,)`` soft labels: traversable fraction of a segment's valid pixels on ``path``, else 0.

    All masks are ``(H, W)`` like ``segments``.
    """
    seg = segments.reshape(-1)
    on = (path & valid).reshape(-1)
    hits = np.bincount(seg[on], minlength=n).astype(np.float64)
    trav = np.bincount(seg[on], weights=traversable.reshape(-1)[on].astype(np.float64), minlength=n)
    return np.where(hits > 0, trav / np.maximum(hits, 1.0), 0.0)


def positive_confidence(
    x: NDArray[np.float64], y: NDArray[np.float64], rank: int = PCA_RANK, k_sigma: float = K_SIGMA
) -> NDArray[np.float64]:
    """Confidence ``(n,)`` that each sample of ``x`` ``(n, E)`` resembles the positives (y >= 0.5).

    The error of reconstructing a sample from the positives' top ``rank`` principal components
    plays the auto-encoder's reconstruction loss ``L``; with ``mu, sigma`` the positives' mean and
    deviation of ``L``, the confidence is 1 below ``mu`` and
    ``exp(-(L - mu)^2 / (2 (k_sigma sigma)^2))`` above (paper III-D.1).
    """
    pos = x[y >= 0.5]
    if len(pos) < 2:
        return np.zeros(len(x))
    mean = pos.mean(axis=0)
    _, _, vt = np.linalg.svd(pos - mean, full_matrices=False)
    basis = vt[:rank]
    centred = x - mean
    err = ((centred - centred @ basis.T @ basis) ** 2).mean(axis=1)
    mu, sigma = err[y >= 0.5].mean(), err[y >= 0.5].std() + 1e-12
    return np.where(err <= mu, 1.0, np.exp(-((err - mu) ** 2) / (2.0 * (k_sigma * sigma) ** 2)))


def fit_soft_logreg(
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    c: float = LOGREG_C,
    negative_weight: NDArray[np.float64] | None = None,
) -> LogisticRegression:
    """Class-balanced logistic regression of samples ``(n, E)`` on soft labels ``y`` ``(n,)``.

    Each sample enters as a positive with weight ``y`` and as a negative with weight
    ``(1 - y) * negative_weight``; the two classes are rescaled to equal total weight.
    """
    w_pos = y
    w_neg = (1.0 - y) * (1.0 if negative_weight is None else negative_weight)
    w = np.concatenate([w_pos / max(w_pos.sum(), 1e-12), w_neg / max(w_neg.sum(), 1e-12)]) * len(y)
    xx = np.concatenate([x, x])
    yy = np.concatenate([np.ones(len(y)), np.zeros(len(y))])
    keep = w > 1e-9
    model = LogisticRegression(C=c, max_iter=3000)
    model.fit(xx[keep], yy[keep], sample_weight=w[keep])
    return model


@dataclass
class _Frame:
    name: str
    image: NDArray[np.uint8]
    traversable: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    segments: NDArray[np.int64]
    n_segments: int


def _prepare(ds: RugdDataset, names: Sequence[str], size: int) -> list[_Frame]:
    frames = []
    for name in names:
        s = ds[name]
        image = np.asarray(
            cv2.resize(s.image, (size, size), interpolation=cv2.INTER_AREA), dtype=np.uint8
        )
        ids = np.asarray(
            cv2.resize(s.class_ids.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST),
            dtype=np.int64,
        )
        seg = slic(image, n_segments=N_SEGMENTS, compactness=COMPACTNESS, start_label=0)
        seg = np.asarray(seg, dtype=np.int64)
        n = int(seg.max()) + 1
        frames.append(_Frame(name, image, traversable_mask(ids), valid_mask(ids), seg, n))
    return frames


def _to_tensor(image: NDArray[np.uint8]) -> torch.Tensor:
    return torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0


def _time_backbone(backbone: Backbone, image: NDArray[np.uint8], repeats: int = 3) -> float:
    x = _to_tensor(image)
    backbone(x)  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        backbone(x)
        best = min(best, time.perf_counter() - t0)
    return 1000.0 * best


@dataclass
class _Pooled:
    """One frame's raw segment means ``x`` ``(n, E)`` and its dense per-channel sums."""

    x: NDArray[np.float64]
    s1: NDArray[np.float64]
    s2: NDArray[np.float64]
    count: int


def _pool(backbone: Backbone, frames: list[_Frame]) -> tuple[list[_Pooled], tuple[int, int]]:
    pooled = []
    fmap = (0, 0)
    for f in frames:
        dense = backbone(_to_tensor(f.image))[0]
        fmap = (int(dense.shape[-2]), int(dense.shape[-1]))
        flat = dense.reshape(dense.shape[0], -1).double()
        pooled.append(
            _Pooled(
                segment_means(dense, f.segments, f.n_segments),
                flat.sum(dim=1).numpy(),
                (flat**2).sum(dim=1).numpy(),
                int(flat.shape[1]),
            )
        )
    return pooled, fmap


def _folds(names: Sequence[str], split: Split) -> list[tuple[list[int], list[int]]]:
    """``(train, test)`` frame indices: the fixed split, or one fold per sequence (``NAME_ID``)."""
    if split == "fixed":
        return [([names.index(n) for n in TRAIN_FRAMES], [names.index(n) for n in TEST_FRAMES])]
    seq = [n.rsplit("_", 1)[0] for n in names]
    return [
        ([i for i, s in enumerate(seq) if s != g], [i for i, s in enumerate(seq) if s == g])
        for g in sorted(set(seq))
    ]


def _score(
    frames: list[_Frame],
    pooled: list[_Pooled],
    labels: list[NDArray[np.float64]],
    folds: list[tuple[list[int], list[int]]],
    objective: Objective,
    standardize: bool,
) -> tuple[float, float, float, dict[str, float]]:
    """Train per fold, predict its test frames; metrics over all test frames pooled."""
    scores, truth, per_frame = [], [], {}
    correct_full, n_full = 0, 0
    for train, test in folds:
        if standardize:
            count = sum(pooled[i].count for i in train)
            mean = sum(pooled[i].s1 for i in train) / count
            var = sum(pooled[i].s2 for i in train) / count - mean**2
            std = np.sqrt(np.maximum(var, 0.0)) + 1e-6
        else:
            mean, std = np.zeros(1), np.ones(1)
        x = (np.concatenate([pooled[i].x for i in train]) - mean) / std
        y = np.concatenate([labels[i] for i in train])
        neg = 1.0 - positive_confidence(x, y) if objective == "wvn" else None
        model = fit_soft_logreg(x, y, negative_weight=neg)
        for i in test:
            f = frames[i]
            prob = model.predict_proba((pooled[i].x - mean) / std)[:, 1][f.segments]
            lower = f.valid.copy()
            lower[: f.valid.shape[0] // 2] = False
            scores.append(prob[lower])
            truth.append(f.traversable[lower])
            per_frame[f.name] = float(((prob[lower] >= 0.5) == f.traversable[lower]).mean())
            correct_full += int(((prob >= 0.5) == f.traversable)[f.valid].sum())
            n_full += int(f.valid.sum())
    s, t = np.concatenate(scores), np.concatenate(truth)
    return (
        float(((s >= 0.5) == t).mean()),
        float(roc_auc_score(t, s)),
        correct_full / n_full,
        per_frame,
    )


def run_study(
    root: Path,
    variants: Sequence[Variant] | None = None,
    sizes: Sequence[int] = (224, 448),
    splits: Sequence[Split] = ("fixed", "loso"),
    objectives: Sequence[Objective] = ("trav", "wvn"),
    standardize: Sequence[bool] = (True,),
    log: bool = True,
) -> list[StudyResult]:
    """Run the protocol of the module docstring: one result per variant, size, split, objective
    and standardisation setting."""
    ds = RugdDataset(root)
    names = [*TRAIN_FRAMES, *TEST_FRAMES]
    variants = list(variants) if variants is not None else default_variants()
    results = []
    for size in sizes:
        frames = _prepare(ds, names, size)
        path = path_trapezoid(size, size)
        labels = [
            segment_labels(f.segments, f.traversable, f.valid, path, f.n_segments) for f in frames
        ]
        for v in variants:
            backbone = build_backbone(v.config(size))
            ms = _time_backbone(backbone, frames[0].image)
            pooled, fmap = _pool(backbone, frames)
            for split in splits:
                folds = _folds(names, split)
                for standard in standardize:
                    for objective in objectives:
                        acc, auc, acc_full, per_frame = _score(
                            frames, pooled, labels, folds, objective, standard
                        )
                        r = StudyResult(
                            v.label, size, split, objective, standard, backbone.feature_dim,
                            fmap, acc, auc, acc_full, ms, per_frame,
                        )  # fmt: skip
                        results.append(r)
                        if log:
                            print(
                                f"{r.variant} {size} {split} {objective} std={standard}: "
                                f"acc {acc:.3f} auroc {auc:.3f} acc_all {acc_full:.3f}",
                                file=sys.stderr,
                                flush=True,
                            )
    return results


_COLUMNS: tuple[tuple[str, str], ...] = (
    ("fixed", "trav"), ("fixed", "wvn"), ("loso", "trav"), ("loso", "wvn"),
)  # fmt: skip


def format_table(results: Sequence[StudyResult]) -> str:
    """Fixed-width table: one row per variant, size and standardisation; ``acc/auroc`` per
    ``split-objective`` column, then ``acc_all`` of the fixed split's ``trav`` objective."""
    keys: dict[tuple[str, int, bool], dict[tuple[str, str], StudyResult]] = {}
    for r in results:
        keys.setdefault((r.variant, r.size, r.standardize), {})[(r.split, r.objective)] = r
    head = f"{'variant':<16} {'size':>4} {'std':>3} {'E':>4} {'map':>5} {'ms':>6}"
    head += "".join(f" {f'{s}-{o}':>11}" for s, o in _COLUMNS) + f" {'acc_all':>7}"
    lines = [head, " " * 42 + "".join(f" {'acc auroc':>11}" for _ in _COLUMNS)]
    for (variant, size, std), row in keys.items():
        any_r = next(iter(row.values()))
        fmap = f"{any_r.feature_map[0]}x{any_r.feature_map[1]}"
        line = (
            f"{variant:<16} {size:>4} {'y' if std else 'n':>3} {any_r.feature_dim:>4} {fmap:>5} "
            f"{any_r.ms_per_image:>6.1f}"
        )
        for col in _COLUMNS:
            cell = row.get(col)
            line += f" {cell.pixel_accuracy:.3f} {cell.auroc:.3f}" if cell else f" {'-':>11}"
        full = row.get(("fixed", "trav"))
        line += f" {full.pixel_accuracy_full:>7.3f}" if full else f" {'-':>7}"
        lines.append(line)
    return "\n".join(lines)


def _default_root() -> Path:
    shared = os.environ.get("WVN_SHARED_DATA")
    base = Path(shared) if shared else Path(__file__).resolve().parents[4] / "shared" / "data"
    return base / "rugd"


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m wvn.eval.feature_study [--json OUT] [--root DIR] [--sizes 224 448]``."""
    parser = argparse.ArgumentParser(description="Proxy feature study on RUGD frames (Study 3).")
    parser.add_argument("--root", type=Path, default=_default_root(), help="RUGD folder")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--sizes", type=int, nargs="+", default=[224, 448], help="input sizes")
    parser.add_argument(
        "--no-standardize-too", action="store_true",
        help="also score every variant without per-channel standardisation",
    )  # fmt: skip
    parser.add_argument(
        "--vit", action="append", default=[], metavar="NAME=PATH",
        help="also evaluate a ViT backbone with local weights, e.g. "
        "dino_vits8=/ckpt/dino_deitsmall8_pretrain.pth",
    )  # fmt: skip
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # steadier relative timings on shared machines
    variants = default_variants()
    for item in args.vit:
        name, _, path = item.partition("=")
        variants.append(Variant(name, weights=path))
    t0 = time.perf_counter()
    standardize = (True, False) if args.no_standardize_too else (True,)
    results = run_study(args.root, variants, args.sizes, standardize=standardize)
    print(format_table(results))
    print(f"# {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if args.json is not None:
        payload = {
            "train_frames": TRAIN_FRAMES,
            "test_frames": TEST_FRAMES,
            "logreg_C": LOGREG_C,
            "pca_rank": PCA_RANK,
            "k_sigma": K_SIGMA,
            "results": [asdict(r) for r in results],
        }
        args.json.write_text(json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
