"""A small reader for RUGD frames (Wigness et al., IROS 2019) and a binary traversability map.

RUGD labels every pixel of off-road robot images with one of 25 classes, stored as a colour
image; ``RUGD_annotation-colormap.txt`` lists ``id name R G B`` per class. The layout read here
is ``ROOT/images/NAME.png`` with ``ROOT/annotations/NAME.png`` beside it.

Traversability for a legged or small wheeled robot (:data:`TRAVERSABLE_CLASSES`): the ground
surfaces dirt, sand, grass, asphalt, gravel, mulch, concrete and rock-bed are traversable. All
other classes are not: vegetation that blocks (tree, bush), water, sky, structures (pole,
building, fence, sign, bridge, picnic-table), objects (vehicle, container/generic-object, bicycle,
log, rock) and people. ``rock-bed`` (a bed of small stones, e.g. a dry creek) counts as
traversable ground while a single ``rock`` is an obstacle; ``bridge`` is a structure the robot
may or may not be able to cross, so it is conservatively untraversable. ``void`` (id 0) is
unlabelled and excluded by :func:`valid_mask`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError
from wvn.io.labels import colors_to_ids, read_rgb

__all__ = [
    "RUGD_CLASSES",
    "TRAVERSABLE_CLASSES",
    "TRAVERSABLE_IDS",
    "VOID_ID",
    "RugdColormap",
    "RugdDataset",
    "RugdFrame",
    "RugdSample",
    "annotation_to_ids",
    "list_frames",
    "load_annotation",
    "load_colormap",
    "load_image",
    "traversable_mask",
    "valid_mask",
]

RUGD_CLASSES: tuple[str, ...] = (
    "void", "dirt", "sand", "grass", "tree", "pole", "water", "sky", "vehicle",
    "container/generic-object", "asphalt", "gravel", "building", "mulch", "rock-bed", "log",
    "bicycle", "person", "fence", "bush", "sign", "rock", "bridge", "concrete", "picnic-table",
)  # fmt: skip
"""RUGD class names by id (0-24), as in ``RUGD_annotation-colormap.txt``."""

VOID_ID = 0
"""Class id of unlabelled pixels."""

TRAVERSABLE_CLASSES: frozenset[str] = frozenset(
    {"dirt", "sand", "grass", "asphalt", "gravel", "mulch", "concrete", "rock-bed"}
)
"""Classes a legged or small wheeled robot can walk or drive on (see the module docstring)."""

TRAVERSABLE_IDS: tuple[int, ...] = tuple(
    i for i, n in enumerate(RUGD_CLASSES) if n in TRAVERSABLE_CLASSES
)
"""Class ids of :data:`TRAVERSABLE_CLASSES`."""

_TRAVERSABLE_LUT = np.isin(np.arange(len(RUGD_CLASSES)), TRAVERSABLE_IDS)


@dataclass(frozen=True)
class RugdColormap:
    """Class names and ``(n, 3)`` uint8 RGB colours, indexed by class id."""

    names: tuple[str, ...]
    colors: NDArray[np.uint8]


@dataclass(frozen=True)
class RugdFrame:
    """One frame on disk: its name (file stem) and the paths of its image and annotation."""

    name: str
    image_path: Path
    annotation_path: Path


@dataclass(frozen=True)
class RugdSample:
    """A loaded frame: ``image`` ``(H, W, 3)`` uint8 RGB, ``class_ids`` ``(H, W)`` int64."""

    name: str
    image: NDArray[np.uint8]
    class_ids: NDArray[np.int64]


def load_colormap(path: str | Path) -> RugdColormap:
    """Parse ``id name R G B`` lines; the names must be RUGD's 25 classes in order.

    Raises:
        InputError: the file is absent, a line is malformed, or the classes differ from RUGD's.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"RUGD colour map not found: {p}")
    names: list[str] = []
    colors: list[tuple[int, int, int]] = []
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 5 or not all(v.isdigit() for v in (parts[0], *parts[2:])):
            raise InputError(f"{p}:{n}: expected 'id name R G B', got {line!r}")
        if int(parts[0]) != len(names):
            raise InputError(f"{p}:{n}: expected class id {len(names)}, got {parts[0]}")
        names.append(parts[1])
        colors.append((int(parts[2]), int(parts[3]), int(parts[4])))
    if tuple(names) != RUGD_CLASSES:
        raise InputError(f"{p} must list the 25 RUGD classes {list(RUGD_CLASSES)}, got {names}")
    return RugdColormap(tuple(names), np.asarray(colors, dtype=np.uint8))


def load_image(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file as ``(H, W, 3)`` uint8 RGB.

    Raises:
        InputError: the file is absent or not a decodable image.
    """
    return read_rgb(path)


def annotation_to_ids(annotation: NDArray[np.uint8], colormap: RugdColormap) -> NDArray[np.int64]:
    """Colour-coded labels ``(H, W, 3)`` uint8 RGB -> class ids ``(H, W)`` int64.

    Raises:
        InputError: wrong shape, or a colour that is not in the colour map (the message lists
            up to five such colours).
    """
    return colors_to_ids(annotation, colormap.colors, "RUGD")


def load_annotation(path: str | Path, colormap: RugdColormap) -> NDArray[np.int64]:
    """Read a colour-coded annotation file as class ids ``(H, W)`` int64.

    Raises:
        InputError: the file is absent, undecodable, or holds a colour not in ``colormap``.
    """
    try:
        return annotation_to_ids(read_rgb(path), colormap)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc


def traversable_mask(class_ids: NDArray[np.integer]) -> NDArray[np.bool_]:
    """``(H, W)`` class ids -> ``(H, W)`` bool, true on :data:`TRAVERSABLE_CLASSES`; void is false.

    Raises:
        InputError: an id outside 0-24.
    """
    ids = np.asarray(class_ids)
    if ids.size and (ids.min() < 0 or ids.max() >= len(RUGD_CLASSES)):
        raise InputError(
            f"RUGD class ids must lie in [0, {len(RUGD_CLASSES) - 1}], "
            f"got [{ids.min()}, {ids.max()}]"
        )
    return _TRAVERSABLE_LUT[ids]


def valid_mask(class_ids: NDArray[np.integer]) -> NDArray[np.bool_]:
    """``(H, W)`` bool, true where the pixel is labelled (not void)."""
    return np.asarray(class_ids) != VOID_ID


def list_frames(root: str | Path) -> list[RugdFrame]:
    """Frames under ``root`` (``images/*.png`` with an ``annotations/`` twin), sorted by name.

    Raises:
        InputError: ``root/images`` is absent, empty, or an image has no annotation.
    """
    r = Path(root)
    images = sorted((r / "images").glob("*.png"))
    if not images:
        raise InputError(f"no RUGD images found in {r / 'images'} (expected NAME.png files)")
    frames = []
    for img in images:
        ann = r / "annotations" / img.name
        if not ann.is_file():
            raise InputError(f"RUGD image {img} has no annotation {ann}")
        frames.append(RugdFrame(img.stem, img, ann))
    return frames


class RugdDataset:
    """The frames under ``root`` with its colour map, indexable by position or name.

    Example:
        >>> ds = RugdDataset("/path/to/rugd")  # doctest: +SKIP
        >>> sample = ds["trail-3_00001"]  # doctest: +SKIP
        >>> traversable_mask(sample.class_ids).mean()  # doctest: +SKIP
    """

    def __init__(self, root: str | Path, colormap: str | Path | None = None) -> None:
        self.root = Path(root)
        self.colormap = load_colormap(colormap or self.root / "RUGD_annotation-colormap.txt")
        self.frames = list_frames(self.root)
        self._by_name = {f.name: f for f in self.frames}

    @property
    def names(self) -> list[str]:
        """Frame names in order."""
        return [f.name for f in self.frames]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, key: int | str) -> RugdSample:
        if isinstance(key, str):
            if key not in self._by_name:
                raise KeyError(f"no RUGD frame {key!r} in {self.root}; have {self.names}")
            frame = self._by_name[key]
        else:
            frame = self.frames[key]
        return RugdSample(
            frame.name,
            load_image(frame.image_path),
            load_annotation(frame.annotation_path, self.colormap),
        )
