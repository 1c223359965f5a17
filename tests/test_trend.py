"""The local linear trend of the pilot stage (gyro_ident/estimator/device/trend.py, (E13)):
exact on a line, the same numbers as filterpy's KalmanFilter with the same model (an
independent implementation), and a reported std that covers the scatter when the blocks
understate their own."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from gyro_ident.estimator.device.trend import Trend, trend_at, trend_update


def test_a_line_is_followed_without_lag() -> None:
    """y = 3e-5 + 2e-9 τ, noise-free, each block with its own slope: from the third
    block on, level, slope and the prediction to any τ are the line's (closed form)."""
    t = None
    for k in range(12):
        tau = 16750.0 * k
        t = trend_update(t, tau, 3e-5 + 2e-9 * tau, 1e-16, 4, (2e-9, (1e-8 / 16750.0) ** 2))
        if k >= 2:  # block 1 sets the slope (the first block's is not taken)
            assert t.x == pytest.approx(3e-5 + 2e-9 * tau, abs=1e-3 * 1e-8)  # 1e-3 std
            assert t.x_dot == pytest.approx(2e-9, rel=1e-6)
    assert t is not None
    v, var, slope, _ = trend_at(t, 16750.0 * 12.5)
    assert v == pytest.approx(3e-5 + 2e-9 * 16750.0 * 12.5, rel=1e-9)
    assert slope == pytest.approx(2e-9, rel=1e-6) and var >= 0.0


def test_without_slopes_the_levels_follow_a_line_and_the_std_covers_the_lag() -> None:
    """The same line without the blocks' slopes: the slope needs evidence, so the level
    at every block is the line's (the surprise widens the prior, (E13)) and what the
    prediction half a block ahead lags by is within 3 of its reported std."""
    t = None
    for k in range(12):
        tau = 16750.0 * k
        t = trend_update(t, tau, 3e-5 + 2e-9 * tau, 1e-16, 4)
        assert t.x == pytest.approx(3e-5 + 2e-9 * tau, abs=1e-3 * 1e-8)  # 1e-3 block std
        if k >= 1:
            ahead = tau + 0.5 * 16750.0
            v, var, _, _ = trend_at(t, ahead)
            assert abs(v - (3e-5 + 2e-9 * ahead)) <= 3.0 * math.sqrt(var), k


def test_matches_filterpy_kalman_filter_with_the_same_model() -> None:
    """From the first slope measured on the trend is a Kalman filter with F = [[1, Δ], [0, 1]],
    Q = qa [[Δ³/3, Δ²/2], [Δ²/2, Δ]], qa = λ² r max(1, λ_ν)/Δ³ (λ = 1/H², λ_ν the mean
    surprise of the last H updates), measuring level and slope (H = I,
    R = diag(r, v)), whose prior variance of a component is widened by ν² − S where its
    innovation lies beyond 4 std: filterpy's, started from the same state and given the
    same widening and λ_ν from its own innovations, gives the same level, slope and
    covariance. The line has a kink at block 20 (the start of a ramp), where the
    widening and the adaptive qa are exercised."""
    rng = np.random.default_rng(7)
    dt, r, h = 100.0, 1e-14, 4
    v = 16.0 * r / dt**2
    k_all = np.arange(40)
    truth_slope = 1e-9 + 3e-8 * (k_all > 20)
    ys = (1e-4 + 1e-9 * dt * k_all + 3e-6 * np.maximum(k_all - 20, 0)
          + rng.normal(0.0, math.sqrt(r), 40))
    ss = truth_slope + rng.normal(0.0, math.sqrt(v), 40)
    t = None
    for k in range(2):  # a random walk until block 1 brings the first slope
        t = trend_update(t, dt * k, float(ys[k]), r, h, (float(ss[k]), v))
    assert t is not None
    # the first slope measured updates the prior slope 0 of variance λ r/Δ² (closed form)
    p11_0 = r / h**2 / dt**2
    assert t.x_dot == pytest.approx(p11_0 / (p11_0 + v) * ss[1], rel=1e-12)
    assert t.p11 == pytest.approx(p11_0 * v / (p11_0 + v), rel=1e-12)
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.x = np.array([t.x, t.x_dot])
    kf.P = np.array([[t.p00, t.p01], [t.p01, t.p11]])
    kf.F = np.array([[1.0, dt], [0.0, 1.0]])
    kf.H = np.eye(2)
    kf.R = np.diag([r, v])
    lam = 1.0 / h**2
    recent: list[float] = list(t.recent)
    r_ref = r
    widened = 0
    for k in range(2, 40):
        lam_nu = float(np.mean(recent[-h:])) if recent else 1.0
        kf.Q = Q_continuous_white_noise(dim=2, dt=dt,
                                        spectral_density=lam**2 * r_ref * max(1.0, lam_nu)
                                        / dt**3)
        t = trend_update(t, dt * k, float(ys[k]), r, h, (float(ss[k]), v))
        kf.predict()
        nu = np.array([ys[k], ss[k]]) - kf.x
        s_diag = np.diag(kf.P) + np.array([r, v])
        recent.append(float(np.mean(nu**2 / s_diag)))
        for i in range(2):
            if nu[i] ** 2 > 16.0 * s_diag[i]:
                kf.P[i, i] += nu[i] ** 2 - s_diag[i]
                widened += 1
        kf.update(np.array([ys[k], ss[k]]))
        assert t.x == pytest.approx(kf.x[0], rel=1e-9)
        assert t.x_dot == pytest.approx(kf.x[1], rel=1e-7, abs=1e-20)
        assert t.p00 == pytest.approx(kf.P[0, 0], rel=1e-7)
        assert t.p11 == pytest.approx(kf.P[1, 1], rel=1e-7)
        assert t.nis == pytest.approx(float(np.mean(recent[-h:])), rel=1e-9)
    assert widened and max(recent) > 100.0  # the kink was a surprise


def test_a_wrong_first_block_is_not_extrapolated() -> None:
    """A segment's first block 50 std off (its start-up), then a constant parameter with
    blocks of the stated std, without and with their own slopes: from the second block on
    the level is within 3 std of the truth and the slope has not taken up the first
    block's error (a two-point slope would predict 50 std off one block later)."""
    rng = np.random.default_rng(3)
    sd, dt = 1e-7, 100.0
    for with_slopes in (False, True):
        t = trend_update(None, 0.0, 1e-3 + 50.0 * sd, sd * sd, 4,
                         (5.0 * sd / dt, (4.0 * sd / dt) ** 2) if with_slopes else None)
        for k in range(1, 12):
            slope = (rng.normal(0.0, 4.0 * sd / dt), (4.0 * sd / dt) ** 2) if with_slopes \
                else None
            t = trend_update(t, dt * k, 1e-3 + rng.normal(0.0, sd), sd * sd, 4, slope)
            v, var, _, _ = trend_at(t, dt * (k + 1))
            assert abs(t.x - 1e-3) <= 3.0 * sd, (with_slopes, k)
            assert abs(v - 1e-3) <= 3.0 * math.sqrt(var), (with_slopes, k)


def test_a_ramp_that_stops_is_not_extrapolated() -> None:
    """A parameter ramping at 200× the blocks' std per block for 10 blocks, then constant,
    each block with its own slope (noise 4 block std per block): within two blocks of the
    stop the prediction half a block ahead is within 3 std of the truth again, and stays."""
    rng = np.random.default_rng(9)
    sd, dt, per_block = 1e-7, 100.0, 2e-5
    slope_sd = 4.0 * sd / dt

    def truth(tau: float) -> float:
        return 1e-3 + per_block * min(tau / dt, 10.0)

    t = None
    for k in range(30):
        tau = dt * k
        s = (per_block / dt if k < 10 else 0.0) + rng.normal(0.0, slope_sd)
        t = trend_update(t, tau, truth(tau) + rng.normal(0.0, sd), sd * sd, 4,
                         (s, slope_sd**2))
        if k >= 12:
            v, var, _, _ = trend_at(t, tau + 0.5 * dt)
            assert abs(v - truth(tau + 0.5 * dt)) <= 3.0 * math.sqrt(var), k


def test_a_change_of_drift_rate_is_taken_up_within_a_few_blocks() -> None:
    """A parameter constant for 8 blocks, then ramping at 770× the blocks' std per block
    (σ2 in bench/realism.py's 40 K ramp), the blocks without their own slopes: 3 blocks
    after the kink the level is within 5 std of the truth and stays there (the surprise
    widens the prior, (E13))."""
    rng = np.random.default_rng(5)
    sd, slope = 5e-8, 3.85e-5
    t = None
    for k in range(40):
        truth = 1e-3 + slope * max(k - 8, 0)
        t = trend_update(t, 100.0 * k, truth + rng.normal(0.0, sd), sd * sd, 4)
        if k >= 8 + 3:
            assert abs(t.x - truth) <= 5.0 * sd, k


def _level_z(matched: bool, seed: int) -> np.ndarray:
    """|level − truth|/std of a trend fed blocks scattered 10× more than they claim."""
    rng = np.random.default_rng(seed)
    t = None
    z = []
    for k in range(400):
        y = 2e-4 + rng.normal(0.0, 1e-7)
        if t is not None and k > 20:
            v, var, _, _ = trend_at(t, float(k), matched=matched)
            z.append(abs(v - 2e-4) / math.sqrt(var))
        t = trend_update(t, float(k), y, 1e-8**2, 4)
    return np.asarray(z)


def test_reported_std_covers_blocks_that_understate_their_noise() -> None:
    """Blocks scattered 10× more than their std claims, without slopes (a random walk):
    the process noise matched to the innovations (E13) widens the filter's own variance
    and the reported std (λ_ν) keeps ≥ 97 % of the predicted levels within 3 std of the
    truth."""
    assert np.mean(_level_z(True, 3) <= 3.0) >= 0.97
    assert np.mean(_level_z(False, 3) <= 3.0) >= 0.9


def test_block_slopes_widen_the_prediction_where_a_ramp_starts() -> None:
    """A parameter constant for 8 blocks, then ramping at 250× the blocks' std per block;
    each block also reports its own slope (the truth's over the block plus noise of its
    stated variance). Predicted half a block ahead, the trend's matched std covers the
    truth (≤ 3 std) in every block when it is given the slopes; without them the
    prediction misses by more than 3 std in the blocks after the start."""
    rng = np.random.default_rng(11)
    sd, per_block, dt = 1e-7, 2.5e-5, 100.0
    slope_sd = 4.0 * sd / dt  # a rate coefficient has ~16× a centre one's variance

    def truth(tau: float) -> float:
        return 1e-3 + per_block * max(tau / dt - 8.0, 0.0)

    def true_slope(k: int) -> float:  # the mean slope over block k (centred on k·dt)
        return per_block / dt * min(max(k - 8.0 + 0.5, 0.0), 1.0)

    with_s: Trend | None = None
    without: Trend | None = None
    z_with, z_without = [], []
    for k in range(30):
        tau = dt * k
        y = truth(tau) + rng.normal(0.0, sd)
        s = true_slope(k) + rng.normal(0.0, slope_sd)
        with_s = trend_update(with_s, tau, y, sd * sd, 4, (s, slope_sd**2))
        without = trend_update(without, tau, y, sd * sd, 4)
        if k < 3:
            continue
        ahead = tau + 0.5 * dt
        for t, out in ((with_s, z_with), (without, z_without)):
            v, var, _, _ = trend_at(t, ahead)
            out.append(abs(v - truth(ahead)) / math.sqrt(var))
    assert max(z_with) <= 3.0, max(z_with)
    assert max(z_without) > 3.0


def test_block_slopes_leave_a_constant_parameter_mostly_alone() -> None:
    """On a constant parameter the block slopes are noise only: half a block ahead the
    std with them (a local linear trend measuring its slope) is about that of the random
    walk without them (median ratio within 0.75–1.4), widened in some blocks (the
    disagreement's noise: mean ratio below 2.5) and never too small (≤ 0.5 % of the
    predictions beyond 3 std, with them or without)."""
    rng = np.random.default_rng(1)
    sd, dt = 1e-7, 100.0
    slope_sd = 4.0 * sd / dt
    with_s: Trend | None = None
    without: Trend | None = None
    ratio, z, z_rw = [], [], []
    for k in range(1000):
        y = 1e-3 + rng.normal(0.0, sd)
        with_s = trend_update(with_s, dt * k, y, sd * sd, 4,
                              (rng.normal(0.0, slope_sd), slope_sd**2))
        without = trend_update(without, dt * k, y, sd * sd, 4)
        if k > 5:
            v, var, _, _ = trend_at(with_s, dt * k + 50.0)
            v_rw, var_rw, _, _ = trend_at(without, dt * k + 50.0)
            ratio.append(math.sqrt(var / var_rw))
            z.append(abs(v - 1e-3) / math.sqrt(var))
            z_rw.append(abs(v_rw - 1e-3) / math.sqrt(var_rw))
    assert 0.75 < float(np.median(ratio)) < 1.4
    assert 1.0 < float(np.mean(ratio)) < 2.5
    assert float(np.mean(np.asarray(z) > 3.0)) <= 0.005
    assert float(np.mean(np.asarray(z_rw) > 3.0)) <= 0.005


def test_the_std_covers_a_long_ramp_that_stops_when_block_slopes_are_noise() -> None:
    """A ramp of 1.5 block std per block for 32 blocks that stops, the blocks' own slopes
    as noisy as the ramp itself (the lock-in bench's pilot 5 c2 away at σ = 2e-5): after
    the stop the trend keeps part of the ramp's slope for several blocks, and the
    predictions between blocks (0.5-1.5 blocks ahead) stay within 3 matched std of the
    truth in ≥ 97 % of the cases (the levels' disagreement with the slope, (E13))."""
    sd, dt = 2e-6, 2500.0
    per_block = 1.5 * sd
    slope_sd = 1.4 * per_block / dt
    z = []
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)

        def truth(tau: float) -> float:
            return 5e-4 + per_block * min(max(tau / dt - 6.0, 0.0), 32.0)

        t: Trend | None = None
        for k in range(60):
            tau = dt * k
            s = (per_block / dt if 6 <= k < 38 else 0.0) + rng.normal(0.0, slope_sd)
            t = trend_update(t, tau, truth(tau) + rng.normal(0.0, sd), sd * sd, 8,
                             (s, slope_sd**2))
            if k >= 38:
                for ahead in (0.5, 1.0, 1.5):
                    v, var, _, _ = trend_at(t, tau + ahead * dt)
                    z.append(abs(v - truth(tau + ahead * dt)) / math.sqrt(var))
    assert float(np.mean(np.asarray(z) > 3.0)) <= 0.03, float(np.mean(np.asarray(z) > 3.0))


def test_one_start_up_block_is_not_read_as_a_drift() -> None:
    """A constant parameter whose first block is 20 std off (a segment's start-up): the
    widening takes the level step, and the drift evidence is the typical (median)
    innovation of the last blocks, not their mean, so the blocks after it are averaged
    (the trend's std 3 blocks on is below one block's) instead of followed one by one."""
    rng = np.random.default_rng(4)
    sd, dt = 1e-7, 100.0
    t = trend_update(None, 0.0, 1e-3 + 20.0 * sd, sd * sd, 8)
    for k in range(1, 5):
        t = trend_update(t, dt * k, 1e-3 + rng.normal(0.0, sd), sd * sd, 8)
    assert math.sqrt(t.p00) < 0.8 * sd
    assert abs(t.x - 1e-3) < 3.0 * math.sqrt(t.p00)


def test_a_doubted_slope_is_moved_by_the_level() -> None:
    """A block that holds a change of slope it cannot measure (``slope_doubt``): the
    update is filterpy's KalmanFilter measuring the level alone (H = [1, 0]) from the
    slope's prior variance widened by ẋ², and the level's innovation moves the slope
    (a ramp that stopped: the level below the line) further than without the doubt."""
    dt, r, h = 100.0, 1e-14, 4
    v = 1e-20  # slopes measured to 1 % of the ramp's
    t = None
    for k in range(30):  # a ramp of 1e-8 per τ, its slope measured
        t = trend_update(t, dt * k, 1e-4 + 1e-8 * dt * k, r, h, (1e-8, v))
    assert t is not None and t.x_dot == pytest.approx(1e-8, rel=0.05)
    y = t.x + 0.3e-8 * dt  # the next level: the ramp slowed in the block
    doubted = trend_update(t, dt * 30, y, r, h, None, slope_doubt=True)
    plain = trend_update(t, dt * 30, y, r, h, None)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([t.x, t.x_dot])
    kf.P = np.array([[t.p00, t.p01], [t.p01, t.p11 + t.x_dot**2]])
    kf.F = np.array([[1.0, dt], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[r]])
    kf.Q = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=(1.0 / h**2) ** 2 * r
                                    * max(1.0, t.nis) / dt**3)
    kf.predict()
    s = kf.P[0, 0] + r
    nu = y - kf.x[0]
    if nu * nu > 16.0 * s:  # the 4-std widening of the level's prior
        kf.P[0, 0] += nu * nu - s
    kf.update(np.array([y]))
    assert doubted.x == pytest.approx(kf.x[0], rel=1e-9)
    assert doubted.x_dot == pytest.approx(kf.x[1], rel=1e-7)
    assert doubted.p11 == pytest.approx(kf.P[1, 1], rel=1e-7)
    assert doubted.x_dot < plain.x_dot < t.x_dot
