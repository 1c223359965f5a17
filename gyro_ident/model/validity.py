"""Validity of the multiple-scales solution: measured drift and a domain check.

Symbols
-------
==========  ================================================================
φ, ϑ        numerical solution of (10)-(11) vs the MSM motion (55)-(56) with the
            slow flow (50)-(53), or (17)-(22) far from resonance
a1, a2      amplitudes, demodulated as |x − i ẋ/p| from both motions
α·a²        the nonlinear frequency shift scale (⅜ α a² in (52)-(53))
c1, c2      damping; σ1, σ2 detunings (26); ωz angular rate
τmax        span compared
==========  ================================================================

:func:`measure_validity` integrates both and reports the deviations (expensive, one
reference integration). :func:`msm_validity` is the cheap check the simulator uses
before ``--engine msm``: it integrates only the slow flow to estimate the amplitudes
and compares them, the damping, detunings and ωz with the limits :data:`LIMITS`, which
were calibrated by ``gyro-ident validity`` (see ``docs/validity.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict

from gyro_ident.arrays import Real
from gyro_ident.model.accuracy import integrate_interpolant
from gyro_ident.model.demodulation import demodulated_amplitude
from gyro_ident.model.nonresonant import nonresonant_initial_state, nonresonant_solution
from gyro_ident.model.slow_flow import integrate_slow_flow, reconstruct
from gyro_ident.params import GyroParams

__all__ = [
    "LIMITS",
    "MsmLimits",
    "ValidityMeasurement",
    "ValidityReport",
    "measure_validity",
    "msm_validity",
]



class MsmLimits(BaseModel):
    """Domain in which (55)-(56) with (50)-(53) stays within about 1 % of (10)-(11).

    Calibrated by the scans of ``gyro-ident validity`` (docs/validity.md):

    * ``nonlinearity``: ν = max(α1a1², α2a2², |j2|a2², |j4|a1²). The forced, phase-locked
      SET5 scan crosses 1 % between ν = 0.011 (0.9 %) and 0.019 (2.3 %).
    * ``drift``: a lightly damped (free or transient) motion accumulates the neglected
      second-order frequency shift; the free scan fits an error ≈ 0.05·ν²·τ, and a damped
      motion relaxes to the drive after about 1/c, so the estimate is
      ``drift_coefficient``·ν²·min(τmax, 1/c_min) ≤ ``drift``.
    * ``sigma1``: SET5 with σ1 = 0.05 deviates by 1.4 % (of its small off-resonance
      response), σ1 = −0.004 (SET1) by 0.01 %; ``sigma2``: σ2 = 0.05 stays at 0.05 %.
    * ``omega_z``: ωz = 0.004 deviates by 1.07 %, 0.0008 by 0.02 %.
    * ``damping``: c = 0.01 stays at 0.1 % (largest tested); ``amplitude``: a guard
      (φ, ϑ of order 0.1 rad stretch the cubic truncation (10)-(11) of (7)-(8) itself).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    nonlinearity: float = 0.01
    drift: float = 0.01
    drift_coefficient: float = 0.05
    amplitude: float = 0.1
    damping: float = 0.01
    sigma1: float = 0.02
    sigma2: float = 0.05
    omega_z: float = 0.003


#: The calibrated limits (docs/validity.md).
LIMITS = MsmLimits()


@dataclass(frozen=True)
class ValidityReport:
    """Result of :func:`msm_validity`: ``ok`` and the reasons when not."""

    ok: bool
    reasons: list[str] = field(default_factory=list)
    amplitude1: float = 0.0
    amplitude2: float = 0.0
    nonlinearity: float = 0.0
    drift: float = 0.0


def msm_validity(
    prm: GyroParams, tau_max: float = 20000.0, limits: MsmLimits = LIMITS
) -> ValidityReport:
    """Say whether the multiple-scales solution can be trusted for ``prm`` over τmax.

    The amplitudes are estimated as the maxima over [0, τmax] of the slow flow
    (50)-(53) started from (54) (cheap: no fast oscillation is integrated).
    """
    tau = np.linspace(0.0, tau_max, 401)
    sf = integrate_slow_flow(prm, tau, rtol=1e-8, atol=1e-12)
    a1 = float(np.max(sf.a1))
    a2 = float(np.max(sf.a2))
    nu = max(abs(prm.alpha1) * a1**2, abs(prm.alpha2) * a2**2,
             abs(prm.j2) * a2**2, abs(prm.j4) * a1**2)
    c_min = min(prm.c1, prm.c2)
    span = tau_max if c_min <= 0.0 else min(tau_max, 1.0 / c_min)
    drift = limits.drift_coefficient * nu**2 * span
    reasons = []
    if not (math.isfinite(a1) and math.isfinite(a2)):
        reasons.append("slow flow diverges")
    if nu > limits.nonlinearity:
        reasons.append(f"nonlinearity α·a² = {nu:.3g} > {limits.nonlinearity:g}")
    if drift > limits.drift:
        reasons.append(f"accumulated drift {limits.drift_coefficient:g}·(α·a²)²·τ = "
                       f"{drift:.3g} > {limits.drift:g}")
    if max(a1, a2) > limits.amplitude:
        reasons.append(f"amplitude a = {max(a1, a2):.3g} > {limits.amplitude:g}")
    if max(prm.c1, prm.c2) > limits.damping:
        reasons.append(f"damping c = {max(prm.c1, prm.c2):.3g} > {limits.damping:g}")
    if abs(prm.sigma1) > limits.sigma1:
        reasons.append(f"detuning |σ1| = {abs(prm.sigma1):.3g} > {limits.sigma1:g}")
    if abs(prm.sigma2) > limits.sigma2:
        reasons.append(f"detuning |σ2| = {abs(prm.sigma2):.3g} > {limits.sigma2:g}")
    if abs(prm.omega_z) > limits.omega_z:
        reasons.append(f"angular rate |ωz| = {abs(prm.omega_z):.3g} > {limits.omega_z:g}")
    return ValidityReport(not reasons, reasons, a1, a2, nu, drift)


@dataclass(frozen=True)
class ValidityMeasurement:
    """Deviation of the MSM motion from (10)-(11) over [0, τmax].

    ``*_rel`` values are relative to the signal amplitude (max |φ| of the numerical
    solution over the span, or over the final window for ``*_final``); amplitude errors
    compare the demodulated amplitude |x − i ẋ/p| of the MSM motion (exact derivatives)
    with that of the numerical one, relative to the largest numerical value (None for
    the non-resonant case, where the drive's quasi-static term makes it meaningless).
    """

    tau_max: float
    phi_max_rel: float
    phi_final_rel: float
    theta_max_rel: float
    theta_final_rel: float
    a1_max_rel: float | None
    a2_max_rel: float | None
    a1_final_rel: float | None
    a2_final_rel: float | None
    a1_max: float
    a2_max: float
    alpha_a2: float

    @property
    def worst(self) -> float:
        """The largest relative deviation of φ and ϑ (over the span and at the end)."""
        return max(self.phi_max_rel, self.theta_max_rel, self.phi_final_rel,
                   self.theta_final_rel)


def _rel(err: Real, ref: Real) -> float:
    scale = float(np.max(np.abs(ref)))
    return float(np.max(np.abs(err)) / scale) if scale > 0.0 else 0.0


def measure_validity(
    prm: GyroParams,
    tau_max: float = 20000.0,
    nonresonant: bool = False,
    points_per_period: int = 16,
    final_periods: int = 50,
    rtol: float = 1e-10,
) -> ValidityMeasurement:
    """Integrate (10)-(11) and the MSM solution and measure how far they drift apart."""
    n = int(tau_max / (2.0 * np.pi) * points_per_period) + 1
    tau = np.linspace(0.0, tau_max, n)
    if nonresonant:
        m = nonresonant_solution(tau, prm)
        phi_a, dphi_a, theta_a, dtheta_a = m.phi, m.dphi, m.theta, m.dtheta
        a1, a2 = m.a1, m.a2
        y0 = nonresonant_initial_state(prm)
    else:
        sf = integrate_slow_flow(prm, tau)
        phi_a, dphi_a, _, theta_a, dtheta_a, _ = reconstruct(
            tau, sf.b1, sf.b2, prm, derivatives=True)
        a1, a2 = sf.a1, sf.a2
        y0 = None
    interp = integrate_interpolant(prm, tau_max, y0=y0, rtol=rtol, atol=rtol * 1e-3)
    r_phi, r_dphi, _, r_theta, r_dtheta, _ = interp.evaluate(tau)
    fin = slice(max(0, n - final_periods * points_per_period), n)
    aa = max(abs(prm.alpha1) * float(np.max(a1)) ** 2, abs(prm.alpha2) * float(np.max(a2)) ** 2)
    amp: list[float | None] = [None, None, None, None]
    if not nonresonant:
        # the same demodulator |x − i ẋ/p| on both motions (= a for x = a cos(pτ + ψ))
        e1n, e2n = demodulated_amplitude(r_phi, r_dphi, prm.p), demodulated_amplitude(
            r_theta, r_dtheta, prm.p)
        e1a, e2a = demodulated_amplitude(phi_a, dphi_a, prm.p), demodulated_amplitude(
            theta_a, dtheta_a, prm.p)
        amp = [_rel(e1a - e1n, e1n), _rel(e2a - e2n, e2n),
               _rel((e1a - e1n)[fin], e1n[fin]), _rel((e2a - e2n)[fin], e2n[fin])]
    return ValidityMeasurement(
        tau_max=tau_max,
        phi_max_rel=_rel(phi_a - r_phi, r_phi),
        phi_final_rel=_rel((phi_a - r_phi)[fin], r_phi[fin]),
        theta_max_rel=_rel(theta_a - r_theta, r_theta),
        theta_final_rel=_rel((theta_a - r_theta)[fin], r_theta[fin]),
        a1_max_rel=amp[0], a2_max_rel=amp[1], a1_final_rel=amp[2], a2_final_rel=amp[3],
        a1_max=float(np.max(a1)), a2_max=float(np.max(a2)), alpha_a2=aa,
    )
