"""Per-segment pooling: segment_mean against explicit upsampling, weights, painting back."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from wvn.errors import InputError
from wvn.features.pooling import PoolMode, segment_mean, segment_weights, segments_to_pixels


def random_segments(height: int, width: int, n: int, seed: int = 0) -> torch.Tensor:
    """Blocky random labels in ``[0, n)`` (``n - 1`` is never used, so one segment is empty)."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.randint(0, n - 1, (height // 4 + 1, width // 4 + 1), generator=g)
    return coarse.repeat_interleave(4, 0).repeat_interleave(4, 1)[:height, :width].contiguous()


def explicit_mean(
    features: torch.Tensor, segments: torch.Tensor, n: int, mode: PoolMode
) -> torch.Tensor:
    """The definition: upsample to the segments' resolution, then average each segment's pixels."""
    height, width = segments.shape
    if mode == "bilinear":
        up = F.interpolate(
            features[None].double(), (height, width), mode="bilinear", align_corners=False
        )[0]
    else:
        up = F.interpolate(features[None].double(), (height, width), mode="nearest-exact")[0]
    flat = segments.reshape(-1)
    sums = torch.zeros(n, features.shape[0], dtype=torch.float64)
    sums.index_add_(0, flat, up.reshape(features.shape[0], -1).T)
    counts = torch.bincount(flat, minlength=n).double()
    return torch.where(counts[:, None] > 0, sums / counts.clamp(min=1)[:, None], 0.0)


@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
@pytest.mark.parametrize(
    ("image", "grid"),
    [((224, 224), (28, 28)), ((224, 224), (14, 14)), ((50, 38), (7, 5)), ((16, 16), (1, 1))],
)
def test_segment_mean_equals_upsample_then_average(
    mode: PoolMode, image: tuple[int, int], grid: tuple[int, int]
) -> None:
    g = torch.Generator().manual_seed(1)
    features = torch.randn(6, *grid, generator=g)
    segments = random_segments(*image, n=12)
    got = segment_mean(features, segments, 12, mode)
    assert got.shape == (12, 6) and got.dtype == torch.float32
    torch.testing.assert_close(
        got.double(), explicit_mean(features, segments, 12, mode), atol=1e-5, rtol=1e-5
    )


@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_empty_segments_are_zero_not_nan(mode: PoolMode) -> None:
    features = torch.randn(3, 4, 4, generator=torch.Generator().manual_seed(0))
    segments = torch.zeros(32, 32, dtype=torch.int64)
    segments[:, 16:] = 2
    got = segment_mean(features, segments, 5, mode)
    assert torch.isfinite(got).all()
    assert torch.equal(got[[1, 3, 4]], torch.zeros(3, 3))
    assert got[0].abs().sum() > 0 and got[2].abs().sum() > 0


@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_constant_features_pool_to_the_constant(mode: PoolMode) -> None:
    features = torch.full((2, 7, 7), 3.5)
    features[1] = -1.25
    got = segment_mean(features, random_segments(56, 56, 9), 9, mode)
    used = torch.bincount(random_segments(56, 56, 9).reshape(-1), minlength=9) > 0
    torch.testing.assert_close(got[used], torch.tensor([3.5, -1.25]).expand(int(used.sum()), 2))


def test_full_resolution_features_are_averaged_directly() -> None:
    values = torch.arange(16.0).reshape(1, 4, 4)
    segments = torch.tensor([[0, 0, 1, 1]] * 4)
    got = segment_mean(values, segments, 2)
    assert got.squeeze(1).tolist() == [
        (0 + 1 + 4 + 5 + 8 + 9 + 12 + 13) / 8,
        (2 + 3 + 6 + 7 + 10 + 11 + 14 + 15) / 8,
    ]


def test_huge_weight_matrix_falls_back_to_upsampling() -> None:
    # 1100 segments x 128 x 128 cells exceeds the weight-matrix budget (2^24 entries)
    g = torch.Generator().manual_seed(2)
    features = torch.randn(2, 128, 128, generator=g)
    segments = torch.randint(0, 1100, (256, 256), generator=g)
    for mode in ("nearest", "bilinear"):
        torch.testing.assert_close(
            segment_mean(features, segments, 1100, mode).double(),
            explicit_mean(features, segments, 1100, mode),
            atol=1e-5,
            rtol=1e-5,
        )


def test_segment_mean_is_deterministic_and_takes_int32() -> None:
    g = torch.Generator().manual_seed(3)
    features = torch.randn(100, 28, 28, generator=g)
    segments = random_segments(224, 224, 100, seed=3)
    first = segment_mean(features, segments, 100, "bilinear")
    assert torch.equal(segment_mean(features, segments, 100, "bilinear"), first)
    assert torch.equal(segment_mean(features, segments.int(), 100, "bilinear"), first)


@pytest.mark.parametrize("mode", ["nearest", "bilinear"])
def test_segment_weights_rows_sum_to_pixel_counts(mode: PoolMode) -> None:
    segments = random_segments(40, 24, 7)
    weights = segment_weights(segments, 7, (5, 3), mode)
    assert weights.shape == (7, 15)
    counts = torch.bincount(segments.reshape(-1), minlength=7).float()
    torch.testing.assert_close(weights.sum(dim=1), counts)
    assert (weights >= 0).all()


def test_segment_mean_rejects_bad_inputs() -> None:
    feats = torch.zeros(3, 4, 4)
    seg = torch.zeros(16, 16, dtype=torch.int64)
    with pytest.raises(
        InputError, match=r"features must be \(E, h, w\) floating point, got shape \(4, 4\)"
    ):
        segment_mean(feats[0], seg, 1)
    with pytest.raises(InputError, match=r"got shape .* dtype torch\.int64"):
        segment_mean(feats.long(), seg, 1)
    with pytest.raises(InputError, match=r"segments must be \(H, W\), got shape \(16,\)"):
        segment_mean(feats, seg[0], 1)
    with pytest.raises(InputError, match=r"integer labels, got dtype torch\.float32"):
        segment_mean(feats, seg.float(), 1)
    with pytest.raises(InputError, match=r"labels must lie in \[0, 2\], got \[0, 3\]"):
        segment_mean(feats, seg + (torch.arange(16) == 5).long()[:, None] * 3, 3)
    with pytest.raises(InputError, match="n_segments must be >= 1, got 0"):
        segment_mean(feats, seg, 0)
    with pytest.raises(
        InputError, match=r"features \(4x4\) must not be finer than the segments \(2x2\)"
    ):
        segment_mean(feats, seg[:2, :2], 1)
    with pytest.raises(InputError, match="mode must be 'nearest' or 'bilinear', got 'area'"):
        segment_mean(feats, seg, 1, "area")  # type: ignore[arg-type]
    with pytest.raises(
        InputError, match="feature grid must lie between 1x1 and the segments' 16x16"
    ):
        segment_weights(seg, 1, (0, 4))


def test_segments_to_pixels_paints_values() -> None:
    segments = torch.tensor([[0, 1], [2, 1]])
    assert segments_to_pixels(torch.tensor([0.5, 1.5, 2.5]), segments).tolist() == [
        [0.5, 1.5],
        [2.5, 1.5],
    ]
    colours = torch.arange(9.0).reshape(3, 3)
    painted = segments_to_pixels(colours, segments)
    assert painted.shape == (2, 2, 3)
    assert torch.equal(painted[1, 0], colours[2])


def test_paint_then_pool_round_trips() -> None:
    segments = random_segments(64, 48, 10, seed=5)
    values = torch.randn(10, 4, generator=torch.Generator().manual_seed(5))
    dense = segments_to_pixels(values, segments).permute(2, 0, 1)
    used = torch.bincount(segments.reshape(-1), minlength=10) > 0
    torch.testing.assert_close(segment_mean(dense, segments, 10)[used], values[used])


def test_segments_to_pixels_rejects_bad_inputs() -> None:
    segments = torch.tensor([[0, 3]])
    with pytest.raises(InputError, match=r"labels must lie in \[0, 2\], got \[0, 3\]"):
        segments_to_pixels(torch.zeros(3), segments)
    with pytest.raises(
        InputError, match=r"values must be \(n, \.\.\.\) with n >= 1, got shape \(\)"
    ):
        segments_to_pixels(torch.tensor(1.0), segments)
