"""Evaluation metrics of the paper's offline studies (V-D): pixel accuracy and AUROC.

Accuracy is computed in image space, pixel-wise (paper: "as opposed to segment-wise"), over the
pixels where ground truth is known. Both metrics return ``nan`` when they are undefined (no valid
pixel; a single class for AUROC), so a study can average many images with ``np.nanmean``.

Example:
    >>> pixel_accuracy(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1], [1, 1]], bool))
    0.75
    >>> auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1]))
    0.75
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.stats import rankdata

from wvn.errors import InputError

__all__ = ["auroc", "best_threshold_accuracy", "pixel_accuracy"]


def pixel_accuracy(
    pred_mask: np.ndarray, gt_mask: np.ndarray, valid: np.ndarray | None = None
) -> float:
    """Fraction of valid pixels where the predicted and ground-truth traversability agree.

    Args:
        pred_mask: ``(H, W)`` (any shape) bool or 0/1, predicted traversable.
        gt_mask: same shape, ground-truth traversable.
        valid: same shape bool, pixels with known ground truth; ``None`` = all.

    Returns:
        Accuracy in ``[0, 1]``; ``nan`` if no pixel is valid.

    Raises:
        InputError: shapes differ or a mask is not binary.
    """
    pred, gt = np.asarray(pred_mask), np.asarray(gt_mask)
    if pred.shape != gt.shape or (valid is not None and np.shape(valid) != gt.shape):
        shape_v = None if valid is None else np.shape(valid)
        raise InputError(
            f"pred_mask, gt_mask and valid must have one shape, got {pred.shape}, {gt.shape}, "
            f"{shape_v}"
        )
    for name, m in (("pred_mask", pred), ("gt_mask", gt)):
        if m.dtype != bool and not np.isin(m, (0, 1)).all():
            raise InputError(f"{name} must be bool or 0/1, got values {np.unique(m)[:5]}")
    keep = np.ones(gt.shape, bool) if valid is None else np.asarray(valid, bool)
    n = int(keep.sum())
    if n == 0:
        return float("nan")
    return float(((pred.astype(bool) == gt.astype(bool)) & keep).sum() / n)


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` against binary ``labels``.

    Computed as the Mann-Whitney statistic from the scores' ranks (ties share their mean rank,
    so a tie between a positive and a negative counts one half): the same value as
    ``sklearn.metrics.roc_auc_score``, ~4x faster on the million-pixel arrays of an evaluation.

    Args:
        scores: ``(N,)`` finite, higher = more likely positive (traversable).
        labels: ``(N,)`` bool or 0/1.

    Returns:
        AUROC in ``[0, 1]``; ``nan`` if only one class is present.

    Raises:
        InputError: shapes differ, labels are not binary or a score is not finite.
    """
    if np.shape(scores) != np.shape(labels):
        raise InputError(
            f"scores and labels must have one shape, got {np.shape(scores)} and {np.shape(labels)}"
        )
    s, y = np.asarray(scores).ravel(), np.asarray(labels).ravel()
    if y.dtype != bool and not np.isin(y, (0, 1)).all():
        raise InputError(f"labels must be bool or 0/1, got values {np.unique(y)[:5]}")
    if not np.issubdtype(s.dtype, np.floating):
        s = s.astype(np.float64)
    if not np.isfinite(s).all():
        raise InputError("scores must be finite, got NaN or infinity")
    positive = y.astype(bool)
    n_pos = int(positive.sum())
    n_neg = positive.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    rank_sum = float(rankdata(s)[positive].sum())
    return (rank_sum - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg)


def best_threshold_accuracy(
    scores: NDArray[np.floating], labels: NDArray[np.bool_]
) -> tuple[float, float]:
    """``(accuracy, threshold)``: the best pixel accuracy of ``scores >= threshold`` against
    ``labels`` (both ``(N,)``) over all thresholds, and the threshold reaching it.

    An oracle on the data it is scored on (diagnosis only: it says how much accuracy a better
    threshold could give, separating the threshold rule from the ranking). ``(nan, nan)`` if empty.
    """
    s = np.asarray(scores, np.float64).ravel()
    y = np.asarray(labels, bool).ravel()
    if s.size == 0:
        return float("nan"), float("nan")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    # predicting the first k (highest) traversable: k = 0..N, only at ends of runs of equal scores
    ends = np.concatenate([[0], np.flatnonzero(np.diff(s) != 0) + 1, [s.size]])
    tp = np.concatenate([[0], np.cumsum(y)])[ends]
    fp = ends - tp
    correct = tp + (int((~y).sum()) - fp)
    best = int(np.argmax(correct))
    k = int(ends[best])
    thr = float(s[k - 1]) if k > 0 else float(np.nextafter(s[0], np.inf))
    return float(correct[best] / s.size), thr
