"""The coefficients of the slow flow (50)-(53): the one place they are computed.

Symbols
-------
==========  ================================================================
k1          Coriolis coupling of the plate into the gimbal, (j2−j3)(2+σ2)ωz/4 (50), (52)
m           Coriolis coupling of the gimbal into the plate, −(j4−1)(σ2−2)ωz/4 (51), (53)
K1          ωz² frequency shift of the gimbal, (4j1 + (j2−j3)(j4−1))ωz²/8 (52)
K2          ωz² frequency shift of the plate, (j3 − j2 + (4+j2−j3)j4)ωz²/8 (53)
j1..j4      inertia ratios (9); σ2 sense detuning (26); ωz angular rate (9)
==========  ================================================================

In complex form (see :mod:`gyro_ident.model.slow_flow`) the linear part of the slow flow is

    Ḃ1 = … − k1 B2 + i K1 B1 …,     Ḃ2 = m B1 + … + i K2 B2 …

:func:`coefficients_kernel` is plain arithmetic on its arguments, so it takes floats or
numpy arrays (broadcast) and compiles unchanged under numba (the ``msm`` engine of
:mod:`gyro_ident.sim` calls it from its compiled kernel). :func:`slow_flow_coefficients` is the
convenience form taking a :class:`~gyro_ident.params.GyroParams`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.params import GyroParams

__all__ = [
    "SlowFlowCoefficients",
    "coefficients_kernel",
    "loaded_gimbal_rate",
    "slow_flow_coefficients",
]

Value = float | Real


class SlowFlowCoefficients(NamedTuple):
    """k1, m, K1, K2 of (50)-(53) (floats, or arrays broadcast over σ2 and ωz)."""

    k1: Value
    m: Value
    K1: Value
    K2: Value


def coefficients_kernel(
    j1: float, j2: float, j3: float, j4: float, sigma2: Value, omega_z: Value
) -> tuple[Value, Value, Value, Value]:
    """(k1, m, K1, K2) of the slow flow for inertia ratios j1..j4, σ2 and ωz.

    Numba-compatible: called compiled by the ``msm`` engine and from Python by everything
    else.
    """
    k1 = (j2 - j3) * (2.0 + sigma2) * omega_z / 4.0  # (50), (52)
    m = -(j4 - 1.0) * (sigma2 - 2.0) * omega_z / 4.0  # (51), (53)
    kk1 = (4.0 * j1 + (j2 - j3) * (j4 - 1.0)) / 8.0 * omega_z * omega_z  # (52)
    kk2 = (j3 - j2 + (4.0 + j2 - j3) * j4) / 8.0 * omega_z * omega_z  # (53)
    return k1, m, kk1, kk2


def slow_flow_coefficients(
    prm: GyroParams, omega_z: Value | None = None, sigma2: Value | None = None
) -> SlowFlowCoefficients:
    """k1, m, K1, K2 of (50)-(53) for the device ``prm``.

    Parameters
    ----------
    prm : GyroParams
        The device (j1..j4; ``omega_z`` and ``sigma2`` are the defaults).
    omega_z, sigma2 : float or ndarray, optional
        Override ωz and σ2 (arrays broadcast).
    """
    wz = prm.omega_z if omega_z is None else omega_z
    s2 = prm.sigma2 if sigma2 is None else sigma2
    if isinstance(wz, np.ndarray) or isinstance(s2, np.ndarray):
        wz = np.asarray(wz, dtype=np.float64)
        s2 = np.asarray(s2, dtype=np.float64)
    return SlowFlowCoefficients(*coefficients_kernel(prm.j1, prm.j2, prm.j3, prm.j4, s2, wz))


def loaded_gimbal_rate(prm: GyroParams, omega_z: float | None = None,
                       sigma2: float | None = None) -> float:
    """μ1 = c1/2 + Re(k1 m/(c2/2 − iν)), ν = σ2 + K2 − σ1: the gimbal's amplitude rate.

    With the plate slaved to the gimbal (Ȧ2 = 0 in the linear part of (51), (53):
    A2 = m A1/(c2/2 − iν)), the Coriolis coupling −k1 A2 of (50) adds k1 m/(c2/2 − iν) to
    the gimbal's damping c1/2. Cubic terms are left out (small amplitudes).
    """
    s2 = prm.sigma2 if sigma2 is None else sigma2
    k1, m, _, kk2 = (float(c) for c in slow_flow_coefficients(prm, omega_z=omega_z,
                                                                sigma2=s2))
    den = complex(0.5 * prm.c2, -(s2 + kk2 - prm.sigma1))
    return 0.5 * prm.c1 + ((k1 * m / den).real if den != 0 else 0.0)
