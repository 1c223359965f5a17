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

The ``owner`` column is the fleet assignment (:func:`gyro_ident.offline.assignment.assign`) over the
live estimator tokens: with a healthy fleet ``served_by`` equals ``owner``. Output: a table,
or one JSON object with ``--json`` (keys ``routers``, ``nodes``, ``gyros``).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

import zenoh

from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.offline.assignment import assign
from gyro_ident.protocol.keys import (
    EVERYTHING,
    RATE_LAST_PATTERN,
    STATUS_PATTERN,
    gyro_from_alive_key,
    gyro_id_from_key,
    node_from_alive_key,
)

__all__ = ["add_parser", "collect", "format_table", "run"]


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


def _classify(key: str, gyros: set[str], nodes: set[tuple[str, str]]) -> None:
    gyro = gyro_from_alive_key(key)
    if gyro is not None:
        gyros.add(gyro)
        return
    node = node_from_alive_key(key)
    if node is not None:
        nodes.add(node)


def collect(session: zenoh.Session, timeout_s: float) -> dict[str, Any]:
    """Everything ``fleet status`` shows, as a JSON-ready mapping (bounded by ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    lock = threading.Lock()
    serving: dict[str, dict[str, str]] = {}

    def on_status(sample: zenoh.Sample) -> None:
        try:
            m = json.loads(sample.payload.to_bytes())
            gid, node, state = str(m["gyro_id"]), str(m["node"]), str(m["state"])
        except (ValueError, KeyError, TypeError):
            return
        with lock:
            serving.setdefault(gid, {})[node] = state

    sub = session.declare_subscriber(STATUS_PATTERN, on_status)
    gyros: set[str] = set()
    nodes: set[tuple[str, str]] = set()
    routers = {str(z) for z in session.info.routers_zid()}
    budget = max(0.1, timeout_s / 3)
    for reply in session.liveliness().get(EVERYTHING, timeout=budget):
        if reply.ok is not None:
            _classify(str(reply.ok.key_expr), gyros, nodes)
    try:
        for reply in session.get("@/*/router", timeout=min(budget, 0.5)):
            if reply.ok is not None:
                routers.add(str(reply.ok.key_expr).split("/")[1])
    except zenoh.ZError:
        pass
    last: dict[str, dict[str, Any]] = {}
    for reply in session.get(RATE_LAST_PATTERN, timeout=budget):
        if reply.ok is None:
            continue
        gid = gyro_id_from_key(str(reply.ok.key_expr))
        try:
            msg = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if gid is not None and (gid not in last or msg.get("t", 0) > last[gid].get("t", 0)):
            last[gid] = msg
    time.sleep(max(0.0, deadline - time.monotonic()))
    sub.undeclare()
    with lock:
        served = {g: sorted(n for n, s in nodes_.items() if s == "running")
                  for g, nodes_ in serving.items()}
    estimators = sorted(n for role, n in nodes if role == "estimator")
    all_gyros = sorted(gyros | last.keys() | served.keys())
    owners = assign(all_gyros, estimators)
    return {
        "routers": sorted(routers),
        "nodes": [{"role": r, "node": n} for r, n in sorted(nodes)],
        "gyros": [{"gyro_id": g, "alive": g in gyros, "owner": owners[g],
                   "served_by": served.get(g, []), "last": last.get(g)} for g in all_gyros],
    }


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
