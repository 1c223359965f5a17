"""Kalman refinement of ωz: constant-velocity model with jump detection (filterpy).

Symbols
-------
==========  ================================================================
x           state [ωz, ω̇z] (rate and its τ-derivative)
F           [[1, T], [0, 1]], T the τ step between blocks
Q           white-acceleration process noise, spectral density q (per τ)
R           measurement variance of the block estimate (from the demodulator)
λ           tracking index q T³ / R (``tracking_index``): sets the bandwidth
d²          normalised innovation squared y²/S, compared with ``chi2_gate``
==========  ================================================================

A rate that ramps is tracked without lag by the constant-velocity model; a step shows
as ``jump_samples`` consecutive innovations outside the χ² gate: those samples are held
out of the filter (no smearing) and the filter is re-initialised at their mean. Stream
gaps re-initialise the filter from the pipeline. The state is immutable: ``kalman_step``
returns a new :class:`KalmanState`. The equations are filterpy's (``predict``, Joseph-form
``update``), written out for the 2-state, scalar-measurement case because the generic
matrix code costs ~60 µs per block; the tests check every step against a
``filterpy.kalman.KalmanFilter`` fed the same data.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["KalmanConfig", "KalmanState", "kalman_init", "kalman_step"]

Real = NDArray[np.float64]


class KalmanConfig(BaseModel):
    """Tuning of the rate filter."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    tracking_index: float = Field(1e-3, gt=0.0, description="λ = q T³/R")
    chi2_gate: float = Field(16.0, gt=0.0, description="innovation gate on y²/S (1 dof)")
    jump_samples: int = Field(3, ge=1, description="consecutive gate misses = a jump")
    r_floor_rel: float = Field(1e-7, ge=0.0, description="R ≥ (r_floor_rel·|z|)²")
    r_floor_abs: float = Field(1e-18, gt=0.0, description="R ≥ r_floor_abs²")
    velocity_std0: float = Field(0.0, ge=0.0, description="initial std of ω̇z (0: auto)")


@dataclass(frozen=True)
class KalmanState:
    """Filter state after the last accepted measurement."""

    x: Real
    cov: Real
    tau: float
    n_updates: int = 1
    held: tuple[float, ...] = field(default_factory=tuple)  # gate misses in a row


def measurement_variance(z: float, r: float, cfg: KalmanConfig) -> float:
    """R with the configured floors (model error of the asymptotics, rounding)."""
    return max(r, (cfg.r_floor_rel * z) ** 2, cfg.r_floor_abs**2)


def kalman_init(z: float, r: float, tau: float, cfg: KalmanConfig, period: float) -> KalmanState:
    """A filter started at measurement ``z`` (variance ``r``) taken at ``tau``."""
    rr = measurement_variance(z, r, cfg)
    v0 = cfg.velocity_std0 if cfg.velocity_std0 > 0 else 10.0 * np.sqrt(rr) / period
    return KalmanState(x=np.array([z, 0.0]), cov=np.diag([rr, v0**2]), tau=tau)


def _predict(st: KalmanState, dt: float, q: float) -> tuple[float, float, float, float, float]:
    """x ← F x, P ← F P Fᵀ + Q (filterpy ``predict``), in scalars: (x0, x1, p00, p01, p11)."""
    x0, x1 = float(st.x[0]), float(st.x[1])
    p00, p01, p11 = float(st.cov[0, 0]), float(st.cov[0, 1]), float(st.cov[1, 1])
    return (x0 + dt * x1, x1,
            p00 + 2.0 * dt * p01 + dt * dt * p11 + q * dt**3 / 3.0,
            p01 + dt * p11 + q * dt * dt / 2.0,
            p11 + q * dt)


def kalman_step(
    st: KalmanState, z: float, r: float, tau: float, cfg: KalmanConfig
) -> tuple[KalmanState, bool]:
    """Predict to ``tau`` and update with ``z`` (variance ``r``).

    Returns the new state and whether the filter was re-initialised by a jump.
    """
    rr = measurement_variance(z, r, cfg)
    dt = max(tau - st.tau, 0.0)
    # white acceleration of spectral density q (filterpy's Q_continuous_white_noise, dim 2)
    q = cfg.tracking_index * rr / dt**3 if dt > 0 else 0.0
    x0, x1, p00, p01, p11 = _predict(st, dt, q)
    s = p00 + rr
    y = z - x0
    if y * y / s > cfg.chi2_gate:
        held = (*st.held, z)
        if len(held) >= cfg.jump_samples:
            new = kalman_init(float(np.mean(held)), rr / len(held), tau, cfg, max(dt, 1e-300))
            return new, True
        return KalmanState(x=np.array([x0, x1]), cov=np.array([[p00, p01], [p01, p11]]),
                           tau=tau, n_updates=st.n_updates, held=held), False
    xu, pu = scalar_update(x0, x1, p00, p01, p11, z, rr)
    return KalmanState(x=xu, cov=pu, tau=tau, n_updates=st.n_updates + 1), False


def scalar_update(
    x0: float, x1: float, p00: float, p01: float, p11: float, z: float, r: float
) -> tuple[Real, Real]:
    """filterpy's ``update`` (Joseph form) for H = [1, 0], written out for one scalar.

    K = P Hᵀ/S, x + K y, P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ; the same numbers as
    ``filterpy.kalman.update(x, P, z, R, H)`` (test) without its overhead.
    """
    s = p00 + r
    k0, k1 = p00 / s, p01 / s
    y = z - x0
    n00 = (1.0 - k0) ** 2 * p00 + r * k0 * k0
    n01 = (1.0 - k0) * (p01 - k1 * p00) + r * k0 * k1
    n11 = k1 * k1 * p00 - 2.0 * k1 * p01 + p11 + r * k1 * k1
    return np.array([x0 + k0 * y, x1 + k1 * y]), np.array([[n00, n01], [n01, n11]])
