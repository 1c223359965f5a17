"""The ``full`` engine: equations of motion (10)-(11) integrated by a compiled fixed-step RK8.

Symbols
-------
==========  ==============================================================
φ, ϑ        gimbal and plate angles, state ``y = [φ, φ̇, ϑ, ϑ̇]`` (10)-(11)
τ           dimensionless time ω1 t; samples at τ_k = k·Δτ (``dt_tau``)
p           drive frequency ratio 1 + σ1 (26); forcing f0 sin(pτ) (10)
w           sense frequency ratio 1 + σ2 (26); σ2 may vary per sample
ωz          dimensionless angular rate, may vary per sample
c1, c2      damping; α1, α2 cubic stiffness; j1..j4 inertia ratios (9)
h           integration step Δτ / S (S = ``substeps`` per sample)
==========  ==============================================================

Scheme
------
The 12-stage, 8th-order Dormand-Prince tableau (the one scipy's DOP853 uses, taken from
:mod:`scipy.integrate._ivp.dop853_coefficients`) is applied with a *fixed* step
``h = Δτ/S``. The forcing sin(pτ) at the stage times is obtained from sin/cos(pτ_k),
computed afresh from the integer sample index k for every sample (no phase drift), rotated
by tabulated angles p(s + c_i)h. ωz and σ2 are **piecewise constant**: the values given for
sample k hold on [τ_k, τ_{k+1}) (a zero-order hold); the sample at τ_k is the state at
the start of that interval.

The kernel is compiled with ``fastmath={"contract"}``: only fused multiply-adds are
allowed. Full fastmath (reassociation, no-NaN assumptions) gains little here, would make
the rounding depend on how LLVM vectorises a loop, and would hide a NaN from a blown-up
integration.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.integrate._ivp import dop853_coefficients as _dop

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.model.slow_flow import msm_initial_state
from gyro_ident.params import GyroParams
from gyro_ident.sim.inputs import NO_INPUTS, EngineInputs

__all__ = ["DEFAULT_STEPS_PER_PERIOD", "FullEngine", "FullState"]


_NS = _dop.N_STAGES  # 12
_A = np.ascontiguousarray(_dop.A[:_NS, :_NS], dtype=np.float64)
_B = np.ascontiguousarray(_dop.B, dtype=np.float64)
_C = np.ascontiguousarray(_dop.C[:_NS], dtype=np.float64)

#: Integration steps per drive period 2π/p used when ``substeps`` is not given. With 20
#: steps per period the fixed-step RK8 stays near 1e-7 of the amplitude over τ = 20000 of
#: SET1 and SET5 (bench/sim_speed.py measures it).
DEFAULT_STEPS_PER_PERIOD = 20.0


def params_vector(prm: GyroParams) -> Real:
    """Constants of (10)-(11) in the order the kernels read them."""
    return np.array(
        [prm.p, prm.f0, prm.alpha1, prm.alpha2, prm.c1, prm.c2, prm.j1, prm.j2, prm.j3, prm.j4,
         prm.kq],
        dtype=np.float64,
    )


@functools.cache
def _kernel(closed: bool, quad: bool, pilot: bool, brown: bool) -> Callable[..., None]:
    """The kernel of :meth:`FullEngine.run` with the device-error terms fixed at compile time.

    A term that is switched off is absent from the compiled loop (it would add an exact
    zero), so the paper's device runs the loop of (10)-(11) alone. The flags are closure
    constants: numba specialises on them; each variant is built once per process and cached
    on disk. The tableau (``_A``, ``_B``, 12 stages) is compiled in as constants, A·h formed
    once per call.
    """

    @njit(cache=True, nogil=True, fastmath={"contract"})
    def kernel(
        y: Real,
        k0: int,
        n: int,
        dt: float,
        substeps: int,
        omega_z: Real,
        sigma2: Real,
        c1a: Real,
        c2a: Real,
        w1sq: Real,
        prm: Real,
        cos_tab: Real,
        sin_tab: Real,
        drive: Real,
        pilot_v: Real,
        pcos_tab: Real,
        psin_tab: Real,
        xi: Real,
        out_phi: Real,
        out_theta: Real,
    ) -> None:  # pragma: no cover - compiled
        """Fill ``out_*`` and advance ``y`` by ``n`` samples.

        ``drive`` = (closed, freq, amp, phase0, kb): open loop, the paper's f0 sin(pτ) from
        the sample index; closed, amp·sin(phase0 + freq·(τ − τ_kb)) (E1).
        ``pilot_v`` = (fp, pp, ψp) (E2); ``xi`` the Brownian forces (n, substeps, 2) held
        over each substep (E5).
        """
        p = prm[0]
        f0 = prm[1]
        al1 = prm[2]
        al2 = prm[3]
        j1 = prm[6]
        j2 = prm[7]
        j3 = prm[8]
        j4 = prm[9]
        kqs = prm[10]  # kq in (E2)
        kqd = j3 * kqs  # j3 kq in (E1)
        freq = drive[1]
        phase0 = drive[3]
        kb = int(drive[4])
        if closed:
            f0 = drive[2]
        fp = pilot_v[0]
        pp = pilot_v[1]
        psi_p = pilot_v[2]
        ns = _NS
        h = dt / substeps
        ah = np.empty((ns, ns))
        for i in range(ns):
            for jj in range(i):
                ah[i, jj] = _A[i, jj] * h  # A·h: the stage weights, hoisted out of the loop
        kq = np.empty((ns, 4))
        x0 = y[0]
        x1 = y[1]
        x2 = y[2]
        x3 = y[3]
        spp = 0.0
        cpp = 0.0
        xi1 = 0.0
        xi2 = 0.0
        for m in range(n):
            out_phi[m] = x0
            out_theta[m] = x2
            tau_k = (k0 + m) * dt
            if closed:
                th = phase0 + freq * ((k0 + m - kb) * dt)
                sp = math.sin(th)
                cp = math.cos(th)
            else:
                sp = math.sin(p * tau_k)
                cp = math.cos(p * tau_k)
            if pilot:
                spp = math.sin(pp * tau_k + psi_p)
                cpp = math.cos(pp * tau_k + psi_p)
            wz = omega_z[m]
            c1 = c1a[m]
            c2 = c2a[m]
            w = 1.0 + sigma2[m]  # w = 1 + σ2 (26)
            kphi = w1sq[m] + j1 * wz * wz  # (10); (1 + ε1)² + j1ωz² in (E1)
            kth = w * w + j4 * wz * wz  # (11)
            g1 = (j2 - j3) * wz  # (10)
            g2 = (1.0 - j4) * wz  # (11)
            for s in range(substeps):
                if brown:
                    xi1 = xi[m, s, 0]
                    xi2 = xi[m, s, 1]
                for i in range(ns):
                    u0 = x0
                    u1 = x1
                    u2 = x2
                    u3 = x3
                    for jj in range(i):
                        aij = ah[i, jj]
                        u0 += aij * kq[jj, 0]
                        u1 += aij * kq[jj, 1]
                        u2 += aij * kq[jj, 2]
                        u3 += aij * kq[jj, 3]
                    # sin of the drive phase at the stage time, rotated from its value at τ_k
                    force = f0 * (sp * cos_tab[s, i] + cp * sin_tab[s, i])
                    e1 = (  # (10)
                        kphi * u0 - al1 * u0 * u0 * u0 + (c1 + 2.0 * j2 * u2 * u3) * u1
                        + g1 * u3 - force
                    )
                    e2 = (  # (11)
                        (kth - j4 * u1 * u1) * u2 - al2 * u2 * u2 * u2 + c2 * u3 + g2 * u1
                    )
                    if quad:
                        e1 = e1 + kqd * u2  # (E1)
                        e2 = e2 + kqs * u0  # (E2)
                    if pilot:
                        e2 = e2 - fp * (spp * pcos_tab[s, i] + cpp * psin_tab[s, i])  # (E2)
                    if brown:
                        e1 = e1 - xi1  # (E1)
                        e2 = e2 - xi2  # (E2)
                    kq[i, 0] = u1
                    kq[i, 1] = -e1
                    kq[i, 2] = u3
                    kq[i, 3] = -e2
                d0 = 0.0
                d1 = 0.0
                d2 = 0.0
                d3 = 0.0
                for i in range(ns):
                    bi = _B[i]
                    d0 += bi * kq[i, 0]
                    d1 += bi * kq[i, 1]
                    d2 += bi * kq[i, 2]
                    d3 += bi * kq[i, 3]
                x0 += h * d0
                x1 += h * d1
                x2 += h * d2
                x3 += h * d3
        y[0] = x0
        y[1] = x1
        y[2] = x2
        y[3] = x3

    return kernel


@dataclass(frozen=True)
class FullState:
    """Streaming state of :class:`FullEngine`: sample index k and [φ, φ̇, ϑ, ϑ̇] at τ_k."""

    k: int
    y: Real = field(repr=False)


class FullEngine:
    """Integrate (10)-(11) and sample φ, ϑ at τ_k = k·``dt_tau``.

    Parameters
    ----------
    params : GyroParams
        Parameters; ``omega_z`` and ``sigma2`` in them are only defaults; the values per
        sample are passed to :meth:`run`.
    dt_tau : float
        Sample interval Δτ (dimensionless).
    substeps : int, optional
        Integration steps per sample. Default: enough for
        :data:`DEFAULT_STEPS_PER_PERIOD` steps per drive period 2π/p.
    y0 : array_like, optional
        Initial state [φ, φ̇, ϑ, ϑ̇]; default the state compatible with (54)
        (:func:`gyro_ident.model.slow_flow.msm_initial_state`, as the reference uses).
    pilot : (fp, pp, ψp), optional
        Sense pilot tone fp sin(pp τ + ψp) on the right of (11) (E2).
    """

    name = "full"

    def __init__(
        self,
        params: GyroParams,
        dt_tau: float,
        substeps: int | None = None,
        y0: Real | None = None,
        pilot: tuple[float, float, float] | None = None,
    ) -> None:
        if not (math.isfinite(dt_tau) and dt_tau > 0.0):
            raise ParameterError(f"dt_tau must be a finite positive interval, got {dt_tau!r}")
        if substeps is None:
            period = 2.0 * math.pi / params.p
            substeps = max(1, math.ceil(DEFAULT_STEPS_PER_PERIOD * dt_tau / period - 1e-9))
        if substeps < 1:
            raise ParameterError(f"substeps must be >= 1, got {substeps}")
        self.params = params
        self.dt_tau = float(dt_tau)
        self.substeps = int(substeps)
        self._prm = params_vector(params)
        self._y0 = (msm_initial_state(params) if y0 is None
                    else np.asarray(y0, dtype=np.float64).copy())
        h = self.dt_tau / self.substeps
        ang = params.p * h * (np.arange(self.substeps)[:, None] + _C[None, :])
        self._cos = np.ascontiguousarray(np.cos(ang))
        self._sin = np.ascontiguousarray(np.sin(ang))
        self._tables: dict[float, tuple[Real, Real]] = {params.p: (self._cos, self._sin)}
        self._pilot = np.array(pilot if pilot is not None else (0.0, 0.0, 0.0),
                               dtype=np.float64)
        pang = self._pilot[1] * h * (np.arange(self.substeps)[:, None] + _C[None, :])
        self._pcos = np.ascontiguousarray(np.cos(pang))
        self._psin = np.ascontiguousarray(np.sin(pang))

    def _stage_tables(self, freq: float) -> tuple[Real, Real]:
        """cos/sin of freq·(s + c_i)·h (stage offsets within a sample), cached by freq."""
        tab = self._tables.get(freq)
        if tab is None:
            h = self.dt_tau / self.substeps
            ang = freq * h * (np.arange(self.substeps)[:, None] + _C[None, :])
            tab = (np.ascontiguousarray(np.cos(ang)), np.ascontiguousarray(np.sin(ang)))
            if len(self._tables) > 64:
                self._tables = {self.params.p: self._tables[self.params.p]}
            self._tables[freq] = tab
        return tab

    def initial_state(self) -> FullState:
        """State at sample 0 (τ = 0)."""
        return FullState(0, self._y0.copy())

    def run(
        self, state: FullState, n: int, omega_z: Real, sigma2: Real,
        inputs: EngineInputs | None = None,
    ) -> tuple[FullState, Real, Real]:
        """Advance ``n`` samples from ``state``.

        Parameters
        ----------
        state : FullState
            State at sample ``state.k`` (not modified).
        n : int
            Number of samples.
        omega_z, sigma2 : ndarray
            ωz and σ2 for each of the ``n`` samples (held on [τ_k, τ_{k+1})).
        inputs : EngineInputs, optional
            c1, c2, ε1 per sample (held likewise), a closed-loop drive segment, Brownian
            force densities and the generator they are drawn from (n·substeps·2 normals,
            in sample order, so chunking never changes them).

        Returns
        -------
        state : FullState
            State at sample ``state.k + n``.
        phi, theta : ndarray
            φ(τ_k), ϑ(τ_k) for k = state.k … state.k + n − 1.
        """
        wz = _per_sample(omega_z, n, "omega_z")
        s2 = _per_sample(sigma2, n, "sigma2")
        inp = NO_INPUTS if inputs is None else inputs
        prm = self.params
        c1, c2, eps1 = inp.damping_and_detuning(n, prm.c1, prm.c2)
        w1sq = (1.0 + eps1) * (1.0 + eps1) if inp.eps1 is not None else np.ones(n)
        cos_tab, sin_tab = self._cos, self._sin
        drive = np.zeros(5)
        closed = inp.drive is not None
        if inp.drive is not None:
            seg = inp.drive
            drive[:] = (1.0, seg.freq, seg.amp, seg.phase0, float(seg.k_start))
            cos_tab, sin_tab = self._stage_tables(float(seg.freq))
        xi = _NO_XI
        brown = inp.densities(n)
        if brown is not None:
            dens, rng = brown
            h = self.dt_tau / self.substeps
            xi = rng.standard_normal((n, self.substeps, 2))
            xi *= np.sqrt(2.0 * dens / h)[:, None, :]  # (E5): variance 2D/h over a substep
        y = np.array(state.y, dtype=np.float64)
        phi = np.empty(n)
        theta = np.empty(n)
        kernel = _kernel(closed, self._prm[10] != 0.0, self._pilot[0] != 0.0,
                         brown is not None)
        kernel(y, state.k, n, self.dt_tau, self.substeps, wz, s2, c1, c2, w1sq, self._prm,
               cos_tab, sin_tab, drive, self._pilot,
               self._pcos, self._psin, np.ascontiguousarray(xi), phi, theta)
        return FullState(state.k + n, y), phi, theta


_NO_XI = np.zeros((0, 1, 2))  # the Brownian forces when off (never read)


def _per_sample(values: Real, n: int, name: str) -> Real:
    arr = np.ascontiguousarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have one value per sample ({n}), got shape {arr.shape}")
    return arr
