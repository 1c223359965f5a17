"""Per-gyro estimator state machine: chunk in → (state, estimates) out, never raises.

Symbols
-------
==========  ================================================================
τ           dimensionless time ω1 t; chunk time base ``t0``, step ``dt``
Δτ          ω1 dt (``time_unit = "s"``) or dt (``time_unit = "tau"``)
ωz          rate estimate; ``omega_z_rad_s`` = ωz ω1 when ω1 is known (9)
==========  ================================================================

``step(state, chunk)`` classifies every chunk exactly once (``FaultCounters``):
accepted, duplicate (seq equal to the last one), out_of_order (seq lower), nonfinite
(NaN/Inf sample), bad_length (drive/sense lengths differ, empty, not 1-D, too long),
bad_time (dt not finite/positive, t0 not finite, unknown unit or seconds without ω1).
Events are counted beside: gaps (seq jumped; ``missing`` chunks), time jumps (t0 not
where the previous chunk ended), rate changes (dt changed), restarts (seq back to 0)
and resets. Any event that breaks contiguity starts a new *segment*: the demodulator
window and the Kalman filter restart, so no estimate ever uses samples from both sides
of a hole. A rejected chunk is a hole too. Each estimate names the first chunk of its
demodulation window (``window_seq_first``) and of its segment (``segment_seq_first``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.estimator.demod import DemodBlocks, DemodState, demod_init, demod_step
from gyro_ident.estimator.identify import identify
from gyro_ident.estimator.kalman import (
    KalmanConfig,
    KalmanState,
    kalman_init,
    kalman_step,
    measurement_variance,
)
from gyro_ident.estimator.warnings import (
    EstimateWarning,
    WarningConfig,
    estimate_warnings,
    jump_risk,
)
from gyro_ident.params import GyroParams

__all__ = [
    "Chunk",
    "Estimate",
    "EstimatorConfig",
    "FaultCounters",
    "GyroEstimatorState",
    "initial_state",
    "step",
]

log = logging.getLogger(__name__)

Method = Literal["corrected", "87", "88"]


class EstimatorConfig(BaseModel):
    """Everything the estimator needs for one device."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    params: GyroParams
    window_periods: float = Field(50.0, gt=0.0, description="boxcar length N, drive periods")
    output_decimation: int = Field(1, ge=1, description="publish every k-th block")
    method: Method = Field("corrected", description="rate formula fed to the filter")
    coriolis: Literal["linear", "msm"] = Field(
        "linear", description="corrected ωz: −P/2 (exact linear) or P/(σ2−2) as in (61)")
    kalman: KalmanConfig = KalmanConfig.model_validate({})
    warnings: WarningConfig = WarningConfig.model_validate({})
    max_chunk_samples: int = Field(50_000_000, ge=1)
    time_tolerance: float = Field(1e-3, gt=0.0, description="t0 continuity, in samples")


class Chunk(BaseModel):
    """A chunk of samples (the offline form of the wire's ``SignalChunk``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    gyro_id: str
    seq: int
    t0: float
    dt: float
    time_unit: str
    drive: Any
    sense: Any


class SignalLike(Protocol):
    """What :func:`step` reads from a chunk (``gyro_ident.protocol.wire.SignalChunk`` fits)."""

    @property
    def seq(self) -> int: ...
    @property
    def t0(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def time_unit(self) -> str: ...
    @property
    def drive(self) -> Any: ...
    @property
    def sense(self) -> Any: ...


class FaultCounters(BaseModel):
    """Chunk classes (each received chunk counted once) and stream events."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    received: int = 0
    accepted: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    nonfinite: int = 0
    bad_length: int = 0
    bad_time: int = 0
    gaps: int = 0
    missing: int = 0
    time_jumps: int = 0
    rate_changes: int = 0
    restarts: int = 0
    resets: int = 0
    kalman_jumps: int = 0
    estimates: int = 0
    samples: int = 0

    def bump(self, **inc: int) -> FaultCounters:
        """A copy with the named counters increased."""
        data = self.model_dump()
        for k, v in inc.items():
            data[k] += v
        return FaultCounters(**data)

    @property
    def rejected(self) -> int:
        """Chunks dropped for bad content or order."""
        return self.duplicate + self.out_of_order + self.nonfinite + self.bad_length + self.bad_time


class Estimate(BaseModel):
    """One published estimate; the first fields map 1:1 to ``RateMessage``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    gyro_id: str
    seq: int
    t: float
    omega_z: float
    omega_z_rad_s: float | None
    omega_z_std: float
    a1: float
    a2: float
    psi1: float
    psi2: float
    sigma2_est: float
    method: str
    warnings: list[EstimateWarning]
    time_unit: Literal["s", "tau"]
    omega_z_88: float
    omega_z_87: float
    omega_z_corrected: float
    omega_z_raw: float
    sigma2_bias: float  # ω88 − ωcorrected
    domega_dsigma2: float  # d(ω88)/dσ2 of the device at the operating point
    window_start_seq: int
    n_samples: int
    kalman_reset: bool
    # not in RateMessage
    tau: float
    bias_88_rel: float  # (ω88 − ωcorrected)/|ωcorrected|
    domega_corr_dsigma2: float  # ∂ωcorrected/∂σ2 at fixed measurements
    segment_seq_first: int

    def rate_fields(self) -> dict[str, Any]:
        """The ``RateMessage`` fields as a JSON-ready mapping."""
        data = self.model_dump(mode="json")
        for k in _NOT_IN_MESSAGE:
            data.pop(k)
        return data


_NOT_IN_MESSAGE = ("tau", "bias_88_rel", "domega_corr_dsigma2", "segment_seq_first")


@dataclass(frozen=True)
class _Segment:
    """A contiguous run of accepted chunks."""

    seq_first: int
    dtau: float
    prm: GyroParams  # device with the stream's p and ω1
    demod: DemodState
    window_seq_first: int  # chunk in which the pending block started
    kalman: KalmanState | None = None
    blocks_seen: int = 0


@dataclass(frozen=True)
class GyroEstimatorState:
    """Everything one gyro's estimator carries between chunks."""

    gyro_id: str
    last_seq: int | None = None
    next_tau: float | None = None
    dtau: float | None = None
    segment: _Segment | None = None
    counters: FaultCounters = field(default_factory=FaultCounters)
    last: Estimate | None = None
    logged: frozenset[str] = frozenset()
    # (ωz, σ2) of the last jump-risk computation, its result, blocks since
    fold_cache: tuple[tuple[float, float], tuple[bool, float], int] | None = None


def initial_state(gyro_id: str) -> GyroEstimatorState:
    """The state before any chunk."""
    return GyroEstimatorState(gyro_id=gyro_id)


def _log_once(st: GyroEstimatorState, kind: str, msg: str) -> GyroEstimatorState:
    if kind in st.logged:
        return st
    log.warning("gyro %s: %s (further %s are counted, not logged)", st.gyro_id, msg, kind)
    return replace(st, logged=st.logged | {kind})


def _reject(st: GyroEstimatorState, kind: str, msg: str, seq: int | None) -> GyroEstimatorState:
    st = _log_once(st, kind, msg)
    counters = st.counters.bump(**{kind: 1})
    if kind in ("nonfinite", "bad_length", "bad_time"):  # a hole in the stream
        if st.segment is not None:
            counters = counters.bump(resets=1)
        # the stream state (last_seq) stays: a rejected chunk moves nothing
        return replace(st, counters=counters, segment=None, next_tau=None)
    return replace(st, counters=counters)


def _as_1d(x: Any) -> np.ndarray | None:
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.ndim == 1 else None


def step(
    state: GyroEstimatorState, chunk: SignalLike, cfg: EstimatorConfig
) -> tuple[GyroEstimatorState, list[Estimate]]:
    """Consume one chunk; return the new state and the estimates it completed."""
    st = replace(state, counters=state.counters.bump(received=1))
    prm = cfg.params
    try:
        seq = int(chunk.seq)
        t0 = float(chunk.t0)
        dt = float(chunk.dt)
        unit = str(chunk.time_unit)
    except (TypeError, ValueError, AttributeError, OverflowError):
        return _reject(st, "bad_time", "chunk header unreadable", None), []
    # order
    if st.last_seq is not None:
        if seq == st.last_seq:
            return _reject(st, "duplicate", f"duplicate seq {seq}", None), []
        if seq < st.last_seq:
            if seq == 0:  # publisher restarted
                st = replace(st, counters=st.counters.bump(restarts=1), last_seq=None,
                             segment=None, next_tau=None)
            else:
                return _reject(st, "out_of_order", f"seq {seq} after {st.last_seq}", None), []
    # time base
    omega1 = getattr(chunk, "omega1_rad_s", None) or prm.omega1_rad_s
    if unit == "s":
        scale = omega1
    elif unit == "tau":
        scale = 1.0
    else:
        scale = None
    if scale is None or not (math.isfinite(dt) and dt > 0 and math.isfinite(t0)):
        return _reject(st, "bad_time", f"unusable time base (unit={unit!r}, dt={dt!r})", seq), []
    tau0, dtau = t0 * scale, dt * scale
    p_drive = _stream_params(prm, chunk).p
    window = 2.0 * math.pi * cfg.window_periods / (p_drive * dtau)  # samples per block
    if not (p_drive * dtau < math.pi and window <= cfg.max_chunk_samples):
        why = ("below the Nyquist rate of the drive" if p_drive * dtau >= math.pi
               else f"{window:.3g} samples per averaging window")
        return _reject(st, "bad_time", f"unusable sample interval dt={dt!r}: {why}", seq), []
    drive, sense = _as_1d(chunk.drive), _as_1d(chunk.sense)
    if (drive is None or sense is None or drive.size != sense.size or drive.size == 0
            or drive.size > cfg.max_chunk_samples):
        return _reject(st, "bad_length", f"bad sample arrays in seq {seq}", seq), []
    if not (np.isfinite(drive).all() and np.isfinite(sense).all()):
        return _reject(st, "nonfinite", f"NaN/Inf samples in seq {seq}", seq), []
    # contiguity
    seg = st.segment
    counters = st.counters
    if seg is not None:
        broken = None
        if st.last_seq is not None and seq != st.last_seq + 1:
            counters = counters.bump(gaps=1, missing=seq - st.last_seq - 1)
            broken = "gaps"
        elif abs(dtau - seg.dtau) > 1e-9 * seg.dtau:
            counters = counters.bump(rate_changes=1)
            broken = "rate_changes"
        elif st.next_tau is not None and abs(tau0 - st.next_tau) > cfg.time_tolerance * dtau + (
                1e-12 * abs(tau0)):
            counters = counters.bump(time_jumps=1)
            broken = "time_jumps"
        if broken is not None:
            st = _log_once(st, broken, f"stream broken at seq {seq} ({broken}): restarting")
            counters = counters.bump(resets=1)
            seg = None
    elif st.last_seq is not None and seq > st.last_seq + 1:
        counters = counters.bump(gaps=1, missing=seq - st.last_seq - 1)
    counters = counters.bump(accepted=1, samples=int(drive.size))
    if seg is None:
        seg_prm = _stream_params(prm, chunk)
        seg = _Segment(seq_first=seq, dtau=dtau, window_seq_first=seq, prm=seg_prm,
                       demod=demod_init(seg_prm.p, dtau, tau0, cfg.window_periods))
    window_first = seg.window_seq_first if seg.demod.n_pending else seq
    demod, blocks = demod_step(seg.demod, drive, sense,
                               peaks=cfg.warnings.saturation_level is not None)
    pending_first = seq if (blocks.size or not seg.demod.n_pending) else seg.window_seq_first
    seg = replace(seg, demod=demod, window_seq_first=pending_first)
    st = replace(st, last_seq=seq, next_tau=tau0 + drive.size * dtau, dtau=dtau)
    estimates: list[Estimate] = []
    if blocks.size:
        seg, counters, estimates, fold = _estimates(st, seg, counters, blocks, seq,
                                                    window_first, cfg)
        st = replace(st, fold_cache=fold)
    st = replace(st, segment=seg, counters=counters.bump(estimates=len(estimates)))
    if estimates:
        st = replace(st, last=estimates[-1])
    return st, estimates


def _stream_params(prm: GyroParams, chunk: SignalLike) -> GyroParams:
    """The device with the stream's drive frequency p and ω1 when the chunk gives them."""
    change: dict[str, float] = {}
    p = getattr(chunk, "p", None)
    if p is not None and math.isfinite(float(p)) and float(p) > 0 and abs(p - prm.p) > 1e-15:
        change["sigma1"] = float(p) - 1.0
    om = getattr(chunk, "omega1_rad_s", None)
    if om is not None and om != prm.omega1_rad_s and math.isfinite(float(om)) and om > 0:
        change["omega1_rad_s"] = float(om)
    return prm.replace(**change) if change else prm


def _estimates(
    st: GyroEstimatorState, seg: _Segment, counters: FaultCounters, b: DemodBlocks,
    seq: int, window_first: int, cfg: EstimatorConfig,
) -> tuple[_Segment, FaultCounters, list[Estimate], Any]:
    prm = seg.prm
    dpsi = b.psi1 - b.psi2
    with np.errstate(all="ignore"):
        ident = identify(b.a1, b.a2, dpsi, prm, coriolis=cfg.coriolis)
    omega1 = prm.omega1_rad_s
    period = b.tau_mid[1] - b.tau_mid[0] if b.size > 1 else seg.demod.block_len * seg.dtau
    out: list[Estimate] = []
    kal = seg.kalman
    fold_cache = st.fold_cache
    for i in range(b.size):
        first = window_first if i == 0 else seq
        a1, a2 = float(b.a1[i]), float(b.a2[i])
        raw = {"corrected": ident.omega_z[i], "87": ident.omega_z_87[i],
               "88": ident.omega_z_88[i]}
        method: str = cfg.method
        z = float(raw[method])
        if not math.isfinite(z):
            method = "88"
            z = float(raw["88"])
        # var(ωz)/ωz² = var(a1)/a1² + var(a2)/a2² (phase terms vanish near Δ = π)
        r = z * z * (float(b.var_a1[i]) / a1**2 + float(b.var_a2[i]) / a2**2) if (
            a1 > 0 and a2 > 0) else math.inf
        s2 = float(ident.sigma2[i]) if math.isfinite(ident.sigma2[i]) else 0.0
        wcfg = cfg.warnings
        if wcfg.fold_check == "off" or not (math.isfinite(z) and z != 0.0) or not (
                a1 > wcfg.min_drive_amplitude):
            fold = (False, 0.0)
        elif fold_cache is not None and (_near(fold_cache[0], z, s2)
                                         or fold_cache[2] < _FOLD_MIN_BLOCKS):
            fold = fold_cache[1]
            fold_cache = (fold_cache[0], fold, fold_cache[2] + 1)
        else:
            fold = jump_risk(prm, z, s2, wcfg.fold_index_tol, wcfg.fold_check == "exact")
            fold_cache = ((z, s2), fold, 0)
        warns = estimate_warnings(
            prm, cfg.warnings, a1=a1, sigma2=s2, omega_z=z,
            omega_z_88=float(ident.omega_z_88[i]),
            peak=max(float(b.peak_phi[i]), float(b.peak_theta[i])), multivalued=fold)
        collapsed = any(w.code == "drive_collapsed" for w in warns)
        jumped = False
        tau = float(b.tau_mid[i])
        w88, wc = float(ident.omega_z_88[i]), float(ident.omega_z[i])
        if collapsed or not math.isfinite(z) or not math.isfinite(r):
            method = "none"
        elif kal is None:
            kal = kalman_init(z, r, tau, cfg.kalman, period)
            jumped = True
        else:
            kal, jumped = kalman_step(kal, z, r, tau, cfg.kalman)
            if jumped:
                counters = counters.bump(kalman_jumps=1)
        seg = replace(seg, blocks_seen=seg.blocks_seen + 1)
        if kal is not None and method != "none":
            method = f"kalman({method})"
        if (seg.blocks_seen - 1) % cfg.output_decimation:
            continue
        wz = float(kal.x[0]) if kal is not None else 0.0
        std = math.sqrt(max(float(kal.cov[0, 0]), 0.0)) if kal is not None else math.inf
        if kal is not None and kal.held and method != "none":
            # a suspected jump is held out of the filter: publish the block's own value
            # with its own variance rather than the stale filtered level
            method = method.removeprefix("kalman(").removesuffix(")")
            wz, std = z, math.sqrt(measurement_variance(z, r, cfg.kalman))
        if method == "none":
            std = math.inf if kal is None else std
        out.append(Estimate(
            gyro_id=st.gyro_id, seq=seq,
            t=tau / omega1 if omega1 else tau,
            omega_z=wz, omega_z_rad_s=wz * omega1 if omega1 else None,
            omega_z_std=std if math.isfinite(std) else 1.0,
            a1=a1, a2=a2, psi1=float(b.psi1[i]), psi2=float(b.psi2[i]),
            sigma2_est=s2, method=method, warnings=warns, tau=tau,
            time_unit="s" if omega1 else "tau",
            omega_z_88=_finite(w88), omega_z_87=_finite(ident.omega_z_87[i]),
            omega_z_corrected=_finite(wc), omega_z_raw=_finite(z),
            sigma2_bias=_finite(w88 - wc),
            domega_dsigma2=_finite(ident.domega88_dsigma2[i]),
            window_start_seq=first, n_samples=seg.demod.block_len, kalman_reset=jumped,
            bias_88_rel=_finite((w88 - wc) / abs(wc)) if wc else 0.0,
            domega_corr_dsigma2=_finite(ident.domega_dsigma2[i]),
            segment_seq_first=seg.seq_first,
        ))
    return replace(seg, kalman=kal), counters, out, fold_cache


#: The exact jump-risk test (~0.2 s) runs at most once per this many blocks per gyro.
_FOLD_MIN_BLOCKS = 200


def _near(cached: tuple[float, float], omega_z: float, sigma2: float) -> bool:
    """Whether the jump-risk result computed at ``cached`` (ωz, σ2) still applies:
    within 5 % in ωz and 2e−5 in σ2 (no recomputation on estimation jitter)."""
    wz0, s20 = cached
    return abs(omega_z - wz0) <= 0.05 * abs(wz0) and abs(sigma2 - s20) <= 2e-5


def _finite(x: Any) -> float:
    v = float(x)
    return v if math.isfinite(v) else 0.0
