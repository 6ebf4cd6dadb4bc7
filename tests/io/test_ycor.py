"""YCOR reader: colour map, palette labels, traversability mapping, errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from wvn.errors import InputError
from wvn.io.ycor import TRAVERSABLE_CLASSES, YcorDataset, labels_to_ids, load_colormap

COLORMAP = """r,g,b,class_name
40,80,0,high_vegetation
156,76,30,rough_trail
128,255,0,traversable_grass
0,160,0,non_traversable_low_vegetation
255,255,255,unlabelled_void
"""


def _write_dataset(root: Path, n: int = 2) -> None:
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    (root / "colormap.csv").write_text(COLORMAP)
    palette = [40, 80, 0, 156, 76, 30, 128, 255, 0, 0, 160, 0, 255, 255, 255]
    for k in range(n):
        idx = np.zeros((12, 16), np.uint8)  # high vegetation on top
        idx[6:, :8] = 1  # trail
        idx[6:, 8:] = 2  # grass
        idx[10:, 4:12] = 3  # low vegetation
        idx[11:] = 4  # the hood: void
        label = Image.fromarray(idx, mode="P")
        label.putpalette(palette)
        label.save(root / "labels" / f"train_{k:04d}.png")
        rgb = np.full((12, 16, 3), 40 * k, np.uint8)
        cv2.imwrite(str(root / "images" / f"train_{k:04d}.jpg"), rgb)


def test_palette_labels_decode_to_classes_and_traversability(tmp_path: Path) -> None:
    _write_dataset(tmp_path)
    ds = YcorDataset(tmp_path)
    assert ds.names == ["train_0000", "train_0001"] and len(ds) == 2
    s = ds[1]
    names = s.colormap.names
    assert s.image.shape == (12, 16, 3) and s.class_ids.shape == (12, 16)
    assert names[s.class_ids[0, 0]] == "high_vegetation"
    assert names[s.class_ids[7, 2]] == "rough_trail"
    assert names[s.class_ids[7, 12]] == "traversable_grass"
    assert names[s.class_ids[10, 6]] == "non_traversable_low_vegetation"
    assert s.traversable[7, 2] and s.traversable[7, 12]
    assert not s.traversable[0, 0] and not s.traversable[10, 6]
    assert not s.valid[11].any() and s.valid[:11].all()
    assert ds["train_0000"].name == "train_0000"


def test_traversable_classes_are_the_drivable_ones() -> None:
    assert {"rough_trail", "smooth_trail", "traversable_grass"} == TRAVERSABLE_CLASSES


def test_unknown_colour_is_named(tmp_path: Path) -> None:
    tmp_path.joinpath("c.csv").write_text(COLORMAP)
    cmap = load_colormap(tmp_path / "c.csv")
    labels = np.zeros((2, 2, 3), np.uint8)
    labels[:] = (40, 80, 0)
    labels[0, 0] = (1, 2, 3)
    with pytest.raises(InputError, match=r"\(1, 2, 3\)"):
        labels_to_ids(labels, cmap)


def test_missing_label_and_bad_colormap_are_reported(tmp_path: Path) -> None:
    _write_dataset(tmp_path)
    (tmp_path / "labels" / "train_0001.png").unlink()
    with pytest.raises(InputError, match="train_0001"):
        YcorDataset(tmp_path)
    (tmp_path / "colormap.csv").write_text("r,g,b,class_name\n1,2,3,grass\n")
    with pytest.raises(InputError, match="unlabelled_void"):
        load_colormap(tmp_path / "colormap.csv")
    (tmp_path / "colormap.csv").write_text("red,green\n")
    with pytest.raises(InputError, match="header"):
        load_colormap(tmp_path / "colormap.csv")


@pytest.mark.shared_data
def test_shared_ycor_frames_decode(shared_data: Path) -> None:
    ds = YcorDataset(shared_data / "ycor")
    assert len(ds) == 117
    s = ds[0]
    assert s.image.shape == (544, 1024, 3)
    assert 0.05 < s.traversable.mean() < 0.95
