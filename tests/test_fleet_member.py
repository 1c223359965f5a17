"""gyro_ident.nodes.fleet.FleetMember over a real router: the membership follows the
other members' liveliness tokens (those declared before it joined included) and their
node status (a member silent for ``heartbeat_s`` is left out until heard again)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
import zenoh

from gyro_ident.nodes.fleet import FleetMember
from gyro_ident.protocol.keys import estimator_alive_key, node_status_key
from tests.router_process import RouterProcess, client_session, wait_for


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
