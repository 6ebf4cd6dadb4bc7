"""The closed loop's camera strip: its colour bar names the map and marks the thresholds."""

from __future__ import annotations

import numpy as np

from wvn.sim.nav import NavFrame
from wvn.sim.nav_plots import camera_strip_figure


def _frame(t: float, threshold: float | None) -> NavFrame:
    rng = np.random.default_rng(int(t))
    rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    trav = np.linspace(0.0, 1.0, 24 * 32, dtype=np.float32).reshape(24, 32)
    depth = np.full((24, 32), 3.0, np.float32)
    if threshold is None:
        return NavFrame(t, rgb, None, None, depth)
    return NavFrame(t, rgb, trav, threshold, depth)


def _colorbar_axes(fig):  # the axes that is neither an image panel nor empty
    return [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]


def test_strip_bar_names_the_map_and_marks_each_threshold() -> None:
    fig = camera_strip_figure([_frame(0, 0.0017), _frame(1, 0.25), _frame(2, 0.25)], 3)
    (bar,) = _colorbar_axes(fig)
    label = bar.get_xlabel()
    assert "RdYlGn" in label and "untraversable" in label
    assert "0.0017" in label and "0.25" in label  # enough digits, duplicates merged
    marks = sorted(round(float(line.get_xdata()[0]), 4) for line in bar.lines)
    assert marks == [0.0017, 0.25]


def test_strip_without_predictions_shows_the_depth_bar() -> None:
    fig = camera_strip_figure([_frame(0, None), _frame(1, None)], 2)
    (bar,) = _colorbar_axes(fig)
    assert "depth" in bar.get_xlabel() and not bar.lines
