"""A busy estimator worker does not cost a fast simulator's gyro its parameters.

The estimator node runs every gyro's numerical work in one worker thread. Its parameters
used to be asked only when the worker reached the gyro's liveliness event or first
chunk, and a reply for a gyro without a chunk yet was dropped: a worker held for a few
seconds (on a fresh install: compiling kernels for another gyro's first chunk) asked
after a simulator running ``--as-fast-as-possible`` had published everything and left,
and its chunks were dropped as ``no_params``. Now the liveliness callback asks at once
and the reply is kept for the gyro's first chunk.

The worker is held deterministically, not by a load: a :class:`GyroGate` (the node's
public hook) whose ``serves`` blocks in the worker thread on the chunk of a gyro
``busy`` until the test releases it. Real Zenoh sessions on 127.0.0.1.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import zenoh

from gyro_ident.nodes.estimator import EstimatorNode, NodeSettings
from gyro_ident.params import preset
from gyro_ident.protocol.messages import EstimatorStatus, ParamsMessage, RateMessage
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.wire import encode_signals
from gyro_ident.sim.simulation import SimConfig, simulate
from tests.fleet_harness import HeldWorkerGate, settled
from tests.router_process import wait_for

WINDOW = 1000  # samples per 50-period window at 20 samples per period
CHUNKS = 5


def test_parameters_of_a_simulator_gone_while_the_worker_was_busy(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    est = zenoh_session("--listen", loopback_endpoint)
    sim = zenoh_session("--connect", loopback_endpoint)
    gate = HeldWorkerGate()
    node = EstimatorNode(est, NodeSettings(
        node="est-held", config={"method": "corrected", "window_periods": 50.0,
                                 "output_decimation": 1},
        params_timeout_s=5.0, params_retry_s=0.5, status_period_s=0.2), gate)
    stop = threading.Event()

    def run() -> None:
        gate.worker = threading.get_ident()
        node.run(stop)

    rates: list[RateMessage] = []
    status: list[EstimatorStatus] = []
    sub = sim.declare_subscriber("gyro/late/rates", lambda s: rates.extend(
        rates_of(str(s.key_expr), s.payload.to_bytes())))
    sub_status = sim.declare_subscriber("gyro/late/status", lambda s: status.append(
        EstimatorStatus.model_validate_json(s.payload.to_bytes())))
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    try:
        # hold the worker: a chunk of gyro "busy" (junk: the gate is asked before decoding)
        busy = sim.declare_publisher("gyro/busy/signals")
        assert wait_for(lambda: (busy.put(b"junk"), gate.held.is_set())[1], 60.0, 0.1)
        # a simulator comes, answers its parameters, publishes everything and leaves
        prm = settled(preset("SET5"))  # on its fixed point: no start-up transient
        cfg = SimConfig(params=prm, engine="full", samples_per_period=20.0, dtype="float64")
        c = simulate(cfg, "late", CHUNKS * WINDOW)
        reply = ParamsMessage(gyro_id="late", params=prm, p=prm.p, engine="full",
                              time_unit="tau", dt=c.dt, samples_per_period=20.0, chunk=WINDOW,
                              dtype="float64", omega_z_profile=f"const:{prm.omega_z}",
                              realtime=False, node="sim-late").model_dump_json()
        asked = threading.Event()

        def answer(q: zenoh.Query) -> None:
            q.reply("gyro/late/params", reply)
            asked.set()

        queryable = sim.declare_queryable("gyro/late/params", answer)
        token = sim.liveliness().declare_token("gyro/late/alive")
        pub = sim.declare_publisher("gyro/late/signals",
                                    reliability=zenoh.Reliability.RELIABLE,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for(lambda: pub.matching_status.matching, 20.0)
        for k in range(CHUNKS):
            s = slice(k * WINDOW, (k + 1) * WINDOW)
            payload, att = encode_signals(
                gyro_id="late", seq=k, t0=k * WINDOW * c.dt, dt=c.dt, time_unit="tau",
                drive=c.drive[s], sense=c.sense[s], p=prm.p, dtype="float64",
                publish_time_unix_s=time.time())
            pub.put(payload, attachment=att)
        # the query went out while the worker was held, and ended (answered)
        assert asked.wait(20.0), "parameters not asked while the worker was busy"
        assert wait_for(lambda: not node.params.pending("late"), 20.0)
        for entity in (pub, token, queryable):  # the simulator is gone
            entity.undeclare()
        assert gate.held.is_set() and not gate.release.is_set()
        gate.release.set()
        assert wait_for(lambda: len(rates) >= CHUNKS, 30.0), (len(rates), status[-1:])
        assert [r.seq for r in rates[:CHUNKS]] == list(range(CHUNKS))
        assert all(math.isfinite(r.omega_z) and abs(r.omega_z / prm.omega_z - 1.0) < 1e-2
                   for r in rates[:CHUNKS])
        assert wait_for(lambda: bool(status) and status[-1].chunks_ok >= CHUNKS, 10.0)
        faults = status[-1].faults
        assert faults.get("no_params", 0) == 0 and faults.get("params_unavailable", 0) == 0
    finally:
        gate.release.set()
        stop.set()
        worker.join(30.0)
        sub.undeclare()
        sub_status.undeclare()
    assert not worker.is_alive()
