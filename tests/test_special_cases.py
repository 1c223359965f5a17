"""Special cases: Case 2 (74)-(75), Case 3 (76)-(81), Case 5 Duffing (86).

References: solutions of the general system (60)-(63) (found by the scan of
:mod:`gyro_ident.model.steady_state`), a 2×2 complex linear solve, and a direct numerical
integration of the uncoupled gimbal equation (10) with ωz = 0.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gyro_ident.errors import ParameterError
from gyro_ident.model import special_cases as sc
from gyro_ident.model import steady_state as ss
from gyro_ident.params import preset


def test_case2_closed_relations_vanish_on_solutions_of_60_63() -> None:
    base = preset("SET2")
    for wz, s2 in ((3e-6, 0.0), (6e-6, 0.0), (3e-6, 2e-6)):
        for s1 in (-4e-6, -1.5e-6, 0.0, 1e-6, 5e-6):
            prm = base.replace(omega_z=wz, sigma2=s2, sigma1=s1)
            (st,) = ss.steady_states(prm)
            assert abs(float(sc.eq74_residual(st.a1, st.a2, prm))) < 1e-10  # (74)
            assert abs(float(sc.eq75_residual(st.a1, st.a2, prm))) < 1e-10  # (75)
            a1c, a2c = sc.case2_solve(prm)
            assert abs(a1c - st.a1c) < 1e-10 * st.a1
            assert abs(a2c - st.a2c) < 1e-10 * st.a2


def test_case3_relations_vanish_and_printed_misprints_do_not() -> None:
    prm0 = preset("SET3").replace(c1=1e-5, c2=1e-5)
    checked = 0
    for s1 in np.linspace(-6e-4, 1e-4, 15):
        prm = prm0.replace(sigma1=float(s1))
        for st in ss.steady_states(prm):
            r = sc.case3_residuals(st.a1, st.a2, st.psi1, st.psi2, prm)  # (76)-(79)
            scale = 8 * prm.f0 + 8 * prm.alpha1 * st.a1**3 + 8 * prm.alpha2 * st.a2**3
            assert max(abs(float(x)) for x in r) < 1e-9 * scale
            assert abs(float(sc.eq80_residual(st.a1, st.a2, prm))) < 1e-8  # (80)
            assert abs(float(sc.eq81_residual(st.a1, st.a2, prm))) < 1e-6  # (81)
            # (81) as printed (−3α2a2³ in the plate bracket) is not satisfied
            printed = float(sc.eq81_residual(st.a1, st.a2, prm, as_printed=True))
            correct = abs(float(sc.eq81_residual(st.a1, st.a2, prm)))
            if st.a2 > 1e-3 and st.a1 > 1e-3:
                assert abs(printed) > 1e-5 and abs(printed) > 1e3 * correct
            # (76) as printed (+(2+σ2)ωz a2 cos(Ψ1−Ψ2)) is not satisfied
            d = st.psi1 - st.psi2
            r76_printed = (2 * prm.f0 * np.cos(st.psi1) + (2 + prm.sigma2) * prm.omega_z
                           * st.a2 * np.cos(d) + 2 * st.a1 * prm.c1)
            coupling = 2 * prm.omega_z * st.a2 * abs(np.cos(d))
            if coupling > 1e-3 * prm.f0:
                assert abs(r76_printed) > 0.5 * coupling
            checked += 1
    assert checked > 20


def test_case3_solve_requires_case3_inertia() -> None:
    with pytest.raises(ParameterError, match="Case 3"):
        sc.case3_solve(preset("SET1"))
    with pytest.raises(ParameterError, match="Case 2"):
        sc.case2_solve(preset("SET3"))


def test_duffing_86_roots_and_residual() -> None:
    prm = preset("SET4")
    for s1, n in ((-0.004, 3), (0.001, 1), (-0.02, 1)):
        p = prm.replace(sigma1=s1)
        roots = sc.duffing_86_solve(p)
        assert len(roots) == n
        for a in roots:
            assert abs(float(sc.duffing_86_residual(a, p))) < 1e-9
        states = ss.steady_states(p)
        assert [s.a2 for s in states] == [0.0] * n  # ωz = 0, j2 = j4 = 0: a2 = 0
        np.testing.assert_allclose(sorted(s.a1 for s in states), roots, rtol=1e-12)


def test_duffing_86_against_direct_integration() -> None:
    """φ̈ + φ − α1φ³ + c1φ̇ = f0 sin(pτ) ((10) with ωz = 0, j2 = 0) integrated from rest.

    c1 = 3e-3 settles by τ = 6000 (e^{-9}); α1 a1² ≈ 4e-3 and c1 are the small
    parameters, so first-order (86) should hold to a few 1e-3.
    """
    prm = preset("SET4").replace(c1=3e-3, f0=6e-5, alpha1=10.0)
    for s1 in (-1.5e-3, 1e-3):
        p = prm.replace(sigma1=s1)
        (a_pred,) = sc.duffing_86_solve(p)  # single-valued here

        def rhs(t: float, y: np.ndarray, p_: float = p.p) -> list[float]:
            return [y[1], -y[0] + prm.alpha1 * y[0] ** 3 - prm.c1 * y[1]
                    + prm.f0 * np.sin(p_ * t)]

        tau = np.linspace(6000.0, 6600.0, 6001)
        sol = solve_ivp(rhs, (0.0, tau[-1]), [0.0, 0.0], method="DOP853", t_eval=tau,
                        rtol=1e-9, atol=1e-12)
        m = np.column_stack([np.cos(p.p * tau), np.sin(p.p * tau)])
        c, *_ = np.linalg.lstsq(m, sol.y[0], rcond=None)
        assert float(np.hypot(*c)) == pytest.approx(a_pred, rel=5e-3)
