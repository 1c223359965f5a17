"""Accuracy of the estimator on the equations of motion (10)-(11) (simulator full engine).

    python bench/accuracy.py --quick      # < 60 s; last line: JSON

Cases
-----
* ``set5_rel_err``: SET5 noise-free, settled; |ωz_published/ωz − 1| of the last estimate.
* ``set6_max_rel_err_corrected`` / ``set6_max_rel_err_88``: SET6 (σ1 = −1e−5) with
  σ2 ∈ [−1e−3, 1e−3] and c1 = c2 ∈ {6e−5, 1.2e−4, 2e−4}; the estimator is told σ2 = 0
  (it estimates σ2 itself). Only operating points with a single steady state
  (:func:`gyro_ident.model.steady_state.steady_states`) count; the others are listed in
  ``set6_skipped_multivalued``.
* ``noise_std_over_crlb``: SET5 with white Gaussian pick-off noise of std σ per sample
  on φ and ϑ. Each block estimate uses M samples; the Cramér–Rao bound of the amplitude
  of a sinusoid of known frequency in white noise is var(â) ≥ 2σ²/M (Fisher information
  of (X, Y) in x = X cos + Y sin + noise is diag(Σcos², Σsin²)/σ² ≈ (M/2σ²) I), and
  through (88) ωz = c2 a2/a1: var(ω̂)/ωz² ≥ (2σ²/M)(1/a1² + 1/a2²) (the phase terms of
  (87) vanish at Δ = π). The ratio is the spread of the published per-block estimates
  (before the Kalman filter) over that bound; the Kalman output's spread and its
  reported std are given beside it.

Settling: each run starts the full engine from the slow-flow steady state (fixed point
of (59) polished by Newton, reconstructed with exact derivatives by (55)-(56)), so only
the small mismatch between the asymptotic and the true steady state has to decay
(rate ~c/2); the estimate is taken after ``settle`` = 12/c τ (capped) in quick mode.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gyro_ident.estimator.pipeline import Estimate, EstimatorConfig, initial_state, step
from gyro_ident.model.slow_flow import reconstruct
from gyro_ident.model.steady_state import steady_states
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.engine_full import FullState
from gyro_ident.sim.simulation import GyroSimulation, SimConfig, SimState
from gyro_ident.testing.signals import steady_amplitudes

SPP = 20.0  # samples per drive period


def run_case(prm: GyroParams, settle: float, measure: float, window: float = 50.0,
             noise_std: float = 0.0, seed: int = 0) -> list[Estimate]:
    """Estimates after ``settle`` τ, over ``measure`` τ, on the full equations."""
    sim = GyroSimulation(SimConfig(params=prm, engine="full", samples_per_period=SPP,
                                   dtype="float64"), "bench")
    a1c, a2c = steady_amplitudes(prm)
    phi, dphi, _, th, dth, _ = reconstruct(np.zeros(1), np.array([a1c]), np.array([a2c]), prm,
                                           derivatives=True)
    s = sim.state
    sim.state = SimState(s.seq, s.k, FullState(0, np.array([phi[0], dphi[0], th[0], dth[0]])),
                         s.noise, s.rng_states)
    cfg = EstimatorConfig.model_validate(dict(  # the quasi-static identification, every block
        params=prm.replace(sigma2=0.0), window_periods=window, method="corrected",
        output_decimation=1, warnings=dict(fold_check="off")))
    rng = np.random.default_rng(seed)
    state = initial_state("bench")
    out: list[Estimate] = []
    dtau = sim.config.dt_tau
    n_total = int((settle + measure) / dtau)
    chunk = 65536
    done = 0
    while done < n_total:
        ch = sim.next_chunk(min(chunk, n_total - done))
        if noise_std > 0:
            ch = type(ch)(**{**ch.__dict__,
                             "drive": ch.drive + noise_std * rng.standard_normal(ch.drive.size),
                             "sense": ch.sense + noise_std * rng.standard_normal(ch.sense.size)})
        done += ch.drive.size
        state, ests = step(state, ch, cfg)
        out += [e for e in ests if e.tau > settle]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (< 60 s)")
    args = ap.parse_args()
    t_start = time.perf_counter()
    cap = 1.5e5 if args.quick else 6e5
    res: dict[str, object] = {}

    prm5 = preset("SET5")
    e5 = run_case(prm5, settle=min(12 / prm5.c1, cap), measure=3e3)
    res["set5_rel_err"] = abs(e5[-1].omega_z / prm5.omega_z - 1)
    res["set5_rel_err_88"] = abs(e5[-1].omega_z_88 / prm5.omega_z - 1)

    worst_c = worst_88 = 0.0
    skipped, rows = [], []
    for c in (6e-5, 1.2e-4, 2e-4):
        for s2 in (-1e-3, -5e-4, -2e-4, 0.0, 2e-4, 5e-4, 1e-3):
            prm = preset("SET6").replace(c1=c, c2=c, sigma2=s2)
            if len(steady_states(prm)) > 1:
                skipped.append([c, s2])
                continue
            est = run_case(prm, settle=min(12 / c, cap), measure=2e3)[-1]
            ec = abs(est.omega_z / prm.omega_z - 1)
            e88 = abs(est.omega_z_88 / prm.omega_z - 1)
            rows.append({"c": c, "sigma2": s2, "rel_err_corrected": ec, "rel_err_88": e88,
                         "sigma2_est": est.sigma2_est})
            worst_c, worst_88 = max(worst_c, ec), max(worst_88, e88)
    res["set6_max_rel_err_corrected"] = worst_c
    res["set6_max_rel_err_88"] = worst_88
    res["set6_cases"] = len(rows)
    res["set6_skipped_multivalued"] = skipped
    res["set6_max_sigma2_err"] = max(abs(r["sigma2_est"] - r["sigma2"]) for r in rows)

    sig = 2e-5
    en = run_case(prm5, settle=min(12 / prm5.c1, cap), measure=4e5 if args.quick else 2e6,
                  noise_std=sig, seed=1)
    raw = np.array([e.omega_z_raw for e in en])
    filt = np.array([e.omega_z for e in en])
    m = en[0].n_samples
    a1, a2 = np.mean([e.a1 for e in en]), np.mean([e.a2 for e in en])
    crlb = prm5.omega_z * math.sqrt(2 * sig**2 / m * (1 / a1**2 + 1 / a2**2))
    res["noise_std_over_crlb"] = float(np.std(raw, ddof=1) / crlb)
    res["noise_blocks"] = len(en)
    res["noise_crlb_rel"] = crlb / prm5.omega_z
    half = len(en) // 2
    res["kalman_std_over_crlb"] = float(np.std(filt[half:], ddof=1) / crlb)
    res["kalman_reported_std_over_crlb"] = float(en[-1].omega_z_std / crlb)
    res["set6_rows"] = rows
    res["elapsed_s"] = round(time.perf_counter() - t_start, 2)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
