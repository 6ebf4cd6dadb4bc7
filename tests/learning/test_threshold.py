"""Adaptive threshold: the exact rule on known ROCs, and the self-supervised samples."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wvn.config import load_config_dict
from wvn.errors import ConfigError, InputError
from wvn.learning.threshold import (
    adaptive_threshold,
    calibration_mask,
    log_odds_midpoint,
    lower_threshold,
    midpoint_threshold,
    pu_threshold,
    roc_samples,
    threshold_at_fpr,
    weighted_median,
    youden_threshold,
)

# 5 positives, 4 negatives, sorted by score
SCORES = np.array([0.95, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2])
LABELS = np.array([1, 1, 0, 1, 0, 1, 0, 1, 0])
# threshold: FPR (score >= t) -> 0.95: 0, 0.9: 0, 0.8: .25, 0.7: .25, 0.6: .5, 0.5: .5, 0.4: .75


@pytest.mark.parametrize(
    ("fpr", "expected"),
    [
        (0.0, 0.9),
        (0.1, 0.9),
        (0.25, 0.7),
        (0.3, 0.7),
        (0.5, 0.5),
        (0.74, 0.5),
        (0.75, 0.3),
        (1.0, 0.2),
    ],
)
def test_lowest_threshold_within_the_fpr_budget(fpr: float, expected: float) -> None:
    assert threshold_at_fpr(SCORES, LABELS, fpr) == expected


def test_the_rule_matches_its_definition_on_random_data() -> None:
    rng = np.random.default_rng(0)
    scores = rng.random(200)
    labels = (rng.random(200) < scores).astype(int)
    t = threshold_at_fpr(scores, labels, 0.15)
    neg = scores[labels == 0]
    assert (neg >= t).mean() <= 0.15
    below = scores[scores < t].max()  # the next lower score breaks the budget
    assert (neg >= below).mean() > 0.15


def test_ties_and_order_do_not_matter() -> None:
    perm = np.random.default_rng(1).permutation(SCORES.size)
    assert threshold_at_fpr(SCORES[perm], LABELS[perm], 0.3) == 0.7
    # tied scores are one ROC point: no threshold splits them
    scores, labels = np.array([0.9, 0.5, 0.5, 0.1]), np.array([1, 1, 0, 0])
    assert threshold_at_fpr(scores, labels, 0.4) == 0.9


def test_budget_unreachable_classifies_nothing() -> None:
    scores, labels = np.array([0.9, 0.5]), np.array([0, 1])
    t = threshold_at_fpr(scores, labels, 0.1)
    assert t > 0.9 and t == np.nextafter(0.9, 1.0)


def test_invalid_inputs_are_rejected() -> None:
    with pytest.raises(InputError, match="positives and negatives, got 2 positives and 0"):
        threshold_at_fpr(np.array([0.1, 0.2]), np.array([1, 1]), 0.1)
    with pytest.raises(InputError, match="binary"):
        threshold_at_fpr(np.array([0.1, 0.2]), np.array([0, 2]), 0.1)
    with pytest.raises(InputError, match=r"\(2,\) and \(3,\)"):
        threshold_at_fpr(np.array([0.1, 0.2]), np.array([0, 1, 0]), 0.1)
    with pytest.raises(InputError, match="fpr must lie"):
        threshold_at_fpr(np.array([0.1, 0.2]), np.array([0, 1]), 1.5)


def test_roc_samples_positives_supervised_negatives_unconfident() -> None:
    trav = torch.tensor([0.9, 0.8, 0.7, 0.2, 0.1])
    labels = torch.tensor([0.6, 0.0, 0.0, 1.0, 0.0])
    conf = torch.tensor([0.1, 0.9, 0.4, 0.0, 0.49])
    scores, binary = roc_samples(trav, labels, conf)
    # segment 1 (unsupervised, confident) is neither; a supervised segment is positive whatever c
    np.testing.assert_allclose(scores, [0.9, 0.7, 0.2, 0.1], rtol=1e-6)
    assert binary.tolist() == [1, 0, 1, 0]
    assert adaptive_threshold(trav, labels, conf, 0.5) == pytest.approx(0.2)
    assert adaptive_threshold(trav, labels, torch.ones(5), 0.5) is None


def test_slowed_supervised_segments_are_negatives_above_positive_label() -> None:
    # segment 0 was walked but the robot was slowed there (label 0.2): a negative at 0.5
    trav = torch.tensor([0.6, 0.9, 0.8, 0.3, 0.1])
    labels = torch.tensor([0.2, 1.0, 0.9, 0.0, 0.0])
    conf = torch.tensor([0.9, 0.9, 0.9, 0.9, 0.1])
    scores, binary = roc_samples(trav, labels, conf, positive_label=0.5)
    np.testing.assert_allclose(scores, [0.6, 0.9, 0.8, 0.1], rtol=1e-6)
    assert binary.tolist() == [0, 1, 1, 0]
    # the paper's rule (0): the slowed segment is a positive
    assert roc_samples(trav, labels, conf)[1].tolist() == [1, 1, 1, 0]
    paper = midpoint_threshold(trav, labels)
    slowed = midpoint_threshold(trav, labels, positive_label=0.5)
    assert paper is not None and slowed is not None
    # positives 0.8, 0.9 against negatives 0.6, 0.3, 0.1: median positive rises, negative rises
    expected = log_odds_midpoint(np.array([0.9, 0.8]), np.array([0.6, 0.3, 0.1]))
    assert slowed == pytest.approx(expected)
    assert slowed != pytest.approx(paper)


def test_pu_threshold_is_half_the_mean_positive_score() -> None:
    trav = torch.tensor([0.9, 0.7, 0.3, 0.1])
    labels = torch.tensor([1.0, 0.9, 0.2, 0.0])
    assert pu_threshold(trav, labels) == pytest.approx(0.5 * (0.9 + 0.7 + 0.3) / 3)
    # the slowed segment (label 0.2) is no positive at positive_label 0.5
    assert pu_threshold(trav, labels, positive_label=0.5) == pytest.approx(0.4)
    assert pu_threshold(trav, torch.zeros(4)) is None


def test_pu_fraction_sets_the_posterior_the_rule_calls_traversable() -> None:
    trav = torch.tensor([0.9, 0.7, 0.5, 0.45, 0.4, 0.05])
    labels = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert pu_threshold(trav, labels, fraction=0.35) == pytest.approx(0.35 * 0.8)
    assert pu_threshold(trav, labels, fraction=1.0) == pytest.approx(0.8)
    # inside lower: the lower PU threshold is taken where it is still the lower rule
    conf = torch.tensor([1.0, 1.0, 0.9, 0.9, 0.9, 0.0])
    assert lower_threshold(trav, labels, conf, pu_fraction=0.35) == pytest.approx(0.28)
    # a fraction that falls below the novel segments' scores gives way to the midpoint
    mid = midpoint_threshold(trav, labels)
    assert lower_threshold(trav, labels, conf, pu_fraction=0.05) == pytest.approx(mid)
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(InputError, match="fraction must lie in"):
            pu_threshold(trav, labels, fraction=bad)
    with pytest.raises(ConfigError, match=r"learning\.pu_fraction"):
        load_config_dict({"learning": {"pu_fraction": 0.0}})


def test_lower_threshold_takes_whichever_rule_is_lower() -> None:
    # dense supervision: the unsupervised segments are obstacles; the positives sit near 1, so
    # half their mean (PU) is high and the midpoint is the lower
    trav = torch.tensor([0.99, 0.99, 0.98, 0.01, 0.001, 0.001])
    labels = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    mid, pu = midpoint_threshold(trav, labels), pu_threshold(trav, labels)
    assert mid is not None and pu is not None and mid < pu
    assert lower_threshold(trav, labels) == pytest.approx(mid)
    # footprints only: most unsupervised segments are traversable ground at mid scores, which
    # lifts the midpoint above half the positives' mean
    trav = torch.tensor([0.9, 0.8, 0.5, 0.45, 0.4, 0.05])
    labels = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    mid, pu = midpoint_threshold(trav, labels), pu_threshold(trav, labels)
    assert mid is not None and pu is not None and pu < mid
    assert lower_threshold(trav, labels) == pytest.approx(pu)
    assert lower_threshold(trav, torch.ones(6)) is None  # no negatives: no midpoint
    # the novel segments (confidence 0) score 0.05: the PU rule lies above them and is used
    conf = torch.tensor([1.0, 1.0, 0.9, 0.9, 0.9, 0.0])
    assert lower_threshold(trav, labels, conf) == pytest.approx(pu)
    # untrained heads: positives barely above the rest, half their mean below the novel ones
    flat = torch.tensor([0.5, 0.45, 0.4, 0.35, 0.3, 0.3])
    mid = midpoint_threshold(flat, labels)
    assert mid is not None and pu_threshold(flat, labels) == pytest.approx(0.2375)
    assert lower_threshold(flat, labels) == pytest.approx(0.2375)  # unguarded: all traversable
    assert lower_threshold(flat, labels, conf) == pytest.approx(mid)
    assert lower_threshold(trav, torch.zeros(6)) is None


def test_unconfident_midpoint_weighs_negatives_by_one_minus_confidence() -> None:
    # two unsupervised segments: a confident one that looks like the positives (0.6) and an
    # unconfident one (0.01); weighted by 1 - c the negatives' median is the unconfident one
    trav = torch.tensor([0.99, 0.99, 0.6, 0.6, 0.6, 0.01])
    labels = torch.tensor([1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    conf = torch.tensor([1.0, 1.0, 0.95, 0.95, 0.95, 0.0])
    plain = midpoint_threshold(trav, labels)
    weighted = midpoint_threshold(trav, labels, confidence=conf)
    assert plain == pytest.approx(log_odds_midpoint(np.array([0.99, 0.99]), np.array([0.6])))
    assert weighted == pytest.approx(log_odds_midpoint(np.array([0.99, 0.99]), np.array([0.01])))
    assert midpoint_threshold(trav, labels, confidence=torch.ones(6)) is None
    assert weighted_median(np.array([3.0, 1.0, 2.0]), np.array([1.0, 1.0, 1.0])) == 2.0


def test_youden_threshold_maximises_tpr_minus_fpr() -> None:
    # positives 0.9, 0.7, 0.2; unconfident negatives 0.5, 0.3, 0.1; the confident unsupervised
    # 0.95 is no negative. J at 0.9: 1/3, at 0.7: 2/3, at 0.5: 1/3, at 0.2: 1/3
    trav = torch.tensor([0.9, 0.7, 0.2, 0.5, 0.3, 0.1, 0.95])
    labels = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    conf = torch.tensor([1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.9])
    assert youden_threshold(trav, labels, conf) == pytest.approx(0.7)
    assert youden_threshold(trav, labels, torch.ones(7)) is None


def test_calibration_mask_is_fixed_per_segment_and_holds_the_fraction() -> None:
    a = calibration_mask(7, 5000, 0.2)
    assert a.dtype == bool and a.shape == (5000,)
    assert np.array_equal(a, calibration_mask(7, 5000, 0.2))  # the same segments every call
    assert abs(a.mean() - 0.2) < 0.02
    assert not np.array_equal(a, calibration_mask(8, 5000, 0.2))  # other nodes, other segments
    # a node's first segments are held out whatever its length (a relabelled node keeps them)
    assert np.array_equal(calibration_mask(7, 100, 0.2), a[:100])
    assert not calibration_mask(7, 100, 0.0).any()
    assert calibration_mask(7, 100, 1.0).all()
    with pytest.raises(InputError, match="fraction"):
        calibration_mask(7, 10, 1.5)
