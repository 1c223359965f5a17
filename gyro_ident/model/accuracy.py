"""Accuracy measure (23): how well an approximate motion satisfies (10)-(11).

Symbols
-------
==========  ================================================================
δ1, δ2      (1/τmax) ∫0^τmax |Gi(φa, ϑa)| dτ (23), ``delta1``, ``delta2``
G1, G2      left-hand sides of (10), (11) on (φa, ϑa) (:func:`equations.residuals`)
φa, ϑa      an approximate motion: the MSM solution (55)-(56) or (17)-(18), or the
            interpolant of a numerical solution
τmax        total time
==========  ================================================================

The MSM approximations come with exact derivatives (``slow_flow.reconstruct(...,
derivatives=True)``, :mod:`gyro_ident.model.nonresonant`).

A numerical solution evaluated consistently (φ, φ̇ from the integrator, φ̈ from the
right-hand side) satisfies (10)-(11) identically, G = 0. What the paper's NDSolve δ
measures is the residual of the *interpolating function*, i.e. of a function φa(τ)
differentiated as a function. We reproduce that meaning two ways:

``"dense"``
    The DOP853 dense-output polynomial of each step (degree 7 in the step fraction x,
    stored by scipy as alternating x / (1 − x) Horner factors) is differentiated
    analytically once and twice in τ; φa, ϑa are its first and third components, and
    φ̇a, φ̈a, ϑ̇a, ϑ̈a are *their own* derivatives (not the integrator's velocity
    components).
``"hermite"``
    A cubic Hermite interpolant through the integrator's step points (values and
    velocities), as Mathematica's InterpolatingFunction stores an NDSolve result;
    differentiated as a piecewise cubic.

The integral is a uniform-grid trapezoid rule with ``points_per_period`` samples per
2π (the integrand oscillates and has kinks, so a high-order rule buys nothing).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicHermiteSpline

from gyro_ident.arrays import Real
from gyro_ident.errors import ConvergenceError
from gyro_ident.model.equations import residuals
from gyro_ident.model.nonresonant import nonresonant_solution
from gyro_ident.model.slow_flow import integrate_slow_flow, msm_initial_state, reconstruct
from gyro_ident.params import GyroParams

__all__ = [
    "Deltas",
    "NumericalInterpolant",
    "delta_measure",
    "delta_msm_nonresonant",
    "delta_msm_resonant",
    "delta_numeric",
    "fast_rhs",
    "integrate_interpolant",
    "quadrature_grid",
]

Method = Literal["dense", "hermite"]


@dataclass(frozen=True)
class Deltas:
    """The two error measures δ1, δ2 of (23)."""

    delta1: float
    delta2: float


def quadrature_grid(tau_max: float, points_per_period: int = 64) -> Real:
    """Uniform grid on [0, τmax] with ``points_per_period`` samples per 2π."""
    n = max(int(np.ceil(tau_max / (2.0 * np.pi) * points_per_period)), 2) + 1
    return np.linspace(0.0, tau_max, n)


def delta_measure(tau: Real, g1: ArrayLike, g2: ArrayLike) -> Deltas:
    """δi = (1/τmax) ∫ |Gi| dτ (23) by the trapezoid rule on the samples ``tau``."""
    span = float(tau[-1] - tau[0])
    d1 = float(np.trapezoid(np.abs(np.asarray(g1)), tau)) / span  # (23)
    d2 = float(np.trapezoid(np.abs(np.asarray(g2)), tau)) / span  # (23)
    return Deltas(d1, d2)


def delta_msm_resonant(prm: GyroParams, tau_max: float, points_per_period: int = 64) -> Deltas:
    """δ of the resonant MSM solution (55)-(56) with (50)-(53), exact derivatives."""
    tau = quadrature_grid(tau_max, points_per_period)
    sf = integrate_slow_flow(prm, tau)
    phi, dphi, ddphi, th, dth, ddth = reconstruct(tau, sf.b1, sf.b2, prm, derivatives=True)
    g1, g2 = residuals(tau, phi, dphi, ddphi, th, dth, ddth, prm)
    return delta_measure(tau, g1, g2)


def delta_msm_nonresonant(
    prm: GyroParams, tau_max: float, points_per_period: int = 64, literal: bool = False
) -> Deltas:
    """δ of the non-resonant solution (17)-(22), exact derivatives."""
    tau = quadrature_grid(tau_max, points_per_period)
    m = nonresonant_solution(tau, prm, literal)
    g1, g2 = residuals(tau, m.phi, m.dphi, m.ddphi, m.theta, m.dtheta, m.ddtheta, prm)
    return delta_measure(tau, g1, g2)


@dataclass(frozen=True)
class NumericalInterpolant:
    """A DOP853 solution of (10)-(11) with its dense output kept per step."""

    t_steps: Real  # step boundaries, shape (n + 1,)
    y_steps: Real  # state at the step boundaries, shape (n + 1, 4)
    coef: Real  # dense-output Horner factors F, shape (n, k, 4)
    y_old: Real  # state at each step start, shape (n, 4)
    h: Real  # step sizes, shape (n,)

    def evaluate(self, tau: ArrayLike, method: Method = "dense") -> tuple[Real, ...]:
        """(φa, φ̇a, φ̈a, ϑa, ϑ̇a, ϑ̈a): the interpolant and its own τ-derivatives."""
        tau = np.asarray(tau, dtype=float)
        if method == "hermite":
            out: list[Real] = []
            for k in (0, 2):
                spl = CubicHermiteSpline(self.t_steps, self.y_steps[:, k], self.y_steps[:, k + 1])
                out += [spl(tau), spl(tau, 1), spl(tau, 2)]
            return tuple(out)
        if method != "dense":
            raise ValueError(f"method must be 'dense' or 'hermite', got {method!r}")
        idx = np.clip(np.searchsorted(self.t_steps, tau, side="right") - 1, 0, len(self.h) - 1)
        h = self.h[idx][:, None]
        x = ((tau - self.t_steps[idx]) / self.h[idx])[:, None]
        y = np.zeros((tau.size, 4))
        dy = np.zeros_like(y)
        ddy = np.zeros_like(y)
        coef = self.coef[idx]
        for i in range(coef.shape[1]):  # scipy's Dop853DenseOutput, with derivatives in x
            f = coef[:, coef.shape[1] - 1 - i, :]
            g, dg = (x, 1.0) if i % 2 == 0 else (1.0 - x, -1.0)
            u = y + f
            ddy = ddy * g + 2.0 * dy * dg
            dy = dy * g + u * dg
            y = u * g
        y = y + self.y_old[idx]
        dy = dy / h
        ddy = ddy / h**2
        return y[:, 0], dy[:, 0], ddy[:, 0], y[:, 2], dy[:, 2], ddy[:, 2]


def fast_rhs(prm: GyroParams) -> Callable[[float, Real], Real]:
    """Scalar transcription of (10)-(11) for ``solve_ivp`` (10-25× faster per call than
    :func:`gyro_ident.model.equations.rhs`, which the tests check it against)."""
    j1, j2, j3, j4 = prm.j1, prm.j2, prm.j3, prm.j4
    wz, p, f0 = prm.omega_z, prm.p, prm.f0
    k1 = 1.0 + j1 * wz**2
    k2 = prm.w**2 + j4 * wz**2
    g1 = (j2 - j3) * wz
    g2 = (1.0 - j4) * wz
    al1, al2, c1, c2 = prm.alpha1, prm.alpha2, prm.c1, prm.c2
    sin = math.sin

    def f(tau: float, y: Real) -> Real:
        phi, dphi, th, dth = y.tolist()
        ddphi = -(k1 * phi - al1 * phi**3 + (c1 + 2.0 * j2 * th * dth) * dphi  # (10)
                  + g1 * dth - f0 * sin(p * tau))
        ddth = -((k2 - j4 * dphi**2) * th - al2 * th**3 + c2 * dth + g2 * dphi)  # (11)
        return np.array([dphi, ddphi, dth, ddth])

    return f


def integrate_interpolant(
    prm: GyroParams,
    tau_max: float,
    y0: ArrayLike | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-13,
) -> NumericalInterpolant:
    """Integrate (10)-(11) with DOP853 on [0, τmax] and keep the dense output.

    ``y0`` defaults to :func:`gyro_ident.model.slow_flow.msm_initial_state`.

    Raises
    ------
    ConvergenceError
        If the integrator fails.
    """
    start = msm_initial_state(prm) if y0 is None else np.asarray(y0, dtype=float)
    sol = solve_ivp(fast_rhs(prm), (0.0, float(tau_max)), start, method="DOP853",
                    dense_output=True, rtol=rtol, atol=atol)
    if not sol.success or sol.sol is None:
        raise ConvergenceError(f"integration of (10)-(11) failed: {sol.message}")
    interps = sol.sol.interpolants
    coef = np.stack([ip.F for ip in interps])
    y_old = np.stack([ip.y_old for ip in interps])
    h = np.array([ip.h for ip in interps])
    ys = sol.y.T
    return NumericalInterpolant(np.asarray(sol.t), ys, coef, y_old, h)


def delta_numeric(
    prm: GyroParams,
    interp: NumericalInterpolant,
    tau_max: float,
    method: Method = "dense",
    points_per_period: int = 64,
) -> Deltas:
    """δ (23) of the interpolant of a numerical solution (see the module docstring)."""
    tau = quadrature_grid(tau_max, points_per_period)
    phi, dphi, ddphi, th, dth, ddth = interp.evaluate(tau, method)
    g1, g2 = residuals(tau, phi, dphi, ddphi, th, dth, ddth, prm)
    return delta_measure(tau, g1, g2)

