"""Speed of the reference integrations behind ``gyro-ident paper`` and ``validity``.

    python bench/reference_speed.py --quick      # < 60 s; last line: JSON

* ``rhs_us`` / ``fast_rhs_us``: one evaluation of (10)-(11), ``equations.rhs`` vs the
  scalar ``accuracy.fast_rhs`` (µs).
* ``integrate_s``: ``accuracy.integrate_interpolant`` (DOP853, rtol 1e-10, dense output)
  for SET1 over τ (2000 quick, 20000 full), and its number of steps.
* ``delta_dense_s``: evaluating (23) on that interpolant (dense, 64 points per 2π).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import timeit
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gyro_ident.model.accuracy import delta_numeric, fast_rhs, integrate_interpolant
from gyro_ident.model.equations import rhs
from gyro_ident.params import preset


def main() -> int:
    """Run the benchmark and print its JSON summary last."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    prm = preset("SET1")
    y = np.array([0.01, 0.0, 0.01, 0.0])
    f = fast_rhs(prm)
    n = 2000
    t_rhs = min(timeit.repeat(lambda: rhs(1.0, y, prm), number=n, repeat=3)) / n
    t_fast = min(timeit.repeat(lambda: f(1.0, y), number=n, repeat=3)) / n
    tau_max = 2000.0 if args.quick else 20000.0
    t0 = time.perf_counter()
    ip = integrate_interpolant(prm, tau_max)
    t1 = time.perf_counter()
    d = delta_numeric(prm, ip, tau_max)
    t2 = time.perf_counter()
    out = {
        "rhs_us": t_rhs * 1e6, "fast_rhs_us": t_fast * 1e6, "tau_max": tau_max,
        "integrate_s": t1 - t0, "steps": len(ip.h), "delta_dense_s": t2 - t1,
        "delta1_numeric": d.delta1, "delta2_numeric": d.delta2,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
