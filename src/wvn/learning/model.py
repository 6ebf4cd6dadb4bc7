"""The traversability and reconstruction network of the paper (III-D, implementation details).

A shared MLP (``hidden = (256, 32)`` with ReLU) feeds two heads: a reconstruction head with ``E``
outputs (the 32-unit layer is the bottleneck of the encoder-decoder ``f_reco``) and a single-output
traversability head followed by a sigmoid (``f_trav``). The forward pass is the pure function
:func:`net_forward` over a :class:`NetWeights` record, so an inference thread can run on an
immutable snapshot of the weights (:meth:`TraversabilityNet.snapshot`) while the learner updates
the live parameters.

Example:
    >>> net = TraversabilityNet(feature_dim=8)
    >>> trav, reco = net(torch.zeros(5, 8))
    >>> tuple(trav.shape), tuple(reco.shape)
    ((5,), (5, 8))
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wvn.errors import InputError

__all__ = ["NetWeights", "TraversabilityNet", "check_features", "net_forward"]

Linear = tuple[Tensor, Tensor]
"""``(weight (out, in), bias (out,))`` of one dense layer."""


@dataclass(frozen=True)
class NetWeights:
    """The tensors of a :class:`TraversabilityNet`: hidden layers, reconstruction and trav heads."""

    hidden: tuple[Linear, ...]
    reco: Linear
    trav: Linear

    @property
    def feature_dim(self) -> int:
        """``E``: input (and reconstruction) channels."""
        return int(self.hidden[0][0].shape[1])


def check_features(features: Tensor, feature_dim: int) -> None:
    """Raise :class:`InputError` unless ``features`` is a floating ``(N, feature_dim)`` tensor."""
    if features.ndim != 2 or features.shape[1] != feature_dim:
        raise InputError(
            f"features must have shape (N, {feature_dim}), got {tuple(features.shape)}"
        )
    if not features.is_floating_point():
        raise InputError(f"features must be a floating point tensor, got {features.dtype}")


def _dropout(x: Tensor, p: float, generator: torch.Generator | None) -> Tensor:
    keep = torch.rand(x.shape, generator=generator, device=x.device) >= p
    return x * keep.to(x.dtype) / (1.0 - p)


def net_forward(
    features: Tensor,
    weights: NetWeights,
    dropout: float = 0.0,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Run the shared MLP and both heads.

    Args:
        features: ``(N, E)`` segment features ``f_n``.
        weights: the network's tensors.
        dropout: probability of zeroing each input feature and hidden unit (training only: the
            reconstruction target stays the clean ``features``, a denoising auto-encoder).
        generator: random source of the dropout masks (``None``: torch's global one).

    Returns:
        ``(traversability (N,) in [0, 1], reconstruction (N, E))``.
    """
    h = _dropout(features, dropout, generator) if dropout > 0 else features
    for w, b in weights.hidden:
        h = F.relu(F.linear(h, w, b))
        if dropout > 0:
            h = _dropout(h, dropout, generator)
    reconstruction = F.linear(h, *weights.reco)
    traversability = torch.sigmoid(F.linear(h, *weights.trav)).squeeze(-1)
    return traversability, reconstruction


class TraversabilityNet(nn.Module):
    """Shared MLP with a reconstruction head (``E``) and a sigmoid traversability head (``1``).

    Args:
        feature_dim: ``E``, channels of the segment features.
        hidden: sizes of the shared dense layers, each followed by ReLU; the last is the bottleneck.

    Raises:
        InputError: ``feature_dim`` or a hidden size is not positive.
    """

    def __init__(self, feature_dim: int, hidden: tuple[int, ...] = (256, 32)) -> None:
        super().__init__()
        if feature_dim < 1 or not hidden or any(n < 1 for n in hidden):
            raise InputError(
                f"feature_dim and hidden sizes must be positive, got feature_dim={feature_dim}, "
                f"hidden={hidden}"
            )
        self.feature_dim = feature_dim
        self.hidden_sizes = tuple(int(n) for n in hidden)
        sizes = (feature_dim, *self.hidden_sizes)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.reco_head = nn.Linear(sizes[-1], feature_dim)
        self.trav_head = nn.Linear(sizes[-1], 1)

    def weights(self) -> NetWeights:
        """The live parameters (gradients flow through them)."""
        return NetWeights(
            hidden=tuple((layer.weight, layer.bias) for layer in self.hidden),  # type: ignore[misc]
            reco=(self.reco_head.weight, self.reco_head.bias),
            trav=(self.trav_head.weight, self.trav_head.bias),
        )

    @torch.no_grad()
    def snapshot(self) -> NetWeights:
        """Detached copies of the parameters, unaffected by later optimiser steps."""
        w = self.weights()
        return NetWeights(
            hidden=tuple((a.detach().clone(), b.detach().clone()) for a, b in w.hidden),
            reco=(w.reco[0].detach().clone(), w.reco[1].detach().clone()),
            trav=(w.trav[0].detach().clone(), w.trav[1].detach().clone()),
        )

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``(N, E)`` features -> ``(traversability (N,), reconstruction (N, E))``."""
        check_features(features, self.feature_dim)
        return net_forward(features, self.weights())
