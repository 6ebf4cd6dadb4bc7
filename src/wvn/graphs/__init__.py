"""Supervision graph (short footprint track) and mission graph (training data), paper III-C."""

from wvn.graphs.mission_graph import MissionGraph, MissionNode, compact_segments
from wvn.graphs.supervision_graph import SupervisionGraph, SupervisionNode

__all__ = [
    "MissionGraph",
    "MissionNode",
    "SupervisionGraph",
    "SupervisionNode",
    "compact_segments",
]
