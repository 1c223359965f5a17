"""Accuracy measure (23): MSM with exact derivatives, and numerical interpolants."""

from __future__ import annotations

import numpy as np
import pytest

from gyro_ident.model.accuracy import (
    NumericalInterpolant,
    delta_measure,
    delta_msm_nonresonant,
    delta_msm_resonant,
    delta_numeric,
    integrate_interpolant,
)
from gyro_ident.model.equations import rhs
from gyro_ident.params import preset


def test_delta_measure_closed_form() -> None:
    """(1/τmax)∫|sin τ| dτ over whole periods is 2/π; |2 cos 3τ| gives 4/π."""
    tau = np.linspace(0.0, 20 * np.pi, 20001)
    d = delta_measure(tau, np.sin(tau), 2.0 * np.cos(3.0 * tau))
    assert d.delta1 == pytest.approx(2.0 / np.pi, rel=1e-5)
    assert d.delta2 == pytest.approx(4.0 / np.pi, rel=1e-5)


def test_set1_msm_delta_matches_paper_64() -> None:
    """SET1, τmax = 20000: paper (64) δ1 = 1.456467e-9, δ2 = 2.940916e-9.

    Our careful value (converged quadrature, exact derivatives) is δ1 = 1.435e-9,
    δ2 = 2.979e-9: the paper's digits beyond the second are not supported (its δ depends
    on Mathematica's sampling of the integral); we test to 3 %.
    """
    d = delta_msm_resonant(preset("SET1"), 20000.0, points_per_period=64)
    assert d.delta1 == pytest.approx(1.456467e-9, rel=0.03)
    assert d.delta2 == pytest.approx(2.940916e-9, rel=0.03)
    # our own value, to the digits the quadrature supports (checked with 256 per period)
    fine = delta_msm_resonant(preset("SET1"), 20000.0, points_per_period=256)
    assert d.delta1 == pytest.approx(fine.delta1, rel=1e-4)
    assert d.delta2 == pytest.approx(fine.delta2, rel=1e-4)
    assert d.delta1 == pytest.approx(1.4354e-9, rel=1e-3)
    assert d.delta2 == pytest.approx(2.9790e-9, rel=1e-3)


def test_fig3_msm_delta_matches_paper_24() -> None:
    """FIG3 with (17)-(22): paper (24) δ1 = 6.414247e-7, δ2 = 3.371118e-9.

    δ2 agrees to 1 % for any τmax in 300..20000; δ1 depends on τmax (not printed in the
    paper), 7.05e-7 at τmax = 2000 (10 % high). The literal (18) gives δ2 ~ 2e-3.
    """
    prm = preset("FIG3")
    d = delta_msm_nonresonant(prm, 2000.0)
    assert d.delta2 == pytest.approx(3.371118e-9, rel=0.01)
    assert d.delta1 == pytest.approx(6.414247e-7, rel=0.15)
    lit = delta_msm_nonresonant(prm, 2000.0, literal=True)
    assert lit.delta2 > 1e5 * d.delta2


def test_fig4_msm_delta_is_far_from_paper_57() -> None:
    """FIG4 leaves the asymptotic regime (a1 grows to 0.22): δ1 is ~1e-5, not (57)'s 1.4e-7."""
    d = delta_msm_resonant(preset("FIG4"), 2000.0)
    assert d.delta1 > 50 * 1.400831e-7


@pytest.fixture(scope="module")
def set1_interp() -> NumericalInterpolant:
    return integrate_interpolant(preset("SET1"), 600.0, rtol=1e-10, atol=1e-13)


def test_dense_derivatives_are_those_of_the_interpolant(set1_interp: NumericalInterpolant) -> None:
    """Our analytic derivative of the DOP853 polynomial vs finite differences of it."""
    ip = set1_interp
    tau = np.linspace(10.0, 590.0, 97)
    phi, dphi, ddphi, th, dth, ddth = ip.evaluate(tau, "dense")
    h = 1e-3

    def f(t: np.ndarray) -> np.ndarray:
        return np.stack(ip.evaluate(t, "dense")[::3])

    d1 = (f(tau + h) - f(tau - h)) / (2 * h)
    d2 = (f(tau + h) - 2 * f(tau) + f(tau - h)) / h**2
    np.testing.assert_allclose(d1[0], dphi, atol=1e-9)
    np.testing.assert_allclose(d1[1], dth, atol=1e-9)
    np.testing.assert_allclose(d2[0], ddphi, atol=1e-6)
    np.testing.assert_allclose(d2[1], ddth, atol=1e-6)
    # the interpolant's own velocity agrees with the integrator's and with the rhs
    y = np.stack([phi, dphi, th, dth])
    acc = np.array([rhs(t, y[:, k], preset("SET1")) for k, t in enumerate(tau)])
    np.testing.assert_allclose(ddphi, acc[:, 1], atol=1e-8)


def test_dense_interpolant_equals_scipy_dense_output(set1_interp: NumericalInterpolant) -> None:
    """Value of our evaluation vs scipy's own OdeSolution (independent implementation)."""
    from scipy.integrate import solve_ivp

    from gyro_ident.model.slow_flow import msm_initial_state

    prm = preset("SET1")
    sol = solve_ivp(rhs, (0.0, 600.0), msm_initial_state(prm), method="DOP853",
                    dense_output=True, rtol=1e-10, atol=1e-13, args=(prm,))
    tau = np.linspace(0.0, 600.0, 1234)
    phi, _, _, th, _, _ = set1_interp.evaluate(tau, "dense")
    np.testing.assert_allclose(phi, sol.sol(tau)[0], atol=1e-15)
    np.testing.assert_allclose(th, sol.sol(tau)[2], atol=1e-15)


def test_numeric_delta_small_for_dense_larger_for_hermite(
    set1_interp: NumericalInterpolant,
) -> None:
    prm = preset("SET1")
    dense = delta_numeric(prm, set1_interp, 600.0, "dense")
    herm = delta_numeric(prm, set1_interp, 600.0, "hermite")
    assert dense.delta1 < 1e-8 and dense.delta2 < 1e-8
    assert herm.delta1 > 100 * dense.delta1
    with pytest.raises(ValueError, match="method"):
        set1_interp.evaluate(np.zeros(1), "spline")  # type: ignore[arg-type]


def test_fast_rhs_equals_the_equations_module() -> None:
    """The scalar (10)-(11) used for speed vs gyro_ident.model.equations.rhs."""
    from gyro_ident.model.accuracy import fast_rhs

    rng = np.random.default_rng(7)
    prm = preset("FIG3").replace(j1=0.05, j2=0.3, j4=0.4, omega_z=0.002)
    f = fast_rhs(prm)
    for _ in range(20):
        y = rng.normal(scale=0.05, size=4)
        t = float(rng.uniform(0.0, 1000.0))
        np.testing.assert_allclose(f(t, y), rhs(t, y, prm), rtol=1e-13, atol=1e-18)
