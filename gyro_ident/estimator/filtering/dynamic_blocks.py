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
published, because it also decides the ``transient`` warning of the quasi-static values:
:func:`transient_warning`, ρ above ``transient_ratio`` and Θ' significant). The dynamic
readout's published rows: :mod:`gyro_ident.estimator.filtering.dynamic_rows`.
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
from gyro_ident.estimator.filtering import dynamic as dyn
from gyro_ident.estimator.records import ByIdentity
from gyro_ident.estimator.state import EstimatorConfig, Segment
from gyro_ident.estimator.warning_codes import is_transient, warning_of
from gyro_ident.estimator.warnings import EstimateWarning
from gyro_ident.params import GyroParams

__all__ = ["run_filter", "transient_warning"]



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
                              float(ident.omega_z[0]), t_out)
        out[0] = _initial_row(st)
        start = 1
    if start < b.size:
        st, out[start:] = dyn.dynamic_run(
            st, rows[start:], *_inputs_of(cfg.dynamic, prm, t_out, cfg.pilot is not None))
    return st, out


#: :func:`_kernel_inputs` by the identity of its configuration and device (which a
#: segment keeps).
_INPUTS: ByIdentity[tuple[Real, Real, Real, Real]] = ByIdentity()


def _inputs_of(dcfg: dyn.DynamicConfig, prm: GyroParams, t_out: float,
               pilot: bool) -> tuple[Real, Real, Real, Real]:
    return _INPUTS.get((dcfg, prm), (t_out, pilot),
                       lambda: _kernel_inputs(dcfg, prm, t_out, pilot))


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


_I_RATIO, _I_NIS = dyn.OUT["transient_ratio"], dyn.OUT["transient_nis"]


def transient_warning(row: Sequence[float], cfg: EstimatorConfig) -> EstimateWarning | None:
    """``transient`` of a filter output row (:func:`~gyro_ident.estimator.warning_codes.
    is_transient`), for the quasi-static readouts' estimates."""
    ratio = float(row[_I_RATIO])
    if not is_transient(ratio, float(row[_I_NIS]), cfg.dynamic.transient_ratio):
        return None
    return warning_of("transient", ratio, 0.0, cfg)
