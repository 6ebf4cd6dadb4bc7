"""Supervision graph: the short footprint track with traversability scores (paper III-C).

A ring buffer of at most ``N_sup`` nodes (time, base pose, score), a new one only once the robot
has moved ``d_sup`` from the last. ``N_sup * d_sup`` is its length in metres.

While the robot moves less than ``d_sup`` (standing, or stuck against an obstacle) no node is
added, but the last node keeps the lowest score seen there (the reference implementation's
pessimistic rule): a robot pushing into a tree without moving still records that place as bad.

Example:
    >>> import numpy as np
    >>> from wvn.config import GraphConfig
    >>> g = SupervisionGraph(GraphConfig(n_sup=3, d_sup=0.1))
    >>> g.add(0.0, np.eye(4), 0.9), g.add(0.1, np.eye(4), 0.4)  # the second did not move
    (True, False)
    >>> g.track()[1]
    array([0.4])
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import GraphConfig
from wvn.errors import InputError
from wvn.geometry import check_pose

__all__ = ["SupervisionGraph", "SupervisionNode"]

_EPS = 1e-9
"""Distance tolerance, m: a step of exactly ``d_sup`` in floating point counts as ``d_sup``."""


@dataclass
class SupervisionNode:
    """One node of the supervision graph.

    Attributes:
        t: time, s.
        T_world_base: ``(4, 4)`` base pose.
        score: traversability score in ``[0, 1]`` (the lowest seen while within ``d_sup``).
        final: with hindsight smoothing (:meth:`SupervisionGraph.revise`), the lowest final
            smoothed score of the node's samples so far (1 before any).
    """

    t: float
    T_world_base: NDArray[np.float64]
    score: float
    final: float = 1.0


def _check_score(score: float) -> float:
    s = float(score)
    if not (np.isfinite(s) and 0.0 <= s <= 1.0):
        raise InputError(f"score must be a finite number in [0, 1], got {score}")
    return s


class SupervisionGraph:
    """Ring buffer of the last ``cfg.n_sup`` supervision nodes, spaced by ``cfg.d_sup``.

    Thread-safe: one lock guards every read and write.
    """

    def __init__(self, cfg: GraphConfig) -> None:
        self.cfg = cfg
        self._nodes: deque[SupervisionNode] = deque(maxlen=cfg.n_sup)
        self._t_last: float | None = None
        self._lock = threading.Lock()

    def add(self, t: float, T_world_base: ArrayLike, score: float) -> bool:
        """Offer one sample; returns whether a new node was added.

        Args:
            t: time, s; not older than the previous sample.
            T_world_base: ``(4, 4)`` base pose.
            score: traversability score in ``[0, 1]``.

        Returns:
            ``True`` when the robot is ``>= d_sup`` from the last node (or the graph is empty) and
            a node was appended (evicting the oldest at ``n_sup``); ``False`` otherwise, in which
            case the last node's score becomes ``min(its score, score)``.

        Raises:
            InputError: a NaN/inf or malformed pose, a score outside ``[0, 1]``, a non-finite time
                or one older than the last sample. The graph is unchanged then.
        """
        pose = check_pose(T_world_base, "T_world_base")
        s = _check_score(score)
        tf = float(t)
        if not np.isfinite(tf):
            raise InputError(f"timestamp must be finite, got {t}")
        with self._lock:
            if self._t_last is not None and tf < self._t_last:
                raise InputError(
                    f"timestamp went backwards: got t={tf}, older than the last sample "
                    f"t={self._t_last}"
                )
            self._t_last = tf
            if self._nodes:
                last = self._nodes[-1]
                moved = np.linalg.norm(pose[:3, 3] - last.T_world_base[:3, 3])
                if moved < self.cfg.d_sup - _EPS:
                    last.score = min(last.score, s)
                    return False
            self._nodes.append(SupervisionNode(t=tf, T_world_base=pose.copy(), score=s))
            return True

    def revise(self, t: ArrayLike, scores: ArrayLike, n_final: int) -> int:
        """Rescore the nodes from smoothed samples (:meth:`TraversabilityScorer.smoothed_scores`).

        A sample belongs to the last node created at or before its time. A node's score becomes
        the lowest of its final samples' scores so far and of its provisional ones (the samples
        from ``n_final`` on, which a later call revises again). Samples older than the oldest node
        (evicted, or before a restart of the track) are ignored.

        Args:
            t: ``(M,)`` sample times, non-decreasing.
            scores: ``(M,)`` smoothed scores in ``[0, 1]``.
            n_final: how many of the first samples are final.

        Returns:
            The number of nodes rescored.

        Raises:
            InputError: mismatched or non-finite arrays, scores outside ``[0, 1]``.
        """
        ts = np.asarray(t, np.float64).reshape(-1)
        ss = np.asarray(scores, np.float64).reshape(-1)
        if ts.shape != ss.shape or not (0 <= n_final <= len(ts)):
            raise InputError(f"revise needs t and scores of one length, got {ts.shape}, {ss.shape}")
        if not (np.all(np.isfinite(ts)) and np.all((ss >= 0.0) & (ss <= 1.0))):
            raise InputError("revise needs finite times and scores in [0, 1]")
        with self._lock:
            nodes = list(self._nodes)
            if not nodes or not len(ts):
                return 0
            owner = np.searchsorted([n.t for n in nodes], ts, side="right") - 1
            final = np.arange(len(ts)) < n_final
            rescored = 0
            for i in np.unique(owner[owner >= 0]):
                node, mine = nodes[i], owner == i
                if np.any(mine & final):
                    node.final = min(node.final, float(ss[mine & final].min()))
                provisional = ss[mine & ~final]
                node.score = (
                    min(node.final, float(provisional.min())) if len(provisional) else node.final
                )
                rescored += 1
        return rescored

    def track(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The footprint track, oldest first: poses ``(N, 4, 4)`` and scores ``(N,)``."""
        with self._lock:
            if not self._nodes:
                return np.zeros((0, 4, 4)), np.zeros(0)
            poses = np.stack([n.T_world_base for n in self._nodes])
            scores = np.array([n.score for n in self._nodes], dtype=np.float64)
        return poses, scores

    def nodes(self) -> list[SupervisionNode]:
        """A snapshot of the nodes, oldest first."""
        with self._lock:
            return list(self._nodes)

    @property
    def length(self) -> float:
        """Path length of the track, m."""
        poses, _ = self.track()
        if poses.shape[0] < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())

    def __len__(self) -> int:
        with self._lock:
            return len(self._nodes)

    def to_arrays(self) -> dict[str, NDArray[np.float64]]:
        """The nodes and the last timestamp as arrays (mission persistence): ``t`` ``(N,)``,
        ``poses`` ``(N, 4, 4)``, ``scores`` ``(N,)``, ``t_last`` ``(0,)`` or ``(1,)``."""
        with self._lock:
            nodes = list(self._nodes)
            t_last = [] if self._t_last is None else [self._t_last]
        return {
            "t": np.array([n.t for n in nodes], np.float64),
            "poses": np.stack([n.T_world_base for n in nodes]) if nodes else np.zeros((0, 4, 4)),
            "scores": np.array([n.score for n in nodes], np.float64),
            "t_last": np.array(t_last, np.float64),
        }

    def restore_arrays(self, arrays: dict[str, NDArray[np.float64]]) -> None:
        """Replace the content with what :meth:`to_arrays` returned (checked first: on an error
        the graph is unchanged).

        Raises:
            InputError: missing arrays, mismatched lengths, bad poses, scores or times.
        """
        try:
            t, poses, scores = (np.asarray(arrays[k], np.float64) for k in ("t", "poses", "scores"))
            t_last = np.asarray(arrays["t_last"], np.float64).reshape(-1)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed supervision graph state: {exc!r}") from exc
        if not (t.ndim == 1 and poses.shape == (len(t), 4, 4) and scores.shape == t.shape):
            raise InputError(
                f"malformed supervision graph state: t {t.shape}, poses {poses.shape}, "
                f"scores {scores.shape}"
            )
        if len(t) > self.cfg.n_sup or len(t_last) > 1 or not np.all(np.isfinite(t)):
            raise InputError(f"malformed supervision graph state: {len(t)} nodes, t_last {t_last}")
        checked = [_check_score(si) for si in scores]
        nodes = [  # a restored score is final: the samples that made it are gone
            SupervisionNode(float(ti), check_pose(T, "T_world_base").copy(), si, final=si)
            for ti, T, si in zip(t, poses, checked, strict=True)
        ]
        with self._lock:
            self._nodes = deque(nodes, maxlen=self.cfg.n_sup)
            self._t_last = float(t_last[0]) if len(t_last) else None

    def reset(self) -> None:
        """Drop every node and the last timestamp."""
        with self._lock:
            self._nodes.clear()
            self._t_last = None
