"""The device fields of an estimate without a pilot tone: the quadrature (E12) it assumes,
what the held c2 and kq add to its std (E16), and the ambiguity test's rate bias.

Symbols
-------
==========  ================================================================
Φ, Θ        block envelopes a1 e^{−iΨ1}, a2 e^{−iΨ2}; R = Θ/Φ (:func:`envelope_ratio`)
D           sense dynamic stiffness at p (E12), the cubic's softening by |Θ| included
g           (1 − j4) p
ωq          quadrature rate −Re(R D)/g of (E12)
==========  ================================================================

:func:`assumed_row` is compiled and scalar: the dynamic readout's row kernel
(:mod:`gyro_ident.estimator.filtering.dynamic_rows`) calls it for every estimate of a
chunk, :func:`gyro_ident.estimator.device.device_fields.attach_device_fields` for each
record of the quasi-static readouts.
"""

from __future__ import annotations

import math

import numba

from gyro_ident.estimator.device.quadrature import (
    envelope_ratio,
    held_parameter_sensitivity,
    sense_sensitivity,
    sense_stiffness,
)
from gyro_ident.estimator.pyfloat import py_max, py_min

__all__ = ["HELD_STD_MAX", "assumed_row", "sigma2_allowance", "steady_rate_floor"]

#: Largest consider std added to a published ωz (dimensionless: Ωz = ω1 ωz): where (E16)
#: is singular nothing separates rate from detuning, and the std says so, finitely.
HELD_STD_MAX = 1.0


@numba.njit(cache=True, nogil=True)
def _held_std(a1: float, psi1: float, a2: float, psi2: float, r: complex, g: float,
              p: float, c2_std: float, kq_std: float) -> float:  # pragma: no cover
    """The std an uncertain held c2 and kq add to ωz by (E16) at the block's R (0 when
    both are taken as exact; :data:`HELD_STD_MAX` where (E16) is singular)."""
    if c2_std == 0.0 and kq_std == 0.0:
        return 0.0
    if not (a1 > 0.0 and math.isfinite(a2 + psi1 - psi2)):
        return HELD_STD_MAX
    d_c2, d_kq = held_parameter_sensitivity(r, g, p)  # (E16)
    if not math.isfinite(d_c2 + d_kq):
        return HELD_STD_MAX
    return py_min(math.hypot(d_c2 * c2_std, d_kq * kq_std), HELD_STD_MAX)


@numba.njit(cache=True, nogil=True)
def sigma2_allowance(std0: float, drift: float, c2: float, elapsed: float
                     ) -> float:  # pragma: no cover - jitted
    """3 std of the dynamic filter's σ2 prior ``elapsed`` τ into its segment: its
    initial std and random walk (``DynamicConfig.sigma2_std0``, ``sigma2_drift`` per
    2/c2); the filter's σ2 further from the parameters' value than this has left its
    own model (E19)."""
    return 3.0 * math.sqrt(std0 * std0 + drift * drift * max(elapsed, 0.0) * 0.5 * c2)


@numba.njit(cache=True, nogil=True)
def steady_rate_floor(a1: float, omega_z: float, kq: float, d: complex, g: float,
                      sigma2: float, var_theta: float, n_blocks: float, var_sigma2: float
                      ) -> float:  # pragma: no cover - jitted
    """The Cramér–Rao bound on ωz's std (E21) from ``n_blocks`` steady-state blocks of
    the sense envelope Θ = R Φ, R = −(kq + i g ωz)/D (E12) at the drive amplitude ``a1``,
    each component measured with the variance ``var_theta``, with ωz and σ2 unknown and
    σ2 known a priori to the variance ``var_sigma2`` (0: σ2 exact); 0 where any of them
    gives no bound. R is the model's, not a block's measured ratio: a noisy ratio's phase
    would make u_σ and u_ω look independent where they are not.

    With u_ω = ∂R/∂ωz = −i g/D and u_σ = ∂R/∂σ2 = −2(1 + σ2) R/D, the information of
    the blocks is J = n a1²/var_theta · Re(ū_i u_j), J_σσ += 1/var_sigma2, and the bound
    (J⁻¹)_ωω = J_σσ/det J. Far from mode matching, u_σ and u_ω are nearly parallel: the
    envelope fixes ωz/σ2 and the bound is the σ2 prior's |ωz/σ2| √var_sigma2."""
    if not (a1 > 0.0 and var_theta > 0.0 and n_blocks > 0.0 and d != 0 and g != 0.0):
        return 0.0
    u_w = -1j * g / d
    r = -(kq + 1j * g * omega_z) / d  # (E12)
    u_s = -2.0 * (1.0 + sigma2) * r / d
    scale = n_blocks * a1 * a1 / var_theta
    j_ww = scale * abs(u_w) ** 2
    if var_sigma2 <= 0.0:
        return 1.0 / math.sqrt(j_ww) if j_ww > 0.0 else 0.0
    j_ws = scale * (u_w.conjugate() * u_s).real
    j_ss = scale * abs(u_s) ** 2 + 1.0 / var_sigma2
    det = j_ww * j_ss - j_ws * j_ws
    return math.sqrt(j_ss / det) if det > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def assumed_row(a1: float, psi1: float, a2: float, psi2: float, var_a2: float,
                sigma2: float, omega_z_std: float, steady: bool, p: float, g: float,
                alpha2: float, c2: float, sigma2_std: float, kq: float, c2_std: float,
                kq_std: float, sigma2_told: float = 0.0, sigma2_allowed: float = -1.0,
                sigma2_own_std: float = 0.0, n_blocks: float = 0.0, omega_z: float = 0.0,
                ) -> tuple[float, float, float, float]:  # pragma: no cover
    """(ωq, its std, the published ωz std, the ambiguity bias) of one estimate.

    ``sigma2`` is the estimate's (the dynamic filter's state, which explains the
    in-phase envelope with the parameters' ``kq``: the quadrature it assumes),
    ``sigma2_std`` the std the ambiguity test assumes for it, ``c2_std`` and ``kq_std``
    the held parameters' assumed uncertainty (their effect (E16) is added to
    ``omega_z_std`` in quadrature), ``steady``: the envelope is at a fixed point.

    The bias is what a σ2 error of ``sigma2_std`` moves into the rate through the larger
    of the held quadrature ``kq`` and the block's own, which (E12), a steady-state
    relation, gives only where the block is ``steady`` (while the envelope moves it is no
    quadrature: the paper's device, kq = 0, read one at its start); or the held
    parameters' std where that is larger. The caller judges it against its tolerance.

    Where ``sigma2`` lies further than ``sigma2_allowed`` (≥ 0; :func:`sigma2_allowance`)
    from ``sigma2_told``, the parameters' value, the published std also holds what that
    displacement moves ωz by through (E12) at the block's R, |Im(∂(RD)/∂σ2)| |Δσ2|/|g|
    (E19): far from mode matching the envelope fixes ωz/σ2 only, and a filter whose σ2
    has wandered along that ridge (a start-up transient pulls it) holds a wrong ωz at a
    std that knows nothing of it.

    ``sigma2_own_std`` is the std of the estimate's σ2 (the dynamic filter's posterior;
    0: none): what it moves into ωz through the quadrature is added to the published std
    (E20). With a quadrature 10× the rate the filter's own ωz std held a third of the
    rate error that its σ2 error made (its σ2 std was right, the correlation was not).

    With ``n_blocks`` > 0 (the blocks of the segment so far) and ``sigma2_allowed`` ≥ 0,
    a ``steady`` block's published std is at least the steady state's bound
    :func:`steady_rate_floor` at the estimate's ``omega_z`` (the filter's) with the σ2
    prior (``sigma2_allowed``/3)² widened by the filter's displacement from
    ``sigma2_told`` (its square added) (E21): the most the envelope can say about ωz
    apart from σ2. Far from mode matching a filter whose σ2 std fell below what any
    steady-state block measures holds its σ2 (and so ωz) too tightly; while the envelope
    moves, its motion can tell σ2 (a free oscillation beats at the detuning), and the
    bound does not apply.
    """
    r = envelope_ratio(a1, psi1, a2, psi2) if a1 != 0.0 else 0j  # (unused at a1 = 0)
    held = _held_std(a1, psi1, a2, psi2, r, g, p, c2_std, kq_std)
    std = math.hypot(omega_z_std, held) if held != 0.0 else omega_z_std
    if a1 == 0.0 or g == 0.0 or not math.isfinite(a1 + a2 + psi1 + psi2):
        return math.nan, math.nan, std, held
    d = sense_stiffness(complex(a2, 0.0), p, sigma2, c2, alpha2, 0j)  # (E12): |Θ| = a2, Z = 0
    rd = r * d  # (E12): R D = −kq − i p (1 − j4) ωz
    d_s2 = sense_sensitivity(r, p, sigma2)[0]  # ∂(RD)/∂σ2
    var_q = (d_s2.real * sigma2_std) ** 2 + (abs(d) / a1) ** 2 * py_max(var_a2, 0.0)
    # the part of ∂ωz/∂σ2 that comes from the quadrature: R = −(kq + i g ωz)/D, so
    # δωz = −Im(R 2(1+σ2) δσ2)/g holds −2(1+σ2) δσ2 Im(−kq/D)/g
    k = py_max(abs(rd.real) if steady else 0.0, abs(kq))
    leak = abs(2.0 * (1.0 + sigma2) * (k / d).imag / g) if d != 0 else 0.0  # per unit σ2
    bias = leak * sigma2_std
    if sigma2_own_std > 0.0:  # (E20): the filter's own σ2 uncertainty through the quadrature
        std = math.hypot(std, py_min(leak * sigma2_own_std, HELD_STD_MAX))
    q_std = math.sqrt(var_q) / abs(g)
    q_std = math.hypot(q_std, kq_std / abs(g)) if kq_std else q_std
    moved = abs(sigma2 - sigma2_told)
    if sigma2_allowed >= 0.0 and moved > sigma2_allowed:
        std = math.hypot(std, py_min(abs(d_s2.imag) * moved / abs(g), HELD_STD_MAX))  # (E19)
    if steady and n_blocks > 0.0 and sigma2_allowed >= 0.0:
        prior = (sigma2_allowed / 3.0) ** 2 + moved * moved  # widened by the filter's move
        floor = steady_rate_floor(a1, omega_z, kq, d, g, sigma2, var_a2, n_blocks,
                                  prior)  # (E21)
        std = py_max(std, py_min(floor, HELD_STD_MAX))
    return -rd.real / g, q_std, std, py_max(bias, held)
