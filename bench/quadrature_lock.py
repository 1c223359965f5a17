#!/usr/bin/env python3
"""Lock-in bench: quadrature-dominated devices from a cold start, told the wrong c2, σ2, kq.

    python bench/quadrature_lock.py --quick      # < 60 s; last line: JSON

Devices (dimensionless, τ = ω1 t; docs/device-errors.md)
--------------------------------------------------------
The device class every real MEMS gyroscope belongs to: quadrature larger than the rate.
(E1)–(E2) integrated by the ``full`` engine at 16 samples per drive period,
c1 = c2 = 5e-4, f0 = 4.5e-6, α1 = α2 = 1, j3 = 1, open-loop drive at p = 1, σ2 = 1e-4,
the sense at rest and the drive at rest at τ = 0. Each variant sets

* the quadrature ωq = kq/p as a multiple of the rate (10×, 100×): ωz = ωq/ratio;
* the hybridisation kq²/(c1 c2) (0.001 … 0.1): kq = √(h c1 c2);
* the pilot fp = 2e-6 at pp = p + m c2 (m = 2 … 5);
* white pick-off noise of σ per sample on both channels (2e-6, 2e-5).

The estimator (``gyro_ident.estimator.pipeline.step``, the default dynamic readout, chunks
of 1,024 samples) is told the pilot tone exactly and a nominal device: c2 10 % high,
σ2 = 0, kq = 0. Scenario: constant for ``LOCK_SPAN`` = 60,000 τ (15 sense time
constants 2/c2), then a temperature ramp that moves c2 by +20 % and σ2 by +2e-4 over
80,000 τ (20 × 2/c2) and stops, then 40,000 τ constant.

Keys (per variant, under ``variants``; the worst case over them at the top level)
----------------------------------------------------------------------------------
``lock_time_over_sense_tc``   from the start until the published c2 is within 0.1 %
                              and σ2 within 1e-6 of the truth and they stay there (to
                              the ramp's start), in sense time constants 2/c2; None if
                              never
``segments``                  ``before_lock``, ``locked`` (to the ramp), ``ramp``,
                              ``after_ramp``: ``rate_median_rel_err``,
                              ``rate_beyond_3std`` (the fraction of published ωz more
                              than 3 published std from the truth), ``rate_rms_z`` (the
                              rms of |error|/std: 1 for a std neither too small nor too
                              large), ``c2_max_rel_err``,
                              ``sigma2_max_abs_err``, ``kq_median_rel_err``
``beyond_3std_whole_run``     the same fraction over every estimate, start-up included
``floor``                     closed forms from the noise σ: ``c2_rel`` and ``sigma2``,
                              the std of c2 and σ2 from the pilot phasor over 8
                              drive–pilot beats (the block of the issue's hold-out; the
                              trends average a constant device over a few 2-beat
                              blocks): with Y = F/Z the
                              sense operator at pp, a phasor measured from N samples has
                              the std σ√(2/N) per component, so std(Im Y) = std(Re Y) =
                              |Y|² σ √(2/N)/fp, c2 = Im Y/pp, σ2 = (√(Re Y + pp²) − 1);
                              ``rate_rel``, what those move ωz by through (E12),
                              |R| √((2 std σ2)² + (p std c2)²)/(p |ωz|), R = Bϑ/Bφ of
                              the steady state; ``lock_time_over_sense_tc``, the
                              noise-limited lock: the span over which those std fall
                              to the lock bounds (the start-up's free oscillation,
                              decaying as e^{−c2 τ/2}, is not in it);
                              ``ramp_kink_c2_rel`` and ``ramp_kink_sigma2``, the error
                              when a ramp's start or stop (slope s) is first seen: an
                              estimator with the phasor's information (std k/√t over t,
                              k = the 8-beat std × √(8 beats in τ)) tells a bend once the
                              line it leaves is 3 end-point std (2 k/√t each) off,
                              s t = 6 k/√t, so the error then is s t = s (6 k/s)^{2/3}
``us_per_estimate``           the pipeline's wall time per published estimate, with the
                              pilot stage (``_pilot``) and without a pilot on the same
                              device (``_no_pilot``), measured side by side
``ramp_over_kink_floor``      the largest c2 and σ2 errors of the ramp and after it,
                              over their ``ramp_kink_*`` floors (top level: the worst,
                              ``ramp_over_kink_floor_max``)
``targets_out_of_reach``      per variant, the targets its floors exceed
``targets_met``               lock ≤ 8, c2 locked ≤ 3× its floor, c2 during and after
                              the ramp ≤ 0.3 %, σ2 ≤ 3e-6, rate median after lock ≤ 3 %
                              at 10× quadrature, beyond 3 std ≤ 3 % whole run and in
                              every segment
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gyro_ident.estimator.device.pilot import PilotTone
from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams
from gyro_ident.sim.simulation import GyroSimulation, make_config

SPP = 16
DT = 2.0 * math.pi / SPP
C1 = C2 = 5e-4
SIGMA2 = 1e-4
FP = 2e-6
TC = 2.0 / C2  # sense time constant, τ
LOCK_SPAN = 60_000.0
RAMP_SPAN = 80_000.0
AFTER_SPAN = 40_000.0
RAMP_K = 20.0  # ΔT over the ramp, K
CHUNK = 1024
LOCK_C2_REL, LOCK_SIGMA2 = 1e-3, 1e-6
#: issue 20's targets: lock within this many sense time constants; c2 (relative) and σ2
#: errors during and after the ramp
TARGET_LOCK_TC, TARGET_RAMP_C2_REL, TARGET_RAMP_SIGMA2 = 8.0, 3e-3, 3e-6


@dataclass(frozen=True)
class Variant:
    """One device of the class."""

    quadrature_over_rate: float
    hybridisation: float  # kq²/(c1 c2)
    pilot_c2: float  # pp = p + pilot_c2 · c2
    noise: float  # pick-off σ per sample

    @property
    def name(self) -> str:
        return (f"q{self.quadrature_over_rate:g}_h{self.hybridisation:g}"
                f"_pp{self.pilot_c2:g}_n{self.noise:g}")

    def device(self) -> GyroParams:
        kq = math.sqrt(self.hybridisation * C1 * C2)
        return GyroParams(sigma1=0.0, sigma2=SIGMA2, f0=4.5e-6, alpha1=1.0, alpha2=1.0, c1=C1,
                          c2=C2, omega_z=kq / self.quadrature_over_rate, j3=1.0, kq=kq)

    def tone(self) -> PilotTone:
        return PilotTone(amplitude=FP, frequency=1.0 + self.pilot_c2 * C2, phase_rad=0.0)


def _sim(v: Variant, pilot: bool, ramp: bool) -> GyroSimulation:
    prm = v.device()
    density = v.noise * math.sqrt(DT)  # white noise of σ per sample
    end = LOCK_SPAN + RAMP_SPAN
    temperature = dict(profile=f"ramp:{LOCK_SPAN!r},0,{end!r},{RAMP_K!r}",
                       sigma2_per_k=2e-4 / RAMP_K, c2_per_k=0.2 / RAMP_K) if ramp else None
    return GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=SPP,
        pilot=v.tone().model_dump() if pilot else None, temperature=temperature,
        noise=dict(drive_noise_density=density, sense_noise_density=density)), "b")


def _told(v: Variant, pilot: bool) -> EstimatorConfig:
    prm = v.device()
    told = prm.replace(c2=1.1 * C2, sigma2=0.0, kq=0.0, omega_z=0.0)
    return EstimatorConfig(params=told, pilot={"tone": v.tone()} if pilot else None)


def run(v: Variant, pilot: bool = True, ramp: bool = True, span: float | None = None
        ) -> dict[str, np.ndarray]:
    """Simulate and estimate; per estimate its τ and the published values, with the
    truth interpolated to its τ, and the pipeline's wall time."""
    total = span if span is not None else LOCK_SPAN + RAMP_SPAN + AFTER_SPAN
    sim = _sim(v, pilot, ramp)
    cfg = _told(v, pilot)
    st = initial_state("b")
    cols: dict[str, list[float]] = {k: [] for k in (
        "tau", "wz", "std", "c2", "s2", "wq")}
    truth: dict[str, list[float]] = {k: [] for k in ("tau", "c2", "s2")}
    wall = 0.0
    n = 0
    while n * DT < total:
        c = sim.next_chunk(CHUNK)
        ch = Chunk(gyro_id="b", seq=c.seq, t0=c.t0, dt=c.dt, time_unit=c.time_unit,
                   drive=c.drive, sense=c.sense, p=c.drive_frequency)
        t0 = time.perf_counter()
        st, ests = step(st, ch, cfg)
        wall += time.perf_counter() - t0
        truth["tau"].append((n + 0.5 * CHUNK) * DT)
        truth["c2"].append(float(c.c2_true.mean()) if c.c2_true is not None else C2)
        truth["s2"].append(float(c.sigma2_true.mean()))
        n += CHUNK
        for e in ests:
            cols["tau"].append(e.tau)
            cols["wz"].append(e.omega_z)
            cols["std"].append(e.omega_z_std)
            cols["c2"].append(e.c2_est if e.c2_est is not None else math.nan)
            cols["s2"].append(e.sigma2_est)
            cols["wq"].append(e.quadrature if e.quadrature is not None else math.nan)
    out = {k: np.asarray(val, dtype=np.float64) for k, val in cols.items()}
    tt = np.asarray(truth["tau"])
    out["c2_true"] = np.interp(out["tau"], tt, np.asarray(truth["c2"]))
    out["s2_true"] = np.interp(out["tau"], tt, np.asarray(truth["s2"]))
    out["wall_s"] = np.asarray(wall)
    return out


def floors(v: Variant) -> dict[str, float]:
    """The closed-form floors of the module docstring."""
    prm = v.device()
    tone = v.tone()
    pp = tone.frequency
    w = 1.0 + SIGMA2
    y = complex(w * w - pp * pp, C2 * pp)  # the sense operator at pp (E10)
    n8 = 8.0 * 2.0 * math.pi / (abs(pp - 1.0) * DT)  # samples in 8 beats
    std_y = abs(y) ** 2 * v.noise * math.sqrt(2.0 / n8) / FP
    c2_std = std_y / pp
    s2_std = std_y / (2.0 * w)
    d = complex(w * w - 1.0, C2)  # D of (E12) at p = 1 (the cubic's softening left out)
    r = -(prm.kq + 1j * prm.omega_z) / d  # R = Bϑ/Bφ, steady state
    rate_rel = abs(r) * math.hypot(2.0 * s2_std, c2_std) / abs(prm.omega_z)
    # noise-limited lock: the span over which the c2 and σ2 std (∝ 1/√N) fall to the
    # lock bounds
    n_c2 = n8 * (c2_std / (LOCK_C2_REL * C2)) ** 2
    n_s2 = n8 * (s2_std / LOCK_SIGMA2) ** 2
    lock_tc = max(n_c2, n_s2) * DT / TC
    # a ramp's start or stop: seen once the line it bends away from is 3 of its end
    # value's std (2× a window's mean's) off, s t = 6 k/√t, k = std √(window τ)
    t8 = n8 * DT
    kink = {name: ramp * (6.0 * std * math.sqrt(t8) / ramp) ** (2.0 / 3.0)
            for name, std, ramp in (("c2", c2_std, 0.2 * C2 / RAMP_SPAN),
                                    ("sigma2", s2_std, 2e-4 / RAMP_SPAN))}
    return {"c2_rel": c2_std / C2, "sigma2": s2_std, "rate_rel": rate_rel,
            "lock_time_over_sense_tc": lock_tc, "ramp_kink_c2_rel": kink["c2"] / C2,
            "ramp_kink_sigma2": kink["sigma2"]}


def _segment(d: dict[str, np.ndarray], m: np.ndarray, v: Variant) -> dict[str, Any]:
    prm = v.device()
    if not m.any():
        return {"estimates": 0}
    wz = prm.omega_z
    err = d["wz"][m] / wz - 1.0
    z = np.abs(d["wz"][m] - wz) / d["std"][m]
    c2e = np.abs(d["c2"][m] / d["c2_true"][m] - 1.0)
    s2e = np.abs(d["s2"][m] - d["s2_true"][m])
    wq = d["wq"][m]
    kq_err = np.abs(wq * prm.p / prm.kq - 1.0)
    return {"estimates": int(m.sum()),
            "rate_median_rel_err": float(np.median(np.abs(err))),
            "rate_beyond_3std": float(np.mean(z > 3.0)),
            "rate_rms_z": float(np.sqrt(np.mean(z * z))),
            "c2_max_rel_err": float(np.nanmax(c2e)),
            "c2_median_rel_err": float(np.nanmedian(c2e)),
            "sigma2_max_abs_err": float(np.nanmax(s2e)),
            "kq_median_rel_err": (float(np.nanmedian(kq_err)) if np.isfinite(kq_err).any()
                                  else None)}


def locked_from(tau: np.ndarray, c2_rel_err: np.ndarray, sigma2_err: np.ndarray
                ) -> float | None:
    """The first τ from which c2 (relative error) and σ2 stay within the lock bounds
    (:data:`LOCK_C2_REL`, :data:`LOCK_SIGMA2`) to the last estimate, or None."""
    ok = (np.abs(c2_rel_err) <= LOCK_C2_REL) & (np.abs(sigma2_err) <= LOCK_SIGMA2)
    if not ok.size or not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    return float(tau[first])


def lock_time(d: dict[str, np.ndarray]) -> float | None:
    """τ from which c2 and σ2 stay within the lock bounds up to the ramp's start, or None."""
    m = d["tau"] < LOCK_SPAN
    return locked_from(d["tau"][m], d["c2"][m] / d["c2_true"][m] - 1.0,
                       d["s2"][m] - d["s2_true"][m])


def evaluate(v: Variant) -> dict[str, Any]:
    """One variant's report."""
    d = run(v)
    lock = lock_time(d)
    tau = d["tau"]
    lock_at = lock if lock is not None else LOCK_SPAN
    ramp_end = LOCK_SPAN + RAMP_SPAN
    segs = {"before_lock": tau < lock_at,
            "locked": (tau >= lock_at) & (tau < LOCK_SPAN),
            "ramp": (tau >= LOCK_SPAN) & (tau < ramp_end),
            "after_ramp": tau >= ramp_end}
    z = np.abs(d["wz"] - v.device().omega_z) / d["std"]
    segments = {k: _segment(d, m, v) for k, m in segs.items()}
    fl = floors(v)
    over = {name: _ramp_worst(segments, key, math.nan) / fl[f]
            for name, key, f in (("c2", "c2_max_rel_err", "ramp_kink_c2_rel"),
                                 ("sigma2", "sigma2_max_abs_err", "ramp_kink_sigma2"))}
    return {"lock_time_over_sense_tc": None if lock is None else lock / TC,
            "segments": segments,
            "beyond_3std_whole_run": float(np.mean(z > 3.0)),
            "floor": fl, "ramp_over_kink_floor": over, "estimates": int(tau.size),
            "us_per_estimate_pilot": float(d["wall_s"]) / max(tau.size, 1) * 1e6}


def cost(v: Variant, span: float) -> dict[str, float]:
    """Pipeline µs per estimate with and without the pilot stage, side by side (the
    device without a pilot tone in the signal for the second)."""
    a = run(v, pilot=True, ramp=False, span=span)
    b = run(v, pilot=False, ramp=False, span=span)
    return {"us_per_estimate_pilot": float(a["wall_s"]) / a["tau"].size * 1e6,
            "us_per_estimate_no_pilot": float(b["wall_s"]) / b["tau"].size * 1e6}


def _ramp_worst(segments: dict[str, dict[str, Any]], key: str, missing: float) -> float:
    """The larger of ``key`` during the ramp and after it (``missing`` where a segment
    has none)."""
    return max(segments[k].get(key, missing) for k in ("ramp", "after_ramp"))


def _targets(rep: dict[str, Any], v: Variant) -> dict[str, bool]:
    s = rep["segments"]
    lock = rep["lock_time_over_sense_tc"]
    fl = rep["floor"]
    seg_ok = all(seg.get("rate_beyond_3std", 0.0) <= 0.03 for seg in s.values())
    out = {
        "lock_8_tc": lock is not None and lock <= TARGET_LOCK_TC,
        "c2_locked_3x_floor": s["locked"].get("c2_median_rel_err", math.inf)
        <= 3.0 * fl["c2_rel"],
        "c2_ramp_0.3pct": _ramp_worst(s, "c2_max_rel_err", math.inf) <= TARGET_RAMP_C2_REL,
        "sigma2_ramp_3e-6": _ramp_worst(s, "sigma2_max_abs_err", math.inf)
        <= TARGET_RAMP_SIGMA2,
        "beyond_3std_3pct": rep["beyond_3std_whole_run"] <= 0.03 and seg_ok,
    }
    if v.quadrature_over_rate <= 10.0:
        out["rate_after_lock_3pct"] = s["locked"].get("rate_median_rel_err", math.inf) <= 0.03
    return out


def _out_of_reach(rep: dict[str, Any]) -> list[str]:
    """The targets of :func:`_targets` that the variant's closed-form floors exceed."""
    fl = rep["floor"]
    return [k for k, floor, target in (
        ("lock_8_tc", fl["lock_time_over_sense_tc"], TARGET_LOCK_TC),
        ("c2_ramp_0.3pct", fl["ramp_kink_c2_rel"], TARGET_RAMP_C2_REL),
        ("sigma2_ramp_3e-6", fl["ramp_kink_sigma2"], TARGET_RAMP_SIGMA2)) if floor > target]


def variants(quick: bool) -> list[Variant]:
    """The device grid: four corners and the hold-out's device in quick mode."""
    if quick:
        return [Variant(10.0, 0.04, 3.0, 2e-6), Variant(100.0, 0.04, 3.0, 2e-6),
                Variant(10.0, 0.1, 2.0, 2e-5), Variant(10.0, 0.001, 5.0, 2e-6)]
    return [Variant(q, h, m, n) for q, h, m, n in itertools.product(
        (10.0, 100.0), (0.001, 0.04, 0.1), (2.0, 3.0, 5.0), (2e-6, 2e-5))]


def _worst(reports: dict[str, dict[str, Any]]) -> dict[str, Any]:
    locks = [r["lock_time_over_sense_tc"] for r in reports.values()]
    worst: dict[str, Any] = {
        "lock_time_over_sense_tc_max": (None if any(x is None for x in locks)
                                        else max(locks)),
        "beyond_3std_whole_run_max": max(r["beyond_3std_whole_run"] for r in reports.values()),
    }
    for seg in ("before_lock", "locked", "ramp", "after_ramp"):
        for key in ("rate_beyond_3std", "rate_median_rel_err", "c2_max_rel_err",
                    "sigma2_max_abs_err"):
            vals = [r["segments"][seg].get(key) for r in reports.values()]
            vals = [x for x in vals if x is not None]
            if vals:
                worst[f"{seg}_{key}_max"] = max(vals)
    return worst


def main(argv: list[str] | None = None) -> int:
    """Run the bench; the last line printed is a JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="four variants (< 60 s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    reports: dict[str, dict[str, Any]] = {}
    targets: dict[str, dict[str, bool]] = {}
    for v in variants(args.quick):
        rep = evaluate(v)
        reports[v.name] = rep
        targets[v.name] = _targets(rep, v)
        sys.stderr.write(f"{v.name}: lock {rep['lock_time_over_sense_tc']} tc, "
                         f"beyond 3 std {rep['beyond_3std_whole_run']:.4f}\n")
    res: dict[str, Any] = _worst(reports)
    res["cost"] = cost(variants(True)[0], 60_000.0)
    res["targets_met"] = {k: all(t.get(k, True) for t in targets.values())
                          for k in next(iter(targets.values()))}
    res["targets_missed_by"] = {n: [k for k, ok in t.items() if not ok]
                                for n, t in targets.items() if not all(t.values())}
    res["targets_out_of_reach"] = {n: out for n, r in reports.items()
                                   if (out := _out_of_reach(r))}
    res["ramp_over_kink_floor_max"] = {
        k: max(r["ramp_over_kink_floor"][k] for r in reports.values())
        for k in ("c2", "sigma2")}
    res["variants"] = reports
    res.update(quick=args.quick, wall_s=time.perf_counter() - t0)
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
