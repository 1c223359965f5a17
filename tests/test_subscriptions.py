"""A fleet member's per-gyro signal subscriptions (gyro_ident.nodes.subscriptions) on a
real Zenoh session (loopback).

Reference: what a put on each key delivers to the callback. A session routes its own
puts to its own subscribers when they are put (the callbacks may run in another order),
so once every expected sample has arrived, an unwanted one that is not among them was
not delivered (no sleep).
"""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from gyro_ident.nodes.registry import VOUCHERS_PER_SLOT
from gyro_ident.nodes.subscriptions import SignalSubscriptions, wanted_gyros
from gyro_ident.protocol.keys import alive_key, gyro_id_from_key, rates_key, signals_key
from tests.router_process import (
    gyro_node_command,
    loopback_endpoint,
    session_for,
    session_when_listening,
    stop_process,
    wait_for,
)


class Inbox:
    """The gyro ids of the samples the callback received, in order."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.ids: list[str] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.ids.append(gyro_id_from_key(str(sample.key_expr)) or "?")

    def got(self) -> list[str]:
        with self.lock:
            return list(self.ids)


@pytest.fixture
def session() -> Iterator[zenoh.Session]:
    s = session_for("--listen", loopback_endpoint())
    try:
        yield s
    finally:
        s.close()


def _put_and_collect(session: zenoh.Session, inbox: Inbox, gyros: list[str],
                     expected: list[str]) -> list[str]:
    """Put on each gyro's signals key; the ids that arrived, sorted, once ``expected``
    (sorted) have."""
    n = len(inbox.got())
    for gid in gyros:
        session.put(signals_key(gid), b"x")
    want = sorted(expected)
    assert wait_for(lambda: len(inbox.got()) - n >= len(want), 30), inbox.got()
    return sorted(inbox.got()[n:])


def test_only_the_wanted_gyros_are_delivered_and_a_gyro_given_up_stops(
        session: zenoh.Session) -> None:
    inbox = Inbox()
    subs = SignalSubscriptions(session, inbox, limit=4)
    try:
        assert subs.due(("view", 1)) and not subs.due(("view", 1))
        assert subs.sync({"a", "b"}) == set()
        assert subs.gyros() == {"a", "b"}
        assert _put_and_collect(session, inbox, ["c", "a", "b"], ["a", "b"]) == ["a", "b"]
        assert subs.sync({"b", "d"}) == {"a"}  # a given up, d new
        assert _put_and_collect(session, inbox, ["a", "c", "d", "b"], ["b", "d"]) == [
            "b", "d"]
    finally:
        subs.close()


def test_more_gyros_than_the_limit_or_a_token_flood_fall_back_to_every_chunk(
        session: zenoh.Session) -> None:
    """Beyond ``limit`` wanted gyros (fake liveliness tokens are free to declare) one
    ``gyro/*/signals`` subscriber replaces the per-gyro ones: every chunk arrives once,
    none twice, and no gyro is reported as given up."""
    for flooded, wanted in ((False, {"a", "b", "c"}), (True, {"a"})):
        inbox = Inbox()
        subs = SignalSubscriptions(session, inbox, limit=2)
        try:
            assert subs.sync({"a"}) == set()
            assert subs.sync(wanted, flooded) == set()
            assert subs.everything is not None and subs.gyros() == set()
            assert _put_and_collect(session, inbox, ["a", "zz", "b"], ["a", "b", "zz"]) == [
                "a", "b", "zz"]
            assert subs.sync(set()) == set()  # for good: nothing is undeclared again
            assert _put_and_collect(session, inbox, ["q", "a"], ["a", "q"]) == ["a", "q"]
        finally:
            subs.close()


def test_wanted_gyros_are_the_served_ones_with_a_token_or_state() -> None:
    served = {"a", "b", "x"}.__contains__
    assert wanted_gyros(["a", "c"], ["b", "d"], served) == {"a", "b"}
    assert wanted_gyros([], [], served) == set()


def test_a_flood_of_fake_gyro_tokens_does_not_silence_a_real_gyro(
        tmp_path: Path, settled_set5_file: Path) -> None:
    """A fleet member (``--fleet``, owned subscriptions, ``--max-gyros 2``: at most 8
    tokens remembered) after 9 fake ``gyro/<id>/alive`` tokens: the real simulator's
    token comes beyond the bound, and the member still estimates its gyro (it subscribed
    to every gyro's signals instead). Without the fall-back it never subscribes to it."""
    ep = loopback_endpoint()
    est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--fleet", "--params",
                            "SET5", "--max-gyros", "2", "--node-name", "flooded",
                            "--listen", ep, "--status-period", "0.3"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim = None
    session = None
    tokens: list[object] = []
    try:
        session = session_when_listening(ep, est)
        fakes = [f"fake{i}" for i in range(VOUCHERS_PER_SLOT * 2 + 1)]
        tokens = [session.liveliness().declare_token(alive_key(g)) for g in fakes]
        got: list[str] = []
        sub = session.declare_subscriber(rates_key("real"), lambda s: got.append("rate"))
        sim = subprocess.Popen([*gyro_node_command("gyro-sim"), "--params",
                                str(settled_set5_file), "--gyro-id", "real", "--omega1",
                                "6283.185307179586", "--realtime", "--duration", "60s",
                                "--connect", ep, "--node-name", "sim-real"],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert wait_for(lambda: len(got) >= 5, 90), (est.poll(), sim.poll())
        sub.undeclare()
    finally:
        for t in tokens:
            t.undeclare()  # type: ignore[attr-defined]
        for proc in (sim, est):
            if proc is not None:
                stop_process(proc, 10)
        if session is not None:
            session.close()
