"""Quadrature and Coriolis separated by phase: ωz and the quadrature rate ωq, with std.

Symbols (dimensionless; × ω1 for rad/s; docs/device-errors.md)
--------------------------------------------------------------
==========  ================================================================
Bφ, Bϑ      drive and sense phasors at the drive frequency p (φ ≈ Re[Bφ e^{iθ}])
R           Bϑ/Bφ = (a2/a1) e^{i(Ψ1 − Ψ2)} in the lags of (59)
D           sense dynamic stiffness at p: (1 + σ2)² − ¾ α2 |Bϑ|² − (3/2) α2 |Z|² − p²
            + i c2 p (Z the pilot's sense phasor, if any)
kq, ωq      quadrature stiffness (E3) and its equivalent rate kq/((1 − j4) p) (E8)
==========  ================================================================

The sense equation (E2) at the drive frequency, by harmonic balance (the cubic −α2 ϑ³ as
the describing-function stiffness −¾α2|Bϑ|²; j4 = 0 assumed), is

    (2i p + c2) Ḃϑ + D Bϑ = −(kq + i p (1 − j4) ωz) Bφ,                             (E12)

the envelope equation of the sense oscillator (ϑ = Re[Bϑ e^{iθ}] with a slowly moving
Bϑ: ϑ'' = Re[(B̈ϑ + 2i p Ḃϑ − p² Bϑ) e^{iθ}], B̈ϑ neglected), so with
RD = (D Bϑ + (2i p + c2) Ḃϑ)/Bφ:  ωz = −Im(RD)/((1 − j4) p),  ωq = −Re(RD)/((1 − j4) p).
In a steady state Ḃϑ = 0 and RD = R·D; while σ2 or c2 drift (a temperature ramp) or the
AGC moves a1, the sense phasor lags its fixed point by ≈ (2/c2) Ḃϑ, and dropping the term
turns that lag, through the large quadrature, into a rate error.
Coriolis and quadrature are the two quadratures of one complex number; D decides which
is which. Its real part 2(σ2 − σ1) + … is small and uncertain without a pilot tone: an
error δσ2 moves −Im(R·2(1 + σ2)δσ2)/((1 − j4)p) ≈ 2 ωq δσ2/c2 of quadrature into the
rate. :func:`quadrature_ambiguous` reports when that bias exceeds a tolerance. With
σ2 = 0, kq = 0 and Ψ1 − Ψ2 = π this is ωz = a2 c2/a1, the paper's (88).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.estimator.device.pilot import (
    BlockPhasors,
    PilotTone,
    SenseEstimate,
    identify_sense,
    pilot_softening,
)
from gyro_ident.estimator.device.thermal_block import thermal_block_variances
from gyro_ident.estimator.filtering.dynamic import thermal_noise_per_c2
from gyro_ident.params import GyroParams

__all__ = [
    "RateSeparation",
    "envelope_ratio",
    "held_parameter_sensitivity",
    "identify_block",
    "pilot_softened_sigma2",
    "pilot_softened_w2",
    "quadrature_ambiguous",
    "rate_bias_per_sigma2",
    "sense_phasor_variances",
    "sense_sensitivity",
    "sense_stiffness",
    "separate",
    "uniform_std",
    "with_pilot_thermal",
]



@dataclass(frozen=True)
class RateSeparation:
    """ωz and the equivalent quadrature rate ωq (dimensionless) with standard deviations."""

    omega_z: float
    omega_z_std: float
    quadrature: float
    quadrature_std: float


@numba.njit(cache=True, nogil=True)
def envelope_ratio(a1: float, psi1: float, a2: float, psi2: float
                   ) -> complex:  # pragma: no cover - jitted
    """R = Bϑ/Bφ = Θ/Φ = (a2/a1) e^{i(Ψ1 − Ψ2)} of a block's envelopes (Φ = a1 e^{−iΨ1},
    Θ = a2 e^{−iΨ2}); ``a1`` > 0. Compiled, as the helpers below: the row kernels call
    them per estimate, the Python readouts per record."""
    dpsi = psi1 - psi2
    return (a2 / a1) * complex(math.cos(dpsi), math.sin(dpsi))


@numba.njit(cache=True, nogil=True)
def pilot_softened_w2(sigma2: float, z_theta: complex, alpha2: float
                      ) -> float:  # pragma: no cover - jitted
    """The sense spring's w² as motion at the drive frequency sees it while the pilot
    moves the plate by Z: (1 + σ2)² − (3/2) α2 |Z|², the cross term of the cubic
    −α2 ϑ³ between the two tones (E12)."""
    return (1.0 + sigma2) ** 2 - 1.5 * alpha2 * abs(z_theta) ** 2


def pilot_softened_sigma2(sigma2: float, z_theta: complex, alpha2: float) -> float:
    """σ2 of :func:`pilot_softened_w2`: the detuning the dynamic filter's (D1) must use
    (its own cubic term holds only ¾ α2 |Θ|² of the drive-frequency motion). For the
    bench's 100 °/s quadrature and a pilot response of 3.3e−4 rad it is 4e−8 below σ2,
    2 ωq δσ2/c2 ≈ 30 °/h of rate."""
    w2 = pilot_softened_w2(sigma2, z_theta, alpha2)
    return math.sqrt(w2) - 1.0 if w2 > 0.0 else sigma2


@numba.njit(cache=True, nogil=True)
def sense_stiffness(b_theta: complex, p: float, sigma2: float, c2: float, alpha2: float,
                    z_theta: complex) -> complex:  # pragma: no cover - jitted
    """D of (E12): the sense dynamic stiffness at p, the cubic's describing-function
    softening by the drive-frequency phasor Bϑ and the pilot's Z included."""
    w2 = pilot_softened_w2(sigma2, z_theta, alpha2)
    return complex(w2 - 0.75 * alpha2 * abs(b_theta) ** 2 - p * p, c2 * p)  # D of (E12)


@numba.njit(cache=True, nogil=True)
def sense_sensitivity(r: complex, p: float, sigma2: float
                      ) -> tuple[complex, complex]:  # pragma: no cover - jitted
    """∂(RD)/∂σ2 and ∂(RD)/∂c2 of (E12) at R = Bϑ/Bφ: d(RD) = R (2(1+σ2) dσ2 + i p dc2)
    (ωz = −Im(RD)/((1 − j4) p), ωq = −Re(RD)/((1 − j4) p))."""
    return r * 2.0 * (1.0 + sigma2), r * 1j * p


def separate(b_phi: complex, b_theta: complex, p: float, sigma2: float, c2: float,
             prm: GyroParams, sigma2_std: float = 0.0, c2_std: float = 0.0,
             cov_ratio: Real | None = None, z_theta: complex = 0j,
             b_theta_rate: complex = 0j, b_theta_rate_var: float = 0.0) -> RateSeparation:
    """Solve (E12) for ωz and ωq.

    Parameters
    ----------
    b_phi, b_theta : complex
        Drive and sense phasors at the drive frequency.
    p : float
        Drive frequency ratio.
    sigma2, c2 : float
        The sense detuning and damping to use (pilot estimates, or nominal values).
    prm : GyroParams
        The device (α2, j4).
    sigma2_std, c2_std : float
        Their standard deviations (independent).
    cov_ratio : ndarray, optional
        2×2 covariance of (Re R, Im R) from the demodulation.
    z_theta : complex
        The pilot's sense phasor (its cubic cross-softening of the sense spring).
    b_theta_rate, b_theta_rate_var : complex, float
        dBϑ/dτ (the block fit's rate) and the variance of each of its components.

    Raises
    ------
    ParameterError
        If the drive phasor is zero or j4 = 1 (no Coriolis coupling).
    """
    if b_phi == 0:
        raise ParameterError("zero drive amplitude: the rate is not observable")
    g = (1.0 - prm.j4) * p
    if g == 0.0:
        raise ParameterError("j4 = 1: no Coriolis coupling")
    r = b_theta / b_phi
    d = sense_stiffness(b_theta, p, sigma2, c2, prm.alpha2, z_theta)
    lag = (2j * p + c2) * b_theta_rate / b_phi
    rd = r * d + lag  # (E12): RD = −kq − i p (1 − j4) ωz
    wz = -rd.imag / g
    wq = -rd.real / g
    # d(RD) = D dR + R (2(1+σ2) dσ2 + i p dc2)
    d_s2, d_c2 = sense_sensitivity(r, p, sigma2)
    var_z = (d_s2.imag * sigma2_std) ** 2 + (d_c2.imag * c2_std) ** 2
    var_q = (d_s2.real * sigma2_std) ** 2 + (d_c2.real * c2_std) ** 2
    var_lag = abs((2j * p + c2) / b_phi) ** 2 * b_theta_rate_var  # each component
    var_z += var_lag
    var_q += var_lag
    if cov_ratio is not None:
        jac = np.array([[d.real, -d.imag], [d.imag, d.real]])  # (Re, Im) of D·dR
        cov = jac @ np.asarray(cov_ratio, dtype=np.float64) @ jac.T
        var_q += float(cov[0, 0])
        var_z += float(cov[1, 1])
    return RateSeparation(omega_z=wz, omega_z_std=math.sqrt(var_z) / abs(g), quadrature=wq,
                          quadrature_std=math.sqrt(var_q) / abs(g))


def rate_bias_per_sigma2(b_phi: complex, b_theta: complex, p: float, sigma2: float,
                         prm: GyroParams) -> float:
    """|∂ωz/∂σ2| of (E12): the rate error per unit error of the assumed σ2."""
    d_s2, _ = sense_sensitivity(b_theta / b_phi, p, sigma2)
    return abs(d_s2.imag / ((1.0 - prm.j4) * p))


def uniform_std(half_width: float) -> float:
    """The std of a parameter known to lie within ±``half_width`` (uniformly): /√3. How
    a stated tolerance (``ParamsMessage.c2_tolerance_rel``) becomes an assumed std."""
    return abs(half_width) / math.sqrt(3.0)


@numba.njit(cache=True, nogil=True)
def held_parameter_sensitivity(r: complex, g: float, p: float,
                               ) -> tuple[float, float]:  # pragma: no cover - jitted
    """(∂ωz/∂c2, ∂ωz/∂kq) of a rate found with c2 and kq held and σ2 solved for (E16).

    Without a pilot the two real equations of (E12) at steady state, with Re D = d
    free (σ2 is what the estimator solves for), are linear in d and ωz:
    Re R d − Im R c2 p = −kq and Im R d + Re R c2 p = −g ωz, so

        ωz = (Im R kq − |R|² c2 p)/(g Re R),                                       (E16)

    and an error of the held c2 or kq moves ωz by −|R|² p/(g Re R) per unit c2 and
    Im R/(g Re R) per unit kq. With kq = 0 at mode matching this is ωz/c2 (the scale
    factor's ∝ c2); with a quadrature ωq ≫ ωz it is ≈ (ωq² + ωz²)/(ωz c2 + ωq d/p): a
    relative c2 error ε moves ε (1 + (ωq/ωz)²) ωz into the rate at mode matching. Where
    Re R = 0 nothing separates rate from detuning: both are infinite.
    """
    if r.real == 0.0 or g == 0.0:
        return math.inf, math.inf
    den = g * r.real  # compiled: the row kernels call it per estimate
    return -abs(r) ** 2 * p / den, r.imag / den  # (E16)


def quadrature_ambiguous(b_phi: complex, b_theta: complex, p: float, sigma2: float,
                         prm: GyroParams, sigma2_uncertainty: float, tolerance: float,
                         pilot: bool) -> tuple[bool, float]:
    """(ambiguous?, bias): without a pilot, is the assumed σ2 the only thing separating
    rate from quadrature?

    ``bias`` is the rate error a σ2 error of ``sigma2_uncertainty`` causes through (E12);
    ambiguous when there is no pilot and it exceeds ``tolerance`` (both dimensionless).
    """
    bias = rate_bias_per_sigma2(b_phi, b_theta, p, sigma2, prm) * abs(sigma2_uncertainty)
    return (not pilot) and bias > tolerance, bias


#: Newton steps of :func:`consistent_coupling` at most, and its relative tolerance.
COUPLING_STEPS = 8
COUPLING_RTOL = 1e-10


def consistent_coupling(block: BlockPhasors, tone: PilotTone, p: float, prm: GyroParams
                        ) -> tuple[complex, SenseEstimate]:
    """The coupling G12 = kq + i pp (1 − j4) ωz that the block's rate and quadrature give
    back, and the pilot's σ2 and c2 under it: the fixed point u = F(u), F(u) the G12 of
    the ωz and ωq that (E12) finds with the σ2 and c2 the pilot gives under the coupling
    u (:func:`identify_sense`, (E10)).

    F is affine in u but for the square root of σ2 and the cubic's softening, so Newton
    steps with a finite-difference Jacobian reach the fixed point to rounding in two or
    three. The plain iteration u ← F(u) contracts only by the spectral radius of ∂F/∂u,
    which grows as (ωz/c2)²: about 0.42 at ωz = 1.6 c2 (3 passes leave c2 3 % off there)
    and 1.7 at 3.2 c2, where it diverges.

    Raises
    ------
    ParameterError
        If the pilot response cannot be identified, or the steps do not converge.
    """
    g = 1.0 - prm.j4
    pp = tone.frequency

    def implied(u: complex) -> tuple[complex, SenseEstimate]:
        sense = identify_sense(block, tone, prm.alpha2, u)
        sep = separate(block.b_phi, block.b_theta, p, sense.sigma2, sense.c2, prm,
                       z_theta=block.z_theta, b_theta_rate=block.b_theta_rate)
        return complex(sep.quadrature * g * p, pp * g * sep.omega_z), sense  # (E8)

    u = 0j
    for _ in range(COUPLING_STEPS):
        fu, sense = implied(u)
        r = fu - u
        scale = max(abs(fu), abs(u), 1e-300)
        if abs(r) <= COUPLING_RTOL * scale:
            return u, sense
        h = 1e-7 * max(scale, 1e-8)  # above the rounding of the force at a tiny rate
        d_re = (implied(u + h)[0] - fu) / h
        d_im = (implied(u + 1j * h)[0] - fu) / h
        a = np.array([[1.0 - d_re.real, -d_im.real], [-d_re.imag, 1.0 - d_im.imag]])
        try:
            step = np.linalg.solve(a, np.array([r.real, r.imag]))
        except np.linalg.LinAlgError as err:
            raise ParameterError("the pilot's coupling has no fixed point") from err
        u += complex(float(step[0]), float(step[1]))
    raise ParameterError(f"the pilot's coupling did not converge in {COUPLING_STEPS} steps")


def identify_block(block: BlockPhasors, tone: PilotTone, p: float, prm: GyroParams,
                   thermal_variance_rad2: float = 0.0
                   ) -> tuple[SenseEstimate, RateSeparation]:
    """σ2, c2 from the pilot and ωz, ωq by (E12), under the coupling they imply.

    The pilot's coupling correction G12 = kq + i pp (1 − j4) ωz (see
    :func:`identify_sense`) is the fixed point :func:`consistent_coupling`. The
    drive-frequency separation then uses the pilot's σ2 and c2 and their std, and the
    noise of Bϑ and Ḃϑ (:func:`sense_phasor_variances`; ``thermal_variance_rad2`` θ1 of
    the Brownian noise, 0 for none).
    """
    if thermal_variance_rad2:  # the pilot phasor's noise with its Brownian part (E15)
        sense = identify_sense(block, tone, prm.alpha2)
        block = with_pilot_thermal(block, tone.frequency, sense.sigma2, sense.c2, prm,
                                   thermal_variance_rad2)
    _, sense = consistent_coupling(block, tone, p, prm)
    var_b, rate_var = sense_phasor_variances(block, p, sense.sigma2, sense.c2, prm,
                                             thermal_variance_rad2)
    cov_ratio = np.eye(2) * (var_b / abs(block.b_phi) ** 2) if block.b_phi else None
    sep = separate(block.b_phi, block.b_theta, p, sense.sigma2, sense.c2, prm,
                   sense.sigma2_std, sense.c2_std, cov_ratio=cov_ratio,
                   z_theta=block.z_theta, b_theta_rate=block.b_theta_rate,
                   b_theta_rate_var=rate_var)
    return sense, sep


def with_pilot_thermal(block: BlockPhasors, pp: float, sigma2: float, c2: float,
                       prm: GyroParams, thermal_variance_rad2: float) -> BlockPhasors:
    """``block`` with the variance of its sense pilot phasor Z and of its rate Ż holding
    the Brownian noise by its closed form (E15), as :func:`sense_phasor_variances` does
    for Bϑ: the sense noise is a Lorentzian about w, of half-width c2/2, and the pilot
    sits a few c2 from it, where the probes of a short block (on the side away from the
    drive) see less of it than the tone does. What the probes hold of it is subtracted
    (not below zero) and the block's own share added; the pole's detuning in the pilot's
    frame is Re D2(pp)/(2 pp), D2 softened by both tones."""
    probe = float(block.cov_sense[2, 2])
    span = block.span_tau
    q = c2 * thermal_noise_per_c2(thermal_variance_rad2, prm) if thermal_variance_rad2 else 0.0
    if not (math.isfinite(span) and q > 0.0 and c2 > 0.0 and probe >= 0.0):
        return block
    w2 = (1.0 + sigma2) ** 2 - pilot_softening(block.b_theta, block.z_theta, prm.alpha2)
    nu = (w2 - pp * pp) / (2.0 * pp)
    centre, rate_u, at_probes = thermal_block_variances(q, 0.5 * c2, nu, span,
                                                        block.pilot_bins)  # (E15)
    white = max(probe - at_probes, 0.0)
    var = white + centre
    if not var > 0.0:
        return block
    factor = (white * block.rate_factor[1] + rate_u) / var
    cov = block.cov_sense.copy()
    cov[2, 2] = cov[3, 3] = var
    return replace(block, cov_sense=cov, rate_factor=(block.rate_factor[0], factor))


def sense_phasor_variances(block: BlockPhasors, p: float, sigma2: float, c2: float,
                           prm: GyroParams, thermal_variance_rad2: float = 0.0
                           ) -> tuple[float, float]:
    """Variance per component of the block's Bϑ and of its rate Ḃϑ.

    The lock-in's probes measure the noise density 2–3 bins from the tone. Pick-off
    noise is white there; the Brownian noise is a Lorentzian of half-width c2/2 about
    the sense resonance, mostly inside the tone's own bin, and the probes see only its
    shoulders. With θ1 given, the Brownian part is taken from its closed form (E15)
    instead: what the probes hold of it is subtracted (not below zero) and the block's
    own share added, for the centre phasor and for its rate.
    """
    probe = float(block.cov_sense[0, 0])
    factor = block.rate_factor[0]
    span = block.span_tau
    if not math.isfinite(span):
        return probe, 0.0
    q = c2 * thermal_noise_per_c2(thermal_variance_rad2, prm) if thermal_variance_rad2 else 0.0
    if not (q > 0.0 and c2 > 0.0):
        return probe, probe * factor / span**2
    d = sense_stiffness(block.b_theta, p, sigma2, c2, prm.alpha2, block.z_theta)
    centre, rate_u, at_probes = thermal_block_variances(q, 0.5 * c2, d.real / (2.0 * p),
                                                        span, block.drive_bins)  # (E15)
    white = max(probe - at_probes, 0.0)
    return white + centre, (white * factor + rate_u) / span**2
