"""The estimator node's worker thread, driven through its public hook (a
:class:`GyroGate` whose ``serves`` acts in the worker thread): real Zenoh sessions on
127.0.0.1, the node in-process.

* An exception in the handling of one chunk is counted, not fatal: ``serves`` raises for
  the chunks of gyro ``boom``; each is counted ``internal_error`` on the node status and
  gyro ``ok``'s chunks are judged as before (junk: ``bad_header``).
* A signed chunk's freshness is judged at its arrival, not after its wait in the queue:
  the worker is held longer than the replay window while a gyro's signed chunks queue;
  none of them is refused as ``replayed``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from gyro_ident.nodes.estimator import EstimatorNode, NodeSettings
from gyro_ident.params import preset
from gyro_ident.protocol.auth import AuthPolicy, load_keys, write_key
from gyro_ident.protocol.messages import EstimatorNodeStatus, EstimatorStatus
from gyro_ident.protocol.wire import encode_signals
from tests.fleet_harness import HeldWorkerGate, WorkerGate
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


def test_a_queued_signed_chunk_is_judged_at_its_arrival(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str,
        tmp_path: Path) -> None:
    write_key(tmp_path / "keys", "g1")
    ring = load_keys(tmp_path / "keys")
    key = ring.require("g1")
    est = zenoh_session("--listen", loopback_endpoint)
    pub_session = zenoh_session("--connect", loopback_endpoint)
    gate = HeldWorkerGate()
    window_s = 1.0
    node = EstimatorNode(est, NodeSettings(
        node="est-held", config={"method": "corrected"}, params=preset("SET5"),
        status_period_s=0.2, auth=AuthPolicy(ring, require=False,
                                              replay_window_s=window_s)), gate)
    stop = threading.Event()
    node_status: list[EstimatorNodeStatus] = []
    g1_status: list[EstimatorStatus] = []

    def run() -> None:
        gate.worker = threading.get_ident()
        node.run(stop)

    subs = [pub_session.declare_subscriber(
                "gyro/estimator/est-held/status",
                lambda s: node_status.append(EstimatorNodeStatus.model_validate_json(
                    s.payload.to_bytes()))),
            pub_session.declare_subscriber(
                "gyro/g1/status",
                lambda s: g1_status.append(EstimatorStatus.model_validate_json(
                    s.payload.to_bytes())))]
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    try:
        busy = pub_session.declare_publisher("gyro/busy/signals")
        assert wait_for(lambda: (busy.put(b"junk"), gate.held.is_set())[1], 60.0, 0.1)
        g1 = pub_session.declare_publisher("gyro/g1/signals")
        x = np.sin(0.3 * np.arange(1000))
        chunks, sent, queued = 8, 0, node.fifo.bytes
        for k in range(chunks):  # signed now, judged after the hold
            payload, _ = encode_signals(gyro_id="g1", seq=k, t0=k * 1000 * 0.3, dt=0.3,
                                        time_unit="tau", drive=x, sense=0.01 * x, p=1.0,
                                        stream_epoch=5, key=key)
            g1.put(payload)
            sent += len(payload)
        signed_ns = time.time_ns()
        # every chunk queued behind the held worker, then the hold outlasts the window
        assert wait_for(lambda: node.fifo.bytes - queued >= sent, 30.0), node.fifo.bytes
        assert wait_for(lambda: time.time_ns() - signed_ns > 2.5 * window_s * 1e9, 30.0)
        gate.release.set()
        assert wait_for(lambda: bool(g1_status) and g1_status[-1].chunks_ok >= chunks,
                        30.0), (g1_status[-1:], node_status[-1:])
        assert wait_for(lambda: bool(node_status), 30.0)
        assert node_status[-1].faults.get("replayed", 0) == 0, node_status[-1]
    finally:
        gate.release.set()
        stop.set()
        worker.join(30.0)
        for sub in subs:
            sub.undeclare()
    assert not worker.is_alive()
