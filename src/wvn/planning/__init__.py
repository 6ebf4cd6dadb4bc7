"""planning box of the wvn block diagram: costmap, signed distance field, SE(2) local planner and
smart carrot (paper IV-B, IV-C), and the recovery behaviours when the planner is stuck."""

from wvn.planning.costmap import (
    SignedDistanceField,
    obstacle_mask,
    planning_layer,
    signed_distance,
)
from wvn.planning.planner import LocalPlanner, carrot_goal, footprint_discs, rollout, wrap_angle
from wvn.planning.recovery import BEHAVIOURS, Recovery, RecoveryEvent

__all__ = [
    "BEHAVIOURS",
    "LocalPlanner",
    "Recovery",
    "RecoveryEvent",
    "SignedDistanceField",
    "carrot_goal",
    "footprint_discs",
    "obstacle_mask",
    "planning_layer",
    "rollout",
    "signed_distance",
    "wrap_angle",
]
