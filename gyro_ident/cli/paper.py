"""``gyro-ident paper OUTDIR``: reproduce the paper's figures and numbers.

Writes fig03, fig04, fig06, fig13 (time histories, this package), fig05, fig07-fig12,
fig14 (resonance curves, :mod:`gyro_ident.paper.resonance_figures`) as PNG and
``OUTDIR/results.json`` (our numbers beside the paper's).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from gyro_ident.errors import UsageError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register the ``paper`` command."""
    p = subparsers.add_parser(
        "paper", help="reproduce the paper's figures and numbers into OUTDIR",
        description=__doc__,
    )
    p.add_argument("outdir", type=Path, help="output directory (created if absent)")
    p.add_argument("--quick", action="store_true",
                   help="shorter spans and coarser sweeps (for tests, < 60 s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes to use (default: 2)")
    p.set_defaults(func=run)


def _prepare(outdir: Path) -> Path:
    if outdir.exists() and not outdir.is_dir():
        raise UsageError(f"OUTDIR {outdir} exists and is not a directory")
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"cannot create OUTDIR {outdir}: {err.strerror}") from None
    if not os.access(outdir, os.W_OK):
        raise UsageError(f"OUTDIR {outdir} is not writable")
    return outdir


def run(args: argparse.Namespace) -> int:
    """Run the reproduction; print the path of results.json."""
    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    from gyro_ident.paper.results import run_paper

    outdir = _prepare(args.outdir)
    path = run_paper(outdir, quick=args.quick, progress=not args.no_progress, jobs=args.jobs)
    print(path)
    return 0
