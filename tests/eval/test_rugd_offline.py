"""The offline path on real RUGD frames (issue: >= 0.80 pixel accuracy with the default backbone).

Reads ../shared/data/rugd in place; skipped where it is absent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wvn.config import load_config_dict
from wvn.eval.rugd_offline import best_horizon_row, run_rugd_offline


@pytest.mark.slow
def test_default_backbone_learns_traversability_on_rugd(shared_data: Path, tmp_path: Path) -> None:
    r = run_rugd_offline(shared_data / "rugd", load_config_dict({}), steps=200, out_dir=tmp_path)
    assert r["steps"] == 200
    # learning.max_epochs 150 bounds the steps taken on the 8 training frames
    assert 0 < r["learning_steps"] <= 200
    assert r["pixel_accuracy"] >= 0.80
    assert r["auroc_lower_half"] >= 0.80
    assert 0.0 < r["threshold"] < 1.0
    assert (tmp_path / "rugd_offline.json").is_file()
    assert len(list(tmp_path.glob("rugd_*.png"))) == 4


@pytest.mark.slow
def test_classical_baseline_on_rugd(shared_data: Path) -> None:
    r = run_rugd_offline(
        shared_data / "rugd",
        # the paper's learning settings, which the classical features were measured with
        load_config_dict(
            {
                "backbone": {"name": "classical"},
                "learning": {"dropout": 0.0, "threshold": "adaptive", "threshold_momentum": 0.0},
            }
        ),
    )
    # colour + texture carries signal but less than the pretrained features
    assert r["auroc_lower_half"] >= 0.75
    assert r["pixel_accuracy"] >= 0.70


def test_best_horizon_row_finds_the_boundary() -> None:
    gt = np.zeros((100, 10), dtype=bool)
    gt[63:] = True
    valid = np.ones_like(gt)
    assert best_horizon_row([gt, gt], [valid, valid]) == pytest.approx(0.63, abs=0.011)
