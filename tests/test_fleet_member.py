"""gyro_ident.nodes.fleet.FleetMember over a real router: the membership follows the
liveliness tokens of the other members, those declared before it joined included."""

from __future__ import annotations

from collections.abc import Callable

from gyro_ident.nodes.fleet import FleetMember
from gyro_ident.protocol.keys import estimator_alive_key, node_status_key
from tests.router_process import RouterProcess, client_session, wait_for


def test_a_member_that_existed_before_is_dropped_when_it_goes(
        start_router: Callable[..., RouterProcess]) -> None:
    """Member ``a``'s token is declared before ``b`` joins, so ``b`` first sees it in its
    initial get. When ``a``'s session closes, ``b`` must drop it: the DELETE reaches a
    liveliness subscriber only for tokens declared to it (``history=True``); without, the
    survivor kept the dead member and never took its gyros over."""
    router = start_router()
    ep = router.endpoints[0]
    a = client_session(ep)
    b = client_session(ep)
    member = None
    try:
        token = a.liveliness().declare_token(estimator_alive_key("a"))
        assert wait_for(lambda: any(r.ok is not None for r in b.liveliness().get(
            estimator_alive_key("a"), timeout=1.0)), 30), "the token never reached the router"
        member = FleetMember(b, "b")
        assert member.members() == ["a", "b"]
        token.undeclare()
        a.close()
        assert wait_for(lambda: member.members() == ["b"], 30), member.members()
        assert member.owns("g1") and member.owns("g2")  # alone, it serves every gyro
    finally:
        if member is not None:
            member.close()
        b.close()


def test_a_member_whose_status_stops_is_left_out_until_heard_again(
        start_router: Callable[..., RouterProcess]) -> None:
    """A member whose token stays (its DELETE lost) but whose node status stops is left
    out after ``heartbeat_s``, so its gyros are served; its next status brings it back."""
    router = start_router()
    ep = router.endpoints[0]
    a = client_session(ep)
    b = client_session(ep)
    member = None
    try:
        token = a.liveliness().declare_token(estimator_alive_key("a"))  # kept: a dropped
        # token is undeclared
        status = a.declare_publisher(node_status_key("estimator", "a"))
        assert wait_for(lambda: any(r.ok is not None for r in b.liveliness().get(
            estimator_alive_key("a"), timeout=1.0)), 30), "the token never reached the router"
        member = FleetMember(b, "b", heartbeat_s=1.0)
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
        if member is not None:
            member.close()
        b.close()
        a.close()
