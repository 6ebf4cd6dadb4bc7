"""``wvn eval``: scoring, the npz cache, and one ``--quick`` run of every study (tables, JSON,
figures; serial equals parallel; the cache is reused and a corrupt file rebuilt)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from wvn.cli import main
from wvn.config import load_config_dict
from wvn.eval.studies.data import (
    CacheError,
    SegmentData,
    _cached,
    backbone_settings,
    load_npz,
    save_npz,
    settings_key,
)
from wvn.eval.studies.models import Fitted, WvnModel
from wvn.eval.studies.scoring import (
    best_row,
    gt_scores,
    horizon_accuracy,
    self_accuracy,
    weighted_auroc,
)
from wvn.eval.worlds import REPORT_SEEDS

TIMING = ("update_s", "train_s")


def _data(rng: np.random.Generator, n: int = 40) -> SegmentData:
    counts = rng.integers(0, 20, size=(n, 4)).astype(np.float32)
    counts[:, 2:] = np.minimum(counts[:, 2:], counts[:, :2])
    return SegmentData(
        features=rng.normal(size=(n, 3)).astype(np.float16),
        labels=rng.random(n).astype(np.float32),
        area=(counts[:, 0] + counts[:, 1] + 1).astype(np.float32),
        counts=counts,
        frame=(np.arange(n) // 10).astype(np.int32),
        kind=np.array([0, 0, 1, 1], np.int8),
        group=np.zeros(4, np.int16),
        row_pos=rng.integers(0, 5, size=(4, 6)).astype(np.float32),
        row_neg=rng.integers(0, 5, size=(4, 6)).astype(np.float32),
        group_names=("all",),
        horizon_row=3,
    )


def test_the_wvn_model_waits_after_its_epoch_budget_as_the_pipeline_does() -> None:
    data = _data(np.random.default_rng(3), n=60)  # 6 frames of 10 segments
    frames = np.arange(4)
    cfg = load_config_dict({"learning": {"max_epochs": 4.0, "batch_size": 2, "dropout": 0.0}})
    model = WvnModel(cfg, data, frames)
    asked: list[int] = []
    model.train(20, every=5, callback=asked.append)
    assert asked == [5, 10, 15, 20]  # the steps asked for, also while waiting
    assert model.waiting and model.learner.steps == 8  # 4 epochs x 4 frames / 2 per batch
    rows = data.segments_of(frames)
    frozen = model.predict(rows).score
    model.train(10)
    assert np.array_equal(model.predict(rows).score, frozen)  # waiting changes nothing
    model.set_frames(np.arange(6))  # two new supervised frames: 8 more samples allowed
    model.train(10)
    assert model.learner.steps == 12 and model.waiting
    free = WvnModel(load_config_dict({"learning": {"max_epochs": None}}), data, frames)
    free.train(20)
    assert free.learner.steps == 20 and not free.waiting


def test_pixel_scores_equal_the_expanded_pixels() -> None:
    rng = np.random.default_rng(0)
    d = _data(rng)
    rows = np.arange(len(d.labels))
    score = rng.random(len(rows))
    fit = Fitted(score=score, traversable=score >= 0.5)
    # expand every segment to its pixels
    pix_s = np.repeat(
        np.concatenate([score, score]), np.concatenate([d.counts[:, 0], d.counts[:, 1]]).astype(int)
    )
    pix_y = np.repeat(
        np.r_[np.ones(len(rows)), np.zeros(len(rows))],
        np.concatenate([d.counts[:, 0], d.counts[:, 1]]).astype(int),
    )
    got = gt_scores(d, rows, fit)
    assert got["auroc"] == pytest.approx(roc_auc_score(pix_y, pix_s))
    assert got["accuracy"] == pytest.approx(((pix_s >= 0.5) == pix_y).mean())
    assert np.isnan(weighted_auroc(score, d.counts[:, 0], np.zeros(len(rows))))
    y = d.labels >= 0.5
    assert self_accuracy(d, rows, fit) == pytest.approx(
        (d.area * (fit.traversable == y)).sum() / d.area.sum()
    )


def test_horizon_row_is_the_best_one() -> None:
    d = _data(np.random.default_rng(1))
    frames = np.array([0, 1])
    best = best_row(d, frames)
    accs = [horizon_accuracy(d, frames, r) for r in range(d.row_pos.shape[1] + 1)]
    assert accs[best] == pytest.approx(max(accs))


def test_cache_is_plain_npz_and_a_corrupt_file_is_rebuilt(tmp_path: Path) -> None:
    path = tmp_path / "c.npz"
    builds: list[int] = []

    def build() -> dict[str, Any]:
        builds.append(1)
        return {"a": np.arange(3), "b": np.asarray(["x", "y"])}

    a = _cached(path, ["a", "b"], build, None)
    assert _cached(path, ["a", "b"], build, None)["a"].tolist() == a["a"].tolist()
    assert len(builds) == 1  # reused
    path.write_bytes(b"not a zip file")
    with pytest.raises(CacheError, match="does not load"):
        load_npz(path, ["a"])
    _cached(path, ["a", "b"], build, None)
    assert len(builds) == 2  # rebuilt
    with pytest.raises(CacheError, match="lacks"):
        load_npz(path, ["a", "missing"])
    np.savez(path, a=np.array([{"code": 1}], dtype=object))  # a pickled object: never loaded
    with pytest.raises(CacheError):
        load_npz(path, ["a"])
    with pytest.raises(Exception, match="object"):
        save_npz(tmp_path / "o.npz", {"a": np.array([{}], dtype=object)})


def test_reserved_report_seeds_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    seed = str(REPORT_SEEDS[2])
    assert main(["eval", "methods", "--world-seed", seed, "--quiet"]) == 2
    assert "reserved report seed" in capsys.readouterr().err


def test_a_rugd_root_given_must_exist(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "methods", "--rugd-root", str(tmp_path / "nope"), "--quiet"]) == 2
    assert f"--rugd-root {tmp_path / 'nope'} is not a folder" in capsys.readouterr().err


@pytest.mark.sim
def test_eval_progress_names_its_phases_and_quiet_hides_it(tmp_path: Path, capsys) -> None:
    pytest.importorskip("wvn.sim")
    args = ["eval", "speed", "--quick", "--worlds", "hilly", "--no-rugd"]
    args += ["--cache-dir", str(tmp_path / "cache")]
    assert main([*args, "--out", str(tmp_path / "loud")]) == 0
    err = capsys.readouterr().err
    for phase in ("recording", "features", "jobs"):  # a bar per phase, counting its jobs
        assert f"speed: {phase}: 100%" in err, phase
    assert "2/2 [" in err and "job" in err and "speed hilly seed 1" in err
    assert main([*args, "--quiet", "--out", str(tmp_path / "quiet")]) == 0
    captured = capsys.readouterr()
    assert "%|" not in captured.err and "speed: jobs" not in captured.err
    assert "| 100 % |" in captured.out  # the table still comes
    # an output path that cannot be written fails before any job
    (tmp_path / "file").write_text("")
    bad = str(tmp_path / "file")
    for extra in (["--out", bad], ["--out", str(tmp_path / "o"), "--cache-dir", bad]):
        assert main([*args, *extra]) == 2  # the last --cache-dir wins
        err = capsys.readouterr().err
        assert f"{extra[-2]} {bad} exists and is not a folder" in err
        assert "speed: recording" not in err


@pytest.mark.sim
def test_worlds_are_tested_on_views_of_seeds_never_driven(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("wvn.sim")
    from wvn.eval.studies.data import (
        FRAME_UNSEEN,
        FRAME_VIEW,
        featurize_world,
        record_world,
        render_views,
    )
    from wvn.eval.studies.jobs import QUICK_CONFIG, split_of

    cfg = load_config_dict(QUICK_CONFIG)
    data = featurize_world(cfg, "hilly", 0, tmp_path, test_seeds=(1,))
    unseen = data.frames_of(FRAME_UNSEEN)
    assert len(unseen) == cfg.sim.n_held_out == len(data.frames_of(FRAME_VIEW))
    assert split_of(data, -1, 0.8).test.tolist() == unseen.tolist()
    rec, _ = record_world(cfg, "hilly", 0, tmp_path)
    views, _ = render_views(cfg, "hilly", 1, tmp_path)
    assert views["view_rgb"].shape == rec.view_rgb.shape
    assert not np.array_equal(views["view_rgb"], rec.view_rgb)  # another world: other scenes
    assert len(list(tmp_path.glob("views_hilly_s1_*.npz"))) == 1  # cached once
    own = featurize_world(cfg, "hilly", 0, tmp_path)  # no test seeds: the seed's own views
    assert split_of(own, -1, 0.8).test.tolist() == own.frames_of(FRAME_VIEW).tolist()
    # the recording's own seed is no unseen test seed, a report seed is reserved
    for bad, msg in (("0", "is the recording's world seed"), (str(REPORT_SEEDS[0]), "reserved")):
        assert main(["eval", "methods", "--test-seeds", bad, "--quiet"]) == 2
        assert msg in capsys.readouterr().err


# --- one quick run of every study (renders two tiny worlds) -------------------------------------

QUICK = ["--quick", "--worlds", "hilly", "forest", "--no-rugd", "--quiet"]


def _rows(path: Path) -> list[dict[str, Any]]:
    rows = json.loads(path.read_text())["rows"]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("wvn.sim")
    root = tmp_path_factory.mktemp("eval")
    args = [
        "eval",
        "all",
        *QUICK,
        "--jobs",
        "2",
        "--out",
        str(root / "par"),
        "--cache-dir",
        str(root / "cache"),
    ]
    assert main(args) == 0
    return root


@pytest.mark.sim
@pytest.mark.slow
def test_quick_run_writes_every_study(quick_run: Path) -> None:
    out = quick_run / "par"
    for study in ("methods", "objective", "features", "adaptation", "speed"):
        for ext in ("md", "json", "png"):
            assert (out / f"{study}.{ext}").stat().st_size > 0, (study, ext)
    res = json.loads((out / "methods.json").read_text())
    cell = res["summary"]["hilly"]["wvn"]["accuracy"]
    seeds = [r["accuracy"] for r in res["rows"] if r["dataset"] == "hilly" and r["column"] == "wvn"]
    assert cell["n"] == len(seeds) == 2
    assert cell["mean"] == pytest.approx(np.mean(seeds))
    assert cell["std"] == pytest.approx(np.std(seeds))
    md = (out / "methods.md").read_text()
    line = next(m for m in md.splitlines() if m.startswith("| **Hilly** | *GT*"))
    wvn = line.strip("| ").split(" | ")[-1]
    assert wvn == f"{100 * cell['mean']:.2f} ± {100 * cell['std']:.2f}"
    assert "81.05" in md  # the paper's number beside ours
    adapt = json.loads((out / "adaptation.json").read_text())["summary"]
    assert set(adapt) == {"hilly", "forest"}
    assert set(adapt["hilly"]) == {
        f"{w}|{m}" for w in ("hilly", "forest") for m in ("none", "adapted")
    }
    features = json.loads((out / "features.json").read_text())
    pixel = [r for r in features["rows"] if r["column"] == "classical@pixel|trav"]
    assert len(pixel) == 2 * 2  # 2 worlds x 2 seeds, per-pixel blocks instead of superpixels
    slic = [r for r in features["rows"] if r["column"] == "classical|trav"]
    assert [r["accuracy"] for r in pixel] != [r["accuracy"] for r in slic]
    assert "| classical@pixel |" in (out / "features.md").read_text()
    speed = json.loads((out / "speed.json").read_text())["summary"]["hilly"]["1"]
    assert speed["steps"] == [2, 4, 6, 8, 10]
    assert re.search(r"\| 100 % \|", (out / "speed.md").read_text())


@pytest.mark.sim
@pytest.mark.slow
def test_serial_equals_parallel_and_the_cache_is_reused(quick_run: Path) -> None:
    cache = quick_run / "cache"
    before = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    for study in ("methods",):
        args = [
            "eval",
            study,
            *QUICK,
            "--jobs",
            "1",
            "--out",
            str(quick_run / "ser"),
            "--cache-dir",
            str(cache),
        ]
        assert main(args) == 0
        assert _rows(quick_run / "ser" / f"{study}.json") == _rows(
            quick_run / "par" / f"{study}.json"
        )
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == before  # all hits


@pytest.mark.sim
@pytest.mark.slow
def test_studies_of_one_run_share_their_common_trainings(quick_run: Path) -> None:
    """In the ``all`` run the objective study's full method is the methods study's WVN
    training, found, not run again (its timings are the very same numbers), its fixed-threshold
    and ROC-rule columns are decided on the same weights, and the feature
    study's default backbone row its traversability-only one; the objective study alone trains
    them itself, to the same scores; the run's shared folder is gone after it."""
    out = quick_run / "par"

    def rows(study: str, column: str, timing: bool = True) -> list[dict[str, Any]]:
        keep = [r for r in json.loads((out / f"{study}.json").read_text())["rows"]]
        return [
            {
                k: v
                for k, v in r.items()
                if k not in ("study", "column") and (timing or k not in TIMING)
            }
            for r in keep
            if r["column"] == column
        ]

    assert rows("objective", "wvn") == rows("methods", "wvn")
    # the fixed threshold and the ROC rule are decided on the full method's weights
    fixed, roc, full = (rows("objective", c) for c in ("fixed", "wvn_roc", "wvn"))
    assert [r["train_s"] for r in fixed] == [r["train_s"] for r in roc]
    assert [r["train_s"] for r in fixed] == [r["train_s"] for r in full]
    assert {r["threshold"] for r in fixed} == {0.5} and fixed != full
    assert [r["threshold"] for r in roc] != [r["threshold"] for r in full]
    assert rows("features", "classical|trav") != []  # the quick run's default backbone is classical
    assert rows("features", "classical|trav") == rows("objective", "trav")
    args = ["eval", "objective", *QUICK, "--out", str(quick_run / "obj"), "--cache-dir",
            str(quick_run / "cache")]  # fmt: skip
    assert main(args) == 0
    alone = _rows(quick_run / "obj" / "objective.json")
    for column in ("wvn", "fixed", "wvn_roc"):
        assert [r for r in alone if r["column"] == column] == [
            r for r in _rows(out / "objective.json") if r["column"] == column
        ]
    assert not list((quick_run / "cache").glob("trainings-*"))


@pytest.mark.sim
@pytest.mark.slow
def test_a_corrupt_cache_file_is_rebuilt(quick_run: Path) -> None:
    cache = quick_run / "cache"
    # every hilly feature file (per segment and per pixel): the speed study reads one of them
    victims = {
        p: p.read_bytes() for p in sorted(cache.iterdir()) if p.name.startswith("features_hilly")
    }
    for p, blob in victims.items():
        p.write_bytes(blob[:100])  # truncated
    args = ["eval", "speed", *QUICK, "--out", str(quick_run / "re"), "--cache-dir", str(cache)]
    assert main(args) == 0
    rebuilt = [p for p in victims if p.stat().st_size > 100]
    assert len(rebuilt) == 1 and load_npz(rebuilt[0], SegmentData.KEYS)["features"].size > 0
    assert _rows(quick_run / "re" / "speed.json") == _rows(quick_run / "par" / "speed.json")
    for p, blob in victims.items():  # the others as they were, for the tests after this one
        if p not in rebuilt:
            p.write_bytes(blob)


@pytest.mark.sim
@pytest.mark.slow
def test_ray_equals_serial(tmp_path: Path) -> None:
    """The quick speed study's jobs as tasks of a local Ray give the serial run's numbers (the
    recording and the features are the serial run's cache hits; the learning jobs run again)."""
    pytest.importorskip("wvn.sim")
    pytest.importorskip("ray")
    args = ["eval", "speed", "--quick", "--worlds", "hilly", "--no-rugd", "--quiet"]
    for name, extra in (("ser", ["--jobs", "1"]), ("ray", ["--ray", "local", "--jobs", "2"])):
        out = ["--out", str(tmp_path / name), "--cache-dir", str(tmp_path / "cache")]
        assert main([*args, *extra, *out]) == 0
    assert _rows(tmp_path / "ray" / "speed.json") == _rows(tmp_path / "ser" / "speed.json")
    assert len(_rows(tmp_path / "ser" / "speed.json")) == 4  # 2 seeds x 2 data shares
    res = json.loads((tmp_path / "ray" / "speed.json").read_text())
    assert (res["backend"], res["jobs"]) == ("ray", 2)


def test_ray_missing_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: import ray fails
    assert main(["eval", "speed", "--no-rugd", "--worlds", "hilly", "--ray", "local"]) == 2
    err = capsys.readouterr().err
    assert "--ray local needs Ray, the optional extra 'ray'" in err and ".[ray]" in err


def test_backbone_variants_name_weights_and_segmentation() -> None:
    from wvn.errors import InputError
    from wvn.eval.studies.jobs import PIXEL_STRIDE, backbone_variant

    d, random_init = backbone_variant({}, "efficientnet_lite2:random@pixel")
    assert random_init and d["backbone"]["name"] == "efficientnet_lite2"
    assert d["segmentation"] == {"method": "pixel", "pixel_stride": PIXEL_STRIDE}
    d, random_init = backbone_variant({}, "classical")
    assert not random_init and "segmentation" not in d and d["backbone"]["layers"] == [3]
    for bad in ("efficientnet_lite2@dense", "efficientnet_lite2:frozen"):
        with pytest.raises(InputError, match="backbone variant must be"):
            backbone_variant({}, bad)


def test_feature_cache_key_follows_the_feature_settings() -> None:
    """A cached feature file is reused only for the settings that made it: the per-image
    standardisation and the layers change the key, the learning settings do not."""
    base = load_config_dict({})
    key = settings_key(backbone_settings(base, False))
    assert settings_key(backbone_settings(base, False)) == key
    for change in ({"backbone": {"image_standardize": 0.0}}, {"backbone": {"layers": [5]}}):
        assert settings_key(backbone_settings(load_config_dict(change), False)) != key
    assert settings_key(backbone_settings(base, True)) != key
    same = load_config_dict({"learning": {"lr": 0.01}})
    assert settings_key(backbone_settings(same, False)) == key
