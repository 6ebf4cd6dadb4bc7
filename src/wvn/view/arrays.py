"""Array encodings shared by the ROS node, the rerun view and the MCAP outputs (no ROS, no
rerun): the overlay image, occupancy values and the footprints as coloured triangles."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["OVERLAY_ALPHA", "footprint_triangles", "occupancy_values", "overlay_rgb"]

OVERLAY_ALPHA = 0.5
"""Weight of the traversability colours in the overlay image."""

_QUAD_TRIANGLES = (0, 1, 2, 0, 2, 3)
"""Corners of a polygon's two triangles."""


def overlay_rgb(
    rgb: NDArray[np.uint8], traversability: NDArray[np.float32], traversable: NDArray[np.bool_]
) -> NDArray[np.uint8]:
    """The image with its traversability blended in (turbo: blue 0 to red 1), and the boundary
    of the thresholded mask drawn in white."""
    v = np.clip(np.nan_to_num(traversability, nan=0.0), 0.0, 1.0)
    bgr = cv2.applyColorMap((v * 255.0).astype(np.uint8), cv2.COLORMAP_TURBO)
    colours = np.ascontiguousarray(bgr[..., ::-1])
    blend = cv2.addWeighted(rgb, 1.0 - OVERLAY_ALPHA, colours, OVERLAY_ALPHA, 0.0)
    out: NDArray[np.uint8] = np.asarray(blend, dtype=np.uint8)
    mask = traversable.astype(np.uint8)
    edge = cv2.morphologyEx(mask, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    out[edge] = 255
    return out


def occupancy_values(traversability: NDArray[np.float64]) -> NDArray[np.int8]:
    """ROS occupancy of each cell: ``round(100 (1 - traversability))``, -1 where NaN."""
    trav = np.asarray(traversability, dtype=np.float64)
    occ = np.where(np.isnan(trav), -1, np.rint(100.0 * (1.0 - np.clip(trav, 0.0, 1.0))))
    return occ.astype(np.int8)


def footprint_triangles(
    polygons: NDArray[np.float64], scores: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Polygons ``(P, 4, 3)`` as triangle corners ``(6 P, 3)`` (two triangles each) and their
    RGBA colours ``(6 P, 4)`` in ``[0, 1]``: red at score 0 to green at 1, alpha 0.8."""
    quads = np.asarray(polygons, np.float64).reshape(-1, 4, 3)
    s = np.clip(np.asarray(scores, np.float64).reshape(-1), 0.0, 1.0)
    points = quads[:, _QUAD_TRIANGLES, :].reshape(-1, 3)
    colour = np.stack([1.0 - s, s, np.zeros_like(s), np.full_like(s, 0.8)], axis=1)
    return points, np.repeat(colour, len(_QUAD_TRIANGLES), axis=0)
