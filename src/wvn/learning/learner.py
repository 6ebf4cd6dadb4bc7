"""The online learner: one Adam step per sampled batch, in a background thread (paper III-D).

Each :meth:`Learner.step` asks ``batch_source(batch_size, rng)`` for the segments of
``batch_size`` randomly chosen valid mission nodes (a :class:`Batch`), computes the per-segment
reconstruction loss, fits the confidence statistics on the supervised segments, and takes one Adam
step on ``w_trav L_trav + w_reco L_reco``. With ``learning.dropout`` the step's forward pass drops
inputs and hidden units (a generator of the learner's own, kept in checkpoints), and one more
forward pass without dropout gives the confidence statistics and the threshold, so both describe
the network inference runs. Every ``threshold_update_every`` steps a threshold is read off the
batch (``learning.threshold``: the log-odds midpoint, the paper's ROC at ``fpr``, Youden's J on
that ROC, or Elkan-Noto's half mean positive score) and blended in log-odds with the last one
(``learning.threshold_momentum``).

Objectives (``LearningConfig.objective``, the paper's Study 2):

* ``wvn``: the full method; the threshold is adaptive unless ``threshold = "fixed"``.
* ``trav``: ``w_reco = 0`` and every unsupervised segment regressed to 0 at full weight (the
  paper's "full confidence c = 1" in the label 0; in the ``L_trav`` formula that is a weight
  ``1 - c = 1``, so the loss is given ``c = 0``); the threshold is ``fixed_threshold``; there is no
  confidence model and :meth:`Learner.predict` reports confidence 1.
* ``anomaly``: only the reconstruction is learned (``w_trav = 0``); a segment is traversable where
  its confidence exceeds 0.5, and :class:`Prediction` reports the confidence as traversability.

Threading: the training thread owns the model and the optimiser; every change of the training
state (a step, :meth:`reset`, :meth:`load_state_dict`, :meth:`state_dict`) holds ``_step_lock``.
Inference never takes that lock: after each step the learner publishes an immutable snapshot
(cloned weights, about 150 kB for ``E = 100``; confidence statistics; threshold), swapped in under a
lock held only for the assignment, and :meth:`predict` runs the pure :func:`net_forward` on it, so
it never waits for a step and never sees half-updated weights. Grad mode is thread-local, so the
caller's ``no_grad`` does not leak into training.

Threads: the background thread calls ``torch.set_num_threads(cfg.learning.num_threads)`` (default
1) on itself. With torch's OpenMP backend that setting belongs to the calling thread, so the
caller's threads (backbone, inference) keep theirs. One thread is the right default on a small
machine: on 2 shared cores, a step with two OpenMP threads took 2x (one core busy elsewhere) to
over 10x (loaded machine) as long as with one, as each parallel region waits for its slowest
thread. Steps taken with :meth:`Learner.step` from the caller's thread use the caller's setting.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
import typing
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wvn.config import ThresholdRule, WVNConfig
from wvn.errors import CheckpointError, ConfigError, InputError
from wvn.learning.confidence import (
    ConfidenceGenerator,
    ConfidenceStats,
    confidence_of,
    gate_traversability,
)
from wvn.learning.losses import reconstruction_loss, total_loss
from wvn.learning.model import NetWeights, TraversabilityNet, check_features, net_forward
from wvn.learning.threshold import (
    adaptive_threshold,
    log_odds,
    lower_threshold,
    midpoint_threshold,
    pu_threshold,
    sigmoid,
    youden_threshold,
)

__all__ = [
    "ANOMALY_CONFIDENCE",
    "Batch",
    "BatchSource",
    "Learner",
    "Prediction",
    "StepResult",
]

log = logging.getLogger(__name__)

ANOMALY_CONFIDENCE = 0.5
"""For the ``anomaly`` objective a segment is traversable where its confidence exceeds this."""

STATE_KEYS = (
    "feature_dim",
    "hidden",
    "model",
    "optimizer",
    "confidence",
    "threshold",
    "steps",
    "history",
    "rng",
)
"""Keys of :meth:`Learner.state_dict`."""


@dataclass
class Batch:
    """Segments of the sampled mission nodes, concatenated."""

    features: np.ndarray | Tensor
    """``(N, E)`` float32 segment features."""
    labels: np.ndarray | Tensor
    """``(N,)`` float32 supervision ``y_n``; 0 = unsupervised."""
    held_out: np.ndarray | Tensor | None = None
    """``(N,)`` bool: segments kept out of the update and used only to read the threshold off
    (``learning.calibration_fraction``); ``None``: every segment trains."""
    ignored: np.ndarray | Tensor | None = None
    """``(N,)`` bool: unsupervised segments without weight in ``L_trav`` (ground beyond the
    footprints' reach, ``learning.far_ground``); ``None``: none. Supervised ones always count."""


BatchSource = Callable[[int, np.random.Generator], Batch | None]
"""``(n_nodes, rng) -> Batch``, or ``None`` while there is no valid mission node yet."""


@dataclass(frozen=True)
class StepResult:
    """What one learning step did."""

    step: int
    """Steps taken so far, this one included."""
    loss: float
    """Total loss."""
    trav: float
    """``L_trav``."""
    reco: float
    """``L_reco``."""
    threshold: float
    """Traversability threshold after this step."""
    mu: float | None
    """Fitted ``mu_pos`` (``None`` for the ``trav`` objective)."""
    sigma: float | None
    """Fitted ``sigma_pos``."""
    n_segments: int
    """Segments in the batch."""
    n_positive: int
    """Supervised segments in the batch."""
    batch_s: float
    """Seconds spent in ``batch_source``."""
    step_s: float
    """Seconds of the update itself (forward, backward, Adam, threshold, snapshot)."""


@dataclass(frozen=True)
class Prediction:
    """Per-segment output of :meth:`Learner.predict`."""

    traversability: Tensor
    """``(N,)`` in ``[0, 1]`` (the confidence for the ``anomaly`` objective)."""
    confidence: Tensor
    """``(N,)`` in ``[0, 1]``."""
    traversable: Tensor
    """``(N,)`` bool: ``traversability >= threshold`` (``confidence > 0.5`` for ``anomaly``)."""
    threshold: float
    """Threshold the mask was made with."""
    step: int
    """Learning steps behind the weights used."""


@dataclass(frozen=True)
class _Snapshot:
    weights: NetWeights
    stats: ConfidenceStats | None
    threshold: float
    step: int


def _batch_mask(
    mask: np.ndarray | Tensor | None, n: int, device: torch.device, name: str = "held_out"
) -> Tensor | None:
    """``Batch.<name>`` as an ``(n,)`` bool tensor, ``None`` when absent or empty."""
    if mask is None:
        return None
    m = torch.as_tensor(mask).to(device)
    if m.shape != (n,) or m.dtype != torch.bool:
        raise InputError(
            f"Batch.{name} must be a ({n},) bool array, got {tuple(m.shape)} {m.dtype}"
        )
    return m if bool(m.any()) else None


def _as_float_tensor(x: np.ndarray | Tensor, name: str) -> Tensor:
    try:
        return torch.as_tensor(x, dtype=torch.float32)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise InputError(f"{name} must be a float array, got {type(x).__name__}: {exc}") from exc


class Learner:
    """Trains a :class:`TraversabilityNet` online and serves thread-safe predictions.

    Args:
        cfg: the configuration (``cfg.learning``, ``cfg.confidence``).
        feature_dim: ``E``, channels of the segment features.
        batch_source: ``(n_nodes, rng) -> Batch | None``, called once per step.
        shadow_rules: threshold rules (``learning.threshold`` values other than ``fixed``) also
            read off every threshold update, each blended as the configured one is, never used
            to decide (:attr:`shadow_thresholds`; offline studies compare rules on one
            training). Not saved by :meth:`state_dict`.
    """

    def __init__(
        self,
        cfg: WVNConfig,
        feature_dim: int,
        batch_source: BatchSource,
        shadow_rules: Sequence[str] = (),
    ) -> None:
        lc = cfg.learning
        rules = [r for r in typing.get_args(ThresholdRule) if r != "fixed"]
        if any(r not in rules for r in shadow_rules):
            raise ConfigError(f"shadow_rules must be among {rules}, got {list(shadow_rules)}")
        self.shadow_rules = tuple(shadow_rules)
        if lc.idle_wait_s <= 0 or lc.threshold_update_every < 1 or lc.num_threads < 1:
            raise ConfigError(
                "learning.idle_wait_s must be > 0, learning.threshold_update_every and "
                f"learning.num_threads >= 1, got {lc.idle_wait_s}, {lc.threshold_update_every} "
                f"and {lc.num_threads}"
            )
        mps = cfg.learning.max_steps_per_second
        if mps is not None and mps <= 0:
            raise ConfigError(f"learning.max_steps_per_second must be > 0 or None, got {mps}")
        self.cfg = cfg
        self.feature_dim = int(feature_dim)
        self.device = torch.device(cfg.backbone.device)
        """Where the model lives and predictions are returned (``cfg.backbone.device``)."""
        self._batch_source = batch_source
        self._step_lock = threading.Lock()
        self._snapshot_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._go = threading.Event()
        self._go.set()
        self._paused = False
        self.error: BaseException | None = None
        """The exception that ended the background thread, if one did."""
        self._init_state()

    # --- training state -------------------------------------------------------------------------

    def _init_state(self) -> None:
        lc = self.cfg.learning
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(lc.seed)
            self.model = TraversabilityNet(self.feature_dim, lc.hidden).to(self.device)
        self.optimizer = self._optimizer(self.model)
        self.confidence = ConfidenceGenerator(self.cfg.confidence)
        self._rng = np.random.default_rng(lc.seed)
        self._dropout_rng = torch.Generator(device=self.device).manual_seed(lc.seed)
        self._threshold = self._fixed_threshold()
        self._threshold_updates = 0
        self._shadow = {r: (self._fixed_threshold(), 0) for r in self.shadow_rules}
        self._ema = self._average_of(self.model) if lc.ema > 0 else None
        self._steps = 0
        self._history: deque[float] = deque(maxlen=lc.max_history)
        self._publish()

    def _optimizer(self, model: TraversabilityNet) -> torch.optim.Optimizer:
        """Adam (the paper's), with decoupled weight decay when ``learning.weight_decay > 0``."""
        lc = self.cfg.learning
        if lc.weight_decay > 0:
            return torch.optim.AdamW(model.parameters(), lr=lc.lr, weight_decay=lc.weight_decay)
        return torch.optim.Adam(model.parameters(), lr=lc.lr)

    def _fixed_threshold(self) -> float:
        lc = self.cfg.learning
        return ANOMALY_CONFIDENCE if lc.objective == "anomaly" else lc.fixed_threshold

    @property
    def _adaptive(self) -> bool:
        return self.cfg.learning.objective == "wvn" and self.cfg.learning.threshold != "fixed"

    def _average_of(self, model: TraversabilityNet) -> TraversabilityNet:
        """A copy of ``model`` to hold the moving average of its weights (``learning.ema``)."""
        average = TraversabilityNet(self.feature_dim, self.cfg.learning.hidden).to(self.device)
        average.load_state_dict(model.state_dict())
        return average.requires_grad_(False)

    @torch.no_grad()
    def _update_ema(self) -> None:
        """``ema <- d ema + (1 - d) weights`` after a step (``learning.ema = d > 0``)."""
        if self._ema is None:
            return
        weight = 1.0 - self.cfg.learning.ema
        for avg, p in zip(self._ema.parameters(), self.model.parameters(), strict=True):
            avg.lerp_(p, weight)

    def _publish(self) -> None:
        # inference gets the model's weights, or their moving average
        weights = (self._ema if self._ema is not None else self.model).snapshot()
        snap = _Snapshot(weights, self.confidence.stats, self._threshold, self._steps)
        with self._snapshot_lock:
            self._snapshot = snap

    def _current(self) -> _Snapshot:
        with self._snapshot_lock:
            return self._snapshot

    @property
    def threshold(self) -> float:
        """Traversability threshold used by :meth:`predict`."""
        return self._current().threshold

    @property
    def steps(self) -> int:
        """Learning steps taken."""
        return self._current().step

    @property
    def history(self) -> list[float]:
        """Total loss of the last ``learning.max_history`` steps, oldest first (a copy)."""
        return list(self._history)

    # --- one step -------------------------------------------------------------------------------

    def step(self) -> StepResult | None:
        """One Adam update on ``batch_source(batch_size, rng)``.

        Returns:
            What the step did, or ``None`` when the source has no batch or the batch has no
            supervised segment (no update is made).

        Raises:
            InputError: the batch's shapes or values are malformed.
        """
        with self._step_lock:
            return self._step_locked()

    def _step_locked(self) -> StepResult | None:
        lc = self.cfg.learning
        t0 = time.perf_counter()
        batch = self._batch_source(lc.batch_size, self._rng)
        t1 = time.perf_counter()
        if batch is None:
            return None
        x = _as_float_tensor(batch.features, "Batch.features").to(self.device)
        y = _as_float_tensor(batch.labels, "Batch.labels").to(self.device)
        check_features(x, self.feature_dim)
        if y.shape != (x.shape[0],):
            raise InputError(f"Batch.labels must have shape ({x.shape[0]},), got {tuple(y.shape)}")
        # One reduction instead of an elementwise test: any NaN or inf makes the sum non-finite.
        if not bool(torch.isfinite(x.sum() + y.sum())):
            raise InputError("Batch.features and Batch.labels must be finite, got NaN or inf")
        held_out = _batch_mask(batch.held_out, y.shape[0], self.device)
        ignored = _batch_mask(batch.ignored, y.shape[0], self.device, "ignored")
        calibration = (x[held_out], y[held_out]) if held_out is not None else None
        if held_out is not None:
            x, y = x[~held_out], y[~held_out]
            ignored = ignored[~held_out] if ignored is not None else None
        positive = y != 0
        n_pos = int(positive.sum())
        if n_pos == 0:
            return None

        slowed = positive & (y < lc.slowed_label)
        reconstructed = positive if lc.reconstruct_slowed else positive & ~slowed
        sup_weight = torch.where(slowed, lc.slowed_weight, 1.0) if lc.slowed_weight != 1 else None
        trav, reco = net_forward(x, self.model.weights(), lc.dropout, self._dropout_rng)
        reco_seg = reconstruction_loss(reco, x)
        clean_trav, clean_reco = trav.detach(), reco_seg.detach()
        if lc.dropout > 0:  # statistics and threshold belong to the network inference runs
            with torch.no_grad():
                clean_trav, r = net_forward(x, self.model.weights())
                clean_reco = reconstruction_loss(r, x)
        if lc.objective == "trav":
            # The paper's "c = 1" means full trust in the 0 target: weight 1 - c = 1 in L_trav.
            conf = torch.zeros_like(y)
            w_trav, w_reco = lc.w_trav, 0.0
        else:
            conf = self.confidence.update(clean_reco, reconstructed)
            w_trav = 0.0 if lc.objective == "anomaly" else lc.w_trav
            w_reco = lc.w_reco
        terms = total_loss(
            trav, reco_seg, y, conf, w_trav, w_reco, sup_weight, reconstructed, ignored
        )
        self.optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        self.optimizer.step()
        self._update_ema()

        self._steps += 1
        if self._adaptive and self._steps % lc.threshold_update_every == 0:
            if calibration is not None:
                self._update_threshold(*self._score_calibration(*calibration))
            else:
                if self._ema is not None:  # the threshold belongs to the weights inference uses
                    with torch.no_grad():
                        clean_trav = self._ema(x)[0]
                self._update_threshold(clean_trav, y, conf)
        loss = float(terms.total.detach())
        self._history.append(loss)
        self._publish()
        stats = None if lc.objective == "trav" else self.confidence.stats
        return StepResult(
            step=self._steps,
            loss=loss,
            trav=float(terms.trav.detach()),
            reco=float(terms.reco.detach()),
            threshold=self._threshold,
            mu=stats.mu if stats else None,
            sigma=stats.sigma if stats else None,
            n_segments=int(y.shape[0]),
            n_positive=n_pos,
            batch_s=t1 - t0,
            step_s=time.perf_counter() - t1,
        )

    @torch.no_grad()
    def _score_calibration(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(traversability, labels, confidence)`` of the held-out segments under the weights
        inference uses, without touching the confidence statistics."""
        trav, reco = (self._ema if self._ema is not None else self.model)(x)
        conf = self.confidence(reconstruction_loss(reco, x))
        return trav, y, conf

    def _update_threshold(self, trav: Tensor, labels: Tensor, conf: Tensor) -> None:
        """Read a new threshold off the batch (``learning.threshold``) and blend it in log-odds
        with the last one (``learning.threshold_momentum``); the first one is taken as it is.
        The shadow rules are read and blended the same way."""
        rule = self.cfg.learning.threshold
        self._threshold, self._threshold_updates = self._blended(
            rule, self._threshold, self._threshold_updates, trav, labels, conf
        )
        for r, (old, n) in self._shadow.items():
            self._shadow[r] = self._blended(r, old, n, trav, labels, conf)

    def _blended(
        self, rule: str, old: float, updates: int, trav: Tensor, labels: Tensor, conf: Tensor
    ) -> tuple[float, int]:
        """``rule``'s threshold of the batch blended with ``old`` after ``updates`` updates."""
        lc = self.cfg.learning
        unconfident = lc.midpoint_negatives == "unconfident"
        if rule == "midpoint":
            new = midpoint_threshold(trav, labels, lc.positive_label, conf if unconfident else None)
        elif rule == "youden":
            new = youden_threshold(trav, labels, conf, lc.positive_label)
        elif rule == "pu":
            new = pu_threshold(trav, labels, lc.positive_label, lc.pu_fraction)
        elif rule == "lower":
            new = lower_threshold(
                trav, labels, conf, lc.positive_label, unconfident, lc.pu_fraction
            )
        else:
            new = adaptive_threshold(trav, labels, conf, lc.fpr, lc.positive_label)
        if new is None:
            return old, updates
        m = lc.threshold_momentum if updates > 0 else 0.0
        return sigmoid(m * log_odds(old) + (1.0 - m) * log_odds(new)), updates + 1

    @property
    def shadow_thresholds(self) -> dict[str, float]:
        """The threshold each shadow rule has read so far (before any update: the fixed one)."""
        return {r: t for r, (t, _) in self._shadow.items()}

    # --- inference ------------------------------------------------------------------------------

    def predict(self, features: np.ndarray | Tensor, threshold: float | None = None) -> Prediction:
        """Traversability and confidence of ``(N, E)`` segment features, decided at the learned
        threshold or at ``threshold`` if given (the weights' scores are the same; e.g. the fixed
        threshold of the paper's Tab. III on the weights the adaptive rule trained).

        Safe to call from any thread while training runs: it reads the last published snapshot.
        The tensors are on :attr:`device`.

        Raises:
            InputError: ``features`` is not ``(N, E)``.
        """
        x = _as_float_tensor(features, "features").to(self.device)
        check_features(x, self.feature_dim)
        snap = self._current()
        objective = self.cfg.learning.objective
        with torch.no_grad():
            trav, reco = net_forward(x, snap.weights)
            if objective == "trav":
                conf = torch.ones_like(trav)
            else:
                conf = confidence_of(reconstruction_loss(reco, x), snap.stats, self.cfg.confidence)
        if objective == "anomaly":
            return Prediction(conf, conf, conf > ANOMALY_CONFIDENCE, ANOMALY_CONFIDENCE, snap.step)
        thr = snap.threshold if threshold is None else float(threshold)
        trav = gate_traversability(trav, conf, thr, self.cfg.learning.confidence_gate)
        return Prediction(trav, conf, trav >= thr, thr, snap.step)

    # --- background thread ----------------------------------------------------------------------

    @property
    def running(self) -> bool:
        """The background thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def paused(self) -> bool:
        """Training is paused (the thread, if running, waits)."""
        return self._paused

    def start(self) -> None:
        """Start training in a daemon thread (no-op if it already runs; a paused learner stays
        paused until :meth:`resume`)."""
        if self.running:
            return
        self.error = None
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="wvn-learner", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> bool:
        """Stop the thread and wait up to ``timeout`` s for it; ``True`` once it has ended."""
        self._stop.set()
        self._go.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        ended = thread is None or not thread.is_alive()
        if ended:
            self._thread = None
            if self._paused:
                self._go.clear()
        else:
            log.warning("learner thread did not stop within %.1f s", timeout)
        return ended

    def pause(self) -> None:
        """Pause training; returns once no step is in progress (none starts until resumed)."""
        self._paused = True
        self._go.clear()
        with self._step_lock:
            pass

    def resume(self) -> None:
        """Resume training after :meth:`pause`."""
        self._paused = False
        self._go.set()

    def reset(self) -> None:
        """Back to the freshly constructed state (weights, optimiser, statistics, threshold,
        steps, history, sampling seed); the thread keeps running (or paused) as it was."""
        with self._step_lock:
            self._init_state()

    def _run(self) -> None:
        lc = self.cfg.learning
        period = 1.0 / lc.max_steps_per_second if lc.max_steps_per_second else 0.0
        # Per thread with torch's OpenMP backend: the caller's (backbone's) threads are untouched.
        torch.set_num_threads(lc.num_threads)
        while not self._stop.is_set():
            self._go.wait()
            t0 = time.perf_counter()
            with self._step_lock:
                if self._paused or self._stop.is_set():
                    continue
                try:
                    result = self._step_locked()
                except Exception as exc:  # the thread ends; the cause is kept and logged
                    self.error = exc
                    log.exception("learner step failed; the learning thread stops")
                    return
            if result is None:
                self._stop.wait(lc.idle_wait_s)
            elif period > 0.0:
                self._stop.wait(max(0.0, period - (time.perf_counter() - t0)))

    # --- persistence ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """A consistent copy of the training state (plain values and tensors, loadable with
        ``torch.load(weights_only=True)``)."""
        with self._step_lock:
            return copy.deepcopy(
                {
                    "feature_dim": self.feature_dim,
                    "hidden": list(self.model.hidden_sizes),
                    "model": self.model.state_dict(),
                    "optimizer": self.optimizer.state_dict(),
                    "confidence": self.confidence.state_dict(),
                    "threshold": self._threshold,
                    "steps": self._steps,
                    # one tensor, not a list of floats: cheap to save, hash and check finite
                    "history": torch.tensor(list(self._history), dtype=torch.float64),
                    "threshold_updates": self._threshold_updates,
                    "rng": self._rng.bit_generator.state,
                    "dropout_rng": self._dropout_rng.get_state(),
                    "ema": None if self._ema is None else self._ema.state_dict(),
                }
            )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned.

        Raises:
            CheckpointError: keys are missing, or the state was written for another
                ``feature_dim`` or ``hidden``.
        """
        missing = [k for k in STATE_KEYS if k not in state]
        if missing:
            raise CheckpointError(f"learner state lacks {missing}; has {sorted(state)}")
        if int(state["feature_dim"]) != self.feature_dim:
            raise CheckpointError(
                f"checkpoint was written for feature_dim={state['feature_dim']}, "
                f"this learner has feature_dim={self.feature_dim}"
            )
        if tuple(state["hidden"]) != self.model.hidden_sizes:
            raise CheckpointError(
                f"checkpoint was written for hidden={tuple(state['hidden'])}, "
                f"this learner has hidden={self.model.hidden_sizes}"
            )
        lc = self.cfg.learning
        model = TraversabilityNet(self.feature_dim, lc.hidden).to(self.device)
        optimizer = self._optimizer(model)
        confidence = ConfidenceGenerator(self.cfg.confidence)
        rng = np.random.default_rng()
        dropout_rng = torch.Generator(device=self.device).manual_seed(lc.seed)
        try:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            confidence.load_state_dict(state["confidence"])
            rng.bit_generator.state = state["rng"]
            if state.get("dropout_rng") is not None:  # absent in checkpoints without dropout
                dropout_rng.set_state(state["dropout_rng"])
            threshold = float(state["threshold"])
            steps = int(state["steps"])
            raw = state["history"]
            flat = raw.tolist() if isinstance(raw, Tensor) and raw.ndim == 1 else raw
            values = [float(v) for v in flat]
            history = deque(values, maxlen=lc.max_history)
            updates = int(state.get("threshold_updates", int(steps >= lc.threshold_update_every)))
            ema = None
            if lc.ema > 0:  # a checkpoint written without an average starts one from the model
                ema = self._average_of(model)
                if state.get("ema") is not None:
                    ema.load_state_dict(state["ema"])
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CheckpointError(f"learner state is malformed: {exc}") from exc
        with self._step_lock:
            self.model, self.optimizer, self.confidence = model, optimizer, confidence
            self._ema = ema
            self._rng = rng
            self._dropout_rng = dropout_rng
            self._threshold, self._steps, self._history = threshold, steps, history
            self._threshold_updates = updates
            self._publish()
