"""Identification (61), (63), (87), (88) against slow-flow steady states found independently."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import fsolve

from gyro_ident.estimator.demodulation.identify import identify, sensitivity_88, solve_sense
from gyro_ident.model.slow_flow import autonomous_rhs
from gyro_ident.params import preset
from gyro_ident.testing.signals import steady_amplitudes


def _measure(prm):
    a1c, a2c = steady_amplitudes(prm)  # A = a exp(−iΨ): fixed point of the slow flow (59)
    return abs(a1c), abs(a2c), np.angle(a2c) - np.angle(a1c)  # Δ = Ψ1 − Ψ2


@pytest.mark.parametrize("sigma2", [-5e-4, 0.0, 5e-4])
def test_recovers_omega_and_sigma2_set5(sigma2):
    prm = preset("SET5").replace(sigma2=sigma2)
    a1, a2, d = _measure(prm)
    r = identify(a1, a2, d, prm.replace(sigma2=0.0), coriolis="msm")  # σ2 unknown
    assert abs(r.omega_z / prm.omega_z - 1) < 1e-9
    assert abs(r.sigma2 - sigma2) < 1e-9
    if sigma2 != 0:
        assert abs(r.omega_z_88 / prm.omega_z - 1) > 0.3  # (88) alone is far off


def test_general_j_device_checks_sign_of_63():
    # j4 ≠ 0: only the sign of (63)'s last term implied by (53) recovers σ2
    prm = preset("SET5").replace(j1=0.05, j2=0.1, j3=0.9, j4=0.3, sigma2=3e-4)
    a1, a2, d = _measure(prm)
    wz, s2 = solve_sense(a1, a2, d, prm)
    assert abs(wz / prm.omega_z - 1) < 1e-9
    assert abs(s2 - 3e-4) < 1e-9


def test_88_closed_form_and_87_at_pi():
    prm = preset("SET5")
    r = identify(0.0025, 0.004, np.pi, prm)
    assert r.omega_z_88 == pytest.approx(0.004 * prm.c2 / 0.0025, rel=1e-15)  # (88)
    assert r.omega_z_87 == pytest.approx(0.004 * prm.c2 / 0.0025, rel=1e-15)  # (87), σ2=0, Δ=π


def test_sensitivity_by_implicit_differentiation():
    prm = preset("SET6").replace(c1=2e-4, c2=2e-4, sigma2=2e-4)
    a1c, a2c = steady_amplitudes(prm)

    def a2_at(s2):  # sense equation alone, drive state A1 held fixed
        p = prm.replace(sigma2=s2)

        def f(y):
            _, d2 = autonomous_rhs(a1c, y[0] + 1j * y[1], p)
            return [d2.real, d2.imag]

        y = fsolve(f, [a2c.real, a2c.imag], xtol=1e-12)
        return abs(y[0] + 1j * y[1])

    h = 1e-7
    fd = (a2_at(prm.sigma2 + h) - a2_at(prm.sigma2 - h)) / (2 * h) * prm.c2 / abs(a1c)
    d = np.angle(a2c) - np.angle(a1c)
    an = sensitivity_88(abs(a1c), abs(a2c), d, prm.omega_z, prm.sigma2, prm)
    assert an == pytest.approx(fd, rel=1e-4)


def _array_form(a1, a2, d, prm, coriolis):
    """(61), (63) and the sensitivity as numpy array expressions (the compiled kernel's
    documented equivalent), written out independently of
    gyro_ident.estimator.demodulation.identify."""
    from gyro_ident.model.coefficients import slow_flow_coefficients

    j4, c2, al2, s1 = prm.j4, prm.c2, prm.alpha2, prm.sigma1
    kk = 8.0 * float(slow_flow_coefficients(prm, omega_z=1.0, sigma2=0.0).K2)
    c, s = np.cos(d), np.sin(d)
    c2d, s2d = np.cos(2.0 * d), np.sin(2.0 * d)
    big_p = (j4 * a1**2 * a2 * s2d - 4.0 * a2 * c2) / (2.0 * (j4 - 1.0) * a1 * c)
    base = (s1 + 0.375 * al2 * a2**2 - j4 * a1**2 * (c2d - 2.0) / 8.0
            - (j4 - 1.0) * big_p * a1 * s / (4.0 * a2))
    sig = base.copy()
    wz = big_p / (sig - 2.0)
    for _ in range(3):
        sig = base - kk * wz**2 / 8.0
        wz = big_p / (sig - 2.0)
    dwz = -wz / (sig - 2.0)
    if coriolis == "linear":
        wz, dwz = -0.5 * big_p, np.zeros_like(wz)
    g = 2.0 * (j4 - 1.0) * wz * a1
    f1_a2 = 4.0 * c2 - j4 * a1**2 * s2d
    f1_d = -g * (sig - 2.0) * s - 2.0 * j4 * a1**2 * a2 * c2d
    f1_s = g * c
    f2_a2 = -8.0 * s1 + 8.0 * sig - 9.0 * al2 * a2**2 + kk * wz**2 + j4 * a1**2 * (c2d - 2.0)
    f2_d = -2.0 * j4 * a1**2 * a2 * s2d + g * (sig - 2.0) * c
    f2_s = 8.0 * a2 + g * s
    det = f1_a2 * f2_d - f1_d * f2_a2
    d88 = c2 / a1 * (-(f2_d * f1_s - f1_d * f2_s) / det)
    return wz, sig, dwz, d88


@pytest.mark.parametrize("coriolis", ["linear", "msm"])
def test_compiled_identification_equals_the_array_form_bit_for_bit(coriolis):
    """The per-measurement kernel reproduces the numpy array expressions exactly (same
    operations, same order), on random measurements of a device with every term on."""
    rng = np.random.default_rng(11)
    prm = preset("SET5").replace(j1=0.05, j2=0.1, j3=0.9, j4=0.3, sigma1=1e-3, alpha2=0.7,
                                 c2=7.3e-4)
    n = 5000
    a1, a2 = rng.uniform(1e-4, 0.05, n), rng.uniform(1e-5, 0.05, n)
    d = rng.uniform(-7.0, 7.0, n)
    with np.errstate(all="ignore"):
        want = _array_form(a1, a2, d, prm, coriolis)
        r = identify(a1, a2, d, prm, coriolis=coriolis)
        wz, s2 = solve_sense(a1, a2, d, prm, coriolis=coriolis)
        sens = sensitivity_88(a1, a2, d, want[0], want[1], prm)
    got = (r.omega_z, r.sigma2, r.domega_dsigma2, r.domega88_dsigma2)
    for w, g in zip(want, got, strict=True):
        assert np.array_equal(w, g)
    assert np.array_equal(wz, want[0]) and np.array_equal(s2, want[1])
    assert np.array_equal(sens, want[3])
    # (88) and (87) (with the nominal σ2) as numpy evaluates them
    assert np.array_equal(r.omega_z_88, a2 * prm.c2 / a1)
    assert np.array_equal(r.omega_z_87, 2.0 * a2 * prm.c2 / ((prm.sigma2 - 2.0) * a1 * np.cos(d)))
