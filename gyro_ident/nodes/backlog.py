"""How much the chunks waiting for their gyro's parameters may hold: :class:`BacklogBudget`.

A chunk that arrives before its gyro's device parameters are known waits in the gyro's
backlog (:attr:`~gyro_ident.nodes.stepping.GyroBook.backlog`) until the parameters query
ends. Anyone on the network can send chunks of ids whose query never ends, so the
backlogs are bounded: at most :data:`MAX_CHUNKS` chunks per gyro, a quarter of the budget
per gyro and the budget for all gyros together, the budget being :data:`SHARE` of the
node's ``--queue-bytes``. A chunk beyond it is dropped (the caller counts ``no_params``).
"""

from __future__ import annotations

from collections.abc import Callable

from gyro_ident.nodes.stepping import GyroBook

__all__ = ["MAX_CHUNKS", "SHARE", "BacklogBudget"]

#: Most chunks waiting for one gyro's parameters.
MAX_CHUNKS = 256
#: The fraction of ``queue_bytes`` all backlogs together may hold.
SHARE = 0.25


class BacklogBudget:
    """The byte budget of every gyro's backlog.

    Parameters
    ----------
    queue_bytes
        The node's queue bound (``--queue-bytes``).
    book_of
        The book of a gyro id, or None once the node forgot it (its backlog went with it).
    """

    def __init__(self, queue_bytes: int, book_of: Callable[[str], GyroBook | None]) -> None:
        self.budget = int(SHARE * queue_bytes)
        self._book_of = book_of
        #: ids whose book may hold chunks (pruned when their backlog is gone)
        self._holding: set[str] = set()

    def room(self, g: GyroBook, size: int) -> bool:
        """Whether ``g`` may hold one more chunk of ``size`` sample bytes (then counted
        as holding)."""
        if len(g.backlog) >= MAX_CHUNKS or g.backlog_bytes + size > self.budget // 4:
            return False
        held = 0
        for gid in list(self._holding):
            book = self._book_of(gid)
            if book is None or not book.backlog:
                self._holding.discard(gid)
            elif book is not g:
                held += book.backlog_bytes
        if held + g.backlog_bytes + size > self.budget:
            return False
        self._holding.add(g.gyro_id)
        return True
