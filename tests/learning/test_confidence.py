"""Confidence from the reconstruction loss: hand-computed values of both mappings and the fit."""

from __future__ import annotations

import math

import pytest
import torch

from wvn.config import ConfidenceConfig
from wvn.errors import InputError
from wvn.learning.confidence import (
    ConfidenceGenerator,
    fit_positive_gaussian,
    gate_traversability,
    gaussian_confidence,
    linear_confidence,
)


def test_gaussian_confidence_hand_values() -> None:
    loss = torch.tensor([0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
    c = gaussian_confidence(loss, mu=1.0, sigma=0.5, k_sigma=2.0)
    # (sigma k)^2 = 1: c = exp(-(L - 1)^2 / 2) above the mean, 1 below it
    expected = [1.0, 1.0, 1.0, math.exp(-0.125), math.exp(-0.5), math.exp(-2.0)]
    torch.testing.assert_close(c, torch.tensor(expected), rtol=0, atol=1e-7)
    # the exponent is negative: confidence falls with the loss (the paper's print misses the sign)
    assert c[3] > c[4] > c[5]


def test_gaussian_confidence_k_sigma_widens() -> None:
    loss = torch.tensor([2.0])
    narrow = gaussian_confidence(loss, 1.0, 0.5, 1.0)  # exp(-1 / (2 * 0.25)) = exp(-2)
    wide = gaussian_confidence(loss, 1.0, 0.5, 4.0)  # exp(-1 / (2 * 4)) = exp(-0.125)
    assert narrow.item() == pytest.approx(math.exp(-2.0), abs=1e-7)
    assert wide.item() == pytest.approx(math.exp(-0.125), abs=1e-7)


def test_zero_sigma_is_a_step_at_the_mean() -> None:
    loss = torch.tensor([0.5, 1.0, 1.0001, 5.0])
    assert gaussian_confidence(loss, 1.0, 0.0, 2.0).tolist() == [1.0, 1.0, 0.0, 0.0]
    assert linear_confidence(loss, 1.0, 0.0, 2.0).tolist() == [1.0, 1.0, 0.0, 0.0]


def test_linear_confidence_hand_values() -> None:
    # mu = 1, sigma = 0.5, k = 2: ramp from lo = 1.5 (c = 1) to hi = 2.5 (c = 0), 0.5 at 2.0
    loss = torch.tensor([0.0, 1.5, 1.75, 2.0, 2.25, 2.5, 4.0])
    c = linear_confidence(loss, mu=1.0, sigma=0.5, k_sigma=2.0)
    torch.testing.assert_close(c, torch.tensor([1.0, 1.0, 0.75, 0.5, 0.25, 0.0, 0.0]))


def test_linear_confidence_lower_end_clipped_at_zero() -> None:
    # reference default k = 0.5: lo = max(0.2 - 0.25, 0) = 0, hi = 0.2 + 0.75 = 0.95
    c = linear_confidence(torch.tensor([0.0, 0.475, 0.95]), mu=0.2, sigma=0.5, k_sigma=0.5)
    torch.testing.assert_close(c, torch.tensor([1.0, 0.5, 0.0]))


def test_fit_uses_only_positives_and_population_std() -> None:
    loss = torch.tensor([1.0, 2.0, 3.0, 10.0])
    fit = fit_positive_gaussian(loss, torch.tensor([True, True, True, False]))
    assert fit is not None
    assert fit[0] == pytest.approx(2.0)
    assert fit[1] == pytest.approx(math.sqrt(2.0 / 3.0))  # 1/n, not 1/(n-1)
    assert fit_positive_gaussian(loss, torch.zeros(4, dtype=torch.bool)) is None
    with pytest.raises(InputError, match="bool"):
        fit_positive_gaussian(loss, torch.ones(4))


def test_generator_per_batch_fit_and_mapping() -> None:
    gen = ConfidenceGenerator(ConfidenceConfig(k_sigma=1.0, momentum=0.0))
    assert gen(torch.tensor([0.1, 5.0])).tolist() == [0.0, 0.0]  # nothing fitted yet
    loss = torch.tensor([1.0, 3.0, 4.0])  # positives 1 and 3: mu 2, sigma 1
    c = gen.update(loss, torch.tensor([True, True, False]))
    assert gen.stats is not None and (gen.stats.mu, gen.stats.sigma) == (2.0, 1.0)
    torch.testing.assert_close(c, torch.tensor([1.0, math.exp(-0.5), math.exp(-2.0)]))
    # a batch without positives keeps the statistics
    gen.update(torch.tensor([9.0]), torch.tensor([False]))
    assert (gen.stats.mu, gen.stats.sigma, gen.stats.n_updates) == (2.0, 1.0, 1)
    # momentum 0: the next batch replaces them
    gen.update(torch.tensor([5.0, 7.0]), torch.tensor([True, True]))
    assert (gen.stats.mu, gen.stats.sigma, gen.stats.n_updates) == (6.0, 1.0, 2)


def test_generator_moving_average() -> None:
    gen = ConfidenceGenerator(ConfidenceConfig(momentum=0.75))
    gen.update(torch.tensor([1.0, 3.0]), torch.tensor([True, True]))  # mu 2, var 1
    gen.update(torch.tensor([6.0, 10.0]), torch.tensor([True, True]))  # mu 8, var 4
    assert gen.stats is not None
    assert gen.stats.mu == pytest.approx(0.75 * 2 + 0.25 * 8)
    assert gen.stats.sigma == pytest.approx(math.sqrt(0.75 * 1 + 0.25 * 4))


def test_generator_linear_method_and_state_roundtrip() -> None:
    cfg = ConfidenceConfig(method="linear", k_sigma=2.0)
    gen = ConfidenceGenerator(cfg)
    gen.update(torch.tensor([0.5, 1.5]), torch.tensor([True, True]))  # mu 1, sigma 0.5
    assert gen(torch.tensor([2.0])).item() == pytest.approx(0.5)
    other = ConfidenceGenerator(cfg)
    other.load_state_dict(gen.state_dict())
    assert other.stats == gen.stats
    gen.reset()
    other.load_state_dict(gen.state_dict())
    assert other.stats is None


def test_gate_caps_the_novel_under_the_threshold_in_proportion_to_their_confidence() -> None:
    trav = torch.tensor([0.9, 0.9, 0.9, 0.05])
    conf = torch.tensor([0.2, 0.1, 0.05, 0.05])
    out = gate_traversability(trav, conf, threshold=0.3, gate=0.2)
    assert torch.allclose(out, torch.tensor([0.9, 0.15, 0.075, 0.05]))
    assert torch.equal(gate_traversability(trav, conf, 0.3, 0.0), trav)  # off
