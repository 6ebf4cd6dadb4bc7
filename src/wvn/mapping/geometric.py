"""Geometric traversability baselines on the elevation layer (paper V-B).

The paper compares WVN with (a) a height and slope heuristic (Wermelinger et al. 2016) and (b) the
geometric traversability model of its terrain mapping system (Miki et al. 2022, a small network on
the elevation's local step and roughness). Here (b) is the hand-made step/roughness model of the
same inputs. Both combine normalised hazards as Wermelinger's ``t = 1 - mean(h_i / h_i^crit)``,
0 where any hazard reaches its critical value, NaN where the elevation is unknown. They see only
geometry: tall grass that stands up in the elevation is an obstacle to them.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from wvn.config import MapConfig
from wvn.geometry import FloatArray
from wvn.mapping.local_map import LocalMap

__all__ = ["add_geometric_layers", "slope_traversability", "step_traversability"]


def _window_cells(side: float, resolution: float) -> int:
    """Odd number of cells, at least 3, spanning about ``side`` m."""
    return max(3, 2 * round(side / resolution / 2) + 1)


def _hazard_traversability(*ratios: FloatArray) -> FloatArray:
    """``1 - mean(ratios)``, 0 where any ratio reaches 1 (NaN stays NaN)."""
    r = np.stack(ratios)
    t = 1.0 - r.mean(axis=0)
    return np.where(np.any(r >= 1.0, axis=0), 0.0, t)


def slope(elevation: FloatArray, resolution: float) -> FloatArray:
    """Slope angle of the surface, rad (central differences; NaN beside unknown cells)."""
    gx, gy = np.gradient(elevation, resolution)
    return np.arctan(np.hypot(gx, gy))


def _filter(elevation: FloatArray, size: int, fn: str) -> FloatArray:
    """Window maximum, minimum or standard deviation ignoring unknown cells."""
    known = np.isfinite(elevation)
    if fn == "max":
        out = ndimage.maximum_filter(np.where(known, elevation, -np.inf), size=size, mode="nearest")
    elif fn == "min":
        out = ndimage.minimum_filter(np.where(known, elevation, np.inf), size=size, mode="nearest")
    else:
        z = np.where(known, elevation, 0.0)
        cnt = ndimage.uniform_filter(known.astype(float), size=size, mode="nearest")
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = ndimage.uniform_filter(z, size=size, mode="nearest") / cnt
            sq = ndimage.uniform_filter(z * z, size=size, mode="nearest") / cnt
            out = np.sqrt(np.maximum(sq - mean * mean, 0.0))
    return np.where(known, out, np.nan)


def slope_traversability(elevation: FloatArray, cfg: MapConfig) -> FloatArray:
    """Baseline (a): slope against ``max_slope`` and the height above the local ground (the
    lowest cell within ``ground_window``) against ``max_height``."""
    ground = _filter(elevation, _window_cells(cfg.ground_window, cfg.resolution), "min")
    height = elevation - ground
    return _hazard_traversability(
        slope(elevation, cfg.resolution) / cfg.max_slope, height / cfg.max_height
    )


def step_traversability(elevation: FloatArray, cfg: MapConfig) -> FloatArray:
    """Baseline (b): the window's height span against ``max_step`` and its standard deviation
    against ``max_roughness``."""
    size = _window_cells(cfg.window, cfg.resolution)
    step = _filter(elevation, size, "max") - _filter(elevation, size, "min")
    rough = _filter(elevation, size, "std")
    return _hazard_traversability(step / cfg.max_step, rough / cfg.max_roughness)


def add_geometric_layers(local_map: LocalMap) -> None:
    """Compute both baselines on ``local_map``'s elevation into its ``geometric_slope`` and
    ``geometric_step`` layers (recompute after each elevation update)."""
    elev = local_map.layers["elevation"]
    local_map.layers["geometric_slope"] = slope_traversability(elev, local_map.cfg)
    local_map.layers["geometric_step"] = step_traversability(elev, local_map.cfg)
