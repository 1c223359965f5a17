"""``gyro-ident keygen``: write a new random key for each gyro, ``DIR/<id>.key`` (0600).

The key signs the gyro's chunks (``gyro-sim --keys DIR``) and verifies them
(``gyro-estimator --keys DIR``); see :mod:`gyro_ident.protocol.auth` and
``docs/wire-format.md``. A key file is never overwritten: to rotate a key, delete its
file, write a new one, copy it to the gyro's simulator and estimator hosts and restart
both.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register the ``keygen`` command."""
    p = subparsers.add_parser("keygen", help="write per-gyro keys for signed chunks",
                              description=__doc__)
    p.add_argument("--gyro", action="append", required=True, metavar="ID",
                   help="gyro id (repeat for several)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="key directory (created with mode 0700 if missing)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write one key per ``--gyro``; print each file's path."""
    from gyro_ident.protocol.auth import write_keys

    for path in write_keys(args.out, list(dict.fromkeys(args.gyro))):
        print(path)
    return 0
