"""The studies' independent jobs and what each computes (the paper's section V-C).

A job is one (study, dataset, fold, seed) unit: it reads its cached :class:`SegmentData`, trains
and scores, and returns plain rows. Jobs share nothing, set one torch thread and seed everything
they draw from ``seed`` (``learning.seed``, the forest's and the subsample's ``random_state``),
so a job's rows are the same in any process and in any order.

Splits. A world (one recording): the first ``train_fraction`` of the demonstration's mission
nodes train, the rest validate (*SELF*), the held-out views test (*GT*), like the paper's
80 % / 20 % of its training sequence and its separately recorded test frames. RUGD: leave one
sequence out (:mod:`wvn.eval.offline`); no validation frames, so no *SELF*.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import WVNConfig, config_to_dict, load_config_dict, merge_dicts
from wvn.errors import InputError
from wvn.eval.studies.data import (
    FRAME_NODE,
    FRAME_UNSEEN,
    FRAME_VIEW,
    SegmentData,
    featurize_rugd,
    featurize_world,
)
from wvn.eval.studies.models import (
    CLASSICAL_METHODS,
    Fitted,
    WvnModel,
    fit_classical,
    train_wvn,
)
from wvn.eval.studies.scoring import (
    best_row,
    gt_accuracy,
    gt_scores,
    horizon_accuracy,
    self_accuracy,
)

__all__ = [
    "OBJECTIVES",
    "RUGD",
    "STUDIES",
    "Job",
    "Split",
    "StudyParams",
    "backbone_variant",
    "data_jobs",
    "run_job",
    "split_of",
    "study_jobs",
]

STUDIES = ("methods", "objective", "features", "adaptation", "speed")
"""The studies in the paper's order (Tab. II, III, IV, Fig. 9, Fig. 10)."""

RUGD = "rugd"
"""Dataset name of the real RUGD frames (leave one sequence out)."""

OBJECTIVES: dict[str, dict[str, Any]] = {
    "trav": {"objective": "trav"},
    "fixed": {"objective": "wvn", "threshold": "fixed", "fixed_threshold": 0.5},
    "anomaly": {"objective": "anomaly"},
    "wvn": {"objective": "wvn"},
    "wvn_roc": {"objective": "wvn", "threshold": "adaptive"},
}
"""Tab. III's columns as ``learning`` overrides: traversability only, fixed threshold 0.5,
anomaly only, the full method with the configuration's adaptive threshold rule (default the
log-odds midpoint) and with the paper's ROC-at-FPR rule."""


@dataclass(frozen=True)
class StudyParams:
    """Sizes of the studies (each one a flag of ``wvn eval``; :data:`QUICK` for ``--quick``)."""

    seeds: int = 5
    """Model seeds per dataset (``learning.seed`` 0..N-1; the paper's 5)."""
    world_seed: int = 0
    """World seed of every world's recording (a tuning seed of every world)."""
    test_seeds: tuple[int, ...] = (100, 101, 102)
    """World seeds whose held-out views are the worlds' test split (never driven: scenes the
    learner has never seen); empty: the recording seed's own held-out views."""
    steps: int = 1000
    """Learning steps of every MLP (the paper's 1000)."""
    train_fraction: float = 0.8
    """Share of the demonstration (mission nodes in time order) that trains; the rest validates."""
    max_train_segments: int = 0
    """At most this many training segments (drawn per seed) for the forest and SVMs; 0: all."""
    rf_trees: int = 100
    """Trees of the random forest."""
    adapt_steps: int = 100
    """Learning steps of the short online adaptation in the target world (Fig. 9)."""
    adapt_fraction: float = 0.2
    """Share of the target world's demonstration (its first nodes) the adaptation sees."""
    speed_steps: int = 300
    """Learning steps of the speed study (Fig. 10)."""
    speed_every: int = 2
    """The speed study scores every this many steps (the paper's 2)."""
    speed_fractions: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    """Shares of the training demonstration used by the speed study (its first nodes)."""
    backbones: tuple[str, ...] = (
        "efficientnet_lite0",
        "efficientnet_lite1",
        "efficientnet_lite2",
        "classical",
        "efficientnet_lite2:random",
        "efficientnet_lite2@pixel",
    )
    """Backbones of the feature study (``NAME:random``: random weights, the control;
    ``NAME@pixel``: per-pixel features instead of superpixels, :func:`backbone_variant`)."""
    feature_objectives: tuple[str, ...] = ("trav",)
    """Objectives (:data:`OBJECTIVES`) of the feature study's MLPs (the paper's: ``trav``)."""
    rugd_studies: tuple[str, ...] = ("methods", "objective", "features")
    """Studies with a RUGD row (leave one sequence out); the others run in the worlds only."""
    rugd_root: str | None = "../shared/data/rugd"
    """RUGD frames (rows of Tab. II-IV); ``None`` or a missing folder: worlds only."""
    cache_dir: str = "out/eval_cache"
    """Cache of recordings and features."""
    shared_trainings: str | None = None
    """Folder where the studies of one run share the WVN trainings they have in common (the
    methods study's WVN column is the objective study's full method; its traversability-only
    column the feature study's default backbone): each training's scores are kept there as
    JSON under a key of everything it depends on, and found there by the next study. ``None``:
    off. ``wvn eval all`` sets it to a folder of its own for the run and removes it after, so
    nothing outlives the code that computed it."""

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.steps < 1 or self.speed_steps < 1 or self.speed_every < 1:
            raise InputError("seeds, steps, speed_steps and speed_every must be >= 1")
        if not 0.0 < self.train_fraction < 1.0 or not 0.0 < self.adapt_fraction <= 1.0:
            raise InputError(
                f"train_fraction must lie in (0, 1) and adapt_fraction in (0, 1], got "
                f"{self.train_fraction} and {self.adapt_fraction}"
            )
        unknown = [o for o in self.feature_objectives if o not in OBJECTIVES]
        if not self.feature_objectives or unknown:
            raise InputError(f"feature_objectives must be among {list(OBJECTIVES)}, got {unknown}")
        if not self.speed_fractions or any(not 0.0 < f <= 1.0 for f in self.speed_fractions):
            raise InputError(f"speed_fractions must lie in (0, 1], got {self.speed_fractions}")


QUICK_PARAMS: dict[str, Any] = {
    "seeds": 2,
    "steps": 20,
    "max_train_segments": 400,
    "rf_trees": 10,
    "adapt_steps": 10,
    "speed_steps": 10,
    "speed_every": 2,
    "speed_fractions": (0.5, 1.0),
    "backbones": ("classical", "efficientnet_lite0:random", "classical@pixel"),
    "test_seeds": (1,),
}
"""``--quick``: tiny sizes of every study."""

QUICK_CONFIG: dict[str, Any] = {
    "sim": {
        "demo_duration": 6.0,
        "texture_size": 256,
        "image_height": 64,
        "image_width": 64,
        "n_held_out": 4,
    },
    "backbone": {"input_size": [64, 64], "name": "classical", "layers": [3]},
    "segmentation": {"n_segments": 30},
    "learning": {"hidden": [32, 8]},
}
"""``--quick``: a tiny renderer, backbone and network (CI)."""


PIXEL_STRIDE = 16
"""Block size of the ``@pixel`` variants: one segment per feature of the backbones' stride 16
(bilinear upsampling to finer blocks would add no information)."""


def backbone_variant(cfg_dict: dict[str, Any], variant: str) -> tuple[dict[str, Any], bool]:
    """The configuration of backbone ``variant`` (``NAME``, ``NAME:random``, either with
    ``@pixel``) and whether its weights are random. ``@pixel``: per-pixel features, every
    ``PIXEL_STRIDE`` x ``PIXEL_STRIDE`` block its own segment (``segmentation.method: pixel``)
    instead of the SLIC superpixels; labels and scores follow the blocks."""
    base, at, seg = variant.partition("@")
    name, _, flag = base.partition(":")
    if flag not in ("", "random") or (at and seg != "pixel"):
        raise InputError(
            f"backbone variant must be NAME, NAME:random, NAME@pixel or NAME:random@pixel, got "
            f"{variant!r}"
        )
    d = merge_dicts(cfg_dict, {"backbone": {"name": name}})
    if name == "classical":
        d = merge_dicts(d, {"backbone": {"layers": [3]}})
    if seg == "pixel":
        d = merge_dicts(d, {"segmentation": {"method": "pixel", "pixel_stride": PIXEL_STRIDE}})
    return d, flag == "random"


# --- data ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One independent unit of work (``kind``: ``record``, ``views``, ``extract`` or a study)."""

    kind: str
    dataset: str
    """A world preset or :data:`RUGD`."""
    config: dict[str, Any]
    params: StudyParams
    fold: int = -1
    """RUGD: the held-out sequence's index; worlds: -1."""
    seed: int = 0
    """The model seed of a study's job; the world seed of a ``record`` or ``views`` job."""
    variant: str = ""
    """Backbone variant (features jobs and the feature study)."""
    worlds: tuple[str, ...] = field(default_factory=tuple)
    """The adaptation study's worlds."""


def _warn(message: str) -> None:
    """Report a cache file that is rebuilt (on stderr: every process's own)."""
    print(f"wvn eval: {message}", file=sys.stderr, flush=True)


def load_data(
    dataset: str, cfg_dict: dict[str, Any], p: StudyParams, variant: str = ""
) -> SegmentData:
    """The cached :class:`SegmentData` of ``dataset`` (built when missing)."""
    d, random_init = backbone_variant(cfg_dict, variant) if variant else (cfg_dict, False)
    cfg = load_config_dict(d)
    cache = Path(p.cache_dir)
    if dataset == RUGD:
        if p.rugd_root is None:
            raise InputError("RUGD was asked for but no RUGD folder is set")
        return featurize_rugd(cfg, Path(p.rugd_root), cache, random_init, _warn)
    return featurize_world(cfg, dataset, p.world_seed, cache, random_init, _warn, p.test_seeds)


def rugd_available(p: StudyParams) -> bool:
    return p.rugd_root is not None and Path(p.rugd_root).is_dir()


def uses_rugd(study: str, p: StudyParams) -> bool:
    """Whether ``study`` has a RUGD row (in ``p.rugd_studies`` and the frames are there)."""
    return (
        study in p.rugd_studies
        and study in ("methods", "objective", "features")
        and (rugd_available(p))
    )


def data_jobs(
    study: str, worlds: Sequence[str], cfg: WVNConfig, p: StudyParams
) -> tuple[list[Job], list[Job]]:
    """The recordings, then the feature extractions ``study`` needs (two lists: the second
    reads what the first writes)."""
    d = config_to_dict(cfg)
    variants = list(p.backbones) if study == "features" else [""]
    # one recording per segmentation the variants use (the labels follow the segments)
    pixel = any(v.endswith("@pixel") for v in variants)
    segs = [d] + ([backbone_variant(d, "classical@pixel")[0]] if pixel else [])
    record = [Job("record", w, c, p, seed=p.world_seed) for w in worlds for c in segs]
    record += [Job("views", w, d, p, seed=s) for w in worlds for s in p.test_seeds]
    datasets = list(worlds) + ([RUGD] if uses_rugd(study, p) else [])
    feats = [Job("extract", ds, d, p, variant=v) for ds in datasets for v in variants]
    return record, feats


# --- splits -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Split:
    train: NDArray[np.int64]
    val: NDArray[np.int64]
    test: NDArray[np.int64]
    horizon_row: int


def split_of(data: SegmentData, fold: int, train_fraction: float) -> Split:
    """The training, validation and test frames of a world (``fold < 0``) or of RUGD fold
    ``fold`` (its sequence held out)."""
    if fold < 0:
        nodes = data.frames_of(FRAME_NODE)
        n = max(1, min(len(nodes) - 1, round(train_fraction * len(nodes))))
        test = data.frames_of(FRAME_UNSEEN)
        if test.size == 0:  # no test seeds: the recording seed's own views
            test = data.frames_of(FRAME_VIEW)
        return Split(nodes[:n], nodes[n:], test, data.horizon_row)
    test = np.flatnonzero(data.group == fold)
    train = np.flatnonzero(data.group != fold)
    if test.size == 0:
        raise InputError(f"fold {fold} has no frame (groups {data.group_names})")
    return Split(train, np.zeros(0, np.int64), test, best_row(data, train))


def folds_of(dataset: str, cfg_dict: dict[str, Any], p: StudyParams) -> list[int]:
    if dataset != RUGD:
        return [-1]
    return list(range(len(load_data(RUGD, cfg_dict, p).group_names)))


# --- scoring ------------------------------------------------------------------------------------


def _scores(data: SegmentData, split: Split, model: Any) -> dict[str, float]:
    rows_t = data.segments_of(split.test)
    fit: Fitted = model.predict(rows_t)
    out = gt_scores(data, rows_t, fit)
    rows_v = data.segments_of(split.val)
    out["self_accuracy"] = (
        self_accuracy(data, rows_v, model.predict(rows_v)) if rows_v.size else float("nan")
    )
    out["horizon"] = horizon_accuracy(data, split.test, split.horizon_row)
    return out


def _seeded(
    cfg_dict: dict[str, Any], seed: int, learning: dict[str, Any] | None = None
) -> WVNConfig:
    return load_config_dict(merge_dicts(cfg_dict, {"learning": {**(learning or {}), "seed": seed}}))


def _row(job: Job, column: str, metrics: dict[str, Any]) -> dict[str, Any]:
    return {
        "study": job.kind,
        "dataset": job.dataset,
        "fold": job.fold,
        "seed": job.seed,
        "column": column,
        **metrics,
    }


def _training_key(job: Job, cfg: WVNConfig, random_init: bool) -> str:
    """A key of everything a WVN training's scores depend on: the configuration (backbone,
    renderer, learning, seed), the weights, the dataset and its split, the steps."""
    p = job.params
    blob = json.dumps(
        {
            "config": config_to_dict(cfg),
            "random_init": random_init,
            "dataset": job.dataset,
            "fold": job.fold,
            "train_fraction": p.train_fraction,
            "steps": p.steps,
            "world_seed": p.world_seed,
            "test_seeds": list(p.test_seeds),
            "rugd_root": p.rugd_root,
        },
        sort_keys=True,
    )
    return hashlib.blake2b(blob.encode(), digest_size=12).hexdigest()


def _shared(job: Job, key: str) -> dict[str, Any] | None:
    """The scores of training ``key`` if another study of this run wrote them."""
    if job.params.shared_trainings is None:
        return None
    path = Path(job.params.shared_trainings) / f"wvn_{key}.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return metrics if isinstance(metrics, dict) else None


def _share(job: Job, key: str, metrics: dict[str, Any]) -> None:
    """Keep training ``key``'s scores for the studies after this one (written whole, then
    renamed: a reader never sees half a file)."""
    if job.params.shared_trainings is None:
        return
    folder = Path(job.params.shared_trainings)
    tmp = folder / f".wvn_{key}.{os.getpid()}.json"
    tmp.write_text(json.dumps(metrics))
    tmp.replace(folder / f"wvn_{key}.json")


@dataclass(frozen=True)
class _AtThreshold:
    """A trained WVN model deciding at a given threshold instead of its learned one."""

    model: WvnModel
    threshold: float

    def predict(self, rows: NDArray[np.integer]) -> Fitted:
        return self.model.predict(rows, self.threshold)


_FIXED_THRESHOLD = float(OBJECTIVES["fixed"]["fixed_threshold"])
"""Tab. III's fixed threshold: with the full objective, the same weights as the adaptive rule's
(the threshold never enters the loss), so its scores are read off that training (``at_fixed``)."""
_ROC_RULE = str(OBJECTIVES["wvn_roc"]["threshold"])
"""Tab. III's ROC-at-FPR rule, read beside the configured rule in the full method's training
(``at_roc``: a shadow rule of the learner, the same weights)."""
_ALSO = {"fixed": "at_fixed", "wvn_roc": "at_roc"}
"""Tab. III's columns decided on the full method's weights, and where their scores are kept."""


def _wvn_metrics(
    job: Job, cfg: WVNConfig, data: SegmentData, split: Split, random_init: bool = False
) -> dict[str, Any]:
    """Scores of a WVN training (found among the run's shared trainings, else trained); with
    the full objective also ``at_fixed`` and ``at_roc``, the scores of the same weights at
    :data:`_FIXED_THRESHOLD` and at the threshold :data:`_ROC_RULE` read (:data:`_ALSO`)."""
    key = _training_key(job, cfg, random_init)
    metrics = _shared(job, key)
    if metrics is None:
        full = cfg.learning.objective == "wvn" and cfg.learning.threshold != "fixed"
        shadow = (_ROC_RULE,) if full and cfg.learning.threshold != _ROC_RULE else ()
        t0 = time.perf_counter()
        model = train_wvn(cfg, data, split.train, job.params.steps, shadow)
        train_s = time.perf_counter() - t0
        update = float(np.median(model.step_seconds)) if model.step_seconds else float("nan")
        timing = {"update_s": update, "train_s": train_s}
        metrics = {**_scores(data, split, model), **timing, "threshold": model.learner.threshold}
        if full:
            also = {"at_fixed": _FIXED_THRESHOLD}
            if shadow:
                also["at_roc"] = model.learner.shadow_thresholds[_ROC_RULE]
            for name, thr in also.items():
                at = _scores(data, split, _AtThreshold(model, thr))
                metrics[name] = {**at, **timing, "threshold": thr}
        _share(job, key, metrics)
    return metrics


def _wvn_row(
    job: Job,
    column: str,
    cfg: WVNConfig,
    data: SegmentData,
    split: Split,
    random_init: bool = False,
) -> dict[str, Any]:
    return _row(job, column, _own(_wvn_metrics(job, cfg, data, split, random_init)))


def _own(metrics: dict[str, Any]) -> dict[str, Any]:
    """A training's scores without those of the other decision rules (:data:`_ALSO`)."""
    return {k: v for k, v in metrics.items() if k not in _ALSO.values()}


def _decision_only(a: WVNConfig, b: WVNConfig) -> bool:
    """Whether ``a`` and ``b`` train the same weights: equal but for the threshold rule."""
    rule = ("threshold", "fixed_threshold", "threshold_momentum", "threshold_update_every")
    da, db = config_to_dict(a), config_to_dict(b)
    for d in (da, db):
        for k in rule:
            d["learning"].pop(k, None)
    return da == db


def _methods(job: Job) -> list[dict[str, Any]]:
    p = job.params
    data = load_data(job.dataset, job.config, p)
    split = split_of(data, job.fold, p.train_fraction)
    rows = []
    for m in CLASSICAL_METHODS:
        model = fit_classical(m, data, split.train, job.seed, p.max_train_segments, p.rf_trees)
        rows.append(
            _row(
                job,
                m,
                {
                    **_scores(data, split, model),
                    "update_s": model.fit_seconds,
                    "train_s": model.fit_seconds,
                },
            )
        )
    rows.append(_wvn_row(job, "wvn", _seeded(job.config, job.seed), data, split))
    return rows


def _objective(job: Job) -> list[dict[str, Any]]:
    data = load_data(job.dataset, job.config, job.params)
    split = split_of(data, job.fold, job.params.train_fraction)
    configs = {name: _seeded(job.config, job.seed, lr) for name, lr in OBJECTIVES.items()}
    full = _wvn_metrics(job, configs["wvn"], data, split)
    rows = []
    for name, cfg in configs.items():
        kept = _ALSO.get(name, "")
        if name == "wvn":
            rows.append(_row(job, name, _own(full)))
        elif kept in full and _decision_only(cfg, configs["wvn"]):
            rows.append(_row(job, name, full[kept]))
        else:
            rows.append(_wvn_row(job, name, cfg, data, split))
    return rows


def _features(job: Job) -> list[dict[str, Any]]:
    data = load_data(job.dataset, job.config, job.params, job.variant)
    split = split_of(data, job.fold, job.params.train_fraction)
    cfg_dict, random_init = backbone_variant(job.config, job.variant)
    return [
        _wvn_row(
            job,
            f"{job.variant}|{obj}",
            _seeded(cfg_dict, job.seed, OBJECTIVES[obj]),
            data,
            split,
            random_init,
        )
        for obj in job.params.feature_objectives
    ]


def _first(frames: NDArray[np.int64], fraction: float) -> NDArray[np.int64]:
    return frames[: max(1, round(fraction * len(frames)))]


def _adaptation(job: Job) -> list[dict[str, Any]]:
    p = job.params
    cfg = _seeded(job.config, job.seed)
    data = {w: load_data(w, job.config, p) for w in job.worlds}
    source = data[job.dataset]
    s_split = split_of(source, -1, p.train_fraction)
    model = train_wvn(cfg, source, s_split.train, p.steps)
    state = model.learner.state_dict()
    rows = []
    for target in job.worlds:
        t = data[target]
        t_split = split_of(t, -1, p.train_fraction)
        for mode in ("none", "adapted"):
            m = WvnModel(cfg, t, t_split.train, std=model.std)
            m.learner.load_state_dict(copy.deepcopy(state))
            if mode == "adapted":
                m.set_frames(_first(t_split.train, p.adapt_fraction))
                m.train(p.adapt_steps)
            rows.append(_row(job, f"{target}|{mode}", _scores(t, t_split, m)))
    return rows


def _accuracy_curve(
    model: WvnModel, data: SegmentData, rows: NDArray[np.int64], steps: int, every: int
) -> tuple[list[int], list[float]]:
    """*GT* accuracy on segments ``rows`` after every ``every``-th of ``steps`` learning steps
    (a waiting model, unchanged since it was last scored, keeps its score)."""
    asked: list[int] = []
    acc: list[float] = []
    scored_at: list[int] = []

    def record(step: int) -> None:
        same = bool(scored_at) and model.learner.steps == scored_at[-1]
        asked.append(step)
        acc.append(acc[-1] if same else gt_accuracy(data, rows, model.predict(rows)))
        scored_at.append(model.learner.steps)

    model.train(steps, every, record)
    return asked, acc


def _speed(job: Job) -> list[dict[str, Any]]:
    p = job.params
    data = load_data(job.dataset, job.config, p)
    split = split_of(data, -1, p.train_fraction)
    rows_t = data.segments_of(split.test)
    cfg = _seeded(job.config, job.seed)
    rows = []
    for fraction in p.speed_fractions:
        model = WvnModel(cfg, data, _first(split.train, fraction))
        steps, acc = _accuracy_curve(model, data, rows_t, p.speed_steps, p.speed_every)
        rows.append(
            _row(
                job,
                f"{fraction:g}",
                {
                    "steps": steps,
                    "accuracy_curve": acc,
                    "accuracy": acc[-1] if acc else float("nan"),
                },
            )
        )
    return rows


_STUDY_FUNCS = {
    "methods": _methods,
    "objective": _objective,
    "features": _features,
    "adaptation": _adaptation,
    "speed": _speed,
}


def study_jobs(study: str, worlds: Sequence[str], cfg: WVNConfig, p: StudyParams) -> list[Job]:
    """The jobs of ``study`` (its data must exist: run :func:`data_jobs` first)."""
    if study not in _STUDY_FUNCS:
        raise InputError(f"study must be one of {STUDIES}, got {study!r}")
    d = config_to_dict(cfg)
    seeds = range(p.seeds)
    if study == "adaptation":
        if len(worlds) < 2:
            raise InputError(f"the adaptation study needs >= 2 worlds, got {list(worlds)}")
        return [Job(study, w, d, p, seed=s, worlds=tuple(worlds)) for w in worlds for s in seeds]
    if study == "speed":
        return [Job(study, w, d, p, seed=s) for w in worlds for s in seeds]
    datasets = list(worlds) + ([RUGD] if uses_rugd(study, p) else [])
    variants = list(p.backbones) if study == "features" else [""]
    return [
        Job(study, ds, d, p, fold=f, seed=s, variant=v)
        for ds in datasets
        for v in variants
        for f in folds_of(ds, d, p)
        for s in seeds
    ]


def run_job(job: Job) -> list[dict[str, Any]]:
    """Run one job in this process (one torch thread); its rows."""
    torch.set_num_threads(1)
    if job.kind == "record":
        from wvn.eval.studies.data import record_world

        record_world(
            load_config_dict(job.config), job.dataset, job.seed, Path(job.params.cache_dir), _warn
        )
        return []
    if job.kind == "views":
        from wvn.eval.studies.data import render_views

        cfg = load_config_dict(job.config)
        render_views(cfg, job.dataset, job.seed, Path(job.params.cache_dir), _warn)
        return []
    if job.kind == "extract":
        load_data(job.dataset, job.config, job.params, job.variant)
        return []
    return _STUDY_FUNCS[job.kind](job)


def describe(job: Job) -> str:
    """A short label of ``job`` for the progress bar."""
    parts = [job.kind, job.dataset]
    if job.fold >= 0:
        parts.append(f"fold {job.fold}")
    if job.variant:
        parts.append(job.variant)
    if job.kind in ("record", "views"):
        parts.append(f"world seed {job.seed}")
    elif job.kind != "extract":
        parts.append(f"seed {job.seed}")
    return " ".join(parts)


def replace_params(p: StudyParams, **changes: Any) -> StudyParams:
    return dataclasses.replace(p, **changes)
