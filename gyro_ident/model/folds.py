"""Fold analysis: coexisting steady states, fold margin, critical damping (SET3).

Symbols
-------
==========  ================================================================
Q           scalar steady-state function of :mod:`gyro_ident.model.steady_solve`
            (Q(0) = −1, Q(∞) = +∞; a steady state where Q(a2) = 0)
margin      min(Q_max, −Q_min) over a consecutive (local max, local min) pair of Q:
            > 0 iff three steady states coexist
c           common damping c1 = c2 of :func:`critical_damping`
==========  ================================================================
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize_scalar

from gyro_ident.arrays import Real
from gyro_ident.errors import ConvergenceError, ParameterError
from gyro_ident.model import resonance
from gyro_ident.model.steady_solve import (
    a2_bound,
    q_function,
    reduced_coefficients,
    reducible,
    scan_q,
    steady_states,
)
from gyro_ident.params import GyroParams

__all__ = ["FoldInfo", "critical_damping", "fold_margin", "is_multivalued", "resonance_zone"]

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class FoldInfo:
    """Multi-valuedness around an operating point.

    ``n_states`` counts the coexisting steady states at the operating point
    (``n_stable`` of them stable); ``folds`` is True when the curve is multi-valued
    anywhere in the examined span; ``fold_values`` approximates the sweep values where
    the number of states changes (saddle-node folds).
    """

    sweep: str
    n_states: int
    n_stable: int
    folds: bool
    max_states: int
    fold_values: tuple[float, ...]


def is_multivalued(prm: GyroParams, sweep: Literal["sigma1", "sigma2"] = "sigma1",
                   span: float | None = None, n: int = 801) -> FoldInfo:
    """Number of coexisting steady states at the operating point, and folds nearby.

    Parameters
    ----------
    prm : GyroParams
        Operating point (its ``sigma1``/``sigma2`` is the centre of the sweep).
    sweep : {"sigma1", "sigma2"}
        Which detuning to sweep.
    span : float, optional
        Half-width of the examined interval; default 20·(c1 + c2 + |ωz|) plus the
        backbone shift ⅜ max(α)·a_max² of the operating state.
    n : int
        Number of sweep points.
    """
    if sweep not in ("sigma1", "sigma2"):
        raise ParameterError(f"sweep must be 'sigma1' or 'sigma2', got {sweep!r}")
    here = steady_states(prm)
    centre = getattr(prm, sweep)
    if span is None:
        amax = max((max(s.a1, s.a2) for s in here), default=0.0)
        span = 20.0 * (prm.c1 + prm.c2 + abs(prm.omega_z)) + 0.375 * max(
            abs(prm.alpha1), abs(prm.alpha2)) * amax**2 * 2.0
    vals = centre + np.linspace(-span, span, n)
    curve = resonance.sweep(prm, sweep, vals)
    ns = curve.n_states
    change = np.nonzero(np.diff(ns) != 0)[0]
    folds = tuple(float(0.5 * (vals[k] + vals[k + 1])) for k in change)
    return FoldInfo(sweep=sweep, n_states=len(here), n_stable=sum(s.stable for s in here),
                    folds=bool(np.any(ns > 1)) or len(here) > 1,
                    max_states=int(ns.max(initial=len(here))), fold_values=folds)


def _pair_margin(x: Real, qv: Real, q: Callable[[float], float]) -> float:
    """max over (local max, next local min) pairs of min(Q_max, −Q_min); −1 if none."""
    dq = np.diff(qv)
    ext = np.nonzero(np.signbit(dq[:-1]) != np.signbit(dq[1:]))[0] + 1
    best = -1.0
    vals: list[tuple[bool, float]] = []
    for i in ext:
        is_max = dq[i - 1] > 0.0
        sign = -1.0 if is_max else 1.0
        res = minimize_scalar(lambda t, sg=sign: sg * q(t), bounds=(x[i - 1], x[i + 1]),
                              method="bounded", options={"xatol": 1e-12})
        vals.append((is_max, q(float(res.x))))
    for (m1, v1), (m2, v2) in itertools.pairwise(vals):
        if m1 and not m2:
            best = max(best, min(v1, -v2))
    return best


def fold_margin(prm: GyroParams, sigma1_values: ArrayLike) -> float:
    """Largest fold margin over σ1: > 0 iff three steady states coexist somewhere.

    At each σ1 the margin is min(Q_max, −Q_min) over consecutive interior extrema of the
    scalar steady-state function Q(a2) (Q(0) = −1, Q(∞) = +∞); it is continuous in σ1,
    so its maximum over the grid is refined by a bounded scalar maximisation.
    Requires j2 = j4 = 0 and ωz ≠ 0.
    """
    if not reducible(prm) or prm.omega_z == 0.0:
        raise ParameterError("fold_margin needs j2 = j4 = 0 and omega_z != 0")
    s1 = np.asarray(sigma1_values, dtype=float).ravel()

    def margins(sig: Real) -> Real:
        c = reduced_coefficients(prm, sig, np.full_like(sig, prm.sigma2))
        xx, qq = scan_q(prm, c)
        dq = np.diff(qq, axis=1)
        out = np.full(sig.size, -1.0)
        for i in range(sig.size):
            e = np.nonzero(np.signbit(dq[i, :-1]) != np.signbit(dq[i, 1:]))[0]
            if e.size >= 2:
                q = q_function(prm, float(sig[i]), prm.sigma2)
                out[i] = _pair_margin(xx[i], qq[i], q)
        return out

    # the margin is continuous in σ1 but can peak sharply: zoom on the best candidates
    grid = s1
    vals = margins(grid)
    best = float(vals.max())
    for k in np.argsort(vals)[::-1][:3]:
        if vals[k] <= -1.0:
            break
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        for _ in range(4):
            sub = np.linspace(lo, hi, 21)
            mv = margins(sub)
            j = int(np.argmax(mv))
            best = max(best, float(mv[j]))
            lo, hi = sub[max(j - 1, 0)], sub[min(j + 1, sub.size - 1)]
    return best


def resonance_zone(prm: GyroParams, margin: float = 10.0) -> tuple[float, float]:
    """A σ1 interval holding the whole resonance (both peaks, backbone bend), j4 = 0.

    From the energy bound a ≤ f0/c and the backbone σ1 ≈ K − ⅜α a².
    """
    co = reduced_coefficients(prm, np.array([0.0]), np.array([prm.sigma2]))
    a2b = float(a2_bound(prm, co[0], co[1])[0]) if prm.omega_z != 0.0 else 0.0
    a1b = abs(prm.f0) / max(prm.c1, 1e-300)
    a1b = min(a1b, 1.0)
    shift1 = 0.375 * prm.alpha1 * a1b**2
    shift2 = 0.375 * prm.alpha2 * min(a2b, 1.0) ** 2
    centres = [float(co[2][0])]
    if prm.omega_z != 0.0:  # the plate takes part only through the Coriolis coupling
        centres.append(prm.sigma2 + float(co[3][0]))
    k_lo, k_hi = min(centres), max(centres)
    w = margin * (prm.c1 + prm.c2 + abs(prm.omega_z))
    lo = k_lo - max(shift1, shift2, 0.0) * 1.1 - w
    hi = k_hi + max(-shift1, -shift2, 0.0) * 1.1 + w
    return lo, hi


def critical_damping(prm: GyroParams, c_bracket: tuple[float, float] = (1e-7, 1e-3),
                     rtol: float = 1e-4, n_sigma1: int = 300) -> float:
    """Smallest c = c1 = c2 above which the σ1 resonance curve is single-valued.

    Bisection in log c on the sign of :func:`fold_margin` over the resonance zone
    (:func:`resonance_zone`). Paper, SET3: c = 0.000034.

    Raises
    ------
    ConvergenceError
        If the bracket does not enclose the transition.
    """
    def folded(c: float) -> bool:
        p = prm.replace(c1=c, c2=c)
        lo, hi = resonance_zone(p)
        return fold_margin(p, np.linspace(lo, hi, n_sigma1)) > 0.0

    lo, hi = c_bracket
    if not folded(lo) or folded(hi):
        raise ConvergenceError(f"critical damping not bracketed by {c_bracket}")
    while hi / lo - 1.0 > rtol:
        mid = math.sqrt(lo * hi)
        if folded(mid):
            lo = mid
        else:
            hi = mid
    log.debug("critical damping in [%g, %g]", lo, hi)
    return math.sqrt(lo * hi)
