"""The ``msm`` engine: slow flow (50)-(53) in steps of many periods, motion by (55)-(56).

Symbols
-------
==========  ==============================================================
B1, B2      complex amplitudes a·e^{iψ} (49) of :mod:`gyro_ident.model.slow_flow`
A1, A2      rotating-frame amplitudes B·e^{−iσ1τ} (after (59)); autonomous flow
Q1, Q2      third-harmonic amplitudes of (55)-(56) in the rotating frame
p           drive frequency ratio 1 + σ1 (26); B·e^{iτ} = A·e^{ipτ}
ωz, σ2      angular rate and sense detuning, held constant over one slow step
H           slow step, M samples: H = M·Δτ
==========  ==============================================================

Scheme
------
The autonomous slow flow Ȧ = F(A) − iσ1A ((50)-(53) in complex form with (59), the same
equations as :func:`gyro_ident.model.slow_flow.slow_flow_complex`; the compiled copy
:func:`slow_rhs_rotating` is tested against it) is advanced by classical RK4 with a step of
M samples. Slow steps start at global sample indices that are multiples of M, so chunking
never moves them. ωz and σ2 are taken at the first sample of each slow step and held over
it. Between step ends A(τ) is the cubic Hermite interpolant (values and F at both ends),
Q = q(A) is interpolated linearly, and the samples are

    φ_k = Re[A1 e^{ipτ_k} + Q1 e^{3ipτ_k}]                                        (55)
    ϑ_k = Re[A2 e^{ipτ_k} + Q2 e^{3ipτ_k}]                                        (56)

with Q1 = −α1A1³/32 − j2A1A2²/16 and Q2 = j4A1²A2/32 − α2A2³/32.

The step H is chosen so that H·λ ≤ 0.05, λ the fastest rate of the slow flow (detunings,
damping, coupling, cubic frequency shift), at most 64 drive periods. The result is only as
good as the multiple-scales approximation itself: see :func:`msm_validity_reasons`.
"""

from __future__ import annotations

import cmath
import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from gyro_ident.arrays import Complex, Real
from gyro_ident.errors import ParameterError
from gyro_ident.model.coefficients import coefficients_kernel
from gyro_ident.model.validity import LIMITS, msm_validity
from gyro_ident.params import GyroParams
from gyro_ident.sim.inputs import NO_INPUTS, EngineInputs

__all__ = ["MsmEngine", "MsmState", "msm_validity_reasons", "slow_rhs_rotating"]

logger = logging.getLogger(__name__)


#: k1, m, K1, K2 of (50)-(53), compiled from the one Python definition.
_coefficients = njit(inline="always", cache=True, nogil=True,
                     fastmath={"contract"})(coefficients_kernel)


def slow_params_vector(prm: GyroParams) -> Real:
    """Constants of the slow flow in the order the kernels read them."""
    return np.array(
        [prm.sigma1, prm.f0, prm.alpha1, prm.alpha2, prm.c1, prm.c2, prm.j1, prm.j2, prm.j3,
         prm.j4, prm.kq, 0.0],
        dtype=np.float64,
    )


@njit(cache=True, nogil=True, fastmath={"contract"})
def slow_rhs_rotating(
    a1: complex, a2: complex, wz: float, s2: float, prm: Real
) -> tuple[complex, complex]:  # pragma: no cover - compiled
    """Ȧ1, Ȧ2 of the autonomous slow flow: (50)-(53) in complex form, rotated by (59).

    ``prm[10]`` = kq and ``prm[11]`` = ε1 add the quadrature and drive-detuning terms of
    (E6) when non-zero.
    """
    s1 = prm[0]
    f0 = prm[1]
    al1 = prm[2]
    al2 = prm[3]
    c1 = prm[4]
    c2 = prm[5]
    j1 = prm[6]
    j2 = prm[7]
    j3 = prm[8]
    j4 = prm[9]
    k1, m, kk1, kk2 = _coefficients(j1, j2, j3, j4, s2, wz)  # (50)-(53)
    n1 = a1.real * a1.real + a1.imag * a1.imag
    n2 = a2.real * a2.real + a2.imag * a2.imag
    d1 = (  # (50) + i (52), times exp(iψ1), minus iσ1A1 (59)
        -0.5 * f0
        - k1 * a2
        - 0.5 * c1 * a1
        + 0.25j * j2 * a2 * a2 * a1.conjugate()
        - 0.375j * al1 * n1 * a1
        + 1j * kk1 * a1
        - 1j * s1 * a1
    )
    d2 = (  # (51) + i (53), times exp(iψ2), minus iσ1A2 (59)
        m * a1
        - 0.5 * c2 * a2
        + 1j * s2 * a2
        - 0.375j * al2 * n2 * a2
        + 1j * kk2 * a2
        - 0.25j * j4 * n1 * a2
        + 0.125j * j4 * a1 * a1 * a2.conjugate()
        - 1j * s1 * a2
    )
    kq = prm[10]
    eps1 = prm[11]
    if kq != 0.0:
        d1 = d1 + 0.5j * j3 * kq * a2  # (E6)
        d2 = d2 + 0.5j * kq * a1  # (E6)
    if eps1 != 0.0:
        d1 = d1 + 1j * eps1 * a1  # (E6)
    return d1, d2


@njit(cache=True, nogil=True, fastmath={"contract"})
def _msm_step(
    amp: Complex, coef: Complex, wz: float, s2: float, hh: float, prm: Real,
    pil: complex, rot: complex, kick1: complex, kick2: complex,
) -> None:  # pragma: no cover - compiled
    """One RK4 slow step of length H from ``amp``; fills ``coef``, moves ``amp`` to the end.

    ``pil`` is the pilot forcing −(fp/2)e^{iψp}e^{i(pp τ − θ)} of (E6) at the step start
    and ``rot`` its rotation over half a step; ``kick1``, ``kick2`` the Brownian increments
    of A1, A2 over the step (E6), added to the RK4 end value.
    ``coef``: 0..3 Hermite coefficients of A1(s), 4..7 of A2(s) (s ∈ [0, 1]), 8, 9 Q1 and
    10, 11 Q2 at both ends of the step.
    """
    al1 = prm[2]
    al2 = prm[3]
    j2 = prm[7]
    j4 = prm[9]
    x1 = amp[0]
    x2 = amp[1]
    has_pil = pil != 0.0
    d01, d02 = slow_rhs_rotating(x1, x2, wz, s2, prm)
    if has_pil:
        d02 = d02 + pil
    e1, e2 = slow_rhs_rotating(x1 + 0.5 * hh * d01, x2 + 0.5 * hh * d02, wz, s2, prm)
    if has_pil:
        e2 = e2 + pil * rot
    f1, f2 = slow_rhs_rotating(x1 + 0.5 * hh * e1, x2 + 0.5 * hh * e2, wz, s2, prm)
    if has_pil:
        f2 = f2 + pil * rot
    g1, g2 = slow_rhs_rotating(x1 + hh * f1, x2 + hh * f2, wz, s2, prm)
    if has_pil:
        g2 = g2 + pil * rot * rot
    y1 = x1 + hh / 6.0 * (d01 + 2.0 * e1 + 2.0 * f1 + g1)  # RK4
    y2 = x2 + hh / 6.0 * (d02 + 2.0 * e2 + 2.0 * f2 + g2)
    if kick1 != 0.0 or kick2 != 0.0:
        y1 = y1 + kick1
        y2 = y2 + kick2
    d11, d12 = slow_rhs_rotating(y1, y2, wz, s2, prm)
    if has_pil:
        d12 = d12 + pil * rot * rot
    # cubic Hermite on s ∈ [0, 1]: A(s) = c0 + c1 s + c2 s² + c3 s³
    coef[0] = x1
    coef[1] = hh * d01
    coef[2] = 3.0 * (y1 - x1) - hh * (2.0 * d01 + d11)
    coef[3] = 2.0 * (x1 - y1) + hh * (d01 + d11)
    coef[4] = x2
    coef[5] = hh * d02
    coef[6] = 3.0 * (y2 - x2) - hh * (2.0 * d02 + d12)
    coef[7] = 2.0 * (x2 - y2) + hh * (d02 + d12)
    coef[8] = -al1 / 32.0 * x1 * x1 * x1 - j2 / 16.0 * x1 * x2 * x2  # (55)
    coef[9] = -al1 / 32.0 * y1 * y1 * y1 - j2 / 16.0 * y1 * y2 * y2  # (55)
    coef[10] = j4 / 32.0 * x1 * x1 * x2 - al2 / 32.0 * x2 * x2 * x2  # (56)
    coef[11] = j4 / 32.0 * y1 * y1 * y2 - al2 / 32.0 * y2 * y2 * y2  # (56)
    amp[0] = y1
    amp[1] = y2


@njit(cache=True, nogil=True, fastmath={"contract"})
def _msm_fill(
    coef: Complex, z0: complex, tabs: Real, j: int, cnt: int, o1: Real, o2: Real
) -> None:  # pragma: no cover - compiled
    """Samples j … j+cnt−1 of one slow step into o1[0:cnt], o2[0:cnt] by (55)-(56).

    ``tabs`` rows: s = j/M, cos(pjΔτ), sin(pjΔτ), cos(3pjΔτ), sin(3pjΔτ).
    """
    z03 = z0 * z0 * z0
    c10 = coef[0] * z0
    c11 = coef[1] * z0
    c12 = coef[2] * z0
    c13 = coef[3] * z0
    c20 = coef[4] * z0
    c21 = coef[5] * z0
    c22 = coef[6] * z0
    c23 = coef[7] * z0
    q10 = coef[8] * z03
    q1d = (coef[9] - coef[8]) * z03
    q20 = coef[10] * z03
    q2d = (coef[11] - coef[10]) * z03
    # real arithmetic from here on: Re[P(s) e^{i…}] = Re P · cos − Im P · sin
    a0r, a1r, a2r, a3r = c10.real, c11.real, c12.real, c13.real
    a0i, a1i, a2i, a3i = c10.imag, c11.imag, c12.imag, c13.imag
    b0r, b1r, b2r, b3r = c20.real, c21.real, c22.real, c23.real
    b0i, b1i, b2i, b3i = c20.imag, c21.imag, c22.imag, c23.imag
    u0r, u1r, u0i, u1i = q10.real, q1d.real, q10.imag, q1d.imag
    v0r, v1r, v0i, v1i = q20.real, q2d.real, q20.imag, q2d.imag
    st = tabs[0, j:j + cnt]
    c1t = tabs[1, j:j + cnt]
    s1t = tabs[2, j:j + cnt]
    c3t = tabs[3, j:j + cnt]
    s3t = tabs[4, j:j + cnt]
    for i in range(cnt):
        s = st[i]
        cr = c1t[i]
        sr = s1t[i]
        c3 = c3t[i]
        s3 = s3t[i]
        ar = a0r + s * (a1r + s * (a2r + s * a3r))
        ai = a0i + s * (a1i + s * (a2i + s * a3i))
        br = b0r + s * (b1r + s * (b2r + s * b3r))
        bi = b0i + s * (b1i + s * (b2i + s * b3i))
        o1[i] = ar * cr - ai * sr + (u0r + s * u1r) * c3 - (u0i + s * u1i) * s3  # (55)
        o2[i] = br * cr - bi * sr + (v0r + s * v1r) * c3 - (v0i + s * v1i) * s3  # (56)


@functools.cache
def _msm_kernel(closed: bool, temp: bool, pilot: bool, brown: bool) -> Callable[..., None]:
    """The kernel of :meth:`MsmEngine.run` with the switched-on terms fixed at compile time
    (closure constants; each variant built once per process and cached on disk): what is
    off is not in the loop.
    """

    @njit(cache=True, nogil=True, fastmath={"contract"})
    def kernel(
        k0: int,
        n: int,
        big_m: int,
        dt: float,
        amp: Complex,
        coef: Complex,
        omega_z: Real,
        sigma2: Real,
        c1a: Real,
        c2a: Real,
        eps1a: Real,
        prm_in: Real,
        drive: Real,
        pilot_v: Real,
        kicks: Real,
        dens: Real,
        tabs: Real,
        out_phi: Real,
        out_theta: Real,
        seen: Real,
    ) -> None:  # pragma: no cover - compiled
        """Fill ``out_*``; ``amp`` (A at the next step start) and ``coef`` are updated in place.

        ``drive`` = (closed, freq, amp, phase0, kb): with closed ≠ 0 the rotating frame follows
        the drive phase θ(τ) = phase0 + freq·(τ − τ_kb) (σ1 → freq − 1, f0 → amp, (E7));
        ``pilot_v`` = (fp, pp, ψp); ``kicks`` one row of four normals per slow step started here
        and ``dens`` (n, 2) the Brownian densities D1, D2 (zero rows: off). ``seen`` receives
        the largest |A|, |ωz| and |σ2| used (for the validity guard).
        """
        prm = prm_in.copy() if closed or temp else prm_in  # written below only then
        off = 0.0
        if closed:
            prm[0] = drive[1] - 1.0
            prm[1] = drive[2]
            off = drive[3] - drive[1] * (drive[4] * dt)
        p = 1.0 + prm[0]  # (26)
        hh = big_m * dt
        fp = pilot_v[0]
        pilot0 = 0j
        dpil = 0.0
        rot = 1.0 + 0j
        if pilot:
            pilot0 = -0.5 * fp * cmath.exp(1j * pilot_v[2])  # (E6)
            dpil = pilot_v[1] - p
            rot = cmath.exp(0.5j * dpil * hh)
        row = 0
        m = 0
        while m < n:
            k = k0 + m
            j = k % big_m
            if j == 0:
                wz = omega_z[m]
                s2 = sigma2[m]
                if temp:
                    prm[4] = c1a[m]
                    prm[5] = c2a[m]
                    prm[11] = eps1a[m]
                pil = 0j
                if pilot:
                    pil = pilot0 * cmath.exp(1j * (dpil * (k * dt) - off))
                kick1 = 0j
                kick2 = 0j
                if brown:
                    g1 = math.sqrt(dens[m, 0] * hh)  # (E6): Re, Im variance D·H each
                    g2 = math.sqrt(dens[m, 1] * hh)
                    kick1 = g1 * complex(kicks[row, 0], kicks[row, 1])
                    kick2 = g2 * complex(kicks[row, 2], kicks[row, 3])
                    row += 1
                _msm_step(amp, coef, wz, s2, hh, prm, pil, rot, kick1, kick2)
                seen[0] = max(seen[0], abs(amp[0]), abs(amp[1]))
                seen[1] = max(seen[1], abs(wz))
                seen[2] = max(seen[2], abs(s2))
            z0 = cmath.exp(1j * (p * ((k - j) * dt) + off))  # e^{iθ} at the step start
            cnt = min(big_m - j, n - m)
            _msm_fill(coef, z0, tabs, j, cnt, out_phi[m:m + cnt], out_theta[m:m + cnt])
            m += cnt

    return kernel


# the inputs of :func:`_msm_kernel` for terms that are off (the kernel never writes them)
_NONE_1D = np.zeros(0)
_OPEN_LOOP = np.zeros(5)
_NO_KICKS = np.zeros((0, 4))
_NO_DENSITIES = np.zeros((0, 2))


def msm_validity_reasons(prm: GyroParams) -> list[str]:
    """Reasons why the multiple-scales solution may not hold for ``prm`` (empty: valid).

    Delegates to :func:`gyro_ident.model.validity.msm_validity` (limits
    :data:`gyro_ident.model.validity.LIMITS`); cached per parameter set.
    """
    return list(_validity_cached(prm))


@functools.lru_cache(maxsize=64)
def _validity_cached(prm: GyroParams) -> tuple[str, ...]:
    report = msm_validity(prm)
    return () if report.ok else tuple(str(r) for r in report.reasons)


@dataclass(frozen=True)
class MsmState:
    """Streaming state of :class:`MsmEngine`.

    ``k`` is the next sample index, ``amp`` = (A1, A2) at the start of the next slow step,
    ``coef`` the interpolation coefficients of the slow step containing sample ``k`` (used
    only when ``k`` is not a multiple of the step length).
    """

    k: int
    amp: Complex = field(repr=False)
    coef: Complex = field(repr=False)


class MsmEngine:
    """Multiple-scales engine: slow flow (50)-(53) plus reconstruction (55)-(56).

    Parameters
    ----------
    params : GyroParams
        Parameters (``omega_z`` and ``sigma2`` only as defaults and for the step choice).
    dt_tau : float
        Sample interval Δτ.
    step_tau : float, optional
        Slow step H (rounded to a whole number of samples, at least one).

    Attributes
    ----------
    validity_ok : bool
        False when the parameters, or amplitudes met while running, leave the domain where
        the asymptotic solution holds (a warning is logged once).
    validity_reasons : list of str
        Why.
    """

    name = "msm"

    def __init__(self, params: GyroParams, dt_tau: float, step_tau: float | None = None,
                 pilot: tuple[float, float, float] | None = None,
                 rate_hint: float = 0.0) -> None:
        if not (math.isfinite(dt_tau) and dt_tau > 0.0):
            raise ParameterError(f"dt_tau must be a finite positive interval, got {dt_tau!r}")
        self.params = params
        self.dt_tau = float(dt_tau)
        self._pilot = np.array(pilot if pilot is not None else (0.0, 0.0, 0.0),
                               dtype=np.float64)
        self._has_pilot = bool(self._pilot[0] != 0.0)
        self._paper_kernel = _msm_kernel(False, False, self._has_pilot, False)  # no inputs
        if self._pilot[0] != 0.0 and abs(self._pilot[1] - params.p) > 0.05:
            raise ParameterError(
                f"msm engine: the pilot frequency {self._pilot[1]:.6g} is "
                f"{abs(self._pilot[1] - params.p):.3g} from the drive; the slow flow holds "
                "the pilot only within 0.05 of it "
                "(use the full engine)")
        extra = [abs(rate_hint), 0.5 * abs(params.kq) * max(1.0, abs(params.j3))]
        if self._pilot[0] != 0.0:
            extra.append(abs(self._pilot[1] - params.p))
        if step_tau is None:
            step_tau = self._default_step(params, max(extra))
        if not (math.isfinite(step_tau) and step_tau > 0.0):
            raise ParameterError(f"step_tau must be finite and positive, got {step_tau!r}")
        self.step_samples = max(1, int(step_tau / self.dt_tau))
        self._prm = slow_params_vector(params)
        self._tabs = self._make_tabs(params.p)
        self._tab_cache: dict[float, Real] = {params.p: self._tabs}
        self.validity_reasons = msm_validity_reasons(params)
        self.validity_ok = not self.validity_reasons
        self._warned = False
        if not self.validity_ok:
            self._warn()

    def _make_tabs(self, freq: float) -> Real:
        j = np.arange(self.step_samples, dtype=np.float64)
        ang = freq * j * self.dt_tau
        return np.ascontiguousarray(np.stack(
            [j / self.step_samples, np.cos(ang), np.sin(ang), np.cos(3.0 * ang),
             np.sin(3.0 * ang)]))

    def _tabs_for(self, freq: float) -> Real:
        tab = self._tab_cache.get(freq)
        if tab is None:
            if len(self._tab_cache) > 64:
                self._tab_cache = {self.params.p: self._tabs}
            tab = self._tab_cache[freq] = self._make_tabs(freq)
        return tab

    @staticmethod
    def _default_step(prm: GyroParams, extra_rate: float = 0.0) -> float:
        a = max(prm.a10, prm.a20, 1e-3)
        wz = abs(prm.omega_z)
        rates = [
            abs(prm.sigma1), abs(prm.sigma2), abs(prm.sigma2 - prm.sigma1), prm.c1, prm.c2,
            abs(prm.j2 - prm.j3) * wz, abs(prm.j4 - 1.0) * wz,
            0.375 * abs(prm.alpha1) * a * a, 0.375 * abs(prm.alpha2) * a * a,
            abs(prm.j2) * a * a, abs(prm.j4) * a * a, 1e-12, extra_rate,
        ]
        return min(0.05 / max(rates), 64 * 2.0 * math.pi / prm.p)

    def _warn(self) -> None:
        if not self._warned:
            logger.warning("msm engine outside its validity domain: %s",
                           "; ".join(self.validity_reasons))
            self._warned = True

    def initial_state(self) -> MsmState:
        """State at sample 0: A = B(0) = a0·e^{iψ0} (54)."""
        prm = self.params
        amp = np.array([prm.a10 * cmath.exp(1j * prm.psi10),
                        prm.a20 * cmath.exp(1j * prm.psi20)], dtype=np.complex128)
        return MsmState(0, amp, np.zeros(12, dtype=np.complex128))

    def run(
        self, state: MsmState, n: int, omega_z: Real, sigma2: Real,
        inputs: EngineInputs | None = None,
    ) -> tuple[MsmState, Real, Real]:
        """Advance ``n`` samples from ``state``; same contract as :meth:`FullEngine.run`.

        ωz, σ2 (and c1, c2, ε1 of ``inputs``) are read at the first sample of every slow
        step (multiples of ``step_samples``) and held over that step. A closed-loop drive
        segment must start on a slow-step boundary. Brownian forces enter as one complex
        increment per mode and slow step (four normals per step, drawn in order).
        """
        wz = np.ascontiguousarray(omega_z, dtype=np.float64)
        s2 = np.ascontiguousarray(sigma2, dtype=np.float64)
        for name, arr in (("omega_z", wz), ("sigma2", s2)):
            if arr.shape != (n,):
                raise ParameterError(
                    f"{name} must have one value per sample ({n}), got shape {arr.shape}")
        inp = NO_INPUTS if inputs is None else inputs
        prm = self.params
        if inputs is None or (inp.c1 is None and inp.c2 is None and inp.eps1 is None):
            c1 = c2 = eps1 = _NONE_1D  # constants of the parameters: nothing to update
        else:
            c1, c2, eps1 = inp.damping_and_detuning(n, prm.c1, prm.c2)
        drive = _OPEN_LOOP
        tabs = self._tabs
        if inp.drive is not None:
            seg = inp.drive
            if seg.k_start % self.step_samples or seg.k_start > state.k:
                raise ParameterError("msm engine: a drive segment must start on a slow step "
                                     f"(multiples of {self.step_samples} samples)")
            drive = np.array((1.0, seg.freq, seg.amp, seg.phase0, float(seg.k_start)))
            tabs = self._tabs_for(float(seg.freq))
        kicks = _NO_KICKS
        dens = _NO_DENSITIES
        brown = None if inp.brownian_d is None else inp.densities(n)
        if brown is not None:
            dens, rng = brown
            big_m = self.step_samples
            rows = (state.k + n - 1) // big_m - (state.k - 1) // big_m  # step starts in run
            kicks = rng.standard_normal((rows, 4))
        amp = np.array(state.amp, dtype=np.complex128)
        coef = np.array(state.coef, dtype=np.complex128)
        phi = np.empty(n)
        theta = np.empty(n)
        seen = np.zeros(3)
        kernel = (self._paper_kernel if inputs is None else
                  _msm_kernel(inp.drive is not None, c1.shape[0] > 0, self._has_pilot,
                              brown is not None))
        kernel(state.k, n, self.step_samples, self.dt_tau, amp, coef, wz, s2, c1, c2, eps1,
               self._prm, drive, self._pilot, kicks, dens, tabs, phi, theta, seen)
        self._check_amplitude(float(seen[0]), float(seen[1]), float(seen[2]))
        return MsmState(state.k + n, amp, coef), phi, theta

    def _check_amplitude(self, amax: float, wz_max: float, s2_max: float) -> None:
        """Runtime guard: amplitudes, ωz and σ2 met while running against LIMITS."""
        if not self.validity_ok:
            return
        prm = self.params
        nu = max(abs(prm.alpha1), abs(prm.alpha2), abs(prm.j2), abs(prm.j4)) * amax**2
        lim_a = _limit("amplitude", 0.1)
        lim_nu = _limit("nonlinearity", 0.01)
        lim_wz = _limit("omega_z", 0.003)
        lim_s2 = _limit("sigma2", 0.05)
        if not math.isfinite(amax) or amax > lim_a:
            reason = f"amplitude grew to {amax:.3g} > {lim_a}"
        elif nu > lim_nu:
            reason = f"nonlinearity α·a² reached {nu:.3g} > {lim_nu}"
        elif wz_max > lim_wz:
            reason = f"|omega_z| reached {wz_max:.3g} > {lim_wz}"
        elif s2_max > lim_s2:
            reason = f"|sigma2| reached {s2_max:.3g} > {lim_s2}"
        else:
            return
        self.validity_reasons.append(reason)
        self.validity_ok = False
        self._warn()


def _limit(name: str, default: float) -> float:
    """A limit of :data:`gyro_ident.model.validity.LIMITS` (``default`` if it has none)."""
    return float(getattr(LIMITS, name, default))
