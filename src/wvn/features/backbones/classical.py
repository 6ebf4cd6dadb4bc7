"""Hand-crafted colour and texture features: the paper's classical baseline (Study 3).

The paper compares against dense SIFT over the RGB channels. This baseline keeps the same
ingredients (local colour and gradient-orientation statistics) in a form that is a few torch
convolutions and poolings, with no learned parameter:

- CIE Lab colour (``L / 100``, ``a / 100``, ``b / 100``): cell mean and standard deviation (6);
- gradient-orientation histograms of ``L`` (8 unsigned orientation bins, linear soft binning,
  magnitude-weighted, normalised by the cell's total magnitude) at two scales: the full image
  and a 2x down-sampled one (16), plus the mean gradient magnitude at each scale (2);
- band-pass energy ``|L - blur_sigma(L)|`` for ``sigma`` in 1, 2, 4 pixels (3).

Each statistic is averaged over ``stride x stride`` cells and then over the 3x3 neighbourhood
of cells; both are concatenated (``2 x 27 = 54`` channels). The output has size
``ceil(H / stride)``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from wvn.errors import ConfigError
from wvn.features.backbones.base import Backbone, freeze

__all__ = [
    "N_ORIENTATIONS",
    "ClassicalBackbone",
    "WithClassical",
    "classical_features",
    "rgb_to_lab",
]

N_ORIENTATIONS = 8
"""Unsigned gradient-orientation bins over ``[0, pi)``."""
DOG_SIGMAS: tuple[float, ...] = (1.0, 2.0, 4.0)
"""Gaussian blurs whose residuals measure band-pass (texture) energy, px."""
_BASE_CHANNELS = 6 + 2 * (N_ORIENTATIONS + 1) + len(DOG_SIGMAS)


def rgb_to_lab(rgb: Tensor) -> Tensor:
    """sRGB ``(B, 3, H, W)`` in ``[0, 1]`` -> CIE Lab (D65) ``(B, 3, H, W)``, L in ``[0, 100]``."""
    lin = torch.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    m = torch.tensor(
        [
            [0.412453, 0.357580, 0.180423],
            [0.212671, 0.715160, 0.072169],
            [0.019334, 0.119193, 0.950227],
        ],
        dtype=rgb.dtype,
        device=rgb.device,
    )
    xyz = torch.einsum("ij,bjhw->bihw", m, lin)
    white = torch.tensor([0.950456, 1.0, 1.088754], dtype=rgb.dtype, device=rgb.device)
    t = xyz / white.view(1, 3, 1, 1)
    eps = (6.0 / 29.0) ** 3
    f = torch.where(
        t > eps, t.clamp(min=eps) ** (1.0 / 3.0), t / (3 * (6.0 / 29.0) ** 2) + 4.0 / 29.0
    )
    lum = 116.0 * f[:, 1] - 16.0
    a = 500.0 * (f[:, 0] - f[:, 1])
    b = 200.0 * (f[:, 1] - f[:, 2])
    return torch.stack([lum, a, b], dim=1)


def _gaussian_blur(x: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``(B, 1, H, W)`` with reflect padding."""
    r = max(1, math.ceil(3 * sigma))
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="reflect"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="reflect"), k.view(1, 1, -1, 1))


def _orientation_maps(lum: Tensor) -> Tensor:
    """Soft, magnitude-weighted orientation votes of ``L`` plus the magnitude: ``(B, 9, H, W)``."""
    sobel = (
        torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], device=lum.device) / 8
    )
    kernels = torch.stack([sobel, sobel.T]).unsqueeze(1).to(lum.dtype)
    g = F.conv2d(F.pad(lum, (1, 1, 1, 1), mode="replicate"), kernels)
    mag = torch.sqrt(g[:, :1] ** 2 + g[:, 1:] ** 2)
    theta = torch.atan2(g[:, 1:], g[:, :1]) % math.pi  # unsigned orientation
    pos = theta / math.pi * N_ORIENTATIONS - 0.5
    lo = torch.floor(pos)
    w_hi = pos - lo
    bins = torch.arange(N_ORIENTATIONS, device=lum.device, dtype=lum.dtype).view(1, -1, 1, 1)
    lo_bin = lo % N_ORIENTATIONS
    hi_bin = (lo + 1) % N_ORIENTATIONS
    votes = (bins == lo_bin) * (1 - w_hi) + (bins == hi_bin) * w_hi
    return torch.cat([votes * mag, mag], dim=1)


def _cell_mean(x: Tensor, stride: int) -> Tensor:
    """Average ``(B, C, H, W)`` over ``s x s`` cells -> ``(B, C, ceil(H/s), ceil(W/s))``."""
    return F.avg_pool2d(x, stride, stride, ceil_mode=True, count_include_pad=False)


def _hist_features(votes_cells: Tensor) -> Tensor:
    """Normalise the orientation bins by the summed magnitude; keep the mean magnitude."""
    hist, mag = votes_cells[:, :-1], votes_cells[:, -1:]
    # The floor keeps flat cells' histograms near 0 instead of amplifying rounding noise.
    return torch.cat([hist / (hist.sum(dim=1, keepdim=True) + 1e-3), mag], dim=1)


def classical_features(images: Tensor, stride: int = 8) -> Tensor:
    """Dense colour + texture features ``(B, 54, ceil(H/stride), ceil(W/stride))``.

    Args:
        images: ``(B, 3, H, W)`` RGB in ``[0, 1]``.
        stride: cell size in pixels.
    """
    lab = rgb_to_lab(images.float().clamp(0.0, 1.0))
    lum = lab[:, :1]
    scaled = lab / 100.0
    size = (math.ceil(images.shape[-2] / stride), math.ceil(images.shape[-1] / stride))

    colour_mean = _cell_mean(scaled, stride)
    colour_var = (_cell_mean(scaled**2, stride) - colour_mean**2).clamp(min=0.0)
    fine = _hist_features(_cell_mean(_orientation_maps(lum / 100.0), stride))
    half = F.avg_pool2d(lum / 100.0, 2, 2, ceil_mode=True)
    coarse_votes = _cell_mean(_orientation_maps(half), max(1, stride // 2))
    coarse = _hist_features(coarse_votes[..., : size[0], : size[1]])
    if coarse.shape[-2:] != size:  # odd sizes: the half-resolution grid can fall one cell short
        coarse = F.interpolate(coarse, size=size, mode="nearest")
    dog = torch.cat([(lum - _gaussian_blur(lum, s)).abs() / 100.0 for s in DOG_SIGMAS], dim=1)
    base = torch.cat([colour_mean, colour_var.sqrt(), fine, coarse, _cell_mean(dog, stride)], dim=1)
    context = F.avg_pool2d(base, 3, 1, 1, count_include_pad=False)
    return torch.cat([base, context], dim=1)


class ClassicalBackbone(Backbone):
    """:func:`classical_features` as a :class:`Backbone` (no parameters, 54 channels).

    Output size ``ceil(H / stride)``.
    """

    def __init__(self, stride: int = 8) -> None:
        super().__init__()
        self.stride = stride
        self.feature_dim = 2 * _BASE_CHANNELS
        self.min_input_size = 4
        freeze(self)

    def extract(self, images: Tensor) -> Tensor:
        """``(B, 3, H, W)`` in ``[0, 1]`` -> ``(B, 54, ceil(H/stride), ceil(W/stride))``."""
        return classical_features(images, self.stride)


class WithClassical(Backbone):
    """A backbone's features with :func:`classical_features` at its stride appended
    (``backbone.add_classical``): ``feature_dim = backbone.feature_dim + 54``.

    Raises:
        ConfigError: the backbone's output grid is not ``ceil(H / stride)`` (e.g. a ViT).
    """

    def __init__(self, backbone: Backbone) -> None:
        super().__init__()
        probe = (4 * backbone.stride + 1, 4 * backbone.stride + 3)
        if backbone.output_size(*probe) != ClassicalBackbone(backbone.stride).output_size(*probe):
            raise ConfigError(
                f"backbone.add_classical needs a backbone whose feature grid is ceil(H / stride); "
                f"{type(backbone).__name__} gives {backbone.output_size(*probe)} for {probe}"
            )
        self.backbone = backbone
        self.classical = ClassicalBackbone(backbone.stride)
        self.stride = backbone.stride
        self.feature_dim = backbone.feature_dim + self.classical.feature_dim
        self.min_input_size = max(backbone.min_input_size, self.classical.min_input_size)
        freeze(self)

    def extract(self, images: Tensor) -> Tensor:
        """``(B, 3, H, W)`` -> ``(B, E + 54, ceil(H/stride), ceil(W/stride))``."""
        return torch.cat(
            [self.backbone.extract(images).float(), self.classical.extract(images)], dim=1
        )
