"""What the estimator node sends: rate samples, statuses and the ``rate/last`` replies.

:class:`Egress` owns the per-gyro publishers of ``gyro/<id>/rates``, ``gyro/<id>/status``
and, with ``--per-estimate-rate``, ``gyro/<id>/rate`` (reliable, congestion control DROP:
:data:`OUTPUT_CONGESTION`; undeclared when the gyro is released or evicted). The
estimates a chunk completes go out as one :class:`~gyro_ident.protocol.messages.RateBatch`
on ``rates`` (one put per chunk), built by the one conversion
:func:`gyro_ident.protocol.rates.rate_batch` (non-finite optional values go out as null
and are counted as ``nonfinite_output``; an estimate that cannot be encoded is counted as
``encode_error``, a failed put as ``publish_error``); with ``per_estimate`` each of its
rows is also put on ``rate``, for subscribers that read one ``RateMessage`` per sample.
It keeps the latest row of each gyro for the ``gyro/<id>/rate/last`` queryable, and
publishes the per-gyro and the node-level statuses. With the gyros' keys
(``gyro-estimator --keys``) every rate and status sample and ``rate/last`` reply of a keyed
gyro is signed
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
from typing import Any, NamedTuple

import zenoh

from gyro_ident.estimator.pipeline import Estimate
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.protocol.auth import KeyRing, sign_output
from gyro_ident.protocol.keys import (
    node_status_key,
    rate_key,
    rate_last_key,
    rates_key,
    status_key,
)
from gyro_ident.protocol.messages import (
    EstimatorNodeStatus,
    EstimatorStatus,
    RateMessage,
    to_json_bytes,
)
from gyro_ident.protocol.rates import encode_rate_attachment, rate_batch

__all__ = ["Egress"]

log = logging.getLogger("gyro_ident.nodes.estimator")

_JSON = zenoh.Encoding.APPLICATION_JSON
#: Congestion control of everything the estimator publishes: DROP, so that a subscriber
#: that stops reading loses samples on its own link and never holds the worker (BLOCK
#: would stall every gyro behind it). Reliable: nothing is lost on a healthy link.
OUTPUT_CONGESTION = zenoh.CongestionControl.DROP


class _GyroPublishers(NamedTuple):
    """One gyro's publishers (``rate`` only with ``per_estimate``)."""

    rates: Any
    rate: Any | None
    status: Any


class Egress:
    """Publishers, the rate conversion and the ``rate/last`` store of one node."""

    def __init__(self, session: zenoh.Session, keys: KeyRing | None = None,
                 node_key: bytes | None = None, per_estimate: bool = False) -> None:
        self.session = session
        self.keys = keys
        self.node_key = node_key
        #: also publish every estimate on ``gyro/<id>/rate`` (``--per-estimate-rate``)
        self.per_estimate = per_estimate
        self._pubs: dict[str, _GyroPublishers] = {}
        self._lock = threading.Lock()
        #: gyro id -> (its latest rate row, RateMessage JSON; monotonic time it went out)
        self._last: dict[str, tuple[bytes, float]] = {}
        self._node_pub: Any = None

    def _key(self, gyro_id: str) -> bytes | None:
        """The key ``gyro_id``'s outputs are signed with, or None (unsigned)."""
        return None if self.keys is None else self.keys.get(gyro_id)

    def _declare(self, key_expr: str) -> Any:
        return self.session.declare_publisher(
            key_expr, encoding=_JSON, congestion_control=OUTPUT_CONGESTION,
            reliability=zenoh.Reliability.RELIABLE)

    def _publishers(self, gyro_id: str) -> _GyroPublishers:
        pubs = self._pubs.get(gyro_id)
        if pubs is None:
            pubs = self._pubs[gyro_id] = _GyroPublishers(
                self._declare(rates_key(gyro_id)),
                self._declare(rate_key(gyro_id)) if self.per_estimate else None,
                self._declare(status_key(gyro_id)))
        return pubs

    def publish_rates(self, g: GyroBook, estimates: Sequence[Estimate], t_chunk: float) -> None:
        """Publish the estimates one chunk of gyro ``g`` completed: one ``rates`` batch
        (:func:`~gyro_ident.protocol.rates.rate_batch`), and with ``per_estimate`` each
        row on ``rate`` as well; every refusal is counted on ``g``."""
        conv = rate_batch(g.gyro_id, estimates)
        for seq, why in conv.errors:
            g.fault("encode_error", f"estimate at seq {seq} not encodable: {why}")
        for seq, names in conv.nulled:
            g.fault("nonfinite_output", f"estimate at seq {seq}: non-finite "
                    f"{', '.join(names)} published as null")
        if not conv.rows:
            return
        pubs = self._publishers(g.gyro_id)
        key = self._key(g.gyro_id)
        sent = 0
        for payload, rows in zip(conv.payloads, conv.sizes, strict=True):
            if self._put(g, pubs.rates, rates_key(g.gyro_id), key, payload, t_chunk):
                sent += rows
        if self.per_estimate:
            for row in conv.rows:
                self._put(g, pubs.rate, rate_key(g.gyro_id), key, row, t_chunk)
        g.sent_estimates(sent)
        if sent:  # one store per chunk, not per estimate
            with self._lock:
                self._last[g.gyro_id] = (conv.rows[-1], time.monotonic())

    @staticmethod
    def _put(g: GyroBook, pub: Any, key_expr: str, key: bytes | None, payload: bytes,
             t_chunk: float) -> bool:
        """One rate sample with its latency attachment (signed under ``key``); False,
        counted as ``publish_error``, when the put fails."""
        try:
            att = encode_rate_attachment(t_chunk, time.time())
            if key is not None:
                att = sign_output(key, key_expr, att, payload, time.time_ns())
            pub.put(payload, attachment=att)
        except Exception as err:
            g.fault("publish_error", f"publish failed: {err}")
            return False
        return True

    def publish_status(self, gyro_id: str, status: EstimatorStatus) -> None:
        """Publish one status message (a failure is logged, not raised)."""
        status_pub = self._publishers(gyro_id).status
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
        pubs = self._pubs.pop(gyro_id, None)
        for pub in () if pubs is None else pubs:
            if pub is None:
                continue
            try:
                pub.undeclare()
            except Exception as err:
                log.warning("undeclare for %s failed: %s", gyro_id, err)

    def publisher_ids(self) -> set[str]:
        """The gyro ids that hold publishers."""
        return set(self._pubs)

    def last_rows(self) -> list[tuple[str, bytes, float]]:
        """(gyro id, latest rate row: RateMessage JSON, monotonic publish time) of every
        gyro served."""
        with self._lock:
            return [(g, row, t) for g, (row, t) in self._last.items()]

    def on_query(self, query: zenoh.Query) -> None:
        """Answer ``gyro/<id>/rate/last`` for every gyro the query's key matches; each
        reply carries ``age_s``, the seconds since the estimate was published, and is
        signed like the gyro's other outputs when the node holds its key. Only the rows
        of the matched gyros are parsed (a query of ``gyro/*/rate/last`` parses all)."""
        try:
            wanted = query.key_expr
            for gid, row, t_pub in self.last_rows():
                key = rate_last_key(gid)
                if wanted.intersects(zenoh.KeyExpr(key)):
                    aged = RateMessage.model_validate_json(row).model_copy(
                        update={"age_s": time.monotonic() - t_pub})
                    payload, secret = to_json_bytes(aged), self._key(gid)
                    att = None if secret is None else sign_output(secret, key, b"", payload,
                                                                  time.time_ns())
                    query.reply(key, payload, encoding=_JSON, attachment=att)
        except Exception as err:  # a vanished querier must not kill the node
            log.warning("rate/last reply failed: %s", err)

    def close(self) -> None:
        """Undeclare every publisher."""
        node = [] if self._node_pub is None else [self._node_pub]
        entities = [p for pubs in self._pubs.values() for p in pubs if p is not None]
        for entity in [*entities, *node]:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        self._pubs, self._node_pub = {}, None
