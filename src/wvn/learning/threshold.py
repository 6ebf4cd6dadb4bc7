"""Self-supervised adaptive traversability threshold (paper III-D.2).

The ROC of the predicted traversability is computed on the segments of a training batch, with the
supervised segments (``label != 0``) as positives and the unsupervised segments whose confidence is
below 0.5 as negatives; the threshold is read off where the false-positive rate reaches the target
(``LearningConfig.fpr``, 0.15 in the paper).

A supervised segment whose label is below ``positive_label`` (the robot was slowed or stopped
there: mud, water) is a negative for both rules here, not a positive: the robot's own
measurement says it is not traversable. ``positive_label = 0`` gives the paper's rule, where every
supervised segment is a positive.

Rule of :func:`threshold_at_fpr`: a sample is classified positive when ``score >= threshold``
(the convention of ``sklearn.metrics.roc_curve``). Among the ROC's thresholds (every distinct score,
``drop_intermediate=False``) the *lowest* one whose FPR is ``<= fpr`` is returned: it gives the
highest TPR the FPR budget allows. If even the highest score gives an FPR above the budget, the
result is the next float above the highest score, so nothing is classified positive.

Example:
    >>> threshold_at_fpr(np.array([0.9, 0.8, 0.7, 0.6, 0.3]), np.array([1, 1, 0, 1, 0]), 0.5)
    0.6
"""

from __future__ import annotations

import numpy as np
from sklearn.metrics import roc_curve
from torch import Tensor

from wvn.errors import InputError

__all__ = [
    "NEGATIVE_CONFIDENCE",
    "adaptive_threshold",
    "calibration_mask",
    "log_odds",
    "log_odds_midpoint",
    "lower_threshold",
    "midpoint_threshold",
    "pu_threshold",
    "roc_samples",
    "sigmoid",
    "threshold_at_fpr",
    "weighted_median",
    "youden_threshold",
]

NEGATIVE_CONFIDENCE = 0.5
"""Unsupervised segments with confidence below this are the ROC's negatives (paper III-D.2)."""


def threshold_at_fpr(scores: np.ndarray, labels: np.ndarray, fpr: float) -> float:
    """Lowest ROC threshold whose false-positive rate is at most ``fpr`` (see the module rule).

    Args:
        scores: ``(N,)`` scores, higher = more positive.
        labels: ``(N,)`` binary labels (bool or 0/1), both classes present.
        fpr: target false-positive rate in ``[0, 1]``.

    Raises:
        InputError: shapes differ, labels are not binary, a class is missing, or ``fpr`` is
            outside ``[0, 1]``.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels)
    if scores.ndim != 1 or scores.shape != labels.shape:
        raise InputError(
            f"scores and labels must be equal (N,) arrays, got {scores.shape} and {labels.shape}"
        )
    if not np.isin(labels, (0, 1)).all():
        raise InputError(f"labels must be binary (0/1), got values {np.unique(labels)[:5]}")
    n_pos = int((labels == 1).sum())
    if n_pos == 0 or n_pos == labels.size:
        raise InputError(
            f"threshold_at_fpr needs positives and negatives, got {n_pos} positives and "
            f"{labels.size - n_pos} negatives"
        )
    if not 0.0 <= fpr <= 1.0:
        raise InputError(f"fpr must lie in [0, 1], got {fpr}")
    fprs, _, thresholds = roc_curve(labels.astype(np.int64), scores, drop_intermediate=False)
    # fprs is non-decreasing while thresholds decrease; index 0 is (fpr 0, threshold +inf).
    i = int(np.searchsorted(fprs, fpr, side="right")) - 1
    if i <= 0:
        return float(np.nextafter(scores.max(), np.inf))
    return float(thresholds[i])


def _split(labels: Tensor, positive_label: float) -> tuple[Tensor, Tensor]:
    """``(positive, slowed)`` masks: supervised segments at or above ``positive_label``, and the
    supervised ones below it."""
    supervised = labels != 0
    positive = supervised & (labels >= positive_label)
    return positive, supervised & ~positive


def roc_samples(
    traversability: Tensor, labels: Tensor, confidence: Tensor, positive_label: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Self-supervised ROC samples of a batch.

    Args:
        traversability: ``(N,)`` predicted traversability.
        labels: ``(N,)`` supervision, 0 = unsupervised.
        confidence: ``(N,)`` confidence.
        positive_label: supervised labels below this are negatives (see the module docstring).

    Returns:
        ``(scores (M,), binary labels (M,))`` over the positives (``label >= positive_label``,
        ``label != 0``) and the negatives (supervised below ``positive_label``, or unsupervised
        with ``confidence < 0.5``); other segments are left out.
    """
    positive, slowed = _split(labels, positive_label)
    negative = slowed | ((labels == 0) & (confidence < NEGATIVE_CONFIDENCE))
    keep = positive | negative
    scores = traversability.detach()[keep].double().cpu().numpy()
    return scores, positive[keep].cpu().numpy().astype(np.int64)


def youden_threshold(
    traversability: Tensor, labels: Tensor, confidence: Tensor, positive_label: float = 0.0
) -> float | None:
    """The threshold of the batch's self-supervised ROC (:func:`roc_samples`) that maximises
    Youden's J = TPR - FPR: the paper's positives and negatives, without a target FPR; ``None``
    if a class is empty.

    Example:
        >>> import torch
        >>> trav = torch.tensor([0.9, 0.8, 0.4, 0.3, 0.1])
        >>> labels = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0])
        >>> round(youden_threshold(trav, labels, torch.zeros(5)), 3)
        0.8
    """
    scores, binary = roc_samples(traversability, labels, confidence, positive_label)
    n_pos = int(binary.sum())
    if n_pos == 0 or n_pos == binary.size:
        return None
    fprs, tprs, thresholds = roc_curve(binary, scores, drop_intermediate=False)
    return float(thresholds[int(np.argmax(tprs - fprs))])


def adaptive_threshold(
    traversability: Tensor,
    labels: Tensor,
    confidence: Tensor,
    fpr: float,
    positive_label: float = 0.0,
) -> float | None:
    """:func:`threshold_at_fpr` on the batch's :func:`roc_samples`; ``None`` if a class is empty."""
    scores, binary = roc_samples(traversability, labels, confidence, positive_label)
    n_pos = int(binary.sum())
    if n_pos == 0 or n_pos == binary.size:
        return None
    return threshold_at_fpr(scores, binary, fpr)


LOGIT_CLIP = 1e-6
"""Scores are clipped to ``[LOGIT_CLIP, 1 - LOGIT_CLIP]`` before taking their log-odds."""


def _logit(p: np.ndarray) -> np.ndarray:
    q = np.clip(np.asarray(p, dtype=np.float64), LOGIT_CLIP, 1.0 - LOGIT_CLIP)
    return np.log(q / (1.0 - q))


def log_odds(p: float) -> float:
    """``log(p / (1 - p))`` of a score, clipped to ``[LOGIT_CLIP, 1 - LOGIT_CLIP]`` first."""
    return float(_logit(np.array(p)))


def sigmoid(z: float) -> float:
    """The inverse of :func:`log_odds` (up to the clipping)."""
    return float(1.0 / (1.0 + np.exp(-z)))


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """The lower weighted median: the smallest value whose cumulative weight reaches half.

    Raises:
        InputError: no positive weight.

    Example:
        >>> weighted_median(np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.0, 4.0]))
        3.0
    """
    v, w = np.asarray(values, dtype=np.float64).ravel(), np.asarray(weights, np.float64).ravel()
    if v.shape != w.shape or not (w.sum() > 0):
        raise InputError(f"weighted_median needs positive total weight, got {w.sum()}")
    order = np.argsort(v, kind="stable")
    cum = np.cumsum(w[order])
    return float(v[order][int(np.searchsorted(cum, 0.5 * cum[-1]))])


def log_odds_midpoint(
    positive: np.ndarray, negative: np.ndarray, negative_weights: np.ndarray | None = None
) -> float:
    """The score halfway, in log-odds, between the median positive and the median negative.

    ``sigmoid((median(logit(positive)) + median(logit(negative))) / 2)``: the decision boundary
    of two equally wide, equally likely classes in log-odds space. Medians make it indifferent to
    how far the tails reach, which is what moves with the number of learning steps. With
    ``negative_weights`` the negatives' median is weighted (:func:`weighted_median`).

    Raises:
        InputError: a class is empty.

    Example:
        >>> round(log_odds_midpoint(np.array([0.9, 0.8, 0.7]), np.array([0.2, 0.1, 0.01])), 3)
        0.4
    """
    pos, neg = np.asarray(positive).ravel(), np.asarray(negative).ravel()
    if pos.size == 0 or neg.size == 0:
        raise InputError(
            f"log_odds_midpoint needs positives and negatives, got {pos.size} and {neg.size}"
        )
    if negative_weights is None:
        neg_centre = float(np.median(_logit(neg)))
    else:
        neg_centre = weighted_median(_logit(neg), negative_weights)
    return sigmoid(0.5 * (float(np.median(_logit(pos))) + neg_centre))


def midpoint_threshold(
    traversability: Tensor,
    labels: Tensor,
    positive_label: float = 0.0,
    confidence: Tensor | None = None,
) -> float | None:
    """:func:`log_odds_midpoint` of a batch: supervised segments (``label != 0``, at or above
    ``positive_label``) against all others; ``None`` if either is empty.

    With ``confidence``, an unsupervised segment counts as a negative with weight ``1 - c`` (the
    weight the traversability loss gives it: what looks like the supervised terrain is hardly a
    negative) and a slowed supervised one with weight 1; ``None`` also when no weight is left.
    """
    t = traversability.detach().double().cpu().numpy()
    positive = _split(labels, positive_label)[0].cpu().numpy()
    if positive.all() or not positive.any():
        return None
    if confidence is None:
        return log_odds_midpoint(t[positive], t[~positive])
    c = confidence.detach().double().cpu().numpy()
    unsupervised = (labels == 0).cpu().numpy()
    w = np.where(unsupervised, 1.0 - c, 1.0)[~positive]
    if not w.sum() > 0:
        return None
    return log_odds_midpoint(t[positive], t[~positive], w)


def pu_threshold(
    traversability: Tensor, labels: Tensor, positive_label: float = 0.0, fraction: float = 0.5
) -> float | None:
    """``fraction`` (half, by default) of the mean score of the batch's supervised positives
    (Elkan and Noto's rule for learning from positive and unlabelled data); ``None`` without
    positives.

    A model trained to tell labelled from unlabelled segments scores a traversable segment about
    ``c`` times its probability of being traversable, ``c`` being the mean score of the labelled
    ones; ``score >= c / 2`` is then ``P(traversable) >= 1 / 2``, and ``score >= fraction * c``
    is ``P(traversable) >= fraction``. Elkan & Noto, "Learning classifiers from only positive
    and unlabeled data", KDD 2008.

    Example:
        >>> import torch
        >>> round(pu_threshold(torch.tensor([0.9, 0.7, 0.1]), torch.tensor([1.0, 1.0, 0.0])), 3)
        0.4
    """
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"fraction must lie in (0, 1], got {fraction}")
    positive = _split(labels, positive_label)[0]
    if not bool(positive.any()):
        return None
    return fraction * float(traversability.detach()[positive].double().mean())


def lower_threshold(
    traversability: Tensor,
    labels: Tensor,
    confidence: Tensor | None = None,
    positive_label: float = 0.0,
    weighted_midpoint: bool = False,
    pu_fraction: float = 0.5,
) -> float | None:
    """The lower of :func:`midpoint_threshold` and :func:`pu_threshold` (at ``pu_fraction``), the
    PU rule trusted only
    above the typical score of what looks novel; ``None`` when the midpoint has no negatives or
    positives.

    Both rules err high, each where its assumption fails. The midpoint takes the unsupervised
    segments for obstacles; where the supervision is only a thin strip of footprints they are
    mostly traversable ground the robot did not walk on, their median is high and so is the
    midpoint. The PU rule takes the supervised segments for a random sample of the traversable
    ones; where the supervision is dense, training drives their scores to 1 while unseen
    traversable ground scores lower and lower, and half their mean stays near 0.5. The lower of
    the two follows the rule whose assumption holds (docs/QUALITY.md).

    While the heads have not yet pulled the positives apart (early steps, weak features), half
    their mean can fall below the scores of the novel terrain and would call it all traversable.
    With ``confidence``, the PU rule is therefore used only when it lies above the median score
    of the unsupervised segments weighted by ``1 - confidence`` (the novel ones); otherwise the
    midpoint is returned. ``weighted_midpoint`` weighs the midpoint's negatives the same way
    (``learning.midpoint_negatives: unconfident``).

    Example:
        >>> import torch
        >>> t, y = torch.tensor([0.9, 0.8, 0.7, 0.2, 0.1]), torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0])
        >>> round(lower_threshold(t, y), 3)  # midpoint 0.551, PU 0.425
        0.425
    """
    weights = confidence if weighted_midpoint else None
    midpoint = midpoint_threshold(traversability, labels, positive_label, weights)
    if midpoint is None:
        return None
    pu = pu_threshold(traversability, labels, positive_label, pu_fraction)
    if pu is None:
        return midpoint
    if confidence is not None and pu < _novel_median(traversability, labels, confidence):
        return midpoint
    return min(midpoint, pu)


def _novel_median(traversability: Tensor, labels: Tensor, confidence: Tensor) -> float:
    """Median score of the unsupervised segments weighted by ``1 - confidence`` (0 if none)."""
    unsupervised = (labels == 0).cpu().numpy()
    t = traversability.detach().double().cpu().numpy()[unsupervised]
    w = 1.0 - confidence.detach().double().cpu().numpy()[unsupervised]
    return weighted_median(t, w) if t.size and w.sum() > 0 else 0.0


def calibration_mask(node_id: int, n_segments: int, fraction: float) -> np.ndarray:
    """``(n_segments,)`` bool: the segments of mission node ``node_id`` held out of learning to
    calibrate the threshold (``learning.calibration_fraction``).

    A segment is held out when a hash of ``(node_id, index)`` falls below ``fraction``: the same
    segments on every call, about ``fraction`` of each node, independent of the batch it is in.

    Example:
        >>> calibration_mask(3, 1000, 0.2).mean().round(1)
        np.float64(0.2)
    """
    if not 0.0 <= fraction <= 1.0:
        raise InputError(f"fraction must lie in [0, 1], got {fraction}")
    key = (np.uint64(node_id) << np.uint64(32)) + np.arange(n_segments, dtype=np.uint64)
    # splitmix64 finaliser: consecutive keys spread over the whole range
    with np.errstate(over="ignore"):
        z = key + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) / float(1 << 53) < fraction
