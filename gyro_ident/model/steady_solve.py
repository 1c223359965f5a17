"""Steady states (60)-(63) of the modulation equations: residuals and solvers.

Symbols
-------
==========  ================================================================
a1, a2      steady amplitudes of gimbal and plate (60)-(63)
Ψ1, Ψ2      modified phases (59): φ ≈ a1 cos(pτ − Ψ1), ϑ ≈ a2 cos(pτ − Ψ2)
A1, A2      rotating-frame amplitudes a·exp(−iΨ) (fixed points of the autonomous
            slow flow, :func:`gyro_ident.model.slow_flow.autonomous_rhs`)
σ1, σ2      detunings (26); ωz angular rate; f0 drive; c1, c2 damping; α1, α2 cubic
k1, m       Coriolis couplings; K1, K2 ωz² frequency shifts
            (:func:`gyro_ident.model.coefficients.slow_flow_coefficients`)
g           plate detuning σ2 + K2 − σ1 − ⅜α2 a2² (8g is the bracket of (74), (80))
z           A1/A2 = (c2/2 − i g)/m, from the plate equation (61)+(63)
h           f0/(2 A2), from the gimbal equation (60)+(62)
Q           scalar steady-state function 2 a2 |h(a2)| / f0 − 1 (zero on a steady state)
==========  ================================================================

Sign of (63). The paper prints the last term of (63) as −2(j4−1)(σ2−2)ωz a1 sin(Ψ1−Ψ2);
substituting (59) into (53) gives +2(j4−1)(σ2−2)ωz a1 sin(Ψ1−Ψ2) (the sign of (73),
(79)). A settled integration of (10)-(11) (SET5) satisfies the corrected sign; see
``docs/paper-reproduction-notes/steady-state.md``. :func:`steady_state_residual`
uses the corrected sign unless ``paper_sign63=True``.

Method. For j2 = j4 = 0 (all of the paper's sets) the plate equations give A1 = z(a2) A2
explicitly, and the gimbal equations then give |A2| |h(a2)| = f0/2: one real equation
Q(a2) = 0 per parameter point. All of its roots are found by a dense scan in log a2
(from 10⁻¹⁰ of an energy bound up to the bound) with sign-change brackets refined by
``brentq``; interior extrema of Q lying close to zero are refined by a bounded
minimisation so that two roots closer than the grid spacing (near a fold) are not lost.
For ωz = 0 (Case 4/5) a2 = 0 and the gimbal obeys the Duffing relation (86), a cubic in
a1² solved exactly. For j2 ≠ 0 or j4 ≠ 0 a multi-start Newton method on the four real
equations (with the analytic Jacobian) is used: seeds from a homotopy in (j2, j4) from
the j2 = j4 = 0 solutions and from a deterministic grid of amplitudes and phases, with
deduplication. It can miss isolated branches that no seed reaches (documented limit).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar

from gyro_ident.arrays import Real
from gyro_ident.errors import ConvergenceError
from gyro_ident.model.coefficients import slow_flow_coefficients
from gyro_ident.model.slow_flow import autonomous_jacobian, autonomous_rhs
from gyro_ident.model.special_cases import duffing_86_solve
from gyro_ident.params import GyroParams

__all__ = [
    "SteadyState",
    "a2_bound",
    "classify",
    "q_function",
    "reduced_coefficients",
    "reducible",
    "scan_q",
    "solve_general",
    "solve_point",
    "solve_reduced",
    "steady_state_at",
    "steady_state_residual",
    "steady_states",
]


_DECADES = 10.0  # scan range below the energy bound, in decades of a2
_PER_DECADE = 300  # scan resolution (0.77 % steps in a2)


# --------------------------------------------------------------------------- residuals
def steady_state_residual(
    a1: ArrayLike,
    a2: ArrayLike,
    psi1: ArrayLike,
    psi2: ArrayLike,
    prm: GyroParams,
    paper_sign63: bool = False,
) -> tuple[Real, Real, Real, Real]:
    """Left-hand sides of the steady-state equations (60)-(63).

    Parameters
    ----------
    a1, a2, psi1, psi2 : array_like
        Amplitudes and modified phases Ψ1, Ψ2 (59).
    prm : GyroParams
        Parameters (general j1..j4).
    paper_sign63 : bool
        Use the sign of the last term of (63) as printed in the paper (−) instead of the
        sign implied by (53) with (59) (+, the default).

    Returns
    -------
    r60, r61, r62, r63 : ndarray
        Zero on a steady state.
    """
    a1, a2, psi1, psi2 = (np.asarray(x, dtype=float) for x in (a1, a2, psi1, psi2))
    s1, s2, wz, f0 = prm.sigma1, prm.sigma2, prm.omega_z, prm.f0
    j1, j2, j3, j4 = prm.j1, prm.j2, prm.j3, prm.j4
    d = psi1 - psi2
    r60 = (  # (60)
        2.0 * f0 * np.cos(psi1) + (j2 - j3) * (2.0 + s2) * wz * a2 * np.cos(d)
        + a1 * (2.0 * prm.c1 + j2 * a2**2 * np.sin(2.0 * d))
    )
    r61 = (  # (61)
        2.0 * (j4 - 1.0) * (s2 - 2.0) * wz * a1 * np.cos(d) + 4.0 * a2 * prm.c2
        - j4 * a1**2 * a2 * np.sin(2.0 * d)
    )
    r62 = (  # (62)
        -8.0 * s1 * a1 - 3.0 * prm.alpha1 * a1**3
        + a1 * (4.0 * j1 + (j2 - j3) * (j4 - 1.0)) * wz**2
        + 2.0 * j2 * a1 * a2**2 * np.cos(2.0 * d) - 4.0 * f0 * np.sin(psi1)
        - 2.0 * (j2 - j3) * (2.0 + s2) * wz * a2 * np.sin(d)
    )
    sign = -1.0 if paper_sign63 else 1.0
    r63 = (  # (63), last term with the sign of (53)+(59) unless paper_sign63
        -8.0 * s1 * a2 + 8.0 * s2 * a2 - 3.0 * prm.alpha2 * a2**3
        + a2 * (j3 - j2 + (4.0 + j2 - j3) * j4) * wz**2
        + j4 * a1**2 * a2 * (np.cos(2.0 * d) - 2.0)
        + sign * 2.0 * (j4 - 1.0) * (s2 - 2.0) * wz * a1 * np.sin(d)
    )
    return r60, r61, r62, r63


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SteadyState:
    """One steady state: amplitudes, modified phases and stability.

    ``eigenvalues`` are those of the autonomous Jacobian (real 4×4) at the fixed point.
    """

    a1: float
    a2: float
    psi1: float
    psi2: float
    stable: bool
    max_real_eig: float
    eigenvalues: tuple[complex, ...] = field(repr=False, default=())

    @property
    def a1c(self) -> complex:
        """A1 = a1·exp(−iΨ1)."""
        return self.a1 * cmath.exp(-1j * self.psi1)

    @property
    def a2c(self) -> complex:
        """A2 = a2·exp(−iΨ2)."""
        return self.a2 * cmath.exp(-1j * self.psi2)


def classify(a1c: complex, a2c: complex, prm: GyroParams) -> SteadyState:
    eig = np.linalg.eigvals(autonomous_jacobian(a1c, a2c, prm))
    mre = float(np.max(eig.real))
    # Ψ wrapped to (−π, π]
    return SteadyState(
        a1=abs(a1c), a2=abs(a2c), psi1=-cmath.phase(a1c) if a1c else 0.0,
        psi2=-cmath.phase(a2c) if a2c else 0.0, stable=mre < 0.0, max_real_eig=mre,
        eigenvalues=tuple(complex(x) for x in eig),
    )


# --------------------------------------------------------------------------- j2 = j4 = 0
def reducible(prm: GyroParams) -> bool:
    return prm.j2 == 0.0 and prm.j4 == 0.0


def reduced_coefficients(prm: GyroParams, sigma1: ArrayLike, sigma2: ArrayLike
                         ) -> tuple[Real, ...]:
    """(k1, m, K1, K2, σ1, σ2) of the slow flow broadcast over σ1, σ2 (for j2 = j4 = 0).

    The coefficients come from :func:`gyro_ident.model.coefficients.slow_flow_coefficients`.
    """
    s1b, s2b = (np.array(x, dtype=np.float64) for x in
                np.broadcast_arrays(np.asarray(sigma1, dtype=float),
                                    np.asarray(sigma2, dtype=float)))
    co = slow_flow_coefficients(prm, sigma2=s2b)  # (50)-(53)
    k1, m, kk1, kk2 = (np.array(np.broadcast_to(np.asarray(c, dtype=np.float64), s1b.shape))
                       for c in co)
    return k1, m, kk1, kk2, s1b, s2b


def a2_bound(prm: GyroParams, k1: Real, m: Real) -> Real:
    """Upper bound of a2 on any steady state (energy balance), j2 = j4 = 0.

    With λ = k1/m > 0, Re(Ā1 F1) + λ Re(Ā2 F2) = 0 gives c1 a1² + λ c2 a2² = −f0 Re A1
    ≤ f0 a1, hence a2 ≤ f0 / (2 sqrt(λ c1 c2)). Otherwise a generous 1 rad.
    """
    lam = k1 / m
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = abs(prm.f0) / (2.0 * np.sqrt(lam * prm.c1 * prm.c2))
    ok = (lam > 0.0) & np.isfinite(bound) & (bound > 0.0)
    return np.where(ok, bound * 1.05, 1.0)


def _h_of_a2(a2: Real, prm: GyroParams, co: tuple[Real, ...]
             ) -> tuple[NDArray[Any], NDArray[Any]]:
    """z(a2) = A1/A2 and h(a2) = f0/(2 A2) (broadcast), j2 = j4 = 0, ωz ≠ 0."""
    k1, m, kk1, kk2, s1, s2 = co
    g = s2 + kk2 - s1 - 0.375 * prm.alpha2 * a2**2  # (61), (63): plate detuning
    z = (0.5 * prm.c2 - 1j * g) / m  # A1 = z A2 from (61)+(63)
    a1sq = (z.real**2 + z.imag**2) * a2**2  # (74)/(80): a1² = a2²(16c2² + (8g)²)/(4(σ2−2)²ωz²)
    h = -k1 + z * (-0.5 * prm.c1 + 1j * (kk1 - s1 - 0.375 * prm.alpha1 * a1sq))  # (60)+(62)
    return z, h


def _q_grid(x: Real, prm: GyroParams, co: tuple[Real, ...]) -> Real:
    """Q = 2 a2 |h| / f0 − 1 on a grid of x = ln a2 (rows: parameter points)."""
    a2 = np.exp(x)
    _, h = _h_of_a2(a2, prm, co)
    out: Real = 2.0 * a2 * np.abs(h) / abs(prm.f0) - 1.0
    return out


def q_function(prm: GyroParams, s1: float, s2: float) -> Callable[[float], float]:
    """Fast scalar Q(ln a2) at one parameter point (pure Python complex arithmetic)."""
    k1, m, kk1, kk2 = (float(c) for c in slow_flow_coefficients(prm, sigma2=s2))  # (50)-(53)
    c1h, c2h, al1, al2, f0 = 0.5 * prm.c1, 0.5 * prm.c2, prm.alpha1, prm.alpha2, abs(prm.f0)

    def q(x: float) -> float:
        a2 = math.exp(x)
        g = s2 + kk2 - s1 - 0.375 * al2 * a2 * a2
        z = complex(c2h, -g) / m
        a1sq = (z.real * z.real + z.imag * z.imag) * a2 * a2
        h = -k1 + z * complex(-c1h, kk1 - s1 - 0.375 * al1 * a1sq)
        return 2.0 * a2 * abs(h) / f0 - 1.0

    return q


def _roots_from_grid(x: Real, qv: Real, q: Callable[[float], float]) -> list[float]:
    """All roots of q on the grid x (values qv): brackets + hidden pairs near extrema."""
    roots: list[float] = []
    sgn = np.signbit(qv)
    for k in np.nonzero(sgn[:-1] != sgn[1:])[0]:
        roots.append(brentq(q, x[k], x[k + 1], xtol=1e-14, rtol=1e-13))
    # interior extrema that do not cross zero on the grid but might between grid points
    dq = np.diff(qv)
    ext = np.nonzero(np.signbit(dq[:-1]) != np.signbit(dq[1:]))[0] + 1
    for i in ext:
        if sgn[i - 1] != sgn[i] or sgn[i] != sgn[i + 1]:
            continue
        is_max = dq[i - 1] > 0.0
        if is_max != bool(sgn[i]):  # max above 0 or min below 0: no hidden crossing
            continue
        scale = max(abs(dq[i - 1]), abs(dq[i]))
        if abs(qv[i]) > 2.0 * scale:
            continue
        sign = -1.0 if is_max else 1.0
        res = minimize_scalar(lambda t, sg=sign: sg * q(t), bounds=(x[i - 1], x[i + 1]),
                              method="bounded", options={"xatol": 1e-13})
        xe = float(res.x)
        if sign * q(xe) < 0.0:  # the extremum crosses zero: a pair of roots
            roots.append(brentq(q, x[i - 1], xe, xtol=1e-14, rtol=1e-13))
            roots.append(brentq(q, xe, x[i + 1], xtol=1e-14, rtol=1e-13))
    return sorted(roots)


def scan_q(prm: GyroParams, co: tuple[Real, ...]) -> tuple[Real, Real]:
    """Log-a2 grid per parameter point and Q on it (rows extended where Q(lowest) > 0)."""
    k1, m = co[0], co[1]
    top = np.log(a2_bound(prm, k1, m))
    n = int(_DECADES * _PER_DECADE) + 1
    offs = np.linspace(-_DECADES * math.log(10.0), 0.0, n)
    x = top[..., None] + offs
    cb = tuple(c[..., None] for c in co)
    qv = _q_grid(x, prm, cb)
    for _ in range(5):  # Q(0+) = −1: extend downwards while a lowest grid point is ≥ 0
        if not np.any(qv[..., 0] >= 0.0):
            break
        lower = x[..., :1] + offs[:-1]
        x = np.concatenate([lower, x], axis=-1)
        qv = np.concatenate([_q_grid(lower, prm, cb), qv], axis=-1)
    return x, qv


def solve_reduced(prm: GyroParams, s1: Real, s2: Real) -> list[list[tuple[complex, complex]]]:
    """All (A1, A2) at each (σ1, σ2) pair, j2 = j4 = 0 and ωz ≠ 0."""
    co = reduced_coefficients(prm, s1, s2)
    x, qv = scan_q(prm, co)
    out: list[list[tuple[complex, complex]]] = []
    for i in range(x.shape[0]):
        q = q_function(prm, float(co[4][i]), float(co[5][i]))
        states = []
        for xr in _roots_from_grid(x[i], qv[i], q):
            a2 = np.array([math.exp(xr)])
            z, h = _h_of_a2(a2, prm, tuple(c[i:i + 1] for c in co))
            a2c = complex(prm.f0 / (2.0 * h[0]))  # A2 h = f0/2, from (60)+(62)
            states.append((complex(z[0] * a2c), a2c))
        out.append(states)
    return out


def solve_duffing(prm: GyroParams, s1: float) -> list[tuple[complex, complex]]:
    """ωz = 0, j2 = j4 = 0: a2 = 0 and the gimbal Duffing relation (86)."""
    states: list[tuple[complex, complex]] = []
    for a1 in duffing_86_solve(prm.replace(sigma1=s1)):  # (86)
        den = complex(-0.5 * prm.c1, -s1 - 0.375 * prm.alpha1 * a1**2)
        a1c = (prm.f0 / 2.0) / den  # (60), (62) with a2 = 0
        states.append((a1c, 0j))
    return states


# --------------------------------------------------------------------------- general j
def _newton(prm: GyroParams, a1c: complex, a2c: complex, maxit: int = 60
            ) -> tuple[complex, complex] | None:
    y = np.array([a1c.real, a1c.imag, a2c.real, a2c.imag])
    scale = max(abs(a1c), abs(a2c), 1e-12)
    for _ in range(maxit):
        f1, f2 = autonomous_rhs(y[0] + 1j * y[1], y[2] + 1j * y[3], prm)
        f = np.array([f1.real, f1.imag, f2.real, f2.imag])
        jac = autonomous_jacobian(complex(y[0], y[1]), complex(y[2], y[3]), prm)
        try:
            step = np.linalg.solve(jac, -f)
        except np.linalg.LinAlgError:
            return None
        lim = 0.5 * max(float(np.linalg.norm(y)), scale)
        nrm = float(np.linalg.norm(step))
        if nrm > lim:
            step *= lim / nrm
        y = y + step
        if nrm <= 1e-13 * max(float(np.linalg.norm(y)), 1e-300):
            break
    f1, f2 = autonomous_rhs(y[0] + 1j * y[1], y[2] + 1j * y[3], prm)
    ref = abs(prm.f0) + 1e-300
    if abs(complex(f1)) + abs(complex(f2)) > 1e-9 * ref or not np.all(np.isfinite(y)):
        return None
    return complex(y[0], y[1]), complex(y[2], y[3])


def _dedup(states: Iterable[tuple[complex, complex]]) -> list[tuple[complex, complex]]:
    out: list[tuple[complex, complex]] = []
    for s in states:
        n = abs(s[0]) + abs(s[1])
        if all(abs(s[0] - t[0]) + abs(s[1] - t[1]) > 1e-6 * max(n, 1e-300) for t in out):
            out.append(s)
    return out


def solve_general(prm: GyroParams, extra_seeds: Sequence[tuple[complex, complex]] = ()
                   ) -> list[tuple[complex, complex]]:
    """Multi-start Newton for general j2, j4 (homotopy from j2 = j4 = 0 plus a grid)."""
    seeds: list[tuple[complex, complex]] = list(extra_seeds)
    base = prm.replace(j2=0.0, j4=0.0)
    tracked = solve_point_reduced(base)
    steps = 8
    for s in tracked:  # homotopy (j2, j4) = t·(j2, j4), t: 0 → 1
        cur: tuple[complex, complex] | None = s
        for k in range(1, steps + 1):
            t = k / steps
            if cur is None:
                break
            cur = _newton(prm.replace(j2=t * prm.j2, j4=t * prm.j4), cur[0], cur[1])
        if cur is not None:
            seeds.append(cur)
    amp1 = abs(prm.f0) / max(prm.c1, 1e-300)
    for r1 in (1e-3, 1e-2, 0.1, 0.5, 1.0):
        for ph1 in np.linspace(0.0, 2.0 * np.pi, 6, endpoint=False):
            for ratio in (0.1, 1.0, 10.0):
                for dph in (0.0, np.pi / 2, np.pi, 3 * np.pi / 2):
                    a1c = r1 * amp1 * cmath.exp(-1j * ph1)
                    seeds.append((a1c, ratio * a1c * cmath.exp(-1j * dph)))
    found = []
    for s in seeds:
        r = _newton(prm, s[0], s[1])
        if r is not None:
            found.append(r)
    return _dedup(found)


def solve_point_reduced(prm: GyroParams) -> list[tuple[complex, complex]]:
    if prm.omega_z == 0.0:
        return solve_duffing(prm, prm.sigma1)
    return solve_reduced(prm, np.array([prm.sigma1]), np.array([prm.sigma2]))[0]


def solve_point(prm: GyroParams) -> list[tuple[complex, complex]]:
    if reducible(prm):
        return solve_point_reduced(prm)
    return solve_general(prm)


# --------------------------------------------------------------------------- public API
def steady_states(prm: GyroParams) -> list[SteadyState]:
    """All steady states at ``prm`` (σ1, σ2 as given), sorted by a2 then a1."""
    found = [classify(a, b, prm) for a, b in solve_point(prm)]
    return sorted(found, key=lambda s: (s.a2, s.a1))


def steady_state_at(prm: GyroParams) -> list[SteadyState]:
    """The stable steady state(s) at ``prm.sigma1`` (and ``prm.sigma2``).

    Raises
    ------
    ConvergenceError
        If no stable steady state exists (e.g. all unstable: no settled response).
    """
    stable = [s for s in steady_states(prm) if s.stable]
    if not stable:
        raise ConvergenceError("no stable steady state at these parameters")
    return stable
