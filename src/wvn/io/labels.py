"""Colour-coded label images, shared by the dataset readers (:mod:`wvn.io.rugd`,
:mod:`wvn.io.ycor`): reading an RGB file and mapping each pixel's colour to a class id.

Example:
    >>> colors = np.array([[0, 0, 0], [255, 0, 0]], np.uint8)
    >>> colors_to_ids(np.array([[[255, 0, 0], [0, 0, 0]]], np.uint8), colors, "RUGD").tolist()
    [[1, 0]]
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from wvn.errors import InputError

__all__ = ["colors_to_ids", "read_rgb"]


def read_rgb(path: str | Path) -> NDArray[np.uint8]:
    """Read an image file as ``(H, W, 3)`` uint8 RGB (a palette PNG comes out as its colours).

    Raises:
        InputError: the file is absent or not a decodable image.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"image file not found: {p}")
    bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"cannot decode image file {p}")
    return np.ascontiguousarray(bgr[..., ::-1])


def colors_to_ids(
    labels: NDArray[np.uint8], colors: NDArray[np.uint8], map_name: str
) -> NDArray[np.int64]:
    """``(H, W, 3)`` uint8 RGB label colours -> ``(H, W)`` int64 indices into ``colors (n, 3)``.

    Raises:
        InputError: wrong shape, or colours that are not in ``colors`` (the message names the
            ``map_name`` map and up to five such colours).
    """
    if labels.ndim != 3 or labels.shape[2] != 3:
        raise InputError(f"annotation must be (H, W, 3) RGB, got shape {labels.shape}")
    a = labels.astype(np.int64)
    code = (a[..., 0] << 16) | (a[..., 1] << 8) | a[..., 2]
    c = np.asarray(colors).astype(np.int64)
    keys = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    order = np.argsort(keys)
    sorted_keys = keys[order]
    pos = np.clip(np.searchsorted(sorted_keys, code), 0, len(keys) - 1)
    found = sorted_keys[pos] == code
    if not found.all():
        bad = np.unique(code[~found])[:5]
        rgb = [((int(k) >> 16) & 255, (int(k) >> 8) & 255, int(k) & 255) for k in bad]
        raise InputError(
            f"annotation has {int((~found).sum())} pixels with colours not in the {map_name} "
            f"map, e.g. {rgb}"
        )
    return order[pos].astype(np.int64)
