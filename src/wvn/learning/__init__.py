"""learning box of the wvn block diagram: MLP, confidence, losses, adaptive threshold, learner."""

from wvn.learning.checkpoint import load_checkpoint, save_checkpoint
from wvn.learning.confidence import (
    ConfidenceGenerator,
    ConfidenceStats,
    gaussian_confidence,
    linear_confidence,
)
from wvn.learning.learner import Batch, BatchSource, Learner, Prediction, StepResult
from wvn.learning.losses import LossTerms, reconstruction_loss, total_loss, traversability_loss
from wvn.learning.model import NetWeights, TraversabilityNet, net_forward
from wvn.learning.threshold import adaptive_threshold, threshold_at_fpr

__all__ = [
    "Batch",
    "BatchSource",
    "ConfidenceGenerator",
    "ConfidenceStats",
    "Learner",
    "LossTerms",
    "NetWeights",
    "Prediction",
    "StepResult",
    "TraversabilityNet",
    "adaptive_threshold",
    "gaussian_confidence",
    "linear_confidence",
    "load_checkpoint",
    "net_forward",
    "reconstruction_loss",
    "save_checkpoint",
    "threshold_at_fpr",
    "total_loss",
    "traversability_loss",
]
