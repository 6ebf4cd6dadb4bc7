"""wvn: Wild Visual Navigation, online self-supervised traversability from one RGB camera."""

from wvn.config import WVNConfig, load_config, preset
from wvn.errors import CheckpointError, ConfigError, InputError, WeightsNotFoundError, WVNError
from wvn.geometry import CameraInfo

__all__ = [
    "CameraInfo",
    "CheckpointError",
    "ConfigError",
    "InputError",
    "WVNConfig",
    "WVNError",
    "WeightsNotFoundError",
    "load_config",
    "preset",
]
__version__ = "0.1.0"
