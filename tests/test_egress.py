"""The estimator node's egress (gyro_ident/nodes/egress.py) on a real Zenoh session on
127.0.0.1: a withdrawn gyro (released or evicted) leaves no publisher behind, and its
last status still reaches a subscriber."""

from __future__ import annotations

import threading

import zenoh

from gyro_ident.nodes.egress import Egress
from gyro_ident.protocol.keys import status_key
from gyro_ident.protocol.messages import EstimatorStatus
from tests.router_process import MIN_WAIT_S, wait_for


def _session() -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def test_withdrawn_gyros_leave_no_publishers() -> None:
    """500 ids, each with one status out and then withdrawn (what eviction does): the
    egress holds publishers for none of them, the subscriber got every status, and an id
    that comes back is served again."""
    session = _session()
    got: list[str] = []
    lock = threading.Lock()

    congestion: list[zenoh.CongestionControl] = []  # (not hashable)

    def on_status(sample: zenoh.Sample) -> None:
        with lock:
            congestion.append(sample.congestion_control)
            got.append(EstimatorStatus.model_validate_json(sample.payload.to_bytes()).gyro_id)

    sub = session.declare_subscriber(status_key("*"), on_status)
    egress = Egress(session)
    try:
        ids = [f"g{i}" for i in range(500)]
        for gid in ids:
            egress.publish_status(gid, EstimatorStatus(gyro_id=gid, node="n", state="evicted",
                                                       chunks_ok=0))
            egress.withdraw(gid)
        assert egress.publisher_ids() == set()
        assert wait_for(lambda: len(got) == len(ids), MIN_WAIT_S), len(got)
        with lock:
            assert sorted(got) == sorted(ids)
        egress.publish_status("g7", EstimatorStatus(gyro_id="g7", node="n", state="ok",
                                                    chunks_ok=1))
        assert egress.publisher_ids() == {"g7"}
        assert wait_for(lambda: "g7" in got, MIN_WAIT_S)
        # a subscriber that stops reading must cost only itself: outputs never BLOCK
        assert all(c == zenoh.CongestionControl.DROP for c in congestion)
    finally:
        egress.close()
        sub.undeclare()
        session.close()
