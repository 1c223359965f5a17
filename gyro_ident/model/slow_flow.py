"""Modulation equations (50)-(53), their autonomous form (59), reconstruction (55)-(56).

Symbols
-------
==========  ================================================================
a1, a2      slow amplitudes of gimbal and plate (49)
ψ1, ψ2      slow phases (49): φ ≈ a1 cos(τ + ψ1), ϑ ≈ a2 cos(τ + ψ2) (55)-(56)
B1, B2      complex amplitudes a·exp(iψ) (49), ``b1``, ``b2``
Ψ1, Ψ2      modified phases (59): ψ = σ1 τ − Ψ, lags behind cos(pτ)
A1, A2      rotating-frame amplitudes B·exp(−iσ1τ) = a·exp(−iΨ)
σ1, σ2      detunings (26); ωz angular rate; f0 drive; c damping; α cubic; j inertia
==========  ================================================================

The paper writes the slow flow in polar form (50)-(53). Multiplying
``ȧ + i a ψ̇`` by ``exp(iψ)`` turns it into a polynomial in B1, B2 and their conjugates,

    Ḃ1 = −(f0/2) e^{iσ1τ} − k1 B2 − ½c1 B1 + i(j2/4) B2² B̄1 − ⅜ iα1 |B1|² B1
         + i K1 B1                                                     (50)+i(52)
    Ḃ2 = m B1 − ½c2 B2 + iσ2 B2 − ⅜ iα2 |B2|² B2 + i K2 B2
         − i(j4/4)|B1|² B2 + i(j4/8) B1² B̄2                            (51)+i(53)

with k1, m, K1, K2 (K1, K2 include ωz²) from
:func:`gyro_ident.model.coefficients.slow_flow_coefficients`. This form has no singularity
at a = 0 and is what the integrators use; :func:`modulation_polar` keeps (50)-(53)
literally for cross-checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from gyro_ident.arrays import Complex, Real
from gyro_ident.errors import ConvergenceError
from gyro_ident.model.coefficients import slow_flow_coefficients
from gyro_ident.params import GyroParams

__all__ = [
    "SlowFlowSolution",
    "autonomous_jacobian",
    "autonomous_rhs",
    "integrate_slow_flow",
    "modulation_polar",
    "msm_initial_state",
    "reconstruct",
    "slow_flow_complex",
]



def modulation_polar(
    tau: ArrayLike,
    a1: ArrayLike,
    a2: ArrayLike,
    psi1: ArrayLike,
    psi2: ArrayLike,
    prm: GyroParams,
) -> tuple[Real, Real, Real, Real]:
    """The modulation equations exactly as printed, (50)-(53).

    Returns
    -------
    da1, da2, a1_dpsi1, a2_dpsi2 : ndarray
        ȧ1, ȧ2, a1·ψ̇1 and a2·ψ̇2.
    """
    tau, a1, a2, psi1, psi2 = (np.asarray(x, dtype=float) for x in (tau, a1, a2, psi1, psi2))
    s1, s2, wz = prm.sigma1, prm.sigma2, prm.omega_z
    j1, j2, j3, j4 = prm.j1, prm.j2, prm.j3, prm.j4
    d = psi1 - psi2
    da1 = (  # (50)
        -prm.f0 / 2.0 * np.cos(s1 * tau - psi1)
        - (j2 - j3) / 4.0 * (2.0 + s2) * wz * a2 * np.cos(d)
        - 0.5 * prm.c1 * a1
        + j2 / 4.0 * a1 * a2**2 * np.sin(2.0 * d)
    )
    da2 = (  # (51)
        -0.25 * (j4 - 1.0) * (s2 - 2.0) * wz * a1 * np.cos(d)
        - 0.5 * prm.c2 * a2
        - j4 / 8.0 * a1**2 * a2 * np.sin(2.0 * d)
    )
    a1dpsi1 = (  # (52)
        -3.0 / 8.0 * prm.alpha1 * a1**3
        + (4.0 * j1 + (j2 - j3) * (j4 - 1.0)) / 8.0 * wz**2 * a1
        + j2 / 4.0 * a1 * a2**2 * np.cos(2.0 * d)
        - prm.f0 / 2.0 * np.sin(s1 * tau - psi1)
        + (j2 - j3) / 4.0 * (2.0 + s2) * wz * a2 * np.sin(d)
    )
    a2dpsi2 = (  # (53)
        s2 * a2
        - 3.0 / 8.0 * prm.alpha2 * a2**3
        + wz**2 / 8.0 * (j3 - j2 + (4.0 + j2 - j3) * j4) * a2
        + j4 / 8.0 * a1**2 * a2 * (np.cos(2.0 * d) - 2.0)
        - (j4 - 1.0) / 4.0 * (s2 - 2.0) * wz * a1 * np.sin(d)
    )
    return da1, da2, a1dpsi1, a2dpsi2


def slow_flow_complex(
    tau: ArrayLike,
    b1: ArrayLike,
    b2: ArrayLike,
    prm: GyroParams,
    omega_z: ArrayLike | None = None,
) -> tuple[Complex, Complex]:
    """Complex form of (50)-(53): returns (Ḃ1, Ḃ2).

    ``omega_z`` may be given as an array (a time-varying rate, quasi-static in the slow
    flow); it defaults to ``prm.omega_z``.
    """
    wz = prm.omega_z if omega_z is None else np.asarray(omega_z, dtype=float)
    b1 = np.asarray(b1, dtype=complex)
    b2 = np.asarray(b2, dtype=complex)
    k1, m, kk1, kk2 = slow_flow_coefficients(prm, omega_z=wz)
    n1 = (b1 * b1.conj()).real
    n2 = (b2 * b2.conj()).real
    db1 = (  # (50) + i (52), times exp(iψ1)
        -prm.f0 / 2.0 * np.exp(1j * prm.sigma1 * np.asarray(tau, dtype=float))
        - k1 * b2
        - 0.5 * prm.c1 * b1
        + 0.25j * prm.j2 * b2**2 * b1.conj()
        - 0.375j * prm.alpha1 * n1 * b1
        + 1j * kk1 * b1
    )
    db2 = (  # (51) + i (53), times exp(iψ2)
        m * b1
        - 0.5 * prm.c2 * b2
        + 1j * prm.sigma2 * b2
        - 0.375j * prm.alpha2 * n2 * b2
        + 1j * kk2 * b2
        - 0.25j * prm.j4 * n1 * b2
        + 0.125j * prm.j4 * b1**2 * b2.conj()
    )
    return db1, db2


def autonomous_rhs(a1c: ArrayLike, a2c: ArrayLike, prm: GyroParams) -> tuple[Complex, Complex]:
    """Autonomous slow flow after (59) in the rotating frame A = B·exp(−iσ1τ).

    ``A = a·exp(−iΨ)``, so a fixed point gives the steady state (60)-(63).
    """
    a1c = np.asarray(a1c, dtype=complex)
    a2c = np.asarray(a2c, dtype=complex)
    db1, db2 = slow_flow_complex(0.0, a1c, a2c, prm)
    return db1 - 1j * prm.sigma1 * a1c, db2 - 1j * prm.sigma1 * a2c  # (59)


def _wirtinger(
    b1: Complex, b2: Complex, prm: GyroParams
) -> tuple[Complex, Complex, Complex, Complex, Complex, Complex, Complex, Complex]:
    """∂F/∂B and ∂F/∂B̄ of the complex slow flow (constant ωz)."""
    k1, m, kk1, kk2 = slow_flow_coefficients(prm)
    n1 = (b1 * b1.conj()).real
    n2 = (b2 * b2.conj()).real
    zero = np.zeros_like(b1)
    f1_b1 = -0.5 * prm.c1 - 0.75j * prm.alpha1 * n1 + 1j * kk1 + zero
    f1_b1c = 0.25j * prm.j2 * b2**2 - 0.375j * prm.alpha1 * b1**2
    f1_b2 = -k1 + 0.5j * prm.j2 * b2 * b1.conj()
    f1_b2c = zero
    f2_b1 = m - 0.25j * prm.j4 * b1.conj() * b2 + 0.25j * prm.j4 * b1 * b2.conj()
    f2_b1c = -0.25j * prm.j4 * b1 * b2
    f2_b2 = (
        -0.5 * prm.c2 + 1j * prm.sigma2 - 0.75j * prm.alpha2 * n2 + 1j * kk2
        - 0.25j * prm.j4 * n1 + zero
    )
    f2_b2c = -0.375j * prm.alpha2 * b2**2 + 0.125j * prm.j4 * b1**2
    return f1_b1, f1_b1c, f1_b2, f1_b2c, f2_b1, f2_b1c, f2_b2, f2_b2c


def autonomous_jacobian(a1c: complex, a2c: complex, prm: GyroParams) -> Real:
    """Real 4×4 Jacobian of :func:`autonomous_rhs` in (Re A1, Im A1, Re A2, Im A2).

    Its eigenvalues decide the stability of a steady state: stable when all real parts
    are negative.
    """
    b1 = np.asarray(a1c, dtype=complex)
    b2 = np.asarray(a2c, dtype=complex)
    w = _wirtinger(b1, b2, prm)
    f1_b1 = w[0] - 1j * prm.sigma1
    f2_b2 = w[6] - 1j * prm.sigma1
    rows = ((f1_b1, w[1], w[2], w[3]), (w[4], w[5], f2_b2, w[7]))
    jac = np.empty((4, 4))
    for i, (d_b1, d_b1c, d_b2, d_b2c) in enumerate(rows):
        # ∂/∂x = ∂/∂A + ∂/∂Ā, ∂/∂y = i(∂/∂A − ∂/∂Ā)
        cols = (d_b1 + d_b1c, 1j * (d_b1 - d_b1c), d_b2 + d_b2c, 1j * (d_b2 - d_b2c))
        for j, c in enumerate(cols):
            cz = complex(c)
            jac[2 * i, j] = cz.real
            jac[2 * i + 1, j] = cz.imag
    return jac


@dataclass(frozen=True)
class SlowFlowSolution:
    """Complex amplitudes B1(τ), B2(τ) of the modulation problem (50)-(54)."""

    tau: Real
    b1: Complex
    b2: Complex

    @property
    def a1(self) -> Real:
        """Gimbal amplitude a1 = |B1| (49)."""
        return np.abs(self.b1)

    @property
    def a2(self) -> Real:
        """Plate amplitude a2 = |B2| (49)."""
        return np.abs(self.b2)

    @property
    def psi1(self) -> Real:
        """Gimbal slow phase ψ1 = arg B1 (49), unwrapped."""
        return np.unwrap(np.angle(self.b1))

    @property
    def psi2(self) -> Real:
        """Plate slow phase ψ2 = arg B2 (49), unwrapped."""
        return np.unwrap(np.angle(self.b2))


def integrate_slow_flow(
    prm: GyroParams,
    tau_eval: ArrayLike,
    rtol: float = 1e-10,
    atol: float = 1e-14,
) -> SlowFlowSolution:
    """Integrate the modulation problem (50)-(54) and return B1, B2 at ``tau_eval``.

    Integrates the autonomous form (no fast rotation) with DOP853 and rotates back.

    Raises
    ------
    ConvergenceError
        If the integrator fails.
    """
    tau_eval = np.asarray(tau_eval, dtype=float)
    b10 = prm.a10 * np.exp(1j * prm.psi10)  # (54)
    b20 = prm.a20 * np.exp(1j * prm.psi20)  # (54)

    def fun(_t: float, y: Real) -> Real:
        d1, d2 = autonomous_rhs(y[0] + 1j * y[1], y[2] + 1j * y[3], prm)
        return np.array([d1.real, d1.imag, d2.real, d2.imag])

    y0 = np.array([b10.real, b10.imag, b20.real, b20.imag])
    span = (0.0, float(tau_eval[-1])) if tau_eval.size else (0.0, 0.0)
    sol = solve_ivp(fun, span, y0, method="DOP853", t_eval=tau_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise ConvergenceError(f"slow-flow integration failed: {sol.message}")
    rot = np.exp(1j * prm.sigma1 * tau_eval)
    return SlowFlowSolution(tau_eval, (sol.y[0] + 1j * sol.y[1]) * rot,
                            (sol.y[2] + 1j * sol.y[3]) * rot)


def _second_derivative(
    tau: Real, b1: Complex, b2: Complex, db1: Complex, db2: Complex, prm: GyroParams
) -> tuple[Complex, Complex]:
    """B̈ along the flow: ∂τF + Σ (∂F/∂B Ḃ + ∂F/∂B̄ conj Ḃ), exactly."""
    w = _wirtinger(b1, b2, prm)
    s1 = prm.sigma1
    dd1 = (
        -prm.f0 / 2.0 * 1j * s1 * np.exp(1j * s1 * tau)
        + w[0] * db1 + w[1] * db1.conj() + w[2] * db2 + w[3] * db2.conj()
    )
    dd2 = w[4] * db1 + w[5] * db1.conj() + w[6] * db2 + w[7] * db2.conj()
    return dd1, dd2


def reconstruct(
    tau: ArrayLike,
    b1: ArrayLike,
    b2: ArrayLike,
    prm: GyroParams,
    derivatives: bool = False,
) -> tuple[Real, ...]:
    """The approximate motion (55)-(56) from the complex amplitudes.

    With ``derivatives=True`` also returns the exact first and second τ-derivatives of
    (55)-(56) along the slow flow (50)-(53) (no finite differences), as needed by the
    accuracy measure (23): ``(φ, φ̇, φ̈, ϑ, ϑ̇, ϑ̈)``. Otherwise ``(φ, ϑ)``.
    """
    tau = np.asarray(tau, dtype=float)
    b1 = np.asarray(b1, dtype=complex)
    b2 = np.asarray(b2, dtype=complex)
    e1 = np.exp(1j * tau)
    e3 = e1**3
    q1 = -prm.alpha1 / 32.0 * b1**3 - prm.j2 / 16.0 * b1 * b2**2  # 3rd harmonic of (55)
    q2 = prm.j4 / 32.0 * b1**2 * b2 - prm.alpha2 / 32.0 * b2**3  # 3rd harmonic of (56)
    phi = (b1 * e1 + q1 * e3).real  # (55)
    theta = (b2 * e1 + q2 * e3).real  # (56)
    if not derivatives:
        return phi, theta
    db1, db2 = slow_flow_complex(tau, b1, b2, prm)
    dd1, dd2 = _second_derivative(tau, b1, b2, db1, db2, prm)
    a1, j2, j4, a2 = prm.alpha1, prm.j2, prm.j4, prm.alpha2
    dq1 = -a1 / 32.0 * 3.0 * b1**2 * db1 - j2 / 16.0 * (db1 * b2**2 + 2.0 * b1 * b2 * db2)
    ddq1 = -a1 / 32.0 * (6.0 * b1 * db1**2 + 3.0 * b1**2 * dd1) - j2 / 16.0 * (
        dd1 * b2**2 + 4.0 * db1 * b2 * db2 + 2.0 * b1 * db2**2 + 2.0 * b1 * b2 * dd2
    )
    dq2 = j4 / 32.0 * (2.0 * b1 * db1 * b2 + b1**2 * db2) - a2 / 32.0 * 3.0 * b2**2 * db2
    ddq2 = j4 / 32.0 * (
        2.0 * db1**2 * b2 + 2.0 * b1 * dd1 * b2 + 4.0 * b1 * db1 * db2 + b1**2 * dd2
    ) - a2 / 32.0 * (6.0 * b2 * db2**2 + 3.0 * b2**2 * dd2)
    # d/dτ Re[X e^{inτ}] = Re[(Ẋ + inX) e^{inτ}];  d²: Re[(Ẍ + 2inẊ − n²X) e^{inτ}]
    dphi = ((db1 + 1j * b1) * e1 + (dq1 + 3j * q1) * e3).real
    ddphi = ((dd1 + 2j * db1 - b1) * e1 + (ddq1 + 6j * dq1 - 9.0 * q1) * e3).real
    dtheta = ((db2 + 1j * b2) * e1 + (dq2 + 3j * q2) * e3).real
    ddtheta = ((dd2 + 2j * db2 - b2) * e1 + (ddq2 + 6j * dq2 - 9.0 * q2) * e3).real
    return phi, dphi, ddphi, theta, dtheta, ddtheta


def msm_initial_state(prm: GyroParams) -> Real:
    """Initial state [φ, φ̇, ϑ, ϑ̇] of (10)-(12) compatible with (54) through (55)-(56)."""
    b10 = np.array([prm.a10 * np.exp(1j * prm.psi10)])
    b20 = np.array([prm.a20 * np.exp(1j * prm.psi20)])
    phi, dphi, _, theta, dtheta, _ = reconstruct(np.zeros(1), b10, b20, prm, derivatives=True)
    return np.array([phi[0], dphi[0], theta[0], dtheta[0]])
