"""Per-run inputs of the engines beyond ωz and σ2: temperature-driven parameters, the drive
segment of a closed-loop drive, and the Brownian force densities.

Symbols and units (all dimensionless, τ = ω1 t)
-----------------------------------------------
==========  ==============================================================
c1, c2      damping in force for each sample ((10), (11); drift with temperature)
ε1          drive-mode detuning: the stiffness term of (10) becomes (1 + ε1)² φ (E1)
p_b, f_b    drive frequency and amplitude over one drive segment (PLL/AGC, (E7))
θ_b         drive phase at sample k_b: the force is f_b sin θ(τ),
            θ(τ) = θ_b + p_b (τ − τ_b), τ_b = k_b Δτ
D1, D2      Brownian force densities, ⟨ξi(τ) ξi(τ')⟩ = 2 Di δ(τ − τ') (E5)
==========  ==============================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError

__all__ = ["DriveSegment", "EngineInputs"]



@dataclass(frozen=True)
class DriveSegment:
    """A drive of constant frequency and amplitude with a given starting phase."""

    freq: float
    amp: float
    phase0: float
    k_start: int = 0  # the global sample index at which the phase is phase0


@dataclass(frozen=True)
class EngineInputs:
    """Optional per-sample inputs of :meth:`FullEngine.run` / :meth:`MsmEngine.run`.

    ``None`` everywhere is the paper's device: constant c1, c2 of the parameters, ε1 = 0,
    the open-loop drive f0 sin(pτ), no Brownian forces.
    """

    c1: Real | None = None
    c2: Real | None = None
    eps1: Real | None = None
    drive: DriveSegment | None = None
    brownian_d: Real | None = field(default=None, repr=False)  # (n, 2): D1, D2 per sample
    rng: np.random.Generator | None = field(default=None, repr=False)

    def per_sample(self, name: str, n: int, default: float) -> Real:
        """The array ``name`` checked to have ``n`` values, or ``default`` repeated.

        Raises
        ------
        ParameterError
            If the array has another shape.
        """
        arr = getattr(self, name)
        if arr is None:
            return np.full(n, default, dtype=np.float64)
        out = np.ascontiguousarray(arr, dtype=np.float64)
        if out.shape != (n,):
            raise ParameterError(f"{name} must have one value per sample ({n}), "
                                 f"got {out.shape}")
        return out

    def damping_and_detuning(self, n: int, c1: float, c2: float) -> tuple[Real, Real, Real]:
        """(c1, c2, ε1) per sample, the constants ``c1``, ``c2`` and 0 where not given."""
        return (self.per_sample("c1", n, c1), self.per_sample("c2", n, c2),
                self.per_sample("eps1", n, 0.0))

    def densities(self, n: int) -> tuple[Real, np.random.Generator] | None:
        """The checked (n, 2) Brownian densities and their generator, None when off.

        Raises
        ------
        ParameterError
            On a wrong shape, a negative density or a missing generator.
        """
        if self.brownian_d is None:
            return None
        if self.rng is None:
            raise ParameterError("Brownian forces need a random generator")
        dens = np.ascontiguousarray(self.brownian_d, dtype=np.float64)
        if dens.shape != (n, 2) or not np.all(dens >= 0.0):
            raise ParameterError(f"brownian_d must be (n, 2) densities >= 0, got {dens.shape}")
        return dens, self.rng


NO_INPUTS = EngineInputs()
