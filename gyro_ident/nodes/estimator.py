"""The ``gyro-estimator`` node loop: receive → decode → step → encode → publish.

One process serves every gyro whose chunks arrive on ``gyro/*/signals`` (or the ids of
``--gyro-id``), each with its own :class:`~gyro_ident.estimator.pipeline.GyroEstimatorState`.

==========================  ==========================================================
key                         what
==========================  ==========================================================
``gyro/<id>/signals``       subscribed: binary signal chunks (:mod:`gyro_ident.protocol.wire`)
``gyro/<id>/rate``          JSON :class:`~gyro_ident.protocol.messages.RateMessage`, one per
                            estimate; attachment
                            :data:`~gyro_ident.protocol.rates.RATE_ATTACHMENT` (latency)
``gyro/<id>/status``        JSON :class:`~gyro_ident.protocol.messages.EstimatorStatus`
                            (:mod:`gyro_ident.nodes.status_schedule`)
``gyro/<id>/rate/last``     queryable (one on ``gyro/*/rate/last``): latest RateMessage
``gyro/<id>/params``        queried (bounded) when no ``--params`` is given
                            (:mod:`gyro_ident.nodes.params_resolution`)
``gyro/estimator/<node>/    JSON :class:`~gyro_ident.protocol.messages.EstimatorNodeStatus`:
status``                    refusals that belong to no gyro (``bad_key``, …)
==========================  ==========================================================

The jobs are split: :mod:`~gyro_ident.nodes.params_resolution` (device parameters),
:mod:`~gyro_ident.nodes.stepping` (one pipeline step and the per-gyro fault counts),
:mod:`~gyro_ident.nodes.egress` (rate conversion, publishing, ``rate/last``),
:mod:`~gyro_ident.nodes.status_schedule` (status messages). This module holds the Zenoh
callbacks and the loop that ties them together, and the :class:`GyroGate` hook through
which a fleet member (:mod:`gyro_ident.nodes.fleet`) says which gyros it serves.

Threads. The Zenoh callback only copies the payload and attachment into a bounded FIFO
(:class:`queue.Queue`); all decoding and numerical work runs in the thread that called
:meth:`EstimatorNode.run`. When the FIFO is full the callback waits up to
``overflow_wait_s`` (back-pressure: with reliable BLOCK publishers nothing is lost), and
only then drops the chunk and counts it as ``overflow`` on the gyro's status.

Faults. Decode errors are counted per ``kind`` (:data:`gyro_ident.protocol.wire.FAULT_KINDS`),
logged once per gyro and kind; the pipeline's own classes and events
(:class:`~gyro_ident.estimator.pipeline.FaultCounters`) are merged into the same
``faults`` mapping. A dropped or undecodable chunk leaves a hole in ``seq``; the pipeline
sees the gap and restarts its window, so no estimate spans it.

Latency. The chunk's publish time is the signal attachment's when present, else the
Zenoh sample timestamp, else the time the callback received it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import zenoh

from gyro_ident.estimator.pipeline import initial_state
from gyro_ident.nodes.egress import Egress
from gyro_ident.nodes.params_resolution import ParamsResolver
from gyro_ident.nodes.status_schedule import StatusSchedule
from gyro_ident.nodes.stepping import GyroBook, fresh_segment, step_chunk
from gyro_ident.params import GyroParams
from gyro_ident.protocol.keys import alive_key, gyro_id_from_key, rate_last_key, signals_key
from gyro_ident.protocol.rates import (
    RATE_ATTACHMENT,
    decode_rate_attachment,
    encode_rate_attachment,
)
from gyro_ident.protocol.wire import SignalChunk, SignalDecodeError, decode_signals

__all__ = [
    "RATE_ATTACHMENT",
    "AllGyros",
    "EstimatorNode",
    "GyroGate",
    "NodeSettings",
    "decode_rate_attachment",
    "encode_rate_attachment",
]

log = logging.getLogger(__name__)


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


class GyroGate(Protocol):
    """Which gyros this node serves: the hook a fleet member plugs in.

    The node asks :meth:`ready` and :meth:`serves` before decoding a chunk and before
    asking a gyro's parameters; when :meth:`serves` turns False for a gyro the node
    served, the node releases it (a last status ``released``, ``rate/last`` withdrawn);
    when it turns True again, the node takes it over with a fresh segment (fault
    ``takeover``).
    """

    def ready(self) -> bool:
        """False while the node must serve nothing (e.g. joining a fleet)."""
        ...

    def serves(self, gyro_id: str) -> bool:
        """Whether this node serves ``gyro_id`` now (any thread)."""
        ...

    def describe(self, gyro_id: str) -> str:
        """Who serves ``gyro_id`` (for the log and ``last_fault``)."""
        ...

    def close(self) -> None:
        """Release what the gate declared."""
        ...


class AllGyros:
    """The gate of a stand-alone node: every gyro (of ``--gyro-id``, if given)."""

    def __init__(self, gyro_ids: tuple[str, ...] | None = None) -> None:
        self.gyro_ids = frozenset(gyro_ids) if gyro_ids else None

    def ready(self) -> bool:
        """Always ready."""
        return True

    def serves(self, gyro_id: str) -> bool:
        """Every gyro, or those of ``gyro_ids``."""
        return self.gyro_ids is None or gyro_id in self.gyro_ids

    def describe(self, gyro_id: str) -> str:
        """This node."""
        return "this node"

    def close(self) -> None:
        """Nothing to release."""


@dataclass(frozen=True)
class _Item:
    key: str
    payload: bytes
    attachment: bytes | None
    received_s: float
    zenoh_time_s: float | None


class EstimatorNode:
    """Serves the rate estimators of many gyros on one Zenoh session.

    Parameters
    ----------
    session
        The open session (closed by :meth:`run` on exit).
    settings
        Validated node settings.
    gate
        Which gyros to serve (default :class:`AllGyros` of ``settings.gyro_ids``).
    """

    def __init__(self, session: zenoh.Session, settings: NodeSettings,
                 gate: GyroGate | None = None) -> None:
        self.session = session
        self.settings = settings
        self.gate: GyroGate = gate if gate is not None else AllGyros(settings.gyro_ids)
        self.fifo: queue.Queue[_Item] = queue.Queue(maxsize=settings.queue_size)
        self.gyros: dict[str, GyroBook] = {}
        self.parked: dict[str, GyroBook] = {}
        #: Refusals that belong to no served gyro (``EstimatorNodeStatus.faults``).
        self.node_faults: dict[str, int] = {}
        self._overflow: dict[str, int] = {}  # written by the callback thread
        self._lock = threading.Lock()
        self.params = ParamsResolver(session, settings.config, settings.params,
                                     settings.params_timeout_s, settings.params_retry_s,
                                     self._may_ask)
        self.egress = Egress(session)
        self.schedule = StatusSchedule(settings.node, settings.status_period_s)
        self._declared: list[Any] = []
        self._next_status_check = 0.0
        self._next_node_status = 0.0

    # ------------------------------------------------------------------ Zenoh side
    def _wanted(self, gid: str) -> bool:
        ids = self.settings.gyro_ids
        return not ids or gid in ids

    def _may_ask(self, gid: str) -> bool:
        return self._wanted(gid) and self.gate.ready() and self.gate.serves(gid)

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
            self.params.request(gid)
        try:
            self.fifo.put(item, timeout=self.settings.overflow_wait_s)
        except queue.Full:
            with self._lock:
                self._overflow[gid or "?"] = self._overflow.get(gid or "?", 0) + 1

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A simulator's liveliness token appeared: ask its parameters right away."""
        gid = gyro_id_from_key(str(sample.key_expr))
        if gid is not None and sample.kind == zenoh.SampleKind.PUT:
            self.params.request(gid)

    def _declare(self) -> None:
        s = self.session
        ids = self.settings.gyro_ids
        keys = [signals_key(g) for g in ids] if ids else ["gyro/*/signals"]
        last = [rate_last_key(g) for g in ids] if ids else ["gyro/*/rate/last"]
        self._declared = [s.declare_subscriber(k, self._on_sample) for k in keys]
        self._declared += [s.declare_queryable(k, self.egress.on_query) for k in last]
        if self.settings.params is None:
            alive = [alive_key(g) for g in ids] if ids else ["gyro/*/alive"]
            self._declared += [s.liveliness().declare_subscriber(k, self._on_alive,
                                                                 history=True)
                               for k in alive]

    def _undeclare(self) -> None:
        for entity in self._declared:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        self._declared = []
        self.egress.close()

    # ------------------------------------------------------------------ per gyro
    def _count_node(self, kind: str, n: int = 1) -> None:
        """Count a refusal that belongs to no served gyro (see NODE_LEVEL_FAULT_KINDS)."""
        self.node_faults[kind] = self.node_faults.get(kind, 0) + n

    def _book(self, gyro_id: str) -> GyroBook:
        g = self.gyros.get(gyro_id)
        if g is None:
            g = GyroBook(gyro_id=gyro_id, state=initial_state(gyro_id),
                         config=self.params.initial_config())
            self.gyros[gyro_id] = g
        return g

    def _on_params(self, ev: Any) -> None:
        """Apply a params event in the worker thread (to a served or parked gyro)."""
        if not self._wanted(ev.gyro_id):
            return
        g = self.parked.get(ev.gyro_id) or self._book(ev.gyro_id)
        if self.params.apply(ev, g) and ev.gyro_id in self.gyros:
            backlog, g.backlog = g.backlog, []
            for chunk, t_chunk in backlog:
                self._step(g, chunk, t_chunk)

    def _drain_events(self) -> None:
        while True:
            try:
                ev = self.params.events.get_nowait()
            except queue.Empty:
                return
            self._on_params(ev)

    def _release(self, gid: str) -> None:
        """Stop serving ``gid`` (the gate gives it to another node)."""
        if gid in self.parked:
            return
        g = self.gyros.pop(gid, None)
        if g is None:  # never served here: park a fresh entry (counts a takeover later)
            g = GyroBook(gyro_id=gid, state=initial_state(gid),
                         config=self.params.initial_config())
        else:
            log.info("gyro %s released to %s", gid, self.gate.describe(gid))
            self._put_status(g, "released")
            g.state = fresh_segment(g.state)
        self.egress.withdraw(gid)
        g.backlog = []
        self.parked[gid] = g

    def _take_over(self, gid: str) -> None:
        g = self.parked.pop(gid)
        g.state = fresh_segment(g.state)
        self.gyros[gid] = g
        g.fault("takeover", f"gyro {gid} taken over by {self.settings.node} "
                f"({self.gate.describe(gid)})")
        self.params.request(gid)

    def _handle(self, item: _Item) -> None:
        gid = gyro_id_from_key(item.key)
        if gid is None or not self._wanted(gid):
            self._count_node("bad_key")
            return
        if not self.gate.ready():
            self._count_node("not_served")
            return
        if not self.gate.serves(gid):
            self._count_node("not_served")
            self._release(gid)
            return
        if gid in self.parked:
            self._take_over(gid)
        g = self._book(gid)
        try:
            chunk = decode_signals(item.payload, item.attachment, key=item.key)
        except SignalDecodeError as err:
            g.fault(err.kind, str(err))
            return
        t_chunk = chunk.publish_time_unix_s
        if t_chunk is None:
            t_chunk = item.zenoh_time_s if item.zenoh_time_s is not None else item.received_s
        if g.config is None:
            # a reply may have landed between the last drain and this chunk: apply it first
            self._drain_events()
        if g.config is None:
            if self.params.pending(gid) and len(g.backlog) < self.settings.queue_size:
                g.backlog.append((chunk, t_chunk))  # replayed when the parameters arrive
            else:
                g.fault("no_params", f"chunk {chunk.seq} dropped: no device parameters")
            return
        self._step(g, chunk, t_chunk)

    def _step(self, g: GyroBook, chunk: SignalChunk, t_chunk: float) -> None:
        estimates = step_chunk(g, chunk)
        if estimates:
            self.egress.publish_rates(g, estimates, t_chunk)

    # ------------------------------------------------------------------ status
    def _put_status(self, g: GyroBook, state: str | None = None) -> None:
        self.egress.publish_status(g.gyro_id, self.schedule.message(g, state))
        self.schedule.sent(g, time.monotonic())

    def _statuses(self) -> None:
        """Publish the statuses that are due or whose fault counts changed."""
        if self._overflow:
            with self._lock:
                overflow, self._overflow = self._overflow, {}
            for gid, n in overflow.items():
                if gid != "?" and gid in self.gyros:
                    self.gyros[gid].fault("overflow", "FIFO full for "
                                          f"{self.settings.overflow_wait_s:g} s: chunk "
                                          "dropped", n)
                else:
                    self._count_node("overflow", n)
        now = time.monotonic()
        for g in self.schedule.due(self.gyros.values(), now):
            self._put_status(g)
        if now >= self._next_node_status:
            self._put_node_status("running")

    def _put_node_status(self, state: str) -> None:
        self.egress.publish_node_status(self.schedule.node_message(
            state, len(self.gyros), len(self.parked), self.node_faults))
        self._next_node_status = time.monotonic() + self.settings.status_period_s

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; then a final status per gyro, undeclare, close."""
        try:
            self._declare()
            self.schedule.restart()
            while not stop.is_set():
                self._drain_events()
                try:
                    item = self.fifo.get(timeout=0.05)
                except queue.Empty:
                    self._statuses()
                    continue
                self._handle(item)
                now = time.monotonic()
                if now >= self._next_status_check:  # bounded cost per chunk
                    self._next_status_check = now + 0.02
                    self._statuses()
            for g in self.gyros.values():
                self._put_status(g, "stopped")
            self._put_node_status("stopped")
        finally:
            self._undeclare()
            self.gate.close()
            time.sleep(0.05)
            self.session.close()
