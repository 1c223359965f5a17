"""Lock-in demodulation: closed-form sinusoids, chunking invariance, group delay."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gyro_ident.estimator.demodulation.demod import block_length, demod_init, demod_step
from gyro_ident.model.demodulation import fit_harmonic
from gyro_ident.params import preset
from gyro_ident.testing.signals import steady_signals


def _run(p, dtau, tau0, n_per, x, y, cuts):
    st = demod_init(p, dtau, tau0, n_per)
    parts = []
    for a, b in itertools.pairwise(cuts):
        st, bl = demod_step(st, x[a:b], y[a:b])
        parts.append(np.stack([bl.tau_mid, bl.a1, bl.psi1, bl.a2, bl.psi2, bl.var_a1]))
    return np.concatenate(parts, axis=1)


@pytest.mark.parametrize("dtau", [0.0937, 2 * np.pi / 40, 0.31])
def test_pure_sinusoid_exact(dtau):
    # φ = a1 cos(pτ − Ψ1) (59), sampled off any integer number of periods per block
    p, a1, psi1, a2, psi2, tau0 = 1.0003, 0.0025, 1.234, 0.004, 4.321, 17.7
    tau = tau0 + dtau * np.arange(20000)
    x = a1 * np.cos(p * tau - psi1)
    y = a2 * np.cos(p * tau - psi2)
    out = _run(p, dtau, tau0, 7.3, x, y, [0, tau.size])
    assert out.shape[1] >= 10
    np.testing.assert_allclose(out[1], a1, rtol=1e-12)
    np.testing.assert_allclose(out[3], a2, rtol=1e-12)
    np.testing.assert_allclose(out[2], psi1, atol=1e-11)
    np.testing.assert_allclose(out[4], psi2, atol=1e-11)
    assert np.all(out[5] < 1e-12 * a1**2)  # residual of an exact fit: rounding only


def test_chunking_invariance_bit_identical():
    rng = np.random.default_rng(1)
    n, dtau = 60000, 0.0937
    x, y = rng.standard_normal(n), rng.standard_normal(n)
    ref = _run(1.0003, dtau, 12.5, 7.3, x, y, [0, n])
    for _ in range(30):
        cuts = np.unique(np.concatenate([[0, n], rng.integers(0, n, rng.integers(1, 300))]))
        out = _run(1.0003, dtau, 12.5, 7.3, x, y, list(cuts))
        assert out.shape == ref.shape
        assert np.array_equal(out, ref)


def test_group_delay_is_half_window():
    # amplitude ramp a(τ) = a0 + k τ: the block estimate equals a at the block centre
    p, dtau, nper = 1.0, 2 * np.pi / 37.3, 20.0
    m = block_length(p, dtau, nper)
    tau = dtau * np.arange(40 * m)
    a0, k = 1e-3, 1e-8
    x = (a0 + k * tau) * np.cos(p * tau - 0.3)
    out = _run(p, dtau, 0.0, nper, x, x, [0, tau.size])
    np.testing.assert_allclose(out[0][1] - out[0][0], m * dtau, rtol=1e-12)
    np.testing.assert_allclose(out[0][0], 0.5 * (m - 1) * dtau, rtol=1e-12)  # documented stamp
    err_mid = np.abs(out[1] - (a0 + k * out[0]))
    err_end = np.abs(out[1] - (a0 + k * (out[0] + 0.5 * (m - 1) * dtau)))
    assert np.max(err_mid) < 0.01 * k * m * dtau  # centre stamp: delay (M−1)Δτ/2
    assert np.min(err_end) > 0.4 * k * m * dtau


def test_agrees_with_independent_harmonic_fit():
    prm = preset("SET5")
    dtau = 2 * np.pi / 40
    tau = dtau * np.arange(4000)
    phi, theta = steady_signals(prm, tau)
    out = _run(prm.p, dtau, 0.0, 50.0, phi, theta, [0, 2000, 4000])
    f1 = fit_harmonic(tau[:2000], phi[:2000], prm.p)
    f2 = fit_harmonic(tau[:2000], theta[:2000], prm.p)
    np.testing.assert_allclose(out[1][0], f1.a, rtol=1e-10)
    np.testing.assert_allclose(out[3][0], f2.a, rtol=1e-10)
    np.testing.assert_allclose(out[2][0], f1.psi, atol=1e-9)
    np.testing.assert_allclose(out[4][0], f2.psi, atol=1e-9)


def test_noise_variance_matches_white_noise():
    rng = np.random.default_rng(7)
    p, dtau, sig = 1.0, 2 * np.pi / 25, 1e-4
    tau = dtau * np.arange(200_000)
    x = 1e-3 * np.cos(p * tau) + sig * rng.standard_normal(tau.size)
    out = _run(p, dtau, 0.0, 20.0, x, x, [0, tau.size])
    m = block_length(p, dtau, 20.0)
    np.testing.assert_allclose(np.mean(out[5]), 2 * sig**2 / m, rtol=0.05)  # 2σ²/M
    np.testing.assert_allclose(np.std(out[1]), np.sqrt(2 * sig**2 / m), rtol=0.15)


def test_float32_samples_as_their_float64_values():
    """The wire's float32 samples are demodulated without a float64 copy: the result is
    that of the same samples converted to float64, bit for bit (a sum of squares taken in
    float32 would differ), for any chunking and across a change of dtype mid-stream."""
    rng = np.random.default_rng(7)
    n = 30000
    x = (1e-3 * rng.standard_normal(n)).astype(np.float32)
    y = (1e-3 * rng.standard_normal(n)).astype(np.float32)
    cuts = [0, 1, 997, 5000, 12345, 20000, n]
    ref = _run(1.0003, 0.0937, 3.0, 7.3, x.astype(float), y.astype(float), cuts)
    assert np.array_equal(_run(1.0003, 0.0937, 3.0, 7.3, x, y, cuts), ref)
    st = demod_init(1.0003, 0.0937, 3.0, 7.3)
    parts = []
    for k, (a, b) in enumerate(itertools.pairwise(cuts)):
        xs, ys = (x[a:b], y[a:b]) if k % 2 else (x[a:b].astype(float), y[a:b].astype(float))
        st, bl = demod_step(st, xs, ys)
        parts.append(np.stack([bl.tau_mid, bl.a1, bl.psi1, bl.a2, bl.psi2, bl.var_a1]))
    assert np.array_equal(np.concatenate(parts, axis=1), ref)
