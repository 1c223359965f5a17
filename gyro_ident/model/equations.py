"""Equations of motion (10)-(11): the ground truth of the whole project.

Symbols
-------
========  =========================================================
φ, ϑ      gimbal and plate angles (dimensionless Φ, Θ), ``phi``, ``theta``
τ         dimensionless time ω1 t, ``tau``
p, w      drive frequency ratio and plate/gimbal frequency ratio (9), (26)
ωz        dimensionless angular rate ``omega_z``
c1, c2    damping; α1, α2 cubic (soft) stiffness; j1..j4 inertia ratios
f0        drive amplitude
kq        quadrature stiffness (E1)-(E2) of docs/device-errors.md (``prm.kq``)
fp, pp    sense pilot tone fp sin(pp τ + ψp) on the right of (11), (E4) (optional)
========  =========================================================

With ``prm.kq`` = 0 and no pilot these are exactly the paper's (10)-(11).

The state vector is ``y = [φ, φ̇, ϑ, ϑ̇]``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gyro_ident.params import GyroParams

__all__ = ["accelerations", "residuals", "rhs"]


def accelerations(
    tau: ArrayLike,
    phi: ArrayLike,
    dphi: ArrayLike,
    theta: ArrayLike,
    dtheta: ArrayLike,
    prm: GyroParams,
    omega_z: ArrayLike | None = None,
    pilot: tuple[float, float, float] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (φ̈, ϑ̈) from (10)-(11) solved for the second derivatives.

    Parameters
    ----------
    tau, phi, dphi, theta, dtheta : array_like
        Time and state (broadcast together).
    prm : GyroParams
        Parameters.
    omega_z : array_like, optional
        Angular rate ωz(τ); defaults to ``prm.omega_z``.
    pilot : (fp, pp, ψp), optional
        Sense pilot tone fp sin(pp τ + ψp) on the right of (11), (E4).
    """
    wz = prm.omega_z if omega_z is None else np.asarray(omega_z, dtype=float)
    tau = np.asarray(tau, dtype=float)
    phi = np.asarray(phi, dtype=float)
    dphi = np.asarray(dphi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    dtheta = np.asarray(dtheta, dtype=float)
    j1, j2, j3, j4 = prm.j1, prm.j2, prm.j3, prm.j4
    ddphi = -(  # (10)
        (1.0 + j1 * wz**2) * phi
        - prm.alpha1 * phi**3
        + (prm.c1 + 2.0 * j2 * theta * dtheta) * dphi
        + (j2 - j3) * wz * dtheta
        - prm.f0 * np.sin(prm.p * tau)
    )
    ddtheta = -(  # (11)
        (prm.w**2 + j4 * wz**2 - j4 * dphi**2) * theta
        - prm.alpha2 * theta**3
        + prm.c2 * dtheta
        + (1.0 - j4) * wz * dphi
    )
    if prm.kq != 0.0:
        ddphi = ddphi - j3 * prm.kq * theta  # (E1)
        ddtheta = ddtheta - prm.kq * phi  # (E2)
    if pilot is not None:
        fp, pp, psi_p = pilot
        ddtheta = ddtheta + fp * np.sin(pp * tau + psi_p)  # (E4)
    return ddphi, ddtheta


def rhs(tau: float, y: NDArray[np.float64], prm: GyroParams) -> NDArray[np.float64]:
    """First-order form of (10)-(11) for ``scipy.integrate.solve_ivp``."""
    ddphi, ddtheta = accelerations(tau, y[0], y[1], y[2], y[3], prm)
    return np.array([y[1], float(ddphi), y[3], float(ddtheta)])


def residuals(
    tau: ArrayLike,
    phi: ArrayLike,
    dphi: ArrayLike,
    ddphi: ArrayLike,
    theta: ArrayLike,
    dtheta: ArrayLike,
    ddtheta: ArrayLike,
    prm: GyroParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Left-hand sides G1, G2 of (10)-(11) evaluated on a (possibly approximate) motion.

    These are the integrands of the accuracy measure (23); an exact solution gives zero.
    """
    acc_phi, acc_theta = accelerations(tau, phi, dphi, theta, dtheta, prm)
    g1 = np.asarray(ddphi, dtype=float) - acc_phi  # G1, left side of (10)
    g2 = np.asarray(ddtheta, dtype=float) - acc_theta  # G2, left side of (11)
    return g1, g2
