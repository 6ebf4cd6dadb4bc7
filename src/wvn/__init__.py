"""wvn: Wild Visual Navigation, online self-supervised traversability from one RGB camera.

The public API: :class:`WVNPipeline` (the online loop), :class:`WVNConfig` and
:func:`load_config` / :func:`preset` (the one configuration), :class:`CameraInfo`, and the errors.
``import wvn`` stays light; the pipeline (torch, OpenCV) loads on first use.
"""

from typing import TYPE_CHECKING, Any

from wvn.config import WVNConfig, load_config, preset
from wvn.errors import CheckpointError, ConfigError, InputError, WeightsNotFoundError, WVNError
from wvn.geometry import CameraInfo

if TYPE_CHECKING:
    from wvn.pipeline import ImageResult, Prediction, WVNPipeline

__all__ = [
    "CameraInfo",
    "CheckpointError",
    "ConfigError",
    "ImageResult",
    "InputError",
    "Prediction",
    "WVNConfig",
    "WVNError",
    "WVNPipeline",
    "WeightsNotFoundError",
    "load_config",
    "preset",
]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in ("WVNPipeline", "Prediction", "ImageResult"):
        from wvn import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'wvn' has no attribute {name!r}")
