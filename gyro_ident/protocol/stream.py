"""Stream guard: which signal chunks of one gyro id belong to the stream being estimated.

Pure (no Zenoh), explicit state in and out: ``state, verdict = guard(state, chunk,
now_s, owner_epoch, config)``. The estimator node calls it on every decoded chunk
*before* the estimator pipeline. Only an accepted chunk moves the current chain, and
the node keeps the state of an accepted chunk only when the pipeline accepted it too,
so a rejected chunk never moves the stream state (a refused chunk may start or extend
a candidate chain, below).

A *chain* is a run of chunks that continue each other: same ``stream_epoch`` (wire v2;
None for version 1), ``seq`` one more than the last or a *plausible* jump. A forward jump
of Δ = seq − next_seq > 0 chunks is plausible when the time base allows it: the chunk
starts at least Δ·dt and at most Δ·``MAX_CHUNK_SAMPLES``·dt after the expected t0 (each
missing chunk held between 1 and the maximum number of samples), in the same time unit.

A chunk that does not continue the current chain (an implausible jump, a lower or equal
seq, another epoch) is not believed on its own. It starts or continues a *candidate*
chain, which replaces the current one only when

* the current chain has been silent for at least ``silence_s`` (no chunk of it for
  ``silence_s`` of the caller's clock), and
* the candidate is corroborated: ``corroborate`` consecutive chunks, or a single one when
  it carries a new ``stream_epoch`` (a restarted publisher or a replay of a v2 recording);

or at once when the gyro's owner epoch (from the liveliness owner's params reply) is
known, the candidate carries it and the current chain does not (an epoch can be copied:
chunks carrying the owner's epoch that do not continue its chain get no shortcut).
While the current chain is alive a second source on the same gyro id is refused as
``conflicting_sources`` (never mixed in); a chunk of an epoch other than the known
owner's is always ``conflicting_sources``.

A forward jump is believed at once (a publisher's lost chunks must not stall the gyro),
but a jump of ``refute_jump`` chunks or more not for good: the chain before it is kept as
``pre_gap`` for ``silence_s``. A chunk that continues that chain exactly (the next seq,
same epoch, within ``silence_s`` of its last chunk) shows that nothing was lost and the
jump came from someone else: the guard *reverts* (``revert``: the caller restores its
pipeline state of before the jump and counts the jump as ``conflicting_sources``). The
real stream thus loses none of its chunks to a forged jump; a forger repeating the jump
gets each of its chunks estimated once and reverted at the next real chunk. A smaller
jump is not refuted: a chunk that arrives after its successor is ``out_of_order``, and
the real stream catches up with a forged small jump within ``refute_jump`` chunks.

Nothing a forger sends can hold the gyro once it stops: its chain, current or candidate,
is silent ``silence_s`` after its last chunk, and by then the real stream's chunks form a
candidate that takes over at its next corroborated chunk (whenever that candidate began).

Refusal kinds (counted by the node): ``duplicate`` (seq equal to the last one),
``out_of_order`` (lower seq), ``implausible_seq`` (a jump the time base does not allow),
``conflicting_sources``. Acceptance events: ``stream_switch`` (a candidate took over; the
pipeline starts afresh, ``new_stream``), ``conflicting_sources`` with ``revert`` (the
chunk continues the chain before a jump, which is refuted).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, Protocol

from gyro_ident.protocol.wire import MAX_CHUNK_SAMPLES

__all__ = [
    "GUARD_FAULT_KINDS",
    "Chain",
    "ChunkHeader",
    "GuardConfig",
    "StreamState",
    "Verdict",
    "guard",
]

#: Every kind :func:`guard` refuses a chunk for (its acceptance event ``stream_switch``
#: is counted by the node as a restart).
GUARD_FAULT_KINDS: tuple[str, ...] = (
    "duplicate", "out_of_order", "implausible_seq", "conflicting_sources",
)

Fit = Literal["next", "gap", "duplicate", "out_of_order", "implausible_seq", "epoch"]


class ChunkHeader(Protocol):
    """What the guard reads of a chunk (a decoded ``SignalChunk``)."""

    @property
    def seq(self) -> int: ...
    @property
    def t0(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def time_unit(self) -> str: ...
    @property
    def count(self) -> int: ...
    @property
    def stream_epoch(self) -> int | None: ...


@dataclass(frozen=True)
class GuardConfig:
    """Guard settings.

    Attributes
    ----------
    corroborate
        Consecutive chunks a candidate chain of the same (or no) epoch needs.
    silence_s
        How long the current chain must have been silent before a candidate may
        replace it (wall-clock seconds of the caller's ``now_s``).
    time_tolerance
        Slack of the t0 checks, in samples.
    refute_jump
        The smallest forward jump (in missing chunks) that a continuation of the chain
        before it can refute.
    """

    corroborate: int = 3
    silence_s: float = 0.5
    time_tolerance: float = 1e-3
    refute_jump: int = 4


@dataclass(frozen=True)
class Chain:
    """A run of chunks that continue each other."""

    epoch: int | None
    next_seq: int
    next_t0: float
    dt: float
    unit: str
    last_s: float
    count: int = 1

    def advanced(self, chunk: ChunkHeader, now_s: float) -> Chain:
        """This chain continued by ``chunk`` (every field named: once per chunk)."""
        return Chain(epoch=self.epoch, next_seq=chunk.seq + 1,
                     next_t0=chunk.t0 + chunk.count * chunk.dt, dt=chunk.dt,
                     unit=chunk.time_unit, last_s=now_s,
                     count=self.count + 1)


def _chain(chunk: ChunkHeader, now_s: float) -> Chain:
    return Chain(epoch=chunk.stream_epoch, next_seq=chunk.seq + 1,
                 next_t0=chunk.t0 + chunk.count * chunk.dt, dt=chunk.dt,
                 unit=chunk.time_unit, last_s=now_s)


@dataclass(frozen=True)
class StreamState:
    """The guard's state for one gyro id (None fields: nothing seen yet).

    Attributes
    ----------
    current
        The chain being estimated.
    candidate
        Refused chunks that continue each other (a possible successor of ``current``).
    pre_gap
        The chain before ``current``'s last forward jump of ``refute_jump`` chunks or more,
        for ``silence_s`` after its last chunk.
    """

    current: Chain | None = None
    candidate: Chain | None = None
    pre_gap: Chain | None = None


@dataclass(frozen=True)
class Verdict:
    """What to do with one chunk.

    Attributes
    ----------
    accept
        Feed the chunk to the pipeline.
    kind
        Refusal kind, or the acceptance event ``stream_switch`` (None: a plain accept).
    new_stream
        The pipeline must start afresh before this chunk (a new stream took over).
    snapshot
        The chunk jumps ahead of the stream: keep the pipeline state of before it, for a
        ``revert``.
    revert
        The chunk continues the stream of before the last jump: restore the pipeline
        state kept at ``snapshot`` (the jump is refuted), then feed the chunk.
    message
        One line for the log and ``last_fault``.
    """

    accept: bool
    kind: str | None = None
    new_stream: bool = False
    message: str = ""
    snapshot: bool = False
    revert: bool = False


#: The verdict of a plain accept (immutable, shared).
_ACCEPT = Verdict(True)


def _fit(chain: Chain, chunk: ChunkHeader, tol: float) -> Fit:
    """How ``chunk`` relates to ``chain``."""
    if chunk.stream_epoch != chain.epoch:
        return "epoch"
    seq = chunk.seq
    if seq == chain.next_seq:
        return "next"  # t0 or dt breaks are the pipeline's (time_jumps, rate_changes)
    if seq == chain.next_seq - 1:
        return "duplicate"
    if seq < chain.next_seq:
        return "out_of_order"
    jump = seq - chain.next_seq
    if chunk.time_unit != chain.unit:
        return "implausible_seq"
    elapsed = chunk.t0 - chain.next_t0
    slack = tol * chain.dt + 1e-12 * abs(chunk.t0)
    if jump * chain.dt - slack <= elapsed <= jump * MAX_CHUNK_SAMPLES * chain.dt + slack:
        return "gap"
    return "implausible_seq"


def guard(state: StreamState, chunk: ChunkHeader, now_s: float,
          owner_epoch: int | None = None,
          config: GuardConfig = GuardConfig()) -> tuple[StreamState, Verdict]:
    """Classify one chunk against the gyro's stream; return the new state and the verdict.

    Parameters
    ----------
    state
        The guard state of the chunk's gyro.
    chunk
        The decoded chunk (its header fields).
    now_s
        The caller's clock (monotonic seconds) at arrival.
    owner_epoch
        The stream epoch of the gyro's liveliness owner, when known.
    config
        Guard settings.
    """
    epoch = chunk.stream_epoch
    if owner_epoch is not None and epoch is not None and epoch != owner_epoch:
        return state, Verdict(False, "conflicting_sources",
                              message=f"seq {chunk.seq}: stream epoch {epoch:#x} is not the "
                                      f"owner's {owner_epoch:#x}")
    cur = state.current
    if cur is None:
        return StreamState(_chain(chunk, now_s)), _ACCEPT
    tol = config.time_tolerance
    fit = _fit(cur, chunk, tol)
    pre = state.pre_gap
    if pre is not None and now_s - pre.last_s >= config.silence_s:
        pre = None
    if fit == "next":
        return StreamState(cur.advanced(chunk, now_s), state.candidate, pre), _ACCEPT
    if fit == "gap":
        keep = pre is None and chunk.seq - cur.next_seq >= config.refute_jump
        return StreamState(cur.advanced(chunk, now_s), state.candidate,
                           cur if keep else pre), (Verdict(True, snapshot=True) if keep
                                                   else _ACCEPT)
    if pre is not None and _fit(pre, chunk, tol) == "next":
        return StreamState(pre.advanced(chunk, now_s)), Verdict(
            True, "conflicting_sources", revert=True,
            message=f"seq {chunk.seq} continues the stream from before its last jump "
                    f"(to seq {cur.next_seq - 1} now): the jump is refuted")
    if owner_epoch is not None and epoch == owner_epoch != cur.epoch:
        # the owner's stream replaces a stream of another epoch at once (a forger got in
        # first); chunks with the owner's epoch that do not fit are judged like any other
        return StreamState(_chain(chunk, now_s)), Verdict(
            True, "stream_switch", True, f"seq {chunk.seq}: the owner's stream epoch "
            f"{epoch:#x} replaces {cur.epoch!r}")
    cand = state.candidate
    if cand is not None and _fit(cand, chunk, tol) in ("next", "gap"):
        cand = cand.advanced(chunk, now_s)
    else:
        cand = _chain(chunk, now_s)
    new_epoch = epoch is not None and epoch != cur.epoch
    needed = 1 if new_epoch else config.corroborate
    alive = now_s - cur.last_s < config.silence_s
    if cand.count >= needed and not alive:
        return StreamState(replace(cand, count=1)), Verdict(
            True, "stream_switch", True,
            f"seq {chunk.seq}: new stream (epoch {epoch!r}, {cand.count} chunk(s)) after "
            f"{now_s - cur.last_s:.3g} s of silence of the last one")
    kind = ("conflicting_sources" if fit == "epoch" or new_epoch or cand.count >= needed
            else fit)
    return StreamState(cur, cand, pre), Verdict(
        False, kind, message=f"seq {chunk.seq} ({fit}) does not continue the stream "
                             f"(next seq {cur.next_seq}, epoch {cur.epoch!r})")
