"""``gyro-ident validity``: how far the multiple-scales solution drifts from (10)-(11).

Computes and prints the table of ``docs/validity.md`` (Markdown, or JSON with
``--json``): every parameter set of the paper and a SET5 amplitude scan, over τ = 20000
(2000 with ``--quick``).
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any

from gyro_ident.errors import UsageError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register the ``validity`` command."""
    p = subparsers.add_parser(
        "validity", help="measure the validity of the multiple-scales solution",
        description=__doc__,
    )
    p.add_argument("--quick", action="store_true", help="τ = 2000 and fewer rows")
    p.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes to use (default: 2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Compute the table and print it."""
    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    from gyro_ident.paper.validity_table import format_markdown, run_table

    rows = run_table(quick=args.quick, jobs=args.jobs, progress=not args.no_progress)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(format_markdown(rows))
    return 0
