"""Identification of the angular rate, (87) and (88).

Symbols
-------
a1, a2      steady-state amplitudes of gimbal and plate
Ψ1, Ψ2      phase lags behind the drive cos(pτ) (59); ``dpsi = Ψ1 − Ψ2``
c2          plate damping; σ2 sense-mode detuning
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["omega_z_87", "omega_z_88", "rate_87", "rate_88"]


#: A float, or an array of floats (the formulas below are plain arithmetic on either).
Value = TypeVar("Value", float, NDArray[np.float64])


def rate_88(a1: Value, a2: Value, c2: float) -> Value:
    """(88) of one measurement: plain arithmetic, so that the same expression also runs
    on arrays (:func:`omega_z_88`) and compiled (the estimator's identification kernel)."""
    return a2 * c2 / a1  # (88)


def rate_87(a1: Value, a2: Value, cos_dpsi: Value, c2: float, sigma2: float) -> Value:
    """(87) of one measurement, given cos(Ψ1 − Ψ2) (see :func:`rate_88`)."""
    return 2.0 * a2 * c2 / ((sigma2 - 2.0) * a1 * cos_dpsi)  # (87)


def omega_z_88(a1: ArrayLike, a2: ArrayLike, c2: float) -> NDArray[np.float64]:
    """ωz = a2 c2 / a1 (88): perfectly tuned (σ2 = 0), Ψ1 − Ψ2 = π."""
    return rate_88(np.asarray(a1, dtype=np.float64), np.asarray(a2, dtype=np.float64), c2)


def omega_z_87(
    a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, c2: float, sigma2: float
) -> NDArray[np.float64]:
    """ωz = 2 a2 c2 / ((σ2 − 2) a1 cos(Ψ1 − Ψ2)) (87), from (77)."""
    return rate_87(np.asarray(a1, dtype=np.float64), np.asarray(a2, dtype=np.float64),
                   np.cos(np.asarray(dpsi, dtype=np.float64)), c2, sigma2)
