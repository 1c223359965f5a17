#!/usr/bin/env python3
"""Independent hold-out: quadrature-dominated devices integrated by code that is not ours.

    python bench/holdout.py --quick      # < 60 s; last line: JSON

What issue 20's hold-out did, end to end: (E1)–(E2) of docs/device-errors.md, written out
in this file (its own right-hand side, not ``gyro_ident.model``), integrated by scipy's
DOP853 (rtol 1e-10, atol 1e-13) from rest, sampled 16 times per drive period, with white
pick-off noise from numpy, written to a ``tau,phi,theta`` CSV and read by
``gyro-ident estimate`` (a subprocess of the command, the default dynamic readout) with
the pilot told on the command line and a parameters file telling a nominal device:
c2 10 % high, σ2 = 0, kq = 0.

Devices (dimensionless; j1 = j2 = j4 = 0, j3 = 1, open-loop drive f0 sin(p τ), p = 1)
--------------------------------------------------------------------------------------
``issue20``   the issue's: c1 = c2 = 5e-4, f0 = 4.5e-6, α1 = α2 = 1, σ2 = 1e-4,
              kq = 1e-4 (kq² = 0.04 c1 c2), ωz = 1e-5 (quadrature 10×), the pilot
              fp = 2e-6 at pp = p + 3 c2, σ = 2e-6 per sample
``harder``    quadrature 30× the rate, kq² = 0.4 c1 c2, α2 = 0.5, the pilot 4 c2 away,
              σ = 5e-6 per sample (the rest as ``issue20``)

Keys (per device, under ``devices``; the worst at the top level)
-----------------------------------------------------------------
``lock_time_over_sense_tc``   from the start until the published c2 is within 0.1 % and
                              σ2 within 1e-6 of the truth and they stay there, in sense
                              time constants 2/c2; None if never (the rule of
                              ``bench/quadrature_lock.py``, ``locked_from``)
``beyond_3std``               the fraction of every published ωz more than 3 published
                              std from the truth, start-up included
``rate_median_rel_err_after_8tc``   median |ωz/truth − 1| from 8 time constants on
``rate_median_std_rel_after_8tc``   median published std / |ωz| there
``rms_z_after_8tc``           rms of |error|/std there (1: a std neither too small nor
                              too large)
``c2_max_rel_err_after_8tc``, ``sigma2_max_abs_err_after_8tc``   the device errors there
``estimates``, ``integrate_s``, ``estimate_s``   the run's size and wall times
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from quadrature_lock import locked_from
from scipy.integrate import solve_ivp

SPP = 16
DT = 2.0 * math.pi / SPP
C1 = C2 = 5e-4
SIGMA2 = 1e-4
F0 = 4.5e-6
FP = 2e-6
TC = 2.0 / C2


@dataclass(frozen=True)
class Device:
    """One device of the class; the rest of the parameters as in the module docstring."""

    name: str
    quadrature_over_rate: float
    hybridisation: float  # kq²/(c1 c2)
    alpha2: float
    pilot_c2: float
    noise: float

    @property
    def kq(self) -> float:
        return math.sqrt(self.hybridisation * C1 * C2)

    @property
    def omega_z(self) -> float:
        return self.kq / self.quadrature_over_rate

    @property
    def pp(self) -> float:
        return 1.0 + self.pilot_c2 * C2


def rhs(tau: float, y: np.ndarray, d: Device) -> list[float]:
    """(E1)–(E2) with j1 = j2 = j4 = 0, j3 = 1, σ1 = 0, α1 = 1, p = 1, no thermal noise:

        φ'' + φ − φ³ + c1 φ' − ωz ϑ' + kq ϑ = f0 sin τ
        ϑ'' + (1 + σ2)² ϑ − α2 ϑ³ + c2 ϑ' + ωz φ' + kq φ = fp sin(pp τ)
    """
    phi, dphi, th, dth = y
    wz, kq = d.omega_z, d.kq
    ddphi = F0 * math.sin(tau) - (phi - phi**3 + C1 * dphi - wz * dth + kq * th)
    ddth = FP * math.sin(d.pp * tau) - ((1.0 + SIGMA2) ** 2 * th - d.alpha2 * th**3
                                        + C2 * dth + wz * dphi + kq * phi)
    return [dphi, ddphi, dth, ddth]


def integrate(d: Device, span_tau: float, seed: int = 0) -> np.ndarray:
    """Columns τ, φ, ϑ from rest, 16 samples per period, with the device's pick-off
    noise (numpy's default_rng(seed))."""
    n = int(span_tau / DT)
    tau = np.arange(n) * DT
    sol = solve_ivp(rhs, (0.0, tau[-1]), [0.0, 0.0, 0.0, 0.0], method="DOP853",
                    t_eval=tau, rtol=1e-10, atol=1e-13, args=(d,))
    if not sol.success:
        raise RuntimeError(f"{d.name}: solve_ivp failed: {sol.message}")
    rng = np.random.default_rng(seed)
    phi = sol.y[0] + rng.normal(0.0, d.noise, n)
    theta = sol.y[2] + rng.normal(0.0, d.noise, n)
    return np.column_stack((tau, phi, theta))


def told_params(d: Device) -> dict[str, float]:
    """The parameters file: the device as a data sheet gives it (c2 10 % high, σ2 = 0,
    kq = 0, the rate unknown)."""
    return {"sigma1": 0.0, "sigma2": 0.0, "f0": F0, "alpha1": 1.0, "alpha2": d.alpha2,
            "c1": C1, "c2": 1.1 * C2, "omega_z": 0.0, "j3": 1.0, "kq": 0.0}


def estimate(d: Device, samples: np.ndarray, folder: Path) -> list[dict[str, Any]]:
    """``gyro-ident estimate`` on the samples, the pilot told on the command line."""
    csv = folder / f"{d.name}.csv"
    with csv.open("w", encoding="utf-8") as f:
        f.write("tau,phi,theta\n")
        np.savetxt(f, samples, delimiter=",", fmt="%.17g")
    prm = folder / f"{d.name}-params.json"
    prm.write_text(json.dumps(told_params(d)), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "gyro_ident.cli.main", "estimate", str(csv), "--params",
         str(prm), "--pilot-amplitude", repr(FP), "--pilot-frequency", repr(d.pp),
         "--pilot-phase", "0"], capture_output=True, text=True, check=True, timeout=1800)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def report(d: Device, ests: list[dict[str, Any]]) -> dict[str, Any]:
    """The keys of the module docstring from the published estimates."""
    tau = np.array([e["t"] for e in ests])  # τ: the parameters give no ω1
    wz = np.array([e["omega_z"] if e["omega_z"] is not None else math.nan for e in ests])
    std = np.array([e["omega_z_std"] for e in ests])
    c2 = np.array([e.get("c2_est") if e.get("c2_est") is not None else math.nan
                   for e in ests])
    s2 = np.array([e.get("sigma2_est") if e.get("sigma2_est") is not None else math.nan
                   for e in ests])
    locked = locked_from(tau, c2 / C2 - 1.0, s2 - SIGMA2)
    lock = None if locked is None else locked / TC
    z = np.abs(wz - d.omega_z) / std
    late = tau >= 8.0 * TC
    return {
        "lock_time_over_sense_tc": lock,
        "beyond_3std": float(np.mean(~(z <= 3.0))),
        "rate_median_rel_err_after_8tc": float(np.median(np.abs(wz[late] / d.omega_z - 1.0))),
        "rate_median_std_rel_after_8tc": float(np.median(std[late] / abs(d.omega_z))),
        "rms_z_after_8tc": float(np.sqrt(np.mean(z[late] ** 2))),
        "c2_max_rel_err_after_8tc": float(np.max(np.abs(c2[late] / C2 - 1.0))),
        "sigma2_max_abs_err_after_8tc": float(np.max(np.abs(s2[late] - SIGMA2))),
        "estimates": int(tau.size),
    }


DEVICES = (Device("issue20", 10.0, 0.04, 1.0, 3.0, 2e-6),
           Device("harder", 30.0, 0.4, 0.5, 4.0, 5e-6))


def main(argv: list[str] | None = None) -> int:
    """Run the bench; the last line printed is a JSON object."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="the issue's device over 12 sense time constants (< 60 s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    devices = DEVICES[:1] if args.quick else DEVICES
    span = (12.0 if args.quick else 20.0) * TC
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="gyro-holdout-") as tmp:
        for d in devices:
            t1 = time.perf_counter()
            samples = integrate(d, span)
            t2 = time.perf_counter()
            rep = report(d, estimate(d, samples, Path(tmp)))
            rep.update(integrate_s=round(t2 - t1, 1), estimate_s=round(time.perf_counter() - t2, 1))
            out[d.name] = rep
            sys.stderr.write(f"{d.name}: lock {rep['lock_time_over_sense_tc']} tc, beyond 3 "
                             f"std {rep['beyond_3std']:.4f}, rate after 8 tc "
                             f"{rep['rate_median_rel_err_after_8tc']:.4f}\n")
    locks = [r["lock_time_over_sense_tc"] for r in out.values()]
    res = {"bench": "holdout", "quick": args.quick,
           "lock_time_over_sense_tc_max": None if None in locks else max(locks),
           "beyond_3std_max": max(r["beyond_3std"] for r in out.values()),
           "devices": out, "wall_s": round(time.perf_counter() - t0, 1)}
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
