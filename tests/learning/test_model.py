"""TraversabilityNet: shapes, heads, snapshot independence, input checks."""

from __future__ import annotations

import pytest
import torch

from wvn.errors import InputError
from wvn.learning.model import TraversabilityNet, net_forward


def test_shapes_and_ranges() -> None:
    torch.manual_seed(0)
    net = TraversabilityNet(feature_dim=12)
    x = torch.randn(7, 12) * 10
    trav, reco = net(x)
    assert trav.shape == (7,) and reco.shape == (7, 12)
    assert bool(((trav >= 0) & (trav <= 1)).all())


def test_architecture_is_the_papers() -> None:
    net = TraversabilityNet(feature_dim=100)
    sizes = [
        (m.in_features, m.out_features) for m in net.modules() if isinstance(m, torch.nn.Linear)
    ]
    # shared [256, 32] with the two heads on the 32-unit bottleneck
    assert sizes == [(100, 256), (256, 32), (32, 100), (32, 1)]
    assert net.hidden_sizes == (256, 32)


def test_relu_after_every_hidden_layer() -> None:
    net = TraversabilityNet(feature_dim=3, hidden=(4,))
    with torch.no_grad():
        net.hidden[0].weight.copy_(torch.eye(4, 3))
        net.hidden[0].bias.zero_()
        net.reco_head.weight.copy_(torch.eye(3, 4))
        net.reco_head.bias.zero_()
    _, reco = net(torch.tensor([[1.0, -2.0, 3.0]]))
    assert torch.equal(reco, torch.tensor([[1.0, 0.0, 3.0]]))


def test_gradient_reaches_both_heads_and_the_shared_layers() -> None:
    net = TraversabilityNet(feature_dim=5, hidden=(8, 4))
    trav, reco = net(torch.randn(6, 5))
    (trav.sum() + reco.sum()).backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_snapshot_is_detached_and_unaffected_by_updates() -> None:
    torch.manual_seed(1)
    net = TraversabilityNet(feature_dim=5, hidden=(8, 4))
    x = torch.randn(4, 5)
    snap = net.snapshot()
    before = net_forward(x, snap)
    assert torch.equal(before[0], net(x)[0].detach())
    opt = torch.optim.SGD(net.parameters(), lr=1.0)
    trav, reco = net(x)
    (trav.sum() + reco.sum()).backward()
    opt.step()
    after = net_forward(x, snap)
    assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
    assert not torch.equal(after[0], net(x)[0].detach())
    assert snap.feature_dim == 5 and not snap.reco[0].requires_grad


def test_wrong_feature_shape_is_rejected() -> None:
    net = TraversabilityNet(feature_dim=5)
    with pytest.raises(InputError, match=r"shape \(N, 5\), got \(4, 6\)"):
        net(torch.zeros(4, 6))
    with pytest.raises(InputError, match="floating point"):
        net(torch.zeros(4, 5, dtype=torch.int64))
    with pytest.raises(InputError, match="hidden=\\(\\)"):
        TraversabilityNet(feature_dim=5, hidden=())


def test_dropout_perturbs_training_passes_only() -> None:
    torch.manual_seed(0)
    net = TraversabilityNet(feature_dim=12)
    x = torch.randn(50, 12)
    clean = net_forward(x, net.weights())
    assert torch.equal(clean[0], net_forward(x, net.weights(), 0.0)[0])
    noisy = net_forward(x, net.weights(), 0.5)
    assert not torch.allclose(noisy[0], clean[0]) and not torch.allclose(noisy[1], clean[1])
    # inference (predict, snapshots) never passes a dropout: the same input, the same output
    assert torch.equal(net_forward(x, net.snapshot())[0], clean[0])
