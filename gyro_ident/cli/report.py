"""``gyro-ident report IN.mcap``: figures and a JSON summary from a recording.

The analysis lives in :mod:`gyro_ident.offline.report` (pure); this module only parses the
options and prints the summary table.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from gyro_ident.errors import UsageError
from gyro_ident.offline.report import format_summary, write_report


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``report``."""
    p = subparsers.add_parser(
        "report", help="estimate vs truth, error histogram and Allan deviation of a recording",
        description="From an MCAP recording (gyro-ident record) write, per gyro, "
        "estimate_vs_truth_<id>.png, error_hist_<id>.png, allan_<id>.png and a "
        "summary.json (errors, angle random walk, bias instability and rate random walk "
        "in rad/s and °/h, °/√h, warnings, lost estimates) into --out and prints a table "
        "whose column headers name their units. The Allan analysis uses estimate − truth "
        "when the truth is recorded, else the estimate, after the device's start-up (by "
        "the device's own time: 20 time constants from the simulation start on the "
        "truth's clock, else the estimates the estimator flags 'settling' at the "
        "beginning; the rule applied is printed) and on the longest stationary stretch "
        "(or --segment); see docs/report.md.")
    p.add_argument("recording", type=Path, metavar="IN.mcap", help="recording to read")
    p.add_argument("--out", type=Path, default=Path("report-out"), metavar="DIR",
                   help="output directory (default: report-out)")
    p.add_argument("--gyro", action="append", default=None, metavar="ID",
                   help="report only this gyro (repeatable; default: every gyro)")
    p.add_argument("--skip", type=float, default=0.0, metavar="T",
                   help="ignore each gyro's first T time units (s, or τ) of estimates: "
                        "a start-up transient (default 0)")
    p.add_argument("--segment", default=None, metavar="T0:T1",
                   help="Allan analysis on this stretch only (time unit of the recording); "
                        "default: the longest stationary stretch after the start-up")
    p.add_argument("--allow-truncated", action="store_true",
                   help="read the complete chunks of a file left by a killed recorder")
    p.set_defaults(func=run)


def parse_segment(text: str | None) -> tuple[float, float] | None:
    """``"T0:T1"`` as (t0, t1) with t0 < t1, both finite; None for None."""
    if text is None:
        return None
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(f"--segment: expected T0:T1 (two numbers), got {text!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise UsageError(f"--segment: need finite T0 < T1, got {text!r}")
    return t0, t1


def run(args: argparse.Namespace) -> int:
    """Write the report; errors (bad file, no rate messages) exit 2 through main."""
    if not args.skip >= 0 or args.skip == float("inf"):
        raise UsageError(f"--skip: must be >= 0 and finite, got {args.skip}")
    summary = write_report(args.recording, args.out, gyros=args.gyro,
                           allow_truncated=args.allow_truncated, skip=args.skip,
                           segment=parse_segment(args.segment))
    print(format_summary(summary))
    print(f"wrote {', '.join(summary['files'])} and summary.json to {args.out}")
    return 0
