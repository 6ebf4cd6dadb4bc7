"""planning box of the wvn block diagram: costmap, signed distance field, SE(2) local planner and
smart carrot (paper IV-B, IV-C)."""

from wvn.planning.costmap import SignedDistanceField, obstacle_mask, signed_distance
from wvn.planning.planner import LocalPlanner, carrot_goal, rollout, wrap_angle

__all__ = [
    "LocalPlanner",
    "SignedDistanceField",
    "carrot_goal",
    "obstacle_mask",
    "rollout",
    "signed_distance",
    "wrap_angle",
]
