"""The ``gyro-estimator`` node loop: receive → decode → step → encode → publish.

One process serves every gyro whose chunks arrive on ``gyro/*/signals`` (or the ids of
``--gyro-id``), each with its own :class:`~gyro_ident.estimator.pipeline.GyroEstimatorState`.

==========================  ==========================================================
key                         what
==========================  ==========================================================
``gyro/<id>/signals``       subscribed: binary signal chunks (:mod:`gyro_ident.protocol.wire`)
``gyro/<id>/rate``          JSON :class:`~gyro_ident.protocol.messages.RateMessage`, one per
                            estimate; attachment :data:`RATE_ATTACHMENT` (latency)
``gyro/<id>/status``        JSON :class:`~gyro_ident.protocol.messages.EstimatorStatus`, every
                            ``status_period_s``, at once when a fault count changes,
                            and once at shutdown
``gyro/<id>/rate/last``     queryable (one on ``gyro/*/rate/last``): latest RateMessage
``gyro/<id>/params``        queried (bounded) when no ``--params`` is given
==========================  ==========================================================

Threads. The Zenoh callback only copies the payload and attachment into a bounded FIFO
(:class:`queue.Queue`); all decoding and numerical work runs in the thread that called
:meth:`EstimatorNode.run`. When the FIFO is full the callback waits up to
``overflow_wait_s`` (back-pressure: with reliable BLOCK publishers nothing is lost), and
only then drops the chunk and counts it as ``overflow`` on the gyro's status.

Faults. Decode errors are counted per ``kind`` (:data:`gyro_ident.protocol.wire.FAULT_KINDS`),
logged once per gyro and kind; the pipeline's own classes and events
(:class:`~gyro_ident.estimator.pipeline.FaultCounters`) are merged into the same
``faults`` mapping (``gaps`` is also reported as ``gap``, ``rate_changes`` as
``rate_change``). A dropped or undecodable chunk leaves a hole in ``seq``; the pipeline
sees the gap and restarts its window, so no estimate spans it.

Latency. Each rate sample carries the attachment ``<4sdd`` = (``b"GYRL"``, publish time
of the chunk that completed the estimate, publish time of the estimate), wall-clock Unix
seconds. The chunk's publish time is the signal attachment's when present, else the
Zenoh sample timestamp, else the time the callback received it.
"""

from __future__ import annotations

import logging
import math
import queue
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, cast

import zenoh
from pydantic import ValidationError

from gyro_ident.estimator.pipeline import (
    Estimate,
    EstimatorConfig,
    FaultCounters,
    GyroEstimatorState,
    initial_state,
    step,
)
from gyro_ident.params import GyroParams
from gyro_ident.protocol.keys import (
    alive_key,
    gyro_id_from_key,
    params_key,
    rate_key,
    rate_last_key,
    signals_key,
    status_key,
)
from gyro_ident.protocol.messages import EstimatorStatus, ParamsMessage, RateMessage, to_json_bytes
from gyro_ident.protocol.wire import SignalChunk, SignalDecodeError, decode_signals

__all__ = [
    "RATE_ATTACHMENT",
    "EstimatorNode",
    "NodeSettings",
    "decode_rate_attachment",
    "encode_rate_attachment",
]

log = logging.getLogger(__name__)

#: Rate-sample attachment: magic, chunk publish time, estimate publish time (Unix s).
RATE_ATTACHMENT = struct.Struct("<4sdd")
_RATE_MAGIC = b"GYRL"
_JSON = zenoh.Encoding.APPLICATION_JSON
#: Pipeline counters reported under the shared stream-fault names as well.
_ALIASES = {"gaps": "gap", "rate_changes": "rate_change"}
#: Pipeline counters that are not faults (reported in their own status fields).
_NOT_FAULTS = ("received", "accepted", "estimates", "samples")


def encode_rate_attachment(chunk_publish_s: float, estimate_publish_s: float) -> bytes:
    """The latency attachment of a rate sample."""
    return RATE_ATTACHMENT.pack(_RATE_MAGIC, chunk_publish_s, estimate_publish_s)


def decode_rate_attachment(data: bytes | None) -> tuple[float, float] | None:
    """(chunk publish time, estimate publish time), or None if ``data`` is not one."""
    if data is None or len(data) != RATE_ATTACHMENT.size:
        return None
    magic, t_chunk, t_est = RATE_ATTACHMENT.unpack(data)
    return (t_chunk, t_est) if magic == _RATE_MAGIC else None


@dataclass(frozen=True)
class NodeSettings:
    """How the node runs (everything already validated by the CLI).

    Attributes
    ----------
    node
        Node name, written into every status message.
    config
        Estimator options without ``params`` (validated :class:`EstimatorConfig` fields).
    params
        Device model for every gyro, or None to ask ``gyro/<id>/params``.
    gyro_ids
        Serve only these gyros (None: every gyro on ``gyro/*/signals``).
    params_timeout_s
        Bound of one params query.
    params_retry_s
        Wait before asking again after a failed params query.
    status_period_s
        Period of the status messages.
    queue_size
        Capacity of the FIFO between the Zenoh callback and the worker, in chunks.
    overflow_wait_s
        How long the callback waits for room before dropping a chunk.
    """

    node: str
    config: Mapping[str, Any]
    params: GyroParams | None = None
    gyro_ids: tuple[str, ...] | None = None
    params_timeout_s: float = 2.0
    params_retry_s: float = 5.0
    status_period_s: float = 1.0
    queue_size: int = 4096
    overflow_wait_s: float = 1.0


@dataclass
class _Gyro:
    """Node-side bookkeeping of one gyro (the pipeline state lives in ``state``)."""

    gyro_id: str
    state: GyroEstimatorState
    config: EstimatorConfig | None = None
    node_faults: dict[str, int] = field(default_factory=dict)
    logged: set[str] = field(default_factory=set)
    last_fault: str | None = None
    params_next_try: float = 0.0
    params_pending: bool = False
    params_error: str | None = None
    backlog: list[tuple[SignalChunk, float]] = field(default_factory=list)
    published: int = 0
    dirty: bool = True  # a fault count changed since the last status
    next_status: float = 0.0

    def faults(self) -> dict[str, int]:
        data = self.state.counters.model_dump()
        out = {k: v for k, v in data.items() if k not in _NOT_FAULTS}
        for src, alias in _ALIASES.items():
            out[alias] = data[src]
        for k, v in self.node_faults.items():
            out[k] = out.get(k, 0) + v
        return out


@dataclass(frozen=True)
class _ParamsEvent:
    """A params reply (``message`` or ``error``) or the end of a query (``done``)."""

    gyro_id: str
    message: ParamsMessage | None = None
    error: str | None = None
    done: bool = False


@dataclass(frozen=True)
class _Item:
    key: str
    payload: bytes
    attachment: bytes | None
    received_s: float
    zenoh_time_s: float | None


class EstimatorNode:
    """Serves the rate estimators of many gyros on one Zenoh session."""

    def __init__(self, session: zenoh.Session, settings: NodeSettings) -> None:
        self.session = session
        self.settings = settings
        self.fifo: queue.Queue[_Item] = queue.Queue(maxsize=settings.queue_size)
        self.gyros: dict[str, _Gyro] = {}
        self.unknown_faults: dict[str, int] = {}
        self._overflow: dict[str, int] = {}  # written by the callback thread
        self._lock = threading.Lock()
        self.events: queue.SimpleQueue[_ParamsEvent] = queue.SimpleQueue()
        self._configured: set[str] = set()
        self._in_flight: set[str] = set()
        self._retry_at: dict[str, float] = {}
        self._last_rate: dict[str, bytes] = {}
        self._rate_pubs: dict[str, Any] = {}
        self._status_pubs: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._start = time.monotonic()
        self._next_status = 0.0

    # ------------------------------------------------------------------ Zenoh side
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: copy and enqueue, nothing else."""
        key = str(sample.key_expr)
        att = sample.attachment
        ts = sample.timestamp
        zt = None
        if ts is not None:
            try:
                zt = ts.get_time().timestamp()
            except Exception:  # a malformed timestamp is no reason to lose the chunk
                zt = None
        item = _Item(key, sample.payload.to_bytes(), None if att is None else att.to_bytes(),
                     time.time(), zt)
        gid = gyro_id_from_key(key)
        if gid is not None:
            self._request_params(gid)
        try:
            self.fifo.put(item, timeout=self.settings.overflow_wait_s)
        except queue.Full:
            with self._lock:
                self._overflow[gid or "?"] = self._overflow.get(gid or "?", 0) + 1

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A simulator's liveliness token appeared: ask its parameters right away."""
        gid = gyro_id_from_key(str(sample.key_expr))
        if gid is not None and sample.kind == zenoh.SampleKind.PUT:
            self._request_params(gid)

    def _wanted(self, gid: str) -> bool:
        ids = self.settings.gyro_ids
        return not ids or gid in ids

    def _request_params(self, gid: str) -> None:
        """Start an asynchronous, bounded query of ``gyro/<id>/params`` (any thread).

        At most one query per gyro is in flight; none once the gyro has a model, and
        none before ``params_retry_s`` after a failed one. Replies and the end of the
        query reach the worker through :attr:`events`, in order.
        """
        if self.settings.params is not None or not self._wanted(gid):
            return
        now = time.monotonic()
        with self._lock:
            if gid in self._configured or gid in self._in_flight:
                return
            if now < self._retry_at.get(gid, 0.0):
                return
            self._in_flight.add(gid)

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok
            if ok is None:
                err = reply.err
                text = "error reply" if err is None else err.payload.to_string()
                self.events.put(_ParamsEvent(gid, error=f"error reply: {text}"))
                return
            try:
                msg = ParamsMessage.model_validate_json(ok.payload.to_bytes())
            except (ValidationError, ValueError) as e:
                self.events.put(_ParamsEvent(gid, error=f"bad reply: {e}"))
                return
            self.events.put(_ParamsEvent(gid, message=msg))

        def on_done() -> None:
            with self._lock:
                self._in_flight.discard(gid)
            self.events.put(_ParamsEvent(gid, done=True))

        try:
            self.session.get(params_key(gid), zenoh.handlers.Callback(on_reply, on_done),
                             timeout=self.settings.params_timeout_s)
        except Exception as err:  # a failed query must not kill the node
            self.events.put(_ParamsEvent(gid, error=f"params query failed: {err}"))
            on_done()

    def _on_query(self, query: zenoh.Query) -> None:
        """Answer ``gyro/<id>/rate/last`` for every gyro the query's key matches."""
        try:
            wanted = query.key_expr
            for gid, payload in list(self._last_rate.items()):
                key = rate_last_key(gid)
                if wanted.intersects(zenoh.KeyExpr(key)):
                    query.reply(key, payload, encoding=_JSON)
        except Exception as err:  # a vanished querier must not kill the node
            log.warning("rate/last reply failed: %s", err)

    def _declare(self) -> None:
        s = self.session
        ids = self.settings.gyro_ids
        keys = [signals_key(g) for g in ids] if ids else ["gyro/*/signals"]
        last = [rate_last_key(g) for g in ids] if ids else ["gyro/*/rate/last"]
        self._declared = [s.declare_subscriber(k, self._on_sample) for k in keys]
        self._declared += [s.declare_queryable(k, self._on_query) for k in last]
        if self.settings.params is None:
            alive = [alive_key(g) for g in ids] if ids else ["gyro/*/alive"]
            self._declared += [s.liveliness().declare_subscriber(k, self._on_alive,
                                                                 history=True)
                               for k in alive]

    def _publishers(self, gyro_id: str) -> tuple[Any, Any]:
        if gyro_id not in self._rate_pubs:
            block = zenoh.CongestionControl.BLOCK
            rel = zenoh.Reliability.RELIABLE
            self._rate_pubs[gyro_id] = self.session.declare_publisher(
                rate_key(gyro_id), encoding=_JSON, congestion_control=block, reliability=rel)
            self._status_pubs[gyro_id] = self.session.declare_publisher(
                status_key(gyro_id), encoding=_JSON, congestion_control=block,
                reliability=rel)
        return self._rate_pubs[gyro_id], self._status_pubs[gyro_id]

    def _undeclare(self) -> None:
        for entity in [*self._declared, *self._rate_pubs.values(), *self._status_pubs.values()]:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        self._declared = []
        self._rate_pubs, self._status_pubs = {}, {}

    # ------------------------------------------------------------------ per gyro
    def _gyro(self, gyro_id: str) -> _Gyro:
        g = self.gyros.get(gyro_id)
        if g is None:
            g = _Gyro(gyro_id=gyro_id, state=initial_state(gyro_id))
            if self.settings.params is not None:
                g.config = self._config(self.settings.params)
            self.gyros[gyro_id] = g
        return g

    def _config(self, prm: GyroParams) -> EstimatorConfig:
        return EstimatorConfig.model_validate({**self.settings.config, "params": prm})

    def _fault(self, g: _Gyro, kind: str, message: str, n: int = 1) -> None:
        g.node_faults[kind] = g.node_faults.get(kind, 0) + n
        g.last_fault = message
        g.dirty = True
        if kind not in g.logged:
            g.logged.add(kind)
            log.warning("gyro %s: %s (further %s are counted, not logged)", g.gyro_id,
                        message, kind)

    def _on_params(self, ev: _ParamsEvent) -> None:
        """Apply a params event in the worker thread."""
        if not self._wanted(ev.gyro_id):
            return
        g = self._gyro(ev.gyro_id)
        if ev.message is not None and g.config is None:
            try:
                g.config = self._config(ev.message.params)
            except (ValidationError, ValueError) as err:
                g.params_error = f"parameters from {params_key(g.gyro_id)} unusable: {err}"
            else:
                with self._lock:
                    self._configured.add(g.gyro_id)
                log.info("gyro %s: device parameters from %s", g.gyro_id,
                         params_key(g.gyro_id))
                backlog, g.backlog = g.backlog, []
                for chunk, t_chunk in backlog:
                    self._step(g, chunk, t_chunk)
        elif ev.error is not None:
            g.params_error = ev.error
        if ev.done and g.config is None:
            timeout = self.settings.params_timeout_s
            reason = g.params_error or (f"no reply from {params_key(g.gyro_id)} within "
                                        f"{timeout:g} s")
            g.params_error = None
            with self._lock:
                self._retry_at[g.gyro_id] = time.monotonic() + self.settings.params_retry_s
            self._fault(g, "params_unavailable", reason)
            if g.backlog:
                self._fault(g, "no_params", f"{len(g.backlog)} chunk(s) dropped: no device "
                            "parameters", len(g.backlog))
                g.backlog = []

    def _handle(self, item: _Item) -> None:
        gid = gyro_id_from_key(item.key)
        if gid is None or (self.settings.gyro_ids and gid not in self.settings.gyro_ids):
            self.unknown_faults["bad_key"] = self.unknown_faults.get("bad_key", 0) + 1
            return
        g = self._gyro(gid)
        try:
            chunk = decode_signals(item.payload, item.attachment, key=item.key)
        except SignalDecodeError as err:
            self._fault(g, err.kind, str(err))
            return
        t_chunk = chunk.publish_time_unix_s
        if t_chunk is None:
            t_chunk = item.zenoh_time_s if item.zenoh_time_s is not None else item.received_s
        if g.config is None:
            # a reply may have landed between the last drain and this chunk: apply it first
            self._drain_events()
        if g.config is None:
            with self._lock:
                pending = g.gyro_id in self._in_flight
            if pending and len(g.backlog) < self.settings.queue_size:
                g.backlog.append((chunk, t_chunk))  # replayed when the parameters arrive
            else:
                self._fault(g, "no_params", f"chunk {chunk.seq} dropped: no device parameters")
            return
        self._step(g, chunk, t_chunk)

    def _step(self, g: _Gyro, chunk: SignalChunk, t_chunk: float) -> None:
        assert g.config is not None
        gid = g.gyro_id
        before = g.state.counters
        try:
            g.state, estimates = step(g.state, cast(Any, chunk), g.config)
        except Exception as err:  # the core promises not to raise; keep serving anyway
            g.state = replace_counters(initial_state(gid), g.state)
            self._fault(g, "internal_error", f"estimator failed on seq {chunk.seq}: {err!r}")
            return
        after = g.state.counters
        if _fault_signature(after) != _fault_signature(before):
            g.dirty = True
            if after.rejected != before.rejected or after.resets != before.resets:
                g.last_fault = f"seq {chunk.seq}: stream fault (see faults)"
        if estimates:
            self._publish(g, estimates, t_chunk)

    def _publish(self, g: _Gyro, estimates: list[Estimate], t_chunk: float) -> None:
        rate_pub, _ = self._publishers(g.gyro_id)
        for est in estimates:
            fields = est.rate_fields()
            try:
                payload = to_json_bytes(RateMessage(**fields))
            except (ValidationError, ValueError):
                # JSON has no Inf/NaN: an optional field or a warning value that is not
                # finite goes out as null (counted); a non-finite required one cannot
                try:
                    payload = to_json_bytes(RateMessage(**_nonfinite_to_none(fields)))
                except (ValidationError, ValueError) as err:
                    self._fault(g, "encode_error",
                                f"estimate at seq {est.seq} not encodable: {err}")
                    continue
                self._fault(g, "nonfinite_output", f"estimate at seq {est.seq}: non-finite "
                            "optional values published as null")
            try:
                rate_pub.put(payload, attachment=encode_rate_attachment(t_chunk, time.time()))
            except Exception as err:
                self._fault(g, "publish_error", f"publish failed: {err}")
                continue
            self._last_rate[g.gyro_id] = payload
            g.published += 1

    # ------------------------------------------------------------------ status
    def status(self, g: _Gyro, state: str | None = None) -> EstimatorStatus:
        """The status message of gyro ``g`` now."""
        c = g.state.counters
        if state is None:
            state = ("waiting_params" if g.config is None else
                     "running" if g.state.segment is not None else "idle")
        return EstimatorStatus(
            gyro_id=g.gyro_id, node=self.settings.node, state=state, chunks_ok=c.accepted,
            samples_ok=c.samples, estimates_published=g.published, last_seq=g.state.last_seq,
            faults=g.faults(), last_fault=g.last_fault,
            uptime_s=time.monotonic() - self._start,
        )

    def _put_status(self, g: _Gyro, state: str | None = None) -> None:
        _, status_pub = self._publishers(g.gyro_id)
        try:
            status_pub.put(to_json_bytes(self.status(g, state)))
        except Exception as err:
            log.warning("status publish for %s failed: %s", g.gyro_id, err)
        g.dirty = False
        g.next_status = time.monotonic() + self.settings.status_period_s
        self._next_status = min(self._next_status, g.next_status)

    def _statuses(self) -> None:
        """Publish the statuses that are due or whose fault counts changed."""
        if self._overflow:
            with self._lock:
                overflow, self._overflow = self._overflow, {}
            for gid, n in overflow.items():
                if gid != "?":
                    self._fault(self._gyro(gid), "overflow", "FIFO full for "
                                f"{self.settings.overflow_wait_s:g} s: chunk dropped", n)
        now = time.monotonic()
        if now < self._next_status and not any(g.dirty for g in self.gyros.values()):
            return
        self._next_status = now + self.settings.status_period_s
        for g in self.gyros.values():
            if now >= g.next_status or g.dirty:
                self._put_status(g)
            self._next_status = min(self._next_status, g.next_status)

    def _drain_events(self) -> None:
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                return
            self._on_params(ev)

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; then a final status per gyro, undeclare, close."""
        try:
            self._declare()
            self._start = time.monotonic()
            while not stop.is_set():
                self._drain_events()
                try:
                    item = self.fifo.get(timeout=0.05)
                except queue.Empty:
                    self._statuses()
                    continue
                self._handle(item)
                self._statuses()  # cheap unless one is due or a fault count changed
            for g in self.gyros.values():
                self._put_status(g, "stopped")
        finally:
            self._undeclare()
            time.sleep(0.05)
            self.session.close()


def _nonfinite_to_none(data: Any) -> Any:
    """``data`` with every non-finite float replaced by None (recursively)."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: _nonfinite_to_none(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_nonfinite_to_none(v) for v in data]
    return data


def _fault_signature(c: FaultCounters) -> tuple[int, ...]:
    """Every counter that appears in ``faults`` (changes trigger a status)."""
    return (c.received - c.accepted, c.gaps, c.missing, c.time_jumps, c.rate_changes,
            c.restarts, c.resets, c.kalman_jumps)


def replace_counters(fresh: GyroEstimatorState, old: GyroEstimatorState) -> GyroEstimatorState:
    """``fresh`` carrying ``old``'s counters, last seq and last estimate (after a failure)."""
    return replace(fresh, counters=old.counters.bump(resets=1), last_seq=old.last_seq,
                   last=old.last, logged=old.logged)

