"""Weak segmentation: SLIC quality and determinism, grid and pixel segments, quality measures."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from skimage.segmentation import slic as skimage_slic

from wvn.config import SegmentationConfig
from wvn.errors import ConfigError, InputError
from wvn.features.segmentation import (
    achievable_segmentation_accuracy,
    boundary_map,
    boundary_recall,
    grid_segments,
    pixel_segments,
    relabel_contiguous,
    segment,
    slic,
    undersegmentation_error,
)

PALETTE = np.array(
    [[200, 40, 40], [40, 170, 60], [50, 60, 210], [230, 220, 80], [30, 30, 30], [240, 240, 240]]
)


def regions_image(size: int, seed: int = 0) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """A noisy image of six flat-coloured regions (stripes, a diagonal edge, a disc) and its map.

    Region edges are drawn on a half-size grid and doubled, so they fall between the 2x2 blocks
    that SLIC's working resolution uses at 224 px.
    """
    half = size // 2
    yy, xx = np.mgrid[:half, :half]
    regions = np.where(xx + yy < half, 0, 1)
    regions[yy < half // 4] = 2
    regions[(yy - 0.6 * half) ** 2 + (xx - 0.3 * half) ** 2 < (0.15 * half) ** 2] = 3
    regions[:, half - half // 5 :] = 4
    regions[half - half // 6 :, : half // 3] = 5
    regions = regions.repeat(2, 0).repeat(2, 1)
    noise = np.random.default_rng(seed).normal(0.0, 6.0, (size, size, 3))
    img = np.clip(PALETTE[regions] + noise, 0, 255).astype(np.uint8)
    return img, regions.astype(np.int64)


def textured_image(size: int, seed: int = 0) -> NDArray[np.uint8]:
    """Smooth random colour field, natural-image-like (no flat regions), 14 blobs across."""
    rng = np.random.default_rng(seed)
    coarse = rng.uniform(0, 255, (14, 14, 3)).astype(np.float32)
    return np.asarray(
        cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC).clip(0, 255), np.uint8
    )


def assert_contiguous(labels: NDArray[np.int32]) -> int:
    assert labels.dtype == np.int32
    n = int(labels.max()) + 1
    assert labels.min() == 0
    assert np.array_equal(np.unique(labels), np.arange(n))
    return n


# --- SLIC ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("min_cell", [11, 0], ids=["downscaled", "full-res"])
def test_slic_segments_lie_within_one_region(min_cell: int) -> None:
    img, regions = regions_image(224)
    labels = slic(img, 100, 10.0, min_cell=min_cell)
    assert labels.shape == (224, 224)
    n = assert_contiguous(labels)
    assert 80 <= n <= 110
    # every segment within one region, up to a few noise pixels at staircase corners
    overlap = np.zeros((n, int(regions.max()) + 1), np.int64)
    np.add.at(overlap, (labels.ravel(), regions.ravel()), 1)
    assert (overlap.max(axis=1) >= 0.98 * overlap.sum(axis=1)).all()
    assert undersegmentation_error(labels, regions) < 1e-3
    assert boundary_recall(labels, regions) > 0.995
    # a grid of the same size cuts regions: the test can tell a segmentation from a tiling
    assert undersegmentation_error(grid_segments(224, 224, 100), regions) > 0.02


def test_slic_count_and_size_on_texture() -> None:
    for size in (224, 448):
        labels = slic(textured_image(size), 100, 10.0)
        n = assert_contiguous(labels)
        assert 80 <= n <= 110, (size, n)
        sizes = np.bincount(labels.ravel())
        # connectivity enforcement leaves no fragments below 25 % of the mean segment size
        assert sizes.min() >= 0.2 * size * size / 100


def test_slic_is_deterministic() -> None:
    img = textured_image(224, seed=3)
    first = slic(img, 100, 10.0)
    for _ in range(3):
        assert np.array_equal(slic(img.copy(), 100, 10.0), first)


def test_slic_compactness_regularises_segments() -> None:
    img = textured_image(224, seed=1)

    def perimeter(labels: NDArray[np.int32]) -> int:
        return int(boundary_map(labels).sum())

    assert perimeter(slic(img, 100, 40.0)) < perimeter(slic(img, 100, 2.0))


def test_slic_small_and_elongated_images() -> None:
    rng = np.random.default_rng(0)
    for shape, n in (((8, 8), 100), ((8, 200), 1), ((300, 9), 20), ((33, 47), 5)):
        img = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
        labels = slic(img, n, 10.0)
        assert labels.shape == shape
        assert_contiguous(labels)


def test_slic_accepts_float_images() -> None:
    img = textured_image(64)
    assert np.array_equal(slic(img.astype(np.float32) / 255.0, 16, 10.0), slic(img, 16, 10.0))


def test_slic_rejects_bad_arguments() -> None:
    img = textured_image(64)
    with pytest.raises(InputError, match=r"must have shape \(H, W, 3\), got \(64, 64\)"):
        slic(img[..., 0], 10, 10.0)
    with pytest.raises(InputError, match="n_segments must be >= 1, got 0"):
        slic(img, 0, 10.0)
    with pytest.raises(InputError, match=r"compactness must be > 0, got -1\.0"):
        slic(img, 10, -1.0)
    with pytest.raises(InputError, match="iterations must be >= 1, got 0"):
        slic(img, 10, 10.0, iterations=0)
    with pytest.raises(InputError, match="min_cell must be >= 0, got -2"):
        slic(img, 10, 10.0, min_cell=-2)


def test_slic_matches_skimage_quality_on_rugd(shared_data: Path) -> None:
    from wvn.io.rugd import RugdDataset

    dataset = RugdDataset(shared_data / "rugd")
    ours: dict[str, list[float]] = {"br": [], "ue": [], "asa": []}
    ref: dict[str, list[float]] = {"br": [], "ue": [], "asa": []}
    for i in range(len(dataset)):
        sample = dataset[i]
        img = np.asarray(
            cv2.resize(sample.image, (224, 224), interpolation=cv2.INTER_AREA), np.uint8
        )
        small = cv2.resize(
            sample.class_ids.astype(np.uint8), (224, 224), interpolation=cv2.INTER_NEAREST
        )
        ids = np.asarray(small, np.int64)
        for out, labels in (
            (ours, segment(img, SegmentationConfig())),
            (ref, skimage_slic(img, n_segments=100, compactness=10.0, start_label=0)),
        ):
            out["br"].append(boundary_recall(labels, ids))
            out["ue"].append(undersegmentation_error(labels, ids))
            out["asa"].append(achievable_segmentation_accuracy(labels, ids))
    mine = {k: float(np.mean(v)) for k, v in ours.items()}
    theirs = {k: float(np.mean(v)) for k, v in ref.items()}
    assert mine["br"] >= theirs["br"] and mine["br"] > 0.58, (mine, theirs)
    assert mine["asa"] >= theirs["asa"] and mine["asa"] > 0.90, (mine, theirs)
    assert mine["ue"] <= theirs["ue"] and mine["ue"] < 0.20, (mine, theirs)


# --- grid and pixel segments --------------------------------------------------------------------


def test_grid_segments_square_cells() -> None:
    labels = grid_segments(224, 224, 100)
    assert assert_contiguous(labels) == 100
    sizes = np.bincount(labels.ravel())
    assert set(np.unique(sizes)) <= {22 * 22, 22 * 23, 23 * 23}
    assert labels[0, 0] == 0 and labels[0, -1] == 9 and labels[-1, 0] == 90 and labels[-1, -1] == 99


def test_grid_segments_follow_the_aspect_ratio() -> None:
    labels = grid_segments(100, 300, 12)
    assert assert_contiguous(labels) == 12
    assert len(np.unique(labels[:, 0])) == 2 and len(np.unique(labels[0])) == 6
    assert np.array_equal(grid_segments(3, 2, 50), np.arange(6, dtype=np.int32).reshape(3, 2))


def test_pixel_segments_are_stride_blocks() -> None:
    labels = pixel_segments(10, 13, 4)
    yy, xx = np.mgrid[:10, :13]
    assert np.array_equal(labels, (yy // 4) * 4 + xx // 4)
    assert assert_contiguous(labels) == 12
    assert np.array_equal(pixel_segments(3, 4, 1), np.arange(12, dtype=np.int32).reshape(3, 4))


def test_grid_and_pixel_reject_bad_sizes() -> None:
    with pytest.raises(InputError, match="at least 1x1, got 0x5"):
        grid_segments(0, 5, 4)
    with pytest.raises(InputError, match="n_segments must be >= 1, got 0"):
        grid_segments(5, 5, 0)
    with pytest.raises(InputError, match="stride must be >= 1, got 0"):
        pixel_segments(5, 5, 0)


# --- segment (config dispatch) ------------------------------------------------------------------


def test_segment_dispatches_on_method() -> None:
    img = textured_image(96)
    assert np.array_equal(
        segment(img, SegmentationConfig(method="slic", n_segments=20)), slic(img, 20, 10.0)
    )
    assert np.array_equal(
        segment(img, SegmentationConfig(method="grid", n_segments=20)), grid_segments(96, 96, 20)
    )
    assert np.array_equal(
        segment(img, SegmentationConfig(method="pixel", pixel_stride=16)),
        pixel_segments(96, 96, 16),
    )


def test_segment_names_the_bad_config_field() -> None:
    img = textured_image(64)
    cases = [
        (SegmentationConfig(n_segments=0), "segmentation.n_segments must be >= 1, got 0"),
        (SegmentationConfig(compactness=0.0), "segmentation.compactness must be > 0, got 0.0"),
        (SegmentationConfig(slic_iterations=0), "segmentation.slic_iterations must be >= 1"),
        (SegmentationConfig(slic_min_cell=-1), "segmentation.slic_min_cell must be >= 0"),
        (
            SegmentationConfig(method="pixel", pixel_stride=0),
            "segmentation.pixel_stride must be >= 1",
        ),
        (SegmentationConfig(method="felzenszwalb"), "segmentation.method must be one of"),  # type: ignore[arg-type]
    ]
    for cfg, message in cases:
        with pytest.raises(ConfigError, match=message):
            segment(img, cfg)
    with pytest.raises(InputError, match="image is None"):
        segment(None, SegmentationConfig())  # type: ignore[arg-type]


# --- quality measures ---------------------------------------------------------------------------


def test_quality_measures_on_known_maps() -> None:
    truth = np.zeros((10, 10), np.int64)
    truth[:, 5:] = 1
    assert boundary_recall(truth, truth) == 1.0
    assert undersegmentation_error(truth, truth) == 0.0
    assert achievable_segmentation_accuracy(truth, truth) == 1.0
    one = np.zeros((10, 10), np.int64)
    assert boundary_recall(one, truth) == 0.0
    assert undersegmentation_error(one, truth) == 1.0  # min(50, 50) for each of the two regions
    assert achievable_segmentation_accuracy(one, truth) == 0.5
    shifted = np.zeros((10, 10), np.int64)
    shifted[:, 7:] = 1  # boundary 2 px off: found with tolerance 2, missed with tolerance 1
    assert boundary_recall(shifted, truth, tolerance=2) == 1.0
    assert boundary_recall(shifted, truth, tolerance=1) == 0.0
    # segment 0 holds 50 px of region 0 and 20 of region 1: min(50, 20) + min(20, 50) = 40 px
    assert undersegmentation_error(shifted, truth) == pytest.approx(0.4)
    assert achievable_segmentation_accuracy(shifted, truth) == pytest.approx(0.8)
    assert boundary_recall(truth, one) == 1.0  # no truth boundary to find


def test_quality_measures_reject_mismatched_maps() -> None:
    with pytest.raises(InputError, match=r"same shape, got \(4, 4\) and \(4, 5\)"):
        boundary_recall(np.zeros((4, 4), int), np.zeros((4, 5), int))
    with pytest.raises(InputError, match="labels >= 0"):
        undersegmentation_error(-np.ones((4, 4), int), np.zeros((4, 4), int))


def test_relabel_contiguous_keeps_order() -> None:
    out = relabel_contiguous(np.array([[5, 2], [5, 9]]))
    assert out.dtype == np.int32
    assert out.tolist() == [[1, 0], [1, 2]]
    with pytest.raises(InputError, match="labels must be >= 0, got minimum -1"):
        relabel_contiguous(np.array([[-1, 0]]))
