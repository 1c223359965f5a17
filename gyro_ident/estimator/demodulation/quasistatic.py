"""Quasi-static estimates of completed blocks: identification, Kalman filter, warnings.

Symbols
-------
==========  ================================================================
a1, a2      block amplitudes of gimbal and plate (demodulator)
Δ           Ψ1 − Ψ2 of the block
z, r        the block's rate by the configured formula and its variance
            r = z² (var(a1)/a1² + var(a2)/a2²)
==========  ================================================================

The identification of all blocks (:func:`gyro_ident.estimator.demodulation.identify.identify`) is
done once by the caller. Each block goes through four small steps:
:func:`block_rate` (the block's own ωz by (88), (87) or (61)+(63) and its variance),
:func:`fold_status` (the jump-risk test, cached), :func:`filter_block` (the Kalman
filter of :mod:`gyro_ident.estimator.demodulation.kalman`) and :func:`make_estimate`
(the published record).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np

from gyro_ident.estimator.demodulation.demod import DemodBlocks
from gyro_ident.estimator.demodulation.identify import Identification
from gyro_ident.estimator.demodulation.kalman import (
    KalmanState,
    kalman_init,
    kalman_step,
    measurement_variance,
)
from gyro_ident.estimator.state import (
    Estimate,
    EstimatorConfig,
    FaultCounters,
    GyroEstimatorState,
    Segment,
)
from gyro_ident.estimator.warning_codes import estimate_warnings
from gyro_ident.estimator.warnings import EstimateWarning, jump_risk
from gyro_ident.params import GyroParams

__all__ = ["BlockRate", "BlockRow", "block_estimates", "block_rate", "block_rows",
           "filter_block", "fold_kind", "fold_status", "make_estimate"]

#: The exact jump-risk test (~0.2 s) runs at most once per this many blocks per gyro.
FOLD_MIN_BLOCKS = 200

FoldCache = tuple[tuple[float, float], tuple[bool, float], int]


@dataclass(frozen=True)
class BlockRate:
    """One block's own rate: the configured formula's value z, its variance r."""

    method: str
    z: float
    r: float
    sigma2: float


def block_rate(ident: Identification, b: DemodBlocks, i: int, method: str) -> BlockRate:
    """ωz of block ``i`` by ``method`` (falling back to (88) when not finite), its variance."""
    raw = {"corrected": ident.omega_z[i], "87": ident.omega_z_87[i], "88": ident.omega_z_88[i]}
    z = float(raw[method])
    if not math.isfinite(z):
        method = "88"
        z = float(raw["88"])
    a1, a2 = float(b.a1[i]), float(b.a2[i])
    # var(ωz)/ωz² = var(a1)/a1² + var(a2)/a2² (phase terms vanish near Δ = π)
    r = z * z * (float(b.var_a1[i]) / a1**2 + float(b.var_a2[i]) / a2**2) if (
        a1 > 0 and a2 > 0) else math.inf
    s2 = float(ident.sigma2[i]) if math.isfinite(ident.sigma2[i]) else 0.0
    return BlockRate(method=method, z=z, r=r, sigma2=s2)


@numba.njit(cache=True, nogil=True)
def fold_kind(enabled: bool, a1: float, z: float, s2: float, min_a1: float, cached: bool,
              wz0: float, s20: float, n: int) -> int:  # pragma: no cover - jitted
    """What the jump-risk test does at (ωz, σ2): 0 not judged (off, ωz not finite or 0,
    drive collapsed), 1 the cached verdict of (``wz0``, ``s20``), computed ``n`` blocks
    ago, still applies (within 5 % in ωz and 2e−5 in σ2: no recomputation on estimation
    jitter, and at most once per :data:`FOLD_MIN_BLOCKS`), 2 recompute it here."""
    if not enabled or not (math.isfinite(z) and z != 0.0) or not a1 > min_a1:
        return 0
    if cached and ((abs(z - wz0) <= 0.05 * abs(wz0) and abs(s2 - s20) <= 2e-5)
                   or n < FOLD_MIN_BLOCKS):
        return 1
    return 2


def fold_status(
    prm: GyroParams, cfg: EstimatorConfig, a1: float, z: float, s2: float,
    cache: FoldCache | None,
) -> tuple[tuple[bool, float], FoldCache | None]:
    """The jump-risk verdict at (ωz, σ2), recomputed only when they moved
    (:func:`fold_kind`)."""
    wcfg = cfg.warnings
    kind = fold_kind(wcfg.fold_check != "off", a1, z, s2, wcfg.min_drive_amplitude,
                     cache is not None, *(cache[0] if cache else (0.0, 0.0)),
                     cache[2] if cache else 0)
    if kind == 0:
        return (False, 0.0), cache
    if kind == 1 and cache is not None:
        return cache[1], (cache[0], cache[1], cache[2] + 1)
    fold = jump_risk(prm, z, s2, wcfg.fold_index_tol, wcfg.fold_check == "exact")
    return fold, ((z, s2), fold, 0)


def filter_block(
    kal: KalmanState | None, rate: BlockRate, tau: float, period: float,
    cfg: EstimatorConfig, usable: bool,
) -> tuple[KalmanState | None, bool]:
    """Feed one block to the rate filter; (new filter, re-initialised here?)."""
    if not usable:
        return kal, False
    if kal is None:
        return kalman_init(rate.z, rate.r, tau, cfg.kalman, period), True
    return kalman_step(kal, rate.z, rate.r, tau, cfg.kalman)


def published_rate(
    kal: KalmanState | None, rate: BlockRate, method: str, cfg: EstimatorConfig,
) -> tuple[float, float, str]:
    """(ωz, std, method) to publish from the filter, or the block's own value while a
    suspected jump is held out of the filter."""
    wz = float(kal.x[0]) if kal is not None else 0.0
    std = math.sqrt(max(float(kal.cov[0, 0]), 0.0)) if kal is not None else math.inf
    if kal is not None and kal.held and method != "none":
        # a suspected jump is held out of the filter: publish the block's own value
        # with its own variance rather than the stale filtered level
        method = method.removeprefix("kalman(").removesuffix(")")
        wz, std = rate.z, math.sqrt(measurement_variance(rate.z, rate.r, cfg.kalman))
    if method == "none":
        std = math.inf if kal is None else std
    return wz, std, method


#: Per-block values a published record reads (:func:`block_rows`), in this order.
_COLUMNS = ("tau_mid", "a1", "a2", "psi1", "psi2")
_IDENT_COLUMNS = ("omega_z_88", "omega_z_87", "omega_z", "domega_dsigma2", "domega88_dsigma2")

#: One block's values of :data:`_COLUMNS` and :data:`_IDENT_COLUMNS` (Python floats).
BlockRow = tuple[float, float, float, float, float, float, float, float, float, float]


def block_rows(b: DemodBlocks, ident: Identification, rows: slice = slice(None),
               ) -> list[BlockRow]:
    """The values of :data:`_COLUMNS` and :data:`_IDENT_COLUMNS` of the blocks ``rows``,
    one tuple of floats per block (converted once per batch, not per record)."""
    cols = [getattr(b, k)[rows].tolist() for k in _COLUMNS]
    cols += [np.asarray(getattr(ident, k), dtype=float)[rows].tolist() for k in _IDENT_COLUMNS]
    return list(zip(*cols, strict=True))


def make_estimate(
    st: GyroEstimatorState, seg: Segment, row: BlockRow, raw: float, sigma2: float,
    published: tuple[float, float, str], warns: list[EstimateWarning], seq: int, first: int,
    jumped: bool,
) -> Estimate:
    """The published record of a block (``row`` from :func:`block_rows`; ``raw`` its own
    rate, ``sigma2`` its σ2)."""
    omega1 = seg.prm.omega1_rad_s
    tau, a1, a2, psi1, psi2, w88, w87, wc, dwc, d88 = row
    wz, std, method = published
    bias = w88 - wc
    isfinite = math.isfinite
    return Estimate.from_values({  # the fields in their declared order
        "gyro_id": st.gyro_id, "seq": seq,
        "t": tau / omega1 if omega1 else tau,
        "omega_z": wz, "omega_z_rad_s": wz * omega1 if omega1 else None,
        "omega_z_std": std if isfinite(std) else 1.0,
        "a1": a1, "a2": a2, "psi1": psi1, "psi2": psi2, "sigma2_est": sigma2,
        "method": method, "warnings": warns, "time_unit": "s" if omega1 else "tau",
        "omega_z_88": w88 if isfinite(w88) else 0.0,
        "omega_z_87": w87 if isfinite(w87) else 0.0,
        "omega_z_corrected": wc if isfinite(wc) else 0.0,
        "omega_z_raw": raw if isfinite(raw) else 0.0,
        "omega_z_88_minus_corrected": bias if isfinite(bias) else 0.0,
        "domega_dsigma2": d88 if isfinite(d88) else 0.0,
        "window_start_seq": first, "n_samples": seg.demod.block_len, "kalman_reset": jumped,
        "tau": tau, "bias_88_rel": _finite(bias / abs(wc)) if wc else 0.0,
        "domega_corr_dsigma2": dwc if isfinite(dwc) else 0.0,
        "segment_seq_first": seg.seq_first,
        # the device errors, set by gyro_ident.estimator.device.device_fields
        "quadrature": None, "quadrature_std": None, "c2_est": None, "c2_std": None,
        "q_factor": None, "q_factor_std": None, "sense_model": None, "c1_est": None,
    })


def block_estimates(
    st: GyroEstimatorState, seg: Segment, counters: FaultCounters, b: DemodBlocks,
    ident: Identification, seq: int, window_first: int, cfg: EstimatorConfig,
    extra: list[list[EstimateWarning]] | None = None,
) -> tuple[Segment, FaultCounters, list[Estimate], FoldCache | None]:
    """Estimates of the completed blocks ``b`` (every ``output_decimation``-th is kept);
    ``extra`` holds further warnings per block (the dynamic filter's ``transient``)."""
    prm = seg.prm
    period = b.tau_mid[1] - b.tau_mid[0] if b.size > 1 else seg.demod.block_len * seg.dtau
    out: list[Estimate] = []
    kal = seg.kalman
    fold_cache = st.fold_cache
    rows = block_rows(b, ident)
    for i in range(b.size):
        a1 = float(b.a1[i])
        rate = block_rate(ident, b, i, cfg.method)
        fold, fold_cache = fold_status(prm, cfg, a1, rate.z, rate.sigma2, fold_cache)
        warns = estimate_warnings(
            prm, cfg, a1=a1, sigma2=rate.sigma2, omega_z=rate.z,
            omega_z_88=float(ident.omega_z_88[i]),
            peak=max(float(b.peak_phi[i]), float(b.peak_theta[i])), multivalued=fold)
        if extra is not None:
            warns += extra[i]
        collapsed = any(w.code == "drive_collapsed" for w in warns)
        usable = not collapsed and math.isfinite(rate.z) and math.isfinite(rate.r)
        kal_before = kal
        kal, jumped = filter_block(kal, rate, float(b.tau_mid[i]), period, cfg, usable)
        if jumped and kal_before is not None:
            counters = counters.bump(kalman_jumps=1)
        method = rate.method if usable else "none"
        if kal is not None and method != "none":
            method = f"kalman({method})"
        seg = replace(seg, blocks_seen=seg.blocks_seen + 1)
        if (seg.blocks_seen - 1) % cfg.output_decimation:
            continue
        published = published_rate(kal, rate, method, cfg)
        first = window_first if i == 0 else seq
        out.append(make_estimate(st, seg, rows[i], rate.z, rate.sigma2, published, warns, seq,
                                 first, jumped))
    return replace(seg, kalman=kal), counters, out, fold_cache


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0
