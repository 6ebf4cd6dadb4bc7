"""RUGD reader: colour map, annotation decoding, traversability mapping, frame listing."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from wvn.errors import InputError
from wvn.io.rugd import (
    RUGD_CLASSES,
    TRAVERSABLE_CLASSES,
    RugdColormap,
    RugdDataset,
    annotation_to_ids,
    list_frames,
    load_annotation,
    load_colormap,
    load_image,
    traversable_mask,
    valid_mask,
)


def _colormap() -> RugdColormap:
    rng = np.random.default_rng(0)
    colors = rng.choice(256**3, size=len(RUGD_CLASSES), replace=False)
    rgb = np.stack([(colors >> 16) & 255, (colors >> 8) & 255, colors & 255], axis=1).astype(
        np.uint8
    )
    return RugdColormap(RUGD_CLASSES, rgb)


def _write_colormap(path: Path, cmap: RugdColormap) -> None:
    lines = [
        f"{i} {n} {r} {g} {b}"
        for i, (n, (r, g, b)) in enumerate(zip(cmap.names, cmap.colors, strict=True))
    ]
    path.write_text("\n".join(lines) + "\n")


def test_annotation_round_trip_and_unknown_colour() -> None:
    cmap = _colormap()
    ids = np.random.default_rng(1).integers(0, len(RUGD_CLASSES), size=(6, 9))
    assert np.array_equal(annotation_to_ids(cmap.colors[ids], cmap), ids)
    bad = cmap.colors[ids].copy()
    bad[0, 0] = (1, 2, 3) if not (cmap.colors == (1, 2, 3)).all(axis=1).any() else (3, 2, 1)
    with pytest.raises(InputError, match=r"1 pixels with colours not in the RUGD map"):
        annotation_to_ids(bad, cmap)
    with pytest.raises(InputError, match=r"\(H, W, 3\) RGB, got shape \(6, 9\)"):
        annotation_to_ids(ids.astype(np.uint8), cmap)


def test_traversable_mapping() -> None:
    ids = np.arange(len(RUGD_CLASSES))
    mask = traversable_mask(ids)
    assert {RUGD_CLASSES[i] for i in ids[mask]} == TRAVERSABLE_CLASSES
    assert {
        "dirt",
        "sand",
        "grass",
        "asphalt",
        "gravel",
        "mulch",
        "concrete",
        "rock-bed",
    } == TRAVERSABLE_CLASSES
    for name in (
        "void",
        "tree",
        "bush",
        "sky",
        "water",
        "rock",
        "log",
        "bridge",
        "person",
        "building",
    ):
        assert not mask[RUGD_CLASSES.index(name)], name
    assert valid_mask(ids).tolist() == [False] + [True] * 24
    with pytest.raises(InputError, match=r"\[0, 24\], got \[0, 25\]"):
        traversable_mask(np.array([0, 25]))


def test_colormap_parsing_errors(tmp_path: Path) -> None:
    cmap = _colormap()
    good = tmp_path / "map.txt"
    _write_colormap(good, cmap)
    parsed = load_colormap(good)
    assert parsed.names == RUGD_CLASSES and np.array_equal(parsed.colors, cmap.colors)
    (tmp_path / "bad.txt").write_text("0 void 0 0\n")
    with pytest.raises(InputError, match=r"bad\.txt:1: expected 'id name R G B'"):
        load_colormap(tmp_path / "bad.txt")
    (tmp_path / "few.txt").write_text("0 void 0 0 0\n1 dirt 1 1 1\n")
    with pytest.raises(InputError, match="must list the 25 RUGD classes"):
        load_colormap(tmp_path / "few.txt")
    with pytest.raises(InputError, match="colour map not found"):
        load_colormap(tmp_path / "absent.txt")


def test_frames_on_disk(tmp_path: Path) -> None:
    cmap = _colormap()
    _write_colormap(tmp_path / "RUGD_annotation-colormap.txt", cmap)
    (tmp_path / "images").mkdir()
    (tmp_path / "annotations").mkdir()
    with pytest.raises(InputError, match="no RUGD images found"):
        list_frames(tmp_path)
    rng = np.random.default_rng(2)
    image = rng.integers(0, 256, size=(5, 8, 3), dtype=np.uint8)
    ids = rng.integers(0, len(RUGD_CLASSES), size=(5, 8))
    for name in ("b_00002", "a_00001"):
        cv2.imwrite(str(tmp_path / "images" / f"{name}.png"), image[..., ::-1])
        cv2.imwrite(str(tmp_path / "annotations" / f"{name}.png"), cmap.colors[ids][..., ::-1])
    ds = RugdDataset(tmp_path)
    assert ds.names == ["a_00001", "b_00002"] and len(ds) == 2
    sample = ds["b_00002"]
    assert np.array_equal(sample.image, image) and np.array_equal(sample.class_ids, ids)
    with pytest.raises(KeyError, match="no RUGD frame 'c'"):
        ds["c"]
    cv2.imwrite(str(tmp_path / "images" / "c_00003.png"), image)
    with pytest.raises(InputError, match=r"c_00003\.png has no annotation"):
        list_frames(tmp_path)
    with pytest.raises(InputError, match="image file not found"):
        load_image(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"junk\.png: cannot decode"):
        load_annotation(tmp_path / "junk.png", cmap)


def test_shared_rugd_frames(shared_data: Path) -> None:
    ds = RugdDataset(shared_data / "rugd")
    assert len(ds) == 12
    s = ds["trail-3_00001"]
    assert s.image.shape == (550, 688, 3) and s.image.dtype == np.uint8
    assert s.class_ids.shape == (550, 688) and s.class_ids.min() >= 0 and s.class_ids.max() < 25
    bottom = s.class_ids[-100:]
    assert np.bincount(bottom.ravel()).argmax() == RUGD_CLASSES.index("asphalt")  # the road ahead
    assert traversable_mask(bottom).mean() > 0.95
    assert not traversable_mask(s.class_ids[:50]).any()  # canopy and sky at the top
