"""Scores of per-segment predictions over pixels (predictions are constant over a segment).

- ``accuracy`` (*GT*, the paper's metric): pixel accuracy of the model's own decision over the
  test frames' pixels of known ground truth;
- ``auroc`` / ``auroc_lower``: AUROC of the score over those pixels, whole frames / lower half;
- ``horizon``: the fixed horizon line on the same pixels (its row chosen on the demonstration
  frames' ground truth for a world, as ``wvn demo``; on the training frames for RUGD);
- ``self_accuracy`` (*SELF*): pixel accuracy against the binarised self-supervision labels of the
  validation frames (a segment's label ``>= 0.5``: traversable; every pixel of a segment counts).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from sklearn.metrics import roc_auc_score

from wvn.eval.studies.data import SegmentData
from wvn.eval.studies.models import SELF_POSITIVE, Fitted

__all__ = [
    "best_row",
    "gt_accuracy",
    "gt_scores",
    "horizon_accuracy",
    "self_accuracy",
    "weighted_auroc",
]


def weighted_auroc(
    score: NDArray[np.floating], pos: NDArray[np.floating], neg: NDArray[np.floating]
) -> float:
    """AUROC of ``score`` when segment ``i`` holds ``pos[i]`` positive and ``neg[i]`` negative
    pixels (``nan`` without both classes)."""
    if pos.sum() <= 0 or neg.sum() <= 0:
        return float("nan")
    s = np.concatenate([score, score])
    y = np.concatenate([np.ones(len(score)), np.zeros(len(score))])
    w = np.concatenate([pos, neg]).astype(np.float64)
    keep = w > 0
    return float(roc_auc_score(y[keep], s[keep], sample_weight=w[keep]))


def best_row(data: SegmentData, frames: NDArray[np.integer]) -> int:
    """The horizon row (0..H; rows above it untraversable) with the best accuracy on ``frames``."""
    pos, neg = data.row_pos[frames].sum(0), data.row_neg[frames].sum(0)
    correct = np.concatenate([[0.0], np.cumsum(neg)]) + np.concatenate(
        [np.cumsum(pos[::-1])[::-1], [0.0]]
    )
    return int(np.argmax(correct))


def horizon_accuracy(data: SegmentData, frames: NDArray[np.integer], row: int) -> float:
    """Pixel accuracy on ``frames`` of calling every row ``>= row`` traversable."""
    pos, neg = data.row_pos[frames].sum(0), data.row_neg[frames].sum(0)
    total = pos.sum() + neg.sum()
    return float((neg[:row].sum() + pos[row:].sum()) / total) if total > 0 else float("nan")


def gt_accuracy(data: SegmentData, rows: NDArray[np.integer], fit: Fitted) -> float:
    """Pixel accuracy (*GT*) of ``fit``'s decisions on segments ``rows``."""
    c = data.counts[rows].astype(np.float64)
    known = c[:, 0].sum() + c[:, 1].sum()
    correct = np.where(fit.traversable, c[:, 0], c[:, 1]).sum()
    return float(correct / known) if known > 0 else float("nan")


def gt_scores(data: SegmentData, rows: NDArray[np.integer], fit: Fitted) -> dict[str, float]:
    """``accuracy`` (:func:`gt_accuracy`), ``auroc`` and ``auroc_lower`` of ``fit`` (on
    segments ``rows``)."""
    c = data.counts[rows].astype(np.float64)
    return {
        "accuracy": gt_accuracy(data, rows, fit),
        "auroc": weighted_auroc(fit.score, c[:, 0], c[:, 1]),
        "auroc_lower": weighted_auroc(fit.score, c[:, 2], c[:, 3]),
    }


def self_accuracy(data: SegmentData, rows: NDArray[np.integer], fit: Fitted) -> float:
    """Area-weighted accuracy of ``fit`` against the binarised self-supervision labels."""
    if rows.size == 0:
        return float("nan")
    y = data.labels[rows] >= SELF_POSITIVE
    a = data.area[rows].astype(np.float64)
    return float((a * (fit.traversable == y)).sum() / a.sum())
