"""Overlays for people: image | traversability | confidence (| ground truth) panels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["colorize", "overlay_panel", "write_png"]


def colorize(values: NDArray[np.floating], colormap: int = cv2.COLORMAP_TURBO) -> NDArray[np.uint8]:
    """Map ``(H, W)`` values in ``[0, 1]`` to ``(H, W, 3)`` RGB uint8 with an OpenCV colormap."""
    v = np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0)
    bgr = cv2.applyColorMap((v * 255.0).astype(np.uint8), colormap)
    return np.ascontiguousarray(bgr[..., ::-1])


def _blend(
    image: NDArray[np.uint8], color: NDArray[np.uint8], alpha: float = 0.55
) -> NDArray[np.uint8]:
    return (image.astype(np.float32) * (1 - alpha) + color.astype(np.float32) * alpha).astype(
        np.uint8
    )


def _label(panel: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    out = panel.copy()
    scale = max(0.35, panel.shape[1] / 700.0)
    cv2.putText(
        out, text, (4, int(16 * scale / 0.45)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2
    )
    cv2.putText(
        out, text, (4, int(16 * scale / 0.45)), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1
    )
    return out


def overlay_panel(
    image: NDArray[np.uint8],
    traversability: NDArray[np.floating],
    confidence: NDArray[np.floating],
    ground_truth: NDArray[np.uint8] | None = None,
    threshold: float | None = None,
) -> NDArray[np.uint8]:
    """Side-by-side panels ``(H, k*W, 3)``: image, traversability, confidence[, ground truth].

    Traversability uses the turbo colormap (blue low, red high) blended over the image, with the
    threshold's contour in white when given. Ground truth: 1 traversable (green), 0 untraversable
    (red), anything else unknown (grey).
    """
    trav = _blend(image, colorize(traversability))
    if threshold is not None:
        mask = (traversability > threshold).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(trav, contours, -1, (255, 255, 255), 1)
    conf = _blend(image, colorize(confidence, cv2.COLORMAP_VIRIDIS))
    panels = [
        _label(image, "image"),
        _label(
            trav, "traversability" + (f" (thr {threshold:.2f})" if threshold is not None else "")
        ),
        _label(conf, "confidence"),
    ]
    if ground_truth is not None:
        gt = np.full(image.shape, 128, dtype=np.uint8)
        gt[ground_truth == 1] = (40, 170, 60)
        gt[ground_truth == 0] = (200, 40, 40)
        panels.append(_label(_blend(image, gt, 0.6), "ground truth"))
    return np.concatenate(panels, axis=1)


def write_png(path: str | Path, rgb: NDArray[np.uint8]) -> None:
    """Write an RGB uint8 image as PNG (parent folders created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {p}")
