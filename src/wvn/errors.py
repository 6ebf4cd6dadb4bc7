"""Errors raised by wvn. Every error names what was expected and what was given."""

from __future__ import annotations

__all__ = [
    "CheckpointError",
    "ConfigError",
    "InputError",
    "WVNError",
    "WeightsNotFoundError",
]


class WVNError(Exception):
    """Base class of every error raised by wvn."""


class ConfigError(WVNError, ValueError):
    """A configuration value or key is invalid (the message names the key)."""


class InputError(WVNError, ValueError):
    """An input (image, pose, twist, camera info, timestamp) is malformed or inconsistent."""


class WeightsNotFoundError(WVNError, FileNotFoundError):
    """A backbone's weight file is absent (the message names the path and how to get it)."""


class CheckpointError(WVNError):
    """A checkpoint file is missing, truncated, or was written for another configuration."""
