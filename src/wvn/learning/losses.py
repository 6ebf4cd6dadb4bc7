"""Losses of the traversability and anomaly learning (paper III-D).

* :func:`reconstruction_loss`: per-segment MSE over the ``E`` channels, ``L_reco``.
* :func:`traversability_loss`: the confidence-weighted MSE ``L_trav``: a supervised segment
  (``y != 0``) counts with weight 1 against its score; an unsupervised one is regressed to 0 with
  weight ``1 - c``. The paper writes sums; like the reference implementation
  (``anomaly_balanced``) the sum is divided by the number of segments ``N`` of the batch, which is
  the scale the paper's weights ``w_trav = 0.03``, ``w_reco = 0.5`` were tuned at.
* :func:`total_loss`: ``w_trav L_trav + w_reco L_reco``, with ``L_reco`` averaged over the
  supervised segments only (the paper's ``delta_{y != 0}``: only positives are reconstructed).

Confidence enters as a constant: no gradient flows through it (as in the reference).

Example:
    >>> terms = total_loss(torch.tensor([0.5, 0.5]), torch.tensor([0.2, 4.0]),
    ...                    torch.tensor([1.0, 0.0]), torch.tensor([1.0, 0.0]), 1.0, 1.0)
    >>> round(terms.trav.item(), 4), round(terms.reco.item(), 4)
    (0.25, 0.2)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from wvn.errors import InputError

__all__ = ["LossTerms", "reconstruction_loss", "total_loss", "traversability_loss"]


@dataclass
class LossTerms:
    """Scalar loss tensors of one batch (``total`` carries the graph for ``backward``)."""

    total: Tensor
    """``w_trav trav + w_reco reco``."""
    trav: Tensor
    """Confidence-weighted traversability MSE, ``L_trav``."""
    reco: Tensor
    """Mean reconstruction loss of the supervised segments, ``L_reco``."""


def reconstruction_loss(reconstruction: Tensor, features: Tensor) -> Tensor:
    """Per-segment mean squared reconstruction error.

    Args:
        reconstruction: ``(N, E)`` output of the reconstruction head.
        features: ``(N, E)`` segment features.

    Returns:
        ``(N,)``: ``1/E sum_e (reconstruction - features)^2``.
    """
    if reconstruction.shape != features.shape or features.ndim != 2:
        raise InputError(
            f"reconstruction and features must both be (N, E), got {tuple(reconstruction.shape)} "
            f"and {tuple(features.shape)}"
        )
    return ((reconstruction - features) ** 2).mean(dim=1)


def _check_vectors(**named: Tensor) -> int:
    shapes = {k: tuple(v.shape) for k, v in named.items()}
    first = next(iter(named.values()))
    same = all(v.shape == first.shape for v in named.values())
    if first.ndim != 1 or first.shape[0] == 0 or not same:
        raise InputError(f"expected equal non-empty (N,) tensors, got {shapes}")
    return int(first.shape[0])


def traversability_loss(
    pred: Tensor,
    target: Tensor,
    confidence: Tensor,
    supervised_weight: Tensor | None = None,
    ignored: Tensor | None = None,
) -> Tensor:
    """Confidence-weighted MSE of the predicted traversability (paper III-D.2).

    Args:
        pred: ``(N,)`` predicted traversability ``f_trav(f_n)``.
        target: ``(N,)`` supervision ``y_n``; 0 marks an unsupervised segment.
        confidence: ``(N,)`` confidence ``c`` in ``[0, 1]`` (used without gradient).
        supervised_weight: ``(N,)`` weight of each supervised segment's term; ``None``: 1, as in
            the paper (entries of unsupervised segments are ignored).
        ignored: ``(N,)`` bool, unsupervised segments given weight 0 (``learning.far_ground``);
            ``None``: none. Entries of supervised segments are ignored.

    Returns:
        Scalar ``1/N [sum_{y=0} (1 - c) pred^2 + sum_{y!=0} w (pred - y)^2]`` (the first sum
        without the ``ignored`` segments; ``N`` still counts them).
    """
    n = _check_vectors(pred=pred, target=target, confidence=confidence)
    sup = torch.ones_like(pred) if supervised_weight is None else supervised_weight.detach()
    negative = 1.0 - confidence.detach()
    if ignored is not None:
        if ignored.shape != pred.shape or ignored.dtype != torch.bool:
            raise InputError(f"ignored must be a ({n},) bool tensor, got {tuple(ignored.shape)}")
        negative = torch.where(ignored, 0.0, negative)
    weight = torch.where(target != 0, sup, negative)
    return (weight * (pred - target) ** 2).sum() / n


def total_loss(
    traversability: Tensor,
    reco_loss: Tensor,
    labels: Tensor,
    confidence: Tensor,
    w_trav: float,
    w_reco: float,
    supervised_weight: Tensor | None = None,
    reconstructed: Tensor | None = None,
    ignored: Tensor | None = None,
) -> LossTerms:
    """``w_trav L_trav + w_reco L_reco`` of one batch.

    Args:
        traversability: ``(N,)`` predicted traversability.
        reco_loss: ``(N,)`` per-segment :func:`reconstruction_loss`.
        labels: ``(N,)`` supervision ``y_n`` (0 = unsupervised).
        confidence: ``(N,)`` confidence of each segment.
        w_trav: weight of ``L_trav``.
        w_reco: weight of ``L_reco``.
        supervised_weight: see :func:`traversability_loss`.
        reconstructed: ``(N,)`` bool, the segments ``L_reco`` averages over; ``None``: the
            supervised ones (``labels != 0``), as in the paper.
        ignored: see :func:`traversability_loss`.

    Returns:
        The three scalars; ``reco`` is 0 when no segment is reconstructed.
    """
    _check_vectors(
        traversability=traversability, reco_loss=reco_loss, labels=labels, confidence=confidence
    )
    trav = traversability_loss(traversability, labels, confidence, supervised_weight, ignored)
    positive = labels != 0 if reconstructed is None else reconstructed
    reco = reco_loss[positive].sum() / max(int(positive.sum()), 1)
    return LossTerms(total=w_trav * trav + w_reco * reco, trav=trav, reco=reco)
