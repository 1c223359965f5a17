#!/usr/bin/env python3
"""Honesty bench: how often the published rate lies more than 3 published std from the truth.

    python bench/honesty.py --quick      # < 60 s; last line: JSON

Cases (a fixed, seeded list; :func:`cases`)
-------------------------------------------
The paper presets (``gyro_ident.params.preset``) integrated by the ``full`` engine at 20
samples per drive period, in chunks of 1,000 samples, with white pick-off noise of the
one-sided density ``d`` on both channels (0, 1e-6 or 1e-5; seeded by the case's seed
and the gyro id ``g``) and the rate profile of the case; the estimator
(``gyro_ident.estimator.pipeline.step``, its default configuration) is told the device
exactly unless the case says otherwise. A case's name gives its preset, profile and d.
W is the preset's ωz (SET4, whose preset rate is 0: W = 2e-4), L the run length; rates
and times are handed to the simulator in rad/s and s where the preset has ω1 (SET1).

* every preset SET1 … SET6 at the constant rate W;
* SET5 with a step W → −W at 0.4 L, a ramp W → −W from 0.3 L to 0.9 L, and sines
  W + 0.5 W sin(2π f τ) at 0.5 and 3 times the sense bandwidth c2/2 (2π f = k c2/2);
* SET5 with the quadrature kq = 3 and 10 times the rate (kq = k W p), told exactly, no
  pilot tone;
* SET5 with σ2 = 1e-4, told σ2 = 0 (and, beside it, told σ2 = 1e-4);
* SET2 with a step −W → 2W at 0.4 L (the noise-free linear device).

The full mode (no ``--quick``) adds a second seed of every noisy case and a few more
(SET1 with a step, SET3 noise-free, SET5 with kq = 5 and 10 at d = 1e-5, sines at 0.1 and
1 times c2/2, SET4 with a step): 45 cases, about a minute.

Truth and statistics
--------------------
The truth of an estimate is the simulator's ``omega_z_true`` (the measurand) averaged over
the samples of the estimate's demodulation block: the ``n_samples`` samples centred on
its ``tau``. err = ωz − truth, z = |err| / ``omega_z_std``. Estimates carrying the
``settling`` warning are excluded unless a key says otherwise; non-finite ωz or std are
counted and left out of every statistic.

Keys (per case, under ``cases``)
--------------------------------
``beyond_3std``           fraction of the estimates (settling excluded) with z > 3; a
                          Gaussian error of the published std gives 0.27 %; None when
                          every estimate is settling
``beyond_3std_all``       the same over every finite estimate, settling included
``rms_z``                 rms of z (settling excluded): 1 for a std neither too small nor
                          too large; one estimate far out (the block across a step) can
                          dominate it
``median_rel_err``        median |err| / |W| (settling excluded; relative to the case's
                          rate scale W, not to the truth, which crosses 0 on the ramp)
``median_std_rel``        median published std / |W| (settling excluded)
``estimates``             every estimate published; ``settling`` of them flagged settling,
                          ``nonfinite`` of them with a non-finite ωz or std
``warnings_on_bad``       per warning code, how many of the estimates beyond 3 std
                          (settling excluded) carry it; ``bad_unwarned``: how many of
                          those carry no warning at all
``floor_median_err_rel``  the physical floor of the case: the median |err| / |W|
                          (settling excluded) of the same case (device, told parameters,
                          profile, seed, length) with the pick-off noise off; what the
                          estimator gets wrong with no noise to blame (readout bias, the
                          lag behind a moving rate). For a noise-free case it is the
                          case's own ``median_rel_err``. None if that run has no settled
                          estimate
``floor_rms_err_rel``     the rms of the same errors; dominated by a few estimates (the
                          first ones after start-up and the blocks across a step, which
                          publish a large std), so the ratio below uses the median
``floor_over_median_std`` ``floor_median_err_rel`` / ``median_std_rel``. An honest std
                          has median |err| ≈ 0.67 std: near or above that the noise-free
                          error alone uses the std up, and above 3 a typical estimate lies
                          beyond 3 std with no noise at all
``error``                 only when the case raised: the exception

No closed-form noise floor (a Cramér–Rao bound) is given: the published std *is* the
estimator's claim of its noise floor, and what this bench checks is that claim against the
truth; a bound that holds for every preset (SET1's and SET4's nonlinear, multi-harmonic
responses, SET2 far from steady state) is not cheap to state.

Top-level keys
--------------
``beyond_3std_max``       the largest ``beyond_3std`` over the cases (None values left out)
``beyond_3std_all_max``   the largest ``beyond_3std_all``
``worst_case``            the name of the case with ``beyond_3std_max``
``cases_over_3pct``       the names of the cases with ``beyond_3std`` > 3 %, worst first
``cases_all_settling``    the names of the cases whose every estimate is settling
``cases_failed``          the names of the cases that raised
``wall_s``                the bench's wall time, s
``quick``                 whether ``--quick`` was given
``cases``                 the per-case reports above, by name
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.simulation import GyroSimulation, make_config

SPP = 20  # samples per drive period
CHUNK = 1000  # samples per chunk
SET4_RATE = 2e-4  # SET4's preset rate is 0
BAD_Z = 3.0
OVER = 0.03  # cases_over_3pct
D_LO, D_HI = 1e-6, 1e-5  # the pick-off noise densities besides 0
GYRO = "g"  # the gyro id (it seeds the noise with the case's seed)


@dataclass(frozen=True)
class Case:
    """One device, what the estimator is told, one rate profile, one noise level.

    ``profile`` is (kind, args) in units of W and L: ``("const", (k,))`` k W;
    ``("step", (f, k0, k1))`` k0 W, then k1 W from f L on; ``("ramp", (f0, k0, f1, k1))``
    k0 W to f0 L, linear to k1 W at f1 L, then constant; ``("sine", (km, ka, b))``
    km W + ka W sin(b (c2/2) τ). ``kq_over_rate`` sets the device's kq = k W p."""

    name: str
    base: str
    profile: tuple[str, tuple[float, ...]]
    density: float
    n_chunks: int
    dev: dict[str, float] = field(default_factory=dict)
    told: dict[str, float] = field(default_factory=dict)
    kq_over_rate: float = 0.0
    seed: int = 0


def device(case: Case) -> tuple[GyroParams, GyroParams, float]:
    """(the simulated device, what the estimator is told, the rate scale W)."""
    return device_of(case.base, dev=case.dev, kq_over_rate=case.kq_over_rate,
                     told=case.told)


def device_of(base_name: str, scale: dict[str, float] | None = None,
              dev: dict[str, float] | None = None, kq_over_rate: float = 0.0,
              told_scale: dict[str, float] | None = None,
              told: dict[str, float] | None = None) -> tuple[GyroParams, GyroParams, float]:
    """(the simulated device, what the estimator is told, the rate scale W) of the preset
    ``base_name`` with its fields × ``scale``, then set to ``dev``, kq = k W p
    (``kq_over_rate`` k); told the device with its fields × ``told_scale``, then set to
    ``told``."""
    base = preset(base_name)
    w = SET4_RATE if base_name.upper() == "SET4" else base.omega_z
    fields = {k: getattr(base, k) * v for k, v in (scale or {}).items()}
    fields.update(dev or {})
    if kq_over_rate:
        fields["kq"] = kq_over_rate * w * base.p
    prm = base.replace(**fields)
    told_fields = {k: getattr(prm, k) * v for k, v in (told_scale or {}).items()}
    told_fields.update(told or {})
    return prm, prm.replace(**told_fields), w


def profile_spec(case: Case, prm: GyroParams, w: float) -> str:
    """The simulator's ``omega_z`` profile string of the case (rad/s and s with ω1)."""
    length = case.n_chunks * CHUNK * 2.0 * math.pi / (prm.p * SPP)  # τ
    return profile_text(case.profile, prm, w, length)


def time_and_rate_units(prm: GyroParams) -> tuple[float, float]:
    """(τ → the simulator's time unit, dimensionless → its rate unit): s and rad/s where
    the device has ω1, else 1."""
    w1 = prm.omega1_rad_s
    return (1.0 / w1, w1) if w1 else (1.0, 1.0)


def profile_text(profile: tuple[str, tuple[float, ...]], prm: GyroParams, w: float,
                 length: float) -> str:
    """The simulator's profile string of (kind, args) in units of W and of the run's
    ``length`` τ: ``const`` (k), ``step`` (f, k0, k1), ``ramp`` (f0, k0, f1, k1),
    ``sine`` (km, ka, b: km W + ka W sin(b c2/2 τ))."""
    kind, a = profile
    ts, vs = time_and_rate_units(prm)
    if kind == "const":
        return f"const:{a[0] * w * vs!r}"
    if kind == "step":
        f, k0, k1 = a
        return f"steps:0.0={k0 * w * vs!r},{f * length * ts!r}={k1 * w * vs!r}"
    if kind == "ramp":
        f0, k0, f1, k1 = a
        return (f"ramp:{f0 * length * ts!r},{k0 * w * vs!r},"
                f"{f1 * length * ts!r},{k1 * w * vs!r}")
    if kind == "sine":
        km, ka, b = a
        freq = b * (prm.c2 / 2.0) / (2.0 * math.pi)  # cycles per τ
        return f"sine:{km * w * vs!r},{ka * w * vs!r},{freq / ts!r}"
    raise ValueError(f"unknown profile kind {kind!r}")


@dataclass
class Run:
    """The published estimates of one run and their truths."""

    tau: np.ndarray
    wz: np.ndarray
    std: np.ndarray
    truth: np.ndarray  # omega_z_true averaged over each estimate's block
    codes: list[frozenset[str]]


def block_truth(samples: np.ndarray, tau: np.ndarray, n: np.ndarray, dtau: float
                ) -> np.ndarray:
    """The mean of ``samples`` over the n samples centred on each τ (NaN if none)."""
    kb = np.rint(tau / dtau - (n - 1) / 2.0).astype(np.int64)
    cs = np.concatenate([[0.0], np.cumsum(samples)])
    lo = np.clip(kb, 0, samples.size)
    hi = np.clip(kb + n, 0, samples.size)
    return np.where(hi > lo, (cs[hi] - cs[lo]) / np.maximum(hi - lo, 1), np.nan)


def simulate(case: Case, density: float) -> Run:
    """Simulate the case at pick-off noise ``density`` and run the estimator over it."""
    prm, told, w = device(case)
    sim = GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=SPP, seed=case.seed,
        omega_z=profile_spec(case, prm, w),
        noise=dict(drive_noise_density=density, sense_noise_density=density)), GYRO)
    return estimate_run(sim, EstimatorConfig.model_validate({"params": told}),
                        case.n_chunks, CHUNK)


def estimate_run(sim: GyroSimulation, cfg: EstimatorConfig, n_chunks: int, chunk: int
                 ) -> Run:
    """``n_chunks`` chunks of ``chunk`` samples of ``sim`` through the estimator
    (``cfg``), each estimate with the truth of its block."""
    st = initial_state(GYRO)
    truth: list[np.ndarray] = []
    rows: list[tuple[float, float, float, int]] = []
    codes: list[frozenset[str]] = []
    for _ in range(n_chunks):
        c = sim.next_chunk(chunk)
        truth.append(np.asarray(c.omega_z_true, dtype=np.float64))
        st, ests = step(st, Chunk(gyro_id=GYRO, seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        for e in ests:
            rows.append((e.tau, e.omega_z, e.omega_z_std, e.n_samples))
            codes.append(frozenset(x.code for x in e.warnings))
    r = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    t = block_truth(np.concatenate(truth), r[:, 0], r[:, 3].astype(np.int64),
                    sim.config.dt_tau)
    return Run(tau=r[:, 0], wz=r[:, 1], std=r[:, 2], truth=t, codes=codes)


def _settled(run: Run) -> tuple[np.ndarray, np.ndarray]:
    """(finite, finite and not settling) masks."""
    with np.errstate(invalid="ignore"):
        finite = np.isfinite(run.wz) & np.isfinite(run.std) & np.isfinite(run.truth)
    settling = np.array(["settling" in c for c in run.codes], dtype=bool)
    return finite, finite & ~settling


def floor_errors(run: Run, w: float) -> tuple[float | None, float | None]:
    """(median, rms) of |ωz − truth|/|W| over the settled estimates; None if there is none."""
    _, post = _settled(run)
    if not post.any():
        return None, None
    err = np.abs(run.wz[post] - run.truth[post]) / abs(w)
    return float(np.median(err)), float(np.sqrt(np.mean(err**2)))


def _opt(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def statistics(run: Run, w: float) -> dict[str, Any]:
    """The per-case keys of the module docstring, the floor left out."""
    finite, post = _settled(run)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(run.wz - run.truth) / run.std
    bad = post & (z > BAD_Z)
    on_bad: Counter[str] = Counter()
    for i in np.flatnonzero(bad):
        on_bad.update(run.codes[i])
    out: dict[str, Any] = {
        "beyond_3std": float(np.mean(z[post] > BAD_Z)) if post.any() else None,
        "beyond_3std_all": float(np.mean(z[finite] > BAD_Z)) if finite.any() else None,
        "rms_z": _opt(float(np.sqrt(np.mean(z[post] ** 2)))) if post.any() else None,
        "median_rel_err": (float(np.median(np.abs(run.wz[post] - run.truth[post])) / abs(w))
                           if post.any() else None),
        "median_std_rel": float(np.median(run.std[post]) / abs(w)) if post.any() else None,
        "estimates": int(run.tau.size),
        "settling": int(np.sum(finite & ~post)),
        "nonfinite": int(np.sum(~finite)),
        "warnings_on_bad": dict(sorted(on_bad.items())),
        "bad_unwarned": int(sum(1 for i in np.flatnonzero(bad) if not run.codes[i])),
    }
    return out


def evaluate(case: Case) -> dict[str, Any]:
    """One case's report: its statistics and its noise-free floor."""
    _, _, w = device(case)
    run = simulate(case, case.density)
    rep = statistics(run, w)
    floor_run = run if case.density == 0.0 else simulate(case, 0.0)
    floor, floor_rms = floor_errors(floor_run, w)
    rep["floor_median_err_rel"] = floor
    rep["floor_rms_err_rel"] = floor_rms
    med = rep["median_std_rel"]
    rep["floor_over_median_std"] = floor / med if floor is not None and med else None
    return rep


def _quick_cases() -> list[Case]:
    d_lo, d_hi = D_LO, D_HI
    const = ("const", (1.0,))
    s2 = {"sigma2": 1e-4}
    return [
        Case("SET1_const_d0", "SET1", const, 0.0, 2000),
        Case("SET1_const_d1e-6", "SET1", const, d_lo, 2000),
        Case("SET2_const_d1e-6", "SET2", const, d_lo, 2000),
        Case("SET2_step_-1_2_d0", "SET2", ("step", (0.4, -1.0, 2.0)), 0.0, 2000),
        Case("SET3_const_d1e-5", "SET3", const, d_hi, 1000),
        Case("SET4_const_2e-4_d1e-6", "SET4", const, d_lo, 600),
        Case("SET5_const_d0", "SET5", const, 0.0, 600),
        Case("SET6_const_d1e-5", "SET6", const, d_hi, 600),
        Case("SET5_step_1_-1_d1e-6", "SET5", ("step", (0.4, 1.0, -1.0)), d_lo, 600),
        Case("SET5_ramp_1_-1_d1e-5", "SET5", ("ramp", (0.3, 1.0, 0.9, -1.0)), d_hi, 600),
        Case("SET5_sine_0.5bw_d1e-5", "SET5", ("sine", (1.0, 0.5, 0.5)), d_hi, 800),
        Case("SET5_sine_3bw_d1e-6", "SET5", ("sine", (1.0, 0.5, 3.0)), d_lo, 600),
        Case("SET5_kq3_const_d1e-6", "SET5", const, d_lo, 600, kq_over_rate=3.0),
        Case("SET5_kq10_const_d1e-6", "SET5", const, d_lo, 600, kq_over_rate=10.0),
        Case("SET5_sigma2_1e-4_told_0_d1e-6", "SET5", const, d_lo, 600, dev=s2,
             told={"sigma2": 0.0}),
        Case("SET5_sigma2_1e-4_told_exact_d1e-6", "SET5", const, d_lo, 600, dev=s2),
    ]


def _extra_cases() -> list[Case]:
    const = ("const", (1.0,))
    return [
        Case("SET1_step_1_3_d0", "SET1", ("step", (0.4, 1.0, 3.0)), 0.0, 2000),
        Case("SET3_const_d0", "SET3", const, 0.0, 1000),
        Case("SET4_step_1_-1_2e-4_d1e-6", "SET4", ("step", (0.4, 1.0, -1.0)), D_LO, 600),
        Case("SET5_kq5_const_d1e-6", "SET5", const, D_LO, 600, kq_over_rate=5.0),
        Case("SET5_kq10_const_d1e-5", "SET5", const, D_HI, 600, kq_over_rate=10.0),
        Case("SET5_kq10_sine_0.3bw_d1e-6", "SET5", ("sine", (1.0, 0.5, 0.3)), D_LO, 600,
             kq_over_rate=10.0),
        Case("SET5_sine_0.1bw_d1e-6", "SET5", ("sine", (1.0, 0.5, 0.1)), D_LO, 800),
        Case("SET5_sine_1bw_d1e-5", "SET5", ("sine", (1.0, 0.5, 1.0)), D_HI, 800),
        Case("SET6_const_d1e-6", "SET6", const, D_LO, 600),
    ]


def cases(quick: bool) -> list[Case]:
    """The fixed case list: :func:`_quick_cases`; the full mode adds :func:`_extra_cases`
    and the noisy cases again at seed 1."""
    base = _quick_cases()
    if quick:
        return base
    more = _extra_cases()
    again = [Case(f"{c.name}_seed1", c.base, c.profile, c.density, c.n_chunks, c.dev,
                  c.told, c.kq_over_rate, seed=1) for c in base + more if c.density > 0]
    return base + more + again


def summary(reports: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The top-level keys of the module docstring (``wall_s`` and ``quick`` left out)."""
    ok = {n: r for n, r in reports.items() if "error" not in r}
    b3 = {n: r["beyond_3std"] for n, r in ok.items() if r["beyond_3std"] is not None}
    b3all = [r["beyond_3std_all"] for r in ok.values() if r["beyond_3std_all"] is not None]
    worst = max(b3, key=lambda n: b3[n]) if b3 else None
    return {
        "beyond_3std_max": b3[worst] if worst is not None else None,
        "beyond_3std_all_max": max(b3all) if b3all else None,
        "worst_case": worst,
        "cases_over_3pct": sorted((n for n, v in b3.items() if v > OVER),
                                  key=lambda n: -b3[n]),
        "cases_all_settling": [n for n, r in ok.items() if r["beyond_3std"] is None],
        "cases_failed": [n for n, r in reports.items() if "error" in r],
    }


#: The progress line's figures: (label, key, format).
PROGRESS = (("beyond 3 std", "beyond_3std", ".4f"), ("all", "beyond_3std_all", ".4f"),
            ("rms z", "rms_z", ".2f"), ("floor/std", "floor_over_median_std", ".2g"))


def run_cases(cases: Sequence[Any], evaluate: Callable[[Any], dict[str, Any]],
              progress: Sequence[tuple[str, str, str]] = PROGRESS,
              on_error: Callable[[Any], dict[str, Any]] = lambda case: {},
              ) -> dict[str, dict[str, Any]]:
    """Each case's ``evaluate`` report by its ``name``, with one line per case on stderr
    (the ``progress`` figures); a case that raises reports its exception (with
    ``on_error``'s keys) and the run goes on."""
    reports: dict[str, dict[str, Any]] = {}
    for case in cases:
        t1 = time.perf_counter()
        try:
            rep = evaluate(case)
        except Exception as err:  # a bench reports a failing case and goes on
            rep = {**on_error(case), "error": f"{type(err).__name__}: {err}"}
        reports[case.name] = rep
        seconds = time.perf_counter() - t1
        if "error" in rep:
            sys.stderr.write(f"{case.name}: ERROR {rep['error']}\n")
            continue
        figures = ", ".join(f"{label} {'-' if rep[key] is None else format(rep[key], spec)}"
                            for label, key, spec in progress)
        sys.stderr.write(f"{case.name}: {figures}, {rep['estimates']} estimates, "
                         f"{seconds:.1f} s\n")
    return reports


def main(argv: list[str] | None = None) -> int:
    """Run the bench; the last line printed is a JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"{len(_quick_cases())} cases (< 60 s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    reports = run_cases(cases(args.quick), evaluate)
    res = summary(reports)
    res.update(wall_s=time.perf_counter() - t0, quick=args.quick, cases=reports)
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
