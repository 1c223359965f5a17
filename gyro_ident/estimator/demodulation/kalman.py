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
returns a new :class:`KalmanState`. Prediction and update are filterpy's own
``filterpy.kalman.predict`` and ``filterpy.kalman.update`` (Joseph form) on the state's
arrays; Q is filterpy's ``Q_continuous_white_noise(2, T, q)`` in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.arrays import Real

__all__ = ["KalmanConfig", "KalmanState", "kalman_init", "kalman_step"]



class KalmanConfig(BaseModel):
    """Tuning of the rate filter."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    tracking_index: float = Field(1e-3, gt=0.0, description="λ = q T³/R")
    chi2_gate: float = Field(16.0, gt=0.0, description="innovation gate on y²/S (1 dof)")
    jump_samples: int = Field(3, ge=1, description="consecutive gate misses = a jump")
    r_floor_rel: float = Field(
        2e-5, ge=0.0,
        description="R ≥ (r_floor_rel·|z|)²: the identification's own accuracy on settled "
                    "noise-free signals (bench/accuracy.py: ≤ 1.7e-5), so the std is never "
                    "below what the method can deliver")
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


_F_TEMPLATE = np.eye(2)
_H = np.array([[1.0, 0.0]])


def _transition(dt: float, q: float) -> tuple[Real, Real]:
    """F = [[1, T], [0, 1]] and Q = q [[T³/3, T²/2], [T²/2, T]] (white acceleration)."""
    f = _F_TEMPLATE.copy()
    f[0, 1] = dt
    qm = q * np.array([[dt**3 / 3.0, dt * dt / 2.0], [dt * dt / 2.0, dt]])
    return f, qm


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
    f, qm = _transition(dt, q)
    xp, pp = kf_predict(st.x, st.cov, f, qm)  # filterpy predict: x ← F x, P ← F P Fᵀ + Q
    s = float(pp[0, 0]) + rr
    y = z - float(xp[0])
    if y * y / s > cfg.chi2_gate:
        held = (*st.held, z)
        if len(held) >= cfg.jump_samples:
            new = kalman_init(float(np.mean(held)), rr / len(held), tau, cfg, max(dt, 1e-300))
            return new, True
        return KalmanState(x=xp, cov=pp, tau=tau, n_updates=st.n_updates, held=held), False
    xu, pu = kf_update(xp, pp, z, rr, _H)  # filterpy update, Joseph form
    return KalmanState(x=xu, cov=pu, tau=tau, n_updates=st.n_updates + 1), False
