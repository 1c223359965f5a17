#!/usr/bin/env python3
"""Speed and accuracy of the simulator engines, measured side by side in one run.

Measures
--------
``max_rel_dev``
    Largest deviation of the ``full`` engine (20 samples per drive period, default
    substeps) from a scipy DOP853 rtol=1e-12 / atol=1e-15 reference of (10)-(11), over
    τ = 20000 of SET1 and of SET5, relative to each channel's amplitude (max |φ|, max |ϑ|).
``speedup_vs_scipy``
    Wall time of scipy ``solve_ivp`` (DOP853, Python right-hand side
    :func:`gyro_ident.model.equations.rhs`) at *matched accuracy* divided by the ``full``
    engine's wall time for the same samples. scipy runs at rtol 1e-9, 1e-10, 1e-11
    (atol = 1e-3·rtol); its time at the engine's deviation is interpolated log-log between
    them (clamped to the tested range, which favours scipy). The smallest ratio over the
    sets is reported.
``realtime_factor``
    ``full`` engine at SET1's physical scale (ω1 = 20000/1.32 rad/s), 20 samples per drive
    period (fs ≈ 48 kHz), one gyroscope, one thread, chunks of 0.1 s: simulated seconds per
    wall second (best of 5). ``realtime_factor_simulation`` is the same through
    :class:`gyro_ident.sim.simulation.GyroSimulation` (profile, casting), and
    ``realtime_factor_with_noise`` with every noise term on.
``msm_realtime_factor``
    The same for the ``msm`` engine.
``realtime_factor_default``, ``msm_realtime_factor_default``
    Each engine through :class:`gyro_ident.sim.simulation.GyroSimulation` in the default
    configuration (the paper's device: none of the device-error terms on).
``realtime_factor_all_terms``, ``msm_realtime_factor_all_terms``
    The same with every device-error term on (``all_terms`` in the JSON lists them):
    quadrature 100 °/s, Brownian force noise, a sense pilot tone, the PLL + AGC drive and
    a temperature ramp of σ2, c1, c2 and the drive resonance.
``gyros_x_samples_per_s``
    :class:`gyro_ident.sim.simulation.MultiGyroSimulation` with 1, 2, 4, 8 gyroscopes (threads =
    min(gyros, CPUs)): gyros × samples per wall second.

``--quick`` (< 60 s): uses references cached under bench/.cache/ (written by a full run)
when present, else computes them over τ = 2000 (``reference_span_tau`` in the JSON says
which); scipy is timed on SET1 over τ = 1000 only. JIT compilation is excluded (every
kernel runs once before timing; numba caches compiled code on disk).

The last line printed is a JSON object.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy

from gyro_ident.model.reference import integrate_full
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.device_errors import (
    BrownianConfig,
    PilotConfig,
    TemperatureConfig,
    kq_from_quadrature_rate,
)
from gyro_ident.sim.drive import DriveConfig
from gyro_ident.sim.engines import FullEngine, MsmEngine
from gyro_ident.sim.noise import NoiseConfig
from gyro_ident.sim.simulation import GyroSimulation, MultiGyroSimulation, SimConfig

SPP = 20
FULL_SPAN = 20000.0
QUICK_REF_SPAN = 2000.0
QUICK_SCIPY_SPAN = 1000.0
RTOLS = (1e-9, 1e-10, 1e-11)
CACHE = Path(__file__).resolve().parent / ".cache"

Arrays = tuple[np.ndarray, np.ndarray, np.ndarray]


def _grid(prm: GyroParams, span: float) -> np.ndarray:
    dt = 2.0 * math.pi / prm.p / SPP
    return np.arange(int(span / dt) + 1) * dt


def _cache_file(name: str, prm: GyroParams, span: float) -> Path:
    key = hashlib.sha256(
        (prm.model_dump_json() + f"|{span}|{SPP}|{scipy.__version__}").encode()
    ).hexdigest()[:12]
    return CACHE / f"ref_{name}_{int(span)}_{key}.npz"


def reference(name: str, span: float) -> Arrays:
    """DOP853 rtol=1e-12 reference samples (tau, phi, theta), cached on disk."""
    prm = preset(name)
    path = _cache_file(name, prm, span)
    if path.exists():
        with np.load(path) as f:
            return f["tau"], f["phi"], f["theta"]
    tau = _grid(prm, span)
    sol = integrate_full(prm, tau, rtol=1e-12, atol=1e-15)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, tau=tau, phi=sol.phi, theta=sol.theta)
    return tau, sol.phi, sol.theta


def rel_dev(phi: np.ndarray, theta: np.ndarray, ref_phi: np.ndarray,
            ref_theta: np.ndarray) -> float:
    return max(float(np.abs(phi - ref_phi).max() / np.abs(ref_phi).max()),
               float(np.abs(theta - ref_theta).max() / np.abs(ref_theta).max()))


WALL: dict[str, float] = {}  # wall-clock companions of the CPU-time measurements


def best_time(fn: Callable[[], object], repeat: int = 5, label: str = "",
              clock: Callable[[], float] = time.thread_time) -> float:
    """Best CPU time of ``repeat`` calls (this thread's CPU time by default).

    CPU time is what one core spends, unaffected by other processes sharing the machine;
    the best wall time is kept in :data:`WALL` under ``label``.
    """
    best = math.inf
    best_wall = math.inf
    for _ in range(repeat):
        w0 = time.perf_counter()
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    if label:
        WALL[label] = best_wall
    return best


def run_full(prm: GyroParams, n: int) -> tuple[np.ndarray, np.ndarray]:
    eng = FullEngine(prm, 2.0 * math.pi / prm.p / SPP)
    _, phi, theta = eng.run(eng.initial_state(), n, np.full(n, prm.omega_z),
                            np.full(n, prm.sigma2))
    return phi, theta


def scipy_matched_time(prm: GyroParams, tau: np.ndarray, ref_phi: np.ndarray,
                       ref_theta: np.ndarray, target_dev: float) -> dict[str, object]:
    devs, times = [], []
    for rtol in RTOLS:
        t0 = time.thread_time()
        sol = integrate_full(prm, tau, rtol=rtol, atol=rtol * 1e-3)
        times.append(time.thread_time() - t0)
        devs.append(rel_dev(sol.phi, sol.theta, ref_phi, ref_theta))
    ld = np.log(np.asarray(devs))
    lt = np.log(np.asarray(times))
    order = np.argsort(ld)
    x = float(np.clip(math.log(target_dev), ld.min(), ld.max()))
    matched = float(np.exp(np.interp(x, ld[order], lt[order])))
    return {"rtol": list(RTOLS), "dev": devs, "time_s": times, "matched_time_s": matched}


def realtime(engine_kind: str, seconds: float, chunk_s: float = 0.1) -> float:
    prm = preset("SET1")
    assert prm.omega1_rad_s is not None
    fs = SPP * prm.p * prm.omega1_rad_s / (2.0 * math.pi)
    dt_tau = prm.omega1_rad_s / fs
    eng: FullEngine | MsmEngine = (FullEngine(prm, dt_tau) if engine_kind == "full"
                                   else MsmEngine(prm, dt_tau))
    n = int(chunk_s * fs)
    chunks = round(seconds / chunk_s)
    wz = np.full(n, prm.omega_z)
    s2 = np.full(n, prm.sigma2)

    def go() -> None:
        st = eng.initial_state()
        for _ in range(chunks):
            st, _, _ = eng.run(st, n, wz, s2)  # type: ignore[arg-type]

    go()
    sim_s = chunks * n / fs
    cpu = best_time(go, label=f"realtime_{engine_kind}")
    WALL[f"realtime_{engine_kind}"] = sim_s / WALL[f"realtime_{engine_kind}"]
    return sim_s / cpu


def _sim_config(engine: str = "full", noise: NoiseConfig | None = None) -> SimConfig:
    prm = preset("SET1")
    assert prm.omega1_rad_s is not None
    fs = SPP * prm.p * prm.omega1_rad_s / (2.0 * math.pi)
    return SimConfig(params=prm, engine=engine, fs_hz=fs, noise=noise or NoiseConfig())  # type: ignore[arg-type]


QUADRATURE_DEG_S = 100.0
THERMAL_VARIANCE_RAD2 = 1e-14
RAMP_K = 40.0
#: The device-error terms of :func:`_all_terms_config` (reported as ``all_terms``).
ALL_TERMS = {
    "quadrature_deg_s": QUADRATURE_DEG_S,
    "brownian_thermal_variance_rad2": THERMAL_VARIANCE_RAD2,
    "pilot": "amplitude 0.1 f0 at p + 3 c2",
    "drive": "pll-agc",
    "temperature": f"ramp 0 -> {RAMP_K:g} K over 4 s: sigma2 +5e-4, c1 +10 %, Q +20 %, "
                   "eps1 2e-4",
}


def _all_terms_config(engine: str) -> SimConfig:
    """SET1 at 20 samples per period with every device-error term on (:data:`ALL_TERMS`)."""
    base = _sim_config(engine)
    prm = base.params
    assert prm.omega1_rad_s is not None
    prm = prm.replace(kq=kq_from_quadrature_rate(
        prm, math.radians(QUADRATURE_DEG_S) / prm.omega1_rad_s))
    return SimConfig.model_validate({
        **dict(base),
        "params": prm,
        "pilot": PilotConfig(amplitude=0.1 * prm.f0, frequency=prm.p + 3.0 * prm.c2),
        "brownian": BrownianConfig(thermal_variance_rad2=THERMAL_VARIANCE_RAD2),
        "drive": DriveConfig(mode="pll-agc"),
        "temperature": TemperatureConfig(
            profile=f"ramp:0,0,4,{RAMP_K}", sigma2_per_k=5e-4 / RAMP_K,
            c1_per_k=0.1 / RAMP_K, c2_per_k=(1.0 / 1.2 - 1.0) / RAMP_K,
            drive_detuning_per_k=2e-4 / RAMP_K),
    })


def realtime_simulation(seconds: float, noise: NoiseConfig | None = None,
                        label: str = "sim", config: SimConfig | None = None) -> float:
    cfg = config if config is not None else _sim_config(noise=noise)
    n = int(0.1 / cfg.dt)
    chunks = round(seconds / 0.1)

    def go() -> None:
        sim = GyroSimulation(cfg, "bench")
        for _ in range(chunks):
            sim.next_chunk(n)

    go()
    sim_s = chunks * n * cfg.dt
    cpu = best_time(go, label=label)
    WALL[label] = sim_s / WALL[label]
    return sim_s / cpu


def _advance(multi: MultiGyroSimulation, n: int, chunks: int) -> None:
    for _ in range(chunks):
        multi.next_chunks(n)


def multi_gyro(counts: tuple[int, ...],
               chunks: int) -> tuple[dict[str, float], dict[str, float]]:
    """gyros × samples per wall second and per CPU second (all threads)."""
    cfg = _sim_config()
    n = int(0.1 / cfg.dt)
    out = {}
    per_cpu = {}
    cpus = os.cpu_count() or 1
    for count in counts:
        multi = MultiGyroSimulation(cfg, [f"g{i}" for i in range(count)],
                                    threads=min(count, cpus))
        try:
            multi.next_chunks(n)
            cpu = best_time(functools.partial(_advance, multi, n, chunks), 3,
                            label="multi", clock=time.process_time)
        finally:
            multi.close()
        out[str(count)] = count * chunks * n / WALL["multi"]
        per_cpu[str(count)] = count * chunks * n / cpu
    return out, per_cpu


def _warm_up() -> None:
    """Load or compile every kernel (both engines, noise, device-error terms), untimed."""
    run_full(preset("SET5"), 50)
    realtime("msm", 0.01, 0.005)
    realtime_simulation(0.2, NoiseConfig(bias_instability=1.0, rate_random_walk=1.0), "warm")
    for engine in ("full", "msm"):
        realtime_simulation(0.2, label="warm", config=_all_terms_config(engine))


def _scipy_comparison(name: str, prm: GyroParams, ref: Arrays,
                      quick: bool) -> tuple[dict[str, object], float]:
    """scipy at the full engine's accuracy on ``ref``: (the ``scipy`` entry, speed-up).

    ``quick`` limits the comparison to the first :data:`QUICK_SCIPY_SPAN` of ``ref``.
    """
    tau, rphi, rtheta = ref
    s_n = tau.size if not quick else int(QUICK_SCIPY_SPAN / (tau[1] - tau[0])) + 1
    t_ours = best_time(functools.partial(run_full, prm, s_n), label="ours")
    o_phi, o_theta = run_full(prm, s_n)
    dev_s = rel_dev(o_phi, o_theta, rphi[:s_n], rtheta[:s_n])
    info = scipy_matched_time(prm, tau[:s_n], rphi[:s_n], rtheta[:s_n], dev_s)
    info.update(span_tau=float(tau[s_n - 1]), full_engine_time_s=t_ours, full_engine_dev=dev_s)
    speedup = float(info["matched_time_s"]) / t_ours  # type: ignore[arg-type]
    print(f"{name}: scipy matched {info['matched_time_s']:.3f} s vs full engine "
          f"{t_ours * 1e3:.2f} ms -> {speedup:.0f}x", file=sys.stderr)
    return info, speedup


@dataclass
class _Accuracy:
    """Per parameter set: reference span, full-engine deviation, scipy speed-up and info."""

    spans: dict[str, float] = field(default_factory=dict)
    devs: dict[str, float] = field(default_factory=dict)
    speedups: dict[str, float] = field(default_factory=dict)
    scipy_info: dict[str, dict[str, object]] = field(default_factory=dict)


def _accuracy(quick: bool) -> _Accuracy:
    """Deviation of the full engine on SET1 and SET5, and scipy speed-ups (SET1 if quick)."""
    acc = _Accuracy()
    for name in ("SET1", "SET5"):
        prm = preset(name)
        span = FULL_SPAN
        if quick and not _cache_file(name, prm, FULL_SPAN).exists():
            span = QUICK_REF_SPAN
        tau, rphi, rtheta = reference(name, span)
        acc.spans[name] = span
        phi, theta = run_full(prm, tau.size)
        acc.devs[name] = rel_dev(phi, theta, rphi, rtheta)
        print(f"{name}: full engine max rel dev {acc.devs[name]:.3e} over tau={span:g}",
              file=sys.stderr)
        if quick and name != "SET1":
            continue
        acc.scipy_info[name], acc.speedups[name] = _scipy_comparison(
            name, prm, (tau, rphi, rtheta), quick)
    return acc


@dataclass
class _Realtime:
    """Simulated seconds per CPU second per configuration, and multi-gyro throughput."""

    full: float
    msm: float
    simulation: float
    noise: float
    all_terms: float
    msm_default: float
    msm_all_terms: float
    gyros: dict[str, float]
    gyros_cpu: dict[str, float]


def _realtime_factors(quick: bool) -> _Realtime:
    """Time each engine and simulation configuration (fewer multi-gyro chunks if quick)."""
    rt = realtime("full", 2.0)
    rt_msm = realtime("msm", 20.0)
    rt_sim = realtime_simulation(2.0, label="sim")
    noisy = NoiseConfig(drive_noise_density=1e-9, sense_noise_density=1e-9,
                        bias_instability=0.01, rate_random_walk=0.01, adc_bits=20,
                        adc_full_scale=0.05, sigma2_drift_per_s=1e-5)
    rt_noise = realtime_simulation(2.0, noisy, label="noise")
    rt_all = realtime_simulation(2.0, label="all_terms", config=_all_terms_config("full"))
    rt_msm_default = realtime_simulation(20.0, label="msm_default", config=_sim_config("msm"))
    rt_msm_all = realtime_simulation(20.0, label="msm_all_terms",
                                     config=_all_terms_config("msm"))
    gyros, gyros_cpu = multi_gyro((1, 2, 4, 8), chunks=3 if quick else 10)
    print(f"realtime: full {rt:.0f}x, simulation {rt_sim:.0f}x, with noise {rt_noise:.0f}x, "
          f"msm {rt_msm:.0f}x", file=sys.stderr)
    print(f"simulation, default vs all device-error terms: full {rt_sim:.0f}x vs "
          f"{rt_all:.0f}x, msm {rt_msm_default:.0f}x vs {rt_msm_all:.0f}x", file=sys.stderr)
    return _Realtime(rt, rt_msm, rt_sim, rt_noise, rt_all, rt_msm_default, rt_msm_all,
                     gyros, gyros_cpu)


def _wall_figures() -> dict[str, float]:
    """The ``wall`` entry: wall-clock companions of the realtime factors, from :data:`WALL`."""
    return {"realtime_factor": WALL["realtime_full"], "msm_realtime_factor":
            WALL["realtime_msm"], "realtime_factor_simulation": WALL["sim"],
            "realtime_factor_with_noise": WALL["noise"],
            "realtime_factor_default": WALL["sim"],
            "realtime_factor_all_terms": WALL["all_terms"],
            "msm_realtime_factor_default": WALL["msm_default"],
            "msm_realtime_factor_all_terms": WALL["msm_all_terms"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="finish in under a minute")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    _warm_up()  # load or compile every kernel before any timing
    result: dict[str, object] = {"quick": args.quick, "samples_per_period": SPP}
    acc = _accuracy(args.quick)
    rt = _realtime_factors(args.quick)

    result.update(
        speedup_vs_scipy=min(acc.speedups.values()),
        realtime_factor=rt.full,
        msm_realtime_factor=rt.msm,
        max_rel_dev=max(acc.devs.values()),
        gyros_x_samples_per_s=rt.gyros,
        gyros_x_samples_per_cpu_s=rt.gyros_cpu,
        clock="CPU time of the simulating thread(s); wall-clock figures under 'wall'",
        wall=_wall_figures(),
        realtime_factor_simulation=rt.simulation,
        realtime_factor_with_noise=rt.noise,
        realtime_factor_default=rt.simulation,
        realtime_factor_all_terms=rt.all_terms,
        msm_realtime_factor_default=rt.msm_default,
        msm_realtime_factor_all_terms=rt.msm_all_terms,
        all_terms=ALL_TERMS,
        rel_dev_by_set=acc.devs,
        reference_span_tau=acc.spans,
        speedup_by_set=acc.speedups,
        scipy=acc.scipy_info,
        fs_hz=SPP * preset("SET1").p * (preset("SET1").omega1_rad_s or 0.0) / (2 * math.pi),
        cpus=os.cpu_count(),
        wall_s=time.perf_counter() - t_start,
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
