"""Zenoh side of ``gyro-ident replay``: republish a recording's raw samples.

Every raw sample of :mod:`gyro_ident.offline.recording` is put again with its original payload,
encoding, attachment, kind, priority and express flag, on a publisher declared reliable
with congestion control BLOCK, in file (= receive) order, at the recorded pace
(``log_time`` differences divided by ``speed``) or as fast as possible. The JSON
duplicate channels are not republished. Parameter sets stored as ``params <key>``
metadata are served again on their (remapped) queryable keys while the replay runs, so
a node that asks ``gyro/<id>/params`` gets the recorded answer. After the last sample the
session stays open for ``linger_s`` (queued samples still flow), and a key whose
subscribers all went away meanwhile is reported (they may have missed samples).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from gyro_ident.errors import UsageError
from gyro_ident.nodes.recorder import PRIORITIES
from gyro_ident.nodes.session import zenoh_reason
from gyro_ident.offline.recording import (
    KIND_DELETE,
    RawSample,
    RecordedSample,
    RecordingScan,
    iter_recorded_samples,
    scan_recording,
)
from gyro_ident.protocol.auth import KeyRing, params_reply_attachment
from gyro_ident.protocol.keys import gyro_id_from_key, signals_key
from gyro_ident.protocol.wire import SignalDecodeError, decode_signals, resign_signals

log = logging.getLogger(__name__)

#: Upper bound of ``linger_s`` (``--linger``), seconds: one day (a longer wait overflows
#: the event wait).
MAX_LINGER_S = 86_400.0


def parse_remap(spec: str) -> tuple[str, str]:
    """``OLD=NEW`` -> (OLD, NEW), both validated as plain keys (canonical, no wildcard:
    OLD is matched literally, chunk by chunk, and NEW is published on)."""
    old, sep, new = spec.partition("=")
    old, new = old.strip().rstrip("/"), new.strip().rstrip("/")
    if not sep or not old or not new:
        raise UsageError(f"--remap {spec!r}: expected OLD=NEW, e.g. gyro/g1=gyro/g7")
    for part in (old, new):
        try:
            if str(zenoh.KeyExpr(part)) != part:
                raise UsageError(f"--remap {spec!r}: {part!r} is not a canonical key")
        except zenoh.ZError as err:
            raise UsageError(f"--remap {spec!r}: {part!r} is not a key: "
                             f"{zenoh_reason(str(err))}") from None
        if "*" in part:  # canonical: `*` only in the wildcards `*`, `**`, `$*`
            raise UsageError(f"--remap {spec!r}: {part!r} is a wildcard key expression; "
                             "OLD and NEW must be plain keys (no *, ** or $*)")
    return old, new


def remap_key(key: str, remaps: list[tuple[str, str]]) -> str:
    """Rewrite the first matching prefix (whole key chunks only: gyro/g1 ≠ gyro/g10)."""
    for old, new in remaps:
        if key == old:
            return new
        if key.startswith(old + "/"):
            return new + key[len(old):]
    return key


def check_key_expr(option: str, spec: str) -> zenoh.KeyExpr:
    """``spec`` as a key expression, or a one-line :class:`UsageError` naming ``option``
    (``--key``, ``KEYEXPR``) and Zenoh's reason, before any session is opened."""
    try:
        return zenoh.KeyExpr(spec)
    except zenoh.ZError as err:
        raise UsageError(f"{option} {spec!r}: not a key expression: "
                         f"{zenoh_reason(str(err))}") from None


def parse_key_filters(specs: list[str] | None) -> list[zenoh.KeyExpr]:
    """Validated ``--key`` filters (empty: everything)."""
    return [check_key_expr("--key", spec) for spec in specs or ()]


@dataclass
class ReplaySummary:
    """Outcome of :func:`replay`."""

    scan: RecordingScan
    published: Counter[str]
    skipped: int
    elapsed_s: float
    recorded_span_s: float
    interrupted: bool
    #: Keys whose subscribers all went away after matching, before the replay ended (a
    #: receiver that exited, or a link closed under it: it may have missed samples).
    lost_subscribers: frozenset[str] = frozenset()
    #: With ``keys``: signal chunks signed anew, and those that did not decode (replayed
    #: as recorded).
    resigned: int = 0
    not_resigned: int = 0


class _Publishers:
    """One reliable, BLOCK publisher per (key, priority, express), each watched for its
    subscribers going away (:attr:`lost`)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._pubs: dict[tuple[str, int, bool], zenoh.Publisher] = {}
        self._listeners: list[Any] = []
        self._lock = threading.Lock()
        self._matched: set[str] = set()
        self.lost: set[str] = set()

    def _on_matching(self, key: str, status: Any) -> None:
        with self._lock:
            if bool(getattr(status, "matching", status)):
                self._matched.add(key)
            elif key in self._matched:
                self.lost.add(key)

    def get(self, key: str, priority: int, express: bool) -> zenoh.Publisher:
        pub = self._pubs.get((key, priority, express))
        if pub is None:
            pub = self._session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=PRIORITIES.get(priority, zenoh.Priority.DATA), express=express,
                reliability=zenoh.Reliability.RELIABLE)
            self._pubs[(key, priority, express)] = pub
            self._listeners.append(pub.declare_matching_listener(
                functools.partial(self._on_matching, key)))
        return pub

    def all_matched(self) -> bool:
        matched = {key for (key, _, _), pub in self._pubs.items()
                   # the stub says bool, zenoh 1.10 returns MatchingStatus(matching=...)
                   if bool(getattr(pub.matching_status, "matching", pub.matching_status))}
        with self._lock:
            self._matched |= matched
        return len(matched) == len({key for key, _, _ in self._pubs})

    def undeclare(self) -> None:
        for listener in self._listeners:
            listener.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()


def _wait(deadline: float, stop: threading.Event) -> None:
    while not stop.is_set():
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > 0.002:
            stop.wait(min(left - 0.001, 0.1))


def _publish(pubs: _Publishers, key: str, sample: RawSample) -> None:
    pub = pubs.get(key, sample.priority, sample.express)
    if sample.kind == KIND_DELETE:
        pub.delete(attachment=sample.attachment)
    else:
        pub.put(sample.payload, encoding=zenoh.Encoding(sample.encoding),
                attachment=sample.attachment)


@dataclass(frozen=True)
class _Selection:
    """Which recorded keys a replay republishes (those intersecting one of ``filters``;
    every key when there is none) and the key each is republished on (``remaps``)."""

    filters: list[zenoh.KeyExpr]
    remaps: list[tuple[str, str]]

    def selected(self, key: str) -> bool:
        """Whether the recorded ``key`` is replayed."""
        return not self.filters or any(f.intersects(key) for f in self.filters)

    def output_key(self, key: str) -> str:
        """The key the recorded ``key`` is republished on (:func:`remap_key`)."""
        return remap_key(key, self.remaps)


class _Outputs:
    """Everything a replay declares on the session: the publishers of the selected keys
    (``pubs``), the queryables serving the recorded parameter sets, and the ``signer``
    (if any) each republished sample passes through."""

    def __init__(self, session: zenoh.Session, selection: _Selection,
                 signer: _Resigner | None) -> None:
        self._session = session
        self._selection = selection
        self._signer = signer
        self.pubs = _Publishers(session)
        self._queryables: list[zenoh.Queryable[None]] = []

    def serve(self, metadata: dict[str, dict[str, str]], keys: KeyRing | None) -> None:
        """Declare a queryable for each ``params <key>`` record of ``metadata`` with a
        payload and a selected key, on its output key (replies signed with ``keys``)."""
        for name, data in metadata.items():
            if (name.startswith("params ") and "payload" in data
                    and self._selection.selected(data["key"])):
                self._queryables.append(_serve(
                    self._session, self._selection.output_key(data["key"]), data, keys))

    def declare(self, recorded_keys: Iterable[str], wait_s: float,
                stop: threading.Event) -> None:
        """Declare the publisher of each selected key of ``recorded_keys``, then wait up
        to ``wait_s`` (less when ``stop`` is set) for every one to have a subscriber."""
        for key in recorded_keys:  # declare up front so subscribers can match before we start
            if self._selection.selected(key):
                self.pubs.get(self._selection.output_key(key), 5, False)
        deadline = time.perf_counter() + wait_s
        while (not self.pubs.all_matched() and time.perf_counter() < deadline
               and not stop.is_set()):
            time.sleep(0.01)

    def publish(self, sample: RawSample) -> str:
        """Republish ``sample`` (signed anew by the signer, if any) on its output key, and
        return that key."""
        key = self._selection.output_key(sample.key)
        _publish(self.pubs, key, sample if self._signer is None else self._signer.sample(sample))
        return key

    def undeclare(self) -> None:
        """Undeclare the publishers, then the queryables."""
        self.pubs.undeclare()
        for q in self._queryables:
            q.undeclare()


@dataclass
class _Streamed:
    """What the streaming section of a replay did: samples published per output key,
    samples skipped by the selection, wall-clock seconds it took, and the ``log_time``
    of the first and of the last sample replayed (None and 0 without any)."""

    published: Counter[str] = field(default_factory=Counter)
    skipped: int = 0
    elapsed_s: float = 0.0
    first_log_ns: int | None = None
    last_log_ns: int = 0

    @property
    def span_s(self) -> float:
        """Recorded seconds from the first to the last sample replayed (0 for none)."""
        if self.first_log_ns is None:
            return 0.0
        return (self.last_log_ns - self.first_log_ns) * 1e-9


def _stream(samples: Iterable[RecordedSample], selection: _Selection, outputs: _Outputs,
            speed: float | None, stop: threading.Event) -> _Streamed:
    """Republish the selected ``samples`` through ``outputs`` in order, paced on their
    ``log_time`` differences divided by ``speed`` (None: no pacing), until they run out
    or ``stop`` is set."""
    done = _Streamed()
    t_wall0 = time.perf_counter()
    for rec in samples:
        if stop.is_set():
            break
        if not selection.selected(rec.sample.key):
            done.skipped += 1
            continue
        if done.first_log_ns is None:
            done.first_log_ns = rec.log_time_ns
        done.last_log_ns = rec.log_time_ns
        if speed is not None:
            _wait(t_wall0 + (rec.log_time_ns - done.first_log_ns) * 1e-9 / speed, stop)
            if stop.is_set():
                break
        done.published[outputs.publish(rec.sample)] += 1
    done.elapsed_s = time.perf_counter() - t_wall0
    return done


def replay(session: zenoh.Session, path: Path, *, speed: float | None = 1.0,
           key_filters: list[str] | None = None, remaps: list[tuple[str, str]] | None = None,
           allow_truncated: bool = False, wait_s: float = 2.0, serve_params: bool = True,
           stop: threading.Event | None = None,
           scan: RecordingScan | None = None, linger_s: float = 1.0,
           keys: KeyRing | None = None) -> ReplaySummary:
    """Republish the raw samples of ``path``.

    Parameters
    ----------
    session : zenoh.Session
        Open session.
    path : Path
        The recording (read once to validate, then streamed).
    speed : float or None
        Pace factor on the recorded timing (2 = twice as fast); None = as fast as possible.
    key_filters : list of str, optional
        Key expressions; a sample is replayed when its recorded key intersects one.
    remaps : list of (old, new)
        Key prefix rewrites applied after filtering.
    allow_truncated : bool
        Replay the complete chunks of a truncated file instead of refusing it.
    wait_s : float
        Wait up to this long for every output key to have a matching subscriber.
    serve_params : bool
        Serve recorded ``params`` metadata on their (remapped) queryable keys.
    stop : threading.Event, optional
        Set it to stop early.
    scan : RecordingScan, optional
        The result of :func:`scan_recording` if the caller already has it.
    linger_s : float
        Keep the session open this long after the last sample (``stop`` ends it early).
        Samples still queued for a slow subscriber keep flowing: Zenoh's close drains its
        queues only briefly, so a fast replay into a stalled node would otherwise lose its
        tail. The recorded parameters keep being served (a node that asks for them on its
        first chunk still gets an answer after a fast replay).
    keys : KeyRing, optional
        Sign every signal chunk anew (:func:`~gyro_ident.protocol.wire.resign_signals`,
        signing time = its publication) and every served params reply to a query with a
        nonce, with its gyro's key, for estimators that verify (``--keys``): a signed
        recording as recorded is refused by them as ``replayed``. Every gyro with signal
        chunks in the recording needs a key.

    Raises
    ------
    RecordingError
        Missing, non-MCAP, corrupt or (unless allowed) truncated recording.
    UsageError
        A bad speed or linger, or ``keys`` without the key of a recorded gyro.
    """
    if speed is not None and not (speed > 0 and speed < float("inf")):
        raise UsageError(f"--speed must be a positive finite number, got {speed}")
    if not 0 <= linger_s <= MAX_LINGER_S:
        raise UsageError(f"--linger must be between 0 and {MAX_LINGER_S:g} s, got {linger_s}")
    stop = stop or threading.Event()
    selection = _Selection(parse_key_filters(key_filters), remaps or [])
    if scan is None:
        scan = scan_recording(path, allow_truncated=allow_truncated)
    signer = None if keys is None else _Resigner(keys, [k for k in scan.raw_counts
                                                         if selection.selected(k)])
    outputs = _Outputs(session, selection, signer)
    if serve_params:
        outputs.serve(scan.metadata, keys)
    outputs.declare(scan.raw_counts, wait_s, stop)
    done = _stream(iter_recorded_samples(path, allow_truncated=allow_truncated), selection,
                   outputs, speed, stop)
    interrupted = stop.is_set()  # a stop while lingering does not cut the replay short
    if linger_s > 0:
        stop.wait(linger_s)
    outputs.undeclare()
    return ReplaySummary(scan, done.published, done.skipped, done.elapsed_s, done.span_s,
                         interrupted, frozenset(outputs.pubs.lost),
                         *(signer.counts() if signer else (0, 0)))


class _Resigner:
    """Signs recorded signal chunks anew with their gyros' keys (``replay --keys``)."""

    def __init__(self, keys: KeyRing, recorded_keys: list[str]) -> None:
        self.keys = keys
        for key in recorded_keys:  # every gyro with chunks needs its key, before anything
            gid = gyro_id_from_key(key)
            if gid is not None and key == signals_key(gid):
                keys.require(gid)
        self.resigned = 0
        self.not_resigned = 0

    def sample(self, sample: RawSample) -> RawSample:
        """``sample`` with its chunk signed now; other samples, and chunks that do not
        decode (they are refused as recorded), unchanged."""
        gid = gyro_id_from_key(sample.key)
        if gid is None or sample.key != signals_key(gid) or sample.kind == KIND_DELETE:
            return sample
        try:
            chunk = decode_signals(sample.payload)
            payload = resign_signals(chunk, self.keys.require(chunk.gyro_id), time.time_ns())
        except (SignalDecodeError, UsageError):
            self.not_resigned += 1
            return sample
        self.resigned += 1
        return dataclasses.replace(sample, payload=payload)

    def counts(self) -> tuple[int, int]:
        return self.resigned, self.not_resigned


def _serve(session: zenoh.Session, key: str, data: dict[str, str],
           keys: KeyRing | None) -> zenoh.Queryable[None]:
    payload = data["payload"].encode("utf-8")
    encoding = zenoh.Encoding(data.get("encoding") or "application/json")
    gid = gyro_id_from_key(key)
    secret = None if keys is None or gid is None else keys.get(gid)

    def on_query(query: zenoh.Query) -> None:
        asked = None if query.payload is None else query.payload.to_bytes()
        query.reply(key, payload, encoding=encoding,
                    attachment=params_reply_attachment(secret, gid or "", asked, payload))

    return session.declare_queryable(key, on_query)
