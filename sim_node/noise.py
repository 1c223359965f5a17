"""Sensor imperfections of the simulator: pick-off noise, ωz bias terms, ADC, σ2 drift.

Symbols and units
-----------------
"time unit" is the second when the parameters carry ``omega1_rad_s`` (physical time), else
the dimensionless τ; "rate unit" is rad/s or the dimensionless ωz accordingly.

=========================  ===========================================================
``drive_noise_density``    ρφ, white noise added to the φ samples, rad/√Hz (physical)
                           or rad/√(1/τ); ONE-SIDED density: sample std ρ·√(fs/2)
``sense_noise_density``    ρϑ, the same for the ϑ samples
``bias_instability``       B (IEEE 952): flicker rate noise with one-sided PSD
                           B²/(π f); Allan-deviation floor B·√(2 ln 2/π) ≈ 0.664 B
``rate_random_walk``       K (IEEE 952): ωz increments with variance K²·Δt; Allan
                           deviation K·√(T/3); rate unit per √(time unit)
``adc_bits``, ``adc_full_scale``
                           mid-tread quantiser, step q = 2·FS/2^bits, codes clipped to
                           [−2^(bits−1), 2^(bits−1) − 1]: outputs in [−FS, FS − q]
``sigma2_drift_per_s``     dσ2/dt (per second, physical time only)
``sigma2_drift_per_tau``   dσ2/dτ (dimensionless time)
=========================  ===========================================================

Bias-instability model. Flicker noise is approximated by a sum of independent first-order
Gauss-Markov processes x_i with correlation times T_i spaced log-uniformly, ``per_decade``
per decade, from ``bias_corr_time_min`` to ``bias_corr_time_max`` (ratio r between
neighbours), each of variance q² = B²·ln(r)/π, so that the summed one-sided PSD
Σ 4q²T_i/(1 + (2πfT_i)²) ≈ q²/(f ln r) = B²/(πf) between 1/(2πT_max) and 1/(2πT_min).
Every process is discretised exactly, x_{k+1} = e^{−Δt/T}x_k + q·√(1 − e^{−2Δt/T})·n_k, and
starts in its stationary distribution. The rate random walk starts at 0.

Streaming: :class:`NoiseState` holds every process's value for the next sample; each
process draws from its own :class:`numpy.random.Generator`, so chunk sizes never change the
noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "NoiseConfig",
    "NoiseState",
    "RateNoise",
    "quantise",
    "white_noise",
]

Real = NDArray[np.float64]


class NoiseConfig(BaseModel):
    """Noise and drift settings (see the module docstring for units). All default to off."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    drive_noise_density: float = Field(default=0.0, ge=0.0, description="white φ noise, one-sided")
    sense_noise_density: float = Field(default=0.0, ge=0.0, description="white ϑ noise, one-sided")
    bias_instability: float = Field(default=0.0, ge=0.0, description="IEEE 952 B on ωz")
    bias_corr_time_min: float | None = Field(
        default=None, gt=0.0, description="shortest Gauss-Markov time (default 0.01 s or 1e3 τ)")
    bias_corr_time_max: float | None = Field(
        default=None, gt=0.0, description="longest Gauss-Markov time (default 100 s or 1e7 τ)")
    bias_components_per_decade: int = Field(default=2, ge=1, le=10)
    rate_random_walk: float = Field(default=0.0, ge=0.0, description="IEEE 952 K on ωz")
    adc_bits: int | None = Field(default=None, ge=2, le=32, description="None: no quantisation")
    adc_full_scale: float | None = Field(default=None, gt=0.0, description="ADC full scale, rad")
    sigma2_drift_per_s: float = Field(default=0.0, description="dσ2/dt, physical time")
    sigma2_drift_per_tau: float = Field(default=0.0, description="dσ2/dτ, dimensionless time")

    @model_validator(mode="after")
    def _consistent(self) -> NoiseConfig:
        if self.adc_bits is not None and self.adc_full_scale is None:
            raise ValueError("adc_full_scale: required when adc_bits is given")
        if self.adc_full_scale is not None and self.adc_bits is None:
            raise ValueError("adc_bits: required when adc_full_scale is given")
        if self.sigma2_drift_per_s and self.sigma2_drift_per_tau:
            raise ValueError("give sigma2_drift_per_s or sigma2_drift_per_tau, not both")
        lo, hi = self.bias_corr_time_min, self.bias_corr_time_max
        if lo is not None and hi is not None and not hi > lo:
            raise ValueError("bias_corr_time_max must exceed bias_corr_time_min")
        return self

    def corr_times(self, physical: bool) -> tuple[float, float]:
        """(T_min, T_max) of the bias model in the time unit."""
        lo = self.bias_corr_time_min
        hi = self.bias_corr_time_max
        if lo is None:
            lo = 0.01 if physical else 1e3
        if hi is None:
            hi = max(100.0 if physical else 1e7, 10.0 * lo)
        return lo, hi


@njit(cache=True, nogil=True)
def _ar1(x: float, a: float, b: float, noise: Real, out: Real) -> float:  # pragma: no cover
    """out[k] = x_k; x_{k+1} = a·x_k + b·noise[k]; returns the next x."""
    for k in range(noise.shape[0]):
        out[k] = x
        x = a * x + b * noise[k]
    return x


@dataclass(frozen=True)
class NoiseState:
    """Values of the rate-noise processes for the next sample."""

    gauss_markov: Real = field(repr=False)
    random_walk: float = 0.0


class RateNoise:
    """Bias instability plus rate random walk on ωz, sampled every ``dt``.

    Parameters
    ----------
    config : NoiseConfig
        Settings; ``bias_instability`` and ``rate_random_walk`` are in the rate unit.
    dt : float
        Sample interval in the time unit.
    physical : bool
        Whether the time unit is the second (selects the default correlation times).
    """

    def __init__(self, config: NoiseConfig, dt: float, physical: bool) -> None:
        self.config = config
        self.dt = float(dt)
        b = config.bias_instability
        if b > 0.0:
            lo, hi = config.corr_times(physical)
            per = config.bias_components_per_decade
            count = max(1, math.ceil(per * math.log10(hi / lo) - 1e-9) + 1)
            ratio = 10.0 ** (1.0 / per)
            self.corr_times: Real = lo * ratio ** np.arange(count)
            self.sigma = b * math.sqrt(math.log(ratio) / math.pi)  # q, per process
        else:
            self.corr_times = np.zeros(0)
            self.sigma = 0.0
        self._a = np.exp(-self.dt / self.corr_times)
        self._b = self.sigma * np.sqrt(-np.expm1(-2.0 * self.dt / self.corr_times))
        self._rw_b = config.rate_random_walk * math.sqrt(self.dt)

    @property
    def active(self) -> bool:
        """Whether any rate-noise term is on."""
        return bool(self.corr_times.size) or self._rw_b > 0.0

    def initial_state(self, rng: np.random.Generator) -> NoiseState:
        """Stationary Gauss-Markov start values (drawn from ``rng``), random walk at 0."""
        gm = self.sigma * rng.standard_normal(self.corr_times.size)
        return NoiseState(gm, 0.0)

    def run(
        self, state: NoiseState, n: int, rngs: list[np.random.Generator]
    ) -> tuple[NoiseState, Real]:
        """Return the next ``n`` samples of bias + random walk (rate unit).

        ``rngs`` holds one generator per Gauss-Markov process followed by one for the
        random walk (see :meth:`streams`).
        """
        total = np.zeros(n)
        buf = np.empty(n)
        gm = np.array(state.gauss_markov, dtype=np.float64)
        for i in range(self.corr_times.size):
            gm[i] = _ar1(float(gm[i]), float(self._a[i]), float(self._b[i]),
                         rngs[i].standard_normal(n), buf)
            total += buf
        rw = state.random_walk
        if self._rw_b > 0.0:
            rw = _ar1(rw, 1.0, self._rw_b, rngs[self.corr_times.size].standard_normal(n), buf)
            total += buf
        return NoiseState(gm, rw), total

    @property
    def streams(self) -> int:
        """Number of random streams :meth:`run` needs."""
        return self.corr_times.size + 1


def white_noise(rng: np.random.Generator, n: int, density: float, fs: float) -> Real:
    """White noise of one-sided density ``density`` at sample rate ``fs``: std ρ·√(fs/2)."""
    return density * math.sqrt(fs / 2.0) * rng.standard_normal(n)


def quantise(x: Real, bits: int, full_scale: float) -> Real:
    """Mid-tread ADC: step 2·FS/2^bits, codes clipped to [−2^(bits−1), 2^(bits−1)−1]."""
    step = 2.0 * full_scale / 2.0**bits
    half = 2.0 ** (bits - 1)
    codes = np.clip(np.rint(np.asarray(x) / step), -half, half - 1.0)
    return np.asarray(codes * step, dtype=np.float64)
