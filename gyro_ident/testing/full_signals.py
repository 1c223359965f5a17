"""Signals of the full equations (10)-(11) for the dynamic-estimator tests and bench.

The compiled ``full`` engine of the simulator (fixed-step RK8, gyro_ident/sim/engine_full.py)
integrates (10)-(11) with ωz(τ) and σ2(τ) given per sample (zero-order hold); white
Gaussian pick-off noise of std ``noise`` per sample is added to φ and ϑ from a seeded
generator. The devices used are outside the paper's Case 3 (j1, j2, j4 ≠ 0, j3 ≠ 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.model.slow_flow import reconstruct
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.engine_full import FullEngine
from gyro_ident.testing.signals import steady_amplitudes

#: SET5 with inertia ratios outside Case 3 (gimbal inertia, anisotropic plate).
NON_CASE3 = {"j1": 0.05, "j2": 0.1, "j3": 0.9, "j4": 0.3}


def device(sigma2: float = 3e-4, **changes: float) -> GyroParams:
    """The simulated device: SET5 with :data:`NON_CASE3` and a sense detuning σ2."""
    return preset("SET5").replace(sigma2=sigma2, **{**NON_CASE3, **changes})


@dataclass(frozen=True)
class Signals:
    """Sampled φ, ϑ with the truth ωz(τ), σ2(τ) per sample."""

    prm: GyroParams
    dtau: float
    tau: Real
    phi: Real
    theta: Real
    omega_z: Real
    sigma2: Real

    def truth_at(self, tau: Real) -> Real:
        """ωz at the given τ (the held value of the sample interval containing it)."""
        idx = np.clip(np.floor(np.asarray(tau) / self.dtau).astype(int), 0, self.tau.size - 1)
        return self.omega_z[idx]


def full_signals(
    prm: GyroParams, tau_end: float, omega_z: Callable[[Real], Real],
    sigma2: Callable[[Real], Real] | None = None, noise: float = 2e-5, seed: int = 0,
    samples_per_period: int = 16, settled: bool = False,
) -> Signals:
    """Integrate (10)-(11) up to ``tau_end`` from the state (54) of ``prm`` (a start-up),
    or with ``settled`` from the slow flow's fixed point at the initial ωz, σ2 (polished by
    Newton, reconstructed with exact derivatives by (55)-(56)): only the small mismatch
    between the asymptotic and the true steady state is left to decay."""
    dtau = 2.0 * np.pi / prm.p / samples_per_period
    n = int(tau_end / dtau)
    tau: Real = dtau * np.arange(n, dtype=np.float64)
    wz: Real = np.asarray(omega_z(tau), dtype=np.float64) * np.ones(n)
    s2: Real = (np.full(n, prm.sigma2, dtype=np.float64) if sigma2 is None
                else np.asarray(sigma2(tau), dtype=np.float64))
    y0 = None
    if settled:
        start = prm.replace(omega_z=float(wz[0]), sigma2=float(s2[0]))
        a1c, a2c = steady_amplitudes(start)
        ph, dph, _, th, dth, _ = reconstruct(np.zeros(1), np.array([a1c]), np.array([a2c]),
                                             start, derivatives=True)
        y0 = np.array([ph[0], dph[0], th[0], dth[0]])
    eng = FullEngine(prm, dtau, y0=y0)
    _, phi, theta = eng.run(eng.initial_state(), n, wz, s2)
    rng = np.random.default_rng(seed)
    if noise > 0:
        phi = phi + noise * rng.standard_normal(n)
        theta = theta + noise * rng.standard_normal(n)
    return Signals(prm=prm, dtau=dtau, tau=tau, phi=phi, theta=theta, omega_z=wz, sigma2=s2)
