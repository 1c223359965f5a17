"""The dynamic readout's published estimates of one chunk, in one compiled pass.

Every ``output_decimation``-th block of the chunk becomes one row of an
:class:`~gyro_ident.estimator.batch.EstimateBatch`: the filter's ωz, σ2 and std
(:mod:`gyro_ident.estimator.filtering.dynamic`), the block's envelopes and quasi-static
values (:mod:`gyro_ident.estimator.demodulation.identify`), its warnings as bits
(:mod:`gyro_ident.estimator.warning_codes`: the block warnings, ``settling``,
``transient``) and, without a pilot, its device fields (:func:`~gyro_ident.estimator.
device.assumed.assumed_row`: the quadrature (E12) it assumes, the held c2 and kq in its
std (E16), ``quadrature_ambiguous``). The jump-risk test is planned in the same pass
(:func:`~gyro_ident.estimator.demodulation.quasistatic.fold_kind`); where its cached verdict
has to be recomputed (at most once per ``FOLD_MIN_BLOCKS`` blocks), that row and those
after it take the new verdict from :func:`~gyro_ident.estimator.warnings.jump_risk`.

A row's fields are those of the record :func:`~gyro_ident.estimator.demodulation.
quasistatic.make_estimate` makes, completed by :func:`~gyro_ident.estimator.device.
device_fields.attach_device_fields`: a non-finite quasi-static value is published as 0,
a non-finite std as 1.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.estimator.batch import (
    C_A1,
    C_A2,
    C_BREL,
    C_C2,
    C_C2STD,
    C_D88,
    C_DIFF,
    C_DWC,
    C_NONE,
    C_PSI1,
    C_PSI2,
    C_Q,
    C_QF,
    C_QFSTD,
    C_QSTD,
    C_RAD,
    C_RAW,
    C_S2,
    C_STD,
    C_T,
    C_TAU,
    C_W87,
    C_W88,
    C_WC,
    C_WZ,
    FLOAT_COLUMNS,
    EstimateBatch,
)
from gyro_ident.estimator.demodulation.demod import DemodBlocks
from gyro_ident.estimator.demodulation.identify import Identification
from gyro_ident.estimator.demodulation.quasistatic import FoldCache, fold_kind
from gyro_ident.estimator.device.assumed import assumed_row, sigma2_allowance
from gyro_ident.estimator.device.device_fields import assumed_constants, assumed_stds
from gyro_ident.estimator.filtering import dynamic as dyn
from gyro_ident.estimator.records import ByIdentity, make_record
from gyro_ident.estimator.state import EstimatorConfig, GyroEstimatorState, Segment
from gyro_ident.estimator.warning_codes import (
    BIT,
    CODES,
    base_mask,
    is_transient,
    settling_rel,
)
from gyro_ident.estimator.warnings import jump_risk
from gyro_ident.params import GyroParams

__all__ = ["dynamic_batch"]

_N = len(FLOAT_COLUMNS)
_NC = len(CODES)
_I_WZ, _I_VAR, _I_S2 = dyn.OUT["omega_z"], dyn.OUT["var_omega_z"], dyn.OUT["sigma2"]
_I_RATIO, _I_NIS = dyn.OUT["transient_ratio"], dyn.OUT["transient_nis"]
_I_VS2 = dyn.OUT["var_sigma2"]
_MULTI, _SETTLING, _TRANSIENT, _QA = (BIT[c] for c in ("multivalued", "settling",
                                                       "transient", "quadrature_ambiguous"))
_W_MULTI, _W_SETTLING, _W_TRANSIENT, _W_QA = (CODES.index(c) for c in (
    "multivalued", "settling", "transient", "quadrature_ambiguous"))

# the configuration vector of the row kernel
(K_OMEGA1, K_MIN_A1, K_SATURATION, K_S2_TOL, K_BIAS_TOL, K_SETTLE_REL, K_TRANSIENT, K_FOLD,
 K_CACHED, K_WZ0, K_S20, K_N0, K_FOLD_FLAG, K_FOLD_VALUE, K_P, K_G, K_ALPHA2, K_C2,
 K_S2_ASSUMED, K_S2_STD, K_KQ, K_C2_STD, K_KQ_STD, K_TOL_REL, K_Q_NOM, K_Q_STD,
 K_ASSUMED, K_TAU0, K_S2_STD0, K_S2_DRIFT) = range(30)
_K = 30


@numba.njit(cache=True, nogil=True)
def _fin(x: float) -> float:  # pragma: no cover - jitted
    """``x``, or 0 where it is not finite."""
    return x if math.isfinite(x) else 0.0


@numba.njit(cache=True, nogil=True)
def _rows(tau: Real, a1: Real, a2: Real, psi1: Real, psi2: Real, var_a2: Real, peak1: Real,
          peak2: Real, w88: Real, w87: Real, wc: Real, dwc: Real, d88: Real, filt: Real,
          sel: np.ndarray, n_first: int, k: int, kc: Real, out: Real, mask: np.ndarray,
          wval: Real, wdet: Real, fold: np.ndarray) -> None:  # pragma: no cover - jitted
    """Fill ``out``, ``mask``, ``wval``, ``wdet`` for the blocks ``sel`` (block number in
    the segment ``n_first`` + ``k`` j for row j); ``fold`` gets, per row, the fold test's
    kind (:func:`fold_kind`), then the cache's block count after them, the number of rows
    whose verdict is to be recomputed, and 1 if every row's ωz and std are finite."""
    cached = kc[K_CACHED] > 0.0
    wz0, s20, n = kc[K_WZ0], kc[K_S20], int(kc[K_N0])
    flag, fval = kc[K_FOLD_FLAG] > 0.0, kc[K_FOLD_VALUE]
    om = kc[K_OMEGA1]
    redo, finite = 0, 1
    for j in range(sel.shape[0]):
        i = sel[j]
        o = out[j]
        wz, s2, var = filt[i, _I_WZ], filt[i, _I_S2], filt[i, _I_VAR]
        a, t = a1[i], tau[i]
        kind = fold_kind(kc[K_FOLD] > 0.0, a, wz, s2, kc[K_MIN_A1], cached, wz0, s20, n)
        fold[j] = kind
        if kind == 1:
            n += 1
        elif kind == 2:  # recomputed by the caller: this row's and the next rows' verdict
            cached, wz0, s20, n = True, wz, s2, 0
            redo += 1
        pk = math.nan if math.isnan(peak1[i]) or math.isnan(peak2[i]) else (
            peak1[i] if peak1[i] >= peak2[i] else peak2[i])
        m, bias = base_mask(a, s2, wz, w88[i], pk, kind == 1 and flag, kc[K_MIN_A1],
                            kc[K_SATURATION], kc[K_S2_TOL], kc[K_BIAS_TOL])
        wv, wd = wval[j], wdet[j]
        wv[0], wv[1], wv[2], wv[3], wv[_W_MULTI] = a, pk, s2, bias, fval if kind == 1 else 0.0
        settling, rel, std = settling_rel(var, wz, n_first + k * j, kc[K_SETTLE_REL])
        if settling:
            m |= _SETTLING
            wv[_W_SETTLING], wd[_W_SETTLING] = rel, std
        transient = is_transient(filt[i, _I_RATIO], filt[i, _I_NIS], kc[K_TRANSIENT])
        if transient:
            m |= _TRANSIENT
            wv[_W_TRANSIENT] = filt[i, _I_RATIO]
        collapsed = (m & 1) != 0
        o[C_T] = t / om if om else t
        o[C_WZ] = wz
        o[C_RAD] = wz * om if om else 0.0
        o[C_STD] = std if math.isfinite(std) else 1.0
        o[C_A1], o[C_A2], o[C_PSI1], o[C_PSI2] = a, a2[i], psi1[i], psi2[i]
        o[C_S2] = s2
        o[C_W88], o[C_W87] = _fin(w88[i]), _fin(w87[i])
        o[C_WC] = o[C_RAW] = _fin(wc[i])  # the block's own (raw) rate: its corrected one
        diff = w88[i] - wc[i]
        o[C_DIFF] = _fin(diff)
        o[C_D88] = _fin(d88[i])
        o[C_TAU] = t
        o[C_BREL] = _fin(diff / abs(wc[i])) if wc[i] != 0.0 else 0.0
        o[C_DWC] = _fin(dwc[i])
        o[C_NONE] = 1.0 if collapsed or not math.isfinite(wz) else 0.0
        if kc[K_ASSUMED] > 0.0 and _assumed(o, var_a2[i], filt[i, _I_VS2], transient, kc,
                                            wv, wd, n_first + k * j + 1):
            m |= _QA
        mask[j] = m
        if not (math.isfinite(wz) and math.isfinite(o[C_STD])):
            finite = 0
    m = sel.shape[0]
    fold[m], fold[m + 1], fold[m + 2] = n, redo, finite


@numba.njit(cache=True, nogil=True)
def _assumed(o: Real, var_a2: float, var_s2: float, transient: bool, kc: Real, wv: Real,
             wd: Real, n_blocks: int) -> bool:  # pragma: no cover - jitted
    """Row ``o``'s device fields without a pilot (:func:`assumed_row`, ``var_s2`` the
    filter's σ2 variance, ``n_blocks`` the segment's blocks up to this one); whether it
    is ``quadrature_ambiguous`` (its bias in ``wv``, its quadrature in ``wd``)."""
    s2 = o[C_S2]
    s2 = s2 if math.isfinite(s2) else kc[K_S2_ASSUMED]
    noise = o[C_STD]
    allowed = sigma2_allowance(kc[K_S2_STD0], kc[K_S2_DRIFT], kc[K_C2],
                               o[C_TAU] - kc[K_TAU0])
    quad, quad_std, std, bias = assumed_row(
        o[C_A1], o[C_PSI1], o[C_A2], o[C_PSI2], var_a2, s2, noise,
        not transient, kc[K_P], kc[K_G], kc[K_ALPHA2], kc[K_C2], kc[K_S2_STD], kc[K_KQ],
        kc[K_C2_STD], kc[K_KQ_STD], kc[K_S2_ASSUMED], allowed,
        math.sqrt(var_s2) if var_s2 > 0.0 else 0.0, float(n_blocks), o[C_WZ])
    o[C_Q], o[C_QSTD], o[C_STD] = quad, quad_std, std
    o[C_C2], o[C_C2STD] = kc[K_C2], kc[K_C2_STD]
    o[C_QF], o[C_QFSTD] = kc[K_Q_NOM], kc[K_Q_STD]
    tol = kc[K_TOL_REL] * abs(o[C_WZ])
    tol = 3.0 * noise if 3.0 * noise > tol else tol
    wv[_W_QA], wd[_W_QA] = bias, quad
    return bool(bias > tol)


def dynamic_batch(
    st: GyroEstimatorState, seg: Segment, b: DemodBlocks, ident: Identification, rows: Real,
    seq: int, window_first: int, cfg: EstimatorConfig, blocks_before: int,
    fold_cache: FoldCache | None, device_fields: bool,
) -> tuple[EstimateBatch | None, FoldCache | None]:
    """The published rows of the blocks ``b`` (every ``output_decimation``-th of the
    segment) from the filter's output ``rows``, None when none is published; the jump-risk
    cache after them. ``device_fields``: add the device fields without a pilot."""
    k = cfg.output_decimation
    first_out = -blocks_before % k  # first block i with n_block % k == 0
    if first_out >= b.size:
        return None, fold_cache
    sel = np.arange(first_out, b.size, k)
    m = sel.size
    out = np.empty((m, _N))
    mask = np.empty(m, np.int64)
    wval = np.zeros((m, _NC))
    wdet = np.zeros((m, _NC))
    fold = np.empty(m + 3, np.int64)
    kc = _static_vector(cfg, seg.prm).copy()
    kc[K_ASSUMED] = device_fields
    kc[K_TAU0] = seg.demod.tau_start
    if fold_cache is not None:
        kc[K_CACHED], (kc[K_WZ0], kc[K_S20]), kc[K_N0] = 1.0, fold_cache[0], fold_cache[2]
        kc[K_FOLD_FLAG], kc[K_FOLD_VALUE] = fold_cache[1]
    _rows(b.tau_mid, b.a1, b.a2, b.psi1, b.psi2, b.var_a2, b.peak_phi, b.peak_theta,
          ident.omega_z_88, ident.omega_z_87, ident.omega_z, ident.domega_dsigma2,
          ident.domega88_dsigma2, rows, sel, blocks_before + first_out, k, kc, out, mask,
          wval, wdet, fold)
    fold_cache = _fold_verdicts(seg, cfg, fold, out, mask, wval, fold_cache)
    omega1 = seg.prm.omega1_rad_s
    n_first = blocks_before + first_out
    batch = make_record(EstimateBatch, {  # every field, in the declared order
        "gyro_id": st.gyro_id, "seq": seq, "time_unit": "s" if omega1 else "tau",
        "n_samples": seg.demod.block_len, "segment_seq_first": seg.seq_first,
        "first_window_start_seq": window_first if first_out == 0 else seq,
        "first_kalman_reset": n_first == 0, "has_rad_s": bool(omega1),
        "device_fields": device_fields, "finite": bool(fold[m + 2]), "values": out,
        "mask": mask, "warn_values": wval, "warn_details": wdet, "cfg": cfg, "_records": []})
    return batch, fold_cache


def _fold_verdicts(seg: Segment, cfg: EstimatorConfig, fold: np.ndarray, out: Real,
                   mask: np.ndarray, wval: Real, cache: FoldCache | None) -> FoldCache | None:
    """The jump-risk cache after the rows, with the verdicts recomputed where the kernel
    planned it (``fold`` kind 2) set on that row and the rows after it that use it."""
    m = mask.size
    count = int(fold[m])
    if not fold[m + 1]:
        return None if cache is None else (cache[0], cache[1], count)
    kinds = fold[:m]
    w = cfg.warnings
    verdict: tuple[bool, float] = (False, 0.0)
    key = (0.0, 0.0)
    for j in range(int(np.argmax(kinds == 2)), m):
        if kinds[j] == 2:
            key = (float(out[j, C_WZ]), float(out[j, C_S2]))
            verdict = jump_risk(seg.prm, key[0], key[1], w.fold_index_tol,
                                w.fold_check == "exact")
        if kinds[j] == 0 or mask[j] & 1:
            continue
        if verdict[0]:
            mask[j] |= _MULTI
        else:
            mask[j] &= ~_MULTI
        wval[j, _W_MULTI] = verdict[1] if verdict[0] else 0.0
    return key, verdict, count


#: :func:`_static_part` by the identity of the configuration and device (which a
#: segment keeps).
_STATIC: ByIdentity[Real] = ByIdentity()


def _static_vector(cfg: EstimatorConfig, prm: GyroParams) -> Real:
    """The row kernel's scalars that depend only on the configuration and the device."""
    return _STATIC.get((cfg, prm), (), lambda: _static_part(cfg, prm))


def _static_part(cfg: EstimatorConfig, prm: GyroParams) -> Real:
    """The row kernel's scalars (``K_*``) of ``cfg`` and ``prm`` (no fold cache, no
    device fields)."""
    w = cfg.warnings
    kc = np.zeros(_K)
    kc[K_OMEGA1] = prm.omega1_rad_s or 0.0
    kc[K_MIN_A1], kc[K_SATURATION] = w.min_drive_amplitude, w.saturation_level or 0.0
    kc[K_S2_TOL], kc[K_BIAS_TOL] = w.sigma2_tol, w.bias_tol
    kc[K_SETTLE_REL], kc[K_TRANSIENT] = cfg.dynamic.settle_std_rel, cfg.dynamic.transient_ratio
    kc[K_FOLD] = w.fold_check != "off"
    kc[K_P], kc[K_G], kc[K_ALPHA2], kc[K_C2] = prm.p, (1.0 - prm.j4) * prm.p, prm.alpha2, prm.c2
    kc[K_S2_ASSUMED], kc[K_KQ] = prm.sigma2, prm.kq
    kc[K_S2_STD], kc[K_C2_STD], kc[K_KQ_STD] = assumed_stds(prm, cfg)
    kc[K_TOL_REL] = cfg.quadrature_tol_rel
    shared = assumed_constants(prm, cfg)  # what every row without a pilot publishes
    kc[K_Q_NOM], kc[K_Q_STD] = shared["q_factor"], shared["q_factor_std"]
    kc[K_S2_STD0], kc[K_S2_DRIFT] = cfg.dynamic.sigma2_std0, cfg.dynamic.sigma2_drift
    return kc
