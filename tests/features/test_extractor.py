"""The feature extractor's per-image standardisation (``backbone.image_standardize``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wvn.config import BackboneConfig, SegmentationConfig
from wvn.errors import InputError
from wvn.features.extractor import FeatureExtractor, standardize_image


def _image(seed: int = 0) -> np.ndarray:
    """A 96 x 128 picture of two regions (dark ground below, bright texture above) and noise."""
    rng = np.random.default_rng(seed)
    img = np.zeros((96, 128, 3), np.float64)
    img[:48] = (170, 190, 220)
    img[48:] = (90, 70, 40)
    img += rng.normal(0.0, 12.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _extractor(image_standardize: float) -> FeatureExtractor:
    bb = BackboneConfig(
        name="classical",
        input_size=(96, 128),
        standardize=False,
        image_standardize=image_standardize,
    )
    return FeatureExtractor(bb, SegmentationConfig(method="grid", n_segments=48))


def test_standardize_image_gives_zero_mean_unit_std_per_channel() -> None:
    g = torch.Generator().manual_seed(0)
    dense = torch.randn(5, 7, 9, generator=g) * torch.arange(1.0, 6.0)[:, None, None] + 3.0
    out = standardize_image(dense)
    flat = out.reshape(5, -1)
    assert torch.allclose(flat.mean(1), torch.zeros(5), atol=1e-5)
    assert torch.allclose(flat.std(1, unbiased=False), torch.ones(5), atol=1e-4)


def test_a_constant_channel_becomes_zero_not_nan() -> None:
    dense = torch.ones(2, 4, 4)
    dense[1] = torch.arange(16.0).reshape(4, 4)
    out = standardize_image(dense)
    assert torch.isfinite(out).all()
    assert torch.equal(out[0], torch.zeros(4, 4))


def test_standardize_image_rejects_a_batch_and_a_strength_outside_0_1() -> None:
    with pytest.raises(InputError, match=r"\(E, h, w\)"):
        standardize_image(torch.zeros(1, 2, 3, 4))
    with pytest.raises(InputError, match="strength"):
        standardize_image(torch.zeros(2, 3, 4), strength=1.5)


def test_half_strength_lies_between_off_and_full() -> None:
    g = torch.Generator().manual_seed(1)
    dense = torch.randn(3, 5, 5, generator=g) * 4.0 + 2.0
    assert torch.equal(standardize_image(dense, strength=0.0), dense)
    half = standardize_image(dense, strength=0.5)
    m, s = dense.mean((1, 2), keepdim=True), dense.std((1, 2), unbiased=False, keepdim=True)
    assert torch.allclose(half, (dense - 0.5 * m) / (0.5 + 0.5 * (s + 1e-6)), atol=1e-6)


def test_a_global_change_of_light_leaves_the_features_nearly_unchanged() -> None:
    """The same scene 30 % darker: raw segment features move, per-image standardised ones far
    less (the scene's overall appearance is taken out, its layout kept)."""
    img = _image()
    dark = (img.astype(np.float64) * 0.7).astype(np.uint8)

    def shift(image_standardize: float) -> float:
        ex = _extractor(image_standardize)
        a, b = ex(img).features, ex(dark).features
        spread = float(a.std(0).mean()) + 1e-9
        return float((a - b).abs().mean(0).mean()) / spread

    raw, standardized = shift(0.0), shift(1.0)
    assert standardized < 0.5 * raw


def test_standardized_features_still_separate_the_regions() -> None:
    """Every segment of either region is nearer its own region's mean feature than the other's."""
    out = _extractor(1.0)(_image())
    seg = out.segments.numpy()
    top, bottom = np.unique(seg[:40]), np.unique(seg[56:])
    f = out.features
    c_top, c_bottom = f[top].mean(0), f[bottom].mean(0)
    d_top = (f - c_top).norm(dim=1)
    d_bottom = (f - c_bottom).norm(dim=1)
    assert bool((d_top[top] < d_bottom[top]).all())
    assert bool((d_bottom[bottom] < d_top[bottom]).all())


def test_median_statistics_centre_and_scale_each_channel() -> None:
    g = torch.Generator().manual_seed(2)
    dense = torch.randn(4, 9, 9, generator=g) * torch.arange(1.0, 5.0)[:, None, None] - 2.0
    flat = standardize_image(dense, statistics="median").reshape(4, -1)
    assert torch.allclose(flat.median(1).values, torch.zeros(4), atol=1e-5)
    mad = flat.abs().median(1).values
    assert torch.allclose(1.4826 * mad, torch.ones(4), atol=1e-4)


def test_median_statistics_move_less_than_the_mean_when_a_region_fills_a_third_of_the_view() -> (
    None
):
    """A third of the view replaced by a region far from the ground in feature space moves the
    ground cells' standardised values less with the median than with the mean."""
    g = torch.Generator().manual_seed(3)
    ground = torch.randn(2, 12, 12, generator=g)
    view = ground.clone()
    view[:, :4] = 8.0 + 0.1 * torch.randn(2, 4, 12, generator=g)  # a lake across the top third

    def moved(statistics: str) -> float:
        a = standardize_image(ground, statistics=statistics)[:, 4:]  # type: ignore[arg-type]
        b = standardize_image(view, statistics=statistics)[:, 4:]  # type: ignore[arg-type]
        return float((a - b).abs().mean())

    assert moved("median") < 0.8 * moved("mean")


def test_standardize_image_rejects_unknown_statistics() -> None:
    with pytest.raises(InputError, match="'mean' or 'median'"):
        standardize_image(torch.zeros(2, 3, 4), statistics="mode")  # type: ignore[arg-type]


def test_the_image_row_channel_runs_top_to_bottom_and_survives_the_pooling() -> None:
    bb = BackboneConfig(
        name="classical", input_size=(96, 128), standardize=False, add_image_row=True
    )
    ex = FeatureExtractor(bb, SegmentationConfig(method="grid", n_segments=48))
    plain = _extractor(0.25)
    assert ex.feature_dim == plain.feature_dim + 1
    out = ex(_image())
    assert out.features.shape == (out.n_segments, ex.feature_dim)
    seg = out.segments.numpy()
    row = out.features[:, -1]
    top, bottom = np.unique(seg[:8]), np.unique(seg[-8:])
    assert 0.0 < float(row[top].max()) < float(row[bottom].min()) < 1.0
    # the other channels are the plain extractor's
    assert torch.allclose(out.features[:, :-1], plain(_image()).features, atol=1e-5)
