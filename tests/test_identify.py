"""Identification (61), (63), (87), (88) against slow-flow steady states found independently."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import fsolve

from gyro_ident.estimator.identify import identify, sensitivity_88, solve_sense
from gyro_ident.estimator.signals import steady_amplitudes
from gyro_ident.model.slow_flow import autonomous_rhs
from gyro_ident.params import preset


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
