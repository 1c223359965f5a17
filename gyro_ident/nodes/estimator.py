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

Threads. The Zenoh callback only copies the payload and attachment into a
:class:`~gyro_ident.nodes.ingress.FairQueue` (bounded in chunks and bytes, deficit round
robin in bytes over the gyros); a payload larger than
the largest valid chunk (:func:`~gyro_ident.protocol.wire.max_payload_bytes` of the
``max_chunk_samples`` option) is refused before it is copied
(``too_large``), payloads above :data:`LARGE_COPY_BYTES` are copied one at a time, and
with keys a chunk that :func:`~gyro_ident.protocol.auth.screen` refuses is dropped
before it is queued. All decoding and numerical work runs in
the thread that called :meth:`EstimatorNode.run`. When the queue has no room the callback
waits up to ``overflow_wait_s`` (back-pressure: a BLOCK publisher, a simulator running as
fast as possible, slows down), and only then drops the chunk and counts it as
``overflow``. A simulator's liveliness token starts its parameters query at once, in
the liveliness callback, and a model that arrives before the gyro's first chunk is kept
for it (``early``, bounded by ``max_gyros``, forgotten after ``gyro_ttl_s``): a worker
held up by other gyros does not ask only after a fast simulator has published
everything and left.

Per chunk, in the worker: key → gate → decode (limits enforced) → per-gyro state (created
only now, at most ``max_gyros``; beyond, a corroborated gyro (a simulator's liveliness
token, or chunks verified under ``--keys``) displaces the uncorroborated one that sent
least recently (:mod:`gyro_ident.nodes.admission`, counted as ``evicted``), any other is
refused: ``gyro_limit``) → stream guard
(:mod:`gyro_ident.protocol.stream`: forged, replayed, restarted and second sources) →
pipeline step → publish. Every refusal is counted: on the gyro's status when the gyro is
served, else on the node status (``bad_key`` is also logged once per key, a bounded set).

Faults. Decode errors are counted per ``kind`` (:data:`gyro_ident.protocol.wire.FAULT_KINDS`),
logged once per gyro and kind; the pipeline's own classes and events
(:class:`~gyro_ident.estimator.pipeline.FaultCounters`) are merged into the same
``faults`` mapping. A dropped or undecodable chunk leaves a hole in ``seq``; the pipeline
sees the gap and restarts its window, so no estimate spans it. A new stream taking over
(restarted simulator, replay) counts ``restarts``.

Staleness and bounds. A gyro without a chunk for ``stale_after_s`` reports ``stale`` once
and then publishes no periodic status until it revives; after ``gyro_ttl_s`` without a
chunk its state is dropped (a last status ``evicted``, ``rate/last`` withdrawn, its
publishers undeclared, counted ``evicted`` on the node status). ``rate/last`` replies
carry ``age_s``.

Latency. The chunk's publish time is the signal attachment's when present, else the
Zenoh sample timestamp, else the time the callback received it. After the warm-up the
objects that exist (modules, numba's compiled kernels and type caches, the Zenoh
bindings: 1.5·10⁵) are moved out of the garbage collector's view (``gc.freeze``):
they live as long as the process, and every full collection walked all of them, a pause
of 35-50 ms on a 2-core machine (0.1 s beside a simulator's objects) during which every
gyro's chunks wait in the queue; after the freeze a full collection takes < 0.1 ms.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import logging
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import zenoh

from gyro_ident.estimator.pipeline import initial_state
from gyro_ident.estimator.warmup import warm_up
from gyro_ident.nodes.admission import Vouchers, displaced
from gyro_ident.nodes.egress import Egress
from gyro_ident.nodes.ingress import FairQueue
from gyro_ident.nodes.params_resolution import ParamsResolver
from gyro_ident.nodes.status_schedule import StatusSchedule
from gyro_ident.nodes.stepping import GyroBook, fresh_segment, step_chunk
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.auth import AuthPolicy, fresh, screen
from gyro_ident.protocol.keys import (
    GYRO_ALIVE_PATTERN,
    RATE_LAST_PATTERN,
    SIGNALS_PATTERN,
    alive_key,
    gyro_id_from_key,
    rate_last_key,
    signals_key,
)
from gyro_ident.protocol.rates import (
    RATE_ATTACHMENT,
    decode_rate_attachment,
    encode_rate_attachment,
)
from gyro_ident.protocol.stream import GuardConfig, StreamState, guard
from gyro_ident.protocol.wire import (
    MAX_CHUNK_SAMPLES,
    SignalChunk,
    SignalDecodeError,
    decode_signals,
    max_payload_bytes,
    signing_fields,
)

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

#: Most distinct keys whose bad_key is logged (the rest are counted only).
_LOGGED_KEYS = 256
#: Most chunks waiting for a gyro's parameters.
_BACKLOG = 256
#: Payloads above this size are copied (and screened) by one callback at a time.
LARGE_COPY_BYTES = 1 << 20
#: Liveliness tokens remembered per gyro slot (the vouchers' bound).
VOUCHERS_PER_SLOT = 4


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
        Capacity of the queue between the Zenoh callback and the worker, in chunks.
    queue_bytes
        Capacity of that queue in payload bytes.
    overflow_wait_s
        How long the callback waits for room before dropping a chunk.
    max_gyros
        Most gyros with per-gyro state; chunks of further ids are refused (``gyro_limit``).
    gyro_ttl_s
        A gyro without a chunk for this long is evicted.
    stale_after_s
        A gyro without a chunk for this long reports ``stale``.
    guard
        Stream guard settings.
    auth
        Keys and policy for signed chunks (None: no keys, every chunk is judged by the
        stream guard alone).
    fleet_key
        With a fleet gate: the key the node status is signed with, under which the
        members verify each other (:mod:`gyro_ident.nodes.fleet`).
    """

    node: str
    config: Mapping[str, Any]
    params: GyroParams | None = None
    gyro_ids: tuple[str, ...] | None = None
    params_timeout_s: float = 2.0
    params_retry_s: float = 5.0
    status_period_s: float = 1.0
    queue_size: int = 4096
    queue_bytes: int = 256 << 20
    overflow_wait_s: float = 1.0
    max_gyros: int = 1000
    gyro_ttl_s: float = 60.0
    stale_after_s: float = 3.0
    guard: GuardConfig = field(default_factory=GuardConfig)
    auth: AuthPolicy | None = None
    fleet_key: bytes | None = None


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

    def refusals(self) -> Mapping[str, int]:
        """What the gate refused, by kind (counted on the node status)."""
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

    def refusals(self) -> Mapping[str, int]:
        """Nothing is refused."""
        return {}

    def close(self) -> None:
        """Nothing to release."""


class _Item:
    """One copied sample waiting in the queue (a plain slotted class: one is made per
    sample in the Zenoh callback, where a frozen dataclass's ``__init__`` costs 4×)."""

    __slots__ = ("attachment", "gyro_id", "key", "payload", "received_s", "release_only",
                 "verified", "zenoh_timestamp")

    def __init__(self, key: str, gyro_id: str | None, payload: bytes,
                 attachment: bytes | None, received_s: float, zenoh_timestamp: Any = None,
                 release_only: bool = False, verified: bool = False) -> None:
        self.key = key
        self.gyro_id = gyro_id  # gyro_id_from_key(key), computed once in the callback
        self.payload = payload
        self.attachment = attachment
        self.received_s = received_s
        # zenoh.Timestamp, kept only when there is no attachment
        self.zenoh_timestamp = zenoh_timestamp
        self.release_only = release_only  # no chunk: the gate gave the gyro away
        self.verified = verified  # its tag verified under the gyro's key (auth.screen)

    def zenoh_time_s(self) -> float | None:
        """The Zenoh timestamp in Unix seconds, if any and readable."""
        if self.zenoh_timestamp is None:
            return None
        try:
            return float(self.zenoh_timestamp.get_time().timestamp())
        except Exception:  # a malformed timestamp is no reason to lose the chunk
            return None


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
        self.fifo: FairQueue[_Item] = FairQueue(settings.queue_size, settings.queue_bytes)
        self.gyros: dict[str, GyroBook] = {}
        self.parked: dict[str, GyroBook] = {}
        #: Gyros configured ahead of their first chunk (asked on their liveliness token).
        self.early: dict[str, GyroBook] = {}
        #: Refusals that belong to no served gyro (``EstimatorNodeStatus.faults``).
        self.node_faults: dict[str, int] = {}
        #: Newest signing time accepted per keyed gyro (auth.authenticate's replay window).
        self._newest_ns: dict[str, int] = {}
        self._logged_keys: set[str] = set()
        self._logged_kinds: set[str] = set()
        self._cb_logged: set[str] = set()  # the callback thread's, under _lock
        self._log_budget: dict[str, int] = {}  # kind -> gyros that logged it
        self._cb_faults: dict[tuple[str | None, str], int] = {}  # callback thread
        self._lock = threading.Lock()
        #: (gyro id, token present, Unix time of the event) from the liveliness callback
        self._alive: queue.SimpleQueue[tuple[str, bool, float]] = queue.SimpleQueue()
        #: Unix time the token went away of gyros whose model came before any chunk.
        self._left_at: dict[str, float] = {}
        #: Ids with a simulator's liveliness token (they may displace uncorroborated ids).
        self.vouchers = Vouchers(VOUCHERS_PER_SLOT * settings.max_gyros)
        self.params = ParamsResolver(session, settings.config, settings.params,
                                     settings.params_timeout_s, settings.params_retry_s,
                                     self._may_ask, settings.auth)
        self.egress = Egress(session, None if settings.auth is None else settings.auth.keys,
                             settings.fleet_key)
        self.schedule = StatusSchedule(settings.node, settings.status_period_s)
        cfg_max = int(settings.config.get("max_chunk_samples", MAX_CHUNK_SAMPLES))
        self.max_count = min(MAX_CHUNK_SAMPLES, cfg_max)
        #: the largest payload copied: a valid chunk of max_count samples
        self.max_payload = max_payload_bytes(self.max_count)
        self._large_copy = threading.Lock()
        self._declared: list[Any] = []
        self._next_check = 0.0
        self._next_node_status = 0.0

    # ------------------------------------------------------------------ Zenoh side
    def _wanted(self, gid: str) -> bool:
        ids = self.settings.gyro_ids
        return not ids or gid in ids

    def _may_ask(self, gid: str) -> bool:
        auth = self.settings.auth
        keyed = auth is None or not auth.require or auth.keys.get(gid) is not None
        return keyed and self._wanted(gid) and self.gate.ready() and self.gate.serves(gid)

    def _cb_fault(self, gid: str | None, kind: str) -> None:
        """Count a refusal in the callback thread (merged by the worker)."""
        with self._lock:
            k = (gid, kind) if len(self._cb_faults) < 4096 else (None, kind)
            self._cb_faults[k] = self._cb_faults.get(k, 0) + 1

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: size check, copy and enqueue, nothing else."""
        key = str(sample.key_expr)
        gid = gyro_id_from_key(key)
        if gid is not None and not self._served_here(gid):
            return  # another node's gyro: counted, not copied (the worker releases it)
        size = len(sample.payload)
        if size > self.max_payload:  # refused before it is copied
            self._cb_fault(gid, "too_large")
            return
        auth = self.settings.auth
        if auth is not None and gid is not None and not self._screened(gid, auth):
            return  # no key for the id: refused before it is copied
        # large payloads are copied (and screened) one at a time: the callbacks of
        # several links then hold one large copy, not one each
        with self._large_copy if size > LARGE_COPY_BYTES else contextlib.nullcontext():
            payload = sample.payload.to_bytes()
            verified = False
            if auth is not None and gid is not None:
                verified = self._screened(gid, auth, payload)
                if not verified and auth.require:
                    return  # a forgery takes neither queue room nor worker time
        att = sample.attachment
        # the Zenoh timestamp is read (in the worker) only when no attachment has the time
        item = _Item(key, gid, payload, None if att is None else att.to_bytes(), time.time(),
                     sample.timestamp if att is None else None, verified=verified)
        if not self.fifo.put(key, item, size, self.settings.overflow_wait_s):
            self._cb_fault(gid, "overflow")

    def _screened(self, gid: str, auth: AuthPolicy, payload: bytes | None = None) -> bool:
        """Callback thread: :func:`~gyro_ident.protocol.auth.screen` of a chunk of
        ``gid`` (``payload`` None: of the id alone). A refusal is counted on the node
        status (logged once per kind); True when the chunk may go on (with a payload:
        only when its tag verified, or unsigned under ``allow-unsigned``)."""
        kind, why, verified = screen(gid, auth, payload,
                                     None if payload is None else signing_fields(payload))
        if kind is None:
            return verified or payload is None or not auth.require
        self._cb_fault(None, kind)
        with self._lock:
            first = kind not in self._cb_logged
            self._cb_logged.add(kind)
        if first:
            log.warning("%s (further %s are counted on the node status, not logged)",
                        why, kind)
        return False

    def _served_here(self, gid: str) -> bool:
        """Callback thread: whether a chunk of ``gid`` is worth copying. A gyro the gate
        gives to another node is counted ``not_served`` here, and until the worker has
        parked it (releasing its state, if any; a takeover later counts ``takeover``) an
        empty item asks the worker to."""
        gate = self.gate
        if gate.ready() and gate.serves(gid):
            return True
        self._cb_fault(None, "not_served")
        if gid not in self.parked and gate.ready() and self._wanted(gid):
            self.fifo.put(gid, _Item(signals_key(gid), gid, b"", None, time.time(),
                                     release_only=True), 0, 0.0)
        return False

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A simulator's liveliness token appeared or went away (worker applies it). A new
        gyro's parameters are asked here at once, not when the worker gets to the event:
        a worker busy for a while (another gyro's chunks) must not ask only after a fast
        simulator has published everything and left (its reply is kept, :meth:`_on_params`)."""
        gid = gyro_id_from_key(str(sample.key_expr))
        if gid is None:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if (alive and gid not in self.gyros and gid not in self.parked
                and len(self.gyros) + len(self.early) < self.settings.max_gyros):
            self.params.refresh(gid)  # a token (re)declared: a new owner, maybe
        self._alive.put((gid, alive, time.time()))

    def _declare(self) -> None:
        s = self.session
        ids = self.settings.gyro_ids
        keys = [signals_key(g) for g in ids] if ids else [SIGNALS_PATTERN]
        last = [rate_last_key(g) for g in ids] if ids else [RATE_LAST_PATTERN]
        self._declared = [s.declare_subscriber(k, self._on_sample) for k in keys]
        self._declared += [s.declare_queryable(k, self.egress.on_query) for k in last]
        if self.settings.params is None:
            alive = [alive_key(g) for g in ids] if ids else [GYRO_ALIVE_PATTERN]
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
            g = self.early.pop(gyro_id, None)
            if g is None:
                g = GyroBook(gyro_id=gyro_id, state=initial_state(gyro_id),
                             config=self.params.initial_config(),
                             log_budget=self._log_budget)
            g.last_chunk_s = time.monotonic()
            self.gyros[gyro_id] = g
        return g

    def _first_chunk(self, gid: str, received_s: float) -> GyroBook:
        """The book of a gyro's first chunk, sent or received at Unix time
        ``received_s`` (the earlier of its publish time and its arrival: the liveliness
        DELETE of a simulator that published and left may overtake its last chunks). A
        model asked ahead of it is asked again, so that a second answer (a rogue that
        answered first) shows up as a conflict; and it is dropped when its token went
        away before this chunk was sent (the answer came from whoever left, the chunk
        from someone new)."""
        left = self._left_at.pop(gid, None)
        g = self._book(gid)
        if left is not None and received_s > left and g.config is not None:
            g.config = None
            self.params.forget(gid)
        self.params.recheck(gid)
        return g

    def _on_early_params(self, ev: Any) -> None:
        """A params event of a gyro without a chunk yet (asked on its liveliness token):
        a model is kept for the gyro's first chunk, however late the worker gets to it;
        a query that brought none is forgotten (the first chunk asks again)."""
        gid = ev.gyro_id
        g = self.early.get(gid)
        if g is None:
            if not (self._may_ask(gid)
                    and len(self.gyros) + len(self.early) < self.settings.max_gyros):
                if ev.done:
                    self.params.forget(gid)
                return
            # the failures of a query ahead of any chunk are not the gyro's faults
            g = GyroBook(gyro_id=gid, state=initial_state(gid), last_chunk_s=time.monotonic(),
                         logged={"params_unavailable", "params_conflict"})
            self.early[gid] = g
        first = g.config is None
        self.params.apply(ev, g)
        if ev.done and g.config is None:
            del self.early[gid]
            self.params.forget(gid)
        elif first and g.config is not None:  # from now on the gyro's own faults count
            g.node_faults, g.logged, g.log_budget = {}, set(), self._log_budget
            g.last_fault, g.dirty = None, True

    def _on_params(self, ev: Any) -> None:
        """Apply a params event in the worker thread (to a served or parked gyro)."""
        g = self.gyros.get(ev.gyro_id) or self.parked.get(ev.gyro_id)
        if g is None:  # no chunk yet (or evicted meanwhile)
            self._on_early_params(ev)
            return
        if self.params.apply(ev, g) and ev.gyro_id in self.gyros:
            backlog, g.backlog = g.backlog, []
            for chunk, t_chunk in backlog:
                self._step(g, chunk, t_chunk, None)

    def _drain_events(self) -> None:
        if self.params.events.empty() and self._alive.empty():
            return  # the common case, without raising queue.Empty twice per chunk
        for _ in range(1024):  # bounded per loop turn
            try:
                ev = self.params.events.get_nowait()
            except queue.Empty:
                break
            self._on_params(ev)
        for _ in range(1024):
            try:
                gid, alive, t_event = self._alive.get_nowait()
            except queue.Empty:
                break
            self.vouchers.update(gid, alive)
            g = self.gyros.get(gid)
            if not alive:
                if g is not None:  # the owner is gone; a new one must announce itself
                    g.owner_epoch = None
                if gid in self.early:  # answered, then left before its first chunk was
                    self._left_at[gid] = t_event  # stepped: see _first_chunk
            elif g is not None:
                self.params.refresh(gid)
            elif len(self.gyros) < self.settings.max_gyros:
                self.params.request(gid)  # ask ahead of the first chunk

    def _release(self, gid: str) -> None:
        """Stop serving ``gid`` (the gate gives it to another node)."""
        if gid in self.parked:
            return
        self.early.pop(gid, None)
        self._left_at.pop(gid, None)
        g = self.gyros.pop(gid, None)
        if g is None:  # never served here: park a fresh entry (counts a takeover later)
            g = GyroBook(gyro_id=gid, state=initial_state(gid),
                         config=self.params.initial_config(), log_budget=self._log_budget)
        else:
            log.info("gyro %s released to %s", gid, self.gate.describe(gid))
            self._put_status(g, "released")
            g.state = fresh_segment(g.state)
        self.egress.withdraw(gid)
        g.backlog = []
        g.stream = StreamState()
        self.parked[gid] = g
        while len(self.parked) > self.settings.max_gyros:  # bounded: forget the oldest
            self.parked.pop(next(iter(self.parked)))

    def _take_over(self, gid: str) -> GyroBook:
        g = self.parked.pop(gid)
        g.state = fresh_segment(g.state)
        g.stream = StreamState()
        self.gyros[gid] = g
        g.fault("takeover", f"gyro {gid} taken over by {self.settings.node} "
                f"({self.gate.describe(gid)})")
        self.params.request(gid)
        return g

    def _bad_key(self, key: str) -> None:
        self._count_node("bad_key")
        if key not in self._logged_keys and len(self._logged_keys) < _LOGGED_KEYS:
            self._logged_keys.add(key)
            log.warning("chunk on %r: not gyro/<id>/signals of a served gyro id (counted as "
                        "bad_key; further chunks on this key are counted, not logged)", key)

    def _handle(self, item: _Item) -> None:
        gid = item.gyro_id
        if gid is None or not self._wanted(gid):
            self._bad_key(item.key)
            return
        if item.release_only:  # counted by the callback already
            if self.gate.ready() and not self.gate.serves(gid):
                self._release(gid)
            return
        if not self.gate.ready():
            self._count_node("not_served")
            return
        if not self.gate.serves(gid):
            self._count_node("not_served")
            self._release(gid)
            return
        g = self.gyros.get(gid)
        try:
            chunk = decode_signals(item.payload, item.attachment, key=item.key,
                                   max_count=self.max_count)
        except SignalDecodeError as err:
            if g is not None:
                g.fault(err.kind, str(err))
            else:  # no state for a gyro that never sent a valid chunk
                self._count_node(err.kind)
                if err.kind not in self._logged_kinds:
                    self._logged_kinds.add(err.kind)
                    log.warning("%s: %s (untracked gyro; further %s are counted on the node "
                                "status, not logged)", item.key, err, err.kind)
            return
        if not self._authenticated(item, chunk):  # before any stream state, query, allocation
            return
        if g is None:
            if gid in self.parked:
                g = self._take_over(gid)
            elif len(self.gyros) >= self.settings.max_gyros and not self._make_room(gid):
                self._count_node("gyro_limit")
                return
            else:
                sent = chunk.publish_time_unix_s
                g = self._first_chunk(gid, item.received_s if sent is None
                                      else min(item.received_s, sent))
        now = time.monotonic()
        g.last_chunk_s = now
        if g.stale_reported:
            g.stale_reported = False
            g.dirty = True
        stream, verdict = guard(g.stream, chunk, now, g.owner_epoch, self.settings.guard)
        if not verdict.accept:
            g.stream = stream  # only the candidate chain moved
            g.fault(verdict.kind or "out_of_order", verdict.message)
            if verdict.kind == "conflicting_sources":
                self.params.recheck(gid)  # is the owner epoch's answer still the only one?
            return
        if verdict.new_stream:
            self.params.recheck(gid)
            log.info("gyro %s: %s", gid, verdict.message)
            g.state = fresh_segment(g.state)
            g.state = replace(g.state, counters=g.state.counters.bump(restarts=1))
            g.backlog = []
            g.dirty = True
        t_chunk = chunk.publish_time_unix_s
        if t_chunk is None:
            zt = item.zenoh_time_s()
            t_chunk = zt if zt is not None else item.received_s
        if g.config is None:
            # a reply may have landed between the last drain and this chunk: apply it first
            self._drain_events()
        if g.config is None:
            # ask again: a query that got no reply is repeated after params_retry (the
            # resolver bounds it), not only when the gyro's liveliness token changes
            self.params.request(gid)
            if self.params.pending(gid) and len(g.backlog) < _BACKLOG:
                g.backlog.append((chunk, t_chunk))  # replayed when the parameters arrive
                g.stream = stream
            else:
                g.fault("no_params", f"chunk {chunk.seq} dropped: no device parameters")
            return
        self._step(g, chunk, t_chunk, stream)

    def _authenticated(self, item: _Item, chunk: SignalChunk) -> bool:
        """Whether ``chunk`` passes ``--keys`` (always without): its tag was verified in
        the callback (:meth:`_screened`), and here the replay window
        (:func:`~gyro_ident.protocol.auth.fresh`); refusals and unverified accepts are
        counted on the node status."""
        auth = self.settings.auth
        if auth is None:
            return True
        if not item.verified:  # allow-unsigned: accepted without verification, counted
            self._count_node("unsigned_accepted")
            return True
        gid, signed_ns = chunk.gyro_id, chunk.signed_ns or 0  # verified: version 3
        kind, why, newest = fresh(gid, signed_ns, auth, self._newest_ns.get(gid),
                                  time.time_ns())
        if kind is not None:
            self._count_node(kind)
            if kind not in self._logged_kinds:
                self._logged_kinds.add(kind)
                log.warning("%s (further %s are counted on the node status, not logged)",
                            why, kind)
            return False
        self._newest_ns[gid] = newest if newest is not None else signed_ns
        return True

    def _step(self, g: GyroBook, chunk: SignalChunk, t_chunk: float,
              stream: StreamState | None) -> None:
        accepted = g.state.counters.accepted
        estimates = step_chunk(g, chunk)
        if stream is not None and g.state.counters.accepted > accepted:
            g.stream = stream  # a chunk the pipeline rejected moves nothing
        if estimates:
            self.egress.publish_rates(g, estimates, t_chunk)

    def _evict(self, now: float) -> None:
        ttl = self.settings.gyro_ttl_s
        for gid in [gid for gid, g in self.early.items() if now - g.last_chunk_s > ttl]:
            del self.early[gid]  # configured, but no chunk came: forgotten
            self._left_at.pop(gid, None)
            self.params.forget(gid)
        for gid in [gid for gid, g in self.gyros.items() if now - g.last_chunk_s > ttl]:
            self._forget(gid, f"no chunk for {now - self.gyros[gid].last_chunk_s:.3g} s")

    def _forget(self, gid: str, why: str) -> None:
        """Evict a served gyro: its last status out, its publishers and queries gone."""
        g = self.gyros.pop(gid)
        self._put_status(g, "evicted")
        self.egress.withdraw(gid)
        self.params.forget(gid)
        self._count_node("evicted")
        log.info("gyro %s evicted: %s", gid, why)

    def _make_room(self, gid: str) -> bool:
        """Every slot is taken: evict an uncorroborated gyro for ``gid`` if ``gid`` is
        corroborated (:mod:`gyro_ident.nodes.admission`); whether a slot is free now."""
        self._drain_events()  # a token that just arrived counts
        corroborated = itertools.chain(self.vouchers, self._newest_ns)
        if gid not in self.vouchers and gid not in self._newest_ns:
            return False
        victim = displaced({g: b.last_chunk_s for g, b in self.gyros.items()}, corroborated)
        if victim is None:
            return False
        self._forget(victim, f"its slot went to corroborated gyro {gid}")
        return True

    # ------------------------------------------------------------------ status
    def _state(self, g: GyroBook, now: float) -> str:
        if g.config is None:
            return "waiting_params"
        if now - g.last_chunk_s > self.settings.stale_after_s:
            return "stale"
        return "running" if g.state.segment is not None else "idle"

    def _put_status(self, g: GyroBook, state: str | None = None) -> None:
        now = time.monotonic()
        self.egress.publish_status(g.gyro_id, self.schedule.message(
            g, state or self._state(g, now)))
        self.schedule.sent(g, now)

    def _merge_callback_faults(self) -> None:
        if not self._cb_faults:
            return
        with self._lock:
            counts, self._cb_faults = self._cb_faults, {}
        for (gid, kind), n in counts.items():
            g = None if gid is None else self.gyros.get(gid)
            if g is not None:
                g.fault(kind, f"{n} chunk(s) dropped: " + (
                    f"queue full for {self.settings.overflow_wait_s:g} s" if kind == "overflow"
                    else f"payload above {self.max_payload} bytes"), n)
            else:
                self._count_node(kind, n)

    def _statuses(self) -> None:
        """Publish the statuses that are due or whose fault counts changed."""
        self._merge_callback_faults()
        now = time.monotonic()
        for g in self.schedule.due(self.gyros.values(), now):
            state = self._state(g, now)
            if state == "stale":
                if g.stale_reported and not g.dirty:
                    g.next_status = now + self.settings.status_period_s
                    continue  # reported once; quiet until it revives or is evicted
                g.stale_reported = True
            self._put_status(g, state)
        if now >= self._next_node_status:
            self._put_node_status("running")

    def _put_node_status(self, state: str) -> None:
        faults = dict(self.node_faults)
        for kind, n in self.gate.refusals().items():
            faults[kind] = faults.get(kind, 0) + n
        self.egress.publish_node_status(self.schedule.node_message(
            state, len(self.gyros), len(self.parked), faults))
        self._next_node_status = time.monotonic() + self.settings.status_period_s

    # ------------------------------------------------------------------ main loop
    def _warm_up(self) -> None:
        """Compile the estimator kernels before subscribing (first chunks not held)."""
        cfg = self.params.initial_config() or self.params.config(preset("SET5"))
        took = warm_up(cfg)
        log.info("estimator kernels ready in %.2f s", took)

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; then a final status per gyro, undeclare, close."""
        try:
            self._warm_up()
            self._declare()
            gc.collect()
            gc.freeze()  # the long-lived objects: no full collection walks them again
            self.schedule.restart()
            while not stop.is_set():
                self._drain_events()
                item = self.fifo.get(0.05)
                if item is not None:
                    self._handle(item)
                now = time.monotonic()
                if now >= self._next_check:  # bounded cost per chunk
                    self._next_check = now + 0.02
                    self._statuses()
                    self._evict(now)
            log.info("stopping: final statuses")
            self.fifo.close()  # wakes callbacks waiting for room: undeclare is prompt
            self._merge_callback_faults()
            now = time.monotonic()
            for g in self.gyros.values():  # the active ones: bounded work under a flood
                if now - g.last_chunk_s <= self.settings.stale_after_s or g.published:
                    self._put_status(g, "stopped")
            self._put_node_status("stopped")
        finally:
            self.fifo.close()
            log.info("undeclaring")
            self._undeclare()
            self.gate.close()
            time.sleep(0.05)
            log.info("closing the session")
            self.session.close()
            log.info("session closed")
