"""Overlays for people: image | traversability | confidence (| ground truth) panels.

Laid out with matplotlib (Agg canvas, no pyplot state): each panel has a title, traversability
and confidence have colour bars naming their colour maps, the threshold is marked on the
traversability bar (and drawn as a white contour), and ground truth has a key.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from numpy.typing import NDArray

__all__ = [
    "FIGURE_WIDTH",
    "GT_KEY",
    "MAX_DPI",
    "OverlayView",
    "colorize",
    "figure_to_rgb",
    "format_threshold",
    "gt_from_mono8",
    "overlay_figure",
    "overlay_panel",
    "save_figure",
    "write_png",
]

TRAV_CMAP = "turbo"
CONF_CMAP = "viridis"
GT_KEY: dict[str, tuple[int, int, int]] = {
    "traversable": (40, 170, 60),
    "untraversable": (200, 40, 40),
    "unknown": (128, 128, 128),
}
"""Ground-truth colours: 1 traversable, 0 untraversable, anything else unknown."""


def format_threshold(value: float, digits: int = 2) -> str:
    """``value`` with ``digits`` significant digits (0.0017, not 0.00); ``nan`` as is."""
    if not np.isfinite(value):
        return str(value)
    return f"{value:.{digits}g}"


def colorize(values: NDArray[np.floating], colormap: int = cv2.COLORMAP_TURBO) -> NDArray[np.uint8]:
    """Map ``(H, W)`` values in ``[0, 1]`` to ``(H, W, 3)`` RGB uint8 with an OpenCV colormap."""
    v = np.clip(np.nan_to_num(values, nan=0.0), 0.0, 1.0)
    bgr = cv2.applyColorMap((v * 255.0).astype(np.uint8), colormap)
    return np.ascontiguousarray(bgr[..., ::-1])


def gt_from_mono8(mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A log's mono8 ground truth (255 / 0 / 128 unknown) as 1 / 0 / 255 unknown."""
    out = np.full(mask.shape, 255, dtype=np.uint8)
    out[mask == 255] = 1
    out[mask == 0] = 0
    return out


@dataclass(frozen=True)
class OverlayView:
    """One row of an overlay: an RGB image, its per-pixel scores and optional ground truth."""

    image: NDArray[np.uint8]
    traversability: NDArray[np.floating]
    confidence: NDArray[np.floating]
    ground_truth: NDArray[np.uint8] | None = None
    threshold: float | None = None


def _unit(c: tuple[int, int, int]) -> tuple[float, float, float]:
    return c[0] / 255, c[1] / 255, c[2] / 255


def _gt_rgb(image: NDArray[np.uint8], gt: NDArray[np.uint8]) -> NDArray[np.uint8]:
    colour = np.empty(image.shape, dtype=np.float32)
    colour[...] = GT_KEY["unknown"]
    colour[gt == 1] = GT_KEY["traversable"]
    colour[gt == 0] = GT_KEY["untraversable"]
    return (image.astype(np.float32) * 0.4 + colour * 0.6).astype(np.uint8)


def _draw_row(axes: Sequence[Axes], v: OverlayView, first: bool) -> None:
    titles = ["image", "traversability", "confidence", "ground truth"]
    for ax, title in zip(axes, titles, strict=False):
        ax.set_xticks([])
        ax.set_yticks([])
        if first:
            ax.set_title(title, fontsize=10)
    axes[0].imshow(v.image)
    axes[1].imshow(v.image)
    axes[1].imshow(v.traversability, cmap=TRAV_CMAP, vmin=0.0, vmax=1.0, alpha=0.55)
    t = v.threshold
    if t is not None and np.nanmin(v.traversability) < t < np.nanmax(v.traversability):
        axes[1].contour(v.traversability, levels=[t], colors="white", linewidths=0.8)
    axes[2].imshow(v.image)
    axes[2].imshow(v.confidence, cmap=CONF_CMAP, vmin=0.0, vmax=1.0, alpha=0.55)
    if v.ground_truth is not None:
        axes[3].imshow(_gt_rgb(v.image, v.ground_truth))


def _bar(ax: Axes, cmap: str, label: str, marks: Sequence[float] = ()) -> None:
    """A horizontal colour bar for ``[0, 1]`` in the upper part of the blank key axes ``ax``."""
    ax.set_axis_off()
    cax = ax.inset_axes((0.04, 0.72, 0.92, 0.2))
    bar = ax.figure.colorbar(ScalarMappable(Normalize(0.0, 1.0), cmap), cax=cax,
                             orientation="horizontal")  # fmt: skip
    for t in marks:
        cax.axvline(t, color="black", lw=2.0)
    bar.ax.tick_params(labelsize=8)
    bar.set_label(label, fontsize=8)


def _keys(axes: Sequence[Axes], views: Sequence[OverlayView]) -> None:
    """The key row: colour bars under the score columns, the ground-truth key under its column."""
    axes[0].set_axis_off()
    marks = sorted({v.threshold for v in views if v.threshold is not None})
    label = f"{TRAV_CMAP}: 0 untraversable .. 1 traversable"
    if marks:
        label += "\nthreshold " + ", ".join(format_threshold(t) for t in marks)
        label += " (black mark; white contour)"
    _bar(axes[1], TRAV_CMAP, label, marks)
    _bar(axes[2], CONF_CMAP, f"{CONF_CMAP}: 0 novel .. 1 familiar")
    if len(axes) > 3:
        axes[3].set_axis_off()
        handles = [Patch(color=_unit(c), label=k) for k, c in GT_KEY.items()]
        axes[3].legend(handles=handles, loc="upper center", fontsize=8, frameon=False,
                       title="ground truth", title_fontsize=8)  # fmt: skip


FIGURE_WIDTH = 9.0
"""Widest overlay figure, in: text stays readable where a page shows it ~900 px wide."""
MAX_DPI = 150.0
"""Highest overlay resolution, dots per inch: large images keep detail up to this."""


def _panel_size(image_width: int, cols: int) -> tuple[float, float]:
    """Panel width (in) and figure dpi for images ``image_width`` px wide in ``cols`` columns:
    panels of 2.2 in up to :data:`FIGURE_WIDTH` over all columns, and a dpi (100 to
    :data:`MAX_DPI`) that gives a panel about the image's own pixels."""
    pw = float(np.clip(image_width / 100.0, 2.2, max(2.2, FIGURE_WIDTH / cols)))
    return pw, float(np.clip(image_width / pw, 100.0, MAX_DPI))


def overlay_figure(views: Sequence[OverlayView], title: str = "") -> Figure:
    """A figure with one row of panels per view and a key row (colour bars, ground-truth key);
    a ground-truth column if any view has one."""
    if not views:
        raise ValueError("overlay_figure needs at least one view")
    cols = 4 if any(v.ground_truth is not None for v in views) else 3
    h, w = views[0].image.shape[:2]
    pw, dpi = _panel_size(w, cols)
    ph, key = pw * h / w, 1.0
    size = (cols * pw, len(views) * ph + key + (0.3 if title else 0.0))
    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    grid = fig.add_gridspec(len(views) + 1, cols, height_ratios=[ph] * len(views) + [key])
    for i, v in enumerate(views):
        row = [fig.add_subplot(grid[i, j]) for j in range(cols)]
        _draw_row(row, v, first=i == 0)
        if v.ground_truth is None and cols > 3:
            row[3].set_axis_off()
    _keys([fig.add_subplot(grid[-1, j]) for j in range(cols)], views)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def figure_to_rgb(fig: Figure) -> NDArray[np.uint8]:
    """Render ``fig`` on an Agg canvas; ``(H, W, 3)`` RGB uint8."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.ascontiguousarray(np.asarray(canvas.buffer_rgba())[..., :3])


def save_figure(fig: Figure, path: str | Path) -> None:
    """Write ``fig`` as PNG (parent folders created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(p)


def overlay_panel(
    image: NDArray[np.uint8],
    traversability: NDArray[np.floating],
    confidence: NDArray[np.floating],
    ground_truth: NDArray[np.uint8] | None = None,
    threshold: float | None = None,
    title: str = "",
) -> NDArray[np.uint8]:
    """One view's overlay (image, traversability, confidence[, ground truth]) as RGB uint8.

    Traversability uses the turbo colour map (blue low, red high) blended over the image, with
    the threshold's contour in white when given. Ground truth: 1 traversable (green), 0
    untraversable (red), anything else unknown (grey).
    """
    view = OverlayView(image, traversability, confidence, ground_truth, threshold)
    return figure_to_rgb(overlay_figure([view], title))


def write_png(path: str | Path, rgb: NDArray[np.uint8]) -> None:
    """Write an RGB uint8 image as PNG (parent folders created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {p}")
