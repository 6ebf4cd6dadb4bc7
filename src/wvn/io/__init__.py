"""io box of the wvn block diagram: robot logs as ROS bags (ROS 2 MCAP written; ROS 1, ROS 2
sqlite3 and MCAP read) through the pure-Python ``rosbags``, with no ROS installed."""

from wvn.io.bag import DEFAULT_REQUIRED, BagWriter, LogReader, log_summary, read_log
from wvn.io.errors import LogError, LogNotFoundError, MessageDecodeError, MissingTopicError
from wvn.io.messages import (
    CameraInfoEvent,
    CommandEvent,
    Event,
    GroundTruthEvent,
    ImageEvent,
    OdometryEvent,
    Role,
    TransformEvent,
)

__all__ = [
    "DEFAULT_REQUIRED",
    "BagWriter",
    "CameraInfoEvent",
    "CommandEvent",
    "Event",
    "GroundTruthEvent",
    "ImageEvent",
    "LogError",
    "LogNotFoundError",
    "LogReader",
    "MessageDecodeError",
    "MissingTopicError",
    "OdometryEvent",
    "Role",
    "TransformEvent",
    "log_summary",
    "read_log",
]
