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
(a NaN/Inf sample, or one beyond ±``MAX_SAMPLE_ABS``: the signals are angles of order 1
in the paper's units, and the filter's squares of a forged 1e300 would overflow),
bad_length (drive/sense lengths differ, empty, not 1-D, too long),
bad_time (dt not finite/positive, t0 not finite, unknown unit or seconds without ω1).
Events are counted beside: gaps (seq jumped; ``missing`` chunks, at most
``MAX_MISSING_PER_GAP`` per gap), time jumps (t0 not
where the previous chunk ended), rate changes (dt changed), restarts (seq back to 0)
and resets. Any event that breaks contiguity starts a new *segment*: the demodulator
window and the Kalman filter restart, so no estimate ever uses samples from both sides
of a hole. A rejected chunk is a hole too, and a segment whose estimate is not finite
(finite but absurd samples can turn its state to NaN) is dropped after that chunk, counted in
``resets``. Each estimate names the first chunk of its
demodulation window (``window_seq_first``) and of its segment (``segment_seq_first``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any, TypeVar

import numba
import numpy as np

from gyro_ident.errors import ParameterError
from gyro_ident.estimator.batch import EstimateBatch
from gyro_ident.estimator.demodulation.demod import DemodBlocks, as_samples, demod_init, demod_step
from gyro_ident.estimator.demodulation.identify import Identification, identify
from gyro_ident.estimator.demodulation.quasistatic import block_estimates
from gyro_ident.estimator.device.device_fields import (
    attach_device_fields,
    c1_applies,
    with_c1,
)
from gyro_ident.estimator.device.device_id import (
    DeviceBlock,
    Injection,
    device_init,
    device_step,
    inject_sense,
    injections,
)
from gyro_ident.estimator.filtering.dynamic import OUT, DynamicState
from gyro_ident.estimator.filtering.dynamic_blocks import run_filter, transient_warning
from gyro_ident.estimator.filtering.dynamic_rows import dynamic_batch
from gyro_ident.estimator.records import evolve
from gyro_ident.estimator.state import (
    METHODS,
    Chunk,
    Estimate,
    EstimatorConfig,
    FaultCounters,
    GyroEstimatorState,
    Method,
    Segment,
    SignalLike,
    initial_state,
)
from gyro_ident.params import GyroParams

__all__ = [
    "MAX_SAMPLE_ABS",
    "METHODS",
    "Chunk",
    "Estimate",
    "EstimatorConfig",
    "FaultCounters",
    "GyroEstimatorState",
    "Method",
    "SignalLike",
    "initial_state",
    "step",
]

log = logging.getLogger(__name__)

#: Largest |sample| accepted (larger is refused as ``nonfinite``): the pick-off angles are
#: of order 1 in the paper's units, and the filter's fourth powers stay finite below it.
MAX_SAMPLE_ABS = 1e6

Header = tuple[int, float, float, str]


def _log_once(st: GyroEstimatorState, kind: str, msg: str) -> GyroEstimatorState:
    if kind in st.logged:
        return st
    log.warning("gyro %s: %s (further %s are counted, not logged)", st.gyro_id, msg, kind)
    return replace(st, logged=st.logged | {kind})


def _reject(st: GyroEstimatorState, kind: str, msg: str, seq: int | None) -> GyroEstimatorState:
    """The state after refusing the current chunk (counted as received and as ``kind``)."""
    st = _log_once(st, kind, msg)
    counters = st.counters.bump(received=1, **{kind: 1})
    if kind in ("nonfinite", "bad_length", "bad_time"):  # a hole in the stream
        if st.segment is not None:
            counters = counters.bump(resets=1)
        # the stream state (last_seq) stays: a rejected chunk moves nothing
        return replace(st, counters=counters, segment=None, next_tau=None)
    return replace(st, counters=counters)


def _as_1d(x: Any) -> np.ndarray | None:
    """``x`` as the demodulator's 1-D samples (:func:`~gyro_ident.estimator.demodulation.demod.
    as_samples`), None if it is not one."""
    try:
        x = as_samples(x)
    except (TypeError, ValueError):
        return None
    return x if x.ndim == 1 else None


def step(
    state: GyroEstimatorState, chunk: SignalLike, cfg: EstimatorConfig
) -> tuple[GyroEstimatorState, Sequence[Estimate]]:
    """Consume one chunk; return the new state and the estimates it completed (oldest
    first: an :class:`~gyro_ident.estimator.batch.EstimateBatch` from the dynamic readout
    without a pilot, whose records are made when read; a list otherwise).

    The chunk is counted as ``received`` once: by :func:`_reject` when it is refused, else
    with ``accepted``, ``samples`` and ``estimates`` in one update at the end of
    :func:`_feed`.
    """
    st = state
    head = _read_header(chunk)
    if head is None:
        return _reject(st, "bad_time", "chunk header unreadable", None), []
    seq, t0, dt, unit = head
    st, refused = _check_order(st, seq)
    if refused:
        return st, []
    p_now = _stream_p(cfg.params, chunk)  # the chunk's drive frequency
    base = _time_base(st, chunk, cfg, seq, t0, dt, unit, p_now)
    if isinstance(base, GyroEstimatorState):
        return base, []
    tau0, dtau = base
    arrays = _sample_arrays(st, chunk, cfg, seq)
    if isinstance(arrays, GyroEstimatorState):
        return arrays, []
    drive, sense = arrays
    st, seg, counters = _continue_segment(
        st, cfg, seq, tau0, dtau, p_now,
        _stream_omega1(cfg.params, chunk) or cfg.params.omega1_rad_s)
    if seg is None:
        seg_prm = _stream_params(cfg.params, chunk)
        seg = Segment(seq_first=seq, dtau=dtau, window_seq_first=seq, prm=seg_prm,
                      demod=demod_init(seg_prm.p, dtau, tau0, cfg.window_periods))
        if cfg.pilot is not None:
            try:
                seg = replace(seg, device=device_init(cfg.pilot, seg_prm, dtau, tau0))
            except ParameterError as err:
                st = _log_once(st, "pilot", f"pilot tone not used: {err}")
    effort = getattr(chunk, "drive_effort", None)
    st, estimates = _feed(st, seg, counters, drive, sense, seq, tau0, dtau, cfg,
                          _stream_p(seg.prm, chunk), effort)
    st = evolve(st, last_p=p_now)
    return _drop_poisoned(st, estimates, seq), estimates


def _drop_poisoned(st: GyroEstimatorState, estimates: Sequence[Estimate],
                   seq: int) -> GyroEstimatorState:
    """``st`` without its segment when an estimate of it is not finite.

    Finite samples can still drive the segment's state to NaN (one chunk of 1e10 or of
    float32's maximum does), and a NaN state stays NaN.
    The segment is dropped (counted in ``resets``): the next chunk starts a new one, so
    the stream recovers at the first good chunk after the poisoned estimates.
    """
    if (estimates.finite if isinstance(estimates, EstimateBatch) else
            all(math.isfinite(e.omega_z) and math.isfinite(e.omega_z_std) for e in estimates)):
        return st
    st = _log_once(st, "poisoned", f"seq {seq}: a non-finite estimate: the segment restarts")
    return replace(st, segment=None, next_tau=None, counters=st.counters.bump(resets=1))


def _read_header(chunk: SignalLike) -> Header | None:
    """(seq, t0, dt, unit) of the chunk, or None when unreadable."""
    try:
        return int(chunk.seq), float(chunk.t0), float(chunk.dt), str(chunk.time_unit)
    except (TypeError, ValueError, AttributeError, OverflowError):
        return None


def _check_order(st: GyroEstimatorState, seq: int) -> tuple[GyroEstimatorState, bool]:
    """Duplicate / out-of-order refusal, publisher restart; (state, refused?)."""
    if st.last_seq is not None:
        if seq == st.last_seq:
            return _reject(st, "duplicate", f"duplicate seq {seq}", None), True
        if seq < st.last_seq:
            if seq == 0:  # publisher restarted
                st = replace(st, counters=st.counters.bump(restarts=1), last_seq=None,
                             segment=None, next_tau=None)
            else:
                return _reject(st, "out_of_order", f"seq {seq} after {st.last_seq}", None), True
    return st, False


def _time_base(
    st: GyroEstimatorState, chunk: SignalLike, cfg: EstimatorConfig, seq: int, t0: float,
    dt: float, unit: str, p_drive: float,
) -> tuple[float, float] | GyroEstimatorState:
    """(τ0, Δτ) of the chunk (its drive frequency ``p_drive``), or the state after a
    bad_time refusal."""
    prm = cfg.params
    omega1 = getattr(chunk, "omega1_rad_s", None) or prm.omega1_rad_s
    if unit == "s":
        scale = omega1
    elif unit == "tau":
        scale = 1.0
    else:
        scale = None
    if scale is None or not (math.isfinite(dt) and dt > 0 and math.isfinite(t0)):
        return _reject(st, "bad_time", f"unusable time base (unit={unit!r}, dt={dt!r})", seq)
    tau0, dtau = t0 * scale, dt * scale
    window = 2.0 * math.pi * cfg.window_periods / (p_drive * dtau)  # samples per block
    if not (p_drive * dtau < math.pi and window <= cfg.max_chunk_samples):
        why = ("below the Nyquist rate of the drive" if p_drive * dtau >= math.pi
               else f"{window:.3g} samples per averaging window")
        return _reject(st, "bad_time", f"unusable sample interval dt={dt!r}: {why}", seq)
    return tau0, dtau


def _sample_arrays(
    st: GyroEstimatorState, chunk: SignalLike, cfg: EstimatorConfig, seq: int,
) -> tuple[np.ndarray, np.ndarray] | GyroEstimatorState:
    """(drive, sense) as finite 1-D arrays of equal length, or the state after a refusal."""
    drive, sense = _as_1d(chunk.drive), _as_1d(chunk.sense)
    if (drive is None or sense is None or drive.size != sense.size or drive.size == 0
            or drive.size > cfg.max_chunk_samples):
        return _reject(st, "bad_length", f"bad sample arrays in seq {seq}", seq)
    if not _all_in_range(drive, sense, MAX_SAMPLE_ABS):
        return _reject(st, "nonfinite",
                       f"NaN/Inf or |sample| > {MAX_SAMPLE_ABS:g} in seq {seq}", seq)
    return drive, sense


@numba.njit(cache=True, nogil=True)
def _all_in_range(x: np.ndarray, y: np.ndarray, bound: float) -> bool:  # pragma: no cover
    """Whether every sample of ``x`` and ``y`` is finite and within ±``bound`` (one pass,
    no temporaries; NaN fails the comparison)."""
    for v in x:
        if not abs(v) <= bound:
            return False
    for v in y:
        if not abs(v) <= bound:
            return False
    return True


#: The largest relative step of the drive frequency p between two chunks of a segment
#: (the simulated PLL moves p by at most 5e−7 per 1,024-sample chunk on bench/realism.py's
#: drifting device; a chunk's p off by less than this biases the rate by about as much).
MAX_P_STEP_REL = 1e-4


def _device_moved(st: GyroEstimatorState, seg: Segment, p_now: float,
                  omega1: float | None) -> bool:
    """Whether the chunk's p jumped from the last chunk's, or its ω1 (the chunk's or
    the parameters', None: unknown) is not the segment's (see :func:`_continue_segment`)."""
    if st.last_p is not None and abs(p_now - st.last_p) > MAX_P_STEP_REL * abs(st.last_p):
        return True
    own = seg.prm.omega1_rad_s
    if omega1 is None or own is None:
        return omega1 != own
    return abs(omega1 - own) > 1e-12 * own


#: The most chunks one gap counts as ``missing``: 2^20, 14 h of 20 chunks per second
#: (a seq that jumps further, a forged 2^64 − 1 say, would otherwise leave the counter
#: at an absurd value for good).
MAX_MISSING_PER_GAP = 1 << 20


def _missing(seq: int, last_seq: int) -> int:
    """The chunks a gap from ``last_seq`` to ``seq`` missed, at most
    :data:`MAX_MISSING_PER_GAP`."""
    return min(seq - last_seq - 1, MAX_MISSING_PER_GAP)


def _continue_segment(
    st: GyroEstimatorState, cfg: EstimatorConfig, seq: int, tau0: float, dtau: float,
    p_now: float, omega1: float | None,
) -> tuple[GyroEstimatorState, Segment | None, FaultCounters]:
    """The running segment if this chunk continues it (else None), with gap, rate-change
    and time-jump events counted. A rate change is also a drive frequency ``p_now`` more
    than :data:`MAX_P_STEP_REL` from the last chunk's, or an ω1 other than the
    segment's: a segment's device comes from its first chunk, and a PLL moves p by far
    less per chunk (one forged chunk opening a segment would otherwise bias every
    estimate after it)."""
    seg = st.segment
    counters = st.counters
    if seg is not None:
        broken = None
        if st.last_seq is not None and seq != st.last_seq + 1:
            counters = counters.bump(gaps=1, missing=_missing(seq, st.last_seq))
            broken = "gaps"
        elif abs(dtau - seg.dtau) > 1e-9 * seg.dtau or _device_moved(st, seg, p_now, omega1):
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
        counters = counters.bump(gaps=1, missing=_missing(seq, st.last_seq))
    return st, seg, counters


def _feed(
    st: GyroEstimatorState, seg: Segment, counters: FaultCounters, drive: np.ndarray,
    sense: np.ndarray, seq: int, tau0: float, dtau: float, cfg: EstimatorConfig,
    p_chunk: float | None = None, effort: float | None = None,
) -> tuple[GyroEstimatorState, Sequence[Estimate]]:
    """Demodulate the accepted samples and estimate every completed block (``p_chunk``:
    the chunk's drive frequency, which the pilot's lock-in follows; ``effort``: its AGC
    drive force, for c1)."""
    inject: list[Injection] = []
    known: DeviceBlock | None = None
    done: list[DeviceBlock] = []
    if seg.device is not None and cfg.pilot is not None:
        # the pilot's lock-in; the rate demodulator gets the samples without the pilot
        known = seg.device.last
        dev, drive, sense, done = device_step(seg.device, cfg.pilot, seg.prm,
                                              drive.astype(float, copy=False),
                                              sense.astype(float, copy=False), p_chunk,
                                              cfg.dynamic.thermal_variance_rad2)
        inject = injections(done, seg.prm.alpha2)
        seg = replace(seg, device=dev)
    window_first = seg.window_seq_first if seg.demod.n_pending else seq
    demod, blocks = demod_step(seg.demod, drive, sense,
                               peaks=cfg.warnings.saturation_level is not None)
    pending_first = seq if (blocks.size or not seg.demod.n_pending) else seg.window_seq_first
    estimates: Sequence[Estimate] = []
    complete = seg.device is None  # the dynamic rows take the device fields themselves
    c1 = c1_applies(cfg, effort)
    fold = st.fold_cache
    if not blocks.size:
        # no demodulator block ends in this chunk: the hand-overs still happen, before
        # the next block (their instants do not depend on the chunking)
        seg = replace(seg, demod=demod, window_seq_first=pending_first,
                      dynamic=_inject_all(seg, inject))
    else:
        ident = identify(blocks.a1, blocks.a2, blocks.psi1 - blocks.psi2, seg.prm,
                         coriolis=cfg.coriolis)
        dyn_state, rows = _run_filter(seg, blocks, ident, cfg, inject)
        if cfg.method == "dynamic":
            # without a pilot the rows are complete as columns (records only to take c1);
            # with one their records take the pilot's device fields below
            batch, fold = dynamic_batch(st, seg, blocks, ident, rows, seq, window_first, cfg,
                                        seg.blocks_seen, fold, complete)
            if batch is not None:
                estimates = batch if complete and not c1 else list(batch)
            seg = evolve(seg, demod=demod, window_seq_first=pending_first, dynamic=dyn_state,
                         blocks_seen=seg.blocks_seen + blocks.size)
        else:
            seg = replace(seg, demod=demod, window_seq_first=pending_first, dynamic=dyn_state)
            extra = [[w] if (w := transient_warning(row, cfg)) else [] for row in rows]
            seg, counters, estimates, fold = block_estimates(st, seg, counters, blocks, ident,
                                                             seq, window_first, cfg, extra)
    if estimates and isinstance(estimates, list):
        if cfg.method == "dynamic" and complete:
            with_c1(estimates, effort, seg.prm, cfg)
        else:
            estimates, anchor = attach_device_fields(estimates, seg, blocks, cfg, known, done,
                                                     effort)
            if seg.device is not None:
                seg = replace(seg, device=replace(seg.device, anchor=anchor))
    counters = counters.bump(received=1, accepted=1, samples=int(drive.size),
                             estimates=len(estimates))
    st = evolve(st, last_seq=seq, next_tau=tau0 + drive.size * dtau, dtau=dtau, segment=seg,
                 counters=counters, fold_cache=fold, recent=estimates or st.recent)
    return st, estimates


_Rows = TypeVar("_Rows", DemodBlocks, Identification)


def _inject_all(seg: Segment, inject: list[Injection]) -> DynamicState | None:
    """The segment's dynamic filter with every hand-over of ``inject`` applied (D11)."""
    dyn = seg.dynamic
    if dyn is None:
        return None
    g = (1.0 - seg.prm.j4) * seg.prm.p
    for inj in inject:
        dyn = inject_sense(dyn, inj, g, seg.prm.p)  # (D11), (E8)
    return dyn


def _take(rows: _Rows, start: int, stop: int) -> _Rows:
    """Rows ``start:stop`` of a record of equal-length arrays."""
    return replace(rows, **{f.name: getattr(rows, f.name)[start:stop] for f in fields(rows)})


def _run_filter(seg: Segment, blocks: DemodBlocks, ident: Identification,
                cfg: EstimatorConfig,
                inject: list[Injection],
                ) -> tuple[DynamicState, np.ndarray]:
    """:func:`run_filter` over the chunk's blocks, with the pilot's σ2, c2, kq handed to
    the filter (D11) at the end of each lock-in block: between the demodulator blocks
    that end before it and those after, so the instants do not depend on the chunking."""
    if not inject:
        return run_filter(seg, blocks, ident, cfg)
    rows: list[np.ndarray] = []
    start = 0
    for inj in inject:
        stop = int(np.searchsorted(blocks.tau_end, inj.tau - 0.5 * seg.dtau))
        if stop > start:
            dyn, out = run_filter(seg, _take(blocks, start, stop),
                                  _take(ident, start, stop), cfg)
            seg = replace(seg, dynamic=dyn)
            rows.append(out)
            start = stop
        seg = replace(seg, dynamic=_inject_all(seg, [inj]))
    if start < blocks.size:
        dyn, out = run_filter(seg, _take(blocks, start, blocks.size),
                              _take(ident, start, blocks.size), cfg)
        seg = replace(seg, dynamic=dyn)
        rows.append(out)
    assert seg.dynamic is not None
    return seg.dynamic, np.concatenate(rows) if rows else np.empty((0, len(OUT)))


def _stream_sigma1(prm: GyroParams, chunk: SignalLike) -> float | None:
    """σ1 = p − 1 of the stream's drive frequency p, when the chunk gives another one."""
    p = getattr(chunk, "p", None)
    if p is not None and math.isfinite(float(p)) and float(p) > 0 and abs(p - prm.p) > 1e-15:
        return float(p) - 1.0
    return None


def _stream_p(prm: GyroParams, chunk: SignalLike) -> float:
    """``_stream_params(prm, chunk).p`` without building the parameter set (per chunk)."""
    sigma1 = _stream_sigma1(prm, chunk)
    return prm.p if sigma1 is None else 1.0 + sigma1  # p = 1 + σ1 (26), as GyroParams.p


def _stream_omega1(prm: GyroParams, chunk: SignalLike) -> float | None:
    """ω1 of the chunk when it gives another usable one than the parameters'."""
    om = getattr(chunk, "omega1_rad_s", None)
    if om is not None and om != prm.omega1_rad_s and math.isfinite(float(om)) and om > 0:
        return float(om)
    return None


def _stream_params(prm: GyroParams, chunk: SignalLike) -> GyroParams:
    """The device with the stream's drive frequency p and ω1 when the chunk gives them."""
    change: dict[str, float] = {}
    sigma1 = _stream_sigma1(prm, chunk)
    if sigma1 is not None:
        change["sigma1"] = sigma1
    om = _stream_omega1(prm, chunk)
    if om is not None:
        change["omega1_rad_s"] = om
    return prm.replace(**change) if change else prm
