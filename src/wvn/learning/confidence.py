"""Confidence from the reconstruction loss (paper III-D.1).

A Gaussian ``N(mu_pos, sigma_pos)`` is fitted to the reconstruction losses of the supervised
(positive, ``label != 0``) segments of a batch, and every loss ``L`` is mapped to a confidence in
``[0, 1]``:

* ``gaussian`` (the paper): ``c = 1`` for ``L < mu``, else
  ``c = exp(-(L - mu)^2 / (2 (sigma k_sigma)^2))``. (The paper prints the exponent without its
  minus sign; the intended form, with it, is used here.)
* ``linear`` (the reference implementation's ramp): ``c = 1`` up to ``lo = max(mu + (k_sigma - 1)
  sigma, 0)``, falling linearly to ``c = 0`` at ``hi = mu + (k_sigma + 1) sigma``; ``c = 0.5`` at
  ``mu + k_sigma sigma``.

``sigma`` is the population standard deviation (``1 / n_trav``, as in the paper's equation).
:class:`ConfidenceGenerator` keeps the fitted statistics, optionally smoothed across batches by an
exponential moving average of ``mu`` and ``sigma^2`` (``ConfidenceConfig.momentum``; 0 = per batch).

Example:
    >>> gaussian_confidence(torch.tensor([0.5, 1.0, 2.0]), mu=1.0, sigma=0.5, k_sigma=2.0)
    tensor([1.0000, 1.0000, 0.6065])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from wvn.config import ConfidenceConfig
from wvn.errors import InputError

__all__ = [
    "ConfidenceGenerator",
    "ConfidenceStats",
    "confidence_from_loss",
    "confidence_of",
    "fit_positive_gaussian",
    "gate_traversability",
    "gaussian_confidence",
    "linear_confidence",
]

_EPS = 1e-12
"""Floor on ``sigma k_sigma`` and the ramp width; a zero spread gives a step at ``mu``."""


def gaussian_confidence(loss: Tensor, mu: float, sigma: float, k_sigma: float) -> Tensor:
    """Unnormalised Gaussian likelihood of ``loss``, and 1 below the mean (paper III-D.1).

    Args:
        loss: ``(N,)`` reconstruction losses ``L_reco``.
        mu: mean ``mu_pos`` of the positives' losses.
        sigma: standard deviation ``sigma_pos`` of the positives' losses.
        k_sigma: scale of ``sigma`` (``k_sigma``).

    Returns:
        ``(N,)`` confidence in ``[0, 1]``: ``exp(-(L - mu)^2 / (2 (sigma k_sigma)^2))``, 1 where
        ``L < mu``.
    """
    scale = max(sigma * k_sigma, _EPS)
    c = torch.exp(-((loss - mu) ** 2) / (2.0 * scale**2))
    return torch.where(loss < mu, torch.ones_like(c), c)


def linear_confidence(loss: Tensor, mu: float, sigma: float, k_sigma: float) -> Tensor:
    """The reference implementation's linear ramp of confidence over the loss.

    Args:
        loss: ``(N,)`` reconstruction losses.
        mu: mean of the positives' losses.
        sigma: standard deviation of the positives' losses.
        k_sigma: shift of the ramp's centre, in ``sigma``.

    Returns:
        ``(N,)`` confidence: 1 up to ``lo = max(mu + (k_sigma - 1) sigma, 0)``, 0 from
        ``hi = mu + (k_sigma + 1) sigma``, linear in between (0.5 at ``mu + k_sigma sigma``).
    """
    lo = max(mu + (k_sigma - 1.0) * sigma, 0.0)
    hi = mu + (k_sigma + 1.0) * sigma
    return 1.0 - torch.clamp((loss - lo) / max(hi - lo, _EPS), 0.0, 1.0)


def confidence_from_loss(loss: Tensor, mu: float, sigma: float, cfg: ConfidenceConfig) -> Tensor:
    """Dispatch on ``cfg.method`` to :func:`gaussian_confidence` or :func:`linear_confidence`."""
    fn = gaussian_confidence if cfg.method == "gaussian" else linear_confidence
    return fn(loss, mu, sigma, cfg.k_sigma)


def fit_positive_gaussian(loss: Tensor, positive: Tensor) -> tuple[float, float] | None:
    """Mean and population standard deviation of ``loss[positive]``; ``None`` without positives.

    Args:
        loss: ``(N,)`` reconstruction losses.
        positive: ``(N,)`` bool, the supervised segments (``label != 0``).
    """
    if loss.shape != positive.shape or positive.dtype != torch.bool:
        raise InputError(
            f"loss and positive must be (N,) float and (N,) bool, got {tuple(loss.shape)} "
            f"{loss.dtype} and {tuple(positive.shape)} {positive.dtype}"
        )
    pos = loss[positive].detach().double()
    if pos.numel() == 0:
        return None
    mu = pos.mean()
    return float(mu), float(((pos - mu) ** 2).mean().sqrt())


@dataclass(frozen=True)
class ConfidenceStats:
    """Fitted statistics of the positives' reconstruction loss."""

    mu: float
    """``mu_pos``."""
    sigma: float
    """``sigma_pos``."""
    n_updates: int
    """Batches that contributed."""


class ConfidenceGenerator:
    """Fits ``N(mu_pos, sigma_pos)`` on each batch's positive losses and maps losses to confidence.

    Before the first fit there are no statistics and every confidence is 0 (nothing is known).

    Args:
        cfg: method, ``k_sigma`` and ``momentum`` (EMA of ``mu`` and ``sigma^2``; 0 = per batch).
    """

    def __init__(self, cfg: ConfidenceConfig) -> None:
        self.cfg = cfg
        self.stats: ConfidenceStats | None = None

    def update(self, loss: Tensor, positive: Tensor) -> Tensor:
        """Fit the statistics on ``loss[positive]`` (kept as they were if there is no positive),
        then return the ``(N,)`` confidence of every ``loss``."""
        fit = fit_positive_gaussian(loss, positive)
        if fit is not None:
            mu, sigma = fit
            old, m = self.stats, self.cfg.momentum
            if old is None or m == 0.0:
                self.stats = ConfidenceStats(mu, sigma, 1 if old is None else old.n_updates + 1)
            else:
                var = m * old.sigma**2 + (1.0 - m) * sigma**2
                self.stats = ConfidenceStats(
                    m * old.mu + (1.0 - m) * mu, math.sqrt(var), old.n_updates + 1
                )
        return self(loss.detach())

    def __call__(self, loss: Tensor) -> Tensor:
        """``(N,)`` confidence of ``loss`` under the current statistics, without updating them."""
        return confidence_of(loss, self.stats, self.cfg)

    def reset(self) -> None:
        """Forget the statistics."""
        self.stats = None

    def state_dict(self) -> dict[str, Any]:
        """Plain values, loadable with ``torch.load(weights_only=True)``."""
        s = self.stats
        return {
            "fitted": s is not None,
            "mu": s.mu if s else 0.0,
            "sigma": s.sigma if s else 0.0,
            "n_updates": s.n_updates if s else 0,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        if state["fitted"]:
            self.stats = ConfidenceStats(
                float(state["mu"]), float(state["sigma"]), int(state["n_updates"])
            )
        else:
            self.stats = None


def confidence_of(loss: Tensor, stats: ConfidenceStats | None, cfg: ConfidenceConfig) -> Tensor:
    """``(N,)`` confidence of ``loss`` under ``stats``; zeros when nothing was fitted yet."""
    if stats is None:
        return torch.zeros_like(loss)
    return confidence_from_loss(loss, stats.mu, stats.sigma, cfg)


def gate_traversability(
    traversability: Tensor, confidence: Tensor, threshold: float, gate: float
) -> Tensor:
    """``traversability`` with every segment of confidence under ``gate`` capped at
    ``threshold * confidence / gate``: below the threshold (untraversable), the more so the more
    novel; segments at or above ``gate`` are returned as they are. ``gate`` 0: unchanged.

    Example:
        >>> gate_traversability(torch.tensor([0.9, 0.9, 0.1]), torch.tensor([1.0, 0.05, 0.05]),
        ...                     threshold=0.2, gate=0.1)
        tensor([0.9000, 0.1000, 0.1000])
    """
    if gate <= 0.0:
        return traversability
    cap = threshold * confidence / gate
    return torch.where(confidence < gate, torch.minimum(traversability, cap), traversability)
