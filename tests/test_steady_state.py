"""Steady states (60)-(63), resonance curves, stability, folds and the SET3 critical damping.

References are independent of the code under test: the slow flow integrated until it
settles (:func:`integrate_slow_flow`), the equations of motion (10)-(11) integrated by
:mod:`gyro_ident.model.reference`, the polynomial elimination (80)-(81) of
:mod:`gyro_ident.model.special_cases`, and closed forms derived in the docstrings.
"""

from __future__ import annotations

import cmath

import numpy as np
import pytest

from gyro_ident.errors import ParameterError
from gyro_ident.model import special_cases as sc
from gyro_ident.model import steady_state as ss
from gyro_ident.model.reference import integrate_full
from gyro_ident.model.slow_flow import autonomous_rhs, integrate_slow_flow
from gyro_ident.params import GyroParams, preset


def _settle_slow_flow(prm: GyroParams, tau: float) -> tuple[complex, complex]:
    """A1, A2 of the slow flow (50)-(53) integrated from (54) to ``tau`` (rotating frame)."""
    sol = integrate_slow_flow(prm, np.array([0.0, tau]))
    rot = cmath.exp(-1j * prm.sigma1 * tau)
    return complex(sol.b1[-1]) * rot, complex(sol.b2[-1]) * rot


def _fit(tau: np.ndarray, x: np.ndarray, p: float) -> tuple[float, float]:
    """Amplitude and lag Ψ of x ≈ a cos(pτ − Ψ) (+ 3rd harmonic) by least squares."""
    m = np.column_stack([np.cos(p * tau), np.sin(p * tau), np.cos(3 * p * tau),
                         np.sin(3 * p * tau)])
    c, *_ = np.linalg.lstsq(m, x, rcond=None)
    return float(np.hypot(c[0], c[1])), float(np.arctan2(c[1], c[0]))


def _wrap(x: float) -> float:
    return float((x + np.pi) % (2 * np.pi) - np.pi)


@pytest.fixture(scope="session")
def settled_full() -> tuple[GyroParams, dict[str, float]]:
    """SET5 with c1 = c2 = 1.5e-3 integrated by (10)-(11) from (54) to τ = 12000.

    The damping 1.5e-3 decays transients as exp(−c τ/2): e^{-8} by τ = 11000, the start
    of the fit window. (SET5's own 5e-4 needs τ ≈ 40000, ~45 s.) One run, ~10 s.
    """
    prm = preset("SET5").replace(c1=1.5e-3, c2=1.5e-3)
    tau = np.linspace(11000.0, 12000.0, 20001)
    sol = integrate_full(prm, tau, rtol=1e-9, atol=1e-12)
    a1, psi1 = _fit(tau, sol.phi, prm.p)
    a2, psi2 = _fit(tau, sol.theta, prm.p)
    return prm, {"a1": a1, "a2": a2, "psi1": psi1, "psi2": psi2}


@pytest.mark.parametrize("name, tau", [("SET5", 60000.0), ("SET6", 400000.0)])
def test_steady_state_is_the_settled_slow_flow(name: str, tau: float) -> None:
    prm = preset(name).replace(a10=0.001, a20=0.001)
    states = ss.steady_state_at(prm)
    assert len(states) == 1
    a1c, a2c = _settle_slow_flow(prm, tau)
    st = states[0]
    assert abs(a1c - st.a1c) <= 1e-5 * st.a1
    assert abs(a2c - st.a2c) <= 1e-5 * st.a2


def test_general_j2_j4_newton_matches_settled_slow_flow() -> None:
    prm = preset("SET5").replace(j2=0.05, j4=0.1, a10=0.003, a20=0.004)
    states = ss.steady_state_at(prm)
    assert len(states) == 1
    a1c, a2c = _settle_slow_flow(prm, 80000.0)
    assert abs(a1c - states[0].a1c) <= 1e-5 * states[0].a1
    assert abs(a2c - states[0].a2c) <= 1e-5 * states[0].a2


def test_general_solver_agrees_with_reduced_scan_where_both_apply() -> None:
    """j2 = j4 = 0 through the multi-start Newton path: same 7 states at SET1, σ1 = −0.004."""
    prm = preset("SET1")
    scan = ss.steady_states(prm)
    newton = ss._solve_general(prm)
    assert len(scan) == 7
    assert len(newton) == len(scan)
    for s in scan:
        assert min(abs(s.a1c - a) + abs(s.a2c - b) for a, b in newton) < 1e-9 * s.a1


def test_settled_full_integration_matches_stable_branch(
    settled_full: tuple[GyroParams, dict[str, float]],
) -> None:
    """(10)-(11) settled vs the stable steady state: first-order MSM, errors O(ε) ~ 1e-3."""
    prm, got = settled_full
    (st,) = ss.steady_state_at(prm)
    assert got["a1"] == pytest.approx(st.a1, rel=2e-3)
    assert got["a2"] == pytest.approx(st.a2, rel=3e-3)
    assert abs(_wrap(got["psi1"] - st.psi1)) < 2e-3
    assert abs(_wrap(got["psi2"] - st.psi2)) < 2e-3


def test_residual_60_63_vanishes_on_fixed_points_of_the_slow_flow() -> None:
    for prm in (preset("SET1"), preset("SET5").replace(j2=0.05, j4=0.1),
                preset("SET3").replace(c1=1e-5, c2=1e-5, sigma1=-1e-4)):
        states = ss.steady_states(prm)
        assert states  # the checks below are not vacuous
        for s in states:
            f1, f2 = autonomous_rhs(s.a1c, s.a2c, prm)
            scale = abs(prm.f0) + prm.alpha1 * s.a1**3 + prm.alpha2 * s.a2**3  # largest terms
            assert abs(complex(f1)) + abs(complex(f2)) < 1e-9 * scale
            r = ss.steady_state_residual(s.a1, s.a2, s.psi1, s.psi2, prm)
            assert max(abs(float(x)) for x in r) < 8e-9 * scale
            wrong = ss.steady_state_residual(s.a1, s.a2, s.psi1, s.psi2, prm, paper_sign63=True)
            term = abs(4 * prm.omega_z * s.a1 * np.sin(s.psi1 - s.psi2))
            if term > 1e-6 * scale:  # the printed sign of (63) leaves twice the term
                assert abs(float(wrong[3])) > 1.5 * (1 - prm.j4) * term * 0.9


def test_sign_of_63_from_settled_full_integration(
    settled_full: tuple[GyroParams, dict[str, float]],
) -> None:
    """The settled motion satisfies (63) with +2(j4−1)(σ2−2)ωz a1 sin(Ψ1−Ψ2), not −."""
    prm, g = settled_full
    args = (g["a1"], g["a2"], g["psi1"], g["psi2"], prm)
    corrected = float(ss.steady_state_residual(*args)[3])
    printed = float(ss.steady_state_residual(*args, paper_sign63=True)[3])
    term = abs(2 * (prm.j4 - 1) * (prm.sigma2 - 2) * prm.omega_z * g["a1"]
               * np.sin(g["psi1"] - g["psi2"]))
    assert abs(printed) > 1.5 * term  # the printed sign doubles the term instead of balancing
    assert abs(corrected) < 0.5 * abs(printed)


def test_linear_case2_symmetry_about_exact_centre() -> None:
    """Case 2, c1 = c2 = c: with δ = σ1 − σc, σc = (K1 + K2 + σ2)/2, the determinant of
    the linear steady state is c²/4 + icδ + d² − δ² + k1m (d = (K1 − K2 − σ2)/2, k1m
    real), so det(−δ) = conj det(δ) and a2 = |m| f0/(2|det|) is exactly even in δ; a1
    carries |c/2 + i(d + δ)| and is even only when d = 0 (σ2 = 0 gives d = j1ωz²/4).
    """
    for s2 in (0.0, 2e-6):
        prm = preset("SET2").replace(sigma2=s2)
        wz = prm.omega_z
        kk1 = (4 * prm.j1 + prm.j3) * wz**2 / 8
        kk2 = prm.j3 * wz**2 / 8
        centre = (kk1 + kk2 + s2) / 2
        d = np.array([3e-7, 1.5e-6, 4e-6])
        right = ss.resonance_curve(prm, centre + d)
        left = ss.resonance_curve(prm, centre - d)
        assert np.all(right.n_states == 1) and np.all(left.n_states == 1)
        np.testing.assert_allclose(right.a2, left.a2, rtol=1e-9)
        asym = np.max(np.abs(right.a1 / left.a1 - 1))
        if s2 == 0.0:
            assert asym < 1e-5
        else:
            assert asym > 1e-2  # σ2 ≠ 0 breaks the symmetry of the gimbal curve (Fig. 8)


def test_stable_converges_unstable_departs_under_slow_flow() -> None:
    prm = preset("SET3").replace(c1=2e-5, c2=2e-5, sigma1=-8.75e-5)
    states = ss.steady_states(prm)
    assert len(states) == 3
    assert [s.stable for s in states].count(False) == 1
    tau = 1.5e6  # slowest stable decay rate here is 4.9e-6: e^{-7}
    for s in states:
        start = prm.replace(a10=s.a1 * (1 + 1e-3), a20=s.a2 * (1 + 1e-3),
                            psi10=-s.psi1, psi20=-s.psi2)  # B(0) = A(0) (59)
        a1c, a2c = _settle_slow_flow(start, tau)
        ratio = (abs(a1c - s.a1c) + abs(a2c - s.a2c)) / (1e-3 * (s.a1 + s.a2))
        if s.stable:
            assert ratio < 0.1
        else:
            assert ratio > 10.0


def test_fold_counts_three_states_versus_one() -> None:
    """SET4 (Duffing (86)): the cubic's discriminant (closed form) says 3 real roots."""
    prm = preset("SET4")
    for s1, expected in ((-0.004, 3), (0.001, 1)):
        p = prm.replace(sigma1=s1)
        coef = [9 * p.alpha1**2, 48 * p.alpha1 * s1, 64 * s1**2 + 16 * p.c1**2, -16 * p.f0**2]
        a, b, c, d = coef
        disc = 18 * a * b * c * d - 4 * b**3 * d + b**2 * c**2 - 4 * a * c**3 - 27 * a**2 * d**2
        assert (disc > 0) == (expected == 3)
        assert len(ss.steady_states(p)) == expected
    folded = ss.is_multivalued(prm.replace(sigma1=-0.004))
    assert folded.n_states == 3 and folded.n_stable == 2 and folded.folds
    single = ss.is_multivalued(preset("SET5"))
    assert single.n_states == 1 and not single.folds and single.max_states == 1


def test_scan_finds_every_root_of_the_polynomial_elimination() -> None:
    """Every root of (80)-(81) (companion-matrix roots of a degree-12 polynomial) is found
    by the scan, in the folded SET3 curve with c = 1e-5 (up to 9 coexisting states)."""
    prm = preset("SET3").replace(c1=1e-5, c2=1e-5)
    values = np.linspace(-7.5e-4, 1e-4, 120)
    curve = ss.resonance_curve(prm, values)
    assert curve.n_states.max() >= 5
    for i, s1 in enumerate(values):
        poly = sc.case3_solve(prm.replace(sigma1=float(s1)))
        assert len(poly) == curve.n_states[i]
        mine = np.sort(curve.a2[curve.index == i])
        np.testing.assert_allclose(mine, [p[1] for p in poly], rtol=1e-6)


def test_critical_damping_set3() -> None:
    """Our c_unique = 3.309e-5 against the paper's 0.000034 (§6, Case 3).

    Independent check by the polynomial elimination (80)-(81) at σ1 values near the
    cusp: three states at c = 3.28e-5 (folded), never more than one at c = 3.4e-5. So the
    paper's 3.4e-5 is the first single-valued value on a 1e-6 grid (3.3e-5 still folds).
    """
    prm = preset("SET3")
    c = ss.critical_damping(prm, c_bracket=(2e-5, 6e-5), rtol=1e-4)
    assert 3.29e-5 < c < 3.33e-5
    assert c < 3.4e-5
    below = prm.replace(c1=3.28e-5, c2=3.28e-5)
    lo, hi = ss.resonance_zone(below)
    assert ss.fold_margin(below, np.linspace(lo, hi, 300)) > 0
    assert ss.fold_margin(prm.replace(c1=3.4e-5, c2=3.4e-5), np.linspace(lo, hi, 300)) < 0
    info = ss.is_multivalued(below.replace(sigma1=-5e-5), span=6e-5, n=3001)
    assert info.max_states == 3 and len(info.fold_values) == 2
    fold_window = np.linspace(info.fold_values[0], info.fold_values[1], 5)[1:-1]
    for s1 in fold_window:
        assert len(sc.case3_solve(below.replace(sigma1=float(s1)))) == 3
    for s1 in np.linspace(-1.5e-4, 5e-5, 201):
        p = prm.replace(c1=3.4e-5, c2=3.4e-5, sigma1=float(s1))
        assert len(sc.case3_solve(p)) == 1


def test_sigma2_sweep_and_generic_sweep() -> None:
    prm = preset("SET6")
    values = np.linspace(-5e-4, 5e-4, 11)
    curve = ss.resonance_curve_sigma2(prm, values)
    assert np.all(curve.n_states == 1)
    for i, s2 in enumerate(values):
        (st,) = ss.steady_states(prm.replace(sigma2=float(s2)))
        assert curve.a2[curve.index == i][0] == pytest.approx(st.a2, rel=1e-10)
    generic = ss.sweep(prm, "omega_z", [4e-4, 8e-4])
    assert generic.n_states.tolist() == [1, 1]
    with pytest.raises(ParameterError, match="not a parameter"):
        ss.sweep(prm, "bogus", [1.0])


def test_branches_split_a_folded_curve() -> None:
    curve = ss.resonance_curve(preset("SET4"), np.linspace(-0.008, 0.002, 400))
    branches = curve.branches()
    assert curve.multivalued
    assert sum(b.size for b in branches) == curve.a1.size
    assert len(branches) == 3  # lower, middle (unstable) and upper branch
    frac = sorted(float(np.mean(curve.stable[b])) for b in branches)
    assert frac[0] < 0.02 and frac[1] > 0.98  # the middle branch is the unstable one
