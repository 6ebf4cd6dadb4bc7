"""Weak segmentation ``M`` of an image into about ``n`` segments (paper III-A).

The paper uses SLIC superpixels (Achanta et al., TPAMI 2012), 100 per image. :func:`slic` runs
OpenCV's SLIC (``cv2.ximgproc``, the original algorithm, not SLICO) on CIELAB colours in float,
so ``compactness`` has the same units as scikit-image's. Two choices make it fast:

- it runs on the image shrunk (area averaging) by the largest integer factor that keeps the SLIC
  grid interval ``S = sqrt(H W / n)`` at least ``min_cell`` pixels, and upsamples the labels
  (nearest). Superpixels of ~22 px and more do not need full resolution: on the RUGD frames at
  224 and 448 px this matches or beats full-resolution SLIC in boundary recall and
  undersegmentation error (``benchmarks/segmentation_bench.py``);
- 3 k-means iterations; 10 give no better segments on RUGD.

At 224x224 and 100 segments this takes ~2 ms on two CPU cores against ~35 ms for
``skimage.segmentation.slic``, with better boundary recall, undersegmentation error and
achievable segmentation accuracy, and closer to 100 segments (~95 against ~60).

Labels are ``(H, W)`` int32, contiguous ``0..n-1``, and a deterministic function of the input
(OpenCV's SLIC gives the same labels for any thread count). :func:`grid_segments` and
:func:`pixel_segments` are the regular alternatives; :func:`boundary_recall`,
:func:`undersegmentation_error` and :func:`achievable_segmentation_accuracy` measure a
segmentation against ground-truth regions.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from wvn.config import SegmentationConfig
from wvn.errors import ConfigError, InputError
from wvn.geometry import check_image

__all__ = [
    "achievable_segmentation_accuracy",
    "boundary_map",
    "boundary_recall",
    "grid_segments",
    "pixel_segments",
    "relabel_contiguous",
    "segment",
    "slic",
    "undersegmentation_error",
]

Labels = NDArray[np.int32]

_MIN_SEGMENT_PERCENT = 25
"""Connectivity enforcement merges fragments smaller than this percentage of the mean segment
size into a neighbour (OpenCV's default; scikit-image's 50 % removes ~20 % more segments)."""


def _check_size(height: int, width: int) -> None:
    if height < 1 or width < 1:
        raise InputError(f"segmentation size must be at least 1x1, got {height}x{width}")


def relabel_contiguous(labels: NDArray[np.integer]) -> Labels:
    """Map the labels present in ``labels`` to ``0..n-1``, keeping their order.

    Args:
        labels: ``(H, W)`` non-negative integer labels.

    Returns:
        ``(H, W)`` int32 labels; ``n`` is the number of distinct input labels.
    """
    flat = np.asarray(labels).ravel()
    if flat.size and flat.min() < 0:
        raise InputError(f"labels must be >= 0, got minimum {flat.min()}")
    present = np.bincount(flat) > 0
    lut = (np.cumsum(present) - 1).astype(np.int32)
    return lut[np.asarray(labels)]


def slic(
    image: NDArray[np.uint8] | NDArray[np.floating[Any]],
    n_segments: int,
    compactness: float,
    *,
    iterations: int = SegmentationConfig.slic_iterations,
    min_cell: int = SegmentationConfig.slic_min_cell,
) -> Labels:
    """SLIC superpixels of an RGB image.

    Args:
        image: ``(H, W, 3)`` uint8 RGB (floats in ``[0, 1]`` are accepted).
        n_segments: wanted number of segments; the result has about as many (fewer where
            connectivity enforcement merges fragments, ~5 % fewer on natural images).
        compactness: weight of spatial distance against CIELAB colour distance (scikit-image's
            units: 10 is its usual value; larger gives more regular, square-ish segments).
        iterations: k-means iterations.
        min_cell: downscale the image by the largest integer factor that keeps the grid interval
            at least this many pixels (0: never downscale).

    Returns:
        ``(H, W)`` int32 labels, contiguous ``0..n-1``, each segment 4-connected at the working
        resolution.

    Raises:
        InputError: a malformed image or a non-positive ``n_segments``, ``compactness`` or
            ``iterations``, or a negative ``min_cell``.

    Example:
        >>> img = np.zeros((64, 64, 3), np.uint8); img[:, 32:] = 255
        >>> labels = slic(img, 16, 10.0)
        >>> labels.shape, bool(labels.max() < 20)
        ((64, 64), True)
    """
    img = check_image(image)
    if n_segments < 1:
        raise InputError(f"n_segments must be >= 1, got {n_segments}")
    if not compactness > 0:
        raise InputError(f"compactness must be > 0, got {compactness}")
    if iterations < 1:
        raise InputError(f"iterations must be >= 1, got {iterations}")
    if min_cell < 0:
        raise InputError(f"min_cell must be >= 0, got {min_cell}")
    height, width = img.shape[:2]
    step = math.sqrt(height * width / n_segments)
    factor = max(1, int(step // min_cell)) if min_cell > 0 else 1
    small: NDArray[np.uint8] = img
    if factor > 1:
        small_size = (-(-width // factor), -(-height // factor))
        small = np.asarray(cv2.resize(img, small_size, interpolation=cv2.INTER_AREA), np.uint8)
    h, w = small.shape[:2]
    lab = cv2.cvtColor(small.astype(np.float32) * np.float32(1.0 / 255.0), cv2.COLOR_RGB2LAB)
    # OpenCV's SLIC crashes when the grid interval exceeds the image, hence the clamp.
    region = min(max(round(math.sqrt(h * w / n_segments)), 1), h, w)
    engine = cv2.ximgproc.createSuperpixelSLIC(
        lab, algorithm=cv2.ximgproc.SLIC, region_size=region, ruler=float(compactness)
    )
    engine.iterate(iterations)
    engine.enforceLabelConnectivity(_MIN_SEGMENT_PERCENT)
    labels = np.asarray(engine.getLabels(), np.int32)
    if factor > 1:
        labels = np.asarray(
            cv2.resize(labels, (width, height), interpolation=cv2.INTER_NEAREST), np.int32
        )
    return relabel_contiguous(labels)


def grid_segments(height: int, width: int, n_segments: int) -> Labels:
    """A regular grid of about ``n_segments`` near-square cells, numbered row-major.

    The grid has ``rows = round(sqrt(n * H / W))`` and ``cols = round(n / rows)`` cells (each at
    least 1, at most the pixel count along its side); cell edges are at ``floor(i * H / rows)``.

    Returns:
        ``(height, width)`` int32 labels ``0..rows*cols-1``.

    Raises:
        InputError: a size below 1 or ``n_segments`` below 1.
    """
    _check_size(height, width)
    if n_segments < 1:
        raise InputError(f"n_segments must be >= 1, got {n_segments}")
    rows = min(max(round(math.sqrt(n_segments * height / width)), 1), height)
    cols = min(max(round(n_segments / rows), 1), width)
    r = (np.arange(height) * rows // height).astype(np.int32)
    c = (np.arange(width) * cols // width).astype(np.int32)
    return r[:, None] * np.int32(cols) + c[None, :]


def pixel_segments(height: int, width: int, stride: int) -> Labels:
    """Every ``stride x stride`` block its own segment, numbered row-major (the last row and
    column of blocks may be smaller).

    This is the "pixel-wise" mode: with ``stride`` equal to the backbone's output stride each
    segment covers exactly one feature vector, so pooling is the identity and every feature cell
    is a training sample; ``stride=1`` gives true per-pixel segments.

    Returns:
        ``(height, width)`` int32 labels ``0..ceil(H/stride)*ceil(W/stride)-1``.

    Raises:
        InputError: a size or ``stride`` below 1.
    """
    _check_size(height, width)
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    cols = -(-width // stride)
    r = (np.arange(height, dtype=np.int32) // stride) * np.int32(cols)
    c = np.arange(width, dtype=np.int32) // stride
    return r[:, None] + c[None, :]


def segment(image: NDArray[np.uint8], cfg: SegmentationConfig) -> Labels:
    """The weak segmentation ``M`` of ``image`` by the method ``cfg.method``.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        cfg: the segmentation section of the configuration.

    Returns:
        ``(H, W)`` int32 labels, contiguous ``0..n-1``; ``n`` may differ a little from
        ``cfg.n_segments`` (SLIC merges fragments; a grid rounds to rows x cols).

    Raises:
        InputError: a malformed image.
        ConfigError: an invalid value in ``cfg`` (the message names the field).
    """
    img = check_image(image)
    if cfg.n_segments < 1:
        raise ConfigError(f"segmentation.n_segments must be >= 1, got {cfg.n_segments}")
    height, width = img.shape[:2]
    if cfg.method == "slic":
        if not cfg.compactness > 0:
            raise ConfigError(f"segmentation.compactness must be > 0, got {cfg.compactness}")
        if cfg.slic_iterations < 1:
            raise ConfigError(
                f"segmentation.slic_iterations must be >= 1, got {cfg.slic_iterations}"
            )
        if cfg.slic_min_cell < 0:
            raise ConfigError(f"segmentation.slic_min_cell must be >= 0, got {cfg.slic_min_cell}")
        return slic(
            img,
            cfg.n_segments,
            cfg.compactness,
            iterations=cfg.slic_iterations,
            min_cell=cfg.slic_min_cell,
        )
    if cfg.method == "grid":
        return grid_segments(height, width, cfg.n_segments)
    if cfg.method == "pixel":
        if cfg.pixel_stride < 1:
            raise ConfigError(f"segmentation.pixel_stride must be >= 1, got {cfg.pixel_stride}")
        return pixel_segments(height, width, cfg.pixel_stride)
    raise ConfigError(
        f"segmentation.method must be one of ['slic', 'grid', 'pixel'], got {cfg.method!r}"
    )


# --- quality of a segmentation against ground-truth regions -------------------------------------


def _check_pair(segments: NDArray[np.integer], truth: NDArray[np.integer]) -> None:
    if segments.ndim != 2 or segments.shape != truth.shape:
        raise InputError(
            "segments and truth must be (H, W) of the same shape, "
            f"got {segments.shape} and {truth.shape}"
        )
    if segments.size == 0:
        raise InputError("segments and truth are empty")
    if segments.min() < 0 or truth.min() < 0:
        raise InputError("segments and truth must hold labels >= 0")


def boundary_map(labels: NDArray[np.integer]) -> NDArray[np.bool_]:
    """``(H, W)`` bool, true on pixels whose right or lower 4-neighbour has another label."""
    lab = np.asarray(labels)
    b = np.zeros(lab.shape, dtype=bool)
    b[:, :-1] |= lab[:, :-1] != lab[:, 1:]
    b[:-1, :] |= lab[:-1, :] != lab[1:, :]
    return b


def boundary_recall(
    segments: NDArray[np.integer], truth: NDArray[np.integer], tolerance: int = 2
) -> float:
    """Fraction of ground-truth boundary pixels within ``tolerance`` px (Euclidean) of a segment
    boundary. Both maps are ``(H, W)`` integer labels; 1.0 when ``truth`` has no boundary."""
    seg, gt = np.asarray(segments), np.asarray(truth)
    _check_pair(seg, gt)
    gt_b = boundary_map(gt)
    if not gt_b.any():
        return 1.0
    r = int(tolerance)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    near = ndimage.binary_dilation(boundary_map(seg), structure=yy**2 + xx**2 <= r * r)
    return float((gt_b & near).sum() / gt_b.sum())


def _contingency(seg: NDArray[np.integer], gt: NDArray[np.integer]) -> NDArray[np.int64]:
    n_gt = int(gt.max()) + 1
    n_seg = int(seg.max()) + 1
    code = seg.astype(np.int64).ravel() * n_gt + gt.astype(np.int64).ravel()
    return np.bincount(code, minlength=n_seg * n_gt).reshape(n_seg, n_gt)


def undersegmentation_error(segments: NDArray[np.integer], truth: NDArray[np.integer]) -> float:
    """Undersegmentation error (Neubert and Protzel, 2012): for each segment and each truth region
    it overlaps, the smaller of its part inside and its part outside, summed, over the pixel
    count. 0 when every segment lies within one region."""
    seg, gt = np.asarray(segments), np.asarray(truth)
    _check_pair(seg, gt)
    c = _contingency(seg, gt)
    outside = c.sum(axis=1, keepdims=True) - c
    return float(np.minimum(c, outside)[c > 0].sum() / seg.size)


def achievable_segmentation_accuracy(
    segments: NDArray[np.integer], truth: NDArray[np.integer]
) -> float:
    """Pixel accuracy reached by giving each segment its majority truth label (1 is perfect)."""
    seg, gt = np.asarray(segments), np.asarray(truth)
    _check_pair(seg, gt)
    return float(_contingency(seg, gt).max(axis=1).sum() / seg.size)
