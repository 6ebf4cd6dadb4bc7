"""mapping box of the wvn block diagram: the robot-centric terrain map (paper IV-A) and the
geometric traversability baselines on it (paper V-B)."""

from wvn.mapping.geometric import add_geometric_layers, slope_traversability, step_traversability
from wvn.mapping.local_map import LAYERS, LocalMap

__all__ = [
    "LAYERS",
    "LocalMap",
    "add_geometric_layers",
    "slope_traversability",
    "step_traversability",
]
