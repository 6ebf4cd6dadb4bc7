"""Evaluation metrics: pixel accuracy and AUROC on hand-made masks and scores."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wvn.errors import InputError
from wvn.eval.metrics import auroc, pixel_accuracy


def test_pixel_accuracy_counts_agreeing_pixels() -> None:
    pred = np.array([[1, 0, 1], [0, 0, 1]], dtype=bool)
    gt = np.array([[1, 1, 1], [0, 1, 0]], dtype=bool)
    assert pixel_accuracy(pred, gt) == pytest.approx(3 / 6)
    valid = np.array([[1, 1, 1], [1, 0, 0]], dtype=bool)
    assert pixel_accuracy(pred, gt, valid) == pytest.approx(3 / 4)
    assert pixel_accuracy(pred.astype(np.uint8), gt.astype(np.uint8)) == pytest.approx(0.5)


def test_pixel_accuracy_without_valid_pixels_is_nan() -> None:
    assert math.isnan(pixel_accuracy(np.ones((2, 2)), np.ones((2, 2)), np.zeros((2, 2), bool)))


def test_pixel_accuracy_rejects_bad_inputs() -> None:
    with pytest.raises(InputError, match=r"\(2, 2\), \(2, 3\)"):
        pixel_accuracy(np.ones((2, 2)), np.ones((2, 3)))
    with pytest.raises(InputError, match="pred_mask must be bool or 0/1"):
        pixel_accuracy(np.full((2, 2), 0.5), np.ones((2, 2)))


def test_auroc_known_values() -> None:
    # pairs (pos, neg): (0.35 > 0.1), (0.35 < 0.4), (0.8 > both): 3 of 4
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), np.array([0, 0, 1, 1])) == pytest.approx(0.75)
    assert auroc(np.array([0.9, 0.1]), np.array([True, False])) == 1.0
    assert auroc(np.array([0.5, 0.5]), np.array([1, 0])) == 0.5
    assert auroc(np.array([[0.2, 0.9]]), np.array([[0, 1]])) == 1.0  # any shape, e.g. images


def test_auroc_equals_sklearn_with_ties_on_large_arrays() -> None:
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(3)
    for dtype in (np.float32, np.float64):
        s = np.round(rng.random(20000), 2).astype(dtype)  # 101 distinct values: many ties
        y = rng.random(20000) < 0.3 + 0.4 * s
        assert auroc(s, y) == pytest.approx(roc_auc_score(y, s), abs=1e-12)
    ints = rng.integers(0, 5, 500)
    y = rng.random(500) < 0.5
    assert auroc(ints, y.astype(np.uint8)) == pytest.approx(roc_auc_score(y, ints), abs=1e-12)


def test_auroc_single_class_is_nan_and_bad_inputs_raise() -> None:
    assert math.isnan(auroc(np.array([0.2, 0.3]), np.array([1, 1])))
    with pytest.raises(InputError, match=r"\(2,\) and \(3,\)"):
        auroc(np.zeros(2), np.zeros(3))
    with pytest.raises(InputError, match="labels must be bool or 0/1"):
        auroc(np.zeros(2), np.array([0, 3]))
    with pytest.raises(InputError, match="scores must be finite"):
        auroc(np.array([0.1, np.nan]), np.array([0, 1]))
