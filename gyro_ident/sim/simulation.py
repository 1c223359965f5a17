"""One simulated gyroscope (or several): engine + ωz profile + noise, chunk by chunk.

Symbols and units
-----------------
==================  ================================================================
τ                   dimensionless time ω1 t; sample k is at τ_k = k·Δτ
t                   time in the chunk's ``time_unit``: seconds when the parameters
                    carry ``omega1_rad_s`` ("s"), else τ ("tau"); t_k = k·dt
``fs_hz``           sample rate in Hz (needs ω1): Δτ = ω1/fs
``samples_per_period``  samples per drive period 2π/p: Δτ = 2π/(p·N)
φ, ϑ                drive and sense angles, rad (``drive``, ``sense``)
ωz                  dimensionless rate Ωz/ω1; ``omega_z_true_rad_s`` = ωz·ω1
σ2                  sense detuning (26), drifting by ``noise.sigma2_drift_*``
==================  ================================================================

Truth. ``omega_z_true`` is the measurand: the rate of the ``omega_z`` profile.
The dynamics are driven by ``omega_z_applied`` = truth + bias instability + rate random
walk (sensor errors in the IEEE 952 sense, so an ideal estimator shows them as its error).
``sigma2_true`` is the σ2 in force.

Random streams. The generator (by default seeded from ``SeedSequence([seed,
stable_hash(gyro_id)])``) is split by :meth:`numpy.random.Generator.spawn` into five
independent streams: drive noise, sense noise, bias start values, bias (Gauss-Markov)
updates, random walk. Each stream draws only its own values in sample order, so chunking
never changes the output.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gyro_ident.arrays import Real
from gyro_ident.errors import UsageError
from gyro_ident.params import GyroParams
from gyro_ident.sim.device_errors import (
    BrownianConfig,
    PilotConfig,
    TemperatureConfig,
    TemperatureSamples,
)
from gyro_ident.sim.drive import DriveConfig, DriveController, DriveState
from gyro_ident.sim.engines import EngineProtocol, FullState, MsmState, make_engine
from gyro_ident.sim.inputs import EngineInputs
from gyro_ident.sim.noise import NoiseConfig, NoiseState, RateNoise, quantise, white_noise
from gyro_ident.sim.profiles import OmegaProfile
from gyro_ident.validation import format_validation_error

__all__ = [
    "Chunk",
    "GyroSimulation",
    "MultiGyroSimulation",
    "SimConfig",
    "SimState",
    "configs_of",
    "make_config",
    "simulate",
    "stable_gyro_hash",
    "warm_up",
    "warm_up_kernels",
]


#: Samples per drive period used when neither ``fs_hz`` nor ``samples_per_period`` is set.
DEFAULT_SAMPLES_PER_PERIOD = 20.0


class SimConfig(BaseModel):
    """Everything that defines a simulated gyroscope except its id.

    Give ``fs_hz`` (needs ``params.omega1_rad_s``) or ``samples_per_period``, not both;
    with neither, :data:`DEFAULT_SAMPLES_PER_PERIOD` samples per period. ``omega_z`` is a
    profile spec (:class:`~gyro_ident.sim.profiles.OmegaProfile`) in rad/s and seconds when ω1 is
    known, else dimensionless; ``None`` holds ``params.omega_z`` constant.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    params: GyroParams
    engine: Literal["full", "msm"] = "full"
    fs_hz: float | None = Field(default=None, gt=0.0)
    samples_per_period: float | None = Field(default=None, gt=0.0)
    omega_z: str | None = None
    noise: NoiseConfig = Field(default_factory=lambda: NoiseConfig())
    seed: int = 0
    dtype: Literal["float32", "float64"] = "float32"
    substeps: int | None = Field(default=None, ge=1, description="full engine: steps per sample")
    msm_step_tau: float | None = Field(default=None, gt=0.0, description="msm engine: slow step")
    pilot: PilotConfig | None = Field(default=None, description="sense pilot tone (E4)")
    brownian: BrownianConfig | None = Field(default=None, description="force noise (E5)")
    drive: DriveConfig = Field(default_factory=lambda: DriveConfig(), description="(E7)")
    temperature: TemperatureConfig | None = Field(
        default=None, description="temperature scenario (E9)")

    @model_validator(mode="after")
    def _consistent(self) -> SimConfig:
        if self.fs_hz is not None and self.samples_per_period is not None:
            raise ValueError("give fs_hz or samples_per_period, not both")
        if self.fs_hz is not None and self.params.omega1_rad_s is None:
            raise ValueError("fs_hz needs params.omega1_rad_s (physical time scale); "
                             "use samples_per_period for dimensionless parameters")
        if self.noise.sigma2_drift_per_s and not self.physical:
            raise ValueError("noise.sigma2_drift_per_s needs params.omega1_rad_s; "
                             "use sigma2_drift_per_tau")
        if self.noise.sigma2_drift_per_tau and self.physical:
            raise ValueError("time is in seconds (params.omega1_rad_s is set): "
                             "use noise.sigma2_drift_per_s")
        spp = self.drive_period_samples
        if not spp > 2.0:
            raise ValueError(f"{spp:.3g} samples per drive period: must be above 2 (the "
                             "drive tone must lie below the Nyquist frequency)")
        if self.omega_z is not None:
            prof = OmegaProfile.from_spec(self.omega_z, self.physical)
            w1 = self.params.omega1_rad_s
            peak = prof.peak_abs()
            if not peak < (w1 or 1.0):
                reach = (f"|Ωz| reaches {peak:g} rad/s, not below the drive's ω1 = "
                         f"{w1:g} rad/s" if w1 else f"|ωz| reaches {peak:g}, not below 1")
                raise ValueError(f"omega_z {self.omega_z!r}: {reach}: the model (9)–(11) "
                                 "holds for |ωz| = |Ωz|/ω1 < 1")
        if self.temperature is not None:
            self.temperature.check_range(self.params, self.physical)
        if self.brownian is not None and not self.params.j3 > 0.0:
            raise ValueError("brownian: needs j3 = Jy/(Ix+Jx) > 0 (the plate's inertia, (E5))")
        return self

    @property
    def physical(self) -> bool:
        """Whether time is in seconds and rates in rad/s."""
        return self.params.omega1_rad_s is not None

    @property
    def dt_tau(self) -> float:
        """Sample interval Δτ."""
        if self.fs_hz is not None:
            assert self.params.omega1_rad_s is not None
            return self.params.omega1_rad_s / self.fs_hz
        spp = self.samples_per_period or DEFAULT_SAMPLES_PER_PERIOD
        return 2.0 * math.pi / (self.params.p * spp)

    @property
    def drive_period_samples(self) -> float:
        """Samples per drive period 2π/p, 2π/(p Δτ) (``samples_per_period`` or from
        ``fs_hz``)."""
        return 2.0 * math.pi / (self.params.p * self.dt_tau)

    @property
    def dt(self) -> float:
        """Sample interval in :attr:`time_unit`."""
        if self.fs_hz is not None:
            return 1.0 / self.fs_hz
        w1 = self.params.omega1_rad_s
        return self.dt_tau / w1 if w1 is not None else self.dt_tau

    @property
    def time_unit(self) -> Literal["s", "tau"]:
        """``"s"`` or ``"tau"``."""
        return "s" if self.physical else "tau"

    def profile(self) -> OmegaProfile:
        """The ωz profile (rad/s when :attr:`physical`)."""
        if self.omega_z is None:
            w1 = self.params.omega1_rad_s
            value = self.params.omega_z * w1 if w1 is not None else self.params.omega_z
            return OmegaProfile.constant(value, self.physical)
        return OmegaProfile.from_spec(self.omega_z, self.physical)


def make_config(**kwargs: Any) -> SimConfig:
    """Build a :class:`SimConfig`, turning validation errors into one clear UsageError."""
    try:
        return SimConfig(**kwargs)
    except ValidationError as err:
        raise UsageError(
            "invalid simulator settings: " + format_validation_error(err, "config")
        ) from None


def stable_gyro_hash(gyro_id: str) -> int:
    """A 64-bit hash of ``gyro_id`` that is the same in every process and Python version."""
    return int.from_bytes(hashlib.sha256(gyro_id.encode("utf-8")).digest()[:8], "little")


@dataclass(frozen=True)
class Chunk:
    """``len(drive)`` consecutive samples of one gyroscope.

    ``t0`` and ``dt`` are in ``time_unit``; ``k0`` is the global index of the first sample
    (t0 = k0·dt). Angles in rad; ``omega_z_true`` and ``sigma2_true`` dimensionless.
    ``drive_frequency`` is the mean drive frequency ratio over the chunk (the wire's
    ``p``: θ advanced by ``drive_frequency·n·Δτ``), ``drive_effort`` the mean drive
    amplitude f (the AGC effort, f0 in the open loop); ``c1_true``, ``c2_true``,
    ``drive_detuning_true`` (ε1) and ``temperature_k`` are set under a temperature
    scenario.
    """

    seq: int
    t0: float
    dt: float
    time_unit: Literal["s", "tau"]
    drive: NDArray[Any]
    sense: NDArray[Any]
    omega_z_true: Real
    omega_z_true_rad_s: Real | None
    sigma2_true: Real
    gyro_id: str = ""
    k0: int = 0
    omega_z_applied: Real | None = field(default=None, repr=False)
    drive_frequency: float | None = None
    drive_effort: float | None = None
    c1_true: Real | None = field(default=None, repr=False)
    c2_true: Real | None = field(default=None, repr=False)
    drive_detuning_true: Real | None = field(default=None, repr=False)
    temperature_k: Real | None = field(default=None, repr=False)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.drive.shape[0])

    def times(self) -> Real:
        """Sample times t0 + i·dt in ``time_unit``."""
        return np.asarray((self.k0 + np.arange(self.n)) * self.dt, dtype=np.float64)


@dataclass(frozen=True)
class SimState:
    """Everything needed to resume a :class:`GyroSimulation` exactly."""

    seq: int
    k: int
    engine: FullState | MsmState
    noise: NoiseState
    rng_states: tuple[dict[str, Any], ...] = field(repr=False)
    drive: DriveState | None = None


class GyroSimulation:
    """One simulated gyroscope producing :class:`Chunk` objects without gaps.

    Parameters
    ----------
    config : SimConfig
        The simulation settings.
    gyro_id : str
        Identifier; also seeds the default random generator.
    rng : numpy.random.Generator, optional
        Source of every random number (split into per-process streams). Default
        ``default_rng(SeedSequence([config.seed, stable_gyro_hash(gyro_id)]))``.
    """

    def __init__(
        self, config: SimConfig, gyro_id: str, rng: np.random.Generator | None = None
    ) -> None:
        self.config = config
        self.gyro_id = gyro_id
        if rng is None:
            rng = np.random.default_rng(
                np.random.SeedSequence([config.seed, stable_gyro_hash(gyro_id)]))
        self.profile = config.profile()
        self.engine: EngineProtocol = make_engine(
            config.engine, config.params, config.dt_tau, config.substeps, config.msm_step_tau,
            pilot=None if config.pilot is None else config.pilot.as_tuple())
        self.rate_noise = RateNoise(config.noise, config.dt, config.physical)
        streams = rng.spawn(3 + self.rate_noise.streams)
        self._rng_drive, self._rng_sense, rng_init = streams[:3]
        self._rng_rate = list(streams[3:])
        self._rng_brownian = rng.spawn(1)[0] if config.brownian is not None else None
        self.temperature = TemperatureSamples(config.temperature, config.params,
                                              config.physical)
        self.controller = (None if config.drive.mode == "open-loop" else DriveController(
            config.drive, config.params, config.dt_tau,
            multiple=int(getattr(self.engine, "step_samples", 1))))
        self._state = SimState(0, 0, self.engine.initial_state(),
                               self.rate_noise.initial_state(rng_init), (),
                               None if self.controller is None
                               else self.controller.initial_state())
        self._out_dtype = np.dtype(config.dtype)

    @property
    def _rngs(self) -> list[np.random.Generator]:
        extra = [] if self._rng_brownian is None else [self._rng_brownian]
        return [self._rng_drive, self._rng_sense, *self._rng_rate, *extra]

    @property
    def state(self) -> SimState:
        """A snapshot of the streaming state (including the random generators)."""
        s = self._state
        return SimState(s.seq, s.k, s.engine, s.noise,
                        tuple(dict(g.bit_generator.state) for g in self._rngs), s.drive)

    @state.setter
    def state(self, value: SimState) -> None:
        if len(value.rng_states) != len(self._rngs):
            raise UsageError("state does not belong to a simulation with this configuration")
        for g, st in zip(self._rngs, value.rng_states, strict=True):
            g.bit_generator.state = st
        self._state = SimState(value.seq, value.k, value.engine, value.noise, (), value.drive)

    @property
    def outside_validity(self) -> bool:
        """True when the msm engine runs outside the domain where it holds."""
        return not getattr(self.engine, "validity_ok", True)

    def next_chunk(self, n: int) -> Chunk:
        """Simulate the next ``n`` samples (``n`` >= 1)."""
        if n < 1:
            raise UsageError(f"chunk size must be at least 1 sample, got {n}")
        cfg = self.config
        s = self._state
        w1 = cfg.params.omega1_rad_s
        t = (s.k + np.arange(n)) * cfg.dt
        wz_profile = self.profile.values(t)
        noise_state = s.noise
        wz_applied_unit: Real = wz_profile
        if self.rate_noise.active:
            noise_state, extra = self.rate_noise.run(s.noise, n, self._rng_rate)
            wz_applied_unit = wz_profile + extra
        scale = 1.0 if w1 is None else 1.0 / w1
        wz_true: Real = np.asarray(wz_profile * scale, dtype=np.float64)
        wz_applied: Real = np.asarray(wz_applied_unit * scale, dtype=np.float64)
        drift = cfg.noise.sigma2_drift_per_s if cfg.physical else cfg.noise.sigma2_drift_per_tau
        sigma2: Real = np.asarray(cfg.params.sigma2 + drift * t if drift
                                  else np.full(n, cfg.params.sigma2), dtype=np.float64)
        temp = self.temperature
        s2, c1, c2, eps1, temp_k = temp.at(np.asarray(t, dtype=np.float64), sigma2)
        dens = None
        if cfg.brownian is not None:
            tk = temp_k if temp.active else np.full(n, cfg.brownian.temperature_k)
            dens = cfg.brownian.densities(cfg.params, tk, c1, c2)
        nz = cfg.noise
        fs = 1.0 / cfg.dt
        drive_noise = (white_noise(self._rng_drive, n, nz.drive_noise_density, fs)
                       if nz.drive_noise_density > 0.0 else None)
        drive_state = s.drive
        if self.controller is None:
            inputs = None
            if temp.active or dens is not None:
                inputs = EngineInputs(
                    c1=c1 if temp.active else None, c2=c2 if temp.active else None,
                    eps1=eps1 if temp.active else None, brownian_d=dens,
                    rng=self._rng_brownian)
            eng_state, phi, theta = self.engine.run(s.engine, n, wz_applied, s2, inputs)
            if drive_noise is not None:
                phi = phi + drive_noise
            p_used, effort = cfg.params.p, cfg.params.f0
        else:
            eng_state, phi, theta, drive_state, p_used, effort = self._run_closed_loop(
                s, n, wz_applied, s2, c1, c2, eps1, dens, drive_noise)
        sigma2 = s2
        active = temp.active
        if nz.sense_noise_density > 0.0:
            theta = theta + white_noise(self._rng_sense, n, nz.sense_noise_density, fs)
        if nz.adc_bits is not None and nz.adc_full_scale is not None:
            phi = quantise(phi, nz.adc_bits, nz.adc_full_scale)
            theta = quantise(theta, nz.adc_bits, nz.adc_full_scale)
        chunk = Chunk(
            seq=s.seq, t0=s.k * cfg.dt, dt=cfg.dt, time_unit=cfg.time_unit,
            drive=phi.astype(self._out_dtype, copy=False),
            sense=theta.astype(self._out_dtype, copy=False),
            omega_z_true=wz_true,
            omega_z_true_rad_s=None if w1 is None else wz_true * w1,
            sigma2_true=sigma2, gyro_id=self.gyro_id, k0=s.k,
            omega_z_applied=wz_applied, drive_frequency=p_used, drive_effort=effort,
            c1_true=c1 if active else None, c2_true=c2 if active else None,
            drive_detuning_true=eps1 if active else None,
            temperature_k=temp_k if active else None,
        )
        self._state = SimState(s.seq + 1, s.k + n, eng_state, noise_state, (), drive_state)
        return chunk

    def _run_closed_loop(
        self, s: SimState, n: int, wz: Real, s2: Real, c1: Real, c2: Real, eps1: Real,
        dens: Real | None, drive_noise: Real | None,
    ) -> tuple[Any, Real, Real, DriveState, float, float]:
        """Advance ``n`` samples block by block under the PLL/AGC of (E7)."""
        ctrl = self.controller
        assert ctrl is not None and s.drive is not None
        temp = self.temperature.active
        dstate = s.drive
        eng_state: Any = s.engine
        phi = np.empty(n)
        theta = np.empty(n)
        freq_sum = 0.0
        amp_sum = 0.0
        pos = 0
        while pos < n:
            k = s.k + pos
            length = min(ctrl.remaining(dstate, k), n - pos)
            sl = slice(pos, pos + length)
            inputs = EngineInputs(
                c1=c1[sl] if temp else None, c2=c2[sl] if temp else None,
                eps1=eps1[sl] if temp else None, drive=ctrl.segment(dstate),
                brownian_d=None if dens is None else dens[sl], rng=self._rng_brownian)
            eng_state, ph, th = self.engine.run(eng_state, length, wz[sl], s2[sl], inputs)
            if drive_noise is not None:
                ph = ph + drive_noise[sl]
            phi[sl] = ph
            theta[sl] = th
            freq_sum += dstate.freq * length
            amp_sum += dstate.amp * length
            dstate = ctrl.step(dstate, k, ph)
            pos += length
        return eng_state, phi, theta, dstate, freq_sum / n, amp_sum / n


class MultiGyroSimulation:
    """Several gyroscopes advanced together, in parallel threads.

    The compiled kernels release the GIL (``nogil=True``), so ``threads`` > 1 uses several
    cores. Each gyroscope keeps its own streams, so the output is the same as running the
    :class:`GyroSimulation` objects one by one.
    """

    def __init__(self, config: SimConfig | Sequence[SimConfig], gyro_ids: Sequence[str],
                 threads: int | None = None) -> None:
        configs = [config] * len(gyro_ids) if isinstance(config, SimConfig) else list(config)
        if len(configs) != len(gyro_ids):
            raise UsageError("give one configuration per gyro id")
        if len(set(gyro_ids)) != len(gyro_ids):
            raise UsageError("gyro ids must be distinct")
        self.sims = [GyroSimulation(c, g) for c, g in zip(configs, gyro_ids, strict=True)]
        self.threads = max(1, threads if threads is not None else 1)
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def next_chunks(self, n: int) -> list[Chunk]:
        """The next chunk of ``n`` samples of every gyroscope, in id order."""
        if self._pool is None:
            return [s.next_chunk(n) for s in self.sims]
        return list(self._pool.map(lambda s: s.next_chunk(n), self.sims))

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


def simulate(config: SimConfig, gyro_id: str, n_total: int, chunk: int | None = None) -> Chunk:
    """Simulate ``n_total`` samples in chunks of ``chunk`` and return them joined (seq 0)."""
    sim = GyroSimulation(config, gyro_id)
    size = n_total if chunk is None else chunk
    parts: list[Chunk] = []
    done = 0
    while done < n_total:
        parts.append(sim.next_chunk(min(size, n_total - done)))
        done += parts[-1].n
    first = parts[0]

    def cat(name: str) -> Any:
        vals = [getattr(p, name) for p in parts]
        return None if vals[0] is None else np.concatenate(vals)

    weights = np.array([p.n for p in parts], dtype=np.float64)

    def mean(name: str) -> float | None:
        vals = [getattr(p, name) for p in parts]
        return None if vals[0] is None else float(np.dot(vals, weights) / weights.sum())

    return Chunk(0, first.t0, first.dt, first.time_unit, cat("drive"), cat("sense"),
                 cat("omega_z_true"), cat("omega_z_true_rad_s"), cat("sigma2_true"),
                 gyro_id, 0, cat("omega_z_applied"), mean("drive_frequency"),
                 mean("drive_effort"), cat("c1_true"), cat("c2_true"),
                 cat("drive_detuning_true"), cat("temperature_k"))


def configs_of(simulations: Iterable[object]) -> list[SimConfig]:
    """The :class:`SimConfig` of each simulation that has one (what :func:`warm_up` steps;
    replayed or scripted sources have none)."""
    return [c for c in (getattr(sim, "config", None) for sim in simulations)
            if isinstance(c, SimConfig)]


def warm_up(configs: Sequence[SimConfig], chunk: int = 64) -> float:
    """Step a throw-away simulation of every distinct configuration for two short chunks
    (the first-chunk and the streaming path), so that the compiled kernels they call are
    ready (compiled or loaded from the cache) before a node declares itself: compiling
    holds the interpreter for seconds, and a node that did it on its first chunk answered
    its parameters query too late. Returns the seconds it took."""
    import time

    t0 = time.perf_counter()
    seen: set[str] = set()
    for cfg in configs:
        key = cfg.model_dump_json(exclude={"seed"})
        if key in seen:
            continue
        seen.add(key)
        sim = GyroSimulation(cfg, "warm-up")
        sim.next_chunk(chunk)
        sim.next_chunk(chunk)
    return time.perf_counter() - t0


def warm_up_kernels(engines: Iterable[str]) -> list[object]:
    """The compiled kernels :func:`warm_up` always builds for configurations of these
    engines (``"full"``, ``"msm"``): each engine's integration loop (numba dispatchers,
    for :func:`gyro_ident.kernel_cache.compile_notice`; one cache index holds every
    variant)."""
    from gyro_ident.sim import engine_full, engine_msm

    engines = set(engines)
    kernels: list[object] = []
    if "full" in engines:
        kernels.append(engine_full._kernel(False, False, False, False))
    if "msm" in engines:
        kernels.append(engine_msm._msm_fill)
    return kernels
