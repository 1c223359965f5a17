"""Steady-state test signals from the slow flow (50)-(53) and the motion (55)-(56).

Symbols
-------
==========  ================================================================
A1, A2      rotating-frame amplitudes a·exp(−iΨ) at a fixed point of (59)
B1, B2      A·exp(iσ1τ) (49); φ, ϑ from (55)-(56)
==========  ================================================================

Used by the tests and ``bench/accuracy.py``: the fixed point is found by settling the
slow flow (integrate for ``settle`` τ) and polishing with Newton on the autonomous
right-hand side with its analytic Jacobian, so no long integration of (10)-(11) is
needed (SET6 at c = 6e−5 would take ~1e5 τ to settle).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gyro_ident.errors import ConvergenceError
from gyro_ident.model.slow_flow import (
    autonomous_jacobian,
    autonomous_rhs,
    integrate_slow_flow,
    reconstruct,
)
from gyro_ident.params import GyroParams

__all__ = ["steady_amplitudes", "steady_signals"]


def steady_amplitudes(prm: GyroParams, settle: float | None = None) -> tuple[complex, complex]:
    """A fixed point (A1, A2) of the autonomous slow flow (59) reached from (54).

    Raises
    ------
    ConvergenceError
        If Newton's polish does not converge.
    """
    if settle is None:
        settle = 12.0 / max(min(prm.c1, prm.c2), 1e-9)
    start = prm if (prm.a10 or prm.a20) else prm.replace(a10=1e-4, a20=1e-4)
    sol = integrate_slow_flow(start, np.array([0.0, settle]), rtol=1e-9, atol=1e-13)
    rot = np.exp(-1j * prm.sigma1 * settle)
    y = np.array([0.0, 0.0, 0.0, 0.0])
    a1c, a2c = complex(sol.b1[-1] * rot), complex(sol.b2[-1] * rot)
    y[:] = a1c.real, a1c.imag, a2c.real, a2c.imag
    for _ in range(50):
        d1, d2 = autonomous_rhs(y[0] + 1j * y[1], y[2] + 1j * y[3], prm)
        f = np.array([d1.real, d1.imag, d2.real, d2.imag])
        jac = autonomous_jacobian(y[0] + 1j * y[1], y[2] + 1j * y[3], prm)
        dy = np.linalg.solve(jac, -f)
        y = y + dy
        if np.max(np.abs(dy)) < 1e-15 * max(np.max(np.abs(y)), 1e-30):
            break
    else:
        raise ConvergenceError("steady state: Newton polish did not converge")
    return complex(y[0], y[1]), complex(y[2], y[3])


def steady_signals(
    prm: GyroParams, tau: NDArray[np.float64], a: tuple[complex, complex] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """φ(τ), ϑ(τ) of (55)-(56) on the steady state (A1, A2)."""
    a1c, a2c = a if a is not None else steady_amplitudes(prm)
    rot = np.exp(1j * prm.sigma1 * tau)
    out = reconstruct(tau, a1c * rot, a2c * rot, prm)
    return out[0], out[1]
