"""Feature extraction box: image -> segments ``M`` and per-segment embeddings ``f_n`` (paper III-A).

Composes a frozen backbone, the weak segmentation and the segment-wise mean, with an optional
per-channel standardisation of the backbone features whose statistics are estimated on the first
frames and then frozen (the learner sees a fixed input space; the statistics are saved with the
model).
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import BackboneConfig, SegmentationConfig
from wvn.errors import InputError
from wvn.features.backbones import Backbone, build_backbone
from wvn.features.pooling import segment_mean
from wvn.features.segmentation import segment

__all__ = [
    "ExtractedFeatures",
    "FeatureExtractor",
    "FeatureStandardizer",
    "resize_image",
    "standardize_image",
]


MAD_TO_STD = 1.4826
"""Median absolute deviation to standard deviation, for normally distributed values."""


def resize_image(image: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """Resize an ``(H, W, 3)`` image to ``size = (height, width)`` (area filter when shrinking).

    Shrinking by ``k >= 2`` or more along both axes goes through ``k`` times the target size
    (bilinear), then averages ``k x k`` blocks: OpenCV's area filter is ~3x faster for integer
    factors, and the result is within ~0.3 grey levels of the direct area resize (640x480 to
    224x224: 0.5 ms against 1.5 ms).
    """
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    shrink = h < image.shape[0] or w < image.shape[1]
    if not shrink:
        return np.asarray(cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR), np.uint8)
    k = min(image.shape[0] // h, image.shape[1] // w)
    src = image
    if k >= 2 and image.shape[:2] != (k * h, k * w):
        src = np.asarray(cv2.resize(image, (k * w, k * h), interpolation=cv2.INTER_LINEAR))
    return np.asarray(cv2.resize(src, (w, h), interpolation=cv2.INTER_AREA), dtype=np.uint8)


def _timed_segment(
    image: NDArray[np.uint8], cfg: SegmentationConfig
) -> tuple[NDArray[np.int32], float]:
    """:func:`segment` and the CPU seconds it took in the calling thread."""
    c0 = time.thread_time()
    labels = segment(image, cfg)
    return labels, time.thread_time() - c0


@dataclass
class ExtractedFeatures:
    """Output of :class:`FeatureExtractor` for one image.

    Attributes:
        image: ``(h, w, 3)`` uint8, the image at the model input size.
        segments: ``(h, w)`` int64 segment ids in ``[0, n)``.
        features: ``(n, E)`` float32 raw per-segment embeddings (see
            :meth:`FeatureExtractor.normalize`).
        n_segments: ``n``.
    """

    image: NDArray[np.uint8]
    segments: torch.Tensor
    features: torch.Tensor
    n_segments: int


def with_image_row(dense: torch.Tensor) -> torch.Tensor:
    """Dense features ``(E, h, w)`` with the cells' image row appended: ``(E + 1, h, w)``, the
    row's centre from 0 (top) to 1 (bottom)."""
    _, h, w = dense.shape
    rows = (torch.arange(h, dtype=dense.dtype) + 0.5) / h
    return torch.cat([dense, rows[None, :, None].expand(1, h, w)], dim=0)


def standardize_image(
    dense: torch.Tensor,
    strength: float = 1.0,
    eps: float = 1e-6,
    statistics: Literal["mean", "median"] = "mean",
) -> torch.Tensor:
    """``(E, h, w)`` dense features relative to the image they come from: each channel ``f``
    becomes ``(f - a m) / (1 - a + a (s + eps))`` over the ``h w`` cells, ``a = strength``
    (1: centred and unit spread per channel; 0: unchanged). ``statistics`` picks ``m`` and ``s``:
    ``mean`` is the mean and standard deviation; ``median`` the median and the median absolute
    deviation scaled by 1.4826 (the standard deviation of a normal), which a region filling less
    than half the view moves less than it moves the mean and the standard deviation.

    Example:
        >>> f = torch.tensor([[[1.0, 3.0]], [[2.0, 6.0]]])  # two channels, 1 x 2 cells
        >>> standardize_image(f, eps=0.0).squeeze(1).tolist()
        [[-1.0, 1.0], [-1.0, 1.0]]
    """
    if dense.ndim != 3:
        raise InputError(f"dense features must be (E, h, w), got shape {tuple(dense.shape)}")
    if not 0.0 <= strength <= 1.0:
        raise InputError(f"strength must lie in [0, 1], got {strength}")
    flat = dense.reshape(dense.shape[0], -1)
    if statistics == "mean":
        centre = flat.mean(1)
        spread = flat.std(1, unbiased=False)
    elif statistics == "median":
        centre = flat.median(1).values
        spread = MAD_TO_STD * (flat - centre[:, None]).abs().median(1).values
    else:
        raise InputError(f"statistics must be 'mean' or 'median', got {statistics!r}")
    scale = 1.0 - strength + strength * (spread + eps)
    return (dense - strength * centre[:, None, None]) / scale[:, None, None]


class FeatureStandardizer:
    """Per-channel standardisation of segment features, statistics from the first mission images.

    The statistics are those of the per-segment embeddings (what the learner sees) of the first
    ``warmup`` mission images; then, or as soon as learning starts, they freeze so the feature
    space the learner trains on stops moving. Thread-safe.
    """

    def __init__(self, feature_dim: int, warmup: int = 10) -> None:
        self.feature_dim = feature_dim
        self.warmup = warmup
        self.count = 0
        self._sum = torch.zeros(feature_dim, dtype=torch.float64)
        self._sq = torch.zeros(feature_dim, dtype=torch.float64)
        self._n = 0
        self._lock = threading.Lock()
        self._frozen_stats: tuple[torch.Tensor, torch.Tensor] | None = None

    @property
    def frozen(self) -> bool:
        return self.count >= self.warmup

    def observe(self, features: torch.Tensor) -> None:
        """Accumulate statistics of one image's per-segment features ``(n, E)`` while not frozen."""
        with self._lock:
            if self.frozen:
                return
            flat = features.reshape(-1, self.feature_dim).double()
            self._sum += flat.sum(0)
            self._sq += (flat * flat).sum(0)
            self._n += flat.shape[0]
            self.count += 1

    def freeze(self) -> None:
        """Stop accumulating (called when learning starts: the input space must not move)."""
        with self._lock:
            self.count = max(self.count, self.warmup)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Current ``(mean, std)``, each ``(E,)`` float32 (computed once after freezing)."""
        with self._lock:
            if self._frozen_stats is not None:
                return self._frozen_stats
            if self._n == 0:
                return torch.zeros(self.feature_dim), torch.ones(self.feature_dim)
            mean = self._sum / self._n
            var = (self._sq / self._n - mean * mean).clamp_min(0.0)
            out = mean.float(), (var.sqrt() + 1e-6).float()
            if self.frozen:
                self._frozen_stats = out
            return out

    def apply(self, features: torch.Tensor) -> torch.Tensor:
        """Standardise ``(N, E)`` features."""
        mean, std = self.stats()
        return (features - mean) / std

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        with self._lock:
            return {
                "sum": self._sum.clone(),
                "sq": self._sq.clone(),
                "n": self._n,
                "count": self.count,
            }

    def load_state_dict(self, state: dict[str, torch.Tensor | int]) -> None:
        with self._lock:
            s, q = state["sum"], state["sq"]
            assert isinstance(s, torch.Tensor) and isinstance(q, torch.Tensor)
            self._sum, self._sq = s.clone().double(), q.clone().double()
            self._n, self.count = int(state["n"]), int(state["count"])
            self._frozen_stats = None


class FeatureExtractor:
    """Image -> (segments, per-segment features). Runs on ``backbone_cfg.device``.

    With ``parallel_segmentation`` the segmentation runs in a helper thread while the backbone
    runs in the caller's (OpenCV and torch release the GIL); the result is the same. Calls from
    several threads run one at a time (a lock), each with the same result as alone.
    """

    def __init__(
        self,
        backbone_cfg: BackboneConfig,
        segmentation_cfg: SegmentationConfig,
        backbone: Backbone | None = None,
        parallel_segmentation: bool = False,
    ) -> None:
        self.backbone_cfg = backbone_cfg
        self.segmentation_cfg = segmentation_cfg
        self.parallel_segmentation = parallel_segmentation
        self._pool: ThreadPoolExecutor | None = None
        self.backbone = backbone if backbone is not None else build_backbone(backbone_cfg)
        self.device = torch.device(backbone_cfg.device)
        self.feature_dim = int(self.backbone.feature_dim) + int(backbone_cfg.add_image_row)
        self.standardizer = (
            FeatureStandardizer(self.feature_dim) if backbone_cfg.standardize else None
        )
        self._call_lock = threading.Lock()
        self.last_timings: dict[str, float] = {}
        """Seconds the last call spent in ``resize``, ``backbone``, ``segmentation`` (waiting for
        it, with ``parallel_segmentation``) and ``pooling``, and the CPU seconds of the
        segmentation in whichever thread ran it (``segmentation_cpu``)."""

    def normalize(self, features: torch.Tensor) -> torch.Tensor:
        """Standardise raw per-segment features ``(N, E)`` with the current statistics.

        Raw features are what mission nodes store, so the statistics can still settle during
        warm-up without invalidating stored data.
        """
        if self.standardizer is None:
            return features.float()
        return self.standardizer.apply(features.float())

    @torch.inference_mode()
    def dense(self, image: NDArray[np.uint8]) -> torch.Tensor:
        """Dense backbone features ``(E, h/stride, w/stride)`` of an ``(h, w, 3)`` uint8 image."""
        if not image.flags.writeable:  # e.g. decoded from a log: torch warns on read-only
            image = image.copy()
        x = torch.from_numpy(image).to(self.device).permute(2, 0, 1)[None].float() / 255.0
        return self.backbone(x)[0].float().cpu()

    def __call__(self, image: NDArray[np.uint8]) -> ExtractedFeatures:
        """Extract features of an ``(H, W, 3)`` uint8 RGB image (resized to the input size)."""
        t0 = time.perf_counter()
        small = resize_image(image, self.backbone_cfg.input_size)
        t1 = time.perf_counter()
        if self.parallel_segmentation:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="wvn-segmentation")
            pending = self._pool.submit(_timed_segment, small, self.segmentation_cfg)
            dense = self.dense(small)
            t2 = time.perf_counter()
            seg_np, seg_cpu = pending.result()
        else:
            dense = self.dense(small)
            t2 = time.perf_counter()
            seg_np, seg_cpu = _timed_segment(small, self.segmentation_cfg)
        t3 = time.perf_counter()
        if self.backbone_cfg.image_standardize > 0.0:
            dense = standardize_image(
                dense,
                strength=self.backbone_cfg.image_standardize,
                statistics=self.backbone_cfg.image_statistics,
            )
        if self.backbone_cfg.add_image_row:
            dense = with_image_row(dense)
        segments = torch.from_numpy(seg_np.astype(np.int64))
        n = int(segments.max()) + 1
        feats = segment_mean(dense, segments, n)
        t4 = time.perf_counter()
        self.last_timings = {
            "resize": t1 - t0,
            "backbone": t2 - t1,
            "segmentation": t3 - t2,
            "pooling": t4 - t3,
            "segmentation_cpu": seg_cpu,
        }
        return ExtractedFeatures(image=small, segments=segments, features=feats, n_segments=n)
