"""The estimator node's input queue: bounded in items and bytes, fair across gyros.

The Zenoh callback thread :meth:`FairQueue.put`\\ s each copied sample under its key; the
worker :meth:`FairQueue.get`\\ s them round-robin over the keys, so a flood on one key (or
one huge chunk) cannot stall the others: each key has its own FIFO, and a key may hold at
most ``share`` of the item and byte budgets (but always one item, so that the largest
valid chunk still gets in). When a put finds no room it waits up to ``timeout_s``
(back-pressure on reliable BLOCK publishers) and then reports the drop to the caller,
which counts it as ``overflow``. After such a drop the key *sheds*: its further puts do
not wait while it has no room, so a persistent flood is dropped (and counted) at full
speed instead of holding the Zenoh receive path for ``timeout_s`` per sample, and the
router never sees the estimator's link blocked for long (Zenoh closes a transport whose
BLOCK messages cannot be pushed for ``wait_before_close``, 5 s by default).
:meth:`FairQueue.close` wakes every waiting put at once (shutdown within its bound under
any flood).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque
from typing import Generic, TypeVar

__all__ = ["FairQueue"]

T = TypeVar("T")


class FairQueue(Generic[T]):
    """Per-key FIFOs under global item and byte budgets, served round-robin.

    Parameters
    ----------
    max_items, max_bytes
        Budgets over all keys.
    share
        Fraction of each budget one key may hold.
    """

    def __init__(self, max_items: int, max_bytes: int, share: float = 0.25) -> None:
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
            q.append((item, nbytes))
            self._key_bytes[key] += nbytes
            self.items += 1
            self.bytes += nbytes
            self._not_empty.notify()  # one worker; no wake-up of the other callbacks
            return True

    def get(self, timeout_s: float) -> T | None:
        """The next item, round-robin over the keys; None after ``timeout_s`` or on close."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._queues:
                remaining = deadline - time.monotonic()
                if self._closed or remaining <= 0:
                    return None
                self._not_empty.wait(remaining)
            key, q = next(iter(self._queues.items()))
            item, nbytes = q.popleft()
            self._key_bytes[key] -= nbytes
            if q:
                self._queues.move_to_end(key)
            else:
                del self._queues[key]
                del self._key_bytes[key]
            self.items -= 1
            self.bytes -= nbytes
            if self._putters:  # only when a callback waits for room
                self._room.notify_all()
            return item

    def close(self) -> None:
        """Refuse further puts and wake every waiting put and get."""
        with self._lock:
            self._closed = True
            self._not_empty.notify_all()
            self._room.notify_all()
