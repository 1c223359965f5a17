"""Completed blocks through the dynamic filter: envelopes in, estimates and warnings out.

Symbols
-------
==========  ================================================================
Φ, Θ        block envelopes a1 e^{−iΨ1}, a2 e^{−iΨ2} (demodulator convention (59))
ωz, σ2      the filter's mixture estimates (:mod:`gyro_ident.estimator.filtering.dynamic`)
ρ           |Θ'|/((c2/2)|Θ|) of (D1) at the estimate: how far the sense envelope is
            from a fixed point, in units of its own relaxation rate
==========  ================================================================

:func:`run_filter` steps the filter over the blocks (it runs whatever ``method`` is
published, because it also decides the ``transient`` warning of the quasi-static values);
:func:`settling_warning` and :func:`transient_warning` add
``settling`` (ωz not identified yet: fewer than two blocks in the segment, or a std
above ``settle_std_rel``·|ωz|) and ``transient`` (ρ above
``transient_ratio`` and Θ' significant: its χ² against its own covariance above
:data:`TRANSIENT_CHI2`); :func:`dynamic_estimates` makes the published records.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numba
import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.estimator.demodulation.demod import DemodBlocks
from gyro_ident.estimator.demodulation.identify import Identification
from gyro_ident.estimator.demodulation.quasistatic import (
    FoldCache,
    block_rows,
    fold_status,
    make_estimate,
)
from gyro_ident.estimator.filtering import dynamic as dyn
from gyro_ident.estimator.state import (
    Estimate,
    EstimatorConfig,
    GyroEstimatorState,
    Segment,
)
from gyro_ident.estimator.warnings import EstimateWarning, estimate_warnings, make_warning
from gyro_ident.params import GyroParams

__all__ = ["TRANSIENT_CHI2", "dynamic_estimates", "run_filter", "settling_warning",
           "transient_warning"]

#: χ² (2 dof) above which Θ' is significant: 99.7 % (3σ) of a Gaussian stays below.
TRANSIENT_CHI2 = 11.6



def _block_matrix(b: DemodBlocks) -> Real:
    """Rows τ, Re Φ, Im Φ, Re Θ, Im Θ, var Φ, var Θ per block."""
    out = np.empty((b.size, 7))
    _envelope_rows(b.tau_mid, b.a1, b.psi1, b.a2, b.psi2, b.var_a1, b.var_a2, out)
    return out


@numba.njit(cache=True, nogil=True)
def _envelope_rows(tau: Real, a1: Real, psi1: Real, a2: Real, psi2: Real, var1: Real,
                   var2: Real, out: Real) -> None:  # pragma: no cover - jitted
    """:func:`_block_matrix`: Φ = a1 e^{−iΨ1}, Θ = a2 e^{−iΨ2} (59) as the complex product
    of the real amplitude (imaginary part 0) and e^{−iΨ}, the terms in numpy's order."""
    for i in range(a1.shape[0]):
        c1, s1 = math.cos(-psi1[i]), math.sin(-psi1[i])
        c2, s2 = math.cos(-psi2[i]), math.sin(-psi2[i])
        out[i, 0] = tau[i]
        out[i, 1] = a1[i] * c1 - 0.0 * s1  # Φ (59)
        out[i, 2] = a1[i] * s1 + 0.0 * c1
        out[i, 3] = a2[i] * c2 - 0.0 * s2  # Θ (59)
        out[i, 4] = a2[i] * s2 + 0.0 * c2
        out[i, 5] = var1[i]
        out[i, 6] = var2[i]


def run_filter(
    seg: Segment, b: DemodBlocks, ident: Identification, cfg: EstimatorConfig,
) -> tuple[dyn.DynamicState, Real]:
    """Step the segment's dynamic filter over the blocks: its new state and one output row
    per block (``dyn.OUT``)."""
    prm = seg.prm
    t_out = seg.demod.block_len * seg.dtau * cfg.output_decimation  # τ between outputs
    rows = _block_matrix(b)
    out = np.empty((b.size, len(dyn.OUT)))
    st = seg.dynamic
    start = 0
    if st is None:
        r0 = rows[0]
        st = dyn.dynamic_init(cfg.dynamic, prm, float(r0[0]), complex(r0[1], r0[2]),
                              float(r0[5]), complex(r0[3], r0[4]), float(r0[6]),
                              float(ident.omega_z[0]))
        out[0] = _initial_row(st)
        start = 1
    if start < b.size:
        st, out[start:] = dyn.dynamic_run(
            st, rows[start:], *_inputs_of(cfg.dynamic, prm, t_out, cfg.pilot is not None))
    return st, out


#: :func:`_kernel_inputs` by the identity of its configuration and device (which a
#: segment keeps): hashing the two pydantic models for the lru_cache cost 2 µs per chunk.
#: Each entry holds the two objects, so that their ids cannot be reused while it exists.
_BY_ID: dict[tuple[int, int, float, bool],
             tuple[dyn.DynamicConfig, GyroParams, tuple[Real, Real, Real, Real]]] = {}


def _inputs_of(dcfg: dyn.DynamicConfig, prm: GyroParams, t_out: float,
               pilot: bool) -> tuple[Real, Real, Real, Real]:
    key = (id(dcfg), id(prm), t_out, pilot)
    hit = _BY_ID.get(key)
    if hit is not None and hit[0] is dcfg and hit[1] is prm:
        return hit[2]
    inputs = _kernel_inputs(dcfg, prm, t_out, pilot)
    if len(_BY_ID) >= 256:  # bounded like the lru_cache behind it
        _BY_ID.clear()
    _BY_ID[key] = (dcfg, prm, inputs)
    return inputs


@functools.lru_cache(maxsize=256)
def _kernel_inputs(dcfg: dyn.DynamicConfig, prm: GyroParams, t_out: float,
                   pilot: bool = False) -> tuple[Real, Real, Real, Real]:
    """The kernel's constant inputs of one device and configuration: (D1)'s constants, the
    tuning vector, the bandwidths ωb and the prior π (computed once, not per chunk; the
    kernel only reads them). With a ``pilot`` σ2 has no random walk and σ2, kq, c2 are
    consider states (D11): the pilot sets them, the envelope's updates do not move them
    (a pilot residual would), and their variance still widens the others'."""
    kcfg = dyn.config_vector(dcfg, prm)
    kcfg[dyn.K_WBMAX] = dyn.bandwidth_cap(t_out)
    if pilot:
        kcfg[dyn.K_S2DRIFT] = 0.0
        kcfg[dyn.K_CONSIDER] = 1.0
    return (dyn.model_constants(prm), kcfg, dyn.bandwidths(dcfg, prm, t_out),
            dyn.model_prior(dcfg))


def _initial_row(st: dyn.DynamicState) -> Real:
    """Output row of a freshly started filter (its prior)."""
    from gyro_ident.estimator.filtering import envelope as env

    row = np.zeros(len(dyn.OUT))
    x, p = st.xs[0], st.ps[0]
    row[dyn.OUT["omega_z"]] = x[env.I_OMEGA]
    row[dyn.OUT["var_omega_z"]] = p[env.I_OMEGA, env.I_OMEGA]
    row[dyn.OUT["sigma2"]] = x[env.I_SIGMA2]
    row[dyn.OUT["var_sigma2"]] = p[env.I_SIGMA2, env.I_SIGMA2]
    row[dyn.OUT["kq"]] = x[env.I_KQ]
    row[dyn.OUT["c2"]] = x[env.I_C2]
    row[dyn.OUT["mu_quiet"]] = st.mu[0]
    row[dyn.OUT["theta_re"]], row[dyn.OUT["theta_im"]] = x[0], x[1]
    return row


#: Columns of a filter output row (:data:`dyn.OUT`) read per estimate.
_I_WZ, _I_VAR, _I_S2 = dyn.OUT["omega_z"], dyn.OUT["var_omega_z"], dyn.OUT["sigma2"]
_I_RATIO, _I_NIS = dyn.OUT["transient_ratio"], dyn.OUT["transient_nis"]


def settling_warning(row: Sequence[float], block_in_segment: int, cfg: EstimatorConfig,
                     ) -> EstimateWarning | None:
    """``settling`` while ωz is not identified yet (see the module docstring)."""
    wz = float(row[_I_WZ])
    std = math.sqrt(max(float(row[_I_VAR]), 0.0))
    rel = std / abs(wz) if wz != 0.0 else math.inf
    if block_in_segment >= 2 and rel <= cfg.dynamic.settle_std_rel:
        return None
    return make_warning(
        code="settling", severity="warning", value=rel,
        message=f"rate not identified yet (std {std:.3g}, {100 * rel:.3g} % of the "
                "estimate): start-up, collapsed drive or a restart after a gap")


def transient_warning(row: Sequence[float], cfg: EstimatorConfig) -> EstimateWarning | None:
    """``transient`` when the sense envelope is measurably away from a fixed point."""
    ratio = float(row[_I_RATIO])
    if not (ratio > cfg.dynamic.transient_ratio and row[_I_NIS] > TRANSIENT_CHI2):
        return None
    return make_warning(
        code="transient", severity="info", value=ratio,
        message=f"sense envelope not at a fixed point (|dΘ/dτ| = {ratio:.3g} × "
                "(c2/2)|Θ|): the quasi-static values omega_z_88/87/corrected lag")


def dynamic_estimates(
    st: GyroEstimatorState, seg: Segment, b: DemodBlocks, ident: Identification,
    rows: Real, seq: int, window_first: int, cfg: EstimatorConfig,
    blocks_before: int, fold_cache: FoldCache | None,
) -> tuple[list[Estimate], FoldCache | None]:
    """Published records of the blocks (every ``output_decimation``-th) from the filter."""
    prm, wcfg, k = seg.prm, cfg.warnings, cfg.output_decimation
    out: list[Estimate] = []
    first_out = -blocks_before % k  # first block i with n_block % k == 0
    if first_out >= b.size:
        return out, fold_cache
    sel = slice(first_out, None, k)  # the published blocks
    peaks = np.maximum(b.peak_phi[sel], b.peak_theta[sel]).tolist()
    n_block = blocks_before + first_out
    for row, vals, peak in zip(block_rows(b, ident, sel), rows[sel].tolist(), peaks,
                               strict=True):
        wz, s2 = vals[_I_WZ], vals[_I_S2]
        a1 = row[1]
        fold, fold_cache = fold_status(prm, cfg, a1, wz, s2, fold_cache)
        warns = estimate_warnings(prm, wcfg, a1=a1, sigma2=s2, omega_z=wz,
                                  omega_z_88=row[5], peak=peak, multivalued=fold)
        collapsed = bool(warns) and any(w.code == "drive_collapsed" for w in warns)
        for w in (settling_warning(vals, n_block, cfg), transient_warning(vals, cfg)):
            if w is not None:
                warns.append(w)
        std = math.sqrt(max(vals[_I_VAR], 0.0))
        published = (wz, std, "none" if collapsed or not math.isfinite(wz) else "dynamic")
        first = window_first if n_block == blocks_before else seq
        out.append(make_estimate(st, seg, row, row[7], s2, published, warns, seq, first,
                                 n_block == 0))
        n_block += k
    return out, fold_cache
