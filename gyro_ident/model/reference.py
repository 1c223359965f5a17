"""Reference integration of the equations of motion (10)-(12).

A tight-tolerance scipy ``solve_ivp`` (DOP853) with a Python right-hand side: slow but
trustworthy. The simulator's fast engine is checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from gyro_ident.errors import ConvergenceError
from gyro_ident.model.equations import rhs
from gyro_ident.params import GyroParams

__all__ = ["FullSolution", "integrate_full"]


@dataclass(frozen=True)
class FullSolution:
    """Samples of the motion of (10)-(11) at the requested times."""

    tau: NDArray[np.float64]
    phi: NDArray[np.float64]
    dphi: NDArray[np.float64]
    theta: NDArray[np.float64]
    dtheta: NDArray[np.float64]


def integrate_full(
    prm: GyroParams,
    tau_eval: ArrayLike,
    y0: ArrayLike | None = None,
    rtol: float = 1e-12,
    atol: float = 1e-15,
    method: str = "DOP853",
) -> FullSolution:
    """Integrate (10)-(11) from ``y0`` (default: the state compatible with (54)).

    Parameters
    ----------
    prm : GyroParams
        Parameters (constant ωz).
    tau_eval : array_like
        Increasing output times, starting at or after 0.
    y0 : array_like, optional
        Initial state [φ, φ̇, ϑ, ϑ̇] (12). Defaults to
        :func:`gyro_ident.model.slow_flow.msm_initial_state`.
    rtol, atol : float
        Tolerances of the integrator.
    method : str
        A ``solve_ivp`` method.

    Raises
    ------
    ConvergenceError
        If the integrator fails.
    """
    from gyro_ident.model.slow_flow import msm_initial_state

    tau_eval = np.asarray(tau_eval, dtype=float)
    start = msm_initial_state(prm) if y0 is None else np.asarray(y0, dtype=float)
    sol = solve_ivp(
        rhs, (0.0, float(tau_eval[-1])), start, method=method, t_eval=tau_eval,
        rtol=rtol, atol=atol, args=(prm,),
    )
    if not sol.success:
        raise ConvergenceError(f"integration of (10)-(11) failed: {sol.message}")
    return FullSolution(tau_eval, sol.y[0], sol.y[1], sol.y[2], sol.y[3])
