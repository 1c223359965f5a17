"""An estimate's warning record, the warnings' tolerances and the jump-risk test.

When each warning is raised, and its message: :mod:`gyro_ident.estimator.warning_codes`.

Symbols
-------
==========  ================================================================
σ2          estimated sense detuning (:mod:`gyro_ident.estimator.demodulation.identify`)
ω88, ωz     the (88) value and the block's rate; sigma2_bias value (ω88 − ωz)/|ωz|, a ratio
k1, m       Coriolis couplings (j2−j3)(2+σ2)ωz/4 and −(j4−1)(σ2−2)ωz/4 (50)-(53)
μ1          effective gimbal damping c1/2 + Re(k1 m/(c2/2 − iν)), ν = σ2 − σ1 + Kωz²/8
==========  ================================================================

Multi-valued resonance curve (jump risk, the paper's Case 6)
------------------------------------------------------------
A Duffing resonator ȧ = −μa + ..., a ψ̇ = −k a³ + ... forced with amplitude F has a
folded amplitude–frequency curve iff |k| F² > 8μ³/(3√3) (cusp of the cubic
u((ku + σ)² + μ²) = F², u = a²). The plate is such a resonator with k = ⅜α2, μ = c2/2,
forced by the Coriolis term |m| a1 with a1 ≈ (f0/2)/μ1 (gimbal at the plate resonance,
where the sense mode's back-action damping ωz²/(2c2) is largest); the gimbal itself has
k = ⅜α1, μ = μ1, F = f0/2. The ratio |k|F²/(8μ³/(3√3)) is the *fold index*; this
decoupled estimate ignores how a1 rises as the plate detunes, so it is optimistic: on
SET3 it puts the single-valued limit at c ≈ 2e−5 where the paper (Fig. 9) finds
3.4e−5. The warning threshold ``fold_index_tol`` = 0.43 is calibrated so that the index
reproduces the paper's SET3 limit (index 0.43 at c1 = c2 = 3.4e−5). For reducible
devices (j2 = j4 = 0) the exact fold margin of :mod:`gyro_ident.model.steady_state`
(coexisting steady states anywhere in the resonance zone, at the *estimated* ωz and σ2)
is used instead; it puts the SET3 limit just below 3.4e−5 like the paper, and finds the
SET6 curves folded for c ≤ 1.2e−4 (single-valued at 2e−4). It costs ~0.2 s, so the
pipeline caches it and recomputes only when the estimated (ωz, σ2) move.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.model.coefficients import loaded_gimbal_rate, slow_flow_coefficients
from gyro_ident.params import GyroParams

__all__ = ["EstimateWarning", "WarningConfig", "fold_index", "jump_risk", "make_warning"]

log = logging.getLogger(__name__)

Severity = Literal["info", "warning", "error"]


@dataclass(frozen=True, slots=True)
class EstimateWarning:
    """One warning attached to an estimate (``RateWarning`` on the wire)."""

    code: str
    severity: Severity
    message: str
    value: float | None = None

    def __post_init__(self) -> None:
        # an unbounded indicator (e.g. a fold index at zero damping) has no value
        if self.value is not None:
            v = float(self.value)
            object.__setattr__(self, "value", v if math.isfinite(v) else None)

    def as_dict(self) -> dict[str, Any]:
        """The ``RateWarning`` fields."""
        return {"code": self.code, "severity": self.severity, "message": self.message,
                "value": self.value}


def make_warning(code: str, severity: Severity, message: str,
                 value: float | None = None) -> EstimateWarning:
    """An :class:`EstimateWarning` (a non-finite value becomes None)."""
    return EstimateWarning(code=code, severity=severity, message=message, value=value)


class WarningConfig(BaseModel):
    """Tolerances of the warnings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sigma2_tol: float = Field(1e-4, gt=0.0, description="warn when |σ2| exceeds this")
    bias_tol: float = Field(0.01, gt=0.0, description="warn when |ω88 − ωc|/|ωc| exceeds")
    fold_index_tol: float = Field(0.43, gt=0.0, description="jump-risk threshold")
    fold_check: Literal["exact", "index", "off"] = Field(
        "exact", description="jump-risk test: steady-state fold margin, index, or none")
    min_drive_amplitude: float = Field(1e-7, ge=0.0, description="a1 below: collapsed")
    saturation_level: float | None = Field(None, gt=0.0, description="|φ|,|ϑ| limit")


def _cusp_ratio(k: float, force: float, mu: float) -> float:
    if mu <= 0.0:
        return math.inf
    return abs(k) * force**2 / (8.0 * mu**3 / (3.0 * math.sqrt(3.0)))


def fold_index(prm: GyroParams, omega_z: float, sigma2: float) -> float:
    """Largest Duffing fold index of gimbal and plate (see module docstring)."""
    k1, m, _, _ = (float(c) for c in slow_flow_coefficients(prm, omega_z=omega_z,
                                                            sigma2=sigma2))  # (50)-(53)
    mu1 = loaded_gimbal_rate(prm, omega_z=omega_z, sigma2=sigma2)
    mu1_res = 0.5 * prm.c1 + k1 * m / (0.5 * prm.c2)  # the same, at ν = 0
    gimbal = _cusp_ratio(0.375 * prm.alpha1, 0.5 * prm.f0, mu1)
    a1_res = 0.5 * abs(prm.f0) / mu1_res if mu1_res > 0 else math.inf
    plate = _cusp_ratio(0.375 * prm.alpha2, abs(m) * a1_res, 0.5 * prm.c2)
    return max(gimbal, plate)


def jump_risk(
    prm: GyroParams, omega_z: float, sigma2: float, tol: float, exact: bool = True
) -> tuple[bool, float]:
    """(multi-valued?, value): value is the fold margin of
    :func:`gyro_ident.model.steady_state.fold_margin` (> 0: folded) over the resonance
    zone when ``exact`` and the device is reducible (j2 = j4 = 0, ωz ≠ 0), else the
    decoupled :func:`fold_index` compared with ``tol``."""
    if exact and prm.j2 == 0.0 and prm.j4 == 0.0 and omega_z != 0.0:
        try:
            from gyro_ident.model import steady_state

            here = prm.replace(omega_z=omega_z, sigma2=sigma2)
            lo, hi = steady_state.resonance_zone(here)
            margin = steady_state.fold_margin(here, np.linspace(lo, hi, 200))
            return margin > 0.0, margin
        except Exception as err:  # never fail an estimate: fall back to the index
            log.debug("fold margin failed (%s); using the fold index", err)
    idx = fold_index(prm, omega_z, sigma2)
    return idx > tol, idx
