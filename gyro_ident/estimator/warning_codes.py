"""The warnings an estimate can carry, as bits: when each is raised, and its message.

A chunk's estimates keep their warnings as one bit mask per estimate (:data:`BIT`, in the
order :data:`CODES` publishes them) with one value per code (``RateWarning.value``) and,
where the message needs one, a detail (``settling``: the ωz std; ``quadrature_ambiguous``:
the quadrature). :func:`warnings_of` makes the :class:`EstimateWarning` records of one
estimate from them, only when they are read (a consumer of the record, the rate message).

The conditions are compiled scalar functions (:func:`base_mask`, :func:`settling_rel`,
:func:`is_transient`), called by the compiled row kernel of the dynamic readout
(:mod:`gyro_ident.estimator.filtering.dynamic_rows`) and, one block at a time, by
:func:`estimate_warnings` of the quasi-static readout: one owner of each condition.

Codes
-----
``drive_collapsed`` (a1 at or below ``min_drive_amplitude``: nothing else is judged),
``saturated`` (peak |φ|, |ϑ| at the saturation level), ``sigma2_large`` (|σ2| above
``sigma2_tol``), ``sigma2_bias`` ((88) relative to the block's rate beyond ``bias_tol``),
``multivalued`` (the jump risk of :func:`gyro_ident.estimator.warnings.jump_risk`),
``settling`` (ωz not identified yet), ``transient`` (the sense envelope away from a fixed
point), ``quadrature_ambiguous`` (the held σ2, c2, kq decide the rate; no pilot).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

from gyro_ident.estimator.pyfloat import py_max
from gyro_ident.estimator.state import EstimatorConfig
from gyro_ident.estimator.warnings import (
    EstimateWarning,
    Severity,
    WarningConfig,
    jump_risk,
    make_warning,
)
from gyro_ident.params import GyroParams

__all__ = ["BIT", "CODES", "base_mask", "estimate_warnings", "is_transient",
           "settling_rel", "warning_of", "warnings_of"]

_Text = Callable[[float, float, WarningConfig, EstimatorConfig], str]

#: Per code, in the order an estimate publishes them: its severity and its message from
#: (value, detail, the warnings' tolerances, the configuration).
_MESSAGES: dict[str, tuple[Severity, _Text]] = {
    "drive_collapsed": ("error", lambda v, d, w, c: (
        f"drive amplitude a1={v:.3g} below {w.min_drive_amplitude:.3g}: "
        "no rate can be identified")),
    "saturated": ("error", lambda v, d, w, c: (
        f"pick-off signal reached {v:.3g} >= saturation level "
        f"{w.saturation_level:.3g}: amplitudes are clipped")),
    "sigma2_large": ("warning", lambda v, d, w, c: (
        f"estimated sense detuning sigma2={v:.3g} exceeds "
        f"{w.sigma2_tol:.3g}: (88) is biased, the corrected value is used")),
    "sigma2_bias": ("warning", lambda v, d, w, c: (
        f"(88) differs from the corrected rate by {100 * v:.3g} % "
        f"(tolerance {100 * w.bias_tol:.3g} %)")),
    "multivalued": ("warning", lambda v, d, w, c: (
        f"resonance curve is multi-valued at this damping (fold index "
        f"{v:.3g}): jump risk, the amplitudes may switch branch")),
    "settling": ("warning", lambda v, d, w, c: (
        f"rate not identified yet (std {d:.3g}, {100 * v:.3g} % of the "
        "estimate): start-up, collapsed drive or a restart after a gap")),
    "transient": ("info", lambda v, d, w, c: (
        f"sense envelope not at a fixed point (|dΘ/dτ| = {v:.3g} × "
        "(c2/2)|Θ|): the quasi-static values omega_z_88/87/corrected lag")),
    "quadrature_ambiguous": ("warning", lambda v, d, w, c: (
        f"no pilot tone: the parameters' σ2, c2 and kq are what separate rate "
        f"from the quadrature {d:.3g}; their assumed uncertainty "
        f"(σ2 {c.sigma2_assumed_std:.2g}, c2 {c.c2_assumed_rel_std:.2g} and kq "
        f"{c.kq_assumed_rel_std:.2g} relative) moves {v:.3g} into ωz")),
}
CODES = tuple(_MESSAGES)
BIT = {code: 1 << i for i, code in enumerate(CODES)}
_COLLAPSED, _SATURATED, _S2_LARGE, _S2_BIAS, _MULTI = (BIT[c] for c in CODES[:5])

#: χ² (2 dof) above which Θ' is significant: 99.7 % (3σ) of a Gaussian stays below.
TRANSIENT_CHI2 = 11.6


@numba.njit(cache=True, nogil=True)
def base_mask(a1: float, sigma2: float, omega_z: float, omega_z_88: float, peak: float,
              multivalued: bool, min_a1: float, saturation: float, sigma2_tol: float,
              bias_tol: float) -> tuple[int, float]:  # pragma: no cover - jitted
    """The bits of the block warnings (``drive_collapsed`` … ``multivalued``) and the
    (88) bias (ω88 − ωz)/|ωz| (inf at ωz = 0); ``saturation`` ≤ 0: not judged."""
    bias = (omega_z_88 - omega_z) / abs(omega_z) if omega_z != 0 else math.inf
    if not a1 > min_a1:
        return _COLLAPSED, bias
    mask = 0
    if saturation > 0.0 and peak >= saturation:
        mask |= _SATURATED
    if abs(sigma2) > sigma2_tol:
        mask |= _S2_LARGE
    if abs(bias) > bias_tol:
        mask |= _S2_BIAS
    if multivalued:
        mask |= _MULTI
    return mask, bias


@numba.njit(cache=True, nogil=True)
def settling_rel(var_omega_z: float, omega_z: float, block_in_segment: int,
                 settle_std_rel: float) -> tuple[bool, float, float]:  # pragma: no cover
    """(``settling``?, std/|ωz|, std) of a dynamic estimate: fewer than two blocks in the
    segment, or a std above ``settle_std_rel`` |ωz|."""
    std = math.sqrt(py_max(var_omega_z, 0.0))
    rel = std / abs(omega_z) if omega_z != 0.0 else math.inf
    return not (block_in_segment >= 2 and rel <= settle_std_rel), rel, std


@numba.njit(cache=True, nogil=True)
def is_transient(ratio: float, nis: float, transient_ratio: float) -> bool:  # pragma: no cover
    """``transient``: ρ above ``transient_ratio`` and Θ' significant (χ² above
    :data:`TRANSIENT_CHI2`)."""
    return ratio > transient_ratio and nis > TRANSIENT_CHI2




def warning_of(code: str, value: float, detail: float, cfg: EstimatorConfig
               ) -> EstimateWarning:
    """The warning ``code`` (one of :data:`CODES`) with its ``value`` and, where its
    message needs one, ``detail``."""
    severity, text = _MESSAGES[code]
    return make_warning(code, severity, text(value, detail, cfg.warnings, cfg), value)


def warnings_of(mask: int, values: np.ndarray | list[float], details: np.ndarray | list[float],
                cfg: EstimatorConfig) -> list[EstimateWarning]:
    """The warnings of one estimate from its bits, values and details (one per code of
    :data:`CODES`), in that order."""
    if not mask:
        return []
    return [warning_of(code, float(values[i]), float(details[i]), cfg)
            for i, code in enumerate(CODES) if mask >> i & 1]


def estimate_warnings(
    prm: GyroParams,
    cfg: EstimatorConfig,
    *,
    a1: float,
    sigma2: float,
    omega_z: float,
    omega_z_88: float,
    peak: float,
    multivalued: tuple[bool, float] | None = None,
) -> list[EstimateWarning]:
    """The block warnings of one estimate (``drive_collapsed`` … ``multivalued``; empty
    when all is well).

    ``omega_z`` is the block's own rate (the quasi-static formula's before the Kalman
    filter). Each warning's ``value`` (``RateWarning.value`` on the wire):
    ``drive_collapsed`` a1; ``saturated`` the peak |φ|, |ϑ|; ``sigma2_large`` σ2;
    ``sigma2_bias`` the relative (88) bias (ω88 − ωz)/|ωz|, a ratio (the absolute
    ω88 − ωcorrected is the estimate's ``omega_z_88_minus_corrected``); ``multivalued``
    the fold index or fold margin of :func:`~gyro_ident.estimator.warnings.jump_risk`
    (computed here when ``multivalued`` is not given).
    """
    w = cfg.warnings
    if multivalued is None:
        multivalued = jump_risk(prm, omega_z, sigma2, w.fold_index_tol)
    mask, bias = base_mask(a1, sigma2, omega_z, omega_z_88, peak, multivalued[0],
                           w.min_drive_amplitude, w.saturation_level or 0.0, w.sigma2_tol,
                           w.bias_tol)
    values = [a1, peak, sigma2, bias, multivalued[1], 0.0, 0.0, 0.0]
    return warnings_of(mask, values, values, cfg)
