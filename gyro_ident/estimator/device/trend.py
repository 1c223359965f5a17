"""The trend of one slowly drifting device parameter (σ2, c2, ωq, or a component of the
pilot phasor) over its per-block pilot estimates: a random walk until the blocks
measure its slope, then a local linear trend; state in, state out (E13).

Symbols (dimensionless, τ = ω1 t; docs/device-errors.md)
--------------------------------------------------------
==========  ================================================================
x, ẋ        the parameter's level and rate of change d/dτ at ``tau``
y_k, r_k    block k's estimate and its variance (the lock-in's std squared)
s_k, v_k    block k's own rate of change and its variance (when measured)
Δ           τ between two block centres
q           the random walk's process noise per block
qa          spectral density of the white acceleration ẍ (E13)
λ           1/H², H = ``horizon_blocks``
λ_ν         the mean normalised innovation of the last :data:`ADAPT_BLOCKS` blocks
==========  ================================================================

Random walk (no slope measured yet): x_k = x_{k−1} + w, var w = q = λ r_ref max(1, λ_ν)
(r_ref the smallest block variance seen), or, where the last blocks' innovations exceed
their prior variance by more than :data:`DRIFT_NIS` − 1 times it (evidence of a drift),
their typical (median) excess (covariance matching). Levels alone never extrapolate: a
wrong first block (a segment's start-up) or a ramp that stops is not carried on.

Local linear trend (from the first slope measured): x(τ + Δ) = x + ẋ Δ,
ẋ(τ + Δ) = ẋ + w, Q = qa [[Δ³/3, Δ²/2], [Δ²/2, Δ]], qa = λ² r_ref max(1, λ_ν)/Δ³,
measuring (y_k, s_k) with noise diag(r_k, v_k). It starts from the random walk's level
with slope 0 at the prior variance λ r_ref/Δ² and takes the first slope in from there:
a block's own slope has ≈ 4 block std of noise per block, and a slope needs evidence.

Before an update a component whose innovation lies beyond :data:`JUMP_SIGMAS` std has
its prior variance widened by ν² − S (a change the model did not expect: a start or
stop of a ramp, a start-up block's error), and λ_ν scales every variance the trend
reports (covariance matching, as (D8)).

The prediction to τ (what the dynamic filter and the published estimates take between
two lock-in blocks, (D11)) follows the slope shrunk by its evidence
(:func:`evident_slope`); its reported variance holds P propagated, the random walk's
noise, the shrunk-away slope, the chance that a drift ends before the next block
(:data:`DRIFT_END_VAR`) and what the block's own slope disagrees with the trend's
beyond their noise:

    var(τ) += (τ − τ_k)² max(0, (s_k − ẋ)² − (v_k + P₁₁))                      (E13)
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, replace

__all__ = ["Trend", "evident_slope", "trend_at", "trend_update"]


@dataclass(frozen=True)
class Trend:
    """Level ``x`` and slope ``x_dot`` (per unit τ) at ``tau``; covariance (p00, p01,
    p11), p11 = inf while no slope has been measured (a random walk, slope 0);
    ``r_ref`` the smallest measurement variance seen; ``count`` blocks taken; ``recent``
    the normalised innovations ν²/S of the last :data:`ADAPT_BLOCKS` blocks (before any
    widening), ``nis`` their mean λ_ν (1 before the first)."""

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
    #: the last innovations' ν² less their prior variance (signed); for a random walk
    #: (no slope measured yet) their median is the process noise, matched to the
    #: innovations, and ``q_rate`` the process noise per unit τ it gives; for a local
    #: linear trend their positive mean is the levels' disagreement with the slope
    recent_excess: tuple[float, ...] = ()
    q_rate: float = 0.0
    #: τ between the last two blocks taken (the span the local linear trend's last level
    #: innovation was predicted over)
    last_dt: float = math.nan

    @property
    def nis(self) -> float:
        """λ_ν: the mean ν²/S of the last blocks (1 before the first)."""
        return sum(self.recent) / len(self.recent) if self.recent else 1.0


#: The innovations λ_ν and the random walk's process noise adapt to: the last this many
#: blocks (or H, if fewer), so that a surprise is forgotten a few blocks later.
ADAPT_BLOCKS = 4

#: A random walk's innovations whose typical (median) square exceeds this many times
#: their prior variance are evidence of a drift: its process noise is then their excess
#: (covariance matching, (E13)); below, λ r_ref max(1, λ_ν).
DRIFT_NIS = 3.0

#: A component's innovation beyond this many std is a change the model did not expect
#: (a start-up block's error, a level step): its prior variance is widened to what the
#: innovation shows before the update (E13).
JUMP_SIGMAS = 4.0


def trend_update(t: Trend | None, tau: float, y: float, var: float, horizon_blocks: float,
                 slope: tuple[float, float] | None = None, slope_doubt: bool = False
                 ) -> Trend:
    """Take block estimate ``y`` (variance ``var``) at ``tau`` into the trend (E13).

    ``slope`` is the block's own rate of change and its variance: a second measurement,
    of the trend's slope. Until the first one the trend is a random walk with adaptive
    noise (no slope: a parameter measured by levels alone does not extrapolate, so a
    wrong first block, a segment's start-up, or a ramp that stops is not carried on);
    from the first slope measured on, a local linear trend. The first block's own
    slope is not taken (a segment's first block holds its start-up). A non-finite ``y``
    or ``var`` leaves the trend as it was; a non-finite slope is not taken.
    ``slope_doubt``: the block holds a change of slope it cannot measure (a drift that
    starts or stops inside it): the slope's prior variance gains ẋ², so the level's
    innovation moves the slope.
    """
    s_meas: tuple[float, float] | None = None
    if slope is not None and all(math.isfinite(v) for v in slope) and slope[1] > 0.0:
        s_meas = (float(slope[0]), float(slope[1]))
    if slope_doubt and t is not None and math.isfinite(t.p11):
        # (E13): the block says the slope may have changed (by as much as it is) but
        # cannot say how: its prior widened by ẋ², the level's innovation decides
        t = replace(t, p11=t.p11 + t.x_dot * t.x_dot)
    new = _update(t, tau, y, var, horizon_blocks, s_meas)
    if new is t or s_meas is None:
        return new
    return replace(new, block_slope=s_meas[0], block_slope_var=s_meas[1])


def _widen(p: float, nu: float, s: float) -> float:
    """The prior variance ``p`` of a component whose innovation ``nu`` (variance ``s``)
    lies beyond :data:`JUMP_SIGMAS`: widened by ν² − S, what the innovation shows."""
    return p + (nu * nu - s) if nu * nu > JUMP_SIGMAS**2 * s else p


def _update(t: Trend | None, tau: float, y: float, var: float, horizon_blocks: float,
            slope: tuple[float, float] | None) -> Trend:
    var = max(var, 1e-300)
    if not (math.isfinite(y) and math.isfinite(var)):
        if t is None:
            raise ValueError("the first block of a trend must be finite")
        return t
    if t is None:  # a segment's first block holds its start-up: its slope is not taken
        return Trend(tau, y, 0.0, var, 0.0, math.inf, var)
    dt = tau - t.tau
    if not dt > 0.0:
        return t
    lam = 1.0 / (horizon_blocks * horizon_blocks)
    r_ref = min(t.r_ref, var)
    keep = max(min(int(horizon_blocks), ADAPT_BLOCKS), 1)
    if not math.isfinite(t.p11):  # no slope measured yet: a random walk (E13)
        nu = y - t.x
        excess = (*t.recent_excess, nu * nu - (t.p00 + var))[-keep:]
        q = lam * r_ref * max(1.0, t.nis)
        # the median: a drift shows in most of the recent innovations, a single step (a
        # segment's start-up, a level jump the widening takes) in one
        typical_excess = statistics.median(excess)
        if typical_excess > (DRIFT_NIS - 1.0) * (t.p00 + var):  # (E13): evidence of a
            q = max(q, typical_excess)  # drift: the innovations' excess over their prior
        p00 = t.p00 + q
        surprise = nu * nu / (p00 + var)
        p00 = _widen(p00, nu, p00 + var)  # (E13): a surprise widens the prior
        k0 = p00 / (p00 + var)
        recent = (*t.recent, surprise)[-keep:]
        x = t.x + k0 * nu
        p00 = (1.0 - k0) * p00
        if slope is None:
            return Trend(tau, x, 0.0, p00, 0.0, math.inf, r_ref, t.count + 1, recent,
                         recent_excess=excess, q_rate=q / dt)
        # the first slope measured: a local linear trend from here, its slope 0 with the
        # prior variance λ r/Δ² (a slope needs evidence), then the measurement taken in
        p11 = lam * r_ref / dt**2
        p11 = _widen(p11, slope[0], p11 + slope[1])
        k1 = p11 / (p11 + slope[1])
        return Trend(tau, x, k1 * slope[0], p00, 0.0, (1.0 - k1) * p11, r_ref, t.count + 1,
                     recent)
    qa = lam * lam * r_ref / dt**3 * max(1.0, t.nis)  # (E13): λ² = qa Δ³/r, × λ_ν
    # predict
    x = t.x + t.x_dot * dt
    p00 = t.p00 + 2.0 * dt * t.p01 + dt * dt * t.p11 + qa * dt**3 / 3.0
    p01 = t.p01 + dt * t.p11 + qa * dt * dt / 2.0
    p11 = t.p11 + qa * dt
    nu = y - x
    surprise = nu * nu / (p00 + var)  # before the widening: what λ_ν and qa adapt to
    excess = (*t.recent_excess, nu * nu - (p00 + var))[-keep:]
    p00 = _widen(p00, nu, p00 + var)  # (E13): a surprise widens the prior
    if slope is None:
        s = p00 + var
        k0, k1 = p00 / s, p01 / s
        recent = (*t.recent, surprise)[-keep:]
        return Trend(tau, x + k0 * nu, t.x_dot + k1 * nu, (1.0 - k0) * p00, (1.0 - k0) * p01,
                     p11 - k1 * p01, r_ref, t.count + 1, recent, recent_excess=excess,
                     last_dt=dt)
    ns = slope[0] - t.x_dot
    surprise = 0.5 * (surprise + ns * ns / (p11 + slope[1]))
    p11 = _widen(p11, ns, p11 + slope[1])
    # the update with z = (y, s), H = I, R = diag(var, slope var)
    s00, s01, s11 = p00 + var, p01, p11 + slope[1]
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det  # S⁻¹
    k00, k01 = p00 * i00 + p01 * i01, p00 * i01 + p01 * i11  # K = P S⁻¹
    k10, k11 = p01 * i00 + p11 * i01, p01 * i01 + p11 * i11
    n00 = (1.0 - k00) * p00 - k01 * p01  # (I − K) P
    n01 = (1.0 - k00) * p01 - k01 * p11
    n11 = -k10 * p01 + (1.0 - k11) * p11
    recent = (*t.recent, surprise)[-keep:]
    return Trend(tau, x + k00 * nu + k01 * ns, t.x_dot + k10 * nu + k11 * ns, n00, n01,
                 n11, r_ref, t.count + 1, recent, recent_excess=excess, last_dt=dt)


#: A slope is carried into a prediction in full only when it stands out of its own
#: noise: ẋ ẋ²/(ẋ² + SLOPE_SHRINK · P₁₁) (a Wiener factor; 2 std: halved).
SLOPE_SHRINK = 4.0


#: A drift in progress may end at any instant before the next block: ended for certain
#: at a time uniform in [0, d], the prediction d ahead is off by ẋ (d − t_end), of mean
#: square (ẋ d)²/3; ending within one prediction span in four, (ẋ d)²/12. The reported
#: (matched) variance of a prediction takes it (E13); the dynamic filter's does not (a
#: wider σ2 there would let it explain the envelope by σ2 again).
DRIFT_END_VAR = 1.0 / 12.0


def evident_slope(t: Trend) -> float:
    """The trend's slope shrunk by the evidence for it (:data:`SLOPE_SHRINK`): a
    constant parameter's slope is its estimate's noise, and a prediction that carried it
    would drift by it between blocks (E13)."""
    if not (math.isfinite(t.p11) and t.x_dot):
        return t.x_dot if math.isfinite(t.p11) else 0.0
    m2 = t.x_dot * t.x_dot
    return t.x_dot * m2 / (m2 + SLOPE_SHRINK * t.p11)


def trend_at(t: Trend, tau: float, matched: bool = True
             ) -> tuple[float, float, float, float]:
    """(value, variance, slope, slope variance) of the trend predicted to ``tau`` along
    its evident slope (:func:`evident_slope`); the variances scaled by max(1, λ_ν)
    unless ``matched`` is False (the filter's own)."""
    d = tau - t.tau
    p11 = t.p11 if math.isfinite(t.p11) else 0.0
    scale = max(1.0, t.nis) if matched else 1.0
    slope = evident_slope(t)
    end = DRIFT_END_VAR * slope * slope if matched else 0.0
    var = (t.p00 + 2.0 * d * t.p01 + d * d * (p11 + (t.x_dot - slope) ** 2 + end)
           + t.q_rate * abs(d)) * scale
    if matched and math.isfinite(t.block_slope):  # (E13): the block's slope disagreeing
        excess = (t.block_slope - t.x_dot) ** 2 - (t.block_slope_var + p11)
        var += d * d * max(excess, 0.0)
    if matched and math.isfinite(t.p11) and t.recent_excess and t.last_dt > 0.0:
        # (E13): the levels disagreeing with the slope beyond their noise (a drift that
        # starts, stops or bends: their excess over one block span is a slope error),
        # the last block's or the recent blocks' mean, whichever is larger
        level = max(sum(t.recent_excess) / len(t.recent_excess), t.recent_excess[-1])
        var += (d / t.last_dt) ** 2 * max(level, 0.0)
    return t.x + slope * d, max(var, 0.0), slope, p11 * scale
