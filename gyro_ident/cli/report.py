"""``gyro-ident report IN.mcap``: figures and a JSON summary from a recording.

The analysis lives in :mod:`gyro_ident.offline.report` (pure); this module only parses the
options and prints the summary table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gyro_ident.errors import UsageError
from gyro_ident.offline.report import format_summary, write_report


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``report``."""
    p = subparsers.add_parser(
        "report", help="estimate vs truth, error histogram and Allan deviation of a recording",
        description="From an MCAP recording (gyro-ident record) write, per gyro, "
        "estimate_vs_truth_<id>.png, error_hist_<id>.png, allan_<id>.png and a "
        "summary.json (errors, angle random walk, bias instability, warnings, lost "
        "estimates) into --out.")
    p.add_argument("recording", type=Path, metavar="IN.mcap", help="recording to read")
    p.add_argument("--out", type=Path, default=Path("report-out"), metavar="DIR",
                   help="output directory (default: report-out)")
    p.add_argument("--gyro", action="append", default=None, metavar="ID",
                   help="report only this gyro (repeatable; default: every gyro)")
    p.add_argument("--skip", type=float, default=0.0, metavar="T",
                   help="ignore each gyro's first T time units (s, or τ) of estimates: "
                        "a start-up transient (default 0)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="read the complete chunks of a file left by a killed recorder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the report; errors (bad file, no rate messages) exit 2 through main."""
    if not args.skip >= 0 or args.skip == float("inf"):
        raise UsageError(f"--skip: must be >= 0 and finite, got {args.skip}")
    summary = write_report(args.recording, args.out, gyros=args.gyro,
                           allow_truncated=args.allow_truncated, skip=args.skip)
    print(format_summary(summary))
    print(f"wrote {', '.join(summary['files'])} and summary.json to {args.out}")
    return 0
