"""The ``gyro-estimator`` node loop: receive → decode → step → encode → publish.

One process serves every gyro whose chunks arrive on ``gyro/*/signals`` (or the ids of
``--gyro-id``; a fleet member subscribes to each gyro it serves instead,
:mod:`~gyro_ident.nodes.subscriptions`), each with its own
:class:`~gyro_ident.estimator.pipeline.GyroEstimatorState`.

==========================  ==========================================================
key                         what
==========================  ==========================================================
``gyro/<id>/signals``       subscribed: binary signal chunks (:mod:`gyro_ident.protocol.wire`)
``gyro/<id>/rates``         JSON :class:`~gyro_ident.protocol.messages.RateBatch`: the
                            estimates of one chunk; attachment
                            :data:`~gyro_ident.protocol.rates.RATE_ATTACHMENT` (latency)
``gyro/<id>/rate``          with ``--per-estimate-rate``: each estimate alone, a
                            :class:`~gyro_ident.protocol.messages.RateMessage`
``gyro/<id>/status``        JSON :class:`~gyro_ident.protocol.messages.EstimatorStatus`
                            (:mod:`gyro_ident.nodes.status_schedule`)
``gyro/<id>/rate/last``     queryable (one on ``gyro/*/rate/last``): latest RateMessage
``gyro/<id>/params``        queried (bounded) when no ``--params`` is given
                            (:mod:`gyro_ident.nodes.params_resolution`)
``gyro/estimator/<node>/    JSON :class:`~gyro_ident.protocol.messages.EstimatorNodeStatus`:
status``                    refusals that belong to no gyro (``bad_key``, …)
==========================  ==========================================================

The jobs are split: :mod:`~gyro_ident.nodes.intake` (the Zenoh callback: what is
copied into the queue), :mod:`~gyro_ident.nodes.registry` (which gyros have state, and
how one enters and leaves), :mod:`~gyro_ident.nodes.params_resolution` (device
parameters), :mod:`~gyro_ident.nodes.stepping` (one pipeline step and the per-gyro fault
counts), :mod:`~gyro_ident.nodes.egress` (rate conversion, publishing, ``rate/last``),
:mod:`~gyro_ident.nodes.status_schedule` (status messages). This module holds the loop
that ties them together, the liveliness callback, and the :class:`GyroGate` hook through
which a fleet member (:mod:`gyro_ident.nodes.fleet`) says which gyros it serves.

Threads. The Zenoh callback (:class:`~gyro_ident.nodes.intake.Intake`) only judges and
copies the payload and attachment into a :class:`~gyro_ident.nodes.ingress.FairQueue`
(bounded in chunks and bytes, deficit round robin in bytes over the gyros). All decoding
and numerical work runs in the thread that called :meth:`EstimatorNode.run`. When the
queue has no room the callback waits up to ``overflow_wait_s`` (back-pressure: a BLOCK
publisher, a simulator running as fast as possible, slows down), and only then drops
the chunk and counts it as ``overflow``. A simulator's liveliness token starts its
parameters query at once, in the liveliness callback, and a model that arrives before
the gyro's first chunk is kept for it (``early``, bounded by ``max_gyros``, forgotten
after ``gyro_ttl_s``): a worker held up by other gyros does not ask only after a fast
simulator has published everything and left.

Per chunk, in the worker: key → gate → decode (limits enforced) → replay window under
``--keys`` → per-gyro state (created only now, at most ``max_gyros``; beyond, a
corroborated gyro displaces an uncorroborated one: :mod:`gyro_ident.nodes.registry`,
counted as ``evicted``; any other is refused: ``gyro_limit``) → stream guard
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
objects that exist are moved out of the garbage collector's view (``gc.freeze``): they
live as long as the process, and full collections do not walk them
(docs/README-estimator.md, "Latency").
"""

from __future__ import annotations

import gc
import logging
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import zenoh

from gyro_ident.estimator.warmup import warm_up
from gyro_ident.nodes.backlog import BacklogBudget
from gyro_ident.nodes.egress import Egress
from gyro_ident.nodes.ingress import FairQueue
from gyro_ident.nodes.intake import Intake, Item, NodeRefusals
from gyro_ident.nodes.params_resolution import ParamsEvent, ParamsResolver
from gyro_ident.nodes.registry import GyroRegistry
from gyro_ident.nodes.session import close_session
from gyro_ident.nodes.status_schedule import StatusPublisher, StatusSchedule
from gyro_ident.nodes.stepping import GyroBook, chunk_bytes, step_chunk, take_verdict
from gyro_ident.nodes.subscriptions import SignalSubscriptions, wanted_gyros
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.auth import AuthPolicy, expired, judge_decoded
from gyro_ident.protocol.keys import (
    GYRO_ALIVE_PATTERN,
    RATE_LAST_PATTERN,
    SIGNALS_PATTERN,
    alive_key,
    gyro_from_alive_key,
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
    per_estimate_rate
        Also publish every estimate on ``gyro/<id>/rate`` (:mod:`gyro_ident.nodes.egress`).
    subscribe_owned
        Subscribe to ``gyro/<id>/signals`` of each gyro the gate serves instead of
        ``gyro/*/signals`` (:mod:`gyro_ident.nodes.subscriptions`; a fleet member's
        default).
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
    per_estimate_rate: bool = False
    subscribe_owned: bool = False

    def wants(self, gyro_id: str) -> bool:
        """Whether ``gyro_id`` is one of ``gyro_ids`` (every id when None)."""
        return not self.gyro_ids or gyro_id in self.gyro_ids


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

    def generation(self) -> int:
        """Changes whenever :meth:`serves` may answer differently for some gyro."""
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

    def generation(self) -> int:
        """Never changes."""
        return 0

    def refusals(self) -> Mapping[str, int]:
        """Nothing is refused."""
        return {}

    def close(self) -> None:
        """Nothing to release."""


def count_internal_error(g: GyroBook | None, refusals: NodeRefusals, key: str,
                         err: Exception) -> None:
    """An exception (a bug) while the node handled one chunk on ``key``: counted as
    ``internal_error`` on the gyro's status (``g``; the node's when it has no book),
    logged with its traceback the first time; the chunk is dropped, the node serves on."""
    why = f"{key}: handling a chunk failed: {err!r}"
    refusals.log_exception_once(why)
    if g is not None:
        g.fault("internal_error", why)
    else:
        refusals.count("internal_error")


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
        self.fifo: FairQueue[Item] = FairQueue(settings.queue_size, settings.queue_bytes)
        #: Newest signing time accepted per keyed gyro (auth.fresh's replay window).
        self._newest_ns: dict[str, int] = {}
        self.refusals = NodeRefusals()
        self.params = ParamsResolver(session, settings.config, settings.params,
                                     settings.params_timeout_s, settings.params_retry_s,
                                     self._may_ask, settings.auth,
                                     signs=self._newest_ns.__contains__)
        self.registry = GyroRegistry(settings.max_gyros, settings.gyro_ttl_s,
                                     self.params.initial_config, self._newest_ns)
        cfg_max = int(settings.config.get("max_chunk_samples", MAX_CHUNK_SAMPLES))
        self.max_count = min(MAX_CHUNK_SAMPLES, cfg_max)
        gate_ = self.gate
        self.intake = Intake(
            self.fifo, max_payload_bytes(self.max_count), settings.overflow_wait_s,
            settings.auth, lambda gid: gate_.ready() and gate_.serves(gid),
            lambda gid: gate_.ready() and settings.wants(gid), self.registry.parked)
        #: the bytes the chunks waiting for parameters may hold
        self.backlog = BacklogBudget(settings.queue_bytes, self.registry.held)
        #: (gyro id, token present, Unix time of the event) from the liveliness callback
        self._alive: queue.SimpleQueue[tuple[str, bool, float]] = queue.SimpleQueue()
        self.egress = Egress(session, None if settings.auth is None else settings.auth.keys,
                             settings.fleet_key, settings.per_estimate_rate)
        self.statuses = StatusPublisher(
            StatusSchedule(settings.node, settings.status_period_s), self.egress,
            self.registry, settings.stale_after_s,
            lambda: (self.refusals.counts, self.gate.refusals()))
        self._declared: list[Any] = []
        self.subscriptions = (SignalSubscriptions(session, self.intake.on_sample,
                                                  settings.max_gyros)
                              if settings.subscribe_owned else None)

    # ------------------------------------------------------------------ Zenoh side
    def _may_ask(self, gid: str) -> bool:
        auth = self.settings.auth
        keyed = auth is None or not auth.require or auth.keys.get(gid) is not None
        return (keyed and self.settings.wants(gid) and self.gate.ready()
                and self.gate.serves(gid))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A simulator's liveliness token appeared or went away (worker applies it). A new
        gyro's parameters are asked here at once, not when the worker gets to the event:
        a worker busy for a while (another gyro's chunks) must not ask only after a fast
        simulator has published everything and left (its reply is kept, :meth:`_on_params`)."""
        key = str(sample.key_expr)
        gid = gyro_from_alive_key(key)
        if gid is None:  # a token on gyro/g1/** would otherwise withdraw g1's own
            self.intake.refuse_key(key, "liveliness token")
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if alive and self.registry.room_ahead(gid):
            self.params.refresh(gid)  # a token (re)declared: a new owner, maybe
        self._alive.put((gid, alive, time.time()))

    def _declare(self) -> None:
        s = self.session
        ids = self.settings.gyro_ids
        keys = [signals_key(g) for g in ids] if ids else [SIGNALS_PATTERN]
        if self.subscriptions is not None:
            keys = []  # per gyro served (_housekeeping)
        last = [rate_last_key(g) for g in ids] if ids else [RATE_LAST_PATTERN]
        self._declared = [s.declare_subscriber(k, self.intake.on_sample) for k in keys]
        self._declared += [s.declare_queryable(k, self.egress.on_query) for k in last]
        if self.settings.params is None or self.subscriptions is not None:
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
        if self.subscriptions is not None:
            self.subscriptions.close()
        self.egress.close()
        self.gate.close()
        time.sleep(0.05)  # the undeclarations reach the links before the close

    # ------------------------------------------------------------------ events
    def _on_params(self, ev: ParamsEvent) -> None:
        """Apply a params event in the worker thread: to a served or parked gyro, else
        kept for the gyro's first chunk (asked on its liveliness token), however late the
        worker gets to it; a query that brought none is forgotten (the first chunk asks
        again)."""
        reg, gid = self.registry, ev.gyro_id
        g = reg.held(gid)
        if g is not None:
            if self.params.apply(ev, g) and gid in reg.gyros:
                for chunk, t_chunk in g.take_backlog():
                    self._step(g, chunk, t_chunk, None)
            return
        g = reg.early.get(gid)
        if g is None and self._may_ask(gid):
            g = reg.early_book(gid, time.monotonic())
        if g is None:
            if ev.done:
                self.params.forget(gid)
            return
        first = g.config is None
        self.params.apply(ev, g)
        if ev.done and g.config is None:
            reg.drop_early(gid)
            self.params.forget(gid)
        elif first and g.config is not None:
            reg.configured_early(g)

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
            action = self.registry.alive(gid, alive, t_event)
            if action == "refresh":
                self.params.refresh(gid)
            elif action == "request":
                self.params.request(gid)  # ask ahead of the first chunk

    # ------------------------------------------------------------------ per gyro
    def _release(self, gid: str) -> None:
        """Stop serving ``gid`` (the gate gives it to another node)."""
        if gid in self.registry.parked:
            return
        g = self.registry.gyros.get(gid)
        if g is not None:
            log.info("gyro %s released to %s", gid, self.gate.describe(gid))
            self.statuses.put(g, "released")
        self.registry.park(gid)
        self.egress.withdraw(gid)

    def _retire(self, g: GyroBook, why: str) -> None:
        """A served gyro evicted: its last status out, its publishers and queries gone,
        and its newest signing time once the replay window has passed it (its simulator
        may come back unsigned under ``--allow-unsigned``, or with its clock set back)."""
        auth = self.settings.auth
        newest = self._newest_ns.get(g.gyro_id)
        if auth is not None and newest is not None and expired(
                newest, time.time_ns(), auth.replay_window_s):
            del self._newest_ns[g.gyro_id]
        self.statuses.put(g, "evicted")
        self.egress.withdraw(g.gyro_id)
        self.params.forget(g.gyro_id)
        self.refusals.count("evicted")
        log.info("gyro %s evicted: %s", g.gyro_id, why)

    def _admit(self, gid: str, item: Item, chunk: SignalChunk) -> GyroBook | None:
        """The book of a gyro's first chunk here (:meth:`GyroRegistry.admit`), or None
        when every slot is taken (``gyro_limit``)."""
        reg = self.registry
        if gid not in reg.parked and reg.full():
            self._drain_events()  # a token that just arrived counts
        sent = chunk.publish_time_unix_s
        # the earlier of its publish time and its arrival: the liveliness DELETE of a
        # simulator that published and left may overtake its last chunks
        ad = reg.admit(gid, item.received_s if sent is None else min(item.received_s, sent),
                       time.monotonic())
        if ad.book is None:
            self.refusals.count("gyro_limit")
            return None
        if ad.evicted is not None:
            self._retire(ad.evicted, f"its slot went to corroborated gyro {gid}")
        if ad.taken_over:
            ad.book.fault("takeover", f"gyro {gid} taken over by {self.settings.node} "
                          f"({self.gate.describe(gid)})")
            self.params.request(gid)
            return ad.book
        if ad.early_model_dropped:
            self.params.forget(gid)
        # a model asked ahead is asked again: a second answer (a rogue that answered
        # first) shows up as a conflict
        self.params.recheck(gid)
        return ad.book

    def _decode(self, item: Item, g: GyroBook | None) -> SignalChunk | None:
        """The item's chunk, or None (a decode fault, counted; or refused by ``--keys``:
        its tag was verified in the callback, here the replay window and the unsigned
        chunks of a gyro that signs (:func:`~gyro_ident.protocol.auth.judge_decoded`)).
        A verified chunk's publish time is its signing time, which its tag covers (the
        attachment's is not)."""
        try:
            chunk = decode_signals(item.payload, item.attachment, key=item.key,
                                   max_count=self.max_count)
        except SignalDecodeError as err:
            if g is not None:
                g.fault(err.kind, str(err))
            else:  # no state for a gyro that never sent a valid chunk
                self.refusals.refuse(err.kind, f"{item.key}: {err} (untracked gyro)")
            return None
        auth = self.settings.auth
        if auth is None:
            return chunk
        gid = chunk.gyro_id
        # judged at its arrival, not after its wait in the queue (a fast publisher's
        # backlog is no replay)
        kind, why, newest = judge_decoded(gid, chunk.signed_ns, item.verified, auth,
                                          self._newest_ns.get(gid),
                                          int(item.received_s * 1e9))
        if kind is not None:
            self.refusals.refuse(kind, why)
            return None
        if not item.verified:  # allow-unsigned: accepted without verification, counted
            self.refusals.count("unsigned_accepted")
            return chunk
        signed_ns = chunk.signed_ns or 0
        self._newest_ns[gid] = newest if newest is not None else signed_ns
        # the attachment's publish time is not under the tag: the signing time is
        return replace(chunk, publish_time_unix_s=signed_ns / 1e9)

    def _handle(self, item: Item) -> None:
        gid = item.gyro_id
        if gid is None or not self.settings.wants(gid):
            self.refusals.bad_key(item.key)
            return
        if item.release_only:  # counted by the callback already
            if self.gate.ready() and not self.gate.serves(gid):
                self._release(gid)
            return
        if not (self.gate.ready() and self.gate.serves(gid)):
            self.refusals.count("not_served")
            if self.gate.ready():
                self._release(gid)
            return
        g = self.registry.gyros.get(gid)
        chunk = self._decode(item, g)  # before any stream state, query, allocation
        if chunk is None:
            return
        if g is None:
            g = self._admit(gid, item, chunk)
            if g is None:
                return
        now = time.monotonic()
        g.heard(now)
        stream, verdict = guard(g.stream, chunk, now, g.owner_epoch, self.settings.guard)
        if not verdict.accept:
            g.moved(stream)  # only the candidate chain moved
            g.fault(verdict.kind or "out_of_order", verdict.message)
            if verdict.kind == "conflicting_sources":
                self.params.recheck(gid)  # is the owner epoch's answer still the only one?
            return
        if take_verdict(g, verdict, stream):  # a new stream took over
            self.params.recheck(gid)
            log.info("gyro %s: %s", gid, verdict.message)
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
            if not self.params.pending(gid):
                g.fault("no_params", f"chunk {chunk.seq} dropped: no device parameters")
            elif not self.backlog.room(g, chunk_bytes(chunk)):
                g.fault("no_params", f"chunk {chunk.seq} dropped: no device parameters "
                        "yet and the chunks waiting for them fill their share of memory")
            else:
                g.hold(chunk, t_chunk, stream)  # replayed when the parameters arrive
            return
        if verdict.snapshot:
            g.state_before_jump("keep")  # the jumped chunk is stepped now
        self._step(g, chunk, t_chunk, stream)

    def _step(self, g: GyroBook, chunk: SignalChunk, t_chunk: float,
              stream: StreamState | None) -> None:
        accepted = g.state.counters.accepted
        estimates = step_chunk(g, chunk)
        if stream is not None and g.state.counters.accepted > accepted:
            g.moved(stream)  # a chunk the pipeline rejected moves nothing
        if estimates:
            self.egress.publish_rates(g, estimates, t_chunk)

    def _housekeeping(self) -> None:
        """Statuses due, the callback's refusal counts merged, expired gyros evicted."""
        self.intake.merge_counts(self.registry.gyros, self.refusals)
        self.statuses.due()
        gone = self.registry.expire(time.monotonic())
        for gid in gone.early:  # configured, but no chunk came: forgotten
            self.params.forget(gid)
        for g, quiet_s in gone.served:
            self._retire(g, f"no chunk for {quiet_s:.3g} s")
        subs, reg, gate = self.subscriptions, self.registry, self.gate
        ready = gate.ready()
        flooded = reg.vouchers.ignored > 0  # tokens beyond the bound: subscribe to all
        if subs is not None and subs.due((ready, gate.generation(), reg.vouchers.version,
                                          flooded, frozenset(reg.gyros))):
            wants = self.settings.wants
            for gid in subs.sync(wanted_gyros(
                    reg.vouchers, reg.gyros, lambda g: ready and gate.serves(g) and wants(g)),
                    flooded):
                if ready and gid in reg.gyros:
                    self._release(gid)  # the gate gave it to another node
            for gid in reg.vouchers if ready else ():  # another node's: a later one here
                if not (gate.serves(gid) or gid in reg.parked):  # is a take-over
                    reg.park(gid)

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; then a final status per gyro, undeclare, close."""
        try:
            cfg = self.params.initial_config() or self.params.config(preset("SET5"))
            log.info("estimator kernels ready in %.2f s", warm_up(cfg))  # before declaring
            self._declare()
            gc.collect()
            gc.freeze()  # the long-lived objects: no full collection walks them again
            self.statuses.schedule.restart()
            next_check = 0.0
            while not stop.is_set():
                self._drain_events()
                item = self.fifo.get(0.05)
                if item is not None:
                    try:
                        self._handle(item)
                    except Exception as err:  # a bug: counted, logged once, never fatal
                        count_internal_error(self.registry.gyros.get(item.gyro_id or ""),
                                             self.refusals, item.key, err)
                now = time.monotonic()
                if now >= next_check:  # bounded cost per chunk
                    next_check = now + 0.02
                    self._housekeeping()
            log.info("stopping: final statuses")
            self.fifo.close()  # wakes callbacks waiting for room: undeclare is prompt
            self.intake.merge_counts(self.registry.gyros, self.refusals)
            self.statuses.final()
        finally:
            self.fifo.close()
            log.info("undeclaring, closing the session")
            if close_session(self.session, before=self._undeclare):
                log.info("session closed")
