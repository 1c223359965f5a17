"""The estimator node's Zenoh callback side: which samples are copied into the queue.

:meth:`Intake.on_sample` runs in Zenoh's callback threads and only judges, copies and
enqueues (:class:`~gyro_ident.nodes.ingress.FairQueue`): a chunk of a gyro the gate gives
to another node is not copied (``not_served``); a payload larger than the largest valid
chunk (:func:`~gyro_ident.protocol.wire.max_payload_bytes` of ``max_chunk_samples``) is
refused before it is copied (``too_large``); payloads above :data:`LARGE_COPY_BYTES` are
copied one at a time; with keys a chunk that :func:`~gyro_ident.protocol.auth.screen`
refuses is dropped before it is queued; with no room for ``overflow_wait_s`` a chunk is
dropped (``overflow``). Each refusal is counted here, under a lock, and handed to the
worker by :meth:`Intake.merge_counts`.

:class:`NodeRefusals` is the worker's count of refusals that belong to no served gyro
(``EstimatorNodeStatus.faults``), each kind logged once.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Container, Mapping
from typing import Any

from gyro_ident.nodes.ingress import FairQueue
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.protocol.auth import AuthPolicy, screen
from gyro_ident.protocol.keys import gyro_from_signals_key, signals_key
from gyro_ident.protocol.wire import signing_fields

__all__ = ["LARGE_COPY_BYTES", "Intake", "Item", "NodeRefusals"]

log = logging.getLogger("gyro_ident.nodes.estimator")

#: Payloads above this size are copied (and screened) by one callback at a time.
LARGE_COPY_BYTES = 1 << 20
#: Most distinct (gyro, kind) refusal counts kept between two merges.
_MAX_COUNTS = 4096
#: Most distinct keys whose bad_key is logged (the rest are counted only).
_LOGGED_KEYS = 256


class Item:
    """One copied sample waiting in the queue (a plain slotted class: one is made per
    sample in the Zenoh callback, where a frozen dataclass's ``__init__`` costs 4×)."""

    __slots__ = ("attachment", "gyro_id", "key", "payload", "received_s", "release_only",
                 "verified", "zenoh_timestamp")

    def __init__(self, key: str, gyro_id: str | None, payload: bytes,
                 attachment: bytes | None, received_s: float, zenoh_timestamp: Any = None,
                 release_only: bool = False, verified: bool = False) -> None:
        self.key = key
        self.gyro_id = gyro_id  # gyro_from_signals_key(key), computed once in the callback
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


class Intake:
    """Judges, copies and enqueues the samples of ``gyro/*/signals`` (callback threads).

    Parameters
    ----------
    fifo
        The queue to the worker.
    max_payload
        Largest payload copied, in bytes.
    overflow_wait_s
        How long a callback waits for room before dropping a chunk.
    auth
        Keys and policy for signed chunks, or None.
    serves
        Whether the gate serves a gyro now (``ready()`` and ``serves(id)``).
    should_release
        Whether a chunk of a gyro not served here should ask the worker to park it
        (the gate is ready, the id is wanted).
    parked
        The ids the worker has parked already.
    """

    def __init__(self, fifo: FairQueue[Item], max_payload: int, overflow_wait_s: float,
                 auth: AuthPolicy | None, serves: Callable[[str], bool],
                 should_release: Callable[[str], bool], parked: Container[str]) -> None:
        self.fifo = fifo
        self.max_payload = max_payload
        self.overflow_wait_s = overflow_wait_s
        self.auth = auth
        self.serves = serves
        self.should_release = should_release
        self.parked = parked
        self._lock = threading.Lock()
        self._counts: dict[tuple[str | None, str], int] = {}
        self._logged: set[str] = set()
        self._large_copy = threading.Lock()

    def count(self, gid: str | None, kind: str) -> None:
        """Count a refusal of ``gid``'s chunk (None: of no served gyro)."""
        with self._lock:
            k = (gid, kind) if len(self._counts) < _MAX_COUNTS else (None, kind)
            self._counts[k] = self._counts.get(k, 0) + 1

    def merge_counts(self, gyros: Mapping[str, GyroBook], node: NodeRefusals) -> None:
        """Worker thread: hand the refusals counted since the last call to the served
        gyro they belong to (its faults), else to the node's."""
        if not self._counts:
            return
        with self._lock:
            counts, self._counts = self._counts, {}
        for (gid, kind), n in counts.items():
            g = None if gid is None else gyros.get(gid)
            if g is not None:
                g.fault(kind, f"{n} chunk(s) dropped: " + (
                    f"queue full for {self.overflow_wait_s:g} s" if kind == "overflow"
                    else f"payload above {self.max_payload} bytes"), n)
            else:
                node.count(kind, n)

    def on_sample(self, sample: Any) -> None:
        """Zenoh callback: size check, copy and enqueue, nothing else."""
        key = str(sample.key_expr)
        gid = gyro_from_signals_key(key)
        if gid is None:  # an invalid or reserved id, a wildcard (gyro/g1/**): not copied
            self.refuse_key(key, "chunk")
            return
        if not self._served_here(gid):
            return  # another node's gyro: counted, not copied (the worker releases it)
        size = len(sample.payload)
        if size > self.max_payload:  # refused before it is copied
            self.count(gid, "too_large")
            return
        auth = self.auth
        if auth is not None and not self._screened(gid, auth):
            return  # no key for the id: refused before it is copied
        # large payloads are copied (and screened) one at a time: the callbacks of
        # several links then hold one large copy, not one each
        with self._large_copy if size > LARGE_COPY_BYTES else contextlib.nullcontext():
            payload = sample.payload.to_bytes()
            verified = False
            if auth is not None:
                verified = self._screened(gid, auth, payload)
                if not verified and auth.require:
                    return  # a forgery takes neither queue room nor worker time
        att = sample.attachment
        # the Zenoh timestamp is read (in the worker) only when no attachment has the time
        item = Item(key, gid, payload, None if att is None else att.to_bytes(), time.time(),
                    sample.timestamp if att is None else None, verified=verified)
        if not self.fifo.put(key, item, size, self.overflow_wait_s):
            self.count(gid, "overflow")

    def refuse_key(self, key: str, what: str) -> None:
        """Count a ``what`` (a chunk, a liveliness token) on ``key``, which names no gyro
        exactly, as ``bad_key`` of the node (any thread)."""
        self._refuse(None, "bad_key", f"{what} on {key[:200]!r}: no gyro's own key")

    def _screened(self, gid: str, auth: AuthPolicy, payload: bytes | None = None) -> bool:
        """:func:`~gyro_ident.protocol.auth.screen` of a chunk of ``gid`` (``payload``
        None: of the id alone). A refusal is counted on the node status (logged once per
        kind); True when the chunk may go on (with a payload: only when its tag verified,
        or unsigned under ``allow-unsigned``)."""
        kind, why, verified = screen(gid, auth, payload,
                                     None if payload is None else signing_fields(payload))
        if kind is None:
            return verified or payload is None or not auth.require
        self._refuse(None, kind, why)
        return False

    def _refuse(self, gid: str | None, kind: str, why: str) -> None:
        """Count one refusal of ``kind``; log ``why`` if it is the kind's first."""
        self.count(gid, kind)
        with self._lock:
            first = kind not in self._logged
            self._logged.add(kind)
        if first:
            log.warning("%s (further %s are counted on the node status, not logged)",
                        why, kind)

    def _served_here(self, gid: str) -> bool:
        """Whether a chunk of ``gid`` is worth copying. A gyro the gate gives to another
        node is counted ``not_served`` here, and until the worker has parked it
        (releasing its state, if any; a takeover later counts ``takeover``) an empty
        item asks the worker to."""
        if self.serves(gid):
            return True
        self.count(None, "not_served")
        if gid not in self.parked and self.should_release(gid):
            self.fifo.put(gid, Item(signals_key(gid), gid, b"", None, time.time(),
                                    release_only=True), 0, 0.0)
        return False


class NodeRefusals:
    """The worker's count of refusals that belong to no served gyro, each kind logged
    once (``bad_key`` once per key, for at most ``_LOGGED_KEYS`` keys)."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._logged_kinds: set[str] = set()
        self._logged_keys: set[str] = set()

    def count(self, kind: str, n: int = 1) -> None:
        """Count ``n`` refusals of ``kind`` (see NODE_LEVEL_FAULT_KINDS)."""
        self.counts[kind] = self.counts.get(kind, 0) + n

    def refuse(self, kind: str, message: str) -> None:
        """Count one refusal of ``kind``; log ``message`` if it is the kind's first."""
        self.count(kind)
        if kind not in self._logged_kinds:
            self._logged_kinds.add(kind)
            log.warning("%s (further %s are counted on the node status, not logged)",
                        message, kind)

    def log_exception_once(self, message: str) -> None:
        """Log ``message`` with the exception being handled, the first time only (an
        internal error: its traceback is what a bug report needs)."""
        if "internal_error" in self._logged_kinds:
            return
        self._logged_kinds.add("internal_error")
        log.exception("%s (further internal errors are counted, not logged)", message)

    def bad_key(self, key: str) -> None:
        """Count a chunk on a key that is no served gyro's signals key."""
        self.count("bad_key")
        if key not in self._logged_keys and len(self._logged_keys) < _LOGGED_KEYS:
            self._logged_keys.add(key)
            log.warning("chunk on %r: not gyro/<id>/signals of a served gyro id (counted as "
                        "bad_key; further chunks on this key are counted, not logged)", key)
