"""The pictures wvn writes: overlays, the learning curve and the world map are readable alone."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from matplotlib.colorbar import Colorbar
from matplotlib.text import Text

from wvn.eval.visualize import (
    FIGURE_WIDTH,
    MAX_DPI,
    OverlayView,
    figure_to_rgb,
    format_threshold,
    gt_from_mono8,
    overlay_figure,
    overlay_panel,
    save_figure,
)

H, W = 48, 64


def _view(gt: bool = True, threshold: float | None = 0.0017) -> OverlayView:
    yy, xx = np.mgrid[0:H, 0:W]
    ground = np.where(yy > H // 2, 1, 0).astype(np.uint8)
    ground[:5] = 255
    return OverlayView(
        np.full((H, W, 3), 120, np.uint8),
        (yy / (H - 1)).astype(np.float32),
        (xx / (W - 1)).astype(np.float32),
        ground if gt else None,
        threshold,
    )


def _texts(fig) -> str:  # type: ignore[no-untyped-def]
    return " ".join(t.get_text() for t in fig.findobj(Text))


def test_threshold_is_shown_with_significant_digits() -> None:
    assert format_threshold(0.0017) == "0.0017"
    assert format_threshold(0.001734) == "0.0017"
    assert format_threshold(0.5) == "0.5"
    assert format_threshold(0.4567) == "0.46"
    assert format_threshold(0.4567, 3) == "0.457"
    assert format_threshold(float("nan")) == "nan"


def test_mono8_ground_truth_maps_to_classes() -> None:
    mask = np.array([[255, 0, 128]], np.uint8)
    assert gt_from_mono8(mask).tolist() == [[1, 0, 255]]


def test_overlay_figure_has_titles_colour_bars_threshold_and_gt_key() -> None:
    fig = overlay_figure([_view(), _view(threshold=0.45)], "step 7")
    text = _texts(fig)
    for word in ("image", "traversability", "confidence", "ground truth", "step 7"):
        assert word in text
    assert "turbo" in text and "viridis" in text  # colour maps named
    assert "threshold 0.0017, 0.45" in text
    insets = [c for a in fig.axes for c in a.child_axes]
    bars = [a for a in insets if isinstance(getattr(a, "_colorbar", None), Colorbar)]
    assert len(bars) == 2
    trav_bar = next(a for a in bars if "turbo" in a.get_xlabel())
    marks = [ln.get_xdata()[0] for ln in trav_bar.get_lines()]
    assert marks == pytest.approx([0.0017, 0.45])  # the thresholds marked on the bar
    legends = [a.get_legend() for a in fig.axes if a.get_legend() is not None]
    assert len(legends) == 1
    labels = [t.get_text() for t in legends[0].get_texts()]
    assert labels == ["traversable", "untraversable", "unknown"]


def test_overlay_without_ground_truth_has_three_columns_and_no_key() -> None:
    fig = overlay_figure([_view(gt=False, threshold=None)])
    assert "ground truth" not in _texts(fig) and "threshold" not in _texts(fig)
    assert all(a.get_legend() is None for a in fig.axes)
    with pytest.raises(ValueError):
        overlay_figure([])


def test_overlay_panel_is_rgb_and_saves_as_png(tmp_path: Path) -> None:
    with_gt = overlay_panel(*vars(_view()).values())
    without = overlay_panel(*vars(_view(gt=False)).values())
    assert with_gt.dtype == np.uint8 and with_gt.ndim == 3 and with_gt.shape[2] == 3
    assert with_gt.shape[0] == without.shape[0] and with_gt.shape[1] > without.shape[1]
    assert with_gt.shape[1] > 4 * W  # panels are drawn large enough to read
    path = tmp_path / "sub" / "o.png"
    save_figure(overlay_figure([_view()]), path)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[0] > H and img.shape[1] > 4 * W


def test_a_large_image_keeps_its_detail_and_its_text_readable_at_page_width() -> None:
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w]
    v = OverlayView(np.zeros((h, w, 3), np.uint8), yy / h, xx / w, (yy > h // 2).astype(np.uint8))
    fig = overlay_figure([v])
    # at most FIGURE_WIDTH inches wide: shown ~900 px wide, 8 pt text is still ~10 px tall ...
    assert fig.get_size_inches()[0] == pytest.approx(FIGURE_WIDTH)
    # ... while the panels keep more of the image's pixels than at 100 dpi
    assert figure_to_rgb(fig).shape[1] == round(FIGURE_WIDTH * MAX_DPI)
    small = overlay_figure([_view()])  # 64 px wide: panels of 2.2 in at 100 dpi
    assert small.dpi == 100 and small.get_size_inches()[0] == pytest.approx(4 * 2.2)
