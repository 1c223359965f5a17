"""The adversarial suite (issues 13, 22): real estimator and simulator processes on
loopback, attacked by an independent publisher that packs chunks with ``struct``.

The attacks and their measurement are bench/attack.py's (run here in its --quick mode,
as a subprocess, without keys and with ``--signed``); these tests assert its JSON line:
the good gyro keeps ≥ 95 % of its estimates within 1e-3 of the truth (SET5's constant
ωz) and none is biased, every attack is counted on a status topic, RSS growth stays
within the stated bound, and SIGTERM under a flood ends the estimator while the flood
goes on (the bench sends until the process has exited; its ``shutdown_s`` is the
benchmark's figure, target ≤ 2 s, and the test's bound is 30 s, so that a loaded
machine cannot fail it). The pure pieces are tested beside: tests/test_stream_guard.py
(the guard), tests/test_auth.py (the screen) and the queue below.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from gyro_ident.nodes.ingress import FairQueue

ROOT = Path(__file__).resolve().parents[1]


def _bench(*options: str) -> dict[str, Any]:
    # the bench waits up to its CATCH_UP_S (300 s) for a loaded estimator to work through
    # what the attacks queued, while g1's estimates advance, and up to NEW_GYRO_WAIT_S
    # (120 s) for slot_exhaustion's new gyro
    res = subprocess.run([sys.executable, str(ROOT / "bench" / "attack.py"), "--quick",
                          *options], cwd=ROOT, capture_output=True, text=True, timeout=560)
    assert res.returncode == 0, res.stderr[-3000:]
    out: dict[str, Any] = json.loads(res.stdout.strip().splitlines()[-1])
    return out


def _judge_g1(out: dict[str, Any]) -> None:
    """What both modes must show of the good gyro and the estimator process."""
    assert out["good_fraction"] >= 0.95, (out["good_fraction_by_attack"], out["catch_up_s"],
                                          out)
    assert out["biased"] == 0, out
    for attack, c in out["counted"].items():
        assert c["increase"] > 0, (attack, c)
    # neither two forged chunks nor a poisoned one silence g1 for good: its estimates
    # resumed within the phase
    for attack in ("lock", "poison"):
        assert out["counted"][attack]["recovery_s"] is not None, out["counted"][attack]
    # the real chunk after a forged jump refutes it (protocol/stream.py): g1's next chunk
    # is estimated (counted in the stream's chunks, so a loaded machine shows the same);
    # waiting out the forger's silence took 0.5 s, 10 chunks
    assert out["counted"]["lock"]["recovery_chunks"] <= 2, out["counted"]["lock"]
    # a token on gyro/g1/** withdrew nothing of g1's: no fake with its own token displaced it
    assert out["counted"]["wildcard_keys"]["g1_evicted"] is False, out["counted"]
    # what the attacks leave behind within the bound; the peak (large messages in
    # flight, more of them on a loaded machine) within twice it
    assert out["rss_retained_mb"] <= out["rss_bound_mb"], out
    assert out["rss_growth_mb"] <= 2 * out["rss_bound_mb"], out
    assert out["estimator_exit"] == 0 and out["shutdown_s"] <= 30.0, out


@pytest.mark.timeout(580)
def test_attack_suite() -> None:
    out = _bench()
    _judge_g1(out)
    assert set(out["counted"]) == {"forged_seq", "shifted", "lock", "poison", "second_source",
                                   "replay_v1", "rogue_params", "wildcard_keys", "backlog",
                                   "id_flood", "huge", "slot_exhaustion"}
    assert out["counted"]["rogue_params"]["estimates_published"] == 0  # refused, not used
    # chunks of ids whose parameters never come wait within their share of the queue
    backlog = out["counted"]["backlog"]
    assert backlog["rss_growth_mb"] <= backlog["rss_bound_mb"], backlog
    # with keys the rogue's answers are refused one by one, and g9 is estimated unbiased
    keyed = out["rogue_params_keyed"]
    assert keyed["rogue_asked"] and keyed["params_unauthenticated"] >= 1, keyed
    assert keyed["params_conflict"] == 0 and keyed["biased"] == 0, keyed
    assert keyed["accurate"] >= 10, keyed


@pytest.mark.timeout(580)
def test_attack_suite_signed() -> None:
    """With g1's key required, every attack (each forgery also wrongly signed: g1's
    real key id, another key) is refused before the stream guard: counted
    unauthenticated on the node status and none of the stream counters it moves
    unsigned moved (``passed`` 0); g1's own chunks replayed, and relayed 2 s late, are
    counted ``replayed`` (the relay's never reaching the stream guard); the rogue's
    params answers are refused and the second estimator estimates g1 (every copy
    accurate); the RSS the attacks leave is within 50 MB."""
    out = _bench("--signed")
    _judge_g1(out)
    counted = out["counted"]
    assert set(counted) == {"forged_seq", "shifted", "lock", "poison", "second_source",
                            "replay_v1", "replay_signed", "relay_signed", "rogue_params",
                            "wildcard_keys", "id_flood", "huge", "slot_exhaustion"}
    for attack, c in counted.items():
        assert c.get("passed", 0) == 0, (attack, c)
    assert counted["replay_signed"]["old"] > 0, counted["replay_signed"]
    assert counted["relay_signed"]["increase"] > 0, counted["relay_signed"]
    rogue = counted["rogue_params"]
    assert rogue["params_conflict"] == 0 and rogue["estimates_published"] > 0, rogue
    assert out["rss_bound_mb"] == 50


def test_fair_queue_is_round_robin_and_bounded() -> None:
    q: FairQueue[str] = FairQueue(max_items=8, max_bytes=1000, share=0.5, quantum_bytes=10)
    for i in range(4):
        assert q.put("flood", f"f{i}", 10, 0.0)
    assert not q.put("flood", "f4", 10, 0.0)  # its share (4 of 8 items) is full
    assert not q.put("flood", "f5", 10, 1.0)  # shedding: no wait once it dropped
    assert q.put("good", "g0", 10, 0.0) and q.put("good", "g1", 10, 0.0)
    got = [q.get(0.0) for _ in range(6)]
    assert got == ["f0", "g0", "f1", "g1", "f2", "f3"]  # alternating while both have items
    assert q.get(0.0) is None and q.items == 0 and q.bytes == 0
    assert q.put("big", "b", 2000, 0.0)  # one item above the byte budget: an empty queue
    assert not q.put("small", "s", 10, 0.0)  # ... fills it


def test_fair_queue_serves_keys_by_bytes_not_by_turn() -> None:
    """Deficit round robin: a key of 1 MiB items and two keys of 16 KiB items, all
    backlogged; over any prefix of the service each key's bytes stay within one large
    item plus a quantum of the fair share, and a small key's item never waits behind
    more than one large item. Reference: the fluid fair share, computed here."""
    big, small, quantum = 1 << 20, 16 << 10, 16 << 10
    q: FairQueue[tuple[str, int]] = FairQueue(max_items=10_000, max_bytes=1 << 30,
                                              share=1.0, quantum_bytes=quantum)
    for _ in range(40):
        assert q.put("flood", ("flood", big), big, 0.0)
    for key in ("g1", "g2"):
        for _ in range(64 * 40):
            assert q.put(key, (key, small), small, 0.0)
    served = {"flood": 0, "g1": 0, "g2": 0}
    since_small = 0
    for _ in range(2000):
        item = q.get(0.0)
        assert item is not None
        key, nbytes = item
        served[key] += nbytes
        since_small = since_small + 1 if key == "flood" else 0
        assert since_small <= 1  # never two large items in a row while small ones wait
        fair = sum(served.values()) / 3
        for k, b in served.items():
            assert abs(b - fair) <= big + quantum, (k, served)
    assert min(served.values()) > 0


def test_fair_queue_close_wakes_a_waiting_put() -> None:
    q: FairQueue[int] = FairQueue(max_items=1, max_bytes=100)
    assert q.put("k", 1, 1, 0.0)
    result: list[bool] = []
    t = threading.Thread(target=lambda: result.append(q.put("j", 2, 1, 30.0)))
    t.start()
    q.close()
    t.join(5)
    assert not t.is_alive() and result == [False]
