"""Non-resonant multiple-scales solution (17)-(22), far from p = 1 and w = 1.

Symbols
-------
==========  ================================================================
φ, ϑ        gimbal and plate angles (17), (18)
a1, a2      free-oscillation amplitudes (19), (21): a = a0 exp(−cτ/2)
ψ1, ψ2      slow phases (20), (22)
p, w        drive frequency and plate/gimbal frequency ratio (9)
f0          drive amplitude (the PDF prints it as f1 in (17); read as f0)
α1, α2      cubic stiffness; c1, c2 damping; ωz angular rate; j1..j4 inertia ratios
==========  ================================================================

Every term of (17)-(18) has the form ``C · a1^m · a2^n · cos(k0 τ + k1 ψ1 + k2 ψ2 + χ)``
with constant C, k0, k1, k2, χ. Since a1, a2, ψ1, ψ2 are explicit functions of τ
(19)-(22), the first and second τ-derivatives follow exactly (no finite differences):
with A = C a1^m a2^n and θ the phase,

    A' = −(m c1 + n c2)/2 · A,   A'' = ((m c1 + n c2)/2)² A,
    θ' = k0 + k1 ψ1' + k2 ψ2',   θ'' = k1 ψ1'' + k2 ψ2'',
    (A cos θ)'  = A' cos θ − A θ' sin θ,
    (A cos θ)'' = (A'' − A θ'²) cos θ − (2 A' θ' + A θ'') sin θ.

The first term of (18) is printed ``a2 cos(τ + ψ2)``. The plate's free oscillation
runs at its own frequency w (the other terms of (17)-(18), e.g. cos(τ − 2wτ + ψ1 − 2ψ2)
and α2 a2³ cos(3wτ + 3ψ2)/(32w²), and the frequency correction −3α2a2²/(8w) in (22) all
presuppose it), and the numerical integration of (10)-(11) for FIG3 confirms
``a2 cos(wτ + ψ2)`` (see ``docs/paper-reproduction.md``). That reading is the default;
``literal=True`` keeps the printed one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from gyro_ident.arrays import Real
from gyro_ident.params import GyroParams

__all__ = ["NonresonantMotion", "nonresonant_initial_state", "nonresonant_solution"]



@dataclass(frozen=True)
class _Term:
    """One harmonic C·a1^m·a2^n·cos(k0 τ + k1 ψ1 + k2 ψ2 + χ)."""

    coef: float
    m: int
    n: int
    k0: float
    k1: float
    k2: float
    chi: float = 0.0


@dataclass(frozen=True)
class NonresonantMotion:
    """φ, ϑ of (17)-(18) with exact τ-derivatives, and the slow variables (19)-(22)."""

    tau: Real
    phi: Real
    dphi: Real
    ddphi: Real
    theta: Real
    dtheta: Real
    ddtheta: Real
    a1: Real
    a2: Real
    psi1: Real
    psi2: Real


def _decay_integral(c: float, tau: Real) -> tuple[Real, Real, Real]:
    """(1 − e^{−cτ})/c and its first two τ-derivatives; the c → 0 limit is τ."""
    e = np.exp(-c * tau)
    if c == 0.0:
        return tau.copy(), np.ones_like(tau), np.zeros_like(tau)
    return -np.expm1(-c * tau) / c, e, -c * e


def _slow(prm: GyroParams, tau: Real) -> tuple[Real, ...]:
    """a1, a2 (19), (21) and ψ1, ψ2 with derivatives (20), (22)."""
    w, wz = prm.w, prm.omega_z
    j1, j2, j3, j4 = prm.j1, prm.j2, prm.j3, prm.j4
    a1 = prm.a10 * np.exp(-prm.c1 * tau / 2.0)  # (19)
    a2 = prm.a20 * np.exp(-prm.c2 * tau / 2.0)  # (21)
    i1, di1, ddi1 = _decay_integral(prm.c1, tau)
    i2, di2, ddi2 = _decay_integral(prm.c2, tau)
    k_psi1 = 0.5 * (j1 - (j2 - j3) * (j4 - 1.0) / (w**2 - 1.0)) * wz**2  # (20)
    k_psi2 = (  # (22)
        ((j3 - j2) * w**2 + j4 * ((1.0 + j2 - j3) * w**2 - 1.0)) * wz**2
        / (2.0 * w * (w**2 - 1.0))
    )
    g1 = -3.0 * prm.a10**2 * prm.alpha1 / 8.0  # (20)
    h1 = -prm.a10**2 * j4 / (4.0 * w)  # (22)
    h2 = -3.0 * prm.a20**2 * prm.alpha2 / (8.0 * w)  # (22)
    psi1 = prm.psi10 + g1 * i1 + k_psi1 * tau  # (20)
    dpsi1 = g1 * di1 + k_psi1
    ddpsi1 = g1 * ddi1
    psi2 = prm.psi20 + h1 * i1 + h2 * i2 + k_psi2 * tau  # (22)
    dpsi2 = h1 * di1 + h2 * di2 + k_psi2
    ddpsi2 = h1 * ddi1 + h2 * ddi2
    return a1, a2, psi1, dpsi1, ddpsi1, psi2, dpsi2, ddpsi2


def _terms(prm: GyroParams, literal: bool) -> tuple[list[_Term], list[_Term]]:
    """The harmonics of (17) (gimbal) and (18) (plate)."""
    w, wz, p = prm.w, prm.omega_z, prm.p
    j2, j3, j4 = prm.j2, prm.j3, prm.j4
    h = -np.pi / 2.0  # sin x = cos(x − π/2)
    gimbal = [
        _Term(1.0, 1, 0, 1.0, 1.0, 0.0),  # (17) a1 cos(τ+ψ1)
        _Term(-prm.alpha1 / 32.0, 3, 0, 3.0, 3.0, 0.0),  # (17) −α1a1³cos(3τ+3ψ1)/32
        _Term(j2 / (8.0 * (w - 1.0)), 1, 2, 1.0 - 2.0 * w, 1.0, -2.0),  # (17)
        _Term(-j2 / (8.0 * (w + 1.0)), 1, 2, 1.0 + 2.0 * w, 1.0, 2.0),  # (17)
        _Term((j3 - j2) * w * wz / (w**2 - 1.0), 0, 1, w, 0.0, 1.0, h),  # (17)
        _Term(prm.f0 / (1.0 - p**2), 0, 0, p, 0.0, 0.0, h),  # (17), f1 read as f0
    ]
    plate = [
        _Term(1.0, 0, 1, 1.0 if literal else w, 0.0, 1.0),  # (18) a2 cos(wτ+ψ2)
        _Term(-j4 / (16.0 * (w - 1.0)), 2, 1, 2.0 - w, 2.0, -1.0),  # (18)
        _Term(j4 / (16.0 * (w + 1.0)), 2, 1, 2.0 + w, 2.0, 1.0),  # (18)
        _Term(-prm.alpha2 / (32.0 * w**2), 0, 3, 3.0 * w, 0.0, 3.0),  # (18)
        _Term(-(j4 - 1.0) * wz / (w**2 - 1.0), 1, 0, 1.0, 1.0, 0.0, h),  # (18)
    ]
    return gimbal, plate


def _sum(
    terms: list[_Term], prm: GyroParams, tau: Real, slow: tuple[Real, ...]
) -> tuple[Real, Real, Real]:
    a1, a2, psi1, dpsi1, ddpsi1, psi2, dpsi2, ddpsi2 = slow
    x = np.zeros_like(tau)
    dx = np.zeros_like(tau)
    ddx = np.zeros_like(tau)
    for t in terms:
        amp = t.coef * a1**t.m * a2**t.n
        lam = -(t.m * prm.c1 + t.n * prm.c2) / 2.0  # A'/A
        th = t.k0 * tau + t.k1 * psi1 + t.k2 * psi2 + t.chi
        dth = t.k0 + t.k1 * dpsi1 + t.k2 * dpsi2
        ddth = t.k1 * ddpsi1 + t.k2 * ddpsi2
        cos, sin = np.cos(th), np.sin(th)
        x += amp * cos
        dx += amp * (lam * cos - dth * sin)
        ddx += amp * ((lam**2 - dth**2) * cos - (2.0 * lam * dth + ddth) * sin)
    return x, dx, ddx


def nonresonant_solution(
    tau: ArrayLike, prm: GyroParams, literal: bool = False
) -> NonresonantMotion:
    """Evaluate (17)-(22) and their exact first and second τ-derivatives.

    Parameters
    ----------
    tau : array_like
        Times.
    prm : GyroParams
        Parameters, far from p = 1 and w = 1 (the denominators w ± 1, 1 − p² vanish).
    literal : bool
        If True use (18) as printed, ``a2 cos(τ + ψ2)``; the default uses the reading
        ``a2 cos(wτ + ψ2)`` that the numerical integration confirms.
    """
    tau = np.atleast_1d(np.asarray(tau, dtype=float))
    slow = _slow(prm, tau)
    gimbal, plate = _terms(prm, literal)
    phi, dphi, ddphi = _sum(gimbal, prm, tau, slow)
    theta, dtheta, ddtheta = _sum(plate, prm, tau, slow)
    return NonresonantMotion(tau, phi, dphi, ddphi, theta, dtheta, ddtheta,
                             slow[0], slow[1], slow[2], slow[5])


def nonresonant_initial_state(prm: GyroParams, literal: bool = False) -> Real:
    """State [φ, φ̇, ϑ, ϑ̇] at τ = 0 of (17)-(18): initial conditions (12) for (10)-(11)."""
    m = nonresonant_solution(np.zeros(1), prm, literal)
    return np.array([m.phi[0], m.dphi[0], m.theta[0], m.dtheta[0]])
