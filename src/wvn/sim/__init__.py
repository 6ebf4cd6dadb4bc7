"""Simulation box of wvn: MuJoCo field worlds, a ground robot, its camera, a demonstration operator.

Importing :mod:`wvn.sim` sets ``MUJOCO_GL=egl`` when the variable is unset, before MuJoCo is
imported, so frames render offscreen on machines without a display (Mesa's EGL renders on the CPU
through llvmpipe). Set ``MUJOCO_GL=osmesa`` (Debian ``libosmesa6``) to use OSMesa instead. If
MuJoCo was imported before :mod:`wvn.sim` with the variable unset, its default (GLFW) needs a
display and :class:`Simulator` raises :class:`RenderError` at the first frame.

``import wvn`` never imports this package; it needs the ``sim`` extra (``mujoco``).

Example:
    >>> from wvn.sim import Simulator, build_world, DemonstrationOperator   # doctest: +SKIP
    >>> world = build_world("forest", seed=3)                               # doctest: +SKIP
    >>> sim = Simulator(world, WVNConfig())                                 # doctest: +SKIP
    >>> frame = sim.render()  # rgb, depth, classes, gt, camera, T_world_base  # doctest: +SKIP
"""

from __future__ import annotations

import os
import sys
import warnings

if "MUJOCO_GL" not in os.environ and "mujoco" in sys.modules:
    warnings.warn(
        "mujoco was imported before wvn.sim with MUJOCO_GL unset, so it will try a windowed GL "
        "backend; import wvn.sim first or export MUJOCO_GL=egl for offscreen rendering",
        RuntimeWarning,
        stacklevel=2,
    )
os.environ.setdefault("MUJOCO_GL", "egl")

from wvn.sim.camera import camera_extrinsic, sim_camera
from wvn.sim.layout import PRESETS, Layout, WorldObject
from wvn.sim.operator import (
    DemonstrationOperator,
    Glance,
    SimSample,
    best_horizon_row,
    demonstrate,
    held_out_views,
    horizon_baseline,
    horizon_row,
)
from wvn.sim.overview import world_map
from wvn.sim.recorder import SimRecorder, gt_to_mono8, record_demonstration
from wvn.sim.simulator import Frame, RenderError, Simulator
from wvn.sim.terrain import (
    GT_TRAVERSABLE,
    GT_UNKNOWN,
    GT_UNTRAVERSABLE,
    TRAVERSABLE_CLASSES,
    TerrainClass,
    classes_to_gt,
)
from wvn.sim.worlds import World, build_world

__all__ = [
    "GT_TRAVERSABLE",
    "GT_UNKNOWN",
    "GT_UNTRAVERSABLE",
    "PRESETS",
    "TRAVERSABLE_CLASSES",
    "DemonstrationOperator",
    "Frame",
    "Glance",
    "Layout",
    "RenderError",
    "SimRecorder",
    "SimSample",
    "Simulator",
    "TerrainClass",
    "World",
    "WorldObject",
    "best_horizon_row",
    "build_world",
    "camera_extrinsic",
    "classes_to_gt",
    "demonstrate",
    "gt_to_mono8",
    "held_out_views",
    "horizon_baseline",
    "horizon_row",
    "record_demonstration",
    "sim_camera",
    "world_map",
]
