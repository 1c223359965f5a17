"""Modulation equations (50)-(53), autonomous form (59), reconstruction (55)-(56)."""

from __future__ import annotations

import numpy as np
import pytest

from gyro_ident.model.identification import omega_z_87, omega_z_88
from gyro_ident.model.reference import integrate_full
from gyro_ident.model.slow_flow import (
    autonomous_jacobian,
    autonomous_rhs,
    integrate_slow_flow,
    modulation_polar,
    reconstruct,
    slow_flow_complex,
)
from gyro_ident.params import PRESETS, GyroParams

GENERAL = GyroParams(sigma1=0.003, sigma2=-0.002, f0=2e-6, alpha1=1.3, alpha2=0.7, c1=2e-4,
                     c2=3e-4, omega_z=7e-4, j1=0.05, j2=0.03, j3=0.9, j4=0.07,
                     a10=0.004, a20=0.002, psi10=0.3, psi20=-1.1)


def test_complex_form_equals_the_printed_polar_equations() -> None:
    """(50)+i(52) and (51)+i(53), times exp(iψ), equal the complex kernel (all j's ≠ 0)."""
    rng = np.random.default_rng(1)
    tau, a1, a2 = rng.uniform(0, 5000, 50), rng.uniform(1e-4, 1e-2, 50), rng.uniform(0, 1e-2, 50)
    psi1, psi2 = rng.uniform(-np.pi, np.pi, (2, 50))
    da1, da2, x1, x2 = modulation_polar(tau, a1, a2, psi1, psi2, GENERAL)
    d1, d2 = slow_flow_complex(tau, a1 * np.exp(1j * psi1), a2 * np.exp(1j * psi2), GENERAL)
    np.testing.assert_allclose(d1, (da1 + 1j * x1) * np.exp(1j * psi1), rtol=0, atol=1e-18)
    np.testing.assert_allclose(d2, (da2 + 1j * x2) * np.exp(1j * psi2), rtol=0, atol=1e-18)


def test_jacobian_matches_central_differences() -> None:
    a1, a2 = 0.003 - 0.001j, -0.0005 + 0.002j

    def f(x: np.ndarray) -> np.ndarray:
        d1, d2 = autonomous_rhs(x[0] + 1j * x[1], x[2] + 1j * x[3], GENERAL)
        return np.array([d1.real, d1.imag, d2.real, d2.imag])

    x0 = np.array([a1.real, a1.imag, a2.real, a2.imag])
    h = 1e-7
    fd = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(autonomous_jacobian(a1, a2, GENERAL), fd, rtol=1e-6, atol=1e-12)


def test_reconstruction_derivatives_are_exact_along_the_flow() -> None:
    """φ̇, φ̈, ϑ̇, ϑ̈ of (55)-(56) against 4th-order central differences of the same motion."""
    h = 0.05
    centre = np.array([100.0, 733.3, 1500.0])
    taus = np.concatenate([centre + k * h for k in (-2, -1, 0, 1, 2)])
    order = np.argsort(taus)
    sf = integrate_slow_flow(GENERAL, taus[order], rtol=1e-13, atol=1e-16)
    b1 = np.empty_like(sf.b1)
    b2 = np.empty_like(sf.b2)
    b1[order], b2[order] = sf.b1, sf.b2
    phi, theta = reconstruct(taus, b1, b2, GENERAL)
    out = reconstruct(taus, b1, b2, GENERAL, derivatives=True)
    m = centre.size
    for val, d1, d2 in ((phi, out[1], out[2]), (theta, out[4], out[5])):
        v = val.reshape(5, m)
        fd1 = (v[0] - 8 * v[1] + 8 * v[3] - v[4]) / (12 * h)
        fd2 = (-v[0] + 16 * v[1] - 30 * v[2] + 16 * v[3] - v[4]) / (12 * h * h)
        scale = np.max(np.abs(v))
        np.testing.assert_allclose(d1[2 * m:3 * m], fd1, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(d2[2 * m:3 * m], fd2, rtol=0, atol=1e-5 * scale)


def test_plate_decays_freely_without_rotation() -> None:
    """ωz = 0, j4 = 0: (51) reduces to ȧ2 = −c2 a2 / 2, so a2 = a20 exp(−c2 τ/2) (cf. (21))."""
    prm = PRESETS["SET5"].replace(omega_z=0.0)
    tau = np.linspace(0, 8000, 9)
    sf = integrate_slow_flow(prm, tau)
    np.testing.assert_allclose(sf.a2, prm.a20 * np.exp(-prm.c2 * tau / 2), rtol=1e-8)


@pytest.mark.slow
def test_slow_flow_follows_the_equations_of_motion_for_set5() -> None:
    """Inside the asymptotic domain (SET5) (55)-(56) track (10)-(11) to ~1e-3 of amplitude."""
    prm = PRESETS["SET5"]
    tau = np.linspace(0, 3000, 30001)
    full = integrate_full(prm, tau, rtol=1e-11, atol=1e-14)
    sf = integrate_slow_flow(prm, tau)
    phi, theta = reconstruct(tau, sf.b1, sf.b2, prm)
    assert np.max(np.abs(phi - full.phi)) < 2e-3 * np.max(np.abs(full.phi))
    assert np.max(np.abs(theta - full.theta)) < 2e-3 * np.max(np.abs(full.theta))


def test_identification_formulas() -> None:
    # (88): ωz = a2 c2 / a1; (87) with Ψ1−Ψ2 = π and σ2 = 0 reduces to (88)
    assert omega_z_88(0.0025, 0.004, 5e-4) == pytest.approx(0.004 * 5e-4 / 0.0025, rel=1e-15)
    assert omega_z_87(0.0025, 0.004, np.pi, 5e-4, 0.0) == pytest.approx(8e-4, rel=1e-15)
    # (87) at σ2 = 0.01: factor 2/(2 − σ2)
    assert omega_z_87(0.0025, 0.004, np.pi, 5e-4, 0.01) == pytest.approx(8e-4 * 2 / 1.99)
