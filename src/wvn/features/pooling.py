"""Per-segment pooling: dense features ``F`` -> one embedding ``f_n`` per segment (paper III-A).

:func:`segment_mean` averages at image resolution: each pixel of a segment takes the feature of
the backbone map upsampled to the image (``nearest``: the feature cell containing the pixel's
centre, i.e. the patch it belongs to; ``bilinear``: interpolated as
``F.interpolate(..., mode="bilinear", align_corners=False)``), and a segment's embedding is the
mean over its pixels. The upsampled map is never built: a pixel's feature is a weighted sum of at
most four cells, so the means are ``A @ F / counts`` with ``A`` the ``(n, h*w)`` matrix of summed
pixel weights per segment and cell, accumulated with one ``bincount``. At 224x224 with 100
segments and stride 8 that is ~0.5 ms (nearest) / ~1.5 ms (bilinear) against ~12 ms for
upsampling then ``index_add_``. Everything is deterministic on the CPU.

:func:`segments_to_pixels` paints per-segment values back to a dense map.
"""

from __future__ import annotations

from typing import Literal

import torch

from wvn.errors import InputError

__all__ = ["PoolMode", "segment_mean", "segment_weights", "segments_to_pixels"]

PoolMode = Literal["nearest", "bilinear"]

_MAX_MATRIX_ENTRIES = 1 << 24
"""Above this many ``(segment, cell)`` entries, explicit upsampling replaces the weight matrix."""


def _check_segments(segments: torch.Tensor, n_segments: int) -> torch.Tensor:
    if segments.ndim != 2:
        raise InputError(f"segments must be (H, W), got shape {tuple(segments.shape)}")
    if (
        segments.dtype.is_floating_point
        or segments.dtype.is_complex
        or segments.dtype == torch.bool
    ):
        raise InputError(f"segments must hold integer labels, got dtype {segments.dtype}")
    if n_segments < 1:
        raise InputError(f"n_segments must be >= 1, got {n_segments}")
    if segments.numel() == 0:
        raise InputError("segments is empty")
    lo, hi = int(segments.min()), int(segments.max())
    if lo < 0 or hi >= n_segments:
        raise InputError(f"segment labels must lie in [0, {n_segments - 1}], got [{lo}, {hi}]")
    return segments.long()


def _nearest_index(out_size: int, in_size: int) -> torch.Tensor:
    """``(out,)`` index of the input cell containing each output pixel's centre."""
    return (torch.arange(out_size) * 2 + 1) * in_size // (2 * out_size)


def _linear_taps(
    out_size: int, in_size: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two input taps and weights per output pixel of 1-D linear upsampling, half-pixel centres
    (``align_corners=False``), clamped at the borders as ``torch.nn.functional.interpolate``."""
    src = ((torch.arange(out_size, dtype=torch.float64) + 0.5) * (in_size / out_size) - 0.5).clamp(
        min=0
    )
    i0 = src.floor().long().clamp(max=in_size - 1)
    i1 = (i0 + 1).clamp(max=in_size - 1)
    w1 = src - i0
    return i0, i1, 1.0 - w1, w1


def segment_weights(
    segments: torch.Tensor, n_segments: int, grid: tuple[int, int], mode: PoolMode = "nearest"
) -> torch.Tensor:
    """Summed upsampling weights of each segment on each feature cell.

    Args:
        segments: ``(H, W)`` integer labels in ``[0, n_segments)``.
        n_segments: ``n``.
        grid: ``(h, w)`` size of the feature map, at most ``(H, W)``.
        mode: how features are upsampled to the image (see the module docstring).

    Returns:
        ``(n, h*w)`` float32 ``A``; row ``s`` sums to the pixel count of segment ``s``, and
        ``A @ F.reshape(E, -1).T`` sums the upsampled features over each segment.

    Raises:
        InputError: malformed ``segments``, labels outside ``[0, n)``, a grid finer than the
            segments, or an unknown ``mode``.
    """
    seg = _check_segments(segments, n_segments).cpu()
    height, width = seg.shape
    h, w = grid
    if not (1 <= h <= height and 1 <= w <= width):
        raise InputError(
            f"feature grid must lie between 1x1 and the segments' {height}x{width}, got {h}x{w}"
        )
    if mode not in ("nearest", "bilinear"):
        raise InputError(f"mode must be 'nearest' or 'bilinear', got {mode!r}")
    return _weights(seg, n_segments, h, w, mode)


def _weights(seg: torch.Tensor, n_segments: int, h: int, w: int, mode: PoolMode) -> torch.Tensor:
    """:func:`segment_weights` on checked ``(H, W)`` int64 CPU labels."""
    height, width = seg.shape
    base = seg * (h * w)
    if mode == "nearest":
        cell = _nearest_index(height, h)[:, None] * w + _nearest_index(width, w)[None, :]
        counts = torch.bincount((base + cell).reshape(-1), minlength=n_segments * h * w)
        return counts.to(torch.float32).reshape(n_segments, h * w)
    y0, y1, wy0, wy1 = _linear_taps(height, h)
    x0, x1, wx0, wx1 = _linear_taps(width, w)
    index = torch.stack(
        [base + (yi * w)[:, None] + xi[None, :] for yi in (y0, y1) for xi in (x0, x1)]
    )
    weight = torch.stack([wy[:, None] * wx[None, :] for wy in (wy0, wy1) for wx in (wx0, wx1)])
    sums = torch.bincount(index.reshape(-1), weight.reshape(-1), minlength=n_segments * h * w)
    return sums.to(torch.float32).reshape(n_segments, h * w)


def segment_mean(
    features: torch.Tensor, segments: torch.Tensor, n_segments: int, mode: PoolMode = "nearest"
) -> torch.Tensor:
    """Mean feature of every segment, averaged at the segments' (image) resolution.

    Args:
        features: ``(E, h, w)`` float dense features at the backbone stride, ``h <= H``, ``w <= W``.
        segments: ``(H, W)`` integer labels in ``[0, n_segments)`` at image resolution.
        n_segments: ``n``; labels absent from ``segments`` get a zero embedding (never NaN).
        mode: how features are upsampled to the image before averaging (module docstring).

    Returns:
        ``(n, E)`` per-segment means, dtype of ``features``, on the CPU.

    Raises:
        InputError: ``features`` not 3-D floating point, malformed ``segments``, labels outside
            ``[0, n)``, features finer than the segments, or an unknown ``mode``.

    Example:
        >>> f = torch.arange(4.0).reshape(1, 2, 2)  # one channel, 2x2 cells
        >>> seg = torch.zeros(4, 4, dtype=torch.int64); seg[:, 2:] = 1
        >>> segment_mean(f, seg, 3).squeeze(1).tolist()
        [1.0, 2.0, 0.0]
    """
    if features.ndim != 3 or not features.dtype.is_floating_point:
        raise InputError(
            f"features must be (E, h, w) floating point, got shape {tuple(features.shape)} "
            f"dtype {features.dtype}"
        )
    seg = _check_segments(segments, n_segments).cpu()
    feats = features.detach().cpu()
    e, h, w = feats.shape
    height, width = seg.shape
    if not (h <= height and w <= width):
        raise InputError(
            f"features ({h}x{w}) must not be finer than the segments ({height}x{width})"
        )
    if mode not in ("nearest", "bilinear"):
        raise InputError(f"mode must be 'nearest' or 'bilinear', got {mode!r}")
    counts = torch.bincount(seg.reshape(-1), minlength=n_segments).clamp(min=1).to(feats.dtype)
    flat = seg.reshape(-1)
    if (h, w) == (height, width):
        pixels = feats.reshape(e, -1).T
    elif n_segments * h * w > _MAX_MATRIX_ENTRIES:
        pixels = _upsample(feats, height, width, mode).reshape(e, -1).T
    else:
        weights = _weights(seg, n_segments, h, w, mode).to(feats.dtype)
        return (weights @ feats.reshape(e, -1).T) / counts[:, None]
    sums = torch.zeros(n_segments, e, dtype=feats.dtype).index_add_(0, flat, pixels)
    return sums / counts[:, None]


def _upsample(features: torch.Tensor, height: int, width: int, mode: PoolMode) -> torch.Tensor:
    """``(E, h, w)`` -> ``(E, H, W)`` as :func:`segment_weights` defines the upsampling."""
    if mode == "nearest":
        rows = _nearest_index(height, features.shape[1])
        cols = _nearest_index(width, features.shape[2])
        return features[:, rows][:, :, cols]
    return torch.nn.functional.interpolate(
        features[None], size=(height, width), mode="bilinear", align_corners=False
    )[0]


def segments_to_pixels(values: torch.Tensor, segments: torch.Tensor) -> torch.Tensor:
    """Paint per-segment values back onto the image.

    Args:
        values: ``(n, ...)`` one value (or vector) per segment.
        segments: ``(H, W)`` integer labels in ``[0, n)``.

    Returns:
        ``(H, W, ...)`` with ``out[y, x] = values[segments[y, x]]``, on ``values``' device.

    Raises:
        InputError: ``values`` is 0-D or empty, or labels fall outside ``[0, n)``.
    """
    if values.ndim < 1 or values.shape[0] == 0:
        raise InputError(f"values must be (n, ...) with n >= 1, got shape {tuple(values.shape)}")
    seg = _check_segments(segments, values.shape[0])
    return values[seg.to(values.device)]
