"""Kalman refinement: step (re-initialised, not smeared), ramp, measurement noise."""

from __future__ import annotations

import numpy as np

from gyro_ident.estimator.demodulation.kalman import KalmanConfig, kalman_init, kalman_step

# the filter's own behaviour, without the systematic floor on R (tested separately)
CFG = KalmanConfig(r_floor_rel=0.0)


def _run(z, r, period=100.0):
    st = kalman_init(float(z[0]), r, 0.0, CFG, period)
    xs, resets = [float(st.x[0])], []
    for k in range(1, z.size):
        st, jumped = kalman_step(st, float(z[k]), r, k * period, CFG)
        xs.append(float(st.x[0]))
        resets.append(jumped)
    return np.array(xs), np.array(resets), st


def test_step_is_reinitialised_not_smeared():
    rng = np.random.default_rng(3)
    sd = 1e-9
    z = np.where(np.arange(200) < 100, 8e-4, 9e-4) + sd * rng.standard_normal(200)
    xs, resets, _ = _run(z, sd**2)
    assert resets.sum() == 1  # exactly one jump detected
    # no estimate between the levels: every output is within 20 sd of 8e-4 or 9e-4
    near = np.minimum(np.abs(xs - 8e-4), np.abs(xs - 9e-4))
    assert np.max(near) < 20 * sd
    assert abs(xs[-1] - 9e-4) < 3 * sd


def test_ramp_is_tracked_without_lag():
    rng = np.random.default_rng(4)
    sd = 1e-9
    k = np.arange(300)
    truth = 8e-4 + 2e-10 * k
    xs, resets, st = _run(truth + sd * rng.standard_normal(k.size), sd**2)
    assert not resets.any()
    assert np.max(np.abs(xs[100:] - truth[100:])) < 3 * sd
    assert abs(st.x[1] * 100.0 - 2e-10) < 2e-11  # rate of change per step


def test_std_shrinks_below_measurement_noise():
    rng = np.random.default_rng(5)
    sd = 1e-8
    z = 8e-4 + sd * rng.standard_normal(400)
    xs, _, st = _run(z, sd**2)
    assert np.sqrt(st.cov[0, 0]) < 0.6 * sd
    assert np.std(xs[200:] - 8e-4) < 0.6 * sd


def test_steps_equal_filterpy_kalman_filter():
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(9)
    sd, period = 1e-8, 100.0
    z = 8e-4 + sd * rng.standard_normal(50)
    st = kalman_init(float(z[0]), sd**2, 0.0, CFG, period)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = st.x.copy()
    kf.P = st.cov.copy()
    kf.F = np.array([[1.0, period], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[sd**2]])
    kf.Q = Q_continuous_white_noise(dim=2, dt=period,
                                    spectral_density=CFG.tracking_index * sd**2 / period**3)
    for k in range(1, z.size):
        st, jumped = kalman_step(st, float(z[k]), sd**2, k * period, CFG)
        kf.predict()
        kf.update(z[k])
        assert not jumped
        np.testing.assert_allclose(st.x, kf.x, rtol=1e-12, atol=1e-22)
        np.testing.assert_allclose(st.cov, kf.P, rtol=1e-9, atol=1e-40)


def test_std_never_below_the_methods_own_accuracy():
    """Noise-free input: R is floored at (r_floor_rel·ωz)², so the published std does not
    claim more than the identification delivers (bench/accuracy.py: ≤ 1.7e-5 relative)."""
    cfg = KalmanConfig.model_validate({})
    z = np.full(400, 8e-4)
    st = kalman_init(float(z[0]), 0.0, 0.0, cfg, 100.0)
    for k in range(1, z.size):
        st, _ = kalman_step(st, float(z[k]), 0.0, k * 100.0, cfg)
    std = float(np.sqrt(st.cov[0, 0]))
    floor = cfg.r_floor_rel * 8e-4
    # the filter averages the floor down by at most its effective memory (λ = 1e-3:
    # a few tens of blocks), never to the rounding level of a noise-free input
    assert floor / 20 < std < floor
