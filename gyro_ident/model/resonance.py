"""Resonance curves: every steady state (60)-(63) along a sweep of one parameter.

Symbols
-------
==========  ================================================================
a1, a2      steady amplitudes of gimbal and plate (60)-(63)
Ψ1, Ψ2      modified phases (59)
σ1, σ2      detunings (26): the usual sweep variables (Figs. 5, 7-11, 14)
==========  ================================================================

The states at each sweep value come from :mod:`gyro_ident.model.steady_solve` (for
j2 = j4 = 0 and a σ1/σ2 sweep, vectorised in blocks of 256 values); their stability from
the Jacobian of the autonomous slow flow.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.model.steady_solve import classify, reducible, solve_point, solve_reduced
from gyro_ident.params import GyroParams

__all__ = ["ResonanceCurve", "resonance_curve", "resonance_curve_sigma2", "sweep"]



@dataclass(frozen=True)
class ResonanceCurve:
    """All steady states along a sweep of one parameter.

    Point arrays are flat (one entry per steady state); ``index`` maps each point to its
    sweep value ``values[index]``. ``n_states[i]`` is the number of states at
    ``values[i]``.
    """

    param: str
    values: Real
    index: NDArray[np.int64]
    a1: Real
    a2: Real
    psi1: Real
    psi2: Real
    stable: NDArray[np.bool_]
    max_real_eig: Real
    n_states: NDArray[np.int64]

    @property
    def value(self) -> Real:
        """Sweep value of each point."""
        return self.values[self.index]

    @property
    def multivalued(self) -> bool:
        """True if some sweep value has more than one steady state (the curve folds)."""
        return bool(np.any(self.n_states > 1))

    def branches(self, max_jump: float = 0.5) -> list[NDArray[np.int64]]:
        """Split the points into continuous branches (point indices, in sweep order).

        Points at consecutive sweep values are linked greedily to the nearest end of an
        active branch, distance |Δ ln a1| + |Δ ln a2|, if below ``max_jump``; unmatched
        points start a new branch.
        """
        la1 = np.log(np.maximum(self.a1, 1e-300))
        la2 = np.log(np.maximum(self.a2, 1e-300))
        order = np.argsort(self.index, kind="stable")
        groups: dict[int, list[int]] = {}
        for p in order:
            groups.setdefault(int(self.index[p]), []).append(int(p))
        done: list[list[int]] = []
        active: list[list[int]] = []
        for i in range(self.values.size):
            pts = groups.get(i, [])
            free = set(pts)
            nxt: list[list[int]] = []

            def ahead(b: list[int], v: NDArray[np.float64]) -> float:
                # linear extrapolation from the last two points of the branch
                return float(2.0 * v[b[-1]] - v[b[-2]]) if len(b) > 1 else float(v[b[-1]])

            pairs = sorted(
                (abs(ahead(b, la1) - la1[p]) + abs(ahead(b, la2) - la2[p]), bi, p)
                for bi, b in enumerate(active) for p in pts
            )
            used: set[int] = set()
            for dist, bi, p in pairs:
                if dist > max_jump or bi in used or p not in free:
                    continue
                used.add(bi)
                free.discard(p)
                active[bi].append(p)
                nxt.append(active[bi])
            done.extend(b for bi, b in enumerate(active) if bi not in used)
            nxt.extend([p] for p in sorted(free, key=lambda q: la2[q]))
            active = nxt
        done.extend(active)
        return [np.asarray(b, dtype=np.int64) for b in done]


def _assemble(param: str, values: Real, prms: Sequence[GyroParams],
              per_point: Sequence[Sequence[tuple[complex, complex]]]) -> ResonanceCurve:
    idx, a1, a2, p1, p2, st, mre, n = [], [], [], [], [], [], [], []
    for i, (prm, states) in enumerate(zip(prms, per_point, strict=True)):
        n.append(len(states))
        for a1c, a2c in states:
            s = classify(a1c, a2c, prm)
            idx.append(i)
            a1.append(s.a1)
            a2.append(s.a2)
            p1.append(s.psi1)
            p2.append(s.psi2)
            st.append(s.stable)
            mre.append(s.max_real_eig)
    return ResonanceCurve(
        param=param, values=values, index=np.asarray(idx, dtype=np.int64),
        a1=np.asarray(a1, dtype=float), a2=np.asarray(a2, dtype=float),
        psi1=np.asarray(p1, dtype=float), psi2=np.asarray(p2, dtype=float),
        stable=np.asarray(st, dtype=bool), max_real_eig=np.asarray(mre, dtype=float),
        n_states=np.asarray(n, dtype=np.int64),
    )


def _iter_progress(it: Iterable[int], total: int, progress: bool, desc: str) -> Iterable[int]:
    if not progress:
        return it
    from tqdm import tqdm

    wrapped: Iterable[int] = tqdm(it, total=total, desc=desc, leave=False)
    return wrapped


def _solve_states(prm: GyroParams, param: str, values: Real,
                  progress: bool) -> tuple[list[GyroParams], list[list[tuple[complex, complex]]]]:
    """Solve at each sweep value (vectorised for σ1/σ2 sweeps when j2 = j4 = 0)."""
    prms = [prm.replace(**{param: float(v)}) for v in values]
    if reducible(prm) and param in ("sigma1", "sigma2") and prm.omega_z != 0.0:
        chunk = 256
        out: list[list[tuple[complex, complex]]] = []
        for start in _iter_progress(range(0, values.size, chunk),
                                    -(-values.size // chunk), progress, f"{param} sweep"):
            v = values[start:start + chunk]
            s1 = v if param == "sigma1" else np.full_like(v, prm.sigma1)
            s2 = v if param == "sigma2" else np.full_like(v, prm.sigma2)
            out.extend(solve_reduced(prm, s1, s2))
        return prms, out
    res = [solve_point(prms[i])
           for i in _iter_progress(range(len(prms)), len(prms), progress, f"{param} sweep")]
    return prms, res


def sweep(prm: GyroParams, param: str, values: ArrayLike, progress: bool = False
          ) -> ResonanceCurve:
    """All steady states while ``param`` (a :class:`GyroParams` field) takes ``values``.

    Raises
    ------
    ParameterError
        If ``param`` is not a field of :class:`GyroParams`.
    """
    if param not in GyroParams.model_fields:
        raise ParameterError(f"cannot sweep {param!r}: not a parameter name")
    vals = np.asarray(values, dtype=float).ravel()
    prms, per = _solve_states(prm, param, vals, progress)
    return _assemble(param, vals, prms, per)


def resonance_curve(prm: GyroParams, sigma1_values: ArrayLike, progress: bool = False
                    ) -> ResonanceCurve:
    """All steady-state branches (a1, a2, Ψ1, Ψ2, stability) at each σ1."""
    return sweep(prm, "sigma1", sigma1_values, progress)


def resonance_curve_sigma2(prm: GyroParams, sigma2_values: ArrayLike,
                           progress: bool = False) -> ResonanceCurve:
    """All steady states versus σ2 at fixed σ1 (Fig. 14)."""
    return sweep(prm, "sigma2", sigma2_values, progress)
