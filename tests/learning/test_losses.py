"""Loss weighting: hand-computed L_reco, L_trav and the total."""

from __future__ import annotations

import pytest
import torch

from wvn.errors import InputError
from wvn.learning.losses import reconstruction_loss, total_loss, traversability_loss


def test_reconstruction_loss_is_per_segment_mean_over_channels() -> None:
    reco = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    feat = torch.tensor([[0.0, 0.0], [3.0, -1.0]])
    assert reconstruction_loss(reco, feat).tolist() == [2.5, 5.0]
    with pytest.raises(InputError, match=r"\(2, 2\) and \(2, 3\)"):
        reconstruction_loss(reco, torch.zeros(2, 3))


def test_traversability_loss_weights_unlabelled_by_one_minus_confidence() -> None:
    pred = torch.tensor([0.5, 0.8, 0.6, 0.4])
    target = torch.tensor([1.0, 0.0, 0.0, 0.7])
    conf = torch.tensor([0.3, 0.25, 1.0, 0.0])
    # labelled (confidence ignored): (0.5-1)^2 = 0.25, (0.4-0.7)^2 = 0.09
    # unlabelled: (1-0.25) * 0.8^2 = 0.48, (1-1) * 0.6^2 = 0
    expected = (0.25 + 0.09 + 0.48 + 0.0) / 4
    assert traversability_loss(pred, target, conf).item() == pytest.approx(expected)


def test_supervised_weight_scales_only_supervised_terms() -> None:
    pred = torch.tensor([0.5, 0.8, 0.4])
    target = torch.tensor([1.0, 0.0, 0.2])
    conf = torch.tensor([0.0, 0.5, 0.0])
    weight = torch.tensor([1.0, 100.0, 10.0])  # the unsupervised entry is ignored
    expected = (0.25 + 0.5 * 0.64 + 10.0 * 0.04) / 3
    assert traversability_loss(pred, target, conf, weight).item() == pytest.approx(expected)


def test_reconstructed_mask_picks_the_segments_of_l_reco() -> None:
    labels = torch.tensor([1.0, 0.0, 0.2])
    terms = total_loss(
        torch.zeros(3),
        torch.tensor([0.2, 9.0, 4.0]),
        labels,
        torch.zeros(3),
        w_trav=1.0,
        w_reco=1.0,
        reconstructed=torch.tensor([True, False, False]),
    )
    assert terms.reco.item() == pytest.approx(0.2)  # the slowed segment (4.0) left out


def test_total_loss_applies_weights_and_averages_reco_over_positives() -> None:
    trav = torch.tensor([0.5, 0.8, 0.6, 0.4])
    reco_seg = torch.tensor([0.2, 9.0, 7.0, 0.4])
    labels = torch.tensor([1.0, 0.0, 0.0, 0.7])
    conf = torch.tensor([0.3, 0.25, 1.0, 0.0])
    terms = total_loss(trav, reco_seg, labels, conf, w_trav=0.03, w_reco=0.5)
    l_trav = (0.25 + 0.09 + 0.48) / 4
    l_reco = (0.2 + 0.4) / 2  # unlabelled segments are not reconstructed
    assert terms.trav.item() == pytest.approx(l_trav)
    assert terms.reco.item() == pytest.approx(l_reco)
    assert terms.total.item() == pytest.approx(0.03 * l_trav + 0.5 * l_reco)


def test_no_positive_gives_zero_reco_not_nan() -> None:
    terms = total_loss(
        torch.tensor([0.5]), torch.tensor([3.0]), torch.tensor([0.0]), torch.tensor([0.0]), 1.0, 1.0
    )
    assert terms.reco.item() == 0.0 and terms.total.item() == pytest.approx(0.25)


def test_confidence_carries_no_gradient() -> None:
    pred = torch.tensor([0.5, 0.5], requires_grad=True)
    conf = torch.tensor([0.2, 0.2], requires_grad=True)
    traversability_loss(pred, torch.tensor([0.0, 1.0]), conf).backward()
    assert conf.grad is None
    # d/dpred of 1/2 [(1-0.2) p^2 + (p-1)^2] at p=0.5
    torch.testing.assert_close(pred.grad, torch.tensor([0.8 * 0.5, -0.5]))


def test_mismatched_shapes_are_rejected() -> None:
    with pytest.raises(InputError, match="equal non-empty"):
        traversability_loss(torch.zeros(3), torch.zeros(2), torch.zeros(3))
    with pytest.raises(InputError, match="equal non-empty"):
        traversability_loss(torch.zeros(0), torch.zeros(0), torch.zeros(0))
