"""Online identification of the device errors in the estimator pipeline: a pilot tone's
lock-in (σ2, c2, Q), quadrature separated by phase, and the pilot removed from the signals.

Symbols (dimensionless; docs/device-errors.md)
----------------------------------------------
==========  ================================================================
pp, F       pilot frequency and force phasor (:class:`gyro_ident.params.PilotTone`)
Z, zφ       sense and drive phasors at the pilot: ϑ ⊃ Re[Z e^{i pp τ}]
Bφ, Bϑ      drive and sense phasors at the drive frequency (block envelopes Φ, Θ)
D           sense dynamic stiffness at p of (E12), D2 the same at pp (E10)
ωq          equivalent quadrature rate kq/((1 − j4) p) (E8)
==========  ================================================================

This is the streaming shell of the pure identifiers of :mod:`~gyro_ident.estimator.device.pilot`
and :mod:`~gyro_ident.estimator.device.quadrature`, state in, state out:

* **with a pilot tone** (``EstimatorConfig.pilot``) :func:`device_step` runs the lock-in
  over every accepted chunk, two of them by default (``overlapping``: the second's
  blocks start half a block later, so that a block ends every half block); each
  completed lock-in block (2 drive–pilot beats by default) gives σ2, c2, Q by (E10) and
  ωz, ωq by (E12) with their std, taken into the trends at twice its variance when the
  blocks overlap (two of them hold one block's samples). Before the rate
  demodulator sees the samples the pilot's response is subtracted from both channels,
  predicted from the trend of the sense pilot phasor and the last block's rates
  (Z/(1 − (Ż/Z)(τ − τ_mid)) (E14), exact for a sense stiffness drifting linearly), or
  before the first block from the nominal transfer function Z = F/D2(pp) (E10), which
  the first block replaces at once; the sense cubic's mixing products of the two tones
  (E17), which lie |pp − p| from the drive, are subtracted with it. The pilot sits a
  few c2 from p, inside the dynamic estimator's rate band, where either would read as a
  rate oscillation. σ2, c2 and ωq each follow a trend over the blocks (E13), a random
  walk until a block's own rate of change is measured (never in the start-up, the
  first ``startup_time_constants`` sense time constants of a segment; c2's not where
  the block misfits at the drive tone, a drift starting or stopping in it), a local
  linear trend from then on (:mod:`~gyro_ident.estimator.device.trend`, memory
  ``horizon_blocks``);
  the estimates carry the trends' quadrature, c2 and Q, and at the end of every
  lock-in block the pipeline hands σ2, c2 and kq, predicted along their trends, and
  their rates of change (:func:`injections`) to the dynamic filter
  (:func:`inject_sense`, (D11)), which drifts them on until the next block. The chunk
  is worked through in pieces ending at block boundaries, so nothing depends on the
  chunking;
* **without a pilot** :func:`~gyro_ident.estimator.device.assumed.assumed_row`
  separates ωq from the block envelopes by (E12) with the estimate's σ2 and the
  parameters' c2, and reports whether that assumption, at ``sigma2_assumed_std``, is
  what separates rate from quadrature (``quadrature_ambiguous``).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.arrays import Complex, Real
from gyro_ident.errors import ParameterError
from gyro_ident.estimator.device.pilot import (
    MIN_BEATS_ONE_SIDED,
    BlockPhasors,
    LockinState,
    PilotTone,
    SenseEstimate,
    default_block_samples,
    initial_lockin_state,
    lockin_step,
    pilot_softening,
    sense_rates,
    with_free_oscillation,
)
from gyro_ident.estimator.device.quadrature import (
    RateSeparation,
    identify_block,
    pilot_softened_sigma2,
    with_pilot_thermal,
)
from gyro_ident.estimator.device.trend import Trend, trend_at, trend_update
from gyro_ident.estimator.filtering import envelope as env
from gyro_ident.estimator.filtering.dynamic import DynamicState
from gyro_ident.params import GyroParams

__all__ = [
    "DeviceBlock",
    "DeviceIdState",
    "Injection",
    "PilotConfig",
    "RateAnchor",
    "device_init",
    "device_step",
    "inject_sense",
    "injections",
    "trend_values",
]



class PilotConfig(BaseModel):
    """The readout's sense pilot tone and how the estimator uses it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    tone: PilotTone
    beats: float = Field(2.0, ge=MIN_BEATS_ONE_SIDED,
                         description="drive–pilot beats per lock-in block")
    adopt_rel: float = Field(
        1e-3, gt=0.0, description="a block's pilot phasor is used for the subtraction only "
                                  "when its std is below this × |Z| (else the prediction "
                                  "before it stays: a start-up block)")
    startup_time_constants: float = Field(
        8.0, ge=0.0, description="a lock-in block that starts within this many sense time "
                                 "constants 2/c2 of a segment's start holds the start-up's "
                                 "free oscillation: its own rate of change is not taken as "
                                 "a drift")
    overlapping: bool = Field(
        True, description="a second lock-in, its blocks half a block later: a block ends "
                          "every half block, and a drift that starts or stops is seen "
                          "half a block sooner")
    horizon_blocks: int = Field(
        8, ge=1, le=1000, description="memory of the σ2, c2, ωq trends (E13) in lock-in "
                                      "blocks: a constant value is averaged over about "
                                      "this many, a drift followed without lag")
    free_oscillation: bool = Field(
        True, description="in the start-up (startup_time_constants), fit the sense "
                          "mode's free oscillation (at w_eff, decaying at c2/2, from the "
                          "latest σ2 and c2) beside the pilot phasor: the start-up's "
                          "transient then does not read as a pilot response")


@dataclass(frozen=True)
class DeviceBlock:
    """What one lock-in block identified (dimensionless; τ of the block centre)."""

    tau: float
    sense: SenseEstimate  # σ2, c2, Q by (E10)
    rate: RateSeparation  # ωz, ωq by (E12)
    end_tau: float = math.nan  # τ of the first sample after the block
    #: σ2, std, c2, std, ωq, std of the trends (E13) at the block centre, after it
    smoothed: tuple[float, float, float, float, float, float] | None = None
    #: the trends (σ2, c2, ωq) after this block
    trends: tuple[Trend, Trend, Trend] | None = field(default=None, repr=False)
    #: |Z − Z predicted| at the block centre: the pilot the subtraction left in the sense
    #: signal during this block (what the rate demodulator saw of it)
    pilot_residual: float = 0.0
    #: |Z|, the pilot's sense response: its cross term of the cubic softens the sense
    #: spring for the drive-frequency motion (:func:`pilot_softened_sigma2`)
    pilot_response: float = 0.0
    #: the block's own (dσ2/dτ, variance) and (dc2/dτ, variance), from Ż
    #: (:func:`~gyro_ident.estimator.device.pilot.sense_rates`): the trends' slope check
    own_rates: tuple[tuple[float, float], tuple[float, float]] | None = None
    #: the block misfits at the drive tone (:func:`_misfit`): its own dc2/dτ is not taken
    #: and the c2 trend's slope is doubted (:func:`_trends`)
    misfit: bool = False


@dataclass(frozen=True)
class Injection:
    """What the dynamic filter takes from the stage at ``tau`` (D11): σ2, c2 and ωq
    with their std, and their rates of change d/dτ, which it follows until the next."""

    tau: float
    sigma2: float
    sigma2_std: float
    c2: float
    c2_std: float
    quadrature: float
    quadrature_std: float
    sigma2_rate: float = 0.0
    c2_rate: float = 0.0
    quadrature_rate: float = 0.0


#: A pilot prediction line: (Z, Ż, zφ, żφ) at τ_ref (segment τ).
Line = tuple[complex, complex, complex, complex, float]


class RateAnchor(NamedTuple):
    """Where the published rate stood when the pilot last measured the device (E18)."""

    #: end τ of the lock-in block the anchor belongs to (−inf: none yet)
    block_end_tau: float
    #: ωz and its std of the estimate of least std published before that block ended
    omega_z: float
    std: float
    #: τ of the last estimate published
    last_tau: float
    #: ωz and std of the estimate of least std published since that block ended
    best_omega_z: float
    best_std: float


@dataclass(frozen=True)
class DeviceIdState:
    """Lock-in state, the pilot prediction used for the subtraction (the value subtracted
    when the last block ended, moving on at the slope then in effect, blended into the
    last block's line over one block from ``blend_start``), the trends of σ2, c2 and ωq
    (E13), the last block and the number of blocks identified."""

    lockin: LockinState
    tone: PilotTone  # phase referred to the segment's first sample
    tau0: float  # τ of the segment's first sample
    old: Line
    new: Line
    blend_start: float
    trends: tuple[Trend, Trend, Trend] | None = None  # σ2, c2, ωq
    last: DeviceBlock | None = None
    n_blocks: int = 0
    #: the trends (E13) of the sense pilot phasor's Re Z and Im Z over the adopted blocks
    pilot_trends: tuple[Trend, Trend] | None = None
    #: the lock-in whose blocks start half a block later (``PilotConfig.overlapping``),
    #: from the segment's sample n/2 on
    lockin_b: LockinState | None = None
    #: the sense cubic's mixing products (:func:`mixing_coefficients`): Bϑ of the last
    #: adopted block and (3/4) α2/D2 at 2p − pp and 2pp − p; Bϑ = 0: none subtracted
    mix: tuple[complex, complex, complex] = (0j, 0j, 0j)
    #: the rate anchor of the published estimates (E18); None before any estimate
    anchor: RateAnchor | None = None
    #: the variance the sense channel's drive-tone coefficients of the last blocks have
    #: from their probes (:func:`_drive_tone_noise`): what a block's own is judged
    #: against (:func:`_misfit`)
    recent_noise: tuple[float, ...] = ()


def _stiffness_pp(prm: GyroParams, pp: float, sigma2: float, c2: float) -> complex:
    return complex((1.0 + sigma2) ** 2 - pp * pp, c2 * pp)  # D2(pp) of (E10), linear


def device_init(cfg: PilotConfig, prm: GyroParams, dtau: float, tau0: float) -> DeviceIdState:
    """The stage at a segment's first sample (τ = ``tau0`` in the simulator's τ).

    Raises
    ------
    ParameterError
        If the pilot sits on the drive frequency or a block would be too short.
    """
    pp = cfg.tone.frequency
    n = default_block_samples(prm.p, pp, dtau, cfg.beats)
    free = (1.0 + prm.sigma2, 0.5 * prm.c2) if cfg.free_oscillation else None
    lock = initial_lockin_state(n, pp, dtau, p=prm.p, free=free)
    # the lock-in's pilot phase is pp·(k Δτ) from the segment start: fp sin(pp τ + ψp)
    # = fp sin(pp k Δτ + ψp + pp τ0)
    tone = cfg.tone.model_copy(update={"phase_rad": math.fmod(
        cfg.tone.phase_rad + pp * tau0, 2.0 * math.pi)})
    z0 = tone.force / _stiffness_pp(prm, pp, prm.sigma2, prm.c2)  # (E10), nominal
    line: Line = (z0, 0j, 0j, 0j, 0.0)
    return DeviceIdState(lockin=lock, tone=tone, tau0=tau0, old=line, new=line,
                         blend_start=-math.inf)


def _line(line: Line, tau: Real) -> tuple[Complex, Complex]:
    """The sense and drive phasors of ``line`` at ``tau`` by (E14)."""
    z, zr, zp, zpr, ref = line
    d = tau - ref
    return _hyperbola(z, zr, d)[0], _hyperbola(zp, zpr, d)[0]


def _line_rates(line: Line, tau: float) -> tuple[complex, complex]:
    """d/dτ of the sense and drive phasors of ``line`` at ``tau`` by (E14)."""
    z, zr, zp, zpr, ref = line
    d = np.array([tau - ref])
    return complex(_hyperbola(z, zr, d)[1][0]), complex(_hyperbola(zp, zpr, d)[1][0])


#: (E14) is used while the relative change |Ż/Z|·|τ − τ_ref| stays below this; beyond
#: (a phasor near 0, a rate that is mostly noise) the straight line is the safer guess.
_HYPERBOLA_MAX_CHANGE = 0.3


def _hyperbola(z: complex, rate: complex, d: Real) -> tuple[Complex, Complex]:
    """(value, d/dτ) at offsets ``d`` of a pilot phasor Z = F/D2(pp) whose stiffness D2
    moves linearly in τ (a temperature ramp): Z(τ_ref + d) = Z / (1 − (Ż/Z) d)   (E14),
    exact for linear D2, where the straight line Z + Ż d is off by Z (Ż d/Z)²."""
    if z == 0:
        return z + rate * d, np.full(np.shape(d), rate)
    u = (rate / z) * d
    # sample by sample (the same for any chunking), the line where |u| is too large
    ok = np.abs(u) <= _HYPERBOLA_MAX_CHANGE
    inv = np.where(ok, 1.0 / (1.0 - np.where(ok, u, 0.0)), 1.0 + u)
    rate_at = np.where(ok, rate * inv * inv, rate)
    return z * inv, rate_at  # (E14)


def _shrink(rate: complex, rate_var: float) -> complex:
    """A pilot phasor's fitted rate, shrunk towards 0 by the Wiener factor
    |Ż|²/(|Ż|² + 2 E|noise|²): the prediction reaches 1.5 blocks ahead, where a rate that
    is only noise (a constant pilot response) would add √12 · 1.5 ≈ 5× the phasor's own
    noise to what is subtracted, while a drift well above the noise is kept."""
    m2 = abs(rate) ** 2
    noise2 = 2.0 * rate_var
    return rate * (m2 / (m2 + 2.0 * noise2)) if m2 > 0.0 else rate


def _prediction(old: Line, new: Line, blend_start: float, span: float, tau: Real
                ) -> tuple[Complex, Complex]:
    """The pilot's sense and drive phasors predicted at ``tau``: the ``old`` line blended
    into the ``new`` one over ``span`` from ``blend_start``, so continuous in τ (a step in
    the subtracted tone would be a step in the rate demodulator's input)."""
    zs_new, zp_new = _line(new, tau)
    w = np.clip((tau - blend_start) / span, 0.0, 1.0)
    if not np.any(w < 1.0):
        return zs_new, zp_new
    zs_old, zp_old = _line(old, tau)
    return zs_old + w * (zs_new - zs_old), zp_old + w * (zp_new - zp_old)


def _trends(t: tuple[Trend, Trend, Trend] | None, b: DeviceBlock, horizon: int,
            share: float = 1.0) -> tuple[Trend, Trend, Trend] | None:
    """The σ2, c2, ωq trends (E13) with block ``b`` taken in (a block with a non-finite
    value or std leaves them as they were); ``share``: the factor on its variances
    (2 for blocks that overlap by half, which hold half their samples in common). A
    misfit block's own c2 slope is not taken; it doubts the c2 trend's slope instead
    (``slope_doubt``)."""
    e, r = b.sense, b.rate
    vals = ((e.sigma2, e.sigma2_std), (e.c2, e.c2_std), (r.quadrature, r.quadrature_std))
    if not all(math.isfinite(v) and math.isfinite(sd) for v, sd in vals):
        return t
    slopes: tuple[tuple[float, float] | None, ...] = (None, None, None)
    doubt = (False, False, False)
    if b.own_rates is not None:
        (s2_rate, s2_var), (c2_rate, c2_var) = b.own_rates
        slopes = ((s2_rate, share * s2_var),
                  None if b.misfit else (c2_rate, share * c2_var), None)
        doubt = (False, b.misfit, False)
    s2, c2, wq = (trend_update(None if t is None else t[i], b.tau, v, share * sd * sd,
                               horizon, slopes[i], doubt[i])
                  for i, (v, sd) in enumerate(vals))
    return s2, c2, wq


def _in_startup(b: BlockPhasors, sense: SenseEstimate, cfg: PilotConfig) -> bool:
    """Whether block ``b`` starts within ``cfg.startup_time_constants`` sense time
    constants 2/c2 of the segment's first sample: the start-up's free oscillation at w,
    decaying as e^{−c2 τ/2}, then still moves the block's phasors, and their rates of
    change read as a drift that is not there."""
    return b.k_start * b.span_tau / b.n < cfg.startup_time_constants * 2.0 / sense.c2


#: Relative accuracy of a block's own rate of change as a model: (E10) neglects Z̈ and
#: the softening's own drift, and noise-free ramps read their slope ≈ 3 % off.
SLOPE_REL_ACCURACY = 0.05


def _own_rates(b: BlockPhasors, tone: PilotTone, sense: SenseEstimate, cfg: PilotConfig
               ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The block's own dσ2/dτ and dc2/dτ (:func:`sense_rates`), each variance at least
    (:data:`SLOPE_REL_ACCURACY` × the rate)²; None in the start-up (:func:`_in_startup`)."""
    if _in_startup(b, sense, cfg):
        return None
    (s2, v2), (c2, vc) = sense_rates(b, tone, sense)
    floor = SLOPE_REL_ACCURACY**2
    return (s2, max(v2, floor * s2 * s2)), (c2, max(vc, floor * c2 * c2))


#: The blocks whose drive-tone noise a block's own is judged against.
MISFIT_BLOCKS = 4
#: A block whose sense channel's drive-tone noise (:func:`_drive_tone_noise`) exceeds
#: this many times the median of the last blocks' holds what its model cannot: a step
#: of the drive-frequency response (a drift that starts or stops inside it: the lag of
#: that near-resonant response steps), which leaks into the pilot's bins.
MISFIT_VARIANCE_RATIO = 9.0


def _drive_tone_noise(b: BlockPhasors) -> float:
    """The variance the sense channel's probes give its drive-tone phasor (both
    components)."""
    return float(b.cov_sense[0, 0] + b.cov_sense[1, 1])


def _misfit(noise: float, recent: tuple[float, ...]) -> bool:
    """Whether a block whose sense channel reads ``noise`` at the drive tone
    (:func:`_drive_tone_noise`) misfits there (:data:`MISFIT_VARIANCE_RATIO` against the
    median of ``recent``, the last blocks'): its own c2 slope is then the step's leak."""
    return bool(recent) and noise > MISFIT_VARIANCE_RATIO * statistics.median(recent)


def _piece_samples(lock: LockinState, lock_b: LockinState | None, overlapping: bool,
                   remaining: int) -> int:
    """Samples of the next piece of a chunk.

    Returns
    -------
    int
        Up to the next block boundary of ``lock`` or ``lock_b``, or, before the
        half-shifted lock-in starts (``overlapping``, ``lock_b`` None), up to its start;
        at most ``remaining``.
    """
    n_blk = lock.block_samples
    half = n_blk // 2
    take = min(n_blk - (lock.k - lock.offset) % n_blk, remaining)
    if lock_b is not None:
        take = min(take, n_blk - (lock.k - lock_b.offset) % n_blk)
    elif overlapping and lock.k < half:
        take = min(take, half - lock.k)  # the half-shifted lock-in starts there
    return take


def _adopted(st: DeviceIdState, b: BlockPhasors, sense_id: SenseEstimate,
             cfg: PilotConfig, prm: GyroParams, span: float, share: float
             ) -> DeviceIdState:
    """``st`` with block ``b``'s pilot phasors adopted for the subtraction.

    The prediction blends, over ``span`` from the block's end, from what was subtracted
    there (moving on at the slope then in effect) into the line through the Re Z, Im Z
    trends (E13) with ``b``'s rates (:func:`_shrink`; none in the start-up); the first
    adopted block replaces the nominal guess at once. The mixing coefficients become
    ``b``'s (E17). Of ``st`` only the prediction, the Z trends, the mixing coefficients,
    the tone and Δτ are read.
    """
    old, new, blend = st.old, st.new, st.blend_start
    end = (b.k_start + b.n) * st.lockin.dt_tau  # the block's end: the new line takes over here
    # blend from what was subtracted at this instant, moving on at the slope in
    # effect then (a drifting pilot response, a temperature ramp, is not held)
    zs_end, zp_end = _prediction(old, new, blend, span, np.array([end]))
    w_end = min(max((end - blend) / span, 0.0), 1.0)
    (rs_old, rp_old), (rs_new, rp_new) = _line_rates(old, end), _line_rates(new, end)
    old = (complex(zs_end[0]), rs_old + w_end * (rs_new - rs_old),
           complex(zp_end[0]), rp_old + w_end * (rp_new - rp_old), end)
    first = not math.isfinite(blend)
    z_trends = _pilot_trends(st.pilot_trends, b, sense_id, cfg, share)
    z_s = complex(z_trends[0].x, z_trends[1].x)
    if _in_startup(b, sense_id, cfg):  # its rates hold the start-up's decay
        new = (z_s, 0j, b.z_phi, 0j, b.tau_mid)
    else:
        new = (z_s, _shrink(b.z_theta_rate, b.rate_variance(1, 1)), b.z_phi,
               _shrink(b.z_phi_rate, b.rate_variance(1, 0)), b.tau_mid)
    if first:  # the nominal guess is replaced at once, not blended from
        old = new
    mix = mixing_coefficients(b.b_theta, b.z_theta, b.p, st.tone.frequency, sense_id,
                              prm.alpha2)
    return replace(st, old=old, new=new, blend_start=end, mix=mix, pilot_trends=z_trends)


def _take_block(st: DeviceIdState, b: BlockPhasors, cfg: PilotConfig, prm: GyroParams,
                span: float, share: float, thermal_variance_rad2: float
                ) -> tuple[DeviceIdState, DeviceBlock | None]:
    """Block ``b`` identified and taken into ``st``.

    Returns
    -------
    DeviceIdState
        ``st`` with the block in the σ2, c2, ωq trends (E13), as the last block and in
        the count, and its pilot phasors adopted (:func:`_adopted`) unless their std
        exceeds ``cfg.adopt_rel`` × |Z| (a transient in the block); ``st`` itself for
        a block that cannot be identified. ``st``'s lock-ins give only Δτ.
    DeviceBlock or None
        What the block identified; None if it cannot be identified.
    """
    try:
        sense_id, sep = identify_block(b, st.tone, b.p, prm,
                                       thermal_variance_rad2=thermal_variance_rad2)
    except ParameterError:
        return st, None
    dtau = st.lockin.dt_tau
    predicted, _ = _prediction(st.old, st.new, st.blend_start, span, np.array([b.tau_mid]))
    noise = _drive_tone_noise(b)
    db = DeviceBlock(tau=st.tau0 + b.tau_mid, sense=sense_id, rate=sep,
                     end_tau=st.tau0 + (b.k_start + b.n) * dtau,
                     pilot_residual=abs(b.z_theta - complex(predicted[0])),
                     pilot_response=abs(b.z_theta),
                     own_rates=_own_rates(b, st.tone, sense_id, cfg),
                     misfit=_misfit(noise, st.recent_noise))
    trends = _trends(st.trends, db, cfg.horizon_blocks, share)
    if trends is not None:
        db = replace(db, smoothed=trend_values(trends, db.tau), trends=trends)
    st = replace(st, trends=trends, last=db, n_blocks=st.n_blocks + 1,
                 recent_noise=(*st.recent_noise, noise)[-MISFIT_BLOCKS:])
    if thermal_variance_rad2:  # Z's noise with its Brownian part (E15)
        b = with_pilot_thermal(b, st.tone.frequency, sense_id.sigma2, sense_id.c2, prm,
                               thermal_variance_rad2)
    if math.sqrt(float(b.cov_sense[2, 2])) > cfg.adopt_rel * abs(b.z_theta):
        return st, db  # a block with a transient in it (start-up): its line would mislead
    return _adopted(st, b, sense_id, cfg, prm, span, share), db


def device_step(st: DeviceIdState, cfg: PilotConfig, prm: GyroParams, drive: Real,
                sense: Real, p: float | None = None, thermal_variance_rad2: float = 0.0
                ) -> tuple[DeviceIdState, Real, Real, list[DeviceBlock]]:
    """One accepted chunk: (new state, drive and sense without the pilot, blocks done).

    ``p`` is the chunk's drive frequency (default ``prm.p``): under a PLL it moves from
    chunk to chunk, and the lock-in's drive phase and each block's mean p follow it.
    ``thermal_variance_rad2`` is θ1 of the Brownian noise (the blocks' std count it by
    (E15)). The chunk is worked through in pieces that end at the lock-in's block
    boundaries, so a block's prediction takes over at its end whatever the chunking (the
    output does not depend on it). Non-identifiable blocks (no pilot in the signal) are
    skipped; the subtraction then keeps its last prediction.
    """
    lock, lock_b = st.lockin, st.lockin_b
    dtau = lock.dt_tau
    pp = st.tone.frequency
    n_blk = lock.block_samples
    half = n_blk // 2
    p_chunk = prm.p if p is None else p
    span = n_blk * dtau
    if cfg.overlapping:  # a block ends every half block: lines follow each other as fast
        span = half * dtau
    share = 2.0 if cfg.overlapping else 1.0  # two overlapping blocks hold one's samples
    sense_clean = np.empty_like(sense, dtype=np.float64)
    drive_clean = np.empty_like(drive, dtype=np.float64)
    blocks: list[DeviceBlock] = []
    pos = 0
    while pos < drive.size:
        take = _piece_samples(lock, lock_b, cfg.overlapping, drive.size - pos)
        piece = slice(pos, pos + take)
        tau = np.arange(lock.k, lock.k + take, dtype=np.float64) * dtau  # segment τ
        carrier = np.exp(1j * pp * tau)
        zs, zp = _prediction(st.old, st.new, st.blend_start, span, tau)
        theta = np.empty(take)
        lock, done = lockin_step(lock, drive[piece], sense[piece], p_chunk, theta)
        if lock_b is not None:
            lock_b, done_b = lockin_step(lock_b, drive[piece], sense[piece], p_chunk)
            done += done_b  # at most one of the two ends a block here
        elif cfg.overlapping and lock.k == half:
            lock_b = initial_lockin_state(n_blk, pp, dtau, k0=half, theta0=lock.theta,
                                          p=prm.p, offset=half, free=lock.free_next)
        sense_clean[piece] = (sense[piece] - (zs * carrier).real
                              - mixing_products(st.mix, zs, theta, pp * tau))
        drive_clean[piece] = drive[piece] - (zp * carrier).real
        pos += take
        for b in done:  # st's lock-ins stay the chunk's first: only Δτ is read there
            st, db = _take_block(st, b, cfg, prm, span, share, thermal_variance_rad2)
            if db is not None:
                blocks.append(db)
                if cfg.free_oscillation:  # the next blocks' free oscillation
                    w, a = (_free_oscillation(db, b, prm.alpha2)
                            if _in_startup(b, db.sense, cfg) else (math.nan, math.nan))
                    lock = with_free_oscillation(lock, w, a)
                    if lock_b is not None:
                        lock_b = with_free_oscillation(lock_b, w, a)
    return (DeviceIdState(lockin=lock, tone=st.tone, tau0=st.tau0, old=st.old, new=st.new,
                          blend_start=st.blend_start, trends=st.trends, last=st.last,
                          n_blocks=st.n_blocks, mix=st.mix, pilot_trends=st.pilot_trends,
                          lockin_b=lock_b, anchor=st.anchor, recent_noise=st.recent_noise),
            drive_clean, sense_clean, blocks)


def _free_oscillation(db: DeviceBlock, b: BlockPhasors, alpha2: float
                      ) -> tuple[float, float]:
    """(w_eff, c2/2) of the sense mode after block ``db`` (phasors ``b``): the frequency
    and decay rate of its free oscillation, from the σ2 and c2 trends (E13) at the
    block (its own estimate before there are trends), softened as the pilot tone sees
    it (:func:`~gyro_ident.estimator.device.pilot.pilot_softening`, ``alpha2`` the
    sense cubic)."""
    s2, c2 = db.sense.sigma2, db.sense.c2
    if db.smoothed is not None:
        s2, c2 = db.smoothed[0], db.smoothed[2]
    w2 = (1.0 + s2) ** 2 - pilot_softening(b.b_theta, b.z_theta, alpha2)
    return (math.sqrt(w2) if w2 > 0.0 else math.nan), 0.5 * c2


def _pilot_trends(t: tuple[Trend, Trend] | None, b: BlockPhasors, sense: SenseEstimate,
                  cfg: PilotConfig, share: float = 1.0) -> tuple[Trend, Trend]:
    """The trends (E13) of Re Z and Im Z with block ``b``'s sense pilot phasor taken in,
    and its rate of change unless the block is in the start-up (:func:`_in_startup`):
    the subtraction takes their level, not one block's noisy phasor (a 2-beat block's Z
    has twice the noise of an 8-beat one's, and the subtracted tone's noise beats
    through the rate), with the block's own rate, shrunk (:func:`_shrink`)."""
    var = share * float(b.cov_sense[2, 2])
    rate = (None if _in_startup(b, sense, cfg)
            else (b.z_theta_rate, share * b.rate_variance(1, 1)))
    parts = []
    for i, (y, r) in enumerate(((b.z_theta.real, b.z_theta_rate.real),
                                (b.z_theta.imag, b.z_theta_rate.imag))):
        slope = None if rate is None else (r, rate[1])
        parts.append(trend_update(None if t is None else t[i], b.tau_mid, y, var,
                                  cfg.horizon_blocks, slope))
    return parts[0], parts[1]


def mixing_coefficients(b_theta: complex, z_theta: complex, p: float, pp: float,
                        sense: SenseEstimate, alpha2: float
                        ) -> tuple[complex, complex, complex]:
    """The coefficients of :func:`mixing_products` from one block: Bϑ and (3/4) α2/D2(ν)
    at ν = 2p − pp and 2pp − p, D2(ν) = w² − ν² + i c2 ν with
    w² = (1 + σ2)² − (3/2) α2 (|Bϑ|² + |Z|²) (both tones soften the spring for a third
    line, the cubic's cross terms) (E17)."""
    if alpha2 == 0.0 or b_theta == 0:
        return 0j, 0j, 0j
    w2 = (1.0 + sense.sigma2) ** 2 - 1.5 * alpha2 * (abs(b_theta) ** 2 + abs(z_theta) ** 2)
    nu_a, nu_b = 2.0 * p - pp, 2.0 * pp - p
    d_a = complex(w2 - nu_a * nu_a, sense.c2 * nu_a)
    d_b = complex(w2 - nu_b * nu_b, sense.c2 * nu_b)
    return b_theta, 0.75 * alpha2 / d_a, 0.75 * alpha2 / d_b


def mixing_products(mix: tuple[complex, complex, complex], z: Complex, theta: Real,
                    pilot_phase: Real) -> Real:
    """The sense motion at the cubic's third-order mixing products of the drive-frequency
    motion Bϑ e^{iθ} and the pilot's Z e^{i pp τ}:

        ϑ ⊃ Re[(3/4) α2 Bϑ² Z̄ e^{i(2θ − pp τ)} / D2(2p − pp)
             + (3/4) α2 Z² B̄ϑ e^{i(2 pp τ − θ)} / D2(2pp − p)]                    (E17)

    (the terms of α2 ϑ³ at those frequencies, as forces on (E2), through the sense
    compliance). Both lie |pp − p| from the drive frequency, inside the rate band: a
    beat the dynamic filter would read as a rate oscillation (±2 % of the rate on a
    device with quadrature 10× the rate and α2 = 1). ``mix`` is
    :func:`mixing_coefficients`' (Bϑ = 0: nothing), ``z`` the pilot phasor at each
    sample, ``theta`` the drive phase and ``pilot_phase`` pp τ there."""
    b, k_a, k_b = mix
    if b == 0:
        return np.zeros(np.shape(theta))
    x_a = (k_a * b * b) * np.conj(z) * np.exp(1j * (2.0 * theta - pilot_phase))  # (E17)
    x_b = (k_b * np.conj(b)) * z * z * np.exp(1j * (2.0 * pilot_phase - theta))  # (E17)
    return np.asarray((x_a + x_b).real, dtype=np.float64)


def injections(blocks: list[DeviceBlock], alpha2: float) -> list[Injection]:
    """For each block just identified: at τ of its end, σ2, c2 and ωq predicted along
    their trends (E13) to that instant, with their rates of change, for the dynamic
    filter (D11), where they are consider states (its updates do not move them). The std
    is the trend's own (not scaled by λ_ν) in the middle of the next block: the filter
    moves the values along the rates until then. What the scatter of the blocks adds is
    in the published std (:mod:`~gyro_ident.estimator.device.device_fields`).

    The σ2 handed over is the one the drive-frequency motion sees while the pilot moves
    the plate by the block's |Z| (:func:`pilot_softened_sigma2`, ``alpha2`` the sense
    cubic): (D1) holds only the motion's own softening."""
    out = []
    for b in blocks:
        if b.trends is None:
            continue
        t_mid = 2.0 * b.end_tau - b.tau  # half a block after its end
        vals = []
        for tr in b.trends:
            v, _, rate, _ = trend_at(tr, b.end_tau)
            vals.append((v, math.sqrt(trend_at(tr, t_mid, matched=False)[1]), rate))
        (s2, s2_sd, s2_r), (c2, c2_sd, c2_r), (wq, wq_sd, wq_r) = vals
        s2 = pilot_softened_sigma2(s2, complex(b.pilot_response), alpha2)
        out.append(Injection(b.end_tau, s2, s2_sd, c2, c2_sd, wq, wq_sd, s2_r, c2_r, wq_r))
    return out


def inject_sense(dyn: DynamicState, inj: Injection, g: float, p: float = 1.0
                 ) -> DynamicState:
    """The pilot stage's σ2, c2 and kq = ωq g (E8) (``g`` = (1 − j4) p) replace those of
    every model of the dynamic filter, and their rates of change become its drift (D11).

    Their values become the stage's, their variances its variances, and their
    covariances with the other states are cleared: the pilot, not the envelope's
    in-phase part, then decides σ2 and kq (what separates rate from quadrature) and c2
    (the scale factor); the filter keeps following ωz at its bandwidth and moves the
    three along their rates until the next injection.

    The envelope the filter holds was explained with the σ2 and c2 it had: with the
    new ones the same envelope means another rate. Each model's ωz moves by what (E12)
    gives for the change of D at the envelope ratio R = Θ/Φ,
    Δωz = −Im(R (2(1 + σ2) Δσ2 + i p Δc2))/g, and its variance gains Δωz² (the
    linearisation's own error): on the first identification, where the told σ2 may be
    far off, the rate is then right at once instead of after the filter's settling.
    """
    xs, ps = dyn.xs.copy(), dyn.ps.copy()
    phi = complex(dyn.prev[1], dyn.prev[2])
    if phi != 0 and g != 0:
        for m in range(xs.shape[0]):
            r = complex(xs[m, 0], xs[m, 1]) / phi
            d_d = (2.0 * (1.0 + inj.sigma2) * (inj.sigma2 - xs[m, env.I_SIGMA2])
                   + 1j * p * (inj.c2 - xs[m, env.I_C2]))
            d_wz = -(r * d_d).imag / g  # (E12)
            if math.isfinite(d_wz):
                xs[m, env.I_OMEGA] += d_wz
                ps[m, env.I_OMEGA, env.I_OMEGA] += d_wz * d_wz
    for i, value, std in ((env.I_SIGMA2, inj.sigma2, inj.sigma2_std),
                          (env.I_C2, inj.c2, inj.c2_std),
                          (env.I_KQ, inj.quadrature * g, inj.quadrature_std * abs(g))):
        xs[:, i] = value
        ps[:, i, :] = 0.0
        ps[:, :, i] = 0.0
        ps[:, i, i] = std * std
    drift = np.array([inj.sigma2_rate, inj.quadrature_rate * g, inj.c2_rate])
    return DynamicState(xs=xs, ps=ps, mu=dyn.mu, prev=dyn.prev, n_blocks=dyn.n_blocks,
                        drift=drift)


def trend_values(t: tuple[Trend, Trend, Trend], tau: float
                 ) -> tuple[float, float, float, float, float, float]:
    """(σ2, std, c2, std, ωq, std) of the trends (E13) predicted to ``tau``."""
    out: list[float] = []
    for tr in t:
        v, var, _, _ = trend_at(tr, tau)
        out += [v, math.sqrt(var)]
    return out[0], out[1], out[2], out[3], out[4], out[5]

