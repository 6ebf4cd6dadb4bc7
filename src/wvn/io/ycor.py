"""A small reader for YCOR frames (Yamaha-CMU Off-Road, Maturana et al., FSR 2017).

The layout read here is ``ROOT/images/NAME.jpg`` (RGB) with ``ROOT/labels/NAME.png`` beside it,
a palette or RGB image whose colours are listed in ``ROOT/colormap.csv`` (``r,g,b,class_name``
per line after a header). Traversability for an all-terrain vehicle
(:data:`TRAVERSABLE_CLASSES`): the rough and smooth trail and the grass it drives through;
high vegetation, low vegetation it cannot drive through, puddles, obstacles and the sky are not.
``unlabelled_void`` (which covers the vehicle's hood) is excluded by :func:`YcorSample.valid`.

Example:
    >>> ds = YcorDataset("/path/to/ycor")  # doctest: +SKIP
    >>> sample = ds[0]  # doctest: +SKIP
    >>> sample.traversable.mean()  # doctest: +SKIP
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.io.labels import colors_to_ids, read_rgb

__all__ = [
    "TRAVERSABLE_CLASSES",
    "VOID_CLASS",
    "YcorColormap",
    "YcorDataset",
    "YcorSample",
    "labels_to_ids",
    "load_colormap",
]

TRAVERSABLE_CLASSES: frozenset[str] = frozenset(
    {"rough_trail", "smooth_trail", "traversable_grass"}
)
"""Classes a vehicle drives on or through (the dataset's own naming)."""

VOID_CLASS = "unlabelled_void"
"""Unlabelled pixels, including the vehicle's hood: excluded from every metric."""


@dataclass(frozen=True)
class YcorColormap:
    """Class names and ``(n, 3)`` uint8 RGB colours, indexed by class id (file order)."""

    names: tuple[str, ...]
    colors: NDArray[np.uint8]

    def id_of(self, name: str) -> int:
        """Class id of ``name``; raises :class:`InputError` when the map has no such class."""
        if name not in self.names:
            raise InputError(f"YCOR colour map has no class {name!r}; has {list(self.names)}")
        return self.names.index(name)


@dataclass(frozen=True)
class YcorSample:
    """One frame: ``image (H, W, 3)`` uint8 RGB and ``class_ids (H, W)`` int64."""

    name: str
    image: NDArray[np.uint8]
    class_ids: NDArray[np.int64]
    colormap: YcorColormap

    @property
    def traversable(self) -> NDArray[np.bool_]:
        """``(H, W)`` bool, true on :data:`TRAVERSABLE_CLASSES`."""
        ids = [i for i, n in enumerate(self.colormap.names) if n in TRAVERSABLE_CLASSES]
        return np.isin(self.class_ids, ids)

    @property
    def valid(self) -> NDArray[np.bool_]:
        """``(H, W)`` bool, true where the pixel is labelled (not :data:`VOID_CLASS`)."""
        return self.class_ids != self.colormap.id_of(VOID_CLASS)


def load_colormap(path: str | Path) -> YcorColormap:
    """Read ``colormap.csv`` (header ``r,g,b,class_name``).

    Raises:
        InputError: the file is absent, malformed, or lacks :data:`VOID_CLASS`.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"YCOR colour map not found: {p}")
    names, colors = [], []
    with p.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or [c.strip() for c in rows[0]] != ["r", "g", "b", "class_name"]:
        raise InputError(f"{p}: expected the header 'r,g,b,class_name'")
    for n, row in enumerate(rows[1:], start=2):
        if len(row) != 4:
            raise InputError(f"{p}:{n}: expected 'r,g,b,class_name', got {row}")
        try:
            rgb = [int(v) for v in row[:3]]
        except ValueError as exc:
            raise InputError(f"{p}:{n}: colour values must be integers, got {row[:3]}") from exc
        if any(not 0 <= v <= 255 for v in rgb):
            raise InputError(f"{p}:{n}: colour values must lie in [0, 255], got {rgb}")
        colors.append(rgb)
        names.append(row[3].strip())
    cmap = YcorColormap(tuple(names), np.asarray(colors, dtype=np.uint8).reshape(-1, 3))
    cmap.id_of(VOID_CLASS)
    return cmap


def labels_to_ids(labels: NDArray[np.uint8], colormap: YcorColormap) -> NDArray[np.int64]:
    """``(H, W, 3)`` uint8 RGB label colours -> ``(H, W)`` int64 class ids.

    Raises:
        InputError: wrong shape, or colours that are not in the map (up to five are named).
    """
    return colors_to_ids(labels, colormap.colors, "YCOR")


class YcorDataset:
    """The frames under ``root`` (sorted by name), indexable by position or name.

    Raises:
        InputError: ``root/images`` holds no ``.jpg``, or an image has no label file.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.colormap = load_colormap(self.root / "colormap.csv")
        images = sorted((self.root / "images").glob("*.jpg"))
        if not images:
            raise InputError(f"no YCOR images found in {self.root / 'images'} (NAME.jpg)")
        for img in images:
            if not (self.root / "labels" / f"{img.stem}.png").is_file():
                raise InputError(f"YCOR image {img} has no label file labels/{img.stem}.png")
        self.names = [p.stem for p in images]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, key: int | str) -> YcorSample:
        name = self.names[key] if isinstance(key, int) else key
        if name not in self.names:
            raise KeyError(f"no YCOR frame {name!r} in {self.root}")
        image = read_rgb(self.root / "images" / f"{name}.jpg")
        labels = read_rgb(self.root / "labels" / f"{name}.png")
        if labels.shape[:2] != image.shape[:2]:
            raise InputError(
                f"YCOR frame {name}: label is {labels.shape[1]}x{labels.shape[0]}, "
                f"image is {image.shape[1]}x{image.shape[0]}"
            )
        try:
            ids = labels_to_ids(labels, self.colormap)
        except InputError as exc:
            raise InputError(f"YCOR frame {name}: {exc}") from exc
        return YcorSample(name, image, ids, self.colormap)
