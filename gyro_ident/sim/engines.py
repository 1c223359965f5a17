"""The simulator's two engines behind one small interface.

``full`` (:class:`~gyro_ident.sim.engine_full.FullEngine`) integrates the equations of motion
(10)-(11); ``msm`` (:class:`~gyro_ident.sim.engine_msm.MsmEngine`) integrates the slow flow
(50)-(53) and reconstructs (55)-(56). Both::

    state = engine.initial_state()
    state, phi, theta = engine.run(state, n, omega_z, sigma2, inputs=None)

with ``omega_z`` and ``sigma2`` one value per sample, samples at τ_k = k·Δτ for the global
sample index k kept in the state, and results independent of how a run is chunked.
``inputs`` (:class:`~gyro_ident.sim.inputs.EngineInputs`) carries the device-error inputs of
docs/device-errors.md: c1, c2, ε1 per sample, a closed-loop drive segment, Brownian forces.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from gyro_ident.params import GyroParams
from gyro_ident.sim.engine_full import FullEngine, FullState
from gyro_ident.sim.engine_msm import MsmEngine, MsmState, msm_validity_reasons
from gyro_ident.sim.inputs import EngineInputs

__all__ = [
    "Engine",
    "EngineProtocol",
    "FullEngine",
    "FullState",
    "MsmEngine",
    "MsmState",
    "make_engine",
    "msm_validity_reasons",
]

Engine = FullEngine | MsmEngine


class EngineProtocol(Protocol):
    """What the simulation needs from an engine."""

    name: str
    dt_tau: float

    def initial_state(self) -> Any:
        """State at sample 0."""

    def run(
        self, state: Any, n: int, omega_z: NDArray[np.float64], sigma2: NDArray[np.float64],
        inputs: EngineInputs | None = None,
    ) -> tuple[Any, NDArray[np.float64], NDArray[np.float64]]:
        """Advance ``n`` samples."""


def make_engine(
    kind: Literal["full", "msm"],
    params: GyroParams,
    dt_tau: float,
    substeps: int | None = None,
    msm_step_tau: float | None = None,
    pilot: tuple[float, float, float] | None = None,
) -> EngineProtocol:
    """Build the engine ``kind`` for sample interval ``dt_tau`` (``pilot`` = (fp, pp, ψp))."""
    if kind == "full":
        return FullEngine(params, dt_tau, substeps=substeps, pilot=pilot)
    return MsmEngine(params, dt_tau, step_tau=msm_step_tau, pilot=pilot)
