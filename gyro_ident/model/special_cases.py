"""The paper's special cases of the steady state: Case 2 (74)-(75), Case 3 (76)-(81),
Case 5 Duffing (86).

Symbols
-------
==========  ================================================================
a1, a2      steady amplitudes of gimbal and plate
Ψ1, Ψ2      modified phases (59)
σ1, σ2      detunings (26); ωz angular rate; f0 drive; c1, c2 damping; α1, α2 cubic
j1, j3      inertia ratios (9) (j2 = j4 = 0 in Cases 2, 3, 5)
G           plate bracket 8σ2 − 8σ1 + j3ωz² − 3α2a2² of (74), (80)
u, v        a2² and a1²
==========  ================================================================

Misprints found (checked against (60)-(63), which follow from (50)-(53)):

* (76): the coupling term is printed ``+(2+σ2)ωz a2 cos(Ψ1−Ψ2)``; (60) with j2 = 0,
  j3 = 1 gives ``−(2+σ2)ωz a2 cos(Ψ1−Ψ2)`` (as (70) has it: ``−j3(2+σ2)…``).
  :func:`case3_residuals` implements the (60)-consistent sign.
* (81): the plate bracket is printed ``(−3α2a2³ + 8σ2 − 8σ1 + ωz²)``; eliminating the
  phases from (76)-(79) gives ``−3α2a2²`` (as in (80)). ``as_printed=True`` evaluates
  the printed form.
* (63): last term sign, see :mod:`gyro_ident.model.steady_state`; (73) and (79) are right.

(74), (75), (80) and (86) agree with (60)-(63) (the first bracket of (75) and (81) reads
as ``X + a2²j3(2+σ2)G/(a1(σ2−2))``, the only dimensionally consistent reading).
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import ArrayLike

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.model.coefficients import slow_flow_coefficients
from gyro_ident.params import GyroParams

__all__ = [
    "case2_solve",
    "case3_residuals",
    "case3_solve",
    "duffing_86_residual",
    "duffing_86_solve",
    "eq74_residual",
    "eq75_residual",
    "eq80_residual",
    "eq81_residual",
]

#: An amplitude argument: one value or an array of them.
Amplitude = float | Real


def _require(cond: bool, what: str) -> None:
    if not cond:
        raise ParameterError(f"this special case needs {what}")


# --------------------------------------------------------------------------- Case 2
def eq74_residual(a1: Amplitude, a2: Amplitude, prm: GyroParams) -> Real:
    """(74) minus one: a2²(16c2² + G²)/(4a1²(σ2−2)²ωz²) − 1, G = 8σ2 − 8σ1 + j3ωz²."""
    a1 = np.asarray(a1, dtype=np.float64)
    a2 = np.asarray(a2, dtype=np.float64)
    s1, s2, wz = prm.sigma1, prm.sigma2, prm.omega_z
    g = 8.0 * s2 - 8.0 * s1 + prm.j3 * wz**2
    return a2**2 * (16.0 * prm.c2**2 + g**2) / (4.0 * a1**2 * (s2 - 2.0) ** 2 * wz**2) - 1.0  # (74)


def eq75_residual(a1: Amplitude, a2: Amplitude, prm: GyroParams) -> Real:
    """(75) divided by 16f0², minus one (zero on a Case 2 steady state)."""
    a1 = np.asarray(a1, dtype=np.float64)
    a2 = np.asarray(a2, dtype=np.float64)
    s1, s2, wz, j1, j3 = prm.sigma1, prm.sigma2, prm.omega_z, prm.j1, prm.j3
    g = 8.0 * s2 - 8.0 * s1 + j3 * wz**2
    x = (4.0 * a1 * j1 * wz**2 - 8.0 * a1 * s1 + a1 * j3 * wz**2
         + a2**2 * j3 * (2.0 + s2) * g / (a1 * (s2 - 2.0)))
    y = 16.0 * (a1**2 * prm.c1 * (s2 - 2.0) - a2**2 * prm.c2 * j3 * (2.0 + s2)) ** 2 / (
        a1**2 * (s2 - 2.0) ** 2)
    return (x**2 + y) / (16.0 * prm.f0**2) - 1.0  # (75)


def case2_solve(prm: GyroParams) -> tuple[complex, complex]:
    """Unique Case 2 steady state (α1 = α2 = 0, j2 = j4 = 0) by a 2×2 complex solve.

    The steady state of (50)-(53) with (59) is linear in A = a·exp(−iΨ):
    [−c1/2 + i(K1−σ1)] A1 − k1 A2 = f0/2,  m A1 + [−c2/2 + i(σ2+K2−σ1)] A2 = 0.

    Returns
    -------
    A1, A2 : complex
        a1 = |A1|, Ψ1 = −arg A1 (same for the plate).
    """
    _require(prm.alpha1 == 0.0 and prm.alpha2 == 0.0 and prm.j2 == 0.0 and prm.j4 == 0.0,
             "alpha1 = alpha2 = 0 and j2 = j4 = 0 (Case 2)")
    s1, s2 = prm.sigma1, prm.sigma2
    k1, m, kk1, kk2 = (float(c) for c in slow_flow_coefficients(prm))  # (70)-(73)
    mat = np.array([[-0.5 * prm.c1 + 1j * (kk1 - s1), -k1],
                    [m, -0.5 * prm.c2 + 1j * (s2 + kk2 - s1)]])
    sol = np.linalg.solve(mat, np.array([prm.f0 / 2.0, 0.0], dtype=complex))
    return complex(sol[0]), complex(sol[1])


# --------------------------------------------------------------------------- Case 3
def _case3(prm: GyroParams) -> None:
    _require(prm.j1 == 0.0 and prm.j2 == 0.0 and prm.j4 == 0.0 and prm.j3 == 1.0,
             "j1 = j2 = j4 = 0 and j3 = 1 (Case 3)")


def case3_residuals(a1: Amplitude, a2: Amplitude, psi1: ArrayLike, psi2: ArrayLike,
                    prm: GyroParams) -> tuple[Real, Real, Real, Real]:
    """Left-hand sides of (76)-(79), with (76)'s coupling sign as (60) implies."""
    _case3(prm)
    a1, a2, psi1, psi2 = (np.asarray(x, dtype=float) for x in (a1, a2, psi1, psi2))
    s1, s2, wz, f0 = prm.sigma1, prm.sigma2, prm.omega_z, prm.f0
    d = psi1 - psi2
    r76 = 2 * f0 * np.cos(psi1) - (2 + s2) * wz * a2 * np.cos(d) + 2 * a1 * prm.c1  # (76)*
    r77 = 2 * (s2 - 2) * wz * a1 * np.cos(d) - 4 * a2 * prm.c2  # (77)
    r78 = (-8 * a1 * s1 - 3 * prm.alpha1 * a1**3 + a1 * wz**2 - 4 * f0 * np.sin(psi1)  # (78)
           + 2 * (2 + s2) * wz * a2 * np.sin(d))
    r79 = (-8 * a2 * s1 + a2 * (-3 * prm.alpha2 * a2**2 + 8 * s2 + wz**2)  # (79)
           - 2 * (s2 - 2) * wz * a1 * np.sin(d))
    return r76, r77, r78, r79


def eq80_residual(a1: Amplitude, a2: Amplitude, prm: GyroParams) -> Real:
    """(80) minus one: a2²(16c2² + G²)/(4a1²(σ2−2)²ωz²) − 1, G = −3α2a2² + 8σ2 − 8σ1 + ωz²."""
    _case3(prm)
    a1 = np.asarray(a1, dtype=np.float64)
    a2 = np.asarray(a2, dtype=np.float64)
    s1, s2, wz = prm.sigma1, prm.sigma2, prm.omega_z
    g = -3.0 * prm.alpha2 * a2**2 + 8.0 * s2 - 8.0 * s1 + wz**2
    return a2**2 * (16.0 * prm.c2**2 + g**2) / (4.0 * a1**2 * (s2 - 2.0) ** 2 * wz**2) - 1.0  # (80)


def eq81_residual(a1: Amplitude, a2: Amplitude, prm: GyroParams,
                  as_printed: bool = False) -> Real:
    """(81) divided by 16f0², minus one.

    ``as_printed=True`` uses the printed plate bracket with −3α2a2³ (a misprint).
    """
    _case3(prm)
    a1 = np.asarray(a1, dtype=np.float64)
    a2 = np.asarray(a2, dtype=np.float64)
    s1, s2, wz = prm.sigma1, prm.sigma2, prm.omega_z
    cub = a2**3 if as_printed else a2**2
    g = -3.0 * prm.alpha2 * cub + 8.0 * s2 - 8.0 * s1 + wz**2
    x = (-3.0 * prm.alpha1 * a1**3 - 8.0 * s1 * a1 + wz**2 * a1
         + a2**2 * (2.0 + s2) * g / (a1 * (s2 - 2.0)))
    y = 16.0 * (prm.c1 * (s2 - 2.0) * a1**2 - prm.c2 * (2.0 + s2) * a2**2) ** 2 / (
        a1**2 * (s2 - 2.0) ** 2)
    return (x**2 + y) / (16.0 * prm.f0**2) - 1.0  # (81)


def case3_solve(prm: GyroParams) -> list[tuple[float, float]]:
    """All (a1, a2) solving (80)-(81), by polynomial roots in u = a2².

    (80) gives v = a1² = u(16c2² + G(u)²)/(4(σ2−2)²ωz²), a cubic in u; substituted into
    (81)·a1²(σ2−2)² this is a polynomial of degree 12 in u whose positive real roots
    (u = 0 is spurious) are the steady states. Roots are taken from the companion
    matrix (``numpy.polynomial``) in a scaled variable and polished by Newton steps.
    """
    _case3(prm)
    s1, s2, wz, f0 = prm.sigma1, prm.sigma2, prm.omega_z, prm.f0
    _require(wz != 0.0, "omega_z != 0 (Case 3 with a moving substrate)")
    scale: float = (f0 / np.sqrt(max(prm.c1 * prm.c2, 1e-300))) ** 2  # energy-bound scale of a2²
    t = Polynomial([0.0, scale])  # u = scale·t
    gpol = -3.0 * prm.alpha2 * t + (8.0 * s2 - 8.0 * s1 + wz**2)  # (80), (81)
    v = t * (16.0 * prm.c2**2 + gpol**2) / (4.0 * (s2 - 2.0) ** 2 * wz**2)  # (80)
    first = (s2 - 2.0) * v * (-3.0 * prm.alpha1 * v - 8.0 * s1 + wz**2) + (2.0 + s2) * t * gpol
    second = 16.0 * (prm.c1 * (s2 - 2.0) * v - prm.c2 * (2.0 + s2) * t) ** 2
    poly = first**2 + second - 16.0 * f0**2 * (s2 - 2.0) ** 2 * v  # (81)·a1²(σ2−2)²
    poly = poly / np.max(np.abs(poly.coef))

    def rel(x: float) -> float:
        """(81)·a1²(σ2−2)² / (16f0²(σ2−2)²v) − 1 evaluated directly (not expanded)."""
        vv, uu = float(v(x)), scale * x
        gg = float(gpol(x))
        fst = (s2 - 2.0) * vv * (-3.0 * prm.alpha1 * vv - 8.0 * s1 + wz**2) + (2.0 + s2) * uu * gg
        snd = 16.0 * (prm.c1 * (s2 - 2.0) * vv - prm.c2 * (2.0 + s2) * uu) ** 2
        return float((fst**2 + snd) / (16.0 * f0**2 * (s2 - 2.0) ** 2 * vv) - 1.0)

    found: list[float] = []
    for r in poly.roots():  # seeds; polished on the direct form, spurious seeds rejected
        if abs(r.imag) > 1e-2 * abs(r) or r.real <= 0.0:
            continue
        x = float(r.real)
        for _ in range(30):
            h = 1e-7 * x
            f = rel(x)
            d = (rel(x + h) - rel(x - h)) / (2.0 * h)
            if d == 0.0 or not np.isfinite(d):
                break
            step = f / d
            x = x - float(np.clip(step, -0.5 * x, 0.5 * x))
            if abs(step) < 1e-14 * x:
                break
        if x > 0.0 and abs(rel(x)) < 1e-9 and all(abs(x - y) > 1e-9 * x for y in found):
            found.append(x)
    return sorted(((float(np.sqrt(float(v(x)))), float(np.sqrt(scale * x))) for x in found),
                  key=lambda p: p[1])


# --------------------------------------------------------------------------- Case 5
def duffing_86_residual(a1: Amplitude, prm: GyroParams) -> Real:
    """(86) divided by 16f0², minus one: a1²(16c1² + (3α1a1² + 8σ1)²)/(16f0²) − 1."""
    a1 = np.asarray(a1, dtype=np.float64)
    return a1**2 * (16.0 * prm.c1**2 + (3.0 * prm.alpha1 * a1**2 + 8.0 * prm.sigma1) ** 2) / (
        16.0 * prm.f0**2) - 1.0  # (86)


def duffing_86_solve(prm: GyroParams) -> list[float]:
    """All gimbal amplitudes a1 > 0 of (86) at ``prm.sigma1`` (ωz = 0, j2 = j4 = 0).

    (86) is a cubic in u = a1²: 9α1²u³ + 48α1σ1u² + (64σ1² + 16c1²)u − 16f0² = 0; its
    positive real roots (one or three) are polished by Newton steps.
    """
    al, c1, f0, s1 = prm.alpha1, prm.c1, prm.f0, prm.sigma1
    coef = [9.0 * al**2, 48.0 * al * s1, 64.0 * s1**2 + 16.0 * c1**2, -16.0 * f0**2]  # (86)
    while len(coef) > 1 and coef[0] == 0.0:
        coef = coef[1:]
    fun = np.poly1d(coef)
    dfun = fun.deriv()
    us: list[float] = []
    for r in (np.roots(coef) if len(coef) > 1 else []):
        if abs(r.imag) > 1e-6 * abs(r) or r.real <= 0.0:
            continue
        u = float(r.real)
        for _ in range(4):
            d = float(dfun(u))
            if d == 0.0:
                break
            u -= float(fun(u)) / d
        if u > 0.0 and all(abs(u - w) > 1e-9 * u for w in us):
            us.append(u)
    return sorted(float(np.sqrt(u)) for u in us)
