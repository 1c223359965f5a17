"""Zenoh side of ``gyro-ident ros2``: every ``gyro/*/rates`` estimate republished as a ROS 2 node on
rmw_zenoh (decisions in :mod:`gyro_ident.protocol.ros2_bridge`).

Shape of zenoh-python's examples: the caller opens the session; :func:`run_bridge`
declares the node's liveliness token and the two subscribers, loops, then undeclares
everything. The subscriber callbacks only put samples in a bounded FIFO (a full FIFO
drops the sample and counts ``overflow``); the loop (the caller's thread) hands them to
:class:`~gyro_ident.protocol.ros2_bridge.BridgeCore`, declares a gyro's publisher and
its liveliness token on its first Imu, puts, publishes ``/diagnostics`` every
``diagnostics_period_s`` and undeclares gyros that went silent.

Every ROS publisher uses congestion control DROP: a slow ROS subscriber loses samples
(sensor data is best effort; ``/diagnostics`` is reliable, keep last 1) and never slows
the bridge or the estimator.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from gyro_ident.protocol.keys import RATES_PATTERN, STATUS_PATTERN
from gyro_ident.protocol.ros2_bridge import BridgeConfig, BridgeCore, Publication, Topic

__all__ = ["run_bridge"]

log = logging.getLogger(__name__)

#: Bound on the samples waiting for the loop.
QUEUE_SIZE = 10_000
_RATE, _STATUS = 0, 1


class _Outputs:
    """The declared ROS publishers and liveliness tokens, by topic key."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.publishers: dict[str, Any] = {}
        self.tokens: dict[str, Any] = {}

    def declare(self, topic: Topic) -> None:
        if topic.key in self.publishers:
            return
        reliability = (zenoh.Reliability.BEST_EFFORT if topic.qos.best_effort
                       else zenoh.Reliability.RELIABLE)
        self.publishers[topic.key] = self.session.declare_publisher(
            topic.key, congestion_control=zenoh.CongestionControl.DROP,
            reliability=reliability)
        self.tokens[topic.key] = self.session.liveliness().declare_token(topic.token)
        log.info("publishing %s on %s", topic.name, topic.key)

    def put(self, pub: Publication, counts: Any) -> None:
        if pub.new or pub.topic.key not in self.publishers:
            self.declare(pub.topic)
        try:
            self.publishers[pub.topic.key].put(pub.payload, attachment=pub.attachment)
        except zenoh.ZError as err:
            counts["publish_error"] += 1
            log.warning("put on %s failed: %s", pub.topic.key, err)

    def withdraw(self, topic: Topic) -> None:
        for store in (self.publishers, self.tokens):
            entity = store.pop(topic.key, None)
            if entity is not None:
                entity.undeclare()

    def close(self) -> None:
        for key in list(self.publishers):
            for store in (self.publishers, self.tokens):
                entity = store.pop(key, None)
                if entity is not None:
                    entity.undeclare()


def run_bridge(session: zenoh.Session, config: BridgeConfig, stop: threading.Event, *,
               diagnostics_period_s: float = 1.0,
               on_ready: Callable[[BridgeCore], None] | None = None) -> BridgeCore:
    """Bridge until ``stop`` is set; returns the core (its counts) afterwards."""
    core = BridgeCore(config)
    fifo: queue.Queue[tuple[int, str, bytes, bytes | None, float]] = queue.Queue(QUEUE_SIZE)

    overflow = threading.Lock()

    def enqueue(kind: int) -> Callable[[zenoh.Sample], None]:
        def callback(sample: zenoh.Sample) -> None:
            att = sample.attachment
            try:
                fifo.put_nowait((kind, str(sample.key_expr), sample.payload.to_bytes(),
                                 att.to_bytes() if att is not None else None, time.time()))
            except queue.Full:
                with overflow:
                    core.counts["overflow"] += 1
        return callback

    outputs = _Outputs(session)
    node_token = session.liveliness().declare_token(core.node_token)
    subs = [session.declare_subscriber(RATES_PATTERN, enqueue(_RATE)),
            session.declare_subscriber(STATUS_PATTERN, enqueue(_STATUS))]
    assert core.diagnostics_topic is not None
    outputs.declare(core.diagnostics_topic)
    if on_ready is not None:
        on_ready(core)
    next_diag = time.monotonic() + diagnostics_period_s
    try:
        while not stop.is_set():
            try:
                kind, key, payload, att, received = fifo.get(timeout=0.05)
            except queue.Empty:
                pass
            else:
                if kind == _RATE:
                    for pub in core.on_rates(key, payload, att, received):
                        outputs.put(pub, core.counts)
                else:
                    core.on_status(key, payload, received, att)
            if time.monotonic() >= next_diag:
                next_diag += diagnostics_period_s
                now = time.time()
                for link in core.expire(now):
                    outputs.withdraw(link.topic)
                outputs.put(core.diagnostics(now), core.counts)
    finally:
        for sub in subs:
            sub.undeclare()
        outputs.close()
        node_token.undeclare()
    return core
