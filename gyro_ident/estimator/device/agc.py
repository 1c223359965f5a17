"""The gimbal damping c1 tracked from the AGC effort of a PLL/AGC drive (E11).

Symbols (dimensionless; docs/device-errors.md)
----------------------------------------------
==========  ================================================================
f           drive amplitude set by the AGC (the effort), force f sin θ on (10)
Fd          drive force phasor −i f: f sin θ = Re[Fd e^{iθ}]
Bφ, Bϑ      drive and sense phasors at the drive frequency p
G           coupling of the plate into (E1) at p: i p (j2 − j3) ωz + j3 kq
==========  ================================================================

Harmonic balance of (E1) at p (the cubic −α1φ³ and the drive-mode stiffness (1 + ε1)²
are real and drop out of the imaginary part; j2 = 0 assumed for the ϑϑ̇φ̇ term),
multiplied by conj(Bφ):

    c1 = [Im(Fd Bφ*) − Im(G Bϑ Bφ*)] / (p |Bφ|²)                                    (E11)

At PLL lock Bφ = −a1 (lag π/2 behind the force) and without coupling this is c1 = f/(p a1):
the effort measures the damping. The plate's Coriolis and quadrature loading (G) is
subtracted with the current estimates of ωz and kq. :class:`C1Tracker` smooths the
per-block values with an exponential average (state in, state out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gyro_ident.errors import ParameterError
from gyro_ident.params import GyroParams

__all__ = ["C1Tracker", "C1TrackerState", "c1_from_effort"]


def c1_from_effort(effort: float, b_phi: complex, b_theta: complex, p: float,
                   omega_z: float, kq: float, prm: GyroParams) -> float:
    """c1 by (E11) from the AGC effort ``f`` and the phasors (relative to the drive phase).

    Raises
    ------
    ParameterError
        If the drive phasor is zero or ``p`` is not positive.
    """
    if b_phi == 0 or not p > 0.0:
        raise ParameterError("c1 needs a non-zero drive amplitude and p > 0")
    fd = -1j * effort
    g = 1j * p * (prm.j2 - prm.j3) * omega_z + prm.j3 * kq
    cb = b_phi.conjugate()
    return ((fd * cb).imag - (g * b_theta * cb).imag) / (p * abs(b_phi) ** 2)  # (E11)


@dataclass(frozen=True)
class C1TrackerState:
    """Exponentially weighted mean and variance of c1, and the number of updates."""

    mean: float = math.nan
    var: float = 0.0
    count: int = 0


class C1Tracker:
    """Exponential average of per-block c1 values with weight ``1/min(count, horizon)``."""

    def __init__(self, horizon: int = 8) -> None:
        if horizon < 1:
            raise ParameterError(f"horizon must be >= 1, got {horizon}")
        self.horizon = horizon

    def step(self, state: C1TrackerState, c1: float) -> C1TrackerState:
        """Fold one value in; non-finite values leave the state unchanged."""
        if not math.isfinite(c1):
            return state
        n = state.count + 1
        if n == 1:
            return C1TrackerState(c1, 0.0, 1)
        w = 1.0 / min(n, self.horizon)
        d = c1 - state.mean
        mean = state.mean + w * d
        var = (1.0 - w) * (state.var + w * d * d)
        return C1TrackerState(mean, var, n)
