"""Identification of the angular rate, (87) and (88).

Symbols
-------
a1, a2      steady-state amplitudes of gimbal and plate
Ψ1, Ψ2      phase lags behind the drive cos(pτ) (59); ``dpsi = Ψ1 − Ψ2``
c2          plate damping; σ2 sense-mode detuning
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["omega_z_87", "omega_z_88"]


def omega_z_88(a1: ArrayLike, a2: ArrayLike, c2: float) -> NDArray[np.float64]:
    """ωz = a2 c2 / a1 (88): perfectly tuned (σ2 = 0), Ψ1 − Ψ2 = π."""
    out: NDArray[np.float64] = np.asarray(a2, dtype=float) * c2 / np.asarray(  # (88)
        a1, dtype=float)
    return out


def omega_z_87(
    a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, c2: float, sigma2: float
) -> NDArray[np.float64]:
    """ωz = 2 a2 c2 / ((σ2 − 2) a1 cos(Ψ1 − Ψ2)) (87), from (77)."""
    a1 = np.asarray(a1, dtype=float)
    a2 = np.asarray(a2, dtype=float)
    out: NDArray[np.float64] = 2.0 * a2 * c2 / (  # (87)
        (sigma2 - 2.0) * a1 * np.cos(np.asarray(dpsi, dtype=float)))
    return out
