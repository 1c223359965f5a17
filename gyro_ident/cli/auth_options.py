"""The authentication options shared by the commands that verify (``--keys``,
``--allow-unsigned``, ``--replay-window``) and the policy they describe."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gyro_ident.errors import UsageError

__all__ = ["add_auth_args", "auth_policy"]


def add_auth_args(parser: argparse.ArgumentParser, what: str, counted: str = "") -> None:
    """Add the options to ``parser``; ``what`` names the samples verified ("chunks"),
    ``counted`` how unsigned ones accepted are counted (help text)."""
    auth = parser.add_argument_group("authentication (docs/wire-format.md, signed chunks)")
    auth.add_argument("--keys", type=Path, default=None, metavar="DIR",
                      help=f"the gyros' keys (DIR/<id>.key, mode 0600, from gyro-ident "
                           f"keygen): {what} are verified before anything else, unsigned "
                           "or badly signed ones refused (unauthenticated)")
    auth.add_argument("--allow-unsigned", action="store_true",
                      help=f"with --keys: accept unsigned {what} too{counted} (not "
                           "once a gyro's signed ones verified), verify the signed ones")
    auth.add_argument("--replay-window", type=float, default=10.0, metavar="S",
                      help=f"refuse signed {what} signed before the newest of their gyro "
                           "or more than S seconds before or after now (replayed; "
                           "default 10)")


def auth_policy(args: argparse.Namespace, ids: tuple[str, ...] | None = None) -> Any:
    """The :class:`~gyro_ident.protocol.auth.AuthPolicy` of ``--keys`` (None without);
    with ``ids`` (and signing required) each of them needs a key."""
    from gyro_ident.protocol.auth import AuthPolicy, load_keys

    if args.keys is None:
        if args.allow_unsigned:
            raise UsageError("--allow-unsigned needs --keys DIR")
        return None
    window = replay_window_s(args)
    ring = load_keys(args.keys)
    if not ring.keys and not args.allow_unsigned:
        raise UsageError(f"--keys {args.keys}: no <id>.key file: everything would be "
                         "refused (gyro-ident keygen --gyro ID --out DIR)")
    for gid in ids or ():
        if not args.allow_unsigned:
            ring.require(gid)
    return AuthPolicy(ring, require=not args.allow_unsigned, replay_window_s=window)


def replay_window_s(args: argparse.Namespace) -> float:
    """``--replay-window``, checked: in (0, 3600] s."""
    if not 0 < args.replay_window <= 3600:
        raise UsageError(f"--replay-window: must be in (0, 3600] s, got {args.replay_window}")
    return float(args.replay_window)
