"""Slots go to corroborated gyros first (gyro_ident/nodes/admission.py): the pure rule,
and a real ``gyro-estimator`` whose ``--max-gyros`` slots are held by forged ids when a
real ``gyro-sim`` gyro (with its liveliness token) arrives, on loopback."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import threading
import time
from typing import Any

import numpy as np
import zenoh

from gyro_ident.nodes.admission import Vouchers, displaced
from gyro_ident.protocol.rates import rates_of
from tests.router_process import ROOT, close_all, free_port, gyro_node_command, wait_for


def test_displaced_is_the_stalest_uncorroborated_gyro() -> None:
    last = {"a": 5.0, "b": 1.0, "c": 3.0, "real": 0.5}
    assert displaced(last, {"real"}) == "b"
    assert displaced(last, {"real", "b"}) == "c"
    assert displaced(last, last) is None
    assert displaced({}, ()) is None


def test_vouchers_are_bounded() -> None:
    v = Vouchers(limit=2)
    v.update("a", True)
    v.update("b", True)
    v.update("c", True)  # beyond the bound: not remembered
    assert "a" in v and "b" in v and "c" not in v and v.ignored == 1 and len(v) == 2
    v.update("a", False)
    v.update("c", True)
    assert set(v) == {"b", "c"}
    v.update("c", True)  # a token seen again is no new entry
    assert len(v) == 2 and v.ignored == 1


def test_a_token_that_came_while_forged_ones_held_the_set_is_taken_when_they_go() -> None:
    """Zenoh announces a token once: 16 forged tokens filled the bound (4), a real gyro's
    came after them; when the forged ones go away the real one is held (it waited), and
    a waiting token that goes away is forgotten."""
    v = Vouchers(limit=4)
    for k in range(16):
        v.update(f"forged{k}", True)
    v.update("real", True)
    assert "real" not in v and v.ignored == 13
    for k in range(16):
        v.update(f"forged{k}", False)
    assert set(v) == {"real"}
    v.update("late", True)
    v.update("late", False)
    assert set(v) == {"real"}


def _chunk(gid: str, seq: int) -> bytes:
    """A valid v2 float64 chunk of 256 samples, packed by hand from docs/wire-format.md."""
    n, dt, w1 = 256, 2 * math.pi / 20 / 6283.19, 6283.19
    x = 0.01 * np.sin(np.arange(n) * 2 * math.pi / 20)
    g = gid.encode()
    hl = 72 + len(g) + (-(72 + len(g)) % 8)
    head = struct.pack("<4sHHBBHIQdddd", b"GYSG", 2, hl, 8, 0, len(g), n, seq, seq * n * dt,
                       dt, 1.0, w1) + struct.pack("<Qd", 5, math.nan)
    head += g + b"\0" * (hl - 72 - len(g))
    return head + x.astype("<f8").tobytes() * 2


def test_a_real_gyro_displaces_forged_ids_holding_every_slot() -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--listen", ep,
                            "--max-gyros", "3", "--status-period", "0.5"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    rates: list[float] = []
    node: dict[str, Any] = {}
    subs = [session.declare_subscriber("gyro/g1/rates", lambda s: rates.extend(
                [time.time()] * len(rates_of(str(s.key_expr), s.payload.to_bytes())))),
            session.declare_subscriber("gyro/estimator/*/status",
                                       lambda s: node.update(json.loads(s.payload.to_bytes())))]
    stop = threading.Event()

    def forge() -> None:  # three ids without a token, refreshed well within the TTL
        seq = 0
        while not stop.wait(0.2):
            for i in range(4 if seq > 10 else 3):  # a fourth, later, finds no room
                session.put(f"gyro/fake{i}/signals", _chunk(f"fake{i}", seq))
            seq += 1

    forger = threading.Thread(target=forge, daemon=True)
    sim = None
    try:
        forger.start()
        assert wait_for(lambda: node.get("gyros_served") == 3
                        and node.get("faults", {}).get("gyro_limit", 0) > 0, 60), node
        assert node["faults"].get("evicted", 0) == 0  # no token: fake3 displaced nobody
        sim = subprocess.Popen([*gyro_node_command("gyro-sim"), "--connect", ep,
                                "--params", "SET5", "--omega1", "6283.19", "--fs", "20x",
                                "--duration", "60s", "--gyro-id", "g1"], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert wait_for(lambda: len(rates) >= 50, 60), (len(rates), node)
        assert wait_for(lambda: node.get("faults", {}).get("evicted", 0) >= 1, 60), node
        assert node["gyros_served"] == 3
    finally:
        stop.set()
        forger.join(5)
        close_all(session, subs, [sim, est])
