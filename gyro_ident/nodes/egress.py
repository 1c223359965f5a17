"""What the estimator node sends: rate samples, statuses and the ``rate/last`` replies.

:class:`Egress` owns the per-gyro publishers of ``gyro/<id>/rate`` and
``gyro/<id>/status`` (reliable, congestion control DROP: :data:`OUTPUT_CONGESTION`;
undeclared when the gyro is released or evicted), converts each estimate with
the one conversion :func:`gyro_ident.protocol.rates.rate_message` (non-finite optional
values go out as null and are counted as ``nonfinite_output``; an estimate that cannot
be encoded is counted as ``encode_error``, a failed put as ``publish_error``) and keeps
the latest rate payload of each gyro for the ``gyro/<id>/rate/last`` queryable, and
publishes the per-gyro and the node-level statuses. With the gyros' keys
(``gyro-estimator --keys``) every rate and status sample of a keyed gyro is signed
(:func:`gyro_ident.protocol.auth.sign_output`), so that a consumer holding the key
(``gyro-ident ros2 --keys``) refuses what another publisher puts on those keys. With a
fleet key (``gyro-estimator --fleet --fleet-key FILE``) the node-level status is signed
under it: the other members count a member only while its signed statuses arrive
(:mod:`gyro_ident.nodes.fleet`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from gyro_ident.estimator.pipeline import Estimate
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.protocol.auth import KeyRing, sign_output
from gyro_ident.protocol.keys import node_status_key, rate_key, rate_last_key, status_key
from gyro_ident.protocol.messages import (
    EstimatorNodeStatus,
    EstimatorStatus,
    RateMessage,
    to_json_bytes,
)
from gyro_ident.protocol.rates import encode_rate_attachment, rate_message

__all__ = ["Egress"]

log = logging.getLogger("gyro_ident.nodes.estimator")

_JSON = zenoh.Encoding.APPLICATION_JSON
#: Congestion control of everything the estimator publishes: DROP, so that a subscriber
#: that stops reading loses samples on its own link and never holds the worker (BLOCK
#: would stall every gyro behind it). Reliable: nothing is lost on a healthy link.
OUTPUT_CONGESTION = zenoh.CongestionControl.DROP


class Egress:
    """Publishers, the rate conversion and the ``rate/last`` store of one node."""

    def __init__(self, session: zenoh.Session, keys: KeyRing | None = None,
                 node_key: bytes | None = None) -> None:
        self.session = session
        self.keys = keys
        self.node_key = node_key
        self._rate: dict[str, Any] = {}
        self._status: dict[str, Any] = {}
        self._lock = threading.Lock()
        #: gyro id -> (its latest rate message, monotonic time it went out)
        self._last: dict[str, tuple[RateMessage, float]] = {}
        self._node_pub: Any = None

    def _key(self, gyro_id: str) -> bytes | None:
        """The key ``gyro_id``'s outputs are signed with, or None (unsigned)."""
        return None if self.keys is None else self.keys.get(gyro_id)

    def _publishers(self, gyro_id: str) -> tuple[Any, Any]:
        pubs = self._rate.get(gyro_id)
        if pubs is None:
            self._rate[gyro_id] = self.session.declare_publisher(
                rate_key(gyro_id), encoding=_JSON, congestion_control=OUTPUT_CONGESTION,
                reliability=zenoh.Reliability.RELIABLE)
            self._status[gyro_id] = self.session.declare_publisher(
                status_key(gyro_id), encoding=_JSON, congestion_control=OUTPUT_CONGESTION,
                reliability=zenoh.Reliability.RELIABLE)
        return self._rate[gyro_id], self._status[gyro_id]

    def publish_rates(self, g: GyroBook, estimates: Sequence[Estimate], t_chunk: float) -> None:
        """Publish ``estimates`` of gyro ``g``; every refusal is counted on ``g``.

        All of a chunk's estimates are converted first and then put back to back: each put
        wakes the session's transmit thread, which on a busy machine preempts this one;
        consecutive puts let it find several messages per wake-up.
        """
        rate_pub, _ = self._publishers(g.gyro_id)
        key = self._key(g.gyro_id)
        ready: list[tuple[bytes, RateMessage]] = []
        for est in estimates:
            conv = rate_message(est)
            if conv.payload is None or conv.message is None:
                g.fault("encode_error", f"estimate at seq {est.seq} not encodable: "
                        f"{conv.error}")
                continue
            if conv.nulled:
                g.fault("nonfinite_output", f"estimate at seq {est.seq}: non-finite "
                        f"{', '.join(conv.nulled)} published as null")
            ready.append((conv.payload, conv.message))
        last: RateMessage | None = None
        for payload, message in ready:
            try:
                att = encode_rate_attachment(t_chunk, time.time())
                if key is not None:
                    att = sign_output(key, rate_key(g.gyro_id), att, payload, time.time_ns())
                rate_pub.put(payload, attachment=att)
            except Exception as err:
                g.fault("publish_error", f"publish failed: {err}")
                continue
            last = message
            g.published_one()
        if last is not None:  # one store per chunk, not per estimate
            with self._lock:
                self._last[g.gyro_id] = (last, time.monotonic())

    def publish_status(self, gyro_id: str, status: EstimatorStatus) -> None:
        """Publish one status message (a failure is logged, not raised)."""
        _, status_pub = self._publishers(gyro_id)
        key = self._key(gyro_id)
        payload = to_json_bytes(status)
        try:
            status_pub.put(payload, attachment=None if key is None else sign_output(
                key, status_key(gyro_id), b"", payload, time.time_ns()))
        except Exception as err:
            log.warning("status publish for %s failed: %s", gyro_id, err)

    def publish_node_status(self, status: EstimatorNodeStatus) -> None:
        """Publish the node-level status on ``gyro/estimator/<node>/status``."""
        try:
            if self._node_pub is None:
                self._node_pub = self.session.declare_publisher(
                    node_status_key("estimator", status.node), encoding=_JSON,
                    congestion_control=OUTPUT_CONGESTION,
                    reliability=zenoh.Reliability.RELIABLE)
            payload = to_json_bytes(status)
            key = self.node_key
            self._node_pub.put(payload, attachment=None if key is None else sign_output(
                key, node_status_key("estimator", status.node), b"", payload,
                time.time_ns()))
        except Exception as err:
            log.warning("node status publish failed: %s", err)

    def withdraw(self, gyro_id: str) -> None:
        """Forget ``gyro_id`` (released or evicted, its last status sent): stop answering
        ``rate/last`` for it and undeclare its publishers, so that ids that come and go
        leave nothing behind (a later chunk declares them again)."""
        with self._lock:
            self._last.pop(gyro_id, None)
        for pubs in (self._rate, self._status):
            pub = pubs.pop(gyro_id, None)
            if pub is None:
                continue
            try:
                pub.undeclare()
            except Exception as err:
                log.warning("undeclare for %s failed: %s", gyro_id, err)

    def publisher_ids(self) -> set[str]:
        """The gyro ids that hold publishers."""
        return set(self._rate) | set(self._status)

    def last_messages(self) -> list[tuple[str, RateMessage, float]]:
        """(gyro id, latest rate message, monotonic publish time) of every gyro served."""
        with self._lock:
            return [(g, m, t) for g, (m, t) in self._last.items()]

    def on_query(self, query: zenoh.Query) -> None:
        """Answer ``gyro/<id>/rate/last`` for every gyro the query's key matches; each
        reply carries ``age_s``, the seconds since the estimate was published."""
        try:
            wanted = query.key_expr
            for gid, msg, t_pub in self.last_messages():
                key = rate_last_key(gid)
                if wanted.intersects(zenoh.KeyExpr(key)):
                    aged = msg.model_copy(update={"age_s": time.monotonic() - t_pub})
                    query.reply(key, to_json_bytes(aged), encoding=_JSON)
        except Exception as err:  # a vanished querier must not kill the node
            log.warning("rate/last reply failed: %s", err)

    def close(self) -> None:
        """Undeclare every publisher."""
        node = [] if self._node_pub is None else [self._node_pub]
        for entity in [*self._rate.values(), *self._status.values(), *node]:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        self._rate, self._status, self._node_pub = {}, {}, None
