"""Terrain classes of the simulated worlds and their ground-truth traversability.

Every pixel of a simulated frame belongs to one :class:`TerrainClass`. Traversability is a property
of the class for the simulated robot: it walks on dirt and short grass, pushes through tall grass
(which geometry would call an obstacle: the paper's central case), is blocked by bushes, trees and
rocks, and is stopped by mud and water. Sky is unknown.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "GT_TRAVERSABLE",
    "GT_UNKNOWN",
    "GT_UNTRAVERSABLE",
    "TRAVERSABLE_CLASSES",
    "TerrainClass",
    "classes_to_gt",
]

GT_UNTRAVERSABLE = 0
"""Ground-truth value of an untraversable pixel."""
GT_TRAVERSABLE = 1
"""Ground-truth value of a traversable pixel."""
GT_UNKNOWN = 255
"""Ground-truth value of a pixel with no traversability (sky)."""


class TerrainClass(IntEnum):
    """Semantic class of a surface in the simulated world."""

    DIRT_PATH = 0
    SHORT_GRASS = 1
    TALL_GRASS = 2
    BUSH = 3
    TREE = 4
    ROCK = 5
    WATER = 6
    MUD = 7
    SKY = 8


TRAVERSABLE_CLASSES = frozenset(
    {TerrainClass.DIRT_PATH, TerrainClass.SHORT_GRASS, TerrainClass.TALL_GRASS}
)
"""Classes the simulated robot can walk on or through."""

_GT_OF_CLASS = np.full(256, GT_UNKNOWN, dtype=np.uint8)
for _c in TerrainClass:
    if _c is not TerrainClass.SKY:
        _GT_OF_CLASS[_c] = GT_TRAVERSABLE if _c in TRAVERSABLE_CLASSES else GT_UNTRAVERSABLE


def classes_to_gt(classes: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Map a class image ``(H, W)`` of :class:`TerrainClass` values to ground truth ``(H, W)``.

    Returns 1 (traversable), 0 (untraversable) or 255 (unknown: sky or any value not a class).
    """
    return _GT_OF_CLASS[np.asarray(classes, dtype=np.uint8)]
