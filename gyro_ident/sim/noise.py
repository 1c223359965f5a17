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
``angle_random_walk``      N (IEEE 952): white noise on ωz, sample std N/√Δt, i.e.
                           two-sided PSD N²; Allan deviation N/√T; rate unit·√(time unit)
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
The processes are updated every D samples (D·Δt ≤ T_min/20) and held in between; each is
discretised exactly at that interval, x_{j+1} = e^{−DΔt/T}x_j + q·√(1 − e^{−2DΔt/T})·n_j,
and starts in its stationary distribution. The rate random walk is updated every sample and
starts at 0.

Streaming: :class:`NoiseState` holds every process's value and the sample index; the
Gauss-Markov processes (one row of normals per update) and the random walk draw from their
own :class:`numpy.random.Generator`, so chunk sizes never change the noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gyro_ident.arrays import Real

__all__ = [
    "NoiseConfig",
    "NoiseState",
    "RateNoise",
    "quantise",
    "white_noise",
]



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
    angle_random_walk: float = Field(default=0.0, ge=0.0,
                                     description="IEEE 952 N: white noise on ωz")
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


@njit(cache=True, nogil=True)
def _gm_held(
    x: Real, a: Real, b: Real, k0: int, decim: int, noise: Real, out: Real
) -> None:  # pragma: no cover - compiled
    """Sum of Gauss-Markov processes updated every ``decim`` samples, held in between.

    Sample k uses the values of block k // decim; at every k = j·decim (j ≥ 1) each process
    steps x ← a·x + b·n with the next row of ``noise``. ``x`` is updated in place.
    """
    row = 0
    for m in range(out.shape[0]):
        k = k0 + m
        if k > 0 and k % decim == 0:
            if row >= noise.shape[0]:
                raise IndexError("Gauss-Markov noise rows exhausted")
            for i in range(x.shape[0]):
                x[i] = a[i] * x[i] + b[i] * noise[row, i]
            row += 1
        acc = 0.0
        for i in range(x.shape[0]):
            acc += x[i]
        out[m] = acc


@dataclass(frozen=True)
class NoiseState:
    """Rate-noise processes: Gauss-Markov values of the current block, random walk for the
    next sample, and the next sample index ``k``."""

    gauss_markov: Real = field(repr=False)
    random_walk: float = 0.0
    k: int = 0


class RateNoise:
    """Bias instability, rate random walk and white rate noise on ωz, sampled every ``dt``.

    The Gauss-Markov processes are updated every ``decimation`` samples (the largest
    whole number of samples not above T_min/20, at least 1) and held in between; their
    discretisation is exact at that interval. The random walk is updated every sample.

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
            self.decimation = max(1, int(lo / (20.0 * self.dt)))
        else:
            self.corr_times = np.zeros(0)
            self.sigma = 0.0
            self.decimation = 1
        step = self.decimation * self.dt
        self._a = np.exp(-step / self.corr_times)
        self._b = self.sigma * np.sqrt(-np.expm1(-2.0 * step / self.corr_times))
        self._rw_b = config.rate_random_walk * math.sqrt(self.dt)
        self._white = config.angle_random_walk / math.sqrt(self.dt)

    @property
    def active(self) -> bool:
        """Whether any rate-noise term is on."""
        return bool(self.corr_times.size) or self._rw_b > 0.0 or self._white > 0.0

    def initial_state(self, rng: np.random.Generator) -> NoiseState:
        """Stationary Gauss-Markov start values (drawn from ``rng``), random walk at 0."""
        gm = self.sigma * rng.standard_normal(self.corr_times.size)
        return NoiseState(gm, 0.0, 0)

    def run(
        self, state: NoiseState, n: int, rngs: list[np.random.Generator]
    ) -> tuple[NoiseState, Real]:
        """Return the next ``n`` samples of bias + random walk (rate unit).

        ``rngs``: one generator for all Gauss-Markov processes (drawn row by row, one row
        per update), one for the random walk and one for the white rate noise (see
        :attr:`streams`).
        """
        total = np.zeros(n)
        gm = np.array(state.gauss_markov, dtype=np.float64)
        k0 = state.k
        if self.corr_times.size:
            d = self.decimation
            first = max(1, -(-k0 // d))  # first update index j with j·d >= k0, j >= 1
            last = (k0 + n - 1) // d
            rows = max(0, last - first + 1)
            noise = rngs[0].standard_normal((rows, self.corr_times.size))
            _gm_held(gm, self._a, self._b, k0, d, noise, total)
        rw = state.random_walk
        if self._rw_b > 0.0:
            buf = np.empty(n)
            rw = _ar1(rw, 1.0, self._rw_b, rngs[1].standard_normal(n), buf)
            total += buf
        if self._white > 0.0:
            total += self._white * rngs[2].standard_normal(n)
        return NoiseState(gm, rw, k0 + n), total

    @property
    def streams(self) -> int:
        """Number of random streams :meth:`run` needs (Gauss-Markov, random walk, white)."""
        return 3


def white_noise(rng: np.random.Generator, n: int, density: float, fs: float) -> Real:
    """White noise of one-sided density ``density`` at sample rate ``fs``: std ρ·√(fs/2)."""
    return density * math.sqrt(fs / 2.0) * rng.standard_normal(n)


def quantise(x: Real, bits: int, full_scale: float) -> Real:
    """Mid-tread ADC: step 2·FS/2^bits, codes clipped to [−2^(bits−1), 2^(bits−1)−1]."""
    step = 2.0 * full_scale / 2.0**bits
    half = 2.0 ** (bits - 1)
    codes = np.clip(np.rint(np.asarray(x) / step), -half, half - 1.0)
    return np.asarray(codes * step, dtype=np.float64)
