"""Traversability score from velocity tracking (paper III-B, Eq. 1-2).

The robot's measured planar velocity is compared with the commanded one (Eq. 1); the noisy error is
smoothed by a 1-D Kalman filter and stretched to ``[0, 1]`` by a decreasing sigmoid (Eq. 2). Good
tracking scores close to 1, failing to follow the command (stuck, slipping) close to 0.

Example:
    >>> import numpy as np
    >>> from wvn.config import ScoreConfig
    >>> scorer = TraversabilityScorer(ScoreConfig())
    >>> round(scorer.update(0.0, np.array([0.5, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])), 3)
    0.993
"""

from __future__ import annotations

import threading
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from wvn.config import ScoreConfig
from wvn.errors import InputError
from wvn.geometry import check_vector

__all__ = [
    "FixedLagSmoother",
    "KalmanFilter1D",
    "TraversabilityScorer",
    "traversability_from_error",
    "velocity_error",
]

_FIRST_DT = 0.1
"""Time step assumed for the very first update (the reference filter's 10 Hz period), s."""
_DT_RANGE = (1e-3, 1.0)
"""Clamp of the time step between updates, s: repeated stamps still count a little, long gaps
do not blow the state variance up."""


def velocity_error(v_cmd_xy: ArrayLike, v_meas_xy: ArrayLike) -> NDArray[np.float64]:
    """Mean squared planar velocity error, Eq. 1: ``((cx - mx)^2 + (cy - my)^2) / 2``.

    Args:
        v_cmd_xy: ``(..., 2)`` commanded (vx, vy), m/s.
        v_meas_xy: ``(..., 2)`` measured (vx, vy), m/s, broadcastable against ``v_cmd_xy``.

    Returns:
        ``(...)`` error in m^2/s^2.

    Raises:
        InputError: the last axis is not of size 2.
    """
    cmd = np.asarray(v_cmd_xy, dtype=np.float64)
    meas = np.asarray(v_meas_xy, dtype=np.float64)
    if cmd.shape[-1:] != (2,) or meas.shape[-1:] != (2,):
        raise InputError(
            f"velocities must have shape (..., 2) (vx, vy), got {cmd.shape} and {meas.shape}"
        )
    return np.asarray(0.5 * np.sum((cmd - meas) ** 2, axis=-1))


def traversability_from_error(v_error: ArrayLike, k: float, v_thr: float) -> NDArray[np.float64]:
    """Eq. 2: ``sigmoid(-k (v_error - v_thr))``, elementwise, in ``[0, 1]`` (0.5 at ``v_thr``).

    Args:
        v_error: ``(...)`` (smoothed) velocity error, m^2/s^2.
        k: steepness, > 0.
        v_thr: midpoint, m^2/s^2.
    """
    x = -k * (np.asarray(v_error, dtype=np.float64) - v_thr)
    # tanh form: no overflow warnings for large |x|, unlike 1 / (1 + exp(-x)).
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * x)))


def _number(value: object) -> float:
    """``value`` as a float; :class:`TypeError` unless it is a real number (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"expected a number, got {type(value).__name__} {value!r}")
    return float(value)


class KalmanFilter1D:
    """Scalar Kalman filter with a random-walk state model (identity process and measurement).

    Attributes:
        x: state estimate.
        P: state variance.
    """

    def __init__(self, x0: float = 0.0, P0: float = 1.0) -> None:
        if not (np.isfinite(x0) and np.isfinite(P0) and P0 >= 0.0):
            raise InputError(f"Kalman filter needs a finite x0 and P0 >= 0, got x0={x0}, P0={P0}")
        self._x0, self._P0 = float(x0), float(P0)
        self.x = self._x0
        self.P = self._P0

    def predict(self, process_noise: float) -> None:
        """Random-walk prediction: the state stays, its variance grows by ``process_noise``."""
        self.P += process_noise

    def update(self, z: float, measurement_noise: float) -> float:
        """Correct with measurement ``z`` of variance ``measurement_noise``; returns the state."""
        gain = self.P / (self.P + measurement_noise)
        self.x += gain * (z - self.x)
        self.P *= 1.0 - gain
        return self.x

    def reset(self) -> None:
        """Back to the initial state and variance."""
        self.x, self.P = self._x0, self._P0


class FixedLagSmoother:
    """Rauch-Tung-Striebel smoothing of the scorer's random-walk Kalman filter, in hindsight.

    The causal filter lags the ground by about its time constant: after a patch of mud the score
    stays low for ~1 s of good ground, and before the next one it is still high on the mud's
    edge. Footprints are labelled after the robot has walked on, so the score of a sample can use
    the samples after it. :meth:`push` buffers each filtered sample in O(1); :meth:`smooth` runs
    the backward pass over the buffer and hands back every buffered sample's smoothed error,
    the ones at least ``lag`` seconds older than the newest marked final (they leave the buffer;
    the others are revised by later calls).

    Thread-safe: one lock guards the buffer.

    Args:
        lag: seconds of later proprioception a sample's smoothed value waits for, > 0.
    """

    def __init__(self, lag: float) -> None:
        if not (np.isfinite(lag) and lag > 0.0):
            raise InputError(f"smoother lag must be a finite number of seconds > 0, got {lag}")
        self.lag = float(lag)
        self._buf: deque[tuple[float, float, float, float]] = deque()  # t, x, P, P_prior
        self._lock = threading.Lock()

    def push(self, t: float, x: float, P: float, P_prior: float) -> None:
        """Buffer one filtered sample: time, posterior state and variance, and the variance of
        the prediction it was corrected from (``P_prior >= P``)."""
        with self._lock:
            self._buf.append((float(t), float(x), float(P), float(P_prior)))

    @property
    def span(self) -> float:
        """Seconds between the oldest and the newest buffered sample."""
        with self._lock:
            return self._buf[-1][0] - self._buf[0][0] if self._buf else 0.0

    def smooth(self) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
        """The backward pass over the buffer.

        Returns:
            ``(t, x_smoothed, n_final)``: times and smoothed errors of every buffered sample,
            oldest first; the first ``n_final`` are final and were dropped from the buffer.
        """
        with self._lock:
            if not self._buf:
                return np.zeros(0), np.zeros(0), 0
            t, x, P, P_prior = (np.array(a, np.float64) for a in zip(*self._buf, strict=True))
            xs = x.copy()
            # gain C_k = P_k|k / P_k+1|k; the random walk predicts x_k+1|k = x_k|k
            gain = P[:-1] / np.maximum(P_prior[1:], np.finfo(np.float64).tiny)
            for k in range(len(xs) - 2, -1, -1):
                xs[k] = x[k] + gain[k] * (xs[k + 1] - x[k])
            n_final = int(np.searchsorted(t, t[-1] - self.lag, side="left"))
            for _ in range(n_final):
                self._buf.popleft()
        return t, xs, n_final

    def clear(self) -> None:
        """Drop the buffer."""
        with self._lock:
            self._buf.clear()


class TraversabilityScorer:
    """Velocity error -> Kalman filter -> sigmoid, fed one proprioceptive sample at a time.

    The filter noises are densities (see :class:`~wvn.config.ScoreConfig`): with a time step ``dt``
    since the last sample, the prediction adds ``q * dt`` and the measurement has variance
    ``r / dt``, so the smoothing is the same whatever the sample rate.

    Attributes:
        score: the last score in ``[0, 1]`` (that of a zero error before the first update).
        error: the smoothed velocity error, m^2/s^2.
        raw_error: the last unsmoothed Eq. 1 error.
    """

    def __init__(self, cfg: ScoreConfig) -> None:
        self.cfg = cfg
        self._kf = KalmanFilter1D(0.0, cfg.kf_initial_variance)
        self.smoother = FixedLagSmoother(cfg.smoother_lag) if cfg.smoother_lag > 0.0 else None
        self._t_last: float | None = None
        self.raw_error = 0.0
        self.score = self._score(0.0)

    @property
    def error(self) -> float:
        return self._kf.x

    def _score(self, error: float) -> float:
        return float(traversability_from_error(error, self.cfg.k, self.cfg.v_thr))

    def _informative(self, cmd: NDArray[np.float64], meas: NDArray[np.float64]) -> bool:
        """Whether the commanded or the measured planar speed reaches ``score.min_speed``."""
        v_min = self.cfg.min_speed
        return v_min == 0.0 or max(np.hypot(*cmd[:2]), np.hypot(*meas[:2])) >= v_min

    def update(self, t: float, v_cmd: ArrayLike, v_meas: ArrayLike) -> float:
        """Feed one commanded/measured twist pair; returns the traversability score in ``[0, 1]``.

        Args:
            t: time of the sample, s; must not be older than the previous one.
            v_cmd: ``(3,)`` commanded twist in the base frame (vx, vy, wz); only vx, vy are used.
            v_meas: ``(3,)`` measured twist in the base frame (vx, vy, wz).

        A sample under ``score.min_speed`` (commanded and measured) only advances the clock.

        Raises:
            InputError: non-finite or wrongly shaped twist, an error that overflows, non-finite
                time, or time going backwards. The filter state is left as it was.
        """
        cmd = check_vector(v_cmd, 3, "v_cmd")
        meas = check_vector(v_meas, 3, "v_meas")
        tf = float(t)
        if not np.isfinite(tf):
            raise InputError(f"timestamp must be finite, got {t}")
        if self._t_last is not None and tf < self._t_last:
            raise InputError(
                f"timestamp went backwards: got t={tf}, older than the last sample t={self._t_last}"
            )
        dt = _FIRST_DT if self._t_last is None else float(np.clip(tf - self._t_last, *_DT_RANGE))
        with np.errstate(over="ignore"):
            e = float(velocity_error(cmd[:2], meas[:2]))
        if not np.isfinite(e):
            raise InputError(
                f"velocity error of v_cmd {cmd.tolist()} and v_meas {meas.tolist()} overflows; "
                "the filter was not updated"
            )
        if not self._informative(cmd, meas):
            self._t_last = tf
            return self.score
        x, P = self._kf.x, self._kf.P
        self._kf.predict(self.cfg.kf_process_noise * dt)
        P_prior = self._kf.P
        self._kf.update(e, self.cfg.kf_measurement_noise / dt)
        if not (np.isfinite(self._kf.x) and np.isfinite(self._kf.P)):  # never keep a NaN state
            self._kf.x, self._kf.P = x, P
            raise InputError(f"velocity error {e} makes the filter non-finite; it was not updated")
        if self.smoother is not None:
            self.smoother.push(tf, self._kf.x, self._kf.P, P_prior)
        self._t_last = tf
        self.raw_error = e
        self.score = self._score(self._kf.x)
        return self.score

    def smoothed_scores(self) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
        """Scores of the samples buffered by the fixed-lag smoother (``score.smoother_lag``),
        in hindsight: ``(t, score, n_final)`` as :meth:`FixedLagSmoother.smooth`; empty arrays
        when smoothing is off."""
        if self.smoother is None:
            return np.zeros(0), np.zeros(0), 0
        t, x, n_final = self.smoother.smooth()
        return t, traversability_from_error(x, self.cfg.k, self.cfg.v_thr), n_final

    def state(self) -> dict[str, float | None]:
        """The filter state as plain numbers (mission persistence)."""
        return {
            "x": self._kf.x,
            "P": self._kf.P,
            "t_last": self._t_last,
            "raw_error": self.raw_error,
            "score": self.score,
        }

    def restore(self, state: dict[str, float | None]) -> None:
        """Take back what :meth:`state` returned.

        Raises:
            InputError: a value is missing or not finite (the scorer is unchanged then).
        """
        try:
            x, P, raw, score = (_number(state[k]) for k in ("x", "P", "raw_error", "score"))
            t = None if state["t_last"] is None else _number(state["t_last"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed traversability scorer state: {exc!r}") from exc
        finite = all(np.isfinite(v) for v in (x, P, raw, score, 0.0 if t is None else t))
        if not (finite and P >= 0.0 and 0.0 <= score <= 1.0):
            raise InputError(f"traversability scorer state is not finite or out of range: {state}")
        self._kf.x, self._kf.P, self._t_last = x, P, t
        self.raw_error, self.score = raw, score

    def reset(self) -> None:
        """Forget the filter state, the smoother's buffer and the last timestamp."""
        self._kf.reset()
        if self.smoother is not None:
            self.smoother.clear()
        self._t_last = None
        self.raw_error = 0.0
        self.score = self._score(0.0)
