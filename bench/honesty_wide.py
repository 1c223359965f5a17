#!/usr/bin/env python3
"""Wide honesty bench: where the published ωz std stops covering the truth, over regimes.

    python bench/honesty_wide.py --quick      # < 60 s; last line: JSON

What bench/honesty.py measures (the fraction of estimates more than 3 published std from
the simulator's truth, next to the noise-free floor) over a wide, seeded grid of devices,
told parameters, readouts, noise levels, sampling and rate profiles, each case filed under
the failure class it probes, so that a change to the estimator shows up as a class getting
better or worse. Truth, z and the settling rule are honesty.py's (its ``block_truth`` and
``statistics`` are used as they are).

Cases (a fixed, seeded list; :func:`cases`)
-------------------------------------------
A paper preset (``gyro_ident.params.preset``) integrated by the ``full`` engine (float64),
by default at 20 samples per drive period in chunks of 1,000 samples, with white pick-off
noise of the one-sided density ``d`` on both channels (seeded by the case's seed and the
gyro id ``g``); the estimator (``gyro_ident.estimator.pipeline.step``, its default
configuration: the dynamic readout, c2 taken as exact, no pilot) told the device exactly
unless the case says otherwise. W is the preset's ωz (SET4's is 0: W = 2e-4), L the run
length, "bw" the sense bandwidth c2/2; rates and times go to the simulator in rad/s and s
where the preset has ω1 (SET1). Run lengths: SET1, SET2 2 M samples, SET3 1 M, SET4 to
SET6 0.6 M (×3, at most 3 M, with the damping ×0.2). The name of a case spells its variant:

* ``SETn_const_d1e-6``: every preset at W, d = 1e-6 (the baselines);
* damping: c1 and c2 ×0.2 and ×5 (``c12x``) on every preset (SET1 ×0.2 also over 6 M
  samples, ``_long``), c2 alone ×0.2 / ×5 and c1 alone ×5 on SET3, SET5, SET6;
* sense detuning σ2 = 1e-4, 1e-3 (SET5), 3e-4 (SET6), 1e-3 (SET3, SET1), told exactly
  and told σ2 = 0;
* the cubic stiffness α1, α2 ×3 and ×10 (SET1, SET3, SET5, SET6); the drive f0 ×3 and ×10
  (SET3 … SET6);
* quadrature kq = k W p (k = 1, 10, 100 on SET5; 10, 100 on SET6; 10 on SET1, SET3), told
  exactly, without a pilot and with the pilot tone fp = 2e-6 at pp = p + 3 c2 (the
  estimator told the tone exactly); the pilot alone at W on SET3, SET5, SET6, at 0.1 W and
  0.01 W, from rest (a10 = a20 = 0), at pp = p + 5 c2, and told c2 10 % high;
* noise d = 0, 1e-7, 1e-5, 1e-4 on SET5 and d = 1e-5, 1e-4 on SET1, SET3, SET4, SET6
  (and d = 0 on SET1);
* 8, 16, 64 samples per period (SET1, SET5; 8 on SET4; the run spans the same τ);
  chunks of 256 and 4,096 samples (SET5, SET6);
* rate profiles: constant 0, −W, 10 W, 100 W (SET5; 0 and 10 W on SET1, SET6); on SET1,
  SET3, SET5, SET6 a step W → 3 W and W → −W at 0.4 L, a fast ramp W → −W over
  0.4–0.45 L and a slow one over 0.2–0.9 L, sines W + 0.5 W sin(b bw τ) at b = 0.1, 0.3,
  0.5, 1, 2, 5 (SET5, SET6; 0.3, 1, 5 on SET1, SET3), and a random walk from W with knots
  every sense time constant 2/c2, steps of std 0.3 W (numpy's default_rng(1234 + seed),
  linear between knots); on SET5 also 5 W sin at 0.3 bw, the sine at 1 bw noise-free and
  with kq = 10 W p, the sine at 2 bw and the fast ramp with the pilot;
* told c2 off: ×0.99 and ×1.01 on SET1, SET3, SET5, SET6, ×0.999, ×0.95 and ×1.05 on
  SET5, in the default configuration (c2 taken as exact); ×0.99 on the four and ×1.05 on
  SET5 again with the tolerance stated (``_stated``: ``c2_assumed_rel_std`` = tol/√3 for
  a uniform ±tol of 1 % and 5 %, what a ``c2_tolerance_rel`` of tol gives); SET5 ×1.05
  with kq = 10 W p; the other told parameters off (σ2 +1e-5, +1e-4 on SET5 and SET6, and
  +1e-5 with kq = 10 W p; c1, α2, f0 ×1.05 on SET5);
* a second seed of twelve of the dishonest cases (the ``_seed1`` names).

``--quick`` runs :data:`QUICK`: 21 of these cases, some of them shortened (the start-up
cases keep their full length, since their bad estimates sit in the first third of the
run), at least one per class and every worst class.

Classes (the ``class`` key; :func:`failure_class`, the first that applies)
--------------------------------------------------------------------------
``pilot_large_rate``   a pilot tone with the rate or the quadrature kq/p ≥ c2/2
``told_c2_off``        the told c2 differs from the device's
``noise_bias_duffing`` SET4 (the Duffing device) with pick-off noise
``moving_rate``        a rate profile that is not constant
``large_rate``         a constant rate of at least 10 W
``quadrature``         kq told exactly, no pilot
``startup``            the device changed from its preset (damping, σ2, α, f0): the
                       multi-valued devices' long start-up
``baseline``           the rest: the presets, noise, sampling, chunking, the pilot at a
                       small rate, the other told parameters off

Keys (per case, under ``cases``)
--------------------------------
``class``                   the failure class above
``n_samples``               samples simulated
``estimates``               estimates published; ``settling`` of them flagged settling,
                            ``nonfinite`` of them with a non-finite ωz or std
``beyond_3std``             fraction of the estimates (settling excluded) with z > 3; a
                            Gaussian error of the published std gives 0.27 %; None when
                            every estimate is settling
``beyond_3std_all``         the same over every finite estimate, settling included
``rms_z``                   rms of z (settling excluded)
``median_rel_err``          median |err| / |W| (settling excluded)
``median_std_rel``          median published std / |W| (settling excluded)
``n_bad_unwarned``          the estimates beyond 3 std (settling excluded) carrying no
                            warning at all
``floor_median_rel_err``    the same case (device, told parameters, profile, seed, length)
                            with the pick-off noise off: its ``median_rel_err``; a
                            noise-free case's own
``floor_beyond_3std``       that run's ``beyond_3std``; ``floor_beyond_3std_all`` its
                            ``beyond_3std_all`` (each against that run's own, noise-free
                            std): a case failing with its floor failing alike is a model
                            bias, not noise
``floor_over_median_std``   ``floor_median_rel_err`` / ``median_std_rel`` (an honest std
                            has median |err| ≈ 0.67 std)
``error``                   only when the case raised: the exception

Top-level keys
--------------
``bench``             ``"honesty_wide"``
``quick``             whether ``--quick`` was given
``cases``             the per-case reports above, by name
``worst``             the 10 cases with the largest ``beyond_3std_all``, worst first:
                      ``case`` (the name), ``class``, ``beyond_3std_all``,
                      ``beyond_3std``, ``rms_z``, ``median_rel_err`` and the three floor
                      keys
``honest_fraction``   the fraction of the cases with a ``beyond_3std_all`` that have it
                      ≤ 1 % (a case whose every estimate is settling counts by it too)
``by_class``          per class that has a case: ``cases``, ``honest`` (how many ≤ 1 %),
                      and its worst case by ``beyond_3std_all`` (``worst_case``,
                      ``beyond_3std_all``, ``beyond_3std``, ``floor_beyond_3std_all``)
``cases_failed``      the names of the cases that raised
``wall_s``            the bench's wall time, s
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from honesty import (
    Run,
    device_of,
    estimate_run,
    profile_text,
    run_cases,
    statistics,
    time_and_rate_units,
)

from gyro_ident.estimator.device.quadrature import uniform_std
from gyro_ident.estimator.pipeline import EstimatorConfig
from gyro_ident.params import GyroParams
from gyro_ident.sim.simulation import GyroSimulation, make_config

SPP = 20.0  # samples per drive period (default)
CHUNK = 1000  # samples per chunk (default)
GYRO = "g"  # the gyro id (it seeds the noise with the case's seed)
PILOT_FP = 2e-6  # the pilot tone's amplitude
HONEST = 0.01  # honest_fraction: beyond_3std_all at most this
N_WORST = 10
N_SAMPLES = {"SET1": 2_000_000, "SET2": 2_000_000, "SET3": 1_000_000, "SET4": 600_000,
             "SET5": 600_000, "SET6": 600_000}
CLASSES = ("pilot_large_rate", "told_c2_off", "noise_bias_duffing", "moving_rate",
           "large_rate", "quadrature", "startup", "baseline")
CONST = ("const", (1.0,))

Profile = tuple[str, tuple[float, ...]]


@dataclass(frozen=True)
class Case:
    """One device, what the estimator is told, one rate profile, one noise level.

    ``profile`` is (kind, args) in units of W and L: ``("const", (k,))`` k W;
    ``("step", (f, k0, k1))`` k0 W, then k1 W from f L on; ``("ramp", (f0, k0, f1, k1))``
    k0 W to f0 L, linear to k1 W at f1 L; ``("sine", (km, ka, b))`` km W + ka W sin(b bw τ);
    ``("rw", (km, ka, per))`` a random walk from km W, steps of std ka W every ``per``
    sense time constants 2/c2. ``scale`` multiplies preset fields, ``dev`` sets them;
    ``told_scale`` and ``told`` do the same to what the estimator is told.
    ``kq_over_rate`` sets the device's kq = k W p; ``pilot_m`` > 0 adds the pilot tone at
    pp = p + m c2; ``c2_tolerance_rel`` states the told c2's tolerance."""

    name: str
    base: str
    profile: Profile = CONST
    density: float = 1e-6
    n_samples: int = 0  # 0: the preset's N_SAMPLES
    spp: float = SPP
    chunk: int = CHUNK
    scale: dict[str, float] = field(default_factory=dict)
    dev: dict[str, float] = field(default_factory=dict)
    told_scale: dict[str, float] = field(default_factory=dict)
    told: dict[str, float] = field(default_factory=dict)
    kq_over_rate: float = 0.0
    pilot_m: float = 0.0
    c2_tolerance_rel: float = 0.0
    seed: int = 0

    @property
    def samples(self) -> int:
        """The run length in samples."""
        return self.n_samples or N_SAMPLES[self.base]


def device(case: Case) -> tuple[GyroParams, GyroParams, float]:
    """(the simulated device, what the estimator is told, the rate scale W)."""
    return device_of(case.base, case.scale, case.dev, case.kq_over_rate, case.told_scale,
                     case.told)


def _random_walk_csv(case: Case, prm: GyroParams, w: float, length: float, ts: float,
                     vs: float, folder: Path) -> str:
    """Write the case's random walk as a time,value table; its ``csv:`` spec."""
    km, ka, per = case.profile[1]
    rng = np.random.default_rng(1234 + case.seed)
    dtk = per * 2.0 / prm.c2
    n = int(length / dtk) + 2
    v = km + np.concatenate([[0.0], np.cumsum(rng.normal(0.0, ka, n - 1))])
    path = folder / f"{case.name}.csv"
    path.write_text("".join(f"{float(i * dtk * ts)!r},{float(v[i] * w * vs)!r}\n"
                            for i in range(n)), encoding="utf-8")
    return f"csv:{path}"


def profile_spec(case: Case, prm: GyroParams, w: float, folder: Path) -> str:
    """The simulator's ``omega_z`` profile string (rad/s and s with ω1); a random walk is
    written to a table in ``folder``."""
    length = case.samples * 2.0 * math.pi / (prm.p * case.spp)  # τ
    if case.profile[0] == "rw":
        ts, vs = time_and_rate_units(prm)
        return _random_walk_csv(case, prm, w, length, ts, vs, folder)
    return profile_text(case.profile, prm, w, length)


def _tone(case: Case, prm: GyroParams) -> dict[str, float] | None:
    """The case's pilot tone (the simulator's and the estimator's), None without one."""
    if not case.pilot_m:
        return None
    return dict(amplitude=PILOT_FP, frequency=prm.p + case.pilot_m * prm.c2, phase_rad=0.0)


def _simulation(case: Case, density: float, prm: GyroParams, w: float) -> GyroSimulation:
    with tempfile.TemporaryDirectory(prefix="honesty_wide_") as folder:
        # the simulator reads a csv profile when it is built
        return GyroSimulation(make_config(
            params=prm, engine="full", dtype="float64", samples_per_period=case.spp,
            seed=case.seed, omega_z=profile_spec(case, prm, w, Path(folder)),
            pilot=_tone(case, prm),
            noise=dict(drive_noise_density=density, sense_noise_density=density)), GYRO)


def simulate(case: Case, density: float) -> Run:
    """Simulate the case at pick-off noise ``density`` and run the estimator over it."""
    prm, told, w = device(case)
    sim = _simulation(case, density, prm, w)
    cfg = EstimatorConfig.model_validate({
        "params": told,
        "pilot": {"tone": _tone(case, prm)} if case.pilot_m else None,
        "c2_assumed_rel_std": uniform_std(case.c2_tolerance_rel)})
    return estimate_run(sim, cfg, max(1, case.samples // case.chunk), case.chunk)


def failure_class(case: Case) -> str:
    """The case's class (the module docstring's table, the first that applies)."""
    prm, told, w = device(case)
    kind, a = case.profile
    peak = abs(w) * {"const": lambda: abs(a[0]), "step": lambda: max(abs(a[1]), abs(a[2])),
                     "ramp": lambda: max(abs(a[1]), abs(a[3])),
                     "sine": lambda: abs(a[0]) + abs(a[1]),
                     "rw": lambda: abs(a[0])}[kind]()
    if case.pilot_m and max(peak, abs(prm.kq / prm.p)) >= prm.c2 / 2.0:
        return "pilot_large_rate"
    if case.pilot_m:
        return "baseline"
    if told.c2 != prm.c2:
        return "told_c2_off"
    if case.base.upper() == "SET4" and case.density > 0.0:
        return "noise_bias_duffing"
    if kind != "const":
        return "moving_rate"
    if abs(a[0]) >= 10.0:
        return "large_rate"
    if case.kq_over_rate and not case.pilot_m:
        return "quadrature"
    if case.scale or case.dev:
        return "startup"
    return "baseline"


def evaluate(case: Case) -> dict[str, Any]:
    """One case's report: the per-case keys of the module docstring."""
    w = device(case)[2]
    run = simulate(case, case.density)
    st = statistics(run, w)
    floor = st if case.density == 0.0 else statistics(simulate(case, 0.0), w)
    med, fmed = st["median_std_rel"], floor["median_rel_err"]
    keys = ("estimates", "settling", "nonfinite", "beyond_3std", "beyond_3std_all", "rms_z",
            "median_rel_err", "median_std_rel")
    return {
        "class": failure_class(case), "n_samples": case.samples,
        **{k: st[k] for k in keys},
        "n_bad_unwarned": st["bad_unwarned"],
        "floor_median_rel_err": fmed,
        "floor_beyond_3std": floor["beyond_3std"],
        "floor_beyond_3std_all": floor["beyond_3std_all"],
        "floor_over_median_std": fmed / med if fmed is not None and med else None,
    }


# --- the case list ---------------------------------------------------------------------

def _device_cases() -> list[Case]:
    """Baselines and the device variants: damping, σ2, α, f0."""
    out = [Case(f"{b}_const_d1e-6", b) for b in N_SAMPLES]
    for b in ("SET1", "SET3", "SET4", "SET5", "SET6", "SET2"):
        for s in (0.2, 5.0):
            n = N_SAMPLES[b] if s >= 1 else min(3_000_000, 3 * N_SAMPLES[b])
            out.append(Case(f"{b}_c12x{s:g}_d1e-6", b, n_samples=n,
                            scale={"c1": s, "c2": s}))
    for b in ("SET5", "SET6", "SET3"):
        for s in (0.2, 5.0):
            n = N_SAMPLES[b] if s >= 1 else min(3_000_000, 3 * N_SAMPLES[b])
            out.append(Case(f"{b}_c2x{s:g}_d1e-6", b, n_samples=n, scale={"c2": s}))
        out.append(Case(f"{b}_c1x5_d1e-6", b, scale={"c1": 5.0}))
    out.append(Case("SET1_c12x0.2_long_d1e-6", "SET1", n_samples=6_000_000,
                    scale={"c1": 0.2, "c2": 0.2}))
    for b, s2s in (("SET5", (1e-4, 1e-3)), ("SET6", (3e-4,)), ("SET3", (1e-3,)),
                   ("SET1", (1e-3,))):
        for s2 in s2s:
            out.append(Case(f"{b}_s2_{s2:g}_told_exact_d1e-6", b, dev={"sigma2": s2}))
            out.append(Case(f"{b}_s2_{s2:g}_told_0_d1e-6", b, dev={"sigma2": s2},
                            told={"sigma2": 0.0}))
    for b in ("SET5", "SET6", "SET3", "SET1"):
        for s in (3.0, 10.0):
            out.append(Case(f"{b}_alphax{s:g}_d1e-6", b, scale={"alpha1": s, "alpha2": s}))
    for b in ("SET5", "SET6", "SET4", "SET3"):
        for s in (3.0, 10.0):
            out.append(Case(f"{b}_f0x{s:g}_d1e-6", b, scale={"f0": s}))
    return out


def _quadrature_pilot_cases() -> list[Case]:
    """Quadrature told exactly, with and without the pilot tone; the pilot alone."""
    rest = {"a10": 0.0, "a20": 0.0}
    out: list[Case] = []
    for k in (1.0, 10.0, 100.0):
        out.append(Case(f"SET5_kq{k:g}_told_d1e-6", "SET5", kq_over_rate=k))
        out.append(Case(f"SET5_kq{k:g}_pilot3_told_d1e-6", "SET5", kq_over_rate=k,
                        pilot_m=3.0))
    for k in (10.0, 100.0):
        out.append(Case(f"SET6_kq{k:g}_told_d1e-6", "SET6", kq_over_rate=k))
        out.append(Case(f"SET6_kq{k:g}_pilot3_told_d1e-6", "SET6", kq_over_rate=k,
                        pilot_m=3.0))
    out += [
        Case("SET1_kq10_told_d1e-6", "SET1", kq_over_rate=10.0),
        Case("SET3_kq10_told_d1e-6", "SET3", kq_over_rate=10.0),
        Case("SET5_pilot3_d1e-6", "SET5", pilot_m=3.0),
        Case("SET6_pilot3_d1e-6", "SET6", pilot_m=3.0),
        Case("SET3_pilot3_d1e-6", "SET3", pilot_m=3.0),
        Case("SET5_pilot5_d1e-6", "SET5", pilot_m=5.0),
        Case("SET5_pilot3_rest_d1e-6", "SET5", pilot_m=3.0, dev=rest),
        Case("SET5_pilot3_rate0.1W_d1e-6", "SET5", ("const", (0.1,)), pilot_m=3.0),
        Case("SET5_pilot3_rate0.01W_rest_d1e-6", "SET5", ("const", (0.01,)), pilot_m=3.0,
             dev=rest),
        Case("SET5_pilot3_rate0.01W_rest_kq1_d1e-6", "SET5", ("const", (0.01,)),
             pilot_m=3.0, dev=rest, kq_over_rate=1.0),
        Case("SET5_pilot3_c2told+10pct_d1e-6", "SET5", pilot_m=3.0, told_scale={"c2": 1.1}),
        Case("SET5_kq100_pilot3_c2told+10pct_d1e-6", "SET5", pilot_m=3.0,
             kq_over_rate=100.0, told_scale={"c2": 1.1}),
    ]
    return out


def _signal_cases() -> list[Case]:
    """Noise density, samples per period, chunk size."""
    out = [Case(f"SET5_const_d{d:g}", "SET5", density=d) for d in (0.0, 1e-7, 1e-5, 1e-4)]
    for b in ("SET1", "SET4", "SET6", "SET3"):
        out += [Case(f"{b}_const_d{d:g}", b, density=d) for d in (1e-5, 1e-4)]
    out.append(Case("SET1_const_d0", "SET1", density=0.0))
    for spp in (8, 16, 64):
        for b in ("SET5", "SET1"):
            out.append(Case(f"{b}_spp{spp}_d1e-6", b, spp=float(spp),
                            n_samples=N_SAMPLES[b] * spp // 20))
    out.append(Case("SET4_spp8_d1e-6", "SET4", spp=8.0, n_samples=240_000))
    for ch in (256, 4096):
        out += [Case(f"{b}_chunk{ch}_d1e-6", b, chunk=ch) for b in ("SET5", "SET6")]
    out.append(Case("SET5_chunk256_step_1_-1_d1e-6", "SET5", ("step", (0.4, 1.0, -1.0)),
                    chunk=256))
    return out


def _profile_cases() -> list[Case]:
    """Constant rates away from W, steps, ramps, sines, random walks."""
    out = [Case(f"SET5_const_{k:g}W_d1e-6", "SET5", ("const", (k,)))
           for k in (0.0, -1.0, 10.0, 100.0)]
    for b in ("SET6", "SET1"):
        out += [Case(f"{b}_const_{k:g}W_d1e-6", b, ("const", (k,))) for k in (0.0, 10.0)]
    for b in ("SET5", "SET6", "SET1", "SET3"):
        out += [
            Case(f"{b}_step_1_3_d1e-6", b, ("step", (0.4, 1.0, 3.0))),
            Case(f"{b}_step_1_-1_d1e-6", b, ("step", (0.4, 1.0, -1.0))),
            Case(f"{b}_ramp_fast_1_-1_d1e-6", b, ("ramp", (0.4, 1.0, 0.45, -1.0))),
            Case(f"{b}_ramp_slow_1_-1_d1e-6", b, ("ramp", (0.2, 1.0, 0.9, -1.0))),
        ]
        bws = (0.1, 0.3, 0.5, 1.0, 2.0, 5.0) if b in ("SET5", "SET6") else (0.3, 1.0, 5.0)
        out += [Case(f"{b}_sine_{bw:g}bw_d1e-6", b, ("sine", (1.0, 0.5, bw))) for bw in bws]
        out.append(Case(f"{b}_rw_d1e-6", b, ("rw", (1.0, 0.3, 1.0))))
    out += [
        Case("SET5_sine_1bw_d0", "SET5", ("sine", (1.0, 0.5, 1.0)), density=0.0),
        Case("SET5_sine_0.3bw_amp5_d1e-6", "SET5", ("sine", (0.0, 5.0, 0.3))),
        Case("SET5_sine_1bw_kq10_d1e-6", "SET5", ("sine", (1.0, 0.5, 1.0)),
             kq_over_rate=10.0),
        Case("SET5_sine_2bw_pilot3_d1e-6", "SET5", ("sine", (1.0, 0.5, 2.0)), pilot_m=3.0),
        Case("SET5_ramp_fast_pilot3_kq10_d1e-6", "SET5", ("ramp", (0.4, 1.0, 0.45, -1.0)),
             pilot_m=3.0, kq_over_rate=10.0),
    ]
    return out


def _told_cases() -> list[Case]:
    """Told c2 off, with and without its stated tolerance; the other told parameters off."""
    out: list[Case] = []
    for b in ("SET5", "SET6", "SET1", "SET3"):
        for s in (0.99, 1.01):
            out.append(Case(f"{b}_c2told_x{s:g}_d1e-6", b, told_scale={"c2": s}))
        out.append(Case(f"{b}_c2told_x0.99_stated_d1e-6", b, told_scale={"c2": 0.99},
                        c2_tolerance_rel=0.01))
    for s in (0.999, 0.95, 1.05):
        out.append(Case(f"SET5_c2told_x{s:g}_d1e-6", "SET5", told_scale={"c2": s}))
    out += [
        Case("SET5_c2told_x1.05_stated_d1e-6", "SET5", told_scale={"c2": 1.05},
             c2_tolerance_rel=0.05),
        Case("SET5_c2told_x1.05_kq10_d1e-6", "SET5", told_scale={"c2": 1.05},
             kq_over_rate=10.0),
        Case("SET5_s2told_+1e-5_kq10_d1e-6", "SET5", told={"sigma2": 1e-5},
             kq_over_rate=10.0),
        Case("SET5_c1told_x1.05_d1e-6", "SET5", told_scale={"c1": 1.05}),
        Case("SET5_alphatold_x1.05_d1e-6", "SET5", told_scale={"alpha2": 1.05}),
        Case("SET5_f0told_x1.05_d1e-6", "SET5", told_scale={"f0": 1.05}),
    ]
    for b in ("SET5", "SET6"):
        out += [Case(f"{b}_s2told_+{ds:g}_d1e-6", b, told={"sigma2": ds})
                for ds in (1e-5, 1e-4)]
    return out


#: Cases run again at seed 1 in the full mode.
SEED1 = ("SET6_s2_0.0003_told_exact_d1e-6", "SET6_alphax10_d1e-6", "SET3_f0x3_d1e-6",
         "SET5_sine_0.1bw_d1e-6", "SET6_sine_5bw_d1e-6", "SET3_c12x0.2_d1e-6",
         "SET6_const_10W_d1e-6", "SET4_const_d1e-05", "SET4_c12x5_d1e-6",
         "SET5_sine_0.3bw_d1e-6", "SET6_alphax3_d1e-6", "SET3_sine_5bw_d1e-6")

#: The ``--quick`` cases by name, with the run length (samples) where it is shortened.
QUICK: dict[str, int | None] = {
    "SET5_const_d1e-6": None,
    "SET1_const_d1e-6": 1_000_000,
    "SET3_const_d1e-05": 500_000,
    "SET5_const_d0.0001": None,
    "SET5_chunk4096_d1e-6": None,
    "SET5_c2told_x0.99_d1e-6": None,
    "SET5_c2told_x0.99_stated_d1e-6": None,
    "SET6_c2told_x0.99_d1e-6": None,
    "SET5_pilot3_d1e-6": None,
    "SET5_pilot3_rate0.1W_d1e-6": 300_000,
    "SET4_const_d1e-05": None,
    "SET4_c12x5_d1e-6": None,
    "SET6_s2_0.0003_told_exact_d1e-6": None,
    "SET3_f0x3_d1e-6": None,
    "SET6_const_10W_d1e-6": None,
    "SET5_const_100W_d1e-6": None,
    "SET5_sine_0.1bw_d1e-6": None,
    "SET6_sine_5bw_d1e-6": 300_000,
    "SET5_rw_d1e-6": None,
    "SET5_step_1_-1_d1e-6": None,
    "SET5_kq10_told_d1e-6": None,
}


def cases(quick: bool) -> list[Case]:
    """The fixed case list: every group, the :data:`SEED1` cases again at seed 1; with
    ``quick``, the :data:`QUICK` subset (shortened where it says)."""
    full = (_device_cases() + _quadrature_pilot_cases() + _signal_cases()
            + _profile_cases() + _told_cases())
    by_name = {c.name: c for c in full}
    if quick:
        return [replace(by_name[n], n_samples=m) if m else by_name[n]
                for n, m in QUICK.items()]
    return full + [replace(by_name[n], name=f"{n}_seed1", seed=1) for n in SEED1]


# --- the summary -----------------------------------------------------------------------

def summary(reports: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The top-level keys of the module docstring (``bench``, ``quick``, ``cases`` and
    ``wall_s`` left out)."""
    rated = {n: r for n, r in reports.items()
             if "error" not in r and r["beyond_3std_all"] is not None}
    order = sorted(rated, key=lambda n: -rated[n]["beyond_3std_all"])
    keys = ("class", "beyond_3std_all", "beyond_3std", "rms_z", "median_rel_err",
            "floor_median_rel_err", "floor_beyond_3std", "floor_beyond_3std_all")
    worst = [{"case": n, **{k: rated[n][k] for k in keys}} for n in order[:N_WORST]]
    by_class: dict[str, dict[str, Any]] = {}
    for cls in CLASSES:
        names = [n for n in order if rated[n]["class"] == cls]
        if not names:
            continue
        top = rated[names[0]]
        by_class[cls] = {
            "cases": len(names),
            "honest": sum(rated[n]["beyond_3std_all"] <= HONEST for n in names),
            "worst_case": names[0], "beyond_3std_all": top["beyond_3std_all"],
            "beyond_3std": top["beyond_3std"],
            "floor_beyond_3std_all": top["floor_beyond_3std_all"]}
    honest = sum(r["beyond_3std_all"] <= HONEST for r in rated.values())
    return {
        "worst": worst,
        "honest_fraction": honest / len(rated) if rated else None,
        "by_class": by_class,
        "cases_failed": [n for n, r in reports.items() if "error" in r],
    }


#: The progress line's figures: (label, key, format).
PROGRESS = (("class", "class", "s"), ("beyond 3 std", "beyond_3std", ".4f"),
            ("all", "beyond_3std_all", ".4f"), ("rms z", "rms_z", ".3g"),
            ("floor", "floor_beyond_3std_all", ".4f"))


def main(argv: list[str] | None = None) -> int:
    """Run the bench; the last line printed is a JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"{len(QUICK)} cases (< 60 s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    reports = run_cases(cases(args.quick), evaluate, PROGRESS,
                        lambda case: {"class": failure_class(case)})
    res: dict[str, Any] = {"bench": "honesty_wide", "quick": args.quick}
    res.update(summary(reports))
    res.update(cases=reports, wall_s=time.perf_counter() - t0)
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
