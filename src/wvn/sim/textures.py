"""Procedural textures of the simulated worlds: fractal noise, ground and object surfaces.

Every class has a look of its own (colour, grain, streaks, speckles), so a learned model can tell
dirt from grass or mud from the image, as on real frames. All functions are pure: the same
generator state gives the same texture. Images are ``(H, W, 3)`` uint8 RGB.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.sim.terrain import TerrainClass

__all__ = [
    "GROUND_COLOURS",
    "OBJECT_TEXTURES",
    "encode_png",
    "fractal_noise",
    "ground_texture",
    "object_texture",
    "streak_noise",
]

FloatImage = NDArray[np.float32]

GROUND_COLOURS: dict[TerrainClass, tuple[float, float, float]] = {
    TerrainClass.DIRT_PATH: (0.55, 0.44, 0.31),
    TerrainClass.SHORT_GRASS: (0.30, 0.50, 0.18),
    TerrainClass.TALL_GRASS: (0.42, 0.43, 0.19),
    TerrainClass.MUD: (0.23, 0.16, 0.11),
    TerrainClass.WATER: (0.20, 0.17, 0.13),
}
"""Base RGB colour in ``[0, 1]`` of each ground class (the bed under the water is dark silt)."""

OBJECT_TEXTURES = ("bark", "leaves", "fruit_leaves", "fir", "bush", "rock", "water")
"""Names accepted by :func:`object_texture`."""


def fractal_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    cells: int = 4,
    octaves: int = 4,
    persistence: float = 0.5,
) -> FloatImage:
    """Smooth multi-octave value noise ``(H, W)`` in ``[0, 1]``.

    Octave ``k`` interpolates a random grid of ``cells * 2**k`` cells; its amplitude is
    ``persistence**k``.
    """
    h, w = shape
    out = np.zeros((h, w), dtype=np.float32)
    amp = 1.0
    for k in range(octaves):
        n = cells * 2**k
        grid = rng.random((n + 1, n + 1), dtype=np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= persistence
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / max(hi - lo, 1e-6)


def streak_noise(
    rng: np.random.Generator, shape: tuple[int, int], length: int, width: int = 1
) -> FloatImage:
    """Noise ``(H, W)`` in ``[0, 1]`` stretched into vertical streaks ``length`` pixels long."""
    h, w = shape
    grid = rng.random((max(2, h // max(length, 1)), max(2, w // max(width, 1))), dtype=np.float32)
    return np.asarray(cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR), dtype=np.float32)


def _speckles(
    rng: np.random.Generator, shape: tuple[int, int], density: float, radius: int
) -> FloatImage:
    """Binary dots ``(H, W)`` (float 0/1): a fraction ``density`` of seeds grown to ``radius``."""
    seeds = (rng.random(shape) < density).astype(np.uint8)
    if radius > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
        return np.asarray(cv2.dilate(seeds, kernel), dtype=np.float32)
    return seeds.astype(np.float32)


def _pebbles(
    rng: np.random.Generator, shape: tuple[int, int], density: float, sigma: float
) -> FloatImage:
    """Soft round dots ``(H, W)`` in ``[0, 1]``: a fraction ``density`` of seeds blurred by
    ``sigma`` pixels (round where a dilated single pixel would look like a cross)."""
    seeds = (rng.random(shape) < density).astype(np.float32)
    dots = cv2.GaussianBlur(seeds, (0, 0), max(sigma, 0.5))
    return np.asarray(
        np.clip(dots * (2 * np.pi * max(sigma, 0.5) ** 2), 0.0, 1.0), dtype=np.float32
    )


def _mix(
    base: tuple[float, float, float], other: tuple[float, float, float], t: FloatImage
) -> FloatImage:
    """Per-pixel blend ``(H, W, 3)`` of two colours by weight ``t`` ``(H, W)`` in ``[0, 1]``."""
    a = np.asarray(base, dtype=np.float32)
    b = np.asarray(other, dtype=np.float32)
    return a + (b - a) * t[..., None]


def _class_pattern(
    cls: TerrainClass, rng: np.random.Generator, shape: tuple[int, int], texel_m: float
) -> FloatImage:
    """Surface ``(H, W, 3)`` float RGB of one ground class; ``texel_m``: texel size, m."""
    base = GROUND_COLOURS[cls]
    px = max(1, round(0.05 / texel_m))  # texels per 5 cm, so grain sizes stay metric
    if cls is TerrainClass.DIRT_PATH:
        img = _mix(base, (0.42, 0.33, 0.23), fractal_noise(rng, shape, cells=16, octaves=4))
        img *= (0.85 + 0.3 * rng.random(shape, dtype=np.float32))[..., None]
        img = _blend(img, (0.66, 0.60, 0.52), 0.8 * _pebbles(rng, shape, 0.003, 0.6 * px))
        return _blend(img, (0.30, 0.24, 0.17), 0.7 * _pebbles(rng, shape, 0.002, 0.5 * px))
    if cls is TerrainClass.SHORT_GRASS:
        img = _mix(base, (0.45, 0.55, 0.20), fractal_noise(rng, shape, cells=8, octaves=3))
        img *= (0.7 + 0.5 * streak_noise(rng, shape, length=3 * px))[..., None]
        return _blend(img, (0.15, 0.30, 0.10), 0.8 * _speckles(rng, shape, 0.01, 0))
    if cls is TerrainClass.TALL_GRASS:
        img = _mix(base, (0.55, 0.50, 0.25), fractal_noise(rng, shape, cells=12, octaves=3))
        return (
            img
            * (0.6 + 0.6 * streak_noise(rng, shape, length=6 * px, width=max(1, px // 3)))[
                ..., None
            ]
        )
    if cls is TerrainClass.MUD:
        wet = np.clip((fractal_noise(rng, shape, cells=6, octaves=4) - 0.55) * 5.0, 0.0, 1.0)
        img = _mix(base, (0.30, 0.22, 0.15), fractal_noise(rng, shape, cells=24, octaves=2))
        return _blend(img, (0.33, 0.32, 0.34), 0.8 * wet)
    img = _mix(base, (0.12, 0.12, 0.11), fractal_noise(rng, shape, cells=8, octaves=3))
    return img.astype(np.float32)


def _blend(img: FloatImage, colour: tuple[float, float, float], weight: FloatImage) -> FloatImage:
    """Paint ``colour`` over ``img`` ``(H, W, 3)`` with per-pixel ``weight`` ``(H, W)``."""
    c = np.asarray(colour, dtype=np.float32)
    return (img + (c - img) * weight[..., None]).astype(np.float32)


def ground_texture(
    class_map: NDArray[np.uint8],
    rng: np.random.Generator,
    texel_m: float,
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> NDArray[np.uint8]:
    """Ground texture ``(T, T, 3)`` uint8 of a class map ``(T, T)`` of :class:`TerrainClass`.

    Each class gets its own pattern; boundaries are blended over a few texels and a large-scale
    brightness variation, multiplied by ``tint``, spans the whole ground. Row and column order are
    those of ``class_map``.

    Raises:
        InputError: ``class_map`` is not 2-D or holds a class with no ground pattern.
    """
    if class_map.ndim != 2:
        raise InputError(f"class_map must be (T, T), got shape {class_map.shape}")
    shape = (int(class_map.shape[0]), int(class_map.shape[1]))
    present = [TerrainClass(int(c)) for c in np.unique(class_map)]
    unknown = [c.name for c in present if c not in GROUND_COLOURS]
    if unknown:
        raise InputError(
            f"class_map holds classes with no ground pattern: {unknown}; "
            f"allowed {list(GROUND_COLOURS)}"
        )
    sigma = max(1.0, 0.04 / texel_m)
    out = np.zeros((*shape, 3), dtype=np.float32)
    total = np.zeros(shape, dtype=np.float32)
    pad = int(3 * sigma) + 1
    for cls in present:
        mask = class_map == cls
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        # patterns are drawn only over the class's bounding box: most classes cover little ground
        box = (
            slice(max(rows[0] - pad, 0), rows[-1] + pad + 1),
            slice(max(cols[0] - pad, 0), cols[-1] + pad + 1),
        )
        weight = cv2.GaussianBlur(mask[box].astype(np.float32), (0, 0), sigma)
        crop = (int(weight.shape[0]), int(weight.shape[1]))
        out[box] += _class_pattern(cls, rng, crop, texel_m) * weight[..., None]
        total[box] += weight
    out /= np.maximum(total, 1e-6)[..., None]
    shade = 0.8 + 0.4 * fractal_noise(rng, shape, cells=3, octaves=3)
    out *= shade[..., None] * np.asarray(tint, dtype=np.float32)
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)


def object_texture(kind: str, rng: np.random.Generator, size: int = 128) -> NDArray[np.uint8]:
    """Texture ``(size, size, 3)`` uint8 of an object surface named in :data:`OBJECT_TEXTURES`.

    Raises:
        InputError: ``kind`` is not a known texture.
    """
    shape = (size, size)
    if kind == "bark":
        img = _mix(
            (0.36, 0.27, 0.19),
            (0.22, 0.17, 0.13),
            streak_noise(rng, shape, length=size // 3, width=2),
        )
        img = _blend(
            img,
            (0.12, 0.09, 0.07),
            0.9 * (streak_noise(rng, shape, size // 2, 1) > 0.85).astype(np.float32),
        )
    elif kind in ("leaves", "fruit_leaves"):
        img = _mix(
            (0.18, 0.40, 0.12), (0.38, 0.58, 0.20), fractal_noise(rng, shape, cells=8, octaves=3)
        )
        img = _blend(img, (0.08, 0.20, 0.06), 0.8 * _speckles(rng, shape, 0.02, 1))
        if kind == "fruit_leaves":
            img = _blend(img, (0.85, 0.25, 0.08), _speckles(rng, shape, 0.0015, 3))
            img = _blend(img, (0.95, 0.60, 0.10), _speckles(rng, shape, 0.0008, 3))
    elif kind == "fir":
        img = _mix(
            (0.06, 0.20, 0.12), (0.14, 0.30, 0.18), fractal_noise(rng, shape, cells=16, octaves=3)
        )
        img *= (0.7 + 0.6 * streak_noise(rng, shape, length=4))[..., None]
    elif kind == "bush":
        img = _mix(
            (0.14, 0.30, 0.18), (0.26, 0.45, 0.25), fractal_noise(rng, shape, cells=12, octaves=2)
        )
        img = _blend(img, (0.40, 0.58, 0.30), 0.9 * _speckles(rng, shape, 0.01, 2))
        img = _blend(img, (0.25, 0.18, 0.12), 0.8 * _speckles(rng, shape, 0.004, 1))
    elif kind == "rock":
        img = _mix(
            (0.47, 0.46, 0.44), (0.62, 0.61, 0.58), fractal_noise(rng, shape, cells=6, octaves=4)
        )
        img *= (0.85 + 0.3 * rng.random(shape, dtype=np.float32))[..., None]
        img = _blend(
            img,
            (0.62, 0.63, 0.38),
            0.8 * (fractal_noise(rng, shape, cells=10, octaves=2) > 0.8).astype(np.float32),
        )
    elif kind == "water":
        ripple = 0.5 + 0.5 * np.sin(np.linspace(0, 24 * np.pi, size, dtype=np.float32))[:, None]
        img = _mix(
            (0.16, 0.28, 0.38),
            (0.42, 0.55, 0.62),
            (0.35 * ripple * fractal_noise(rng, shape, cells=4)).astype(np.float32),
        )
    else:
        raise InputError(f"unknown object texture {kind!r}; choose one of {list(OBJECT_TEXTURES)}")
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def encode_png(image: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an RGB image ``(H, W, 3)`` uint8 (lossless, so textures round-trip exactly)."""
    ok, buf = cv2.imencode(
        ".png", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 1]
    )
    if not ok:
        raise InputError(f"could not encode an image of shape {image.shape} as PNG")
    return buf.tobytes()
