"""Non-resonant solution (17)-(22): exact derivatives, and agreement with (10)-(11)."""

from __future__ import annotations

import numpy as np
import pytest

from gyro_ident.model.nonresonant import nonresonant_initial_state, nonresonant_solution
from gyro_ident.model.reference import integrate_full
from gyro_ident.params import GyroParams, preset

#: FIG3 plus every gyroscopic coupling switched on, so that every term of (17)-(22) counts.
FULL = preset("FIG3").replace(j1=0.05, j2=0.3, j4=0.4, omega_z=0.002, c1=1e-3, c2=2e-3)


def _fd(f, tau: np.ndarray, h: float, order: int) -> np.ndarray:
    """6th-order central finite differences of ``f`` (first or second derivative)."""
    s = {k: f(tau + k * h) for k in (-3, -2, -1, 1, 2, 3)}
    if order == 1:
        return (45 * (s[1] - s[-1]) - 9 * (s[2] - s[-2]) + (s[3] - s[-3])) / (60 * h)
    s0 = f(tau)
    return (
        2 * (s[3] + s[-3]) - 27 * (s[2] + s[-2]) + 270 * (s[1] + s[-1]) - 490 * s0
    ) / (180 * h**2)


@pytest.mark.parametrize("prm", [preset("FIG3"), FULL], ids=["FIG3", "all-couplings"])
@pytest.mark.parametrize("literal", [False, True])
def test_exact_derivatives_match_finite_differences(prm: GyroParams, literal: bool) -> None:
    tau = np.linspace(0.0, 900.0, 37) + 3.0
    m = nonresonant_solution(tau, prm, literal)
    for name, dname, ddname in (("phi", "dphi", "ddphi"), ("theta", "dtheta", "ddtheta")):
        def f(t: np.ndarray, name: str = name) -> np.ndarray:
            return getattr(nonresonant_solution(t, prm, literal), name)

        scale = np.max(np.abs(getattr(m, name)))
        d1 = _fd(f, tau, 0.05, 1)
        d2 = _fd(f, tau, 0.05, 2)
        assert np.max(np.abs(d1 - getattr(m, dname))) < 1e-7 * scale
        assert np.max(np.abs(d2 - getattr(m, ddname))) < 1e-6 * scale


def test_zero_damping_is_the_limit_of_small_damping() -> None:
    tau = np.linspace(0.0, 500.0, 11)
    a = nonresonant_solution(tau, FULL.replace(c1=0.0, c2=0.0))
    b = nonresonant_solution(tau, FULL.replace(c1=1e-12, c2=1e-12))
    np.testing.assert_allclose(a.phi, b.phi, atol=1e-12)
    np.testing.assert_allclose(a.ddtheta, b.ddtheta, atol=1e-12)


def test_initial_amplitudes_and_slow_variables() -> None:
    prm = preset("FIG3")
    m = nonresonant_solution(np.array([0.0, 1000.0]), prm)
    assert m.a1[0] == prm.a10 and m.a2[0] == prm.a20  # (19), (21) at τ = 0
    np.testing.assert_allclose(m.a1[1], prm.a10 * np.exp(-prm.c1 * 500.0), rtol=1e-14)


@pytest.fixture(scope="module")
def fig3_reference() -> tuple[np.ndarray, object, object]:
    prm = preset("FIG3")
    tau = np.linspace(0.0, 400.0, 4001)
    ours = integrate_full(prm, tau, y0=nonresonant_initial_state(prm), rtol=1e-11, atol=1e-14)
    lit = integrate_full(prm, tau, y0=nonresonant_initial_state(prm, literal=True),
                         rtol=1e-11, atol=1e-14)
    return tau, ours, lit


def test_fig3_against_numerical_integration(fig3_reference) -> None:
    """(17)-(22) with a2 cos(wτ+ψ2) follows (10)-(11) for FIG3 ("unnoticeable", Fig. 3)."""
    tau, ref, _ = fig3_reference
    m = nonresonant_solution(tau, preset("FIG3"))
    amp_phi = np.max(np.abs(ref.phi))
    amp_theta = np.max(np.abs(ref.theta))
    assert np.max(np.abs(m.phi - ref.phi)) < 0.01 * amp_phi
    assert np.max(np.abs(m.theta - ref.theta)) < 1e-4 * amp_theta


def test_literal_reading_of_18_does_not_fit(fig3_reference) -> None:
    """(18) as printed, a2 cos(τ+ψ2), is far off: the plate oscillates at w, not 1."""
    tau, _, ref = fig3_reference
    m = nonresonant_solution(tau, preset("FIG3"), literal=True)
    assert np.max(np.abs(m.theta - ref.theta)) > 0.5 * np.max(np.abs(ref.theta))
