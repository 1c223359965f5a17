"""``gyro-ident fleet status``: the nodes and gyroscopes of a running deployment.

Asks, all within ``--timeout`` seconds (default 2):

* liveliness tokens under ``gyro/**``: gyros (``gyro/<id>/alive``, held by their
  simulator) and nodes (``gyro/<role>/<node>/alive``, role ``estimator``, ``sim``,
  ``recorder``);
* routers: the zids of the routers this session is connected to, and every router's
  admin space ``@/*/router`` where the ACL lets us read it;
* ``gyro/*/rate/last``: the last estimate of each gyro;
* ``gyro/*/status`` (listened to for the whole timeout): which estimator node publishes
  ``running`` statuses for each gyro (``served_by``).

The ``owner`` column is the fleet assignment (:func:`gyro_ident.nodes.assignment.assign`)
over the live estimator tokens (:func:`gyro_ident.nodes.fleet_status.collect`): with a
healthy fleet ``served_by`` equals ``owner``. Output: a table, or one JSON object with
``--json`` (keys ``routers``, ``nodes``, ``gyros``).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from gyro_ident.errors import UsageError
from gyro_ident.nodes.fleet_status import collect
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args

__all__ = ["add_parser", "format_table", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``fleet``."""
    parser = subparsers.add_parser(
        "fleet", help="fleet status: nodes, gyroscopes, owners and last estimates",
        description=__doc__,
    )
    parser.add_argument("action", choices=("status",), help="what to do (status)")
    parser.add_argument("--timeout", type=float, default=2.0, metavar="S",
                        help="how long to ask and listen (default 2 s)")
    parser.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    add_zenoh_args(parser)
    parser.set_defaults(func=run)


def _num(x: Any, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def format_table(status: dict[str, Any]) -> str:
    """The human-readable form of :func:`collect`'s result."""
    lines = [f"routers: {', '.join(status['routers']) or '-'}", "nodes:"]
    lines += [f"  {n['role']:<10} {n['node']}" for n in status["nodes"]] or ["  -"]
    head = (f"{'gyro':<10} {'alive':<5} {'owner':<12} {'served_by':<16} {'seq':>8} "
            f"{'t':>10} {'omega_z':>13} {'omega_z_rad_s':>13} {'std':>10}  warnings")
    lines += ["gyroscopes:", head]
    for g in status["gyros"]:
        m = g["last"] or {}
        warns = ",".join(w.get("code", "?") for w in m.get("warnings", []))
        lines.append(
            f"{g['gyro_id']:<10} {'yes' if g['alive'] else 'no':<5} {g['owner'] or '-':<12} "
            f"{','.join(g['served_by']) or '-':<16} {_num(m.get('seq'), 'd'):>8} "
            f"{_num(m.get('t'), '.3f'):>10} {_num(m.get('omega_z'), '.6e'):>13} "
            f"{_num(m.get('omega_z_rad_s'), '.5g'):>13} {_num(m.get('omega_z_std'), '.2e'):>10}"
            f"  {warns or '-'}")
    if not status["gyros"]:
        lines.append("-")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """``gyro-ident fleet status``."""
    if not 0 < args.timeout <= 600:
        raise UsageError(f"--timeout: must be in (0, 600] s, got {args.timeout}")
    validate_zenoh_args(args)
    session = open_session(args)
    try:
        status = collect(session, args.timeout)
    finally:
        session.close()
    if args.json:
        sys.stdout.write(json.dumps(status) + "\n")
    else:
        sys.stdout.write(format_table(status) + "\n")
    return 0
