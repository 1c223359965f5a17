"""Which gyros the estimator node holds state for, and how a gyro enters and leaves.

Pure (no Zenoh, no clock): the node passes each event in with its time and carries out
the decision that comes back (a status to publish, a query to forget).

A gyro is in one of three places:

* **served** (:attr:`GyroRegistry.gyros`): it sent a chunk this node accepted; at most
  ``max_gyros``;
* **early** (:attr:`GyroRegistry.early`): a model came (asked on its simulator's
  liveliness token) before its first chunk; kept for that chunk, bounded with the served
  ones by ``max_gyros``, forgotten after ``ttl_s``;
* **parked** (:attr:`GyroRegistry.parked`): the gate gave it to another node; its book
  keeps the counters for a take-over (at most ``max_gyros``, the oldest forgotten).

Admission (:meth:`GyroRegistry.admit`, a gyro's first chunk here): a parked gyro is taken
over with a fresh segment; with every slot taken, a corroborated gyro (a liveliness token
in :attr:`GyroRegistry.vouchers`, or chunks verified under a key: ``keyed``) displaces
the uncorroborated one that sent least recently (:func:`~gyro_ident.nodes.admission.
displaced`), any other is refused. An early model is dropped when its token went away
before the first chunk was sent: the answer came from whoever left, the chunk from
someone new.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Literal

from gyro_ident.estimator.pipeline import EstimatorConfig, initial_state
from gyro_ident.nodes.admission import Vouchers, displaced
from gyro_ident.nodes.stepping import GyroBook

__all__ = ["Admission", "Expired", "GyroRegistry"]

#: Liveliness tokens remembered per gyro slot (the vouchers' bound).
VOUCHERS_PER_SLOT = 4
#: What a query ahead of any chunk may fail with, and is not the gyro's fault.
_EARLY_QUIET = ("params_unavailable", "params_conflict")


@dataclass(frozen=True)
class Admission:
    """The registry's answer to a gyro's first chunk on this node.

    Attributes
    ----------
    book
        The gyro's book, now served; None when refused (every slot taken).
    taken_over
        It was parked: the node counts ``takeover`` and asks its parameters again.
    evicted
        The served gyro whose slot it took (the node publishes its last status).
    early_model_dropped
        An early model was dropped (its token went away before the chunk was sent).
    """

    book: GyroBook | None
    taken_over: bool = False
    evicted: GyroBook | None = None
    early_model_dropped: bool = False


@dataclass(frozen=True)
class Expired:
    """Gyros gone quiet for longer than ``ttl_s`` (removed from the registry).

    Attributes
    ----------
    early
        Ids whose early model no chunk followed.
    served
        ``(book, seconds since its last chunk)`` of each evicted served gyro.
    """

    early: tuple[str, ...]
    served: tuple[tuple[GyroBook, float], ...]


class GyroRegistry:
    """The served, early and parked gyros of one estimator node.

    Parameters
    ----------
    max_gyros
        Most gyros with state (served and early together; parked separately).
    ttl_s
        A gyro without a chunk (or an early model without one) for this long expires.
    initial_config
        The configuration of a new gyro (``--params``), or None to wait for its model.
    keyed
        Ids whose chunks verified under a key (corroborated, like a liveliness token).
    """

    def __init__(self, max_gyros: int, ttl_s: float,
                 initial_config: Callable[[], EstimatorConfig | None],
                 keyed: Collection[str] = ()) -> None:
        self.max_gyros = max_gyros
        self.ttl_s = ttl_s
        self.initial_config = initial_config
        self.keyed = keyed
        self.gyros: dict[str, GyroBook] = {}
        self.early: dict[str, GyroBook] = {}
        self.parked: dict[str, GyroBook] = {}
        #: Ids with a simulator's liveliness token.
        self.vouchers = Vouchers(VOUCHERS_PER_SLOT * max_gyros)
        #: kind -> gyros that logged it, shared by every served book.
        self.log_budget: dict[str, int] = {}
        self._left_at: dict[str, float] = {}  # Unix time an early gyro's token went away

    def _new_book(self, gid: str) -> GyroBook:
        return GyroBook(gyro_id=gid, state=initial_state(gid), config=self.initial_config(),
                        log_budget=self.log_budget)

    def full(self) -> bool:
        """Whether every served slot is taken."""
        return len(self.gyros) >= self.max_gyros

    def room_ahead(self, gid: str) -> bool:
        """Whether a model may be asked (and kept) for ``gid`` before its first chunk."""
        return (gid not in self.gyros and gid not in self.parked
                and len(self.gyros) + len(self.early) < self.max_gyros)

    def held(self, gid: str) -> GyroBook | None:
        """The book of a served or parked gyro."""
        return self.gyros.get(gid) or self.parked.get(gid)

    def admit(self, gid: str, sent_s: float, now: float) -> Admission:
        """The first chunk of ``gid`` here, sent at Unix time ``sent_s`` (the earlier of
        its publish time and its arrival), at monotonic time ``now``."""
        g = self.parked.pop(gid, None)
        if g is not None:
            g.new_segment(reset_stream=True)
            self.gyros[gid] = g
            return Admission(g, taken_over=True)
        evicted = None
        if self.full():
            if gid not in self.vouchers and gid not in self.keyed:
                return Admission(None)
            victim = displaced({k: b.last_chunk_s for k, b in self.gyros.items()},
                               itertools.chain(self.vouchers, self.keyed))
            if victim is None:
                return Admission(None)
            evicted = self.gyros.pop(victim)
        left = self._left_at.pop(gid, None)
        g = self.early.pop(gid, None) or self._new_book(gid)
        g.heard(now)
        self.gyros[gid] = g
        dropped = left is not None and sent_s > left and g.config is not None
        if dropped:
            g.configure(None, g.owner_epoch)
        return Admission(g, evicted=evicted, early_model_dropped=dropped)

    def early_book(self, gid: str, now: float) -> GyroBook | None:
        """The book that keeps ``gid``'s model ahead of its first chunk (made at
        monotonic time ``now`` if there is room), or None."""
        g = self.early.get(gid)
        if g is None and len(self.gyros) + len(self.early) < self.max_gyros:
            g = GyroBook(gyro_id=gid, state=initial_state(gid), last_chunk_s=now,
                         logged=set(_EARLY_QUIET))
            self.early[gid] = g
        return g

    def configured_early(self, g: GyroBook) -> None:
        """An early book got its model: from now on the gyro's own faults count."""
        g.own_faults(self.log_budget)

    def drop_early(self, gid: str) -> None:
        """Forget an early book (its query brought no model)."""
        self.early.pop(gid, None)
        self._left_at.pop(gid, None)

    def alive(self, gid: str, present: bool,
              t_event: float) -> Literal["refresh", "request"] | None:
        """A liveliness token of ``gid`` appeared (``present``) or went away at Unix time
        ``t_event``. Returns what to do with its parameters: ask a served gyro again
        (``refresh``), ask ahead of a first chunk (``request``), or nothing."""
        self.vouchers.update(gid, present)
        g = self.gyros.get(gid)
        if not present:
            if g is not None:  # the owner is gone; a new one must announce itself
                g.lose_owner()
            if gid in self.early:  # answered, then left before its first chunk came
                self._left_at[gid] = t_event
            return None
        if g is not None:
            return "refresh"
        return "request" if len(self.gyros) < self.max_gyros else None

    def park(self, gid: str) -> None:
        """The gate gave ``gid`` to another node: keep its counters for a take-over."""
        if gid in self.parked:
            return
        self.drop_early(gid)
        # never served here: a fresh entry (counts a takeover later)
        g = self.gyros.pop(gid, None) or self._new_book(gid)
        g.new_segment(drop_backlog=True, reset_stream=True)
        self.parked[gid] = g
        while len(self.parked) > self.max_gyros:  # bounded: forget the oldest
            self.parked.pop(next(iter(self.parked)))

    def expire(self, now: float) -> Expired:
        """Remove the gyros without a chunk for longer than ``ttl_s`` at ``now``."""
        early = tuple(gid for gid, g in self.early.items()
                      if now - g.last_chunk_s > self.ttl_s)
        for gid in early:
            self.drop_early(gid)
        served = tuple((g, now - g.last_chunk_s) for g in self.gyros.values()
                       if now - g.last_chunk_s > self.ttl_s)
        for g, _ in served:
            del self.gyros[g.gyro_id]
        return Expired(early, served)

