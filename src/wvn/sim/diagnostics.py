"""Per-terrain-class diagnosis of a simulated run: what the model predicts on each class of the
held-out views, what supervision each class got, and what the velocity-tracking score was while
the robot stood on each class.

The simulator knows the :class:`~wvn.sim.terrain.TerrainClass` of every pixel and of the ground
under the robot, so a run can say *which* terrain its errors are on (tall grass called
untraversable, mud called traversable) rather than only how many pixels are wrong.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from wvn.sim.terrain import GT_TRAVERSABLE, GT_UNKNOWN, TerrainClass

__all__ = [
    "CLASS_NAMES",
    "GroundScoreLog",
    "SupervisionLog",
    "finite_or_none",
    "per_class_scores",
]

CLASS_NAMES: dict[int, str] = {
    int(TerrainClass.DIRT_PATH): "path",
    int(TerrainClass.SHORT_GRASS): "short_grass",
    int(TerrainClass.TALL_GRASS): "tall_grass",
    int(TerrainClass.BUSH): "bush",
    int(TerrainClass.TREE): "tree",  # deciduous trees and firs: trunks and canopies
    int(TerrainClass.ROCK): "rock",
    int(TerrainClass.WATER): "water",
    int(TerrainClass.MUD): "mud",
    int(TerrainClass.SKY): "sky",
}
"""Readable name of each terrain class, as the keys of ``per_class`` in ``metrics.json``."""

_N = len(TerrainClass)


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, or ``None`` when it is NaN or infinite (JSON has neither)."""
    return float(x) if np.isfinite(x) else None


def per_class_scores(
    classes: Sequence[NDArray[np.uint8]],
    traversability: Sequence[NDArray[np.floating]],
    masks: Sequence[NDArray[np.bool_]],
    gts: Sequence[NDArray[np.uint8]],
    confidence: Sequence[NDArray[np.floating]] | None = None,
    best_threshold: float | None = None,
) -> dict[str, dict[str, Any]]:
    """Per terrain class present in the views (class images ``(H, W)``, all pooled): ``fraction``
    of all pixels, ``traversable_rate`` (fraction of its pixels predicted traversable),
    ``accuracy`` against the traversable ground truth (``None`` for sky, whose truth is unknown),
    ``mean_traversability``, (given ``confidence``) ``mean_confidence`` and (given
    ``best_threshold``) ``traversable_rate_best_threshold``, the rate with
    ``traversability >= best_threshold`` as the mask (diagnosis, see
    :func:`wvn.eval.metrics.best_threshold_accuracy`).

    Keys are :data:`CLASS_NAMES`; fractions sum to 1 over the classes returned.
    """
    count = np.zeros(_N)
    trav_pred = np.zeros(_N)
    correct = np.zeros(_N)
    known = np.zeros(_N)
    trav_sum = np.zeros(_N)
    conf_sum = np.zeros(_N)
    best_pred = np.zeros(_N)
    confs = confidence if confidence is not None else [None] * len(classes)
    for cls, trav, mask, gt, conf in zip(classes, traversability, masks, gts, confs, strict=True):
        c = np.asarray(cls, np.int64).ravel()
        inside = c < _N
        c = c[inside]
        m = np.asarray(mask, bool).ravel()[inside]
        g = np.asarray(gt).ravel()[inside]
        valid = g != GT_UNKNOWN
        count += np.bincount(c, minlength=_N)
        trav_pred += np.bincount(c, weights=m, minlength=_N)
        t = np.asarray(trav).ravel()[inside]
        trav_sum += np.bincount(c, weights=t, minlength=_N)
        if best_threshold is not None:
            best_pred += np.bincount(c, weights=t >= best_threshold, minlength=_N)
        known += np.bincount(c, weights=valid, minlength=_N)
        right = valid & (m == (g == GT_TRAVERSABLE))
        correct += np.bincount(c, weights=right, minlength=_N)
        if conf is not None:
            conf_sum += np.bincount(c, weights=np.asarray(conf).ravel()[inside], minlength=_N)
    total = count.sum()
    out: dict[str, dict[str, Any]] = {}
    for k in np.flatnonzero(count):
        entry: dict[str, Any] = {
            "fraction": float(count[k] / total),
            "traversable_rate": float(trav_pred[k] / count[k]),
            "accuracy": finite_or_none(correct[k] / known[k]) if known[k] else None,
            "mean_traversability": float(trav_sum[k] / count[k]),
        }
        if confidence is not None:
            entry["mean_confidence"] = float(conf_sum[k] / count[k])
        if best_threshold is not None:
            entry["traversable_rate_best_threshold"] = float(best_pred[k] / count[k])
        out[CLASS_NAMES.get(int(k), str(int(k)))] = entry
    return out


class GroundScoreLog:
    """The velocity-tracking score and speeds while the robot stands on each terrain class.

    ``add`` once per control tick with the class of the ground under the robot's centre; the
    score is the scorer's (Kalman-smoothed, so it lags the ground by ~1 s).
    """

    def __init__(self) -> None:
        self._cls: list[int] = []
        self._score: list[float] = []
        self._cmd: list[float] = []
        self._meas: list[float] = []

    def add(self, cls: int, score: float, command_speed: float, measured_speed: float) -> None:
        self._cls.append(int(cls))
        self._score.append(float(score))
        self._cmd.append(float(command_speed))
        self._meas.append(float(measured_speed))

    def summary(self, dt: float) -> dict[str, dict[str, float]]:
        """Per class stood on: ``seconds``, ``mean_score``, ``p10_score``, ``min_score``,
        ``mean_command_speed`` and ``mean_speed`` (m/s); ``dt`` is the control period, s."""
        cls = np.asarray(self._cls)
        score, cmd, meas = (np.asarray(a) for a in (self._score, self._cmd, self._meas))
        out: dict[str, dict[str, float]] = {}
        for k in np.unique(cls):
            sel = cls == k
            out[CLASS_NAMES.get(int(k), str(int(k)))] = {
                "seconds": float(sel.sum() * dt),
                "mean_score": float(score[sel].mean()),
                "p10_score": float(np.percentile(score[sel], 10)),
                "min_score": float(score[sel].min()),
                "mean_command_speed": float(cmd[sel].mean()),
                "mean_speed": float(meas[sel].mean()),
            }
        return out


class SupervisionLog:
    """Which terrain classes the mission nodes' labels fall on.

    ``add`` each new mission node with the class image of its frame (any size; resized to the
    node's segments by nearest neighbour); ``summary`` reads the nodes' labels at the end (the
    final ones, after every relabelling).
    """

    def __init__(self) -> None:
        self._nodes: list[tuple[Any, NDArray[np.float64]]] = []

    def add(self, node: Any, classes: NDArray[np.uint8]) -> None:
        """``node``: a :class:`~wvn.graphs.mission_graph.MissionNode` with its segments."""
        import cv2

        seg = np.asarray(node.segments, np.int64)
        cls = cv2.resize(classes, (seg.shape[1], seg.shape[0]), interpolation=cv2.INTER_NEAREST)
        n = len(node.labels)
        flat = seg.ravel() * _N + np.asarray(cls, np.int64).ravel()
        counts = np.bincount(flat, minlength=n * _N).reshape(n, _N).astype(np.float64)
        self._nodes.append((node, counts))

    def summary(self) -> dict[str, dict[str, float | None]]:
        """Per class seen in the mission nodes: ``pixels`` share of all node pixels,
        ``labelled_share`` (fraction of its pixels in labelled segments), ``mean_label`` (their mean
        score label; ``None`` if none) and ``labelled_pixels`` (share of all labelled pixels)."""
        total = np.zeros(_N)
        labelled = np.zeros(_N)
        label_sum = np.zeros(_N)
        for node, counts in self._nodes:
            lab = np.asarray(node.labels, np.float64)
            on = lab > 0
            total += counts.sum(axis=0)
            labelled += counts[on].sum(axis=0)
            label_sum += (counts * lab[:, None]).sum(axis=0)
        out: dict[str, dict[str, float | None]] = {}
        all_px, all_lab = total.sum(), labelled.sum()
        for k in np.flatnonzero(total):
            out[CLASS_NAMES.get(int(k), str(int(k)))] = {
                "pixels": float(total[k] / all_px),
                "labelled_share": float(labelled[k] / total[k]),
                "labelled_pixels": float(labelled[k] / all_lab) if all_lab else 0.0,
                "mean_label": float(label_sum[k] / labelled[k]) if labelled[k] else None,
            }
        return out
