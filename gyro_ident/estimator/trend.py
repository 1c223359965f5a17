"""A local linear trend of one slowly drifting device parameter (σ2, c2 or ωq) from its
per-block pilot estimates: level, slope and their covariance, state in, state out.

Symbols (dimensionless, τ = ω1 t; docs/device-errors.md)
--------------------------------------------------------
==========  ================================================================
x, ẋ        the parameter's level and rate of change d/dτ at ``tau``
y_k, r_k    block k's estimate and its variance (the lock-in's std squared)
Δ           τ between two block centres
qa          spectral density of the white acceleration ẍ (E13)
λ           maneuvering index √(qa Δ³/r) = 1/H², H = ``horizon_blocks``
==========  ================================================================

Model (E13): x(τ + Δ) = x + ẋ Δ, ẋ(τ + Δ) = ẋ + w, with the white-acceleration process
noise Q = qa [[Δ³/3, Δ²/2], [Δ²/2, Δ]] and the measurement y_k = x(τ_k) + v_k,
var v_k = r_k. qa = λ² r_ref max(1, λ_ν)/Δ³ with r_ref the smallest block variance seen
(a start-up block, whose fit holds a transient and has a large std, neither moves the
trend nor widens its bandwidth) and λ_ν below. A constant drift (a temperature ramp) is
then followed without lag, a constant parameter is averaged over about H blocks (the
steady-state gain of the level is ≈ 0.3 for H = 4), and a change of the drift rate (the
start or end of a ramp) is taken up within a few blocks.

The blocks' own std is that of their noise; a block estimate also carries model errors
(a drift within the block, the lock-in's leakage) that it does not know of, and the
drift rate itself changes. The mean normalised innovation ν²/S over the last H blocks
(ν = y_k − x⁻, S = P⁻₀₀ + r_k; a sliding window, so that one block's surprise is
forgotten H blocks later), λ_ν, measures how far the trend's scatter exceeds what the
model claims. Every variance the trend reports is scaled by max(1, λ_ν) (covariance
matching, as (D8)), and so is qa (adaptive process noise): where the drift rate changes
by far more than the blocks' noise the trend widens its bandwidth until its innovations
are back to their std. With qa fixed, the σ2 trend of ``bench/realism.py``'s 40 K ramp
(open loop) lagged the blocks by 4e-6 for ten blocks, 100× the blocks' own error.

The prediction to τ, x(τ) = x + ẋ (τ − τ_k) with variance
max(1, λ_ν) [1, τ − τ_k] P [1, τ − τ_k]ᵀ, is what the dynamic filter takes between two
lock-in blocks (D11): the held parameter
of the last block would be stale by up to a block's drift, which the large quadrature
turns into a rate error (2 ωq δσ2/c2).

Where the drift rate changes (a ramp starts) the trend's slope is learned over a few
blocks, and its prediction into the next block lags by up to half a block's drift, far
beyond its std. The block itself saw the new slope: its own rate of change s_k (from the
pilot phasor's, with variance v_k) is kept beside the trend, and the reported variance
of the prediction gains what their disagreement exceeds their noise (E13):

    var(τ) += (τ − τ_k)² max(0, (s_k − ẋ)² − (v_k + P₁₁))

(an unbiased estimate of the trend's squared slope error). A block's slope is noisy,
≈ 4 block std per block against the trend's ≈ ½ block std of level, so on a constant
parameter this widens the prediction's std in some blocks: half a block ahead, the
median is unchanged, the mean 1.8× and one block in 20 more than 5×. Gated to
disagreements beyond 3 std it widened nothing there but missed lags of up to 6 level
std after a ramp's start, which is what it is for. The block's slope is not used as a
measurement of the trend, only as this check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["Trend", "trend_at", "trend_update"]


@dataclass(frozen=True)
class Trend:
    """Level ``x`` and slope ``x_dot`` (per unit τ) at ``tau``; covariance (p00, p01,
    p11); ``r_ref`` the smallest measurement variance seen; ``count`` blocks taken;
    ``recent`` the normalised innovations ν²/S of the last H blocks, ``nis`` their mean
    λ_ν (1 before the first)."""

    tau: float
    x: float
    x_dot: float
    p00: float
    p01: float
    p11: float
    r_ref: float
    count: int = 1
    recent: tuple[float, ...] = ()
    block_slope: float = math.nan
    block_slope_var: float = math.nan

    @property
    def nis(self) -> float:
        """λ_ν: the mean ν²/S of the last H blocks (1 before the first)."""
        return sum(self.recent) / len(self.recent) if self.recent else 1.0


def trend_update(t: Trend | None, tau: float, y: float, var: float, horizon_blocks: float,
                 slope: tuple[float, float] | None = None) -> Trend:
    """Take block estimate ``y`` (variance ``var``) at ``tau`` into the trend (E13).

    The first block starts the trend with its value, zero slope and a slope variance
    that lets the second block set the slope on its own. A non-finite ``y`` or ``var``
    leaves the trend as it was. ``slope`` is the block's own rate of change and its
    variance (kept for the disagreement term of :func:`trend_at`, not filtered).
    """
    new = _update(t, tau, y, var, horizon_blocks)
    if new is t or slope is None or not all(math.isfinite(v) for v in slope):
        return new
    return replace(new, block_slope=float(slope[0]), block_slope_var=max(float(slope[1]), 0.0))


def _update(t: Trend | None, tau: float, y: float, var: float, horizon_blocks: float
            ) -> Trend:
    var = max(var, 1e-300)
    if not (math.isfinite(y) and math.isfinite(var)):
        if t is None:
            raise ValueError("the first block of a trend must be finite")
        return t
    if t is None:
        return Trend(tau, y, 0.0, var, 0.0, math.inf, var)
    dt = tau - t.tau
    if not dt > 0.0:
        return t
    lam = 1.0 / (horizon_blocks * horizon_blocks)
    r_ref = min(t.r_ref, var)
    qa = lam * lam * r_ref / dt**3 * max(1.0, t.nis)  # (E13): λ² = qa Δ³/r, × λ_ν
    if math.isinf(t.p11):  # the second block: the slope from two points
        slope = (y - t.x) / dt
        p11 = (var + t.p00) / dt**2
        return Trend(tau, y, slope, var, var / dt, p11, r_ref, t.count + 1)
    # predict
    x = t.x + t.x_dot * dt
    p00 = t.p00 + 2.0 * dt * t.p01 + dt * dt * t.p11 + qa * dt**3 / 3.0
    p01 = t.p01 + dt * t.p11 + qa * dt * dt / 2.0
    p11 = t.p11 + qa * dt
    # update
    s = p00 + var
    k0, k1 = p00 / s, p01 / s
    nu = y - x
    recent = (*t.recent, nu * nu / s)[-max(int(horizon_blocks), 1):]
    return Trend(tau, x + k0 * nu, t.x_dot + k1 * nu, (1.0 - k0) * p00, (1.0 - k0) * p01,
                 p11 - k1 * p01, r_ref, t.count + 1, recent)


def trend_at(t: Trend, tau: float, matched: bool = True
             ) -> tuple[float, float, float, float]:
    """(value, variance, slope, slope variance) of the trend predicted to ``tau``; the
    variances scaled by max(1, λ_ν) unless ``matched`` is False (the filter's own)."""
    d = tau - t.tau
    p11 = t.p11 if math.isfinite(t.p11) else 0.0
    scale = max(1.0, t.nis) if matched else 1.0
    var = (t.p00 + 2.0 * d * t.p01 + d * d * p11) * scale
    if matched and math.isfinite(t.block_slope):  # (E13): the block's slope disagreeing
        excess = (t.block_slope - t.x_dot) ** 2 - (t.block_slope_var + p11)
        var += d * d * max(excess, 0.0)
    return t.x + t.x_dot * d, max(var, 0.0), t.x_dot, p11 * scale
