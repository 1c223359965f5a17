"""Per-gyro bookkeeping of the estimator node: one pipeline step and its fault counts.

:class:`GyroBook` holds what the node keeps about one gyro beside the pure pipeline
state (:class:`~gyro_ident.estimator.pipeline.GyroEstimatorState`): its estimator
configuration, the faults the node itself counts (decode kinds, ``overflow``,
``no_params`` …), the chunks waiting for parameters, the status schedule marks. Its
fields are written by its own methods only (the registry, the parameters resolution,
the status schedule and the egress call them), so each change of a book has one owner.
:func:`step_chunk` runs one chunk through the pipeline and records what changed; it
never raises.

``faults()`` merges the pipeline's :class:`~gyro_ident.estimator.pipeline.FaultCounters`
with the node's own counts; ``gaps`` is reported as ``gap`` and ``rate_changes`` as
``rate_change`` as well (:data:`ALIASES`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, cast

from gyro_ident.estimator.pipeline import (
    Estimate,
    EstimatorConfig,
    FaultCounters,
    GyroEstimatorState,
    initial_state,
    step,
)
from gyro_ident.protocol.stream import StreamState, Verdict
from gyro_ident.protocol.wire import SignalChunk

__all__ = ["ALIASES", "NOT_FAULTS", "GyroBook", "chunk_bytes", "fresh_segment", "step_chunk",
           "take_verdict"]

log = logging.getLogger("gyro_ident.nodes.estimator")

#: Pipeline counters reported under the shared stream-fault names as well.
ALIASES = {"gaps": "gap", "rate_changes": "rate_change"}
#: Pipeline counters that are not faults (reported in their own status fields).
NOT_FAULTS = ("received", "accepted", "estimates", "samples")
#: Gyros whose first fault of a kind is logged; beyond, the kind is counted only.
_LOG_GYROS_PER_KIND = 20


def chunk_bytes(chunk: SignalChunk) -> int:
    """The bytes a decoded chunk's samples hold (drive and sense)."""
    return int(chunk.drive.nbytes + chunk.sense.nbytes)


@dataclass
class GyroBook:
    """Node-side bookkeeping of one gyro (the pipeline state lives in ``state``)."""

    gyro_id: str
    state: GyroEstimatorState
    config: EstimatorConfig | None = None
    node_faults: dict[str, int] = field(default_factory=dict)
    logged: set[str] = field(default_factory=set)
    last_fault: str | None = None
    params_error: str | None = None
    backlog: list[tuple[SignalChunk, float]] = field(default_factory=list)
    #: Sample bytes of the chunks in ``backlog``.
    backlog_bytes: int = 0
    published: int = 0
    dirty: bool = True  # a fault count changed since the last status
    next_status: float = 0.0
    #: Stream guard state (:mod:`gyro_ident.protocol.stream`).
    stream: StreamState = field(default_factory=StreamState)
    #: The pipeline state before the stream's last forward jump, while the guard can still
    #: refute that jump (``stream.pre_gap``).
    pre_gap_state: GyroEstimatorState | None = None
    #: Stream epoch of the gyro's liveliness owner (from its params reply), if known.
    owner_epoch: int | None = None
    #: Monotonic time of the last chunk that decoded (staleness, eviction).
    last_chunk_s: float = 0.0
    #: A ``stale`` status went out since the last chunk.
    stale_reported: bool = False
    #: kind -> gyros that logged it; the node shares one mapping between its gyros.
    log_budget: dict[str, int] = field(default_factory=dict)

    def faults(self) -> dict[str, int]:
        """Count per fault kind: the pipeline's and the node's, merged."""
        data = self.state.counters.model_dump()
        out = {k: v for k, v in data.items() if k not in NOT_FAULTS}
        for src, alias in ALIASES.items():
            out[alias] = data[src]
        for k, v in self.node_faults.items():
            out[k] = out.get(k, 0) + v
        return out

    def heard(self, now: float) -> None:
        """A chunk of this gyro decoded at monotonic time ``now`` (a stale one revives)."""
        self.last_chunk_s = now
        if self.stale_reported:
            self.stale_reported = False
            self.dirty = True

    def moved(self, stream: StreamState) -> None:
        """The stream guard's state after this gyro's latest chunk."""
        self.stream = stream

    def new_segment(self, restarts: int = 0, drop_backlog: bool = False,
                    reset_stream: bool = False) -> None:
        """End the pipeline's segment (the next chunk starts a new one), counting
        ``restarts``; optionally drop the chunks waiting for parameters (each counted as
        ``no_params``) and the stream guard's state."""
        self.state = fresh_segment(self.state)
        if restarts:
            self.state = replace(self.state, counters=self.state.counters.bump(
                restarts=restarts))
            self.dirty = True
        if drop_backlog and self.backlog:
            self.fault("no_params", f"{len(self.backlog)} chunks waiting for parameters "
                       "dropped: the stream they belong to ended", n=len(self.backlog))
            self.backlog, self.backlog_bytes = [], 0
        if reset_stream:
            self.stream = StreamState()

    def state_before_jump(self, action: Literal["keep", "forget", "revert"]) -> None:
        """The pipeline state kept for a refuted jump (``stream.pre_gap``): ``keep`` the
        state of now (the chunk about to be stepped jumps ahead of the stream),
        ``forget`` the one kept, or ``revert`` to it, keeping the counters and logs (what
        the jumped chunks did stays counted); a revert without one kept (the jump waited
        for parameters) starts a new segment instead."""
        snap, self.pre_gap_state = self.pre_gap_state, (self.state if action == "keep"
                                                        else None)
        if action != "revert":
            return
        if snap is None:
            self.new_segment(restarts=1, drop_backlog=True)
            return
        self.state = replace(snap, counters=self.state.counters, logged=self.state.logged)
        self.dirty = True

    def hold(self, chunk: SignalChunk, t_chunk: float, stream: StreamState) -> None:
        """Keep ``chunk`` (published at ``t_chunk``) until the parameters arrive."""
        self.backlog.append((chunk, t_chunk))
        self.backlog_bytes += chunk_bytes(chunk)
        self.stream = stream

    def take_backlog(self) -> list[tuple[SignalChunk, float]]:
        """The chunks held for parameters, removed from the book."""
        backlog, self.backlog, self.backlog_bytes = self.backlog, [], 0
        return backlog

    def configure(self, config: EstimatorConfig | None, owner_epoch: int | None) -> None:
        """The gyro's configuration (None: none yet) and its liveliness owner's epoch."""
        self.config = config
        self.owner_epoch = owner_epoch

    def lose_owner(self) -> None:
        """The liveliness owner went away (or its answer is contradicted)."""
        self.owner_epoch = None

    def own_faults(self, log_budget: dict[str, int]) -> None:
        """From now on this gyro's faults count and log as its own (a book made ahead of
        any chunk kept the failures of its queries quiet)."""
        self.node_faults, self.logged, self.log_budget = {}, set(), log_budget
        self.last_fault, self.dirty = None, True

    def sent_estimates(self, estimates: int) -> None:
        """``estimates`` rate estimates of this gyro went out."""
        self.published += estimates

    def status_sent(self, next_status: float) -> None:
        """A status went out; the next is due at ``next_status`` (monotonic)."""
        self.dirty = False
        self.next_status = next_status

    def status_held(self, next_status: float) -> None:
        """A due status was held back (stale, reported once); look again at
        ``next_status``."""
        self.next_status = next_status

    def stale_noted(self) -> None:
        """A ``stale`` status is going out."""
        self.stale_reported = True

    def fault(self, kind: str, message: str, n: int = 1) -> None:
        """Count ``n`` faults of ``kind``; log the first of each kind."""
        self.node_faults[kind] = self.node_faults.get(kind, 0) + n
        self.last_fault = message
        self.dirty = True
        if kind not in self.logged:
            self.logged.add(kind)
            seen = self.log_budget.get(kind, 0)
            self.log_budget[kind] = seen + 1
            if seen < _LOG_GYROS_PER_KIND:
                log.warning("gyro %s: %s (further %s are counted, not logged)", self.gyro_id,
                            message, kind)
            elif seen == _LOG_GYROS_PER_KIND:
                log.warning("%s on more than %d gyros: further gyros' %s are counted on "
                            "their status, not logged", kind, _LOG_GYROS_PER_KIND, kind)


def _fault_signature(c: FaultCounters) -> tuple[int, ...]:
    """Every counter that appears in ``faults`` (changes trigger a status)."""
    return (c.received - c.accepted, c.gaps, c.missing, c.time_jumps, c.rate_changes,
            c.restarts, c.resets, c.kalman_jumps)


def fresh_segment(state: GyroEstimatorState, resets: int = 0) -> GyroEstimatorState:
    """A new pipeline state for the same gyro, carrying the old counters and log marks.

    Used after a failure of the core (``resets=1``), on a takeover and on a new stream
    epoch: the next chunk starts a new segment, no estimate spans the break.
    """
    counters = state.counters.bump(resets=resets) if resets else state.counters
    return replace(initial_state(state.gyro_id), counters=counters, logged=state.logged)


def take_verdict(g: GyroBook, verdict: Verdict, stream: StreamState) -> bool:
    """What the stream guard's accepting ``verdict`` on a chunk (``stream`` the guard's
    state after it) does to the book ``g`` before the chunk is stepped or waits for
    parameters: a ``revert`` counts its fault and restores the state kept before the
    refuted jump; a ``new_stream`` starts a new segment (a restart, the chunks waiting for
    parameters dropped); the kept state is forgotten where the chunk jumps again or no
    jump is pending (:meth:`GyroBook.state_before_jump`; a jumping chunk that is stepped
    then keeps the state of just before it, ``state_before_jump("keep")``).

    Returns
    -------
    bool
        Whether a new stream took over (the node asks for the parameters again).
    """
    if verdict.revert:  # the chunk continues the stream a forged jump interrupted
        g.fault(verdict.kind or "conflicting_sources", verdict.message)
        g.state_before_jump("revert")
    elif verdict.new_stream:
        g.new_segment(restarts=1, drop_backlog=True)
    if verdict.snapshot or stream.pre_gap is None:
        g.state_before_jump("forget")
    return verdict.new_stream and not verdict.revert


def step_chunk(g: GyroBook, chunk: SignalChunk) -> Sequence[Estimate]:
    """Run ``chunk`` through ``g``'s pipeline (``g.config`` must be set); never raises."""
    assert g.config is not None
    before = g.state.counters
    try:
        g.state, estimates = step(g.state, cast(Any, chunk), g.config)
    except Exception as err:  # the core promises not to raise; keep serving anyway
        g.state = replace(fresh_segment(g.state, resets=1), last_seq=g.state.last_seq,
                          recent=g.state.recent)
        g.fault("internal_error", f"estimator failed on seq {chunk.seq}: {err!r}")
        return []
    after = g.state.counters
    if _fault_signature(after) != _fault_signature(before):
        g.dirty = True
        if after.rejected != before.rejected or after.resets != before.resets:
            g.last_fault = f"seq {chunk.seq}: stream fault (see faults)"
    return estimates
