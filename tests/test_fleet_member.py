"""gyro_ident.nodes.fleet.FleetMember over a real router: the membership follows the
other members' liveliness tokens (those declared before it joined included) and their
node status (a member silent for ``heartbeat_s`` is left out until heard again, a token
never heard counts from its arrival) and, with a fleet key, only statuses that verify."""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from gyro_ident.nodes.fleet import FleetMember
from gyro_ident.protocol.auth import read_key, write_key
from gyro_ident.protocol.keys import estimator_alive_key, node_status_key
from tests.router_process import (
    RouterProcess,
    client_session,
    free_port,
    gyro_node_command,
    session_when_listening,
    stop_process,
    wait_for,
)


@pytest.fixture
def member_a_then_b(start_router: Callable[..., RouterProcess]
                    ) -> Iterator[tuple[zenoh.Session, zenoh.Session, zenoh.LivelinessToken]]:
    """Sessions ``a`` and ``b`` of one router; ``a``'s member token declared and known to
    the router before ``b`` does anything (the token object is kept: dropping it
    undeclares it)."""
    ep = start_router().endpoints[0]
    a, b = client_session(ep), client_session(ep)
    token = a.liveliness().declare_token(estimator_alive_key("a"))
    try:
        assert wait_for(lambda: any(r.ok is not None for r in b.liveliness().get(
            estimator_alive_key("a"), timeout=1.0)), 30), "the token never reached the router"
        yield a, b, token
    finally:
        b.close()
        a.close()


def test_a_member_that_existed_before_is_dropped_when_it_goes(member_a_then_b) -> None:
    """``b`` joins after ``a``; when ``a``'s session closes, ``b`` drops it and serves
    every gyro alone."""
    a, b, token = member_a_then_b
    member = FleetMember(b, "b")
    try:
        assert member.members() == ["a", "b"]
        token.undeclare()
        a.close()
        assert wait_for(lambda: member.members() == ["b"], 30), member.members()
        assert member.owns("g1") and member.owns("g2")
    finally:
        member.close()


def test_a_member_whose_status_stops_is_left_out_until_heard_again(member_a_then_b) -> None:
    """A member whose token stays (its DELETE lost) but whose node status stops is left
    out after ``heartbeat_s``, so its gyros are served; its next status brings it back."""
    a, b, token = member_a_then_b
    status = a.declare_publisher(node_status_key("estimator", "a"))
    member = FleetMember(b, "b", heartbeat_s=1.0)
    try:
        assert wait_for(lambda: member.members() == ["a", "b"], 30), member.members()
        owned_by_a = [g for g in (f"g{i}" for i in range(20)) if member.owner(g) == "a"]
        assert owned_by_a  # the rendezvous assignment gives a some of 20 gyros

        def beat_until(pred: Callable[[], bool]) -> bool:
            def step() -> bool:
                status.put(b"{}")
                return pred()
            return wait_for(step, 30, step_s=0.1)
        assert beat_until(lambda: "a" in member.members())
        # silent from here (the token stays): left out, b serves a's gyros
        assert wait_for(lambda: member.members() == ["b"], 30), member.members()
        assert all(member.owns(g) for g in owned_by_a)
        assert beat_until(lambda: member.members() == ["a", "b"]), member.members()
        assert not any(member.owns(g) for g in owned_by_a)
        token.undeclare()
    finally:
        member.close()


def test_a_token_never_heard_holds_gyros_for_one_heartbeat_at_most(member_a_then_b) -> None:
    """Anyone may declare a member token: one whose member never publishes a status
    (a ghost) is left out ``heartbeat_s`` after its token arrived, and its gyros are
    served by the real members."""
    _, b, token = member_a_then_b
    member = FleetMember(b, "b", heartbeat_s=1.0)
    try:
        owned_by_a = [g for g in (f"g{i}" for i in range(20)) if member.owner(g) == "a"]
        assert wait_for(lambda: member.members() == ["b"], 30), member.members()
        assert owned_by_a and all(member.owns(g) for g in owned_by_a)
        token.undeclare()
    finally:
        member.close()


def test_with_a_fleet_key_only_signed_statuses_make_a_member(member_a_then_b) -> None:
    """With the fleet key, ``a``'s token and statuses count only while the statuses
    verify: unsigned ones and ones under another key are refused
    (``fleet_unauthenticated``), a signed one makes ``a`` a member, the same signed
    sample again is ``fleet_replayed``, and when the signed statuses stop ``a`` is left
    out again. The signatures are laid out here with hmac directly (docs/wire-format.md,
    signed outputs)."""
    a, b, token = member_a_then_b
    fleet_key, other = os.urandom(32), os.urandom(32)
    key_expr = node_status_key("estimator", "a")
    status = a.declare_publisher(key_expr)
    body = b'{"node": "a"}'

    def signed(key: bytes, ns: int) -> bytes:
        kid = hashlib.sha256(b"gyro-ident key id\0" + key).digest()[:8]
        tag = hmac.new(key, b"gyro-ident output\0" + key_expr.encode() + b"\0"
                       + struct.pack("<q", ns) + body, hashlib.sha256).digest()
        return kid + struct.pack("<q", ns) + tag

    member = FleetMember(b, "b", heartbeat_s=1.0, key=fleet_key, status_wait_s=0.0)
    try:
        assert member.members() == ["b"]  # a token alone is no member
        for att in (None, signed(other, time.time_ns())):
            before = member.refused["fleet_unauthenticated"]
            assert wait_for(lambda att=att, before=before: (
                status.put(body, attachment=att),
                member.refused["fleet_unauthenticated"] > before)[1], 30, step_s=0.1), \
                member.refused
            assert member.members() == ["b"]
        kept = signed(fleet_key, time.time_ns())
        status.put(body, attachment=kept)
        assert wait_for(lambda: member.members() == ["a", "b"], 30), member.members()
        assert wait_for(lambda: (status.put(body, attachment=kept),
                                 member.refused["fleet_replayed"] > 0)[1], 30, step_s=0.1)
        assert wait_for(lambda: member.members() == ["b"], 30), member.members()
        token.undeclare()
    finally:
        member.close()


def test_a_keyed_fleet_estimator_signs_its_status_and_counts_forged_members(
        tmp_path: Path) -> None:
    """``gyro-estimator --fleet --fleet-key``: every node status it publishes verifies
    under the fleet key (checked with hmac here), and a ghost member's unsigned
    statuses (beside its token) are counted ``fleet_unauthenticated`` on the node
    status."""
    write_key(tmp_path, "fleet")
    fleet_key = read_key(tmp_path / "fleet.key")
    ep = f"tcp/127.0.0.1:{free_port()}"
    est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--listen", ep, "--fleet",
                            "--fleet-key", str(tmp_path / "fleet.key"), "--node-name", "e1",
                            "--status-period", "0.3", "--params", "SET5"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: list[tuple[bytes, bytes | None]] = []
    session = None
    try:
        session = session_when_listening(ep, est)
        key_expr = node_status_key("estimator", "e1")
        sub = session.declare_subscriber(key_expr, lambda s: seen.append((
            s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes())))
        ghost = session.liveliness().declare_token(estimator_alive_key("ghost"))
        forged = session.declare_publisher(node_status_key("estimator", "ghost"))

        def counted() -> bool:
            forged.put(b'{"node": "ghost"}')
            faults = json.loads(seen[-1][0]).get("faults", {}) if seen else {}
            return int(faults.get("fleet_unauthenticated", 0)) > 0
        assert wait_for(counted, 60, step_s=0.1), seen[-1:] or est.poll()
        for payload, att in seen[:5]:
            assert att is not None and len(att) == 48
            ns = struct.unpack_from("<q", att, 8)[0]
            assert att[:8] == hashlib.sha256(b"gyro-ident key id\0" + fleet_key).digest()[:8]
            assert att[16:] == hmac.new(fleet_key, b"gyro-ident output\0" + key_expr.encode()
                                        + b"\0" + struct.pack("<q", ns) + payload,
                                        hashlib.sha256).digest()
        ghost.undeclare()
        sub.undeclare()
    finally:
        if session is not None:
            session.close()
        stop_process(est, 20)


def test_a_fleet_estimator_judges_statuses_within_its_replay_window(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str,
        tmp_path: Path) -> None:
    """``gyro-estimator --fleet --keys DIR --replay-window S``: the member judges the other
    members' signed statuses within S, the estimator's own window (not a fixed 10 s)."""
    from gyro_ident.nodes.estimator import NodeSettings
    from gyro_ident.nodes.fleet import FleetGate, fleet_estimator
    from gyro_ident.protocol.auth import AuthPolicy, load_keys

    write_key(tmp_path / "keys", "g1")
    session = zenoh_session("--listen", loopback_endpoint)
    for window in (3.0, 25.0):
        auth = AuthPolicy(load_keys(tmp_path / "keys"), replay_window_s=window)
        node = fleet_estimator(session, NodeSettings(node="est-w", config={}, auth=auth))
        gate = node.gate
        assert isinstance(gate, FleetGate)
        try:
            assert gate.member.replay_window_s == window
        finally:
            gate.close()
