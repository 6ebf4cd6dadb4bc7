"""Supervision generation: traversability score (paper III-B), footprints, reprojection (III-C)."""

from wvn.supervision.footprint import footprint_polygon, footprint_track
from wvn.supervision.reprojection import (
    backproject,
    project_world,
    reproject_track,
    segment_labels,
)
from wvn.supervision.score import (
    KalmanFilter1D,
    TraversabilityScorer,
    traversability_from_error,
    velocity_error,
)

__all__ = [
    "KalmanFilter1D",
    "TraversabilityScorer",
    "backproject",
    "footprint_polygon",
    "footprint_track",
    "project_world",
    "reproject_track",
    "segment_labels",
    "traversability_from_error",
    "velocity_error",
]
