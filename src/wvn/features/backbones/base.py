"""The frozen feature-backbone contract shared by every extractor (paper III-A).

A backbone maps a batch of RGB images ``(B, 3, H, W)`` float in ``[0, 1]`` to dense features
``(B, E, h, w)`` float32, where ``E = feature_dim`` and ``(h, w) = output_size(H, W)``, roughly
``H / stride``. Whether the division rounds up or down depends on the architecture and is
stated by each subclass (convolutions with TensorFlow ``SAME`` padding round up, ViT patch
embeddings round down). Normalisation to the statistics the weights were trained with happens
inside the backbone. Backbones are frozen: eval mode, no parameter requires a gradient, and the
forward pass runs under ``torch.no_grad``.
"""

from __future__ import annotations

import abc
import math

import torch
from torch import Tensor, nn

from wvn.errors import InputError

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "Backbone",
    "check_images",
    "freeze",
    "normalize",
]

IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
"""Per-channel RGB mean of ImageNet, for images scaled to ``[0, 1]``."""
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
"""Per-channel RGB standard deviation of ImageNet, for images scaled to ``[0, 1]``."""


def check_images(images: object, min_size: int = 1) -> Tensor:
    """Return ``images`` if it is a ``(B, 3, H, W)`` floating tensor with ``H, W >= min_size``.

    Raises:
        InputError: not a tensor, wrong rank or channel count, integer dtype, or too small.
    """
    if not isinstance(images, Tensor):
        raise InputError(f"images must be a torch.Tensor (B, 3, H, W), got {type(images).__name__}")
    if images.ndim != 4 or images.shape[1] != 3:
        raise InputError(f"images must have shape (B, 3, H, W), got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise InputError(
            f"images must be floating point RGB in [0, 1], got dtype {images.dtype} "
            "(divide uint8 images by 255)"
        )
    if images.shape[2] < min_size or images.shape[3] < min_size:
        raise InputError(
            f"images must be at least {min_size}x{min_size} pixels, got "
            f"{images.shape[2]}x{images.shape[3]}"
        )
    return images


def normalize(
    images: Tensor, mean: tuple[float, float, float], std: tuple[float, float, float]
) -> Tensor:
    """Per-channel ``(images - mean) / std`` of ``(B, 3, H, W)`` images, as float32."""
    m = torch.tensor(mean, dtype=torch.float32, device=images.device).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32, device=images.device).view(1, 3, 1, 1)
    return (images.float() - m) / s


def freeze(module: nn.Module) -> nn.Module:
    """Put ``module`` in eval mode and stop gradients to all its parameters; return it."""
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


class Backbone(nn.Module, abc.ABC):
    """A frozen dense feature extractor: ``(B, 3, H, W)`` in ``[0, 1]`` -> ``(B, E, h, w)``.

    Subclasses set :attr:`feature_dim` and :attr:`stride`, implement :meth:`extract` and
    :meth:`output_size`. :meth:`forward` checks the input, runs :meth:`extract` without
    gradients and returns float32. :meth:`train` is a no-op so a parent module's ``.train()``
    never switches the frozen batch-norm statistics back to training mode.
    """

    feature_dim: int
    """Number of feature channels ``E``."""
    stride: int
    """Input pixels per output cell along each axis."""
    min_input_size: int = 1
    """Smallest accepted ``H`` and ``W``."""
    runtime: str = "torch"
    """What runs :meth:`extract`: ``torch``, or the runtime of an exported graph."""

    @abc.abstractmethod
    def extract(self, images: Tensor) -> Tensor:
        """Dense features ``(B, E, h, w)`` of checked images ``(B, 3, H, W)`` in ``[0, 1]``."""

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """``(h, w)`` of the feature map for an ``(H, W)`` input; default ``ceil(H / stride)``."""
        return math.ceil(height / self.stride), math.ceil(width / self.stride)

    def forward(self, images: Tensor) -> Tensor:
        """``(B, 3, H, W)`` float RGB in ``[0, 1]`` -> ``(B, feature_dim, h, w)`` float32."""
        check_images(images, self.min_input_size)
        with torch.no_grad():
            return self.extract(images).float()

    def train(self, mode: bool = True) -> Backbone:
        """Ignore ``mode``: a frozen backbone stays in eval mode."""
        return super().train(False)
