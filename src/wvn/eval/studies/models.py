"""The learners compared by the studies, trained offline on a :class:`SegmentData` split.

- the WVN MLP: the project's :class:`~wvn.learning.Learner` (its configuration decides the
  objective and the threshold rule), fed batches of ``learning.batch_size`` distinct supervised
  training frames drawn as the mission graph draws them, features standardised with the
  statistics of the first training frames as the pipeline's :class:`FeatureStandardizer`; it
  waits, as the pipeline does, once it has drawn ``learning.max_epochs`` samples per supervised
  frame it was ever given;
- random forest and SVMs (RBF, polynomial of degree 2, as the paper) from scikit-learn, on the
  same standardised features, with the binarised self-supervision labels (``tau >= 0.5``
  traversable, everything else, unsupervised segments included, not) as classes; each predicts
  with its own rule (forest: class probability >= 0.5; SVM: decision function >= 0).

Each fit reports its cost: the seconds of one model update (one Adam step for the MLP; one refit
on all training segments for the others, which cannot take a gradient step on new data).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from wvn.config import WVNConfig
from wvn.errors import InputError
from wvn.eval.studies.data import SegmentData
from wvn.features.extractor import FeatureStandardizer
from wvn.learning import Batch, Learner

__all__ = [
    "CLASSICAL_METHODS",
    "SELF_POSITIVE",
    "Fitted",
    "WvnModel",
    "fit_classical",
    "standardizer_for",
    "train_wvn",
]

SELF_POSITIVE = 0.5
"""A self-supervision label ``tau >= SELF_POSITIVE`` is a traversable segment when labels are
binarised (the classical methods' classes and the paper's *SELF* metric)."""

CLASSICAL_METHODS = ("rf", "svm_rbf", "svm_poly")
"""Scikit-learn methods of Tab. II."""


@dataclass(frozen=True)
class Fitted:
    """Per-segment output of a trained model on some segments."""

    score: NDArray[np.float64]
    """Traversability score (higher: more traversable) for the AUROCs."""
    traversable: NDArray[np.bool_]
    """The model's own decision."""


def standardizer_for(data: SegmentData, train_frames: NDArray[np.integer]) -> FeatureStandardizer:
    """The pipeline's standardiser fed the training frames in order (it freezes after its
    warm-up of 10 frames, as online)."""
    std = FeatureStandardizer(data.feature_dim)
    for f in train_frames:
        std.observe(torch.from_numpy(data.features[data.frame == f].astype(np.float32)))
    std.freeze()
    return std


class WvnModel:
    """The WVN learner trained offline on the supervised frames of a split."""

    def __init__(
        self,
        cfg: WVNConfig,
        data: SegmentData,
        train_frames: NDArray[np.integer],
        std: FeatureStandardizer | None = None,
        shadow_rules: tuple[str, ...] = (),
    ) -> None:
        self.cfg = cfg
        self.data = data
        self.std = std if std is not None else standardizer_for(data, train_frames)
        self.learner = Learner(cfg, data.feature_dim, self._batch, shadow_rules)
        self.step_seconds: list[float] = []
        self._drawn = 0  # frames handed to the learner (``learning.max_epochs``)
        self._ever: set[int] = set()  # supervised frames ever given
        self.set_frames(train_frames)

    def set_frames(self, frames: NDArray[np.integer]) -> None:
        """Train from now on on the supervised frames among ``frames`` (their segments cached)."""
        d = self.data
        self._x: list[torch.Tensor] = []
        self._y: list[torch.Tensor] = []
        for f in frames:
            rows = d.frame == f
            y = d.labels[rows]
            if not np.any(y != 0):
                continue
            self._x.append(self.std.apply(torch.from_numpy(d.features[rows].astype(np.float32))))
            self._y.append(torch.from_numpy(y))
            self._ever.add(int(f))
        if not self._x:
            raise InputError("no supervised training frame: nothing to learn from")

    @property
    def waiting(self) -> bool:
        """Whether learning waits: ``learning.max_epochs`` samples drawn per supervised frame
        ever given (never with ``max_epochs`` None)."""
        budget = self.cfg.learning.max_epochs
        return budget is not None and self._drawn >= budget * len(self._ever)

    def _batch(self, k: int, rng: np.random.Generator) -> Batch | None:
        idx = rng.choice(len(self._x), size=min(k, len(self._x)), replace=False)
        self._drawn += len(idx)
        return Batch(
            features=torch.cat([self._x[int(i)] for i in idx]),
            labels=torch.cat([self._y[int(i)] for i in idx]),
        )

    def train(
        self, steps: int, every: int = 0, callback: Callable[[int], None] | None = None
    ) -> None:
        """``steps`` learning steps (none once :attr:`waiting`: the model stays as it is); with
        ``every > 0``, ``callback(step)`` after every ``every``-th step asked for."""
        for i in range(1, steps + 1):
            if not self.waiting:
                r = self.learner.step()
                if r is not None:
                    self.step_seconds.append(r.batch_s + r.step_s)
            if every > 0 and callback is not None and i % every == 0:
                callback(i)

    def predict(self, rows: NDArray[np.integer], threshold: float | None = None) -> Fitted:
        """Scores and decisions of segments ``rows`` (at ``threshold`` instead of the learned
        one if given)."""
        x = self.std.apply(torch.from_numpy(self.data.features[rows].astype(np.float32)))
        out = self.learner.predict(x, threshold)
        return Fitted(
            score=out.traversability.double().cpu().numpy(),
            traversable=out.traversable.cpu().numpy().astype(bool),
        )


def train_wvn(
    cfg: WVNConfig,
    data: SegmentData,
    train_frames: NDArray[np.integer],
    steps: int,
    shadow_rules: tuple[str, ...] = (),
) -> WvnModel:
    """A :class:`WvnModel` after ``steps`` learning steps on ``train_frames`` (also reading the
    thresholds of ``shadow_rules``, :class:`~wvn.learning.Learner`)."""
    torch.set_num_threads(1)
    model = WvnModel(cfg, data, train_frames, shadow_rules=shadow_rules)
    model.train(steps)
    return model


@dataclass(frozen=True)
class ClassicalModel:
    """A fitted scikit-learn classifier and the standardiser of its inputs."""

    method: str
    estimator: object
    std: FeatureStandardizer
    data: SegmentData
    fit_seconds: float

    def predict(self, rows: NDArray[np.integer]) -> Fitted:
        x = self.std.apply(torch.from_numpy(self.data.features[rows].astype(np.float32))).numpy()
        est = self.estimator
        if self.method == "rf":
            proba = est.predict_proba(x)  # type: ignore[attr-defined]
            classes = list(est.classes_)  # type: ignore[attr-defined]
            p = proba[:, classes.index(True)] if True in classes else np.zeros(len(x))
            return Fitted(score=p.astype(np.float64), traversable=p >= 0.5)
        d = np.asarray(est.decision_function(x), dtype=np.float64)  # type: ignore[attr-defined]
        return Fitted(score=d, traversable=d >= 0.0)


def fit_classical(
    method: str,
    data: SegmentData,
    train_frames: NDArray[np.integer],
    seed: int,
    max_segments: int = 0,
    rf_trees: int = 100,
) -> ClassicalModel:
    """Fit ``method`` (:data:`CLASSICAL_METHODS`) on the training frames' segments (at most
    ``max_segments`` of them drawn with ``seed``, 0: all)."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.svm import SVC

    if method not in CLASSICAL_METHODS:
        raise InputError(f"method must be one of {CLASSICAL_METHODS}, got {method!r}")
    std = standardizer_for(data, train_frames)
    rows = data.segments_of(train_frames)
    if max_segments > 0 and rows.size > max_segments:
        rng = np.random.default_rng(seed)
        rows = np.sort(rng.choice(rows, size=max_segments, replace=False))
    x = std.apply(torch.from_numpy(data.features[rows].astype(np.float32))).numpy()
    y = data.labels[rows] >= SELF_POSITIVE
    if y.all() or not y.any():
        raise InputError(
            f"{method}: the training labels hold one class only ({int(y.sum())} "
            f"traversable of {y.size})"
        )
    est: object
    if method == "rf":
        est = RandomForestClassifier(n_estimators=rf_trees, random_state=seed, n_jobs=1)
    elif method == "svm_rbf":
        est = SVC(kernel="rbf", random_state=seed)
    else:
        est = SVC(kernel="poly", degree=2, random_state=seed)
    t0 = time.perf_counter()
    est.fit(x, y)  # type: ignore[attr-defined]
    return ClassicalModel(method, est, std, data, time.perf_counter() - t0)
