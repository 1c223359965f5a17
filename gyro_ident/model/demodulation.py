"""Reading amplitudes and phases off a sampled motion (the "read off the graphs" of §7).

Symbols
-------
==========  ================================================================
p           drive frequency; in the steady state φ ≈ a1 cos(pτ − Ψ1) (59)
a, Ψ        amplitude and lag behind cos(pτ) of one coordinate
==========  ================================================================

:func:`fit_harmonic` least-squares fits ``x ≈ a cos(pτ − Ψ) + (3rd harmonic) + const``
over a window, :func:`envelope` returns the instantaneous amplitude from the analytic
signal (Hilbert transform), :func:`demodulated_amplitude` the pointwise |x − i ẋ/p|.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import hilbert

from gyro_ident.arrays import Real

__all__ = ["HarmonicFit", "demodulated_amplitude", "envelope", "fit_harmonic"]



@dataclass(frozen=True)
class HarmonicFit:
    """x ≈ amplitude·cos(pτ − lag) + ...: amplitude ``a`` and lag ``psi`` in [0, 2π)."""

    a: float
    psi: float
    rms_residual: float


def fit_harmonic(tau: ArrayLike, x: ArrayLike, p: float) -> HarmonicFit:
    """Least-squares fit of ``x(τ)`` against cos(pτ), sin(pτ) (plus 3rd harmonic, offset).

    With x = C cos pτ + S sin pτ = a cos(pτ − Ψ): a = hypot(C, S), Ψ = atan2(S, C) (59).
    """
    tau = np.asarray(tau, dtype=float)
    x = np.asarray(x, dtype=float)
    cols = [np.cos(p * tau), np.sin(p * tau), np.cos(3 * p * tau), np.sin(3 * p * tau),
            np.ones_like(tau)]
    design = np.stack(cols, axis=1)
    sol, *_ = np.linalg.lstsq(design, x, rcond=None)
    res = x - design @ sol
    return HarmonicFit(float(np.hypot(sol[0], sol[1])),
                       float(np.mod(np.arctan2(sol[1], sol[0]), 2.0 * np.pi)),
                       float(np.sqrt(np.mean(res**2))))


def envelope(x: ArrayLike) -> Real:
    """Instantaneous amplitude |x + i H[x]| of a narrow-band signal (uniform samples).

    The first and last few periods are affected by the transform's edge effects.
    """
    return np.asarray(np.abs(hilbert(np.asarray(x, dtype=float))), dtype=np.float64)


def demodulated_amplitude(x: ArrayLike, dx: ArrayLike, p: float) -> Real:
    """|x − i ẋ/p|: exactly ``a`` for x = a cos(pτ + ψ), pointwise (no edge effects)."""
    return np.asarray(np.hypot(np.asarray(x, dtype=float), np.asarray(dx, dtype=float) / p),
                      dtype=np.float64)
