"""Offline leave-one-group-out protocol: folds, metrics, a run on synthetic frames, real RUGD."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wvn.config import load_config_dict
from wvn.errors import InputError
from wvn.eval.metrics import best_threshold_accuracy
from wvn.eval.offline import (
    LabelledFrame,
    contiguous_blocks,
    format_summary,
    horizon_row,
    leave_one_group_out,
    load_frames,
    run_protocol,
)


def _frame(name: str, group: str, rng: np.random.Generator, boundary: int = 40) -> LabelledFrame:
    """64x64: a grey sky band, green bushes, a brown path below ``boundary`` with a bush in it."""
    h = w = 64
    cls = np.zeros((h, w), np.uint8)  # 0 sky
    cls[20:boundary] = 1  # bush
    cls[boundary:] = 2  # path
    cls[boundary + 5 : boundary + 15, 5:15] = 1
    colours = np.array([[200, 200, 210], [30, 120, 30], [140, 90, 50]], np.uint8)
    img = colours[cls] + rng.integers(0, 20, (h, w, 3)).astype(np.uint8)
    return LabelledFrame(
        name=name,
        group=group,
        image=img,
        class_ids=cls,
        traversable=cls == 2,
        valid=np.ones((h, w), bool),
        class_names=("sky", "bush", "path"),
    )


def test_contiguous_blocks_split_in_order() -> None:
    assert contiguous_blocks(list("abcdefg"), 3) == [
        "block0", "block0", "block1", "block1", "block1", "block2", "block2",
    ]  # fmt: skip
    with pytest.raises(InputError, match="n_blocks"):
        contiguous_blocks(["a"], 2)


def test_leave_one_group_out_holds_out_each_group_once() -> None:
    rng = np.random.default_rng(0)
    frames = [_frame(f"f{i}", g, rng) for i, g in enumerate("aabbc")]
    folds = leave_one_group_out(frames)
    assert [g for g, _, _ in folds] == ["a", "b", "c"]
    for g, train, test in folds:
        assert all(frames[i].group == g for i in test)
        assert all(frames[i].group != g for i in train)
        assert sorted(train + test) == list(range(5))
    with pytest.raises(InputError, match="2 groups"):
        leave_one_group_out(frames[:2])


def test_best_threshold_accuracy_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    s = rng.integers(0, 10, 300) / 10.0  # ties on purpose
    y = rng.random(300) < 0.3 + 0.5 * s
    brute = max(((s >= t) == y).mean() for t in np.concatenate([np.unique(s), [2.0]]))
    assert best_threshold_accuracy(s, y)[0] == pytest.approx(brute)


def test_horizon_row_finds_the_boundary() -> None:
    rng = np.random.default_rng(0)
    frames = [_frame("a", "a", rng, boundary=40), _frame("b", "b", rng, boundary=42)]
    assert 39.5 / 64 <= horizon_row(frames) <= 42.5 / 64  # any row between the two is best


@pytest.mark.slow
def test_protocol_learns_the_synthetic_path_on_held_out_groups(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [_frame(f"f{i}", g, rng, boundary=38 + i) for i, g in enumerate("aabbcc")]
    cfg = load_config_dict(
        {
            "backbone": {"name": "classical", "input_size": [64, 64]},
            "segmentation": {"n_segments": 30},
        }
    )
    r = run_protocol("synthetic", cfg, seeds=(0,), steps=(20, 60), frames=frames, out_dir=tmp_path)
    # an overlay of every held-out frame at every step count
    assert len(list(tmp_path.glob("step000[26]0_f*.png"))) == 12
    assert [x["fold"] for x in r["runs"]] == ["a", "a", "b", "b", "c", "c"]
    last = r["summary"]["60"]
    assert last["auroc"] > 0.9
    assert last["pixel_accuracy"] <= last["pixel_accuracy_best_threshold"] + 1e-9
    rates = r["runs"][-1]["class_traversable_rate"]
    assert set(rates) == {"sky", "bush", "path"} and rates["path"] > rates["sky"]
    table = format_summary(r)
    assert table.count("\n") == 3 and "| 60 |" in table


def test_unknown_dataset_is_rejected() -> None:
    with pytest.raises(InputError, match="dataset must be one of"):
        load_frames("kitti")


@pytest.mark.slow
@pytest.mark.shared_data
def test_rugd_leave_one_sequence_out_folds(shared_data: Path) -> None:
    frames = load_frames("rugd", shared_data / "rugd")
    folds = leave_one_group_out(frames)
    assert [g for g, _, _ in folds] == [
        "creek", "park-2", "trail-11", "trail-3", "trail-4", "trail-6", "village",
    ]  # fmt: skip
    # one fold of the real protocol: the held-out sequence is never trained on
    r = run_protocol("rugd", load_config_dict({}), seeds=(0,), steps=(100,), frames=frames[:5])
    assert {x["fold"] for x in r["runs"]} == {"creek", "park-2", "trail-11"}
    assert all(0.5 < x["auroc"] <= 1.0 for x in r["runs"])
