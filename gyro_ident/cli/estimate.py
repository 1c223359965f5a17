"""``gyro-ident estimate FILE --params NAME|FILE``: the estimator offline on a CSV.

The CSV has the header ``tau,phi,theta`` (dimensionless time) or ``t,phi,theta``
(seconds; needs ``omega1_rad_s`` in the parameters) and uniformly spaced rows. The
samples go through the same pipeline as the node (:func:`gyro_ident.estimator.pipeline.
step`) in chunks; each estimate is printed as one JSON line (``RateMessage``), the final
estimate last.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gyro_ident.errors import UsageError
from gyro_ident.estimator.methods import (
    DEFAULT_OUTPUT_DECIMATION,
    DEFAULT_WINDOW_PERIODS,
    METHODS,
    RATE_BANDWIDTHS_HELP,
    bandwidths_arg,
)
from gyro_ident.params import load_params

__all__ = ["add_parser", "read_signal_csv", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``estimate``."""
    p = subparsers.add_parser("estimate", help="run the rate estimator on a CSV of samples",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="CSV with header tau,phi,theta or t,phi,theta")
    p.add_argument("--params", required=True, help="parameter set name or file")
    p.add_argument("--window-periods", type=float, default=DEFAULT_WINDOW_PERIODS,
                   help="demodulation window in drive periods "
                        f"(default {DEFAULT_WINDOW_PERIODS:g})")
    p.add_argument("--chunk", type=int, default=4096, help="samples per chunk (default 4096)")
    p.add_argument("--every", type=int, default=DEFAULT_OUTPUT_DECIMATION,
                   help=f"print every k-th block's estimate (default {DEFAULT_OUTPUT_DECIMATION})")
    p.add_argument("--gyro-id", default="offline", help="gyro id in the output")
    p.add_argument("--method", choices=METHODS, default=METHODS[0],
                   help=f"what is printed as omega_z (default {METHODS[0]})")
    p.add_argument("--rate-bandwidths", type=bandwidths_arg, default=None, metavar="B,B,..",
                   help=RATE_BANDWIDTHS_HELP)
    p.set_defaults(func=run)


def read_signal_csv(path: Path) -> tuple[str, float, float, np.ndarray, np.ndarray]:
    """Read ``path``; return (time unit, t0, dt, φ, ϑ).

    Raises
    ------
    UsageError
        Naming the line and column of the first problem.
    """
    try:
        fh = path.open(newline="", encoding="utf-8")
    except OSError as err:
        raise UsageError(f"cannot read {path}: {err.strerror}") from None
    with fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        if header not in (["tau", "phi", "theta"], ["t", "phi", "theta"]):
            raise UsageError(f"{path}:1: header must be 'tau,phi,theta' or 't,phi,theta', "
                             f"got {','.join(header)!r}")
        rows: list[tuple[float, float, float]] = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != 3:
                raise UsageError(f"{path}:{lineno}: expected 3 columns, got {len(row)}")
            vals = []
            for col, cell in zip(header, row, strict=True):
                try:
                    v = float(cell)
                except ValueError:
                    raise UsageError(f"{path}:{lineno}: column {col!r}: not a number: "
                                     f"{cell.strip()!r}") from None
                if not math.isfinite(v):
                    raise UsageError(f"{path}:{lineno}: column {col!r}: not finite: {v}")
                vals.append(v)
            rows.append((vals[0], vals[1], vals[2]))
    if len(rows) < 2:
        raise UsageError(f"{path}: need at least two sample rows")
    data = np.array(rows)
    t = data[:, 0]
    steps = np.diff(t)
    dt = (t[-1] - t[0]) / (t.size - 1)
    bad = np.nonzero(~(np.abs(steps - dt) <= 1e-6 * abs(dt)) | (steps <= 0))[0]
    if bad.size:
        k = int(bad[0])
        raise UsageError(f"{path}:{k + 3}: column {header[0]!r}: samples must be uniformly "
                         f"spaced and increasing (step {steps[k]!r}, expected {dt!r})")
    unit = "tau" if header[0] == "tau" else "s"
    return unit, float(t[0]), float(dt), data[:, 1].copy(), data[:, 2].copy()


def run(args: argparse.Namespace) -> int:
    """Run the pipeline over the file and print one JSON line per estimate."""
    prm = load_params(args.params)
    unit, t0, dt, phi, theta = read_signal_csv(args.file)
    if unit == "s" and prm.omega1_rad_s is None:
        raise UsageError(f"{args.file}: time column 't' is in seconds but the parameters "
                         f"{args.params!r} give no omega1_rad_s; add it or use a 'tau' column")
    if args.chunk < 1 or args.every < 1:
        raise UsageError("--chunk and --every must be positive")
    # imported here: the input checks above answer fast, without compiling the kernels
    from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
    from gyro_ident.protocol.messages import RateMessage

    fields: dict[str, Any] = {"params": prm, "window_periods": args.window_periods,
                              "output_decimation": args.every, "method": args.method}
    if args.rate_bandwidths is not None:
        fields["dynamic"] = {"bandwidths_over_mech": args.rate_bandwidths}
    cfg = EstimatorConfig.model_validate(fields)
    state = initial_state(args.gyro_id)
    n = 0
    for seq, start in enumerate(range(0, phi.size, args.chunk)):
        stop = min(start + args.chunk, phi.size)
        chunk = Chunk(gyro_id=args.gyro_id, seq=seq, t0=t0 + start * dt, dt=dt,
                      time_unit=unit, drive=phi[start:stop], sense=theta[start:stop])
        state, estimates = step(state, chunk, cfg)
        for est in estimates:
            sys.stdout.write(RateMessage(**est.rate_fields()).model_dump_json() + "\n")
            n += 1
    if n == 0:
        raise UsageError(f"{args.file}: too short for one {args.window_periods}-period window "
                         f"({phi.size} samples)")
    return 0
