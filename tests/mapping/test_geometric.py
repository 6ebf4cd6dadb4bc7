"""Geometric baselines: slope/height heuristic and step/roughness model on known elevations."""

from __future__ import annotations

import math

import numpy as np

from wvn.config import MapConfig
from wvn.mapping import LocalMap, add_geometric_layers, slope_traversability, step_traversability

CFG = MapConfig(size=4.0, resolution=0.1)


def ramp(deg: float) -> np.ndarray:
    x = (np.arange(40) + 0.5) * 0.1
    return np.tile((x * math.tan(math.radians(deg)))[:, None], (1, 40))


def test_slope_baseline_blocks_a_raised_patch_and_steep_slopes_only() -> None:
    elev = np.zeros((40, 40))
    elev[15:25, 15:25] = 0.3  # a raised 1 x 1 m patch, 0.3 m > max_height
    t = slope_traversability(elev, CFG)
    assert (t[15:25, 15:25] == 0.0).all()  # on it: too high above its surroundings
    assert (t[14, 15:25] == 0.0).all()  # at its edge: too steep
    assert np.allclose(t[:10, :], 1.0) and np.allclose(t[30:, :], 1.0)  # flat and far: free
    assert (slope_traversability(ramp(10.0), CFG) > 0.5).all()
    assert (slope_traversability(ramp(40.0), CFG) == 0.0).all()


def test_step_baseline_blocks_steps_and_rough_ground() -> None:
    elev = np.zeros((40, 40))
    elev[:, 20:] = 0.25  # a 0.25 m step along y = 2 m
    t = step_traversability(elev, CFG)
    assert (t[:, 19:21] == 0.0).all() and np.allclose(t[:, :18], 1.0)
    rough = np.random.default_rng(0).normal(0.0, 0.1, (40, 40))
    assert np.median(step_traversability(rough, CFG)) == 0.0


def test_unknown_elevation_stays_unknown() -> None:
    elev = np.full((40, 40), np.nan)
    elev[10:30, 10:30] = 0.0
    for t in (slope_traversability(elev, CFG), step_traversability(elev, CFG)):
        assert np.isnan(t[:10]).all() and np.allclose(t[12:28, 12:28], 1.0)


def test_tall_grass_standing_up_in_the_elevation_is_blocked() -> None:
    m = LocalMap(CFG, center=(2.0, 2.0))
    m.layers["elevation"][:] = 0.0
    blades = np.random.default_rng(1).uniform(0.45, 0.75, (6, 40))
    m.layers["elevation"][18:24, :] = blades  # a band of ~0.6 m grass across the map, uneven tops
    m.layers["traversability"][:] = 0.9  # WVN learned it is walkable
    add_geometric_layers(m)
    for name in ("geometric_slope", "geometric_step"):
        assert (m.layers[name][18:24, :] < 0.5).all(), name
        assert (m.layers[name][:15, :] == 1.0).all(), name
