#!/usr/bin/env python3
"""Realism bench: a temperature ramp on the full equations, estimator with pilot vs nominal.

    python bench/realism.py --quick      # < 60 s; last line: JSON

Device and scenario (docs/device-errors.md)
-------------------------------------------
A mode-matched gyroscope at ω1 = 1e5 rad/s (drive ≈ 15.9 kHz, 20 samples per period),
c1 = c2 = 1e-3 (Q ≈ 1000), α1 = α2 = 0.5, driven by the ``pll-agc`` drive at a1* = 0.01 rad,
integrated by the ``full`` engine ((E1)-(E2): the equations of motion (10)-(11) with the
extensions). Along the run a temperature ramp of 40 K moves σ2 by 5e-4, raises Q by 20 %
(c2 × 1/1.2) and c1 by 10 %, and detunes the drive mode by 2e-4. The quadrature is 100×
the Coriolis signal of the lowest test rate (1 °/s); Brownian force noise (θ1 = 1e-14
rad², told to the estimator as gyro-sim's ParamsMessage tells gyro-estimator, (D12)) and
pick-off noise (1e-9 rad/√Hz on both channels) are on; a pilot tone sits at p + 3 c2 on
the sense mode.

Two runs with the same seed differ only in the rate, 1 °/s and 10 °/s, in chunks of
1,024 samples (what ``gyro-sim`` publishes by default; the lock-in advances the drive
phase by each chunk's mean p, so longer chunks under the PLL cost accuracy). The sense response
is demodulated block by block (:mod:`gyro_ident.estimator.device.pilot`, 8 drive–pilot beats per
block) and the rate separated from the quadrature by (E12)
(:mod:`gyro_ident.estimator.device.quadrature`) twice:

* **pilot**: with σ2, c2 identified from the pilot tone in the same block;
* **nominal**: with the σ2, c2 of the device at the start of the ramp (what an estimator
  with fixed parameters does).

Keys
----
``scale_factor_error_ppm``   max over blocks of |SF − 1|·1e6, SF = (ω̂(10°/s) − ω̂(1°/s))/(9 °/s)
``bias_error_deg_h``         max over blocks of |ω̂(1 °/s) − 1 °/s|, °/h
``quadrature_rel_err``       max |ω̂q − ωq|/ωq (equivalent quadrature rate (E8))
``q_rel_err``                max |Q̂ − Q|/Q, Q = (1 + σ2)/c2 of the block's mean truth
``sigma2_abs_err``           max |σ̂2 − σ2|
``c1_rel_err``               max |ĉ1 − c1|/c1 from the AGC effort (E11)
``*_nominal``                the same for the nominal-parameter estimate
``*_noise_free``             scale factor and bias of the same ramp without noise (the
                             systematic part; ``targets_met_noise_free``)
``scale_factor_noise_floor_ppm``  the median over blocks of Q's relative std from the
                             pilot's fit: one block's SF error is c2's (the same noise
                             realisation at both rates cancels the rest), so the worst of
                             ~11 blocks is ≈ 2.5× it
``bias_noise_floor_deg_h``   the std of one block's rate from the Brownian noise alone,
                             closed form ((D12) through (D1)): the worst of ~11 blocks
                             is ≈ 2× it
``published_*_{lo,hi}``      the estimator pipeline's published ωz (dynamic method, pilot
                             stage, (D11)) at 1 and 10 °/s after the settling blocks: median
                             |relative error|, the fraction more than 3 published std
                             from the truth and the rms of |error|/std (1 for a std that
                             is neither too small nor too large)
``published_{quadrature,c2}_z3_frac``  the same fraction for the published quadrature
                             and c2_est (1 °/s run) against the chunk's truth
``published_nominal_*``      the same as ``published_*`` for the pipeline without a pilot
                             (its own simulation, no tone), told the device's c2 spread
                             over the ramp as gyro-sim states it (ParamsMessage
                             c2_tolerance_rel, (E16)); ``_ambiguous_frac``: the fraction
                             of its estimates with ``quadrature_ambiguous``
Blocks during the first 3 (settling) are excluded. Targets (issue 12): scale factor within
300 ppm, bias within 1 % of the lowest rate (36 °/h), Q within 2 %, quadrature within 5 %,
σ2 within 1e-5; ``targets_met`` lists each.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from gyro_ident.estimator.device.agc import c1_from_effort
from gyro_ident.estimator.device.pilot import (
    PilotTone,
    default_block_samples,
    initial_lockin_state,
    lockin_step,
)
from gyro_ident.estimator.device.quadrature import identify_block, separate, uniform_std
from gyro_ident.estimator.filtering.dynamic import thermal_noise_per_c2
from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams
from gyro_ident.sim.device_errors import kq_from_quadrature_rate
from gyro_ident.sim.simulation import GyroSimulation, SimConfig, make_config

OMEGA1 = 1e5  # rad/s
DEG = math.pi / 180.0
RATES_DEG_S = (1.0, 10.0)
SPP = 20
SETTLE_BLOCKS = 3
RAMP_K = 40.0
THERMAL_RAD2 = 1e-14  # θ1 of (E5): Brownian ARW ≈ 0.69 °/√h on this device (101 °/h per block)
A1_SETPOINT = 0.01  # the AGC's a1*, rad


@dataclass(frozen=True)
class Scenario:
    """What varies between bench runs."""

    blocks: int
    drive: str = "pll-agc"
    noise: bool = True
    drift: bool = True


def device() -> GyroParams:
    """The bench device with the quadrature of 100 °/s (100× the lowest rate)."""
    prm = GyroParams(sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0, omega1_rad_s=OMEGA1)
    return prm.replace(kq=kq_from_quadrature_rate(prm, 100.0 * RATES_DEG_S[0] * DEG / OMEGA1))


def _tone(prm: GyroParams) -> PilotTone:
    return PilotTone(amplitude=2e-6, frequency=prm.p + 3.0 * prm.c2, phase_rad=0.0)


def _sim_config(rate_deg_s: float, sc: Scenario, prm: GyroParams, pilot: bool) -> SimConfig:
    """The simulated device and scenario, with or without the pilot tone."""
    dt_tau = 2.0 * math.pi / (prm.p * SPP)
    fs = OMEGA1 / dt_tau
    tone = _tone(prm)
    nblk = default_block_samples(prm.p, tone.frequency, dt_tau)
    span_s = (sc.blocks + 1) * nblk / fs
    drift = 1.0 if sc.drift else 0.0
    ramp_k = RAMP_K
    temperature = dict(profile=f"ramp:{2 * nblk / fs},0,{span_s},{ramp_k}",
                       sigma2_per_k=drift * 5e-4 / ramp_k,
                       c2_per_k=drift * (1.0 / 1.2 - 1.0) / ramp_k,
                       c1_per_k=drift * 0.1 / ramp_k,
                       drive_detuning_per_k=drift * 2e-4 / ramp_k)
    return make_config(
        params=prm, engine="full", dtype="float64", fs_hz=fs,
        omega_z=f"const:{rate_deg_s * DEG}", pilot=tone.model_dump() if pilot else None,
        brownian=dict(thermal_variance_rad2=THERMAL_RAD2) if sc.noise else None,
        drive=dict(mode=sc.drive, amplitude_setpoint=A1_SETPOINT) if sc.drive == "pll-agc"
        else dict(mode=sc.drive),
        temperature=temperature,
        noise=dict(drive_noise_density=1e-9, sense_noise_density=1e-9) if sc.noise else {})


def run_nominal_pipeline(rate_deg_s: float, sc: Scenario, prm: GyroParams
                         ) -> dict[str, list[float]]:
    """The estimator pipeline without a pilot (its own simulation, no tone), told the
    device's c2 spread as gyro-sim's ParamsMessage states it (E16): the published
    errors, |error|/std and ``quadrature_ambiguous`` after the settling blocks."""
    cfg = _sim_config(rate_deg_s, sc, prm, pilot=False)
    sim = GyroSimulation(cfg, "bench")
    dt_tau = 2.0 * math.pi / (prm.p * SPP)
    nblk = default_block_samples(prm.p, _tone(prm).frequency, dt_tau)
    assert cfg.temperature is not None
    tol = cfg.temperature.c2_tolerance_rel(True)
    ecfg = EstimatorConfig(params=prm, c2_assumed_rel_std=uniform_std(tol), dynamic={
        "thermal_variance_rad2": THERMAL_RAD2 if sc.noise else 0.0})
    est = initial_state("bench")
    settle_tau = (SETTLE_BLOCKS * nblk) * dt_tau
    rate = rate_deg_s * DEG / OMEGA1
    out: dict[str, list[float]] = {"pub_err": [], "pub_z": [], "ambiguous": []}
    chunk, n = 1024, 0
    while n < (sc.blocks + 1) * nblk:
        c = sim.next_chunk(chunk)
        n += chunk
        est, ests = step(est, Chunk(gyro_id="bench", seq=c.seq, t0=c.t0, dt=c.dt,
                                    time_unit=c.time_unit, drive=c.drive, sense=c.sense,
                                    p=c.drive_frequency), ecfg)
        for e in ests:
            if e.tau >= settle_tau:
                out["pub_err"].append(e.omega_z / rate - 1.0)
                out["pub_z"].append(abs(e.omega_z - rate) / e.omega_z_std)
                out["ambiguous"].append(float(any(w.code == "quadrature_ambiguous"
                                                  for w in e.warnings)))
    return out


def run(rate_deg_s: float, sc: Scenario, prm: GyroParams) -> dict[str, list[float]]:
    """Simulate and estimate; per-block estimates and truths."""
    dt_tau = 2.0 * math.pi / (prm.p * SPP)
    tone = _tone(prm)
    nblk = default_block_samples(prm.p, tone.frequency, dt_tau)
    sim = GyroSimulation(_sim_config(rate_deg_s, sc, prm, pilot=True), "bench")
    st = initial_lockin_state(nblk, tone.frequency, dt_tau, p=prm.p)
    # the estimator pipeline beside the bare identifiers: what gyro-estimator publishes
    # told the pilot tone and the Brownian θ1, as gyro-sim's ParamsMessage tells gyro-estimator
    ecfg = EstimatorConfig(params=prm, pilot={"tone": tone}, dynamic={
        "thermal_variance_rad2": THERMAL_RAD2 if sc.noise else 0.0})
    est = initial_state("bench")
    published: list[tuple[float, float, float]] = []  # τ, ωz, std (dimensionless)
    fields: list[tuple[float, float, float]] = []  # τ, |error|/std of quadrature and c2
    out: dict[str, list[float]] = {k: [] for k in (
        "wz", "wz_nom", "wq", "wq_nom", "s2", "q", "q_std", "c1", "s2_true", "q_true", "c1_true",
        "wq_true")}
    truth = {"s2": np.zeros(0), "c2": np.zeros(0), "c1": np.zeros(0)}
    truth_k0 = 0  # global index of truth[...][0]
    chunk = 1024  # what gyro-sim publishes by default
    while len(out["wz"]) < sc.blocks:
        c = sim.next_chunk(chunk)
        assert c.c2_true is not None and c.c1_true is not None
        assert c.drive_frequency is not None and c.drive_effort is not None
        for key, new in (("s2", c.sigma2_true), ("c2", c.c2_true), ("c1", c.c1_true)):
            truth[key] = np.concatenate([truth[key], new])
        st, finished = lockin_step(st, c.drive, c.sense, c.drive_frequency)
        est, ests = step(est, Chunk(gyro_id="bench", seq=c.seq,
                                    t0=c.t0, dt=c.dt, time_unit=c.time_unit, drive=c.drive,
                                    sense=c.sense, p=c.drive_frequency), ecfg)
        published += [(e.tau, e.omega_z, e.omega_z_std) for e in ests]
        # the published device fields against the chunk's truth (quadrature: (E8) at the
        # chunk's drive frequency; c2 its mean over the chunk)
        wq_chunk = prm.kq / ((1.0 - prm.j4) * c.drive_frequency)
        c2_chunk = float(c.c2_true.mean())
        fields += [(e.tau, abs(e.quadrature - wq_chunk) / e.quadrature_std,
                    abs(e.c2_est - c2_chunk) / e.c2_std) for e in ests
                   if e.sense_model == "pilot" and e.quadrature is not None
                   and e.quadrature_std and e.c2_est is not None and e.c2_std]
        for b in finished:
            p, effort = b.p, c.drive_effort
            sl = slice(b.k_start - truth_k0, b.k_start - truth_k0 + b.n)
            sense, sep = identify_block(b, tone, p, prm, thermal_variance_rad2=(
                THERMAL_RAD2 if sc.noise else 0.0))
            nom = separate(b.b_phi, b.b_theta, p, prm.sigma2, prm.c2, prm,
                           z_theta=b.z_theta, b_theta_rate=b.b_theta_rate)
            c1 = c1_from_effort(effort, b.b_phi, b.b_theta, p, sep.omega_z,
                                sep.quadrature * (1.0 - prm.j4) * p, prm)
            s2_t, c2_t = truth["s2"][sl], truth["c2"][sl]
            wq_true = prm.kq / ((1.0 - prm.j4) * p)  # (E8) at the block's drive frequency
            for key, value in (
                    ("wz", sep.omega_z * OMEGA1), ("wz_nom", nom.omega_z * OMEGA1),
                    ("wq", sep.quadrature), ("wq_nom", nom.quadrature), ("s2", sense.sigma2),
                    ("q", sense.q_factor), ("q_std", sense.q_factor_std), ("c1", c1),
                    ("s2_true", float(s2_t.mean())),
                    ("q_true", float(np.mean((1.0 + s2_t) / c2_t))),
                    ("c1_true", float(truth["c1"][sl].mean())), ("wq_true", wq_true)):
                out[key].append(value)
            drop = b.k_start + b.n - truth_k0
            truth = {k: v[drop:] for k, v in truth.items()}
            truth_k0 += drop
    settle_tau = (SETTLE_BLOCKS * nblk) * dt_tau
    late = [(w, sd) for tau, w, sd in published if tau >= settle_tau]
    out["pub_err"] = [w * OMEGA1 / (rate_deg_s * DEG) - 1.0 for w, _ in late]
    out["pub_z"] = [abs(w * OMEGA1 - rate_deg_s * DEG) / (sd * OMEGA1) if sd > 0 else math.inf
                    for w, sd in late]
    out["pub_zq"] = [zq for tau, zq, _ in fields if tau >= settle_tau]
    out["pub_zc2"] = [zc for tau, _, zc in fields if tau >= settle_tau]
    return out


def bias_noise_floor_deg_h(prm: GyroParams, blocks: int) -> float:
    """The std of one block's rate from the Brownian noise alone, closed form: (D12)
    puts q = c2 θ1/(j3 p²) per component on Θ', which the Coriolis forcing
    g p ωz Φ/(2ip + c2) of (D1) matches for a white rate of density
    S_ω = q |2ip + c2|²/(g p a1)²; over a block of T: σ = √(S_ω/T) (× ω1, in °/h)."""
    dt_tau = 2.0 * math.pi / (prm.p * SPP)
    pp = prm.p + 3.0 * prm.c2
    t_blk = default_block_samples(prm.p, pp, dt_tau) * dt_tau
    g = (1.0 - prm.j4) * prm.p
    q = prm.c2 * thermal_noise_per_c2(THERMAL_RAD2, prm)  # (D12)
    s_w = q * abs(2j * prm.p + prm.c2) ** 2 / (g * prm.p * A1_SETPOINT) ** 2
    return math.sqrt(s_w / t_blk) * OMEGA1 / DEG * 3600.0


def _published(res: dict[str, Any], prefix: str, lo: dict[str, list[float]],
               hi: dict[str, list[float]]) -> None:
    """``{prefix}_{median_rel_err,z3_frac,rms_z}_{lo,hi}`` of two runs' published rates."""
    for tag, d in (("lo", lo), ("hi", hi)):
        err = np.abs(np.asarray(d["pub_err"]))
        z = np.asarray(d["pub_z"])
        res[f"{prefix}_median_rel_err_{tag}"] = float(np.median(err)) if err.size else None
        res[f"{prefix}_z3_frac_{tag}"] = float(np.mean(z > 3.0)) if err.size else None
        res[f"{prefix}_rms_z_{tag}"] = float(np.sqrt(np.mean(z**2))) if err.size else None


def summarise(lo: dict[str, list[float]], hi: dict[str, list[float]],
              nominal: tuple[dict[str, list[float]], dict[str, list[float]]] | None = None,
              ) -> dict[str, Any]:
    """The bench keys from the two runs (and the two pilot-less pipeline runs)."""
    sl = slice(SETTLE_BLOCKS, None)
    r_lo, r_hi = (r * DEG for r in RATES_DEG_S)

    def arr(d: dict[str, list[float]], k: str) -> np.ndarray:
        return np.asarray(d[k][sl], dtype=np.float64)

    res: dict[str, Any] = {}
    for tag, key in (("", "wz"), ("_nominal", "wz_nom")):
        sf = (arr(hi, key) - arr(lo, key)) / (r_hi - r_lo)
        res[f"scale_factor_error_ppm{tag}"] = float(np.max(np.abs(sf - 1.0)) * 1e6)
        res[f"bias_error_deg_h{tag}"] = float(np.max(np.abs(arr(lo, key) - r_lo)) / DEG * 3600)
    for tag, key in (("", "wq"), ("_nominal", "wq_nom")):
        res[f"quadrature_rel_err{tag}"] = float(np.max(
            np.abs(arr(lo, key) - arr(lo, "wq_true")) / arr(lo, "wq_true")))
    res["q_rel_err"] = float(np.max(np.abs(arr(lo, "q") - arr(lo, "q_true")) / arr(lo, "q_true")))
    res["sigma2_abs_err"] = float(np.max(np.abs(arr(lo, "s2") - arr(lo, "s2_true"))))
    res["c1_rel_err"] = float(np.max(np.abs(arr(lo, "c1") - arr(lo, "c1_true"))
                                     / arr(lo, "c1_true")))
    _published(res, "published", lo, hi)
    if nominal is not None:
        _published(res, "published_nominal", *nominal)
        amb = np.concatenate([np.asarray(d["ambiguous"]) for d in nominal])
        res["published_nominal_ambiguous_frac"] = float(np.mean(amb)) if amb.size else None
    for key, name in (("pub_zq", "quadrature"), ("pub_zc2", "c2")):
        z = np.asarray(lo[key])
        res[f"published_{name}_z3_frac"] = float(np.mean(z > 3.0)) if z.size else None
    res["scale_factor_noise_floor_ppm"] = float(np.median(arr(lo, "q_std") / arr(lo, "q")) * 1e6)
    qt = arr(lo, "q_true")
    res["q_change"] = float(qt[-1] / qt[0] - 1.0)
    res["sigma2_change"] = float(arr(lo, "s2_true")[-1] - arr(lo, "s2_true")[0])
    lowest_deg_h = RATES_DEG_S[0] * 3600.0
    res["targets_met"] = {
        "scale_factor_300ppm": res["scale_factor_error_ppm"] <= 300.0,
        "bias_1pct_lowest_rate": res["bias_error_deg_h"] <= 0.01 * lowest_deg_h,
        "q_2pct": res["q_rel_err"] <= 0.02,
        "quadrature_5pct": res["quadrature_rel_err"] <= 0.05,
        "sigma2_1e-5": res["sigma2_abs_err"] <= 1e-5,
    }
    return res


def main(argv: list[str] | None = None) -> int:
    """Run the bench; the last line printed is a JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short ramp (< 60 s)")
    ap.add_argument("--blocks", type=int, default=None,
                    help="blocks over the ramp (default 14 quick, 60 full): more is slower")
    ap.add_argument("--drive", choices=("pll-agc", "open-loop"), default="pll-agc")
    ap.add_argument("--no-noise", action="store_true", help="Brownian and pick-off noise off")
    ap.add_argument("--no-drift", action="store_true", help="temperature constant")
    args = ap.parse_args(argv)
    blocks = args.blocks or (14 if args.quick else 60)
    if blocks <= SETTLE_BLOCKS + 1:
        ap.error(f"--blocks must exceed {SETTLE_BLOCKS + 1}")
    sc = Scenario(blocks, args.drive, not args.no_noise, not args.no_drift)
    prm = device()
    t0 = time.perf_counter()
    lo = run(RATES_DEG_S[0], sc, prm)
    hi = run(RATES_DEG_S[1], sc, prm)
    nominal = (run_nominal_pipeline(RATES_DEG_S[0], sc, prm),
               run_nominal_pipeline(RATES_DEG_S[1], sc, prm))
    res = summarise(lo, hi, nominal)
    if sc.noise:
        # the same ramp without noise: what is systematic (the targets are on
        # the drift), beside the noise floor of one block
        quiet = Scenario(blocks, sc.drive, False, sc.drift)
        free = summarise(run(RATES_DEG_S[0], quiet, prm), run(RATES_DEG_S[1], quiet, prm))
        for key in ("scale_factor_error_ppm", "bias_error_deg_h"):
            res[f"{key}_noise_free"] = free[key]
        res["targets_met_noise_free"] = {
            "scale_factor_300ppm": free["scale_factor_error_ppm"] <= 300.0,
            "bias_1pct_lowest_rate": free["bias_error_deg_h"] <= 0.01 * RATES_DEG_S[0] * 3600}
        res["bias_noise_floor_deg_h"] = bias_noise_floor_deg_h(prm, blocks)
    res.update(quick=args.quick, blocks=blocks, drive=sc.drive, noise=sc.noise,
               drift=sc.drift, engine="full", omega1_rad_s=OMEGA1,
               quadrature_deg_s=100.0 * RATES_DEG_S[0], rates_deg_s=list(RATES_DEG_S),
               wall_s=time.perf_counter() - t0)
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
