"""How much the chunks waiting for their gyro's parameters may hold: :class:`BacklogBudget`.

A chunk that arrives before its gyro's device parameters are known waits in the gyro's
backlog (:attr:`~gyro_ident.nodes.stepping.GyroBook.backlog`) until the parameters query
ends. Anyone on the network can send chunks of ids whose query never ends, so the
backlogs are bounded: at most :data:`MAX_CHUNKS` chunks per gyro, a quarter of the budget
per gyro and the budget for all gyros together, the budget being :data:`SHARE` of the
node's ``--queue-bytes``. A chunk beyond it is dropped (the caller counts ``no_params``).

The total is kept per chunk in O(1): the bytes each gyro was last seen holding. A backlog
that went (replayed, dropped, its book forgotten) leaves its bytes counted until a
recount, which happens only when the total is full and at most every ``recount_s``:
until then chunks are refused as if it were still held (on the safe side), and a flood of
thousands of ids costs no pass over all of them per chunk.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from gyro_ident.nodes.stepping import GyroBook

__all__ = ["MAX_CHUNKS", "RECOUNT_S", "SHARE", "BacklogBudget"]

#: Most chunks waiting for one gyro's parameters.
MAX_CHUNKS = 256
#: The fraction of ``queue_bytes`` all backlogs together may hold.
SHARE = 0.25
#: Shortest interval between two recounts of every backlog, s.
RECOUNT_S = 0.5


class BacklogBudget:
    """The byte budget of every gyro's backlog.

    Parameters
    ----------
    queue_bytes
        The node's queue bound (``--queue-bytes``).
    book_of
        The book of a gyro id, or None once the node forgot it (its backlog went with it).
    clock, recount_s
        Monotonic seconds, and the shortest interval between two recounts.
    """

    def __init__(self, queue_bytes: int, book_of: Callable[[str], GyroBook | None],
                 clock: Callable[[], float] = time.monotonic,
                 recount_s: float = RECOUNT_S) -> None:
        self.budget = int(SHARE * queue_bytes)
        self._book_of = book_of
        self._clock = clock
        self._recount_s = recount_s
        self._next_recount = -float("inf")
        #: gyro id -> the backlog bytes last counted for it; their sum
        self._held: dict[str, int] = {}
        self._total = 0

    def _count(self, gid: str, nbytes: int) -> None:
        self._total += nbytes - self._held.get(gid, 0)
        if nbytes:
            self._held[gid] = nbytes
        else:
            self._held.pop(gid, None)

    def _recount(self) -> None:
        for gid in list(self._held):
            book = self._book_of(gid)
            self._count(gid, book.backlog_bytes if book is not None else 0)
        self._next_recount = self._clock() + self._recount_s

    def room(self, g: GyroBook, size: int) -> bool:
        """Whether ``g`` may hold one more chunk of ``size`` sample bytes (then counted
        as held)."""
        self._count(g.gyro_id, g.backlog_bytes)
        if len(g.backlog) >= MAX_CHUNKS or g.backlog_bytes + size > self.budget // 4:
            return False
        if self._total + size > self.budget and self._clock() >= self._next_recount:
            self._recount()
        if self._total + size > self.budget:
            return False
        self._count(g.gyro_id, g.backlog_bytes + size)
        return True
