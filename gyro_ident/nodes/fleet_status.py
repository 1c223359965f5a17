"""What ``gyro-ident fleet status`` collects from a running deployment (one bounded pass).

Liveliness tokens under ``gyro/**`` (gyros and nodes), the routers (connected zids and
the admin spaces ``@/*/router`` the ACL lets us read), ``gyro/*/rate/last`` (each gyro's
last estimate) and, listened to for the whole timeout, ``gyro/*/status`` (which node
publishes ``running`` for each gyro). The owner of each gyro is the fleet assignment
(:func:`gyro_ident.nodes.assignment.assign`) over the live estimator tokens.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import zenoh

from gyro_ident.nodes.assignment import assign
from gyro_ident.protocol.keys import (
    EVERYTHING,
    RATE_LAST_PATTERN,
    STATUS_PATTERN,
    gyro_from_alive_key,
    gyro_id_from_key,
    node_from_alive_key,
)

__all__ = ["collect"]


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
