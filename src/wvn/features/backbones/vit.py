"""ViT-S backbones of DINO (ViT-S/8, ViT-S/16; Caron et al. 2021) and DINOv2 (ViT-S/14).

The module layout reproduces the parameter names of the official checkpoints, so they load
with ``strict=True``:

- DINO (``dino_deitsmall{8,16}_pretrain.pth``): ``cls_token (1, 1, 384)``,
  ``pos_embed (1, 1 + (224/p)^2, 384)``, ``patch_embed.proj.{weight,bias}``,
  ``blocks.{i}.{norm1, attn.qkv, attn.proj, norm2, mlp.fc1, mlp.fc2}.{weight,bias}``,
  ``norm.{weight,bias}``;
- DINOv2 (``dinov2_vits14_pretrain.pth``): the same plus ``mask_token (1, 384)``, layer scale
  ``blocks.{i}.ls1.gamma`` / ``ls2.gamma`` ``(384,)``, and ``pos_embed (1, 1 + 37 * 37, 384)``
  (trained at 518 px).

All: 12 pre-norm blocks, width 384, 6 heads, MLP ratio 4, exact GELU, LayerNorm eps 1e-6, QKV
bias. Position embeddings are bicubically interpolated to the input's patch grid the way the
official code does (scale factor ``(n + 0.1) / sqrt(N)``). Dense features are the last layer's
normalised patch tokens, ``(B, 384, H // p, W // p)``: the patch embedding drops the right and
bottom remainder, so ``output_size`` rounds down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wvn.errors import CheckpointError, WeightsNotFoundError
from wvn.features.backbones.base import IMAGENET_MEAN, IMAGENET_STD, Backbone, freeze, normalize

__all__ = [
    "VIT_SPECS",
    "ViTBackbone",
    "ViTSpec",
    "VisionTransformer",
    "interpolate_pos_embed",
    "load_vit_checkpoint",
]


@dataclass(frozen=True)
class ViTSpec:
    """Architecture and checkpoint facts of one ViT variant."""

    patch: int
    pos_grid: int
    """Side of the square patch grid the position embeddings were trained on."""
    layer_scale: bool
    mask_token: bool
    checkpoint: str
    """File name of the official backbone checkpoint."""
    url: str
    """Where the official checkpoint is published."""
    dim: int = 384
    depth: int = 12
    heads: int = 6
    mlp_ratio: int = 4


_FB = "https://dl.fbaipublicfiles.com"
VIT_SPECS: dict[str, ViTSpec] = {
    "dino_vits8": ViTSpec(
        patch=8,
        pos_grid=28,
        layer_scale=False,
        mask_token=False,
        checkpoint="dino_deitsmall8_pretrain.pth",
        url=f"{_FB}/dino/dino_deitsmall8_pretrain/dino_deitsmall8_pretrain.pth",
    ),
    "dino_vits16": ViTSpec(
        patch=16,
        pos_grid=14,
        layer_scale=False,
        mask_token=False,
        checkpoint="dino_deitsmall16_pretrain.pth",
        url=f"{_FB}/dino/dino_deitsmall16_pretrain/dino_deitsmall16_pretrain.pth",
    ),
    "dinov2_vits14": ViTSpec(
        patch=14,
        pos_grid=37,
        layer_scale=True,
        mask_token=True,
        checkpoint="dinov2_vits14_pretrain.pth",
        url=f"{_FB}/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth",
    ),
}
"""The supported ViT-S variants by backbone name."""

LN_EPS = 1e-6


class PatchEmbed(nn.Module):
    """Non-overlapping ``p x p`` patches -> tokens: ``(B, 3, H, W)`` -> ``(B, (H//p)(W//p), D)``."""

    def __init__(self, patch: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused QKV projection."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # scale 1/sqrt(head_dim)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class Mlp(nn.Module):
    """Two-layer perceptron with exact GELU."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class LayerScale(nn.Module):
    """Per-channel residual scaling ``gamma * x`` (DINOv2)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block; layer scale on both residual branches when enabled."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, layer_scale: bool) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=LN_EPS)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.ls1: nn.Module = LayerScale(dim) if layer_scale else nn.Identity()
        self.ls2: nn.Module = LayerScale(dim) if layer_scale else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


def interpolate_pos_embed(pos_embed: Tensor, grid_h: int, grid_w: int) -> Tensor:
    """Resize position embeddings ``(1, 1 + N, D)`` (square grid) to ``(1, 1 + gh * gw, D)``.

    Bicubic, with the official code's ``+ 0.1`` on the target grid in the scale factor (it
    guards against ``floor`` rounding the output size down). The class token's embedding is
    kept as is; a grid of the trained size is returned unchanged.
    """
    n = pos_embed.shape[1] - 1
    side = math.isqrt(n)
    if side * side != n:
        raise CheckpointError(f"pos_embed must hold 1 + a square number of tokens, got {n + 1}")
    if grid_h == side and grid_w == side:
        return pos_embed
    cls_pos, patch_pos = pos_embed[:, :1], pos_embed[:, 1:]
    d = pos_embed.shape[-1]
    grid = patch_pos.float().reshape(1, side, side, d).permute(0, 3, 1, 2)
    grid = F.interpolate(
        grid,
        scale_factor=((grid_h + 0.1) / side, (grid_w + 0.1) / side),
        mode="bicubic",
        align_corners=False,
    )
    assert grid.shape[-2:] == (grid_h, grid_w), grid.shape  # guaranteed by the +0.1 offset
    patch_pos = grid.permute(0, 2, 3, 1).reshape(1, grid_h * grid_w, d).to(pos_embed.dtype)
    return torch.cat([cls_pos, patch_pos], dim=1)


class VisionTransformer(nn.Module):
    """ViT trunk with official parameter names; :meth:`forward` returns normalised tokens."""

    def __init__(self, spec: ViTSpec) -> None:
        super().__init__()
        self.spec = spec
        d = spec.dim
        self.patch_embed = PatchEmbed(spec.patch, d)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + spec.pos_grid**2, d))
        if spec.mask_token:  # used only for masked training; kept so checkpoints load strictly
            self.mask_token = nn.Parameter(torch.zeros(1, d))
        self.blocks = nn.ModuleList(
            Block(d, spec.heads, spec.mlp_ratio, spec.layer_scale) for _ in range(spec.depth)
        )
        self.norm = nn.LayerNorm(d, eps=LN_EPS)
        self._init_random()

    def _init_random(self) -> None:
        """Truncated-normal (std 0.02) init, as the official code; overwritten by checkpoints."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.trunc_normal_(self.cls_token, std=0.02)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: Tensor) -> Tensor:
        """Normalised ``(B, 3, H, W)`` -> last-layer tokens ``(B, 1 + (H//p)(W//p), D)``."""
        p = self.spec.patch
        gh, gw = x.shape[-2] // p, x.shape[-1] // p
        tokens = self.patch_embed(x)
        tokens = torch.cat([self.cls_token.expand(x.shape[0], -1, -1), tokens], dim=1)
        tokens = tokens + interpolate_pos_embed(self.pos_embed, gh, gw)
        for block in self.blocks:
            tokens = block(tokens)
        return self.norm(tokens)


def _expected_shapes(model: nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def load_vit_checkpoint(model: VisionTransformer, path: str | Path, name: str) -> None:
    """Load an official backbone checkpoint (plain state dict) into ``model`` with ``strict=True``.

    Raises:
        WeightsNotFoundError: ``path`` does not exist (the message names the file to put there).
        CheckpointError: the file is truncated or not a torch file, is not a state dict, or its
            keys or shapes differ from the architecture (the message lists the differences).
    """
    p = Path(path)
    spec = model.spec
    if not p.is_file():
        raise WeightsNotFoundError(
            f"{name} weights not found at {p}; download the official backbone checkpoint "
            f"{spec.checkpoint} from {spec.url} and put it there (or set backbone.weights)"
        )
    try:
        state: Any = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, ...: torch raises several types
        raise CheckpointError(
            f"cannot read {name} checkpoint {p} (truncated or not a torch file): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(
            f"{name} checkpoint {p} must be a plain state dict of tensors "
            f"(the official {spec.checkpoint} format), got {type(state).__name__}"
            + (f" with keys {sorted(state)[:5]}" if isinstance(state, dict) else "")
        )
    expected = _expected_shapes(model)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong = sorted(
        f"{k}: expected {expected[k]}, got {tuple(state[k].shape)}"
        for k in set(expected) & set(state)
        if tuple(state[k].shape) != expected[k]
    )
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing keys {missing[:6]}{' ...' if len(missing) > 6 else ''}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected[:6]}{' ...' if len(unexpected) > 6 else ''}")
        if wrong:
            parts.append(f"shape mismatches {wrong[:4]}")
        raise CheckpointError(
            f"{name} checkpoint {p} does not match the {spec.checkpoint} format: "
            + "; ".join(parts)
        )
    model.load_state_dict(state, strict=True)


class ViTBackbone(Backbone):
    """Dense ViT-S features: last-layer patch tokens ``(B, 384, H // p, W // p)``.

    Args:
        name: one of :data:`VIT_SPECS` (``dino_vits8``, ``dino_vits16``, ``dinov2_vits14``).
        weights: path of the official checkpoint; required unless ``pretrained`` is ``False``.
        pretrained: ``False`` keeps a random initialisation (for timing and tests).

    Raises:
        WeightsNotFoundError, CheckpointError: see :func:`load_vit_checkpoint`.
    """

    def __init__(self, name: str, weights: str | Path | None, pretrained: bool = True) -> None:
        super().__init__()
        if name not in VIT_SPECS:
            raise KeyError(f"unknown ViT backbone {name!r}; choose one of {sorted(VIT_SPECS)}")
        spec = VIT_SPECS[name]
        self.name = name
        self.vit = VisionTransformer(spec)
        if pretrained:
            if weights is None:
                raise WeightsNotFoundError(
                    f"{name} needs backbone.weights: download {spec.checkpoint} from {spec.url} "
                    "and set backbone.weights to its local path"
                )
            load_vit_checkpoint(self.vit, weights, name)
        self.feature_dim = spec.dim
        self.stride = spec.patch
        self.min_input_size = spec.patch
        freeze(self)

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """``(H // p, W // p)``: the patch embedding drops the remainder."""
        return height // self.stride, width // self.stride

    def extract(self, images: Tensor) -> Tensor:
        """``(B, 3, H, W)`` in ``[0, 1]`` -> ``(B, 384, H // p, W // p)``."""
        b = images.shape[0]
        gh, gw = self.output_size(images.shape[-2], images.shape[-1])
        tokens = self.vit(normalize(images, IMAGENET_MEAN, IMAGENET_STD))
        return tokens[:, 1:].transpose(1, 2).reshape(b, self.feature_dim, gh, gw)
