"""An exception in the estimator node's handling of one chunk is counted, not fatal.

The fault is injected through the node's public hook, a :class:`GyroGate` whose
``serves`` raises in the worker thread for the chunks of gyro ``boom``: the worker must
count each as ``internal_error`` on the node status and go on serving gyro ``ok``, whose
chunks are judged as before (junk: ``bad_header``). Real Zenoh sessions on 127.0.0.1.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import zenoh

from gyro_ident.nodes.estimator import EstimatorNode, NodeSettings
from gyro_ident.protocol.messages import EstimatorNodeStatus
from tests.fleet_harness import WorkerGate
from tests.router_process import wait_for


class BrokenGate(WorkerGate):
    """Serves every gyro; ``serves("boom")`` raises in the worker thread."""

    def serves(self, gyro_id: str) -> bool:
        if gyro_id == "boom" and self.in_worker():
            raise RuntimeError("injected fault")
        return True


def test_a_failing_chunk_is_counted_and_the_node_serves_on(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    est = zenoh_session("--listen", loopback_endpoint)
    pub_session = zenoh_session("--connect", loopback_endpoint)
    gate = BrokenGate()
    node = EstimatorNode(est, NodeSettings(node="est-boom", config={"method": "corrected"},
                                          status_period_s=0.2), gate)
    stop = threading.Event()
    statuses: list[EstimatorNodeStatus] = []

    def run() -> None:
        gate.worker = threading.get_ident()
        node.run(stop)

    sub = pub_session.declare_subscriber(
        "gyro/estimator/est-boom/status",
        lambda s: statuses.append(EstimatorNodeStatus.model_validate_json(
            s.payload.to_bytes())))
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    try:
        boom = pub_session.declare_publisher("gyro/boom/signals")
        ok = pub_session.declare_publisher("gyro/ok/signals")

        def counted(kind: str, n: int) -> bool:
            return bool(statuses) and statuses[-1].faults.get(kind, 0) >= n

        # the first put may precede the node's subscriber: put until one is counted
        assert wait_for(lambda: (boom.put(b"junk"), counted("internal_error", 1))[1],
                        60.0, 0.2), statuses[-1:]
        for _ in range(3):
            boom.put(b"junk")
        assert wait_for(lambda: counted("internal_error", 4), 30.0), statuses[-1:]
        assert worker.is_alive()
        assert wait_for(lambda: (ok.put(b"junk"), counted("bad_header", 1))[1], 30.0, 0.2), \
            statuses[-1:]
    finally:
        stop.set()
        worker.join(30.0)
        sub.undeclare()
    assert not worker.is_alive()
