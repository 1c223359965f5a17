"""A virtual test campaign of a gyroscope (device + noise + readout): its datasheet numbers.

The tests follow the structure of IEEE Std 952 (single-axis interferometric optical
gyros; its Allan-variance noise model is the one used for MEMS gyros) and IEEE Std 1431
(Coriolis vibratory gyros): the test *names* below are theirs; the procedures are ours,
applied to the simulated device (``gyro_ident.sim.simulation``, equations (10)-(11)) read out by
the project's estimator (:mod:`gyro_ident.estimator.pipeline`), exactly as the node
streams it (:mod:`gyro_ident.offline.campaign`). Every run starts the device from the
initial state of its parameters (a10, a20, ψ10, ψ20).

Tests
-----
==========================  ==============================================================
test (IEEE name)            procedure
==========================  ==============================================================
full-scale input range      rate probes of both signs, doubling from 1e−4 ω1 then bisected
                            (factor 2^(1/16)); full scale = the largest rate at which, on
                            either sign, no settled estimate carries a range-limiting
                            warning (``drive_collapsed``, ``multivalued``, ``saturated``)
                            and the settled mean is within 1 % of the rate (beyond, the
                            readout no longer measures it: ``error_above_1pct``);
                            *found*, never assumed
rate transfer (scale        constant rates ±{0.1, 0.25, 0.5, 0.75, 1}·FS and 0; the mean
factor) test                settled estimate per rate; least-squares line → scale factor
                            k and bias; nonlinearity = max |residual| / (k·FS) in ppm of
                            full scale; asymmetry = |k₊ − k₋| / k in ppm (lines fitted to
                            x ≥ 0 and x ≤ 0)
static drift (Allan         zero rate (or ``static_rate``) for ``static_s``; overlapping ADEV of the
variance) test              estimate − truth after start-up (:mod:`gyro_ident.offline.allan`)
                            → ARW, bias instability, RRW with 68 % intervals; bias = mean
frequency response test     Ωz = r + ½ r·sin(2πft) at the small-signal operating rate r
                            (below) on a log grid of f from 0.1×
                            the mechanical bandwidth c2/2 (in rad/τ) to 0.45× the Nyquist
                            rate of the estimate stream; gain and phase of a least-squares
                            sine fit against the input; −3 dB bandwidth by interpolation of
                            the gain in dB over log f; group delay −dφ/dω between the two
                            lowest frequencies
sensitivity (σ2, a          device σ2 = σ2_nom + span·{−1, −½, 0, ½, 1} (span = c2/5 by
temperature proxy)          default) with the readout told σ2_nom; rates ±r; bias =
                            mean of the two, scale factor = half their difference over the
                            rate; per unit σ2 = least-squares slope; published estimate
                            (with the σ2 correction) and (88) = a2 c2/a1 (without it)
turn-on time                constant r from the initial state: the time after which
                            the estimate stays within 1 % of its settled value
==========================  ==============================================================

Small signal. The operating rate r = min(0.1 FS, 0.2·(c2/2)·ω1): below (c2/2)·ω1 the
Coriolis coupling is slow against the sense decay and the sense envelope follows the
rate as a driven first-order system; at rates of order (c2/2)·ω1 and above, the matched
modes exchange energy at Ωz itself and a sinusoidal rate gives no linear response.

Start-up. A run's estimates are analysed from ``settle_tc`` time constants
T = 2/min(c1, c2) (in τ; T/ω1 in s) on: the start-up transient of drive and sense decays
as e^(−t/T), to e^(−settle_tc) of its initial value by then. The default is
:data:`SETTLE_TC`; ``gyro-ident characterize --quick`` sets its own (the CLI's ``QUICK``).
The datasheet states the number of its own run (``static.start_up_criterion``,
``settings.settle_tc``).

Bounds. A figure the tests do not resolve is given as a bound, never as a value:
``bound`` is ``"measured"``, ``"upper"`` (the datasheet prints ≤) or ``"lower"`` (≥) for
the full-scale range (no limit up to the search cap: lower), the −3 dB bandwidth (no
crossing inside the probed frequencies: lower above, upper below) and the turn-on time
(within 1 % from the first estimate: upper; still outside at the last: lower); the
Allan coefficients carry theirs (:mod:`gyro_ident.offline.allan`). A run without noise
(:func:`noise_sources` empty) gives no Allan coefficients: the static run's error is then
deterministic residue and float64 round-off (:func:`gyro_ident.offline.allan.no_noise_json`).

Units: rates rad/s and °/s or °/h; ARW °/√h; RRW °/h/√h; frequencies Hz; the
dimensionless values (ωz = Ωz/ω1, σ2, time in τ) beside them in ``datasheet.json``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.errors import ConvergenceError, UsageError
from gyro_ident.estimator.methods import DEFAULT_WINDOW_PERIODS
from gyro_ident.estimator.pipeline import EstimatorConfig
from gyro_ident.estimator.warnings import WarningConfig
from gyro_ident.offline.allan import (
    DEG_H,
    AllanError,
    AllanFit,
    allan_fit,
    no_noise_json,
    noise_json,
)
from gyro_ident.offline.campaign import Run, RunResult, make_pool, run_all, stop_pool, submit
from gyro_ident.params import GyroParams
from gyro_ident.sim.noise import NoiseConfig
from gyro_ident.sim.simulation import SimConfig, make_config

__all__ = [
    "LIMIT_CODES",
    "MAX_CAMPAIGN_SAMPLES",
    "MAX_RUN_ESTIMATES",
    "MIN_SPAN_ESTIMATES",
    "MIN_STATIC_ESTIMATES",
    "NOISE_SOURCES",
    "OMEGA1_RANGE",
    "SETTLE_TC",
    "CampaignConfig",
    "characterize",
    "check_size",
    "drive_frequency_hz",
    "missing_omega1_message",
    "noise_sources",
    "omega1_for_drive_hz",
    "planned_samples",
    "shortest_analysed_s",
]

log = logging.getLogger(__name__)

#: Warnings that end the input range (drive collapse, fold, saturation).
LIMIT_CODES = ("drive_collapsed", "multivalued", "saturated")
#: A settled mean error above this fraction of the rate also ends the range.
ACCURACY = 0.01
INACCURATE = "error_above_1pct"
#: Operating point of the small-signal tests (frequency response, σ2, turn-on): this
#: fraction of FS, at most SMALL_SIGNAL × (c2/2)·ω1 (see the module docstring).
OPERATING = 0.1
SMALL_SIGNAL = 0.2
#: Amplitude of the frequency-response sine, × the operating rate.
AMPLITUDE = 0.5
DEG = 180.0 / math.pi
Progress = Callable[[str], None]
#: Start-up excluded from every run by default, in time constants T = 2/min(c1, c2)
#: (e^(−20) ≈ 2e−9 of the start-up transient left).
SETTLE_TC = 20.0
#: NoiseConfig fields that put noise or drift on the signals (the others only shape them).
NOISE_SOURCES = ("drive_noise_density", "sense_noise_density", "bias_instability",
                 "rate_random_walk", "angle_random_walk", "adc_bits",
                 "sigma2_drift_per_s", "sigma2_drift_per_tau")
#: Drive frequency of the ω1 suggested when parameters have none, Hz.
EXAMPLE_DRIVE_HZ = 1000.0
#: Smallest probe of the full-scale search, ωz.
FS_FIRST_PROBE = 1e-4
#: ω1 of a physical vibratory gyroscope, rad/s: ω1/2π from 1 Hz to 10 MHz.
OMEGA1_RANGE = (2.0 * math.pi, 2.0 * math.pi * 1e7)
#: Samples a campaign may simulate, all runs together (an upper bound computed before any
#: run, :func:`planned_samples`): a worker streams about 1e6 samples/s through the
#: estimator, so this is about 17 min of CPU; the default campaign (SET5 at 1 kHz,
#: 20 samples per period) plans 6.3e7, --quick 1.5e7.
MAX_CAMPAIGN_SAMPLES = 1_000_000_000
#: Estimates one run may keep (held in memory as Python lists, then arrays, and pickled
#: back from the worker: a few hundred bytes each): the static run at the default 10 ms
#: output interval may last 20,000 s (5.6 h).
MAX_RUN_ESTIMATES = 2_000_000
#: Estimates the static run must give at least (the Allan fit needs many more than 16).
MIN_STATIC_ESTIMATES = 100
#: Estimates the shortest analysed stretch of a run (a full-scale probe, a rate point)
#: must hold at least.
MIN_SPAN_ESTIMATES = 10


def noise_sources(noise: NoiseConfig) -> list[str]:
    """The :data:`NOISE_SOURCES` that are on in ``noise`` (empty: a noise-free run)."""
    return [k for k in NOISE_SOURCES if getattr(noise, k) not in (None, 0, 0.0)]


def drive_frequency_hz(params: GyroParams) -> float:
    """Drive frequency p·ω1/(2π) in Hz (p = 1 + σ1); needs ``params.omega1_rad_s``."""
    if params.omega1_rad_s is None:
        raise UsageError(missing_omega1_message(params))
    return params.p * params.omega1_rad_s / (2.0 * math.pi)


def omega1_for_drive_hz(params: GyroParams, drive_hz: float) -> float:
    """The ω1 (rad/s) at which ``params`` drive at ``drive_hz``: 2π·f/p."""
    return 2.0 * math.pi * drive_hz / params.p


def missing_omega1_message(params: GyroParams) -> str:
    """What to pass when ``params`` carry no ``omega1_rad_s`` (a datasheet needs seconds)."""
    w1 = omega1_for_drive_hz(params, EXAMPLE_DRIVE_HZ)
    return (f"no omega1_rad_s in the parameters: pass --omega1 RAD_S, e.g. --omega1 {w1:.6g} "
            f"for a {EXAMPLE_DRIVE_HZ / 1000:g} kHz drive (or set omega1_rad_s in a "
            "parameter file): a datasheet needs physical units")


class CampaignConfig(BaseModel):
    """Device, noise, readout and test settings of one campaign."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    params: GyroParams = Field(..., description="the device (needs omega1_rad_s)")
    readout_params: GyroParams | None = Field(
        None, description="what the readout believes about the device (default: params)")
    samples_per_period: float = Field(20.0, gt=2.0)
    noise: NoiseConfig = Field(default_factory=lambda: NoiseConfig())
    method: str | None = Field(None, description="estimator method (None: its default)")
    window_periods: float = Field(DEFAULT_WINDOW_PERIODS, gt=0.0,
                                  description="demodulation block, drive periods")
    static_s: float = Field(1800.0, gt=0.0, description="static (Allan) run length, s")
    static_rate: float = Field(0.0, description="input rate of the static run, rad/s")
    settle_tc: float = Field(SETTLE_TC, gt=0.0,
                             description="start-up excluded, time constants")
    measure_tc: float = Field(10.0, gt=0.0, description="averaging per rate point, T")
    rate_fractions: tuple[float, ...] = (0.1, 0.25, 0.5, 0.75, 1.0)
    frequencies: int = Field(9, ge=2)
    sigma2_span: float | None = Field(None, gt=0.0, description="default c2/5")
    sigma2_steps: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)
    fs_search_max: float = Field(1.0, gt=0.0, description="largest probed ωz")
    bisections: int = Field(4, ge=0)
    seed: int = 0

    @property
    def omega1(self) -> float:
        """ω1, rad/s."""
        if self.params.omega1_rad_s is None:
            raise UsageError(missing_omega1_message(self.params))
        return self.params.omega1_rad_s

    @property
    def tc_s(self) -> float:
        """Start-up time constant T = 2/min(c1, c2) in seconds."""
        tc = self.params.startup_time_constant_tau
        if tc is None:
            raise UsageError("characterize needs c1 > 0 and c2 > 0 (a damped device)")
        return tc / self.omega1

    @property
    def sense_tc_s(self) -> float:
        """Sense time constant 2/c2 in seconds."""
        return 2.0 / self.params.c2 / self.omega1

    @property
    def settle_s(self) -> float:
        """Start-up exclusion in seconds."""
        return self.settle_tc * self.tc_s

    def sim(self, omega_z: str, **change: float) -> SimConfig:
        """Simulator settings for a rate profile (rad/s, s) and changed device parameters."""
        prm = self.params.replace(**change) if change else self.params
        return make_config(params=prm, samples_per_period=self.samples_per_period,
                           omega_z=omega_z, noise=self.noise, seed=self.seed, dtype="float64")

    def estimator(self) -> EstimatorConfig:
        """The readout."""
        prm = self.readout_params or self.params
        warn: dict[str, Any] = {}
        if self.noise.adc_full_scale is not None:
            warn["saturation_level"] = self.noise.adc_full_scale * (1 - 2.0 ** (
                1 - (self.noise.adc_bits or 16)))
        fields: dict[str, Any] = dict(params=prm, window_periods=self.window_periods,
                                      warnings=WarningConfig(**warn))
        if self.method is not None:
            fields["method"] = self.method
        return EstimatorConfig.model_validate(fields)

    def output_interval_s(self) -> float:
        """Time between published estimates: ``output_decimation`` blocks of
        ``window_periods`` drive periods each."""
        p = self.params.p
        blocks = self.estimator().output_decimation
        return blocks * self.window_periods * 2.0 * math.pi / p / self.omega1


def fs_probe_levels(cfg: CampaignConfig) -> int:
    """The most rate levels the full-scale search can probe (doublings from
    :data:`FS_FIRST_PROBE` up to ``fs_search_max``, then the bisections)."""
    doublings = 0
    wz = FS_FIRST_PROBE
    while wz <= cfg.fs_search_max:
        doublings += 1
        wz *= 2.0
    return doublings + cfg.bisections


def planned_durations(cfg: CampaignConfig) -> list[float]:
    """Simulated seconds of every run the campaign may start (an upper bound: the
    full-scale search at its longest), known before any run."""
    settle, tc = cfg.settle_s, cfg.tc_s
    probe = settle + max(4.0, cfg.measure_tc / 2) * tc
    point = settle + cfg.measure_tc * tc
    return [settle + cfg.static_s,
            *[probe] * (2 * fs_probe_levels(cfg)),
            *[point] * (2 * len(cfg.rate_fractions) + 1),
            *[settle + max(3.0 / float(f), cfg.measure_tc * tc) for f in frequency_grid(cfg)],
            *[point] * (2 * len(cfg.sigma2_steps)),
            point]


def planned_samples(cfg: CampaignConfig) -> float:
    """Samples the campaign may simulate, all runs together (float: it may be huge)."""
    fs = cfg.samples_per_period * drive_frequency_hz(cfg.params)
    return float(sum(d * fs for d in planned_durations(cfg)))


def shortest_analysed_s(cfg: CampaignConfig) -> float:
    """The shortest stretch of a run that is analysed (a full-scale probe or a rate
    point after the start-up exclusion), seconds."""
    return min(max(4.0, cfg.measure_tc / 2), cfg.measure_tc) * cfg.tc_s


def check_size(cfg: CampaignConfig, minimums: bool = True) -> None:
    """Refuse a campaign that would not finish or not fit (before any run): ω1 outside
    :data:`OMEGA1_RANGE`, more than :data:`MAX_CAMPAIGN_SAMPLES` samples, a static run of
    more than :data:`MAX_RUN_ESTIMATES` estimates; with ``minimums`` also one whose static
    run gives fewer than :data:`MIN_STATIC_ESTIMATES` estimates or whose shortest analysed
    stretch fewer than :data:`MIN_SPAN_ESTIMATES`."""
    w1 = cfg.omega1
    lo, hi = OMEGA1_RANGE
    if not lo <= w1 <= hi:
        raise UsageError(f"omega1_rad_s must be within [{lo:.6g}, {hi:.6g}] rad/s "
                         f"(ω1/2π from 1 Hz to 10 MHz), got {w1:g}")
    n = planned_samples(cfg)
    if not n <= MAX_CAMPAIGN_SAMPLES:
        raise UsageError(f"the campaign would simulate {n:.3g} samples, more than the cap "
                         f"{MAX_CAMPAIGN_SAMPLES:.0e}: fewer samples per period or a "
                         "shorter static run")
    dt = cfg.output_interval_s()
    static = cfg.static_s / dt
    if not static <= MAX_RUN_ESTIMATES:
        raise UsageError(f"the static run would keep {static:.3g} estimates, more than the "
                         f"cap {MAX_RUN_ESTIMATES:.0e}: a shorter static run or longer windows")
    if not minimums:
        return
    if not static >= MIN_STATIC_ESTIMATES:
        raise UsageError(f"the static run would give {static:.3g} estimates, fewer than "
                         f"{MIN_STATIC_ESTIMATES}: a longer static run or shorter windows")
    span = shortest_analysed_s(cfg) / dt
    if not span >= MIN_SPAN_ESTIMATES:
        raise UsageError(f"a rate point would give {span:.3g} estimates, fewer than "
                         f"{MIN_SPAN_ESTIMATES}: shorter windows")


def operating_rate(cfg: CampaignConfig, fs_rad_s: float) -> float:
    """Rate of the small-signal tests, rad/s: min(0.1 FS, 0.2·(c2/2)·ω1)."""
    return min(OPERATING * fs_rad_s, SMALL_SIGNAL * cfg.params.c2 / 2.0 * cfg.omega1)


def _settled_run(cfg: CampaignConfig, name: str, rate: float, measure_tc: float,
                 **change: float) -> Run:
    dur = cfg.settle_s + measure_tc * cfg.tc_s
    return Run(name, cfg.sim(f"const:{rate!r}", **change), cfg.estimator(), dur, cfg.settle_s)


# ----------------------------------------------------------------------------- full scale

def _limited(r: RunResult) -> list[str]:
    codes: Counter[str] = Counter(c for cs in r.codes for c in cs if c in LIMIT_CODES)
    return sorted(codes)


def full_scale_test(cfg: CampaignConfig, pool: Executor | None,
                    progress: Progress | None = None) -> dict[str, Any]:
    """The largest rate (both signs) without a range-limiting warning; see module table."""
    w1 = cfg.omega1
    probe_tc = max(4.0, cfg.measure_tc / 2)
    probes: list[dict[str, Any]] = []

    def ok(wz: float) -> tuple[bool, list[str]]:
        runs = [_settled_run(cfg, f"fs{s:+d}_{wz:.6g}", s * wz * w1, probe_tc)
                for s in (1, -1)]
        res = run_all(runs, pool, progress)
        codes = sorted({c for r in res.values() for c in _limited(r)}
                       | {"no_estimate" for r in res.values() if r.t.size == 0}
                       | {INACCURATE for r in res.values() if r.t.size and abs(
                           float(np.mean(r.y - r.truth))) > ACCURACY * abs(wz * w1)})
        probes.append({"omega_z": wz, "rate_rad_s": wz * w1, "limited_by": codes})
        return not codes, codes

    lo, hi, why = 0.0, math.nan, []
    wz = FS_FIRST_PROBE
    while wz <= cfg.fs_search_max:
        good, codes = ok(wz)
        if not good:
            hi, why = wz, codes
            break
        lo = wz
        wz *= 2.0
    if lo == 0.0:
        raise UsageError(f"full-scale search: already the smallest probe ωz = "
                         f"{FS_FIRST_PROBE:g} ({FS_FIRST_PROBE * w1:g} rad/s) gives "
                         f"{', '.join(why)}")
    bound = "measured"
    if math.isnan(hi):
        bound = "lower"  # no limit up to the search cap
    else:
        for _ in range(cfg.bisections):
            mid = math.sqrt(lo * hi)
            good, codes = ok(mid)
            if good:
                lo = mid
            else:
                hi, why = mid, codes
    return {"omega_z": lo, "rate_rad_s": lo * w1, "deg_s": lo * w1 * DEG,
            "first_limited_omega_z": None if math.isnan(hi) else hi,
            "limited_by": why, "bound": bound,
            "resolution_factor": (hi / lo) if not math.isnan(hi) else None,
            "probes": sorted(probes, key=lambda p: p["omega_z"])}


# ----------------------------------------------------------------------------- scale factor

def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, np.ndarray]:
    """Least-squares y = k x + b: (k, b, std of k, residuals)."""
    a = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    res = y - a @ coef
    dof = max(x.size - 2, 1)
    cov = np.linalg.inv(a.T @ a) * float(res @ res) / dof
    return float(coef[0]), float(coef[1]), float(math.sqrt(max(cov[0, 0], 0.0))), res


def scale_factor_runs(cfg: CampaignConfig, fs_rad_s: float) -> list[Run]:
    """Rate-table points ±fraction·FS and 0."""
    rates = sorted({0.0} | {s * f * fs_rad_s for f in cfg.rate_fractions for s in (1, -1)})
    return [_settled_run(cfg, f"sf_{r:+.9g}", r, cfg.measure_tc) for r in rates]


def scale_factor_result(results: dict[str, RunResult], fs_rad_s: float) -> dict[str, Any]:
    """Scale factor, bias, nonlinearity and asymmetry from the rate-table runs."""
    pts = sorted((float(r.truth.mean()), float(r.y.mean()), float(r.y.std()), r)
                 for n, r in results.items() if n.startswith("sf_") and r.t.size)
    x = np.array([p[0] for p in pts])
    y = np.array([p[1] for p in pts])
    k, b, k_std, res = _line(x, y)
    pos, neg = x >= 0, x <= 0
    kp = _line(x[pos], y[pos])[0]
    kn = _line(x[neg], y[neg])[0]
    return {
        "scale_factor": k, "scale_factor_std": k_std,
        "scale_factor_error_ppm": (k - 1.0) * 1e6,
        "bias_rad_s": b, "bias_deg_h": b * DEG_H,
        "nonlinearity_ppm_fs": float(np.max(np.abs(res))) / (abs(k) * fs_rad_s) * 1e6,
        "asymmetry_ppm": abs(kp - kn) / abs(k) * 1e6,
        "scale_factor_positive": kp, "scale_factor_negative": kn,
        "points": [{"rate_rad_s": p[0], "mean_rad_s": p[1], "std_rad_s": p[2],
                    "residual_rad_s": float(r), "warnings": _limited(p[3])}
                   for p, r in zip(pts, res, strict=True)],
    }


# ----------------------------------------------------------------------------- static

def static_run(cfg: CampaignConfig) -> Run:
    """``static_rate`` (default zero) for ``settle`` + ``static_s``; start-up dropped."""
    return Run("static", cfg.sim(f"const:{cfg.static_rate!r}"), cfg.estimator(),
               cfg.settle_s + cfg.static_s, cfg.settle_s)


def static_result(r: RunResult, cfg: CampaignConfig
                  ) -> tuple[dict[str, Any], AllanFit | None]:
    """Bias and the Allan coefficients of the static run's error.

    Without noise (:func:`noise_sources` empty) no coefficient is given: the Allan
    deviation of the error is deterministic residue and float64 round-off, stated as
    ``noise.adev_max`` (:func:`~gyro_ident.offline.allan.no_noise_json`); the fit is
    None when the error is constant.
    """
    if r.t.size == 0 or not (np.isfinite(r.y).all() and np.isfinite(r.truth).all()):
        raise ConvergenceError(
            f"the simulation diverged at the static rate {cfg.static_rate:g} rad/s "
            f"(ωz = {cfg.static_rate / cfg.omega1:.3g}): "
            + ("no estimate in the static run" if r.t.size == 0
               else "non-finite estimates in the static run"))
    err = r.y - r.truth
    dt = cfg.output_interval_s()
    sources = noise_sources(cfg.noise)
    fit: AllanFit | None
    if sources:
        fit = allan_fit(err, dt)
        noise = noise_json(fit, physical=True)
    else:
        try:
            fit = allan_fit(err, dt)
        except AllanError:  # a constant error: nothing to plot
            fit = None
        noise = no_noise_json(True, int(err.size), dt,
                              float(np.max(fit.adev)) if fit is not None else 0.0)
    warn = Counter(c for cs in r.codes for c in cs)
    return {
        "duration_s": cfg.static_s, "excluded_s": cfg.settle_s,
        "input_rate_rad_s": cfg.static_rate,
        "start_up_criterion": f"first {cfg.settle_tc:g} time constants 2/min(c1, c2) "
                              f"({cfg.settle_s:.4g} s) excluded",
        "estimates": int(err.size),
        "bias_rad_s": float(err.mean()), "bias_deg_h": float(err.mean()) * DEG_H,
        "noise_sources": sources,
        "noise": noise,
        "warnings": dict(sorted(warn.items())),
    }, fit


# ----------------------------------------------------------------------------- frequency

def frequency_grid(cfg: CampaignConfig) -> np.ndarray:
    """Test frequencies (Hz): 0.1 × mechanical bandwidth to 0.45 × Nyquist of the output."""
    f_mech = cfg.params.c2 / 2.0 * cfg.omega1 / (2.0 * math.pi)
    f_nyq = 0.5 / cfg.output_interval_s()
    lo, hi = 0.1 * f_mech, 0.45 * f_nyq
    if hi <= lo:
        hi = 2.0 * lo
    return np.geomspace(lo, hi, cfg.frequencies)


def frequency_runs(cfg: CampaignConfig, fs_rad_s: float) -> list[Run]:
    """Sinusoidal rates about the operating rate, amplitude half of it (small signal)."""
    runs = []
    for f in frequency_grid(cfg):
        dur = cfg.settle_s + max(3.0 / f, cfg.measure_tc * cfg.tc_s)
        op = operating_rate(cfg, fs_rad_s)
        spec = f"sine:{op!r},{AMPLITUDE * op!r},{float(f)!r}"
        runs.append(Run(f"fr_{f:.9g}", cfg.sim(spec), cfg.estimator(), dur, cfg.settle_s))
    return runs


def _sine_fit(t: np.ndarray, y: np.ndarray, f: float) -> complex:
    w = 2.0 * math.pi * f * t
    a = np.column_stack([np.ones_like(t), np.sin(w), np.cos(w)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return complex(coef[1], coef[2])  # y ≈ c + Re((a + ib) e^{...}): gain·e^{iφ}·amp


def frequency_result(results: dict[str, RunResult], cfg: CampaignConfig,
                     fs_rad_s: float) -> dict[str, Any]:
    """Gain, phase, −3 dB bandwidth and group delay."""
    amp = AMPLITUDE * operating_rate(cfg, fs_rad_s)
    pts = []
    for name, r in results.items():
        if not name.startswith("fr_") or r.t.size < 4:
            continue
        fr_hz = float(name[3:])
        h = _sine_fit(r.t, r.y, fr_hz) / amp
        pts.append((fr_hz, abs(h), math.atan2(h.imag, h.real)))
    pts.sort()
    f = np.array([p[0] for p in pts])
    g = np.array([p[1] for p in pts])
    ph = np.unwrap(np.array([p[2] for p in pts]))
    gdb = 20.0 * np.log10(np.maximum(g, 1e-300))
    below = np.flatnonzero(gdb < -3.0103)
    f_mech = cfg.params.c2 / 2.0 * cfg.omega1 / (2.0 * math.pi)
    if below.size == 0:
        bw, bound = float(f[-1]), "lower"
    elif below[0] == 0:
        bw, bound = float(f[0]), "upper"
    else:
        i = int(below[0])
        lf = np.log(f[i - 1:i + 1])
        frac = (-3.0103 - gdb[i - 1]) / (gdb[i] - gdb[i - 1])
        bw, bound = float(math.exp(lf[0] + frac * (lf[1] - lf[0]))), "measured"
    delay = -float(ph[1] - ph[0]) / (2.0 * math.pi * float(f[1] - f[0]))
    method = next((r.method for r in results.values() if r.t.size), "")
    return {
        "bandwidth_3db_hz": bw, "bandwidth_bound": bound,
        "frequency_step_ratio": float(f[1] / f[0]) if f.size > 1 else None,
        "bandwidth_over_mech": bw / f_mech, "mechanical_bandwidth_hz": f_mech,
        "group_delay_s": delay, "group_delay_tau": delay * cfg.omega1,
        "estimator_method": method,
        "points": [{"f_hz": float(a), "gain": float(b), "gain_db": float(c),
                    "phase_deg": float(d) * DEG} for a, b, c, d in zip(f, g, gdb, ph,
                                                                        strict=True)],
    }


# ----------------------------------------------------------------------------- σ2

def sigma2_span(cfg: CampaignConfig) -> float:
    """The σ2 half-range of the sensitivity test."""
    return cfg.sigma2_span if cfg.sigma2_span is not None else cfg.params.c2 / 5.0


def sigma2_runs(cfg: CampaignConfig, fs_rad_s: float) -> list[Run]:
    """Device σ2 stepped about its nominal value at ± the operating rate."""
    span = sigma2_span(cfg)
    s0 = cfg.params.sigma2
    rate = operating_rate(cfg, fs_rad_s)
    return [_settled_run(cfg, f"s2_{k:+.4g}_{s:+d}", s * rate, cfg.measure_tc,
                         sigma2=s0 + k * span)
            for k in cfg.sigma2_steps for s in (1, -1)]


def sigma2_result(results: dict[str, RunResult], cfg: CampaignConfig,
                  fs_rad_s: float) -> dict[str, Any]:
    """Bias and scale factor per unit σ2, with (published) and without ((88)) correction."""
    span = sigma2_span(cfg)
    rate = operating_rate(cfg, fs_rad_s)
    out: dict[str, Any] = {"span": span, "rate_rad_s": rate,
                           "sigma2": [cfg.params.sigma2 + k * span for k in cfg.sigma2_steps]}
    for label, attr in (("corrected", "y"), ("uncorrected_88", "y88")):
        bias, sf = [], []
        for k in cfg.sigma2_steps:
            yp = float(getattr(results[f"s2_{k:+.4g}_+1"], attr).mean())
            yn = float(getattr(results[f"s2_{k:+.4g}_-1"], attr).mean())
            bias.append((yp + yn) / 2.0)
            sf.append((yp - yn) / (2.0 * rate))
        s2 = np.array(out["sigma2"])
        b_arr, k_arr = np.array(bias), np.array(sf)
        i0 = int(np.argmin(np.abs(s2 - cfg.params.sigma2)))
        out[label] = {
            "bias_rad_s": bias, "scale_factor": sf,
            "bias_per_sigma2_rad_s": float(np.polyfit(s2, b_arr, 1)[0]),
            "bias_per_sigma2_deg_h": float(np.polyfit(s2, b_arr, 1)[0]) * DEG_H,
            "scale_factor_per_sigma2": float(np.polyfit(s2, k_arr, 1)[0]),
            "max_bias_change_deg_h": float(np.max(np.abs(b_arr - b_arr[i0]))) * DEG_H,
            "max_scale_factor_change_ppm": float(np.max(np.abs(k_arr / k_arr[i0] - 1))) * 1e6,
        }
    return out


# ----------------------------------------------------------------------------- turn-on

def turn_on_run(cfg: CampaignConfig, fs_rad_s: float) -> Run:
    """The operating rate from the initial state, every estimate kept."""
    return Run("turn_on", cfg.sim(f"const:{operating_rate(cfg, fs_rad_s)!r}"), cfg.estimator(),
               cfg.settle_s + cfg.measure_tc * cfg.tc_s, 0.0)


def turn_on_result(r: RunResult, cfg: CampaignConfig) -> dict[str, Any]:
    """Time after which the estimate stays within 1 % of its settled value.

    ``bound``: ``"measured"`` (the first estimate of the final stretch within 1 %),
    ``"upper"`` (within 1 % from the first estimate on: at most its time) or ``"lower"``
    (still outside at the last estimate: at least its time).
    """
    final = float(np.mean(r.y[r.t >= cfg.settle_s]))
    out = np.flatnonzero(np.abs(r.y - final) > 0.01 * abs(final))
    if not out.size:
        t_on, bound = float(r.t[0]), "upper"
    elif out[-1] + 1 == r.t.size:
        t_on, bound = float(r.t[-1]), "lower"
    else:
        t_on, bound = float(r.t[out[-1] + 1]), "measured"
    return {"time_s": t_on, "bound": bound, "over_sense_tc": t_on / cfg.sense_tc_s,
            "settled_rad_s": final, "resolution_s": cfg.output_interval_s(),
            "criterion": "stays within 1 % of the mean after the start-up exclusion"}


# ----------------------------------------------------------------------------- all

def characterize(cfg: CampaignConfig, workers: int = 2, progress: Progress | None = None,
                 on_stage: Callable[[str, int], None] | None = None
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run the whole campaign; return (datasheet dict, arrays for the figures).

    The arrays: ``"allan"``, the static run's :class:`~gyro_ident.offline.allan.AllanFit`
    (None when a noise-free run's error is constant), ``"turn_on"``, that run's result.

    ``progress(name)`` is called after each run, ``on_stage(stage, runs)`` when a stage
    with a known number of runs starts (for a progress bar).
    """
    if cfg.params.omega1_rad_s is None:
        raise UsageError(missing_omega1_message(cfg.params))
    cfg.estimator()  # validate the readout settings before any run
    check_size(cfg, minimums=False)
    pool = make_pool(workers)
    try:
        static_fut: Future[RunResult] = submit(pool, static_run(cfg))
        if on_stage:
            on_stage("full scale", 0)
        fs = full_scale_test(cfg, pool, progress)
        fs_rad = fs["rate_rad_s"]
        sf_runs = scale_factor_runs(cfg, fs_rad)
        fr_runs = frequency_runs(cfg, fs_rad)
        s2_runs = sigma2_runs(cfg, fs_rad)
        on_run = turn_on_run(cfg, fs_rad)
        batch = [*sf_runs, *fr_runs, *s2_runs, on_run]
        if on_stage:
            on_stage("rate table, frequency response, σ2, turn-on", len(batch))
        res = run_all(batch, pool, progress)
        static_res = static_fut.result()
        if progress:
            progress("static")
    except BaseException:  # an error, KeyboardInterrupt, SystemExit (SIGTERM): stop now
        if pool is not None:
            stop_pool(pool)
        raise
    if pool is not None:
        pool.shutdown()
    static, fit = static_result(static_res, cfg)
    sheet = {
        "device": cfg.params.model_dump(),
        "readout": {"params": (cfg.readout_params or cfg.params).model_dump(),
                    "method": res[on_run.name].method,
                    "window_periods": cfg.window_periods,
                    "output_interval_s": cfg.output_interval_s()},
        "noise": cfg.noise.model_dump(),
        "settings": {"samples_per_period": cfg.samples_per_period,
                     "sample_rate_hz": cfg.samples_per_period
                     * drive_frequency_hz(cfg.params),
                     "settle_tc": cfg.settle_tc, "time_constant_s": cfg.tc_s,
                     "seed": cfg.seed},
        "full_scale": fs,
        "scale_factor": scale_factor_result(res, fs_rad),
        "static": static,
        "frequency_response": frequency_result(res, cfg, fs_rad),
        "sigma2_sensitivity": sigma2_result(res, cfg, fs_rad),
        "turn_on": turn_on_result(res[on_run.name], cfg),
    }
    arrays = {"allan": fit, "turn_on": res[on_run.name]}
    return sheet, arrays
