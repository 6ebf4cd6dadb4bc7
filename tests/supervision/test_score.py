"""Traversability score (paper III-B): Eq. 1, the 1-D Kalman filter, Eq. 2, and real ANYmal data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wvn.config import ScoreConfig
from wvn.errors import InputError
from wvn.supervision.score import (
    KalmanFilter1D,
    TraversabilityScorer,
    traversability_from_error,
    velocity_error,
)


def test_velocity_error_eq1_known_numbers() -> None:
    # ((1.0 - 0.4)^2 + (0.0 - 0.2)^2) / 2 = (0.36 + 0.04) / 2 = 0.2
    assert velocity_error(np.array([1.0, 0.0]), np.array([0.4, 0.2])) == pytest.approx(0.2)
    batch = velocity_error(np.array([[0.0, 0.0], [0.5, -0.5]]), np.array([[0.0, 0.0], [0.0, 0.5]]))
    np.testing.assert_allclose(batch, [0.0, (0.25 + 1.0) / 2])


def test_velocity_error_rejects_wrong_shape() -> None:
    with pytest.raises(InputError, match=r"shape \(\.\.\., 2\)"):
        velocity_error(np.zeros(3), np.zeros(3))


def test_sigmoid_midpoint_and_monotone() -> None:
    k, v_thr = 20.0, 0.25
    assert float(traversability_from_error(v_thr, k, v_thr)) == pytest.approx(0.5)
    errors = np.array([0.0, 0.1, 0.25, 0.4, 1.0])
    tau = traversability_from_error(errors, k, v_thr)
    assert np.all(np.diff(tau) < 0)
    assert tau[0] == pytest.approx(1.0 / (1.0 + np.exp(-k * v_thr)))
    # no overflow for huge arguments
    assert float(traversability_from_error(1e6, k, v_thr)) == 0.0


def test_kalman_converges_to_constant() -> None:
    kf = KalmanFilter1D(0.0, 1.0)
    for _ in range(200):
        kf.predict(1e-3)
        kf.update(0.7, 0.5)
    assert kf.x == pytest.approx(0.7, abs=1e-3)
    assert kf.P < 0.1


def test_kalman_smooths_noise() -> None:
    rng = np.random.default_rng(0)
    z = 0.3 + rng.normal(0.0, 0.2, size=4000)
    kf = KalmanFilter1D(0.3, 0.01)
    out = np.empty_like(z)
    for i, zi in enumerate(z):
        kf.predict(1e-4)
        out[i] = kf.update(float(zi), 0.04)
    steady = out[500:]
    assert abs(steady.mean() - 0.3) < 0.02
    assert steady.var() < 0.05 * z.var()


def test_scorer_is_rate_invariant() -> None:
    """The same step in error gives the same smoothed response at 10 Hz and at 400 Hz."""
    cfg = ScoreConfig()
    responses = []
    for rate in (10.0, 400.0):
        s = TraversabilityScorer(cfg)
        t = np.arange(0.0, 3.0, 1.0 / rate)
        for ti in t:
            s.update(ti, [0.9, 0.0, 0.0], [0.9 if ti < 1.0 else 0.0, 0.0, 0.0])
            if abs(ti - 2.0) < 0.5 / rate:
                responses.append(s.error)
    # 1 s after a step to 0.405 m^2/s^2 both filters sit at the same fraction of it
    assert responses[0] == pytest.approx(responses[1], rel=0.15)
    assert 0.1 < responses[0] < 0.405


def test_scorer_bad_input_keeps_state() -> None:
    s = TraversabilityScorer(ScoreConfig())
    for i in range(20):
        s.update(0.125 * i, [0.5, 0.0, 0.0], [0.1, 0.0, 0.0])
    before = (s.error, s.score, s._kf.P)
    with pytest.raises(InputError, match="v_meas contains NaN"):
        s.update(2.5, [0.5, 0.0, 0.0], [np.nan, 0.0, 0.0])
    with pytest.raises(InputError, match="v_cmd contains NaN or infinite"):
        s.update(2.5, [np.inf, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="timestamp went backwards"):
        s.update(1.0, [0.5, 0.0, 0.0], [0.5, 0.0, 0.0])
    with pytest.raises(InputError, match="v_cmd must have 3 values"):
        s.update(2.5, [0.5, 0.0], [0.5, 0.0, 0.0])
    assert (s.error, s.score, s._kf.P) == before
    s.update(2.375, [0.5, 0.0, 0.0], [0.5, 0.0, 0.0])  # an equal timestamp is fine
    s.reset()
    assert s.error == 0.0
    assert s.score == pytest.approx(float(traversability_from_error(0.0, 20, 0.25)))


def _read_twists(path: Path) -> tuple[np.ndarray, np.ndarray]:
    header = path.read_text().splitlines()[0].lstrip("#").split(",")
    cols = [h.split()[0] for h in header]
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    t = data[:, cols.index("sec")] + 1e-9 * data[:, cols.index("nsec")]
    v = data[:, [cols.index("vx"), cols.index("vy"), cols.index("wz")]]
    return t, v


@pytest.mark.shared_data
def test_real_anymal_twists(shared_data: Path) -> None:
    """46 s of ANYmal C: tracking for 4-8 s (score high), stuck against -0.9 m/s for 20-27 s
    (measured ~0.1 m/s: score low), standing still 38-43 s (the paper's filter: score high again;
    with ``min_speed``, the default, standing says nothing and the score stays where it was)."""
    assets = shared_data / "wvn_assets"
    t_meas, v_meas = _read_twists(assets / "twist_measurements__current_robot_twist_short.csv")
    t_cmd, v_cmd = _read_twists(assets / "twist_measurements__desired_robot_twist_short.csv")
    # zero-order hold of the latest command, as an online node would see it
    idx = np.clip(np.searchsorted(t_cmd, t_meas, side="right") - 1, 0, None)
    scorer = TraversabilityScorer(ScoreConfig(min_speed=0.0))
    gated = TraversabilityScorer(ScoreConfig())
    scores = np.empty(len(t_meas))
    smoothed = np.empty(len(t_meas))
    held = np.empty(len(t_meas))
    for i in range(len(t_meas)):
        scores[i] = scorer.update(t_meas[i], v_cmd[idx[i]], v_meas[i])
        smoothed[i] = scorer.error
        held[i] = gated.update(t_meas[i], v_cmd[idx[i]], v_meas[i])
    raw = velocity_error(v_cmd[idx, :2], v_meas[:, :2])
    rel = t_meas - t_cmd[0]

    def window(a: float, b: float) -> np.ndarray:
        return (rel >= a) & (rel < b)

    tracking, stuck, standing = window(4, 8), window(20, 27), window(38, 43)
    assert np.all(np.abs(v_cmd[idx[stuck], 0] + 0.9) < 0.05)  # the command is there...
    assert np.abs(v_meas[stuck, 0]).mean() < 0.2  # ...but the robot barely moves
    assert scores[tracking].min() > 0.95
    assert scores[stuck].mean() < 0.2
    assert scores[standing].mean() > 0.95
    assert np.all(scores >= 0.0) and np.all(scores <= 1.0)
    # min_speed: the same while moving; standing keeps one value, that of the last motion
    assert held[tracking].min() > 0.95 and held[stuck].mean() < 0.2
    assert np.ptp(held[standing]) == 0.0
    cmd_speed = np.hypot(*v_cmd[idx, :2].T)
    moving = (np.maximum(cmd_speed, np.hypot(*v_meas[:, :2].T)) >= 0.1) & (rel < 38)
    assert held[standing][0] == held[np.flatnonzero(moving)[-1]]
    # the filter smooths: far less variance than the raw Eq. 1 error while stuck
    assert smoothed[stuck].var() < 0.1 * raw[stuck].var()


def _drive(
    scorer: TraversabilityScorer, times: np.ndarray, stuck: tuple[float, float]
) -> np.ndarray:
    """Command 0.8 m/s throughout; the robot stands still inside ``stuck``. Filtered scores."""
    out = []
    for t in times:
        v = 0.0 if stuck[0] <= t < stuck[1] else 0.8
        out.append(scorer.update(float(t), [0.8, 0.0, 0.0], [v, 0.0, 0.0]))
    return np.array(out)


def test_fixed_lag_smoother_is_the_least_squares_solution_of_the_random_walk() -> None:
    # The RTS pass must give the posterior means of the whole linear-Gaussian model, which an
    # independent dense solve of its normal equations gives too.
    cfg = ScoreConfig(smoother_lag=100.0)
    scorer = TraversabilityScorer(cfg)
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.01, 0.05, 120))
    meas = rng.uniform(0.0, 1.0, (120, 3))
    for t, m in zip(times, meas, strict=True):
        scorer.update(float(t), [0.8, 0.0, 0.0], m)
    t_s, _, n_final = scorer.smoothed_scores()
    assert n_final == 0 and np.array_equal(t_s, times)
    assert scorer.smoother is not None
    _, xs, _ = scorer.smoother.smooth()  # nothing was final, so the buffer is whole
    z = velocity_error(np.array([[0.8, 0.0]]), meas[:, :2])
    dt = np.diff(np.concatenate([[times[0] - 0.1], times]))  # the first step is 0.1 s
    n = len(times)
    H = np.zeros((n, n))
    b = np.zeros(n)
    H[0, 0] += 1.0 / (cfg.kf_initial_variance + cfg.kf_process_noise * dt[0])
    for k in range(1, n):
        w = 1.0 / (cfg.kf_process_noise * dt[k])
        H[k, k] += w
        H[k - 1, k - 1] += w
        H[k, k - 1] -= w
        H[k - 1, k] -= w
    w_meas = dt / cfg.kf_measurement_noise
    H[np.arange(n), np.arange(n)] += w_meas
    b += w_meas * z
    np.testing.assert_allclose(xs, np.linalg.solve(H, b), atol=1e-10)


def test_fixed_lag_smoother_puts_a_stall_back_where_it_happened() -> None:
    times = np.arange(0.0, 12.0, 0.02)
    causal = _drive(TraversabilityScorer(ScoreConfig()), times, (4.0, 8.0))
    scorer = TraversabilityScorer(ScoreConfig(smoother_lag=20.0))
    assert np.array_equal(_drive(scorer, times, (4.0, 8.0)), causal)  # the live score is causal
    t, smoothed, _ = scorer.smoothed_scores()
    # the causal filter is lowest when the stall ends; in hindsight, in the middle of it
    assert 7.9 <= times[np.argmin(causal)] <= 8.1
    assert 5.8 <= t[np.argmin(smoothed)] <= 6.2
    stall, after = (times >= 4.0) & (times < 8.0), (times >= 8.0) & (times < 9.0)
    assert causal[after].mean() < 0.75  # the causal lag paints the good ground after it
    assert smoothed[after].mean() > 0.9
    assert smoothed[stall].mean() < 0.6


def test_fixed_lag_smoother_finalises_samples_older_than_the_lag() -> None:
    scorer = TraversabilityScorer(ScoreConfig(smoother_lag=0.5))
    assert scorer.smoother is not None
    for t in np.arange(0.0, 2.0, 0.1):
        scorer.update(float(t), [0.5, 0.0, 0.0], [0.5, 0.0, 0.0])
    t1, s1, n1 = scorer.smoothed_scores()
    assert n1 == int(np.sum(t1 < t1[-1] - 0.5)) and n1 > 0
    t2, _, n2 = scorer.smoothed_scores()  # the final ones left the buffer
    assert np.array_equal(t2, t1[n1:]) and n2 == 0
    assert np.all((s1 >= 0.0) & (s1 <= 1.0))
    scorer.reset()
    assert scorer.smoother.span == 0.0


def test_smoothing_off_by_default_and_bad_lags_rejected() -> None:
    assert TraversabilityScorer(ScoreConfig()).smoother is None
    assert TraversabilityScorer(ScoreConfig()).smoothed_scores()[2] == 0
    from wvn.errors import ConfigError

    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="smoother_lag"):
            ScoreConfig(smoother_lag=bad)


def _feed(
    scorer: TraversabilityScorer, t0: float, n: int, cmd: list[float], meas: list[float]
) -> float:
    for i in range(n):
        scorer.update(t0 + 0.02 * (i + 1), cmd, meas)
    return t0 + 0.02 * n


@pytest.mark.parametrize("hold", [[0.0, 0.0, 0.0], [0.0, 0.0, 0.6]])
def test_min_speed_keeps_a_stall_through_standing_and_turning(hold: list[float]) -> None:
    """Stuck in mud (1 m/s commanded, 0.05 measured), then told to stand or to turn on the spot:
    the paper's filter scores the perfect tracking of that as traversable, with ``min_speed``
    the stall's low score is kept."""
    paper = TraversabilityScorer(ScoreConfig(min_speed=0.0))
    gated = TraversabilityScorer(ScoreConfig())  # the default min_speed, 0.1 m/s
    for s in (paper, gated):
        t = _feed(s, 0.0, 200, [1.0, 0.0, 0.0], [0.05, 0.0, 0.0])
        assert s.score < 0.05
        stuck = s.score
        _feed(s, t, 200, hold, [0.0, 0.0, hold[2]])
    assert paper.score > 0.95
    assert gated.score == pytest.approx(stuck)


def test_min_speed_still_sees_motion_nobody_commanded() -> None:
    """Sliding at 1 m/s while told to stand is informative (the ground gives way): it updates."""
    s = TraversabilityScorer(ScoreConfig(min_speed=0.1))
    _feed(s, 0.0, 200, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert s.score < 0.2
    with pytest.raises(InputError, match="v_cmd"):  # bad input is refused whatever the speed
        s.update(10.0, [float("nan"), 0.0, 0.0], [0.0, 0.0, 0.0])


def test_min_speed_rejects_bad_values() -> None:
    from wvn.errors import ConfigError

    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="min_speed"):
            ScoreConfig(min_speed=bad)
