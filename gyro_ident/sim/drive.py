"""Drive electronics: the paper's open-loop drive, or a PLL + AGC loop (E7).

Symbols (dimensionless, τ = ω1 t)
---------------------------------
==========  ==============================================================
θ(τ)        drive phase; the force on (10) is f sin θ, θ̇ = p_b over a block
p_b, f_b    drive frequency and amplitude (the AGC effort) over block b
I, Q        lock-in sums (2/N) Σ w_k φ_k sin θ_k, (2/N) Σ w_k φ_k cos θ_k over a block,
            w_k = 1 − cos(2π (k + ½)/N) (Hann, mean 1): φ ≈ I sin θ + Q cos θ
e           phase error atan2(I, −Q): zero at resonance, where the displacement lags
            the force by π/2 (φ ≈ −a1 cos θ, Ψ1 = π in (59))
μ1          gimbal amplitude rate c1/2 + Re(k1 m/(c2/2 − iν)) (the plate's Coriolis
            loading included), ν = σ2 + K2 − σ1
T_c         control period, a whole number of drive periods, ≈ 0.05/μ1
==========  ==============================================================

Control laws, once per block (E7)::

    p_{b+1} = p_b + g_p μ1² T_c e           (PLL, integral; g_p = 0.2: well damped)
    f_{b+1} = f_b + 2 g_a μ1² T_c (a* − a)  (AGC, integral; g_a = 0.2), a = √(I² + Q²)

Linearised about resonance the phase obeys ė = Δ − μ1 e and the amplitude
ȧ = μ1 (f/(2μ1) − a): each loop is s² + μ1 s + g μ1² = 0, damped for g < 1/4. In the
steady state e = 0 (the drive sits on the gimbal's actual resonance, Duffing shift
included) and a = a*, so f = 2 μ1 a*: the effort measures the damping (E11).

The controller sees the drive pick-off (noise included). Its phase detector is
windowed, as a real PLL's loop filter rejects the 2p ripple of the mixing products: with
plain block sums, a block that is no longer a whole number of drive periods (the PLL
has moved p) left a ripple in e that made the drive frequency jitter (2.4e−8 per chunk,
noise-free), and the jitter's skirt reached a pilot tone 3 c2 away (1.3e−8 of the drive
phasor in its bin; 1.2e−11 with the window). Blocks start at global sample
indices that are multiples of the block length; its sums run sample by sample, so
chunking never changes the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.arrays import Real
from gyro_ident.model.coefficients import loaded_gimbal_rate
from gyro_ident.params import GyroParams
from gyro_ident.sim.inputs import DriveSegment

__all__ = ["DriveConfig", "DriveController", "DriveState", "gimbal_rate", "resonant_amplitude"]



class DriveConfig(BaseModel):
    """Drive electronics settings."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    mode: Literal["open-loop", "pll-agc"] = "open-loop"
    amplitude_setpoint: float | None = Field(
        default=None, gt=0.0, description="a1 set point of the AGC, rad (default: the nominal "
                                  "resonant amplitude f0/(2 μ1))")
    control_periods: int | None = Field(
        default=None, ge=1, le=100000,
        description="drive periods per control update (default ≈ 0.05/μ1)")
    pll_gain: float = Field(default=0.2, gt=0.0, lt=0.25, description="g_p of (E7)")
    agc_gain: float = Field(default=0.2, gt=0.0, lt=0.25, description="g_a of (E7)")
    max_effort_ratio: float = Field(default=100.0, gt=1.0, description="f ≤ ratio × f0")


def gimbal_rate(prm: GyroParams) -> float:
    """μ1 of the nominal device (:func:`gyro_ident.model.coefficients.loaded_gimbal_rate`)."""
    return loaded_gimbal_rate(prm)


def resonant_amplitude(prm: GyroParams) -> float:
    """a1 at resonance of the nominal device: f0/(2 μ1)."""
    mu = gimbal_rate(prm)
    return abs(prm.f0) / (2.0 * mu) if mu > 0 else abs(prm.f0) / max(prm.c1, 1e-300)


@dataclass(frozen=True)
class DriveState:
    """Controller state: the current block's drive and its running lock-in sums."""

    block_start: int
    freq: float
    amp: float
    phase0: float  # θ at block_start
    acc_i: float = 0.0
    acc_q: float = 0.0


@njit(cache=True, nogil=True)
def _lockin(acc_i: float, acc_q: float, x: Real, phase0: float, freq: float, kb: int, k0: int,
            dt: float, nblock: int) -> tuple[float, float]:  # pragma: no cover - compiled
    for m in range(x.shape[0]):
        pos = k0 + m - kb
        th = phase0 + freq * (pos * dt)
        w = 1.0 - math.cos(2.0 * math.pi * (pos + 0.5) / nblock)  # Hann, mean 1
        acc_i += w * x[m] * math.sin(th)
        acc_q += w * x[m] * math.cos(th)
    return acc_i, acc_q


class DriveController:
    """PLL + AGC of (E7) for one gyroscope (see the module docstring).

    Parameters
    ----------
    config : DriveConfig
        Settings (``mode`` must be ``"pll-agc"``).
    params : GyroParams
        The nominal device (sets μ1, the default set point and the start frequency).
    dt_tau : float
        Sample interval Δτ.
    multiple : int
        The block length is rounded up to a multiple of this (the msm slow step).
    """

    def __init__(self, config: DriveConfig, params: GyroParams, dt_tau: float,
                 multiple: int = 1) -> None:
        self.config = config
        self.params = params
        self.dt_tau = float(dt_tau)
        self.mu1 = max(gimbal_rate(params), 1e-12)
        period = 2.0 * math.pi / params.p
        periods = config.control_periods or max(1, round(0.05 / self.mu1 / period))
        n = max(1, round(periods * period / self.dt_tau))
        self.block = multiple * max(1, -(-n // multiple))
        self.tc = self.block * self.dt_tau
        self.setpoint = config.amplitude_setpoint or resonant_amplitude(params)
        self.max_effort = config.max_effort_ratio * max(abs(params.f0), 1e-300)

    def initial_state(self) -> DriveState:
        """Block 0 at the nominal frequency and amplitude, θ(0) = 0 (as the open loop)."""
        return DriveState(0, self.params.p, self.params.f0, 0.0)

    def segment(self, state: DriveState) -> DriveSegment:
        """The drive over the current block."""
        return DriveSegment(state.freq, state.amp, state.phase0, state.block_start)

    def remaining(self, state: DriveState, k: int) -> int:
        """Samples from index ``k`` to the end of the current block."""
        return state.block_start + self.block - k

    def step(self, state: DriveState, k: int, drive_samples: Real) -> DriveState:
        """Accumulate the pick-off samples from index ``k``; close the block at its end."""
        acc_i, acc_q = _lockin(state.acc_i, state.acc_q,
                               np.ascontiguousarray(drive_samples, dtype=np.float64),
                               state.phase0, state.freq, state.block_start, k, self.dt_tau,
                               self.block)
        end = k + drive_samples.shape[0]
        if end < state.block_start + self.block:
            return DriveState(state.block_start, state.freq, state.amp, state.phase0,
                              acc_i, acc_q)
        cfg, mu, tc = self.config, self.mu1, self.tc
        ii = 2.0 * acc_i / self.block
        qq = 2.0 * acc_q / self.block
        err = math.atan2(ii, -qq)  # (E7): zero at resonance
        a = math.hypot(ii, qq)
        freq = state.freq + cfg.pll_gain * mu * mu * tc * err  # (E7) PLL
        amp = state.amp + 2.0 * cfg.agc_gain * mu * mu * tc * (self.setpoint - a)  # (E7) AGC
        amp = min(max(amp, 0.0), self.max_effort)
        phase = math.fmod(state.phase0 + state.freq * (self.block * self.dt_tau), 2.0 * math.pi)
        return DriveState(state.block_start + self.block, freq, amp, phase)
