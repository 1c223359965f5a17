"""Angular rate ωz and sense detuning σ2 from measured amplitudes and phases.

Symbols
-------
==========  ================================================================
a1, a2      measured amplitudes of gimbal and plate
Δ           Ψ1 − Ψ2, measured phase difference (independent of the reference)
σ1          drive detuning (known: the drive frequency p = 1 + σ1)
σ2          sense detuning (unknown, estimated)
c2, α2      plate damping and cubic stiffness (known device parameters)
j1..j4      inertia ratios (9); K = j3 − j2 + (4 + j2 − j3) j4 (53)
P           ωz (σ2 − 2), fixed by (61) alone
==========  ================================================================

Equations
---------
(61) is linear in the product ωz(σ2 − 2):

    P = ωz (σ2 − 2) = (j4 a1² a2 sin 2Δ − 4 a2 c2) / (2 (j4 − 1) a1 cos Δ)        (61)

For the Case-3 device (j4 = 0) this is P = 2 a2 c2/(a1 cos Δ), i.e. (77)/(87).
(63), with the sign of its last term implied by (53) (``+2(j4−1)(σ2−2)ωz a1 sin Δ``;
for j4 = 0 this is (79) as printed), contains σ2 only through 8σ2a2 once P is known:

    σ2 = σ1 + ⅜ α2 a2² − K ωz²/8 − j4 a1² (cos 2Δ − 2)/8
         − (j4 − 1) P a1 sin Δ / (4 a2)                                       (63)

and ωz = P/(σ2 − 2). The only coupling left is the tiny K ωz²/8 term, so the fixed
point ωz ← P/(σ2 − 2), σ2 ← (63) converges to rounding in three passes (each pass
changes σ2 by O(ωz² · ωz/2)). This is the ``corrected`` estimate. ``(88)`` is
a2 c2/a1; ``(87)`` is 2 a2 c2 /((σ2 − 2) a1 cos Δ) with the configured σ2.

Coriolis factor: full equations versus (61)
--------------------------------------------
For the linear sense oscillator ϑ̈ + c2ϑ̇ + w²ϑ = −(1 − j4)ωz φ̇ forced by
φ = Re(Φ e^{ipτ}), Θ(w² − p² + i c2 p) = −i(1 − j4)ωz p Φ exactly; its imaginary part
gives (1 − j4)ωz = −c2 a2/(a1 cos Δ), i.e. −P/2 with P of (61) for j4 = 0: the factor
(σ2 − 2) of (61)/(87) is an O(ε²) artefact of the expansion (it makes (87) wrong by
σ2/2). ``bench/accuracy.py`` confirms it on (10)-(11): with ωz = P/(σ2 − 2) the SET6
error is |σ2|/2 (5e−4 at |σ2| = 1e−3); with −P/2 it drops to ≤ 2e−5 (what is left
of the settling and of the higher-order terms). The default (``coriolis="linear"``)
publishes −P/2; ``"msm"`` keeps (61) as printed and is exact on the slow flow's own
steady states (tests use both).

Sensitivity
-----------
``domega88_dsigma2``: how much the (88) reading a2 c2/a1 moves per unit change of the
device's σ2 at the operating point, holding the drive state (a1, Ψ1) and ωz fixed.
Implicit differentiation of F = ((61), (63)) = 0 in (a2, Δ):

    d(a2, Δ)/dσ2 = −J⁻¹ ∂F/∂σ2,   J = ∂F/∂(a2, Δ),   dω88/dσ2 = (c2/a1) da2/dσ2

All partial derivatives are analytic. ``domega_dsigma2`` = ∂ωz/∂σ2 of the corrected
formula at fixed measurements: −ωz/(σ2 − 2) for ``msm``, 0 for ``linear``.

Implementation
--------------
(61), (63), the sensitivity, (88) and (87) (:func:`~gyro_ident.model.identification.rate_88`,
:func:`~gyro_ident.model.identification.rate_87`, compiled) are evaluated per
measurement in one compiled loop (:func:`_identify_kernel`), whose arithmetic is in the
order numpy evaluates the same array expressions: a handful of blocks per chunk made
the ~80 numpy calls of the array form cost more than the numbers. cos Δ, sin Δ, cos 2Δ,
sin 2Δ are the C library's (:func:`_trig`), as numpy's float64 cos and sin are.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, cast

import numba
import numpy as np
from numpy.typing import ArrayLike

from gyro_ident.arrays import Real
from gyro_ident.estimator.records import ByIdentity, make_record
from gyro_ident.model.coefficients import slow_flow_coefficients
from gyro_ident.model.identification import omega_z_87, omega_z_88, rate_87, rate_88
from gyro_ident.params import GyroParams

__all__ = ["Identification", "identify", "omega_z_87", "omega_z_88", "sensitivity_88"]

Coriolis = Literal["linear", "msm"]


@dataclass(frozen=True)
class Identification:
    """Rate estimates for arrays of measurements (same shape as the inputs)."""

    omega_z_88: Real
    omega_z_87: Real
    omega_z: Real  # corrected: (61) + (63) solved for (ωz, σ2)
    sigma2: Real  # estimated σ2
    domega_dsigma2: Real  # ∂ωz/∂σ2 of the corrected formula
    domega88_dsigma2: Real  # d(a2 c2/a1)/dσ2 of the device at the operating point


_K_OF: ByIdentity[float] = ByIdentity()


def _k(prm: GyroParams) -> float:
    """K of (53), K2 = K ωz²/8, from the one owner of the slow-flow coefficients (once per
    device: a segment keeps its device)."""
    return _K_OF.get((prm,), (), lambda: 8.0 * float(
        slow_flow_coefficients(prm, omega_z=1.0, sigma2=0.0).K2))


#: (88) and (87) of :mod:`gyro_ident.model.identification`, compiled for the kernel.
_rate_88 = cast(Callable[..., float],
                numba.njit(cache=True, nogil=True, error_model="numpy")(rate_88))
_rate_87 = cast(Callable[..., float],
                numba.njit(cache=True, nogil=True, error_model="numpy")(rate_87))


@numba.njit(cache=True, nogil=True)
def _trig(dpsi: float) -> tuple[float, float, float, float]:  # pragma: no cover - jitted
    """cos Δ, sin Δ, cos 2Δ, sin 2Δ."""
    d2 = 2.0 * dpsi
    return math.cos(dpsi), math.sin(dpsi), math.cos(d2), math.sin(d2)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sense_point(a1: float, a2: float, c: float, s: float, c2d: float, s2d: float, j4: float,
                 c2: float, alpha2: float, sigma1: float, kk: float, passes: int,
                 ) -> tuple[float, float, float]:  # pragma: no cover - jitted
    """(P, ωz = P/(σ2 − 2), σ2) of one measurement by (61) and (63) (see the module
    docstring); the operations in the order numpy evaluates the array expressions."""
    big_p = (j4 * (a1 * a1) * a2 * s2d - 4.0 * a2 * c2) / (
        2.0 * (j4 - 1.0) * a1 * c)  # (61): P = ωz (σ2 − 2)
    base = (sigma1 + (0.375 * alpha2) * (a2 * a2) - j4 * (a1 * a1) * (c2d - 2.0) / 8.0
            - (j4 - 1.0) * big_p * a1 * s / (4.0 * a2))  # (63) without the K ωz² term
    sigma2 = base
    wz = big_p / (sigma2 - 2.0)
    for _ in range(passes):
        sigma2 = base - kk * (wz * wz) / 8.0  # (63)
        wz = big_p / (sigma2 - 2.0)  # (61)
    return big_p, wz, sigma2


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sensitivity_point(a1: float, a2: float, c: float, s: float, c2d: float, s2d: float,
                       wz: float, s2: float, j4: float, c2: float, al2: float, s1: float,
                       kk: float) -> float:  # pragma: no cover - jitted
    """d(a2 c2/a1)/dσ2 of one measurement (see :func:`sensitivity_88`)."""
    g = (2.0 * (j4 - 1.0)) * wz * a1  # common factor of the Coriolis terms
    a1sq = a1 * a1
    # F1 = (61) = g (σ2−2) cosΔ + 4 a2 c2 − j4 a1² a2 sin2Δ
    f1_a2 = 4.0 * c2 - j4 * a1sq * s2d
    f1_d = -g * (s2 - 2.0) * s - (2.0 * j4) * a1sq * a2 * c2d
    f1_s = g * c
    # F2 = (63) = −8σ1a2 + 8σ2a2 − 3α2a2³ + a2Kωz² + j4a1²a2(cos2Δ−2) + g(σ2−2) sinΔ
    f2_a2 = ((-8.0 * s1) + 8.0 * s2 - (9.0 * al2) * (a2 * a2) + kk * (wz * wz)
             + j4 * a1sq * (c2d - 2.0))
    f2_d = (-2.0 * j4) * a1sq * a2 * s2d + g * (s2 - 2.0) * c
    f2_s = 8.0 * a2 + g * s
    det = f1_a2 * f2_d - f1_d * f2_a2
    da2 = -(f2_d * f1_s - f1_d * f2_s) / det  # first row of −J⁻¹ ∂F/∂σ2
    return c2 / a1 * da2


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _sensitivity_kernel(a1: Real, a2: Real, dpsi: Real, wz: Real, s2: Real, j4: float,
                        c2: float, al2: float, s1: float, kk: float,
                        out: Real) -> None:  # pragma: no cover - jitted
    """:func:`_sensitivity_point` over 1-D inputs."""
    for i in range(a1.shape[0]):
        c, s, c2d, s2d = _trig(dpsi[i])
        out[i] = _sensitivity_point(a1[i], a2[i], c, s, c2d, s2d, wz[i], s2[i], j4, c2, al2,
                                    s1, kk)


#: Rows of :func:`_identify_kernel`'s output.
_ROW_WZ, _ROW_S2, _ROW_DWZ, _ROW_D88, _ROW_88, _ROW_87 = range(6)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _identify_kernel(a1: Real, a2: Real, dpsi: Real, j4: float, c2: float, alpha2: float,
                     sigma1: float, sigma2: float, kk: float, passes: int, linear: bool,
                     out: Real) -> None:  # pragma: no cover - jitted
    """Rows of ``out`` (1-D inputs): ωz, σ2, ∂ωz/∂σ2 of the corrected formula, dω88/dσ2,
    (88) and (87) with the nominal ``sigma2``."""
    for i in range(a1.shape[0]):
        c, s, c2d, s2d = _trig(dpsi[i])
        big_p, wz, s2 = _sense_point(a1[i], a2[i], c, s, c2d, s2d, j4, c2, alpha2, sigma1,
                                     kk, passes)
        if linear:
            wz = -0.5 * big_p  # exact linear forced response: no (σ2 − 2) factor
            out[_ROW_DWZ, i] = 0.0
        else:
            out[_ROW_DWZ, i] = -wz / (s2 - 2.0)
        out[_ROW_WZ, i] = wz
        out[_ROW_S2, i] = s2
        # the sensitivity of the device at the operating point (ωz as published)
        out[_ROW_D88, i] = _sensitivity_point(a1[i], a2[i], c, s, c2d, s2d, wz, s2, j4, c2,
                                              alpha2, sigma1, kk)
        out[_ROW_88, i] = _rate_88(a1[i], a2[i], c2)  # (88)
        out[_ROW_87, i] = _rate_87(a1[i], a2[i], c, c2, sigma2)  # (87)


def _run_kernel(a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, prm: GyroParams, passes: int,
                coriolis: Coriolis) -> tuple[Real, tuple[int, ...]]:
    """:func:`_identify_kernel` on the broadcast inputs: (rows, shape)."""
    f1, f2, fd = np.asarray(a1, dtype=float), np.asarray(a2, dtype=float), np.asarray(
        dpsi, dtype=float)
    shape = f1.shape
    if not (f1.ndim == 1 and f1.shape == f2.shape == fd.shape):  # not the pipeline's case
        b1, b2, bd = np.broadcast_arrays(f1, f2, fd)
        shape = b1.shape
        f1, f2, fd = (np.ascontiguousarray(x).reshape(-1) for x in (b1, b2, bd))
    out = np.empty((6, f1.size))
    _identify_kernel(f1, f2, fd, prm.j4, prm.c2, prm.alpha2, prm.sigma1, prm.sigma2, _k(prm),
                     passes, coriolis == "linear", out)
    return out, shape


def solve_sense(
    a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, prm: GyroParams, passes: int = 3,
    coriolis: Coriolis = "msm",
) -> tuple[Real, Real]:
    """Solve (61) and (63) for (ωz, σ2) given a1, a2, Δ = Ψ1 − Ψ2 and the device.

    ``coriolis="msm"`` returns ωz = P/(σ2 − 2) as (61) says; ``"linear"`` returns
    ωz = −P/2, the exact value for the linear sense oscillator (see module docstring).
    """
    out, shape = _run_kernel(a1, a2, dpsi, prm, passes, coriolis)
    return out[0].reshape(shape), out[1].reshape(shape)


def sensitivity_88(
    a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, omega_z: ArrayLike, sigma2: ArrayLike,
    prm: GyroParams,
) -> Real:
    """d(a2 c2/a1)/dσ2 by implicit differentiation of (61), (63) in (a2, Δ)."""
    arrays = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                   for x in (a1, a2, dpsi, omega_z, sigma2)))
    f1, f2, fd, fw, fs = (np.ascontiguousarray(x).reshape(-1) for x in arrays)
    out = np.empty(f1.size)
    _sensitivity_kernel(f1, f2, fd, fw, fs, prm.j4, prm.c2, prm.alpha2, prm.sigma1, _k(prm),
                        out)
    return out.reshape(arrays[0].shape)


def identify(
    a1: ArrayLike, a2: ArrayLike, dpsi: ArrayLike, prm: GyroParams,
    coriolis: Coriolis = "linear",
) -> Identification:
    """All rate estimates for measured (a1, a2, Δ) on the device ``prm``.

    ``prm.sigma2`` is used only by (87) (the nominal detuning); the corrected estimate
    does not use it.
    """
    out, shape = _run_kernel(a1, a2, dpsi, prm, 3, coriolis)
    wz, s2, dwz, d88, w88, w87 = out if len(shape) == 1 else (row.reshape(shape) for row in out)
    return make_record(Identification, {
        "omega_z_88": w88, "omega_z_87": w87, "omega_z": wz, "sigma2": s2,
        "domega_dsigma2": dwz, "domega88_dsigma2": d88})
