"""The estimator node's input queue: bounded in items and bytes, fair across gyros by cost.

The Zenoh callback thread :meth:`FairQueue.put`\\ s each copied sample under its key; the
worker :meth:`FairQueue.get`\\ s them by deficit round robin over the keys (Shreedhar and
Varghese, "Efficient fair queueing using deficit round robin", SIGCOMM 1995): each turn
gives a backlogged key :data:`QUANTUM_BYTES` of credit, and its next item is served once
its credit covers the item's bytes. The work of a chunk grows with its bytes, so a key
flooding large chunks gets the bytes per turn of a key sending small ones, not one
item per turn: a gyro's chunks never wait behind more than a quantum of another key's
bytes per turn, plus at most one item in service. Each key has its own FIFO, and a key
may hold at most ``share`` of the item and byte budgets (but always one item, so that
the largest valid chunk still gets in). When a put finds no room it waits up to
``timeout_s`` (back-pressure on reliable BLOCK publishers) and then reports the drop to
the caller, which counts it as ``overflow``. After such a drop the key *sheds*: its
further puts do not wait while it has no room, so a persistent flood is dropped (and
counted) at full speed instead of holding the Zenoh receive path for ``timeout_s`` per
sample, and the router never sees the estimator's link blocked for long (Zenoh closes a
transport whose BLOCK messages cannot be pushed for ``wait_before_close``).
:meth:`FairQueue.close` wakes every waiting put at once (shutdown within its bound under
any flood).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from typing import Generic, TypeVar

__all__ = ["QUANTUM_BYTES", "FairQueue"]

#: Credit a backlogged key gets per turn (bytes): a 1,000-sample float64 chunk's worth.
QUANTUM_BYTES = 16 << 10

T = TypeVar("T")


class FairQueue(Generic[T]):
    """Per-key FIFOs under global item and byte budgets, served by deficit round robin.

    Parameters
    ----------
    max_items, max_bytes
        Budgets over all keys.
    share
        Fraction of each budget one key may hold.
    quantum_bytes
        Credit per turn of a backlogged key.
    """

    def __init__(self, max_items: int, max_bytes: int, share: float = 0.25,
                 quantum_bytes: int = QUANTUM_BYTES) -> None:
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.key_items = max(1, int(max_items * share))
        self.key_bytes = max(1, int(max_bytes * share))
        self._lock = threading.Lock()
        self._not_empty = threading.Condition(self._lock)  # the worker waits here
        self._room = threading.Condition(self._lock)  # callbacks wait here
        self._putters = 0  # callbacks waiting for room
        self._queues: OrderedDict[str, deque[tuple[T, int]]] = OrderedDict()
        self._key_bytes: dict[str, int] = {}
        #: credit of each backlogged key (dropped with its FIFO when it empties)
        self._deficit: dict[str, int] = {}
        self.quantum = max(1, int(quantum_bytes))
        self._shedding: set[str] = set()
        self.items = 0
        self.bytes = 0
        self._closed = False

    def _has_room(self, key: str, nbytes: int) -> bool:
        q = self._queues.get(key)
        if not q:  # an empty key always gets one item if the totals allow it
            return self.items < self.max_items and (
                self.bytes + nbytes <= self.max_bytes or self.items == 0)
        return (self.items < self.max_items and self.bytes + nbytes <= self.max_bytes
                and len(q) < self.key_items
                and self._key_bytes[key] + nbytes <= self.key_bytes)

    def put(self, key: str, item: T, nbytes: int, timeout_s: float) -> bool:
        """Queue ``item`` under ``key``; False if no room came within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._has_room(key, nbytes):
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0 or key in self._shedding:
                    if len(self._shedding) < 4096:
                        self._shedding.add(key)
                    return False
                self._putters += 1
                self._room.wait(remaining)
                self._putters -= 1
            if self._closed:
                return False
            self._shedding.discard(key)
            q = self._queues.get(key)
            if q is None:
                q = self._queues[key] = deque()
                self._key_bytes[key] = 0
                self._deficit[key] = 0
            q.append((item, nbytes))
            self._key_bytes[key] += nbytes
            self.items += 1
            self.bytes += nbytes
            self._not_empty.notify()  # one worker; no wake-up of the other callbacks
            return True

    def get(self, timeout_s: float) -> T | None:
        """The next item by deficit round robin; None after ``timeout_s`` or on close."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._queues:
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0:
                    return None
                self._not_empty.wait(remaining)
            key, q = self._next_key()
            item, nbytes = q.popleft()
            self._key_bytes[key] -= nbytes
            if q:
                self._deficit[key] -= nbytes
            else:  # an emptied key keeps no credit
                del self._queues[key]
                del self._key_bytes[key]
                del self._deficit[key]
            self.items -= 1
            self.bytes -= nbytes
            if self._putters:  # only when a callback waits for room
                self._room.notify_all()
            return item

    def _next_key(self) -> tuple[str, deque[tuple[T, int]]]:
        """The key to serve (under the lock, some key backlogged): the first in turn
        whose credit covers its head item. The key at the front is served while its
        credit lasts; a key whose credit does not cover its head goes to the back with
        one more quantum. Whole rounds that would serve nobody are skipped at once."""
        misses = 0
        while True:
            key, q = next(iter(self._queues.items()))
            if self._deficit[key] >= q[0][1]:
                return key, q
            self._deficit[key] += self.quantum  # its turn ends: credit for the next
            self._queues.move_to_end(key)
            misses += 1
            if misses >= len(self._queues):  # a whole round served nobody
                rounds = min(-(-(v[0][1] - self._deficit[k]) // self.quantum)
                             for k, v in self._queues.items())
                if rounds > 0:
                    for k in self._queues:
                        self._deficit[k] += rounds * self.quantum
                misses = 0

    def close(self) -> None:
        """Refuse further puts and wake every waiting put and get."""
        with self._lock:
            self._closed = True
            self._not_empty.notify_all()
            self._room.notify_all()
