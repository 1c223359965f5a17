"""Zenoh side of ``gyro-ident record``: subscribe, queue, write MCAP (layout in
:mod:`gyro_ident.offline.recording`).

The subscriber callback converts each sample to a :class:`~gyro_ident.offline.recording.RawSample`
and puts it, with its receive time, in a bounded FIFO; when the FIFO is full the callback
blocks, which pushes back on the (reliable, congestion-control BLOCK) publishers instead
of dropping. One writer thread (the caller's) waits for the first sample (at most
``first_message_timeout_s``), creates the file then, and drains the FIFO into it,
closing a small chunk at least every ``flush_interval_s``. A ``duration_s`` limit is a
window of receive times starting at the first sample's. While recording it holds the
liveliness token ``gyro/recorder/<node>/alive`` (``gyro-ident fleet status`` lists it).
On stop the subscriber is undeclared first and the FIFO is drained, so every received
sample is written (``received == written`` unless ``count`` or ``duration_s`` capped the
recording: the others are counted, in ``beyond_count`` and ``after_window``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO

import zenoh

from gyro_ident import __version__
from gyro_ident.nodes.session import zenoh_reason
from gyro_ident.offline.recording import (
    KIND_DELETE,
    KIND_PUT,
    PRIORITY_DATA,
    RawSample,
    RecordingError,
    RecordingWriter,
    params_metadata,
)
from gyro_ident.protocol.keys import (
    EVERYTHING,
    KEY_ROOT,
    PARAMS_PATTERN,
    gyro_id_from_key,
    node_alive_key,
    params_key,
)

log = logging.getLogger(__name__)

#: Zenoh priorities by their numeric value (the value stored in a raw frame).
PRIORITIES: dict[int, zenoh.Priority] = {
    1: zenoh.Priority.REAL_TIME, 2: zenoh.Priority.INTERACTIVE_HIGH,
    3: zenoh.Priority.INTERACTIVE_LOW, 4: zenoh.Priority.DATA_HIGH, 5: zenoh.Priority.DATA,
    6: zenoh.Priority.DATA_LOW, 7: zenoh.Priority.BACKGROUND,
}


def priority_value(priority: zenoh.Priority) -> int:
    """Numeric value of a Zenoh priority (Priority objects are not hashable)."""
    for value, candidate in PRIORITIES.items():
        if candidate == priority:
            return value
    return PRIORITY_DATA

def sample_from_zenoh(sample: zenoh.Sample) -> RawSample:
    """Every republishable field of a received Zenoh sample, bit-exact."""
    ts = sample.timestamp
    att = sample.attachment
    return RawSample(
        key=str(sample.key_expr),
        payload=sample.payload.to_bytes(),
        encoding=str(sample.encoding),
        attachment=att.to_bytes() if att is not None else None,
        kind=KIND_DELETE if sample.kind == zenoh.SampleKind.DELETE else KIND_PUT,
        priority=priority_value(sample.priority),
        express=bool(sample.express),
        congestion_block=sample.congestion_control == zenoh.CongestionControl.BLOCK,
        timestamp=str(ts) if ts is not None else None,
        timestamp_ns=ts.get_time_as_ntp64().as_nanos() if ts is not None else None,
    )


def _version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


def software_metadata(key_expr: str) -> dict[str, str]:
    """The ``gyro-ident`` metadata record: versions, key expression, start, command line."""
    return {
        "software": "gyro-ident",
        "software_version": __version__,
        "mcap_version": _version("mcap"),
        "zenoh_version": _version("eclipse-zenoh"),
        "python_version": platform.python_version(),
        "key_expr": key_expr,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command_line": " ".join(sys.argv),
    }


@dataclass
class RecordSummary:
    """Outcome of :func:`record`.

    Attributes
    ----------
    path : Path
        The recording (not written when no sample arrived: ``first_wait_s`` is None).
    received : int
        Samples the subscriber received.
    written, json_written, json_invalid : Counter
        Per key: raw samples written, their JSON copies, JSON-encoded payloads that are
        not a JSON object (raw channel only).
    params_keys : list of str
        Parameter sets stored as metadata.
    first_wait_s : float or None
        Seconds from subscribing to the first sample; None when none arrived.
    span_s : float
        Receive time of the last sample written minus that of the first (0 for one).
    beyond_count, after_window : int
        Samples received but not written: after ``count`` was reached, after the
        ``duration_s`` window (those received after a vain wait for a first sample are
        only in ``received``).
    stopped_by : str
        ``"duration"``, ``"count"``, ``"signal"`` (the ``stop`` event) or
        ``"first-message-timeout"``.
    """

    path: Path
    received: int
    written: Counter[str]
    json_written: Counter[str]
    json_invalid: Counter[str]
    params_keys: list[str] = field(default_factory=list)
    first_wait_s: float | None = None
    span_s: float = 0.0
    beyond_count: int = 0
    after_window: int = 0
    stopped_by: str = "signal"

    @property
    def total_written(self) -> int:
        """Raw samples written."""
        return sum(self.written.values())


class _ParamsFetcher:
    """Queries ``gyro/<id>/params`` once per gyro id seen, in background threads."""

    def __init__(self, session: zenoh.Session, timeout_s: float) -> None:
        self._session = session
        self._timeout_s = timeout_s
        self._asked: set[str] = set()
        self.results: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []

    def ask(self, selector: str) -> None:
        if selector in self._asked or self._timeout_s <= 0:
            return
        self._asked.add(selector)
        thread = threading.Thread(target=self._query, args=(selector,), daemon=True)
        thread.start()
        self._threads.append(thread)

    def _query(self, selector: str) -> None:
        try:
            for reply in self._session.get(selector, timeout=self._timeout_s):
                if reply.ok is not None:
                    ok = reply.ok
                    self.results.put((str(ok.key_expr), str(ok.encoding), ok.payload.to_bytes()))
        except zenoh.ZError as err:  # session closing underneath us
            log.info("params query %s failed: %s", selector, err)

    def join(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))


def check_options(out_path: Path, key_expr: str, duration_s: float | None,
                  count: int | None, first_message_timeout_s: float | None = None, *,
                  overwrite: bool = False) -> str:
    """Validate the recorder's options before anything is opened; returns the canonical
    key expression.

    Raises
    ------
    RecordingError
        On an invalid key expression, a non-positive count, duration or first-message
        timeout, or an output path that cannot be created (no such directory, a
        directory, not writable) or that exists without ``overwrite``.
    """
    try:
        canonical = str(zenoh.KeyExpr(key_expr))
    except zenoh.ZError as err:
        raise RecordingError(f"--key {key_expr!r}: not a key expression: "
                             f"{zenoh_reason(str(err))}") from None
    if count is not None and count <= 0:
        raise RecordingError(f"--count must be positive, got {count}")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise RecordingError(f"--duration must be positive and finite, got {duration_s}")
    if first_message_timeout_s is not None and not (
            first_message_timeout_s > 0 and math.isfinite(first_message_timeout_s)):
        raise RecordingError("--first-message-timeout must be positive and finite, got "
                             f"{first_message_timeout_s}")
    parent = out_path.parent
    if not parent.is_dir():
        why = "not a directory" if parent.exists() else "no such directory"
        raise RecordingError(f"cannot create {str(out_path)!r}: {why} {str(parent)!r}")
    if out_path.is_dir():
        raise RecordingError(f"cannot create {str(out_path)!r}: it is a directory")
    if out_path.exists() and not out_path.is_file():
        raise RecordingError(f"cannot create {str(out_path)!r}: it is not a regular file "
                             "(a FIFO or a device: a recording is a file)")
    if out_path.exists() and not overwrite:
        raise RecordingError(f"{str(out_path)!r} exists: give --overwrite to replace it")
    if not os.access(parent, os.W_OK | os.X_OK) or (
            out_path.exists() and not os.access(out_path, os.W_OK)):
        raise RecordingError(f"cannot create {str(out_path)!r}: permission denied")
    return canonical


@dataclass(frozen=True)
class _Received:
    """A sample as the subscriber callback queued it, with its receive times."""

    sample: RawSample
    log_ns: int  # wall clock, ns since the Unix epoch: the MCAP log_time
    mono_s: float  # time.monotonic(): what the waits are measured on


def _wait_first(fifo: queue.Queue[_Received], stop: threading.Event,
                deadline: float | None) -> _Received | None:
    """The first queued sample, or None when ``stop`` is set or ``deadline`` passes."""
    while not stop.is_set():
        left = 0.05 if deadline is None else min(0.05, deadline - time.monotonic())
        try:
            return fifo.get(timeout=max(left, 0.0))
        except queue.Empty:
            if deadline is not None and time.monotonic() >= deadline:
                return None
    return None


def _undeclare_draining(subscriber: zenoh.Subscriber[None], token: zenoh.LivelinessToken,
                        fifo: queue.Queue[_Received],
                        take: Callable[[_Received], None]) -> None:
    """Undeclare in a helper thread while this one keeps handing queued samples to
    ``take``: a callback blocked on a full FIFO can then finish, and nothing it received
    is lost."""
    undeclared = threading.Event()

    def undeclare() -> None:
        subscriber.undeclare()
        token.undeclare()
        undeclared.set()

    threading.Thread(target=undeclare, name="record-undeclare", daemon=True).start()
    while True:
        try:
            item = fifo.get(timeout=0.05)
        except queue.Empty:
            if undeclared.is_set() and fifo.empty():
                return
            continue
        take(item)


class _Subscription:
    """The receiving side of a recording: the subscriber on the key expression, whose
    callback counts each sample in ``received`` and queues it with its receive times in
    ``fifo`` (blocking while the FIFO is full), and the liveliness token held alongside
    it; ``t_ready`` is the monotonic time once both are declared."""

    def __init__(self, session: zenoh.Session, key_expr: str, queue_size: int,
                 node: str) -> None:
        self.fifo: queue.Queue[_Received] = queue.Queue(maxsize=queue_size)
        self.received = 0
        self._lock = threading.Lock()
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)
        self._token = session.liveliness().declare_token(node_alive_key("recorder", node))
        self.t_ready = time.monotonic()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = _Received(sample_from_zenoh(sample), time.time_ns(), time.monotonic())
        with self._lock:
            self.received += 1
        self.fifo.put(item)  # blocks when full: back-pressure, never a drop

    def wait_first(self, stop: threading.Event, timeout_s: float | None) -> _Received | None:
        """The first queued sample, or None when ``stop`` is set or ``timeout_s`` seconds
        (None: no limit) pass from ``t_ready``."""
        return _wait_first(self.fifo, stop,
                           None if timeout_s is None else self.t_ready + timeout_s)

    def close(self, take: Callable[[_Received], None]) -> None:
        """Undeclare the subscriber and the token, handing every sample still queued or
        still arriving meanwhile to ``take`` (:func:`_undeclare_draining`)."""
        _undeclare_draining(self._subscriber, self._token, self.fifo, take)


def _written_path(out_path: Path, overwrite: bool) -> Path:
    """The file the recording is written to: ``out_path``, or when it replaces an
    existing one, ``.<name>.<pid>.part`` beside it, renamed over it once the recording
    is complete (a recorder killed meanwhile leaves the old file as it was, and the part
    file for ``--repair``)."""
    if overwrite and out_path.exists():
        return out_path.with_name(f".{out_path.name}.{os.getpid()}.part")
    return out_path


@contextlib.contextmanager
def _output(out_path: Path, sub: _Subscription, overwrite: bool) -> Iterator[IO[bytes]]:
    """The recording's file (:func:`_create`), closed after the block; a replacement's
    part file (:func:`_written_path`) then takes ``out_path``'s name, unless the block
    raised."""
    written = _written_path(out_path, overwrite)
    with _create(written, sub) as fh:
        yield fh
    if written != out_path:
        os.replace(written, out_path)


def _create(out_path: Path, sub: _Subscription) -> IO[bytes]:
    """``out_path`` created for writing (it must not exist); when it cannot be, ``sub``
    is closed, its queued samples dropped, and :class:`RecordingError` raised."""
    try:
        return out_path.open("xb")
    except FileExistsError:
        sub.close(lambda _: None)
        raise RecordingError(f"{str(out_path)!r} exists: give --overwrite to replace "
                             "it") from None
    except OSError as err:
        sub.close(lambda _: None)
        raise RecordingError(f"cannot create {str(out_path)!r}: {err}") from err


class _Recording:
    """The writing side of a recording from its first sample on: writes each sample it
    takes to ``writer`` unless the ``count`` is reached or the sample falls after the
    ``duration_s`` window (those are counted as beyond the count or after the window),
    asks the params fetcher for each gyro seen, stores the parameter sets it returns as
    metadata (``params_keys``), and tracks the span of the receive times written."""

    def __init__(self, writer: RecordingWriter, params: _ParamsFetcher, first: _Received,
                 first_wait_s: float, count: int | None, duration_s: float | None) -> None:
        self._writer = writer
        self._params = params
        self._count = count
        self.first_wait_s = first_wait_s
        self.params_keys: list[str] = []
        self._late: Counter[str] = Counter()  # received, not written: "count", "window"
        self._span = [first.log_ns, first.log_ns]  # earliest and latest receive time written
        self._window_end_ns = (None if duration_s is None
                               else first.log_ns + round(duration_s * 1e9))
        self._deadline = None if duration_s is None else first.mono_s + duration_s

    def start(self, metadata: dict[str, str], on_first: Callable[[float], None] | None) -> None:
        """Write the file header with ``metadata``, then call ``on_first`` (if any) with
        the seconds from subscribing to the first sample."""
        self._writer.start(metadata)
        if on_first is not None:
            on_first(self.first_wait_s)

    def _done(self) -> bool:
        return self._count is not None and self._writer.stats.total >= self._count

    def take(self, item: _Received) -> None:
        """Write ``item``, or count it as after the window or beyond the count."""
        if self._window_end_ns is not None and item.log_ns > self._window_end_ns:
            self._late["window"] += 1
            return
        if self._done():
            self._late["count"] += 1
            return
        self._writer.write(item.sample, item.log_ns)
        self._span[0] = min(self._span[0], item.log_ns)
        self._span[1] = max(self._span[1], item.log_ns)
        gyro_id = gyro_id_from_key(item.sample.key)
        if gyro_id is not None:
            self._params.ask(params_key(gyro_id))

    def _drain_params(self) -> None:
        while not self._params.results.empty():
            key, enc, payload = self._params.results.get()
            if key not in self.params_keys:
                self.params_keys.append(key)
                self._writer.add_metadata(f"params {key}", params_metadata(key, enc, payload))

    def run(self, first: _Received, fifo: queue.Queue[_Received],
            stop: threading.Event) -> str:
        """Take ``first``, then the samples of ``fifo`` (storing fetched parameter sets
        and flushing as due) until ``stop`` is set, ``count`` samples are written or the
        ``duration_s`` deadline passes; returns the stop reason (``"signal"``,
        ``"count"`` or ``"duration"``)."""
        self.take(first)
        while True:
            if stop.is_set():
                return "signal"
            if self._done():
                return "count"
            if self._deadline is not None and time.monotonic() >= self._deadline:
                return "duration"
            try:
                self.take(fifo.get(timeout=0.05))
            except queue.Empty:
                pass
            self._drain_params()
            self._writer.maybe_flush()

    def finish(self, out_path: Path, received: int, stopped_by: str) -> RecordSummary:
        """Store the parameter sets fetched so far and the ``recording-stats`` metadata,
        close the MCAP stream, and return the summary of the recording."""
        self._drain_params()
        stats = self._writer.stats
        span_s = (self._span[1] - self._span[0]) * 1e-9
        late = self._late
        self._writer.add_metadata("recording-stats", {
            "received": str(received), "written": str(stats.total),
            "beyond_count": str(late["count"]), "after_window": str(late["window"]),
            "stopped_by": stopped_by,
            "first_message_wait_s": f"{self.first_wait_s:.6f}", "span_s": f"{span_s:.9f}",
            **{f"count.{k}": str(v) for k, v in stats.raw.items()}})
        self._writer.finish()
        return RecordSummary(out_path, received, stats.raw, stats.json, stats.json_invalid,
                             self.params_keys, self.first_wait_s, span_s, late["count"],
                             late["window"], stopped_by)


def record(session: zenoh.Session, out_path: Path, *, key_expr: str = EVERYTHING,
           duration_s: float | None = None, count: int | None = None,
           stop: threading.Event | None = None, queue_size: int = 100_000,
           chunk_size: int = 64 * 1024, compression: str = "zstd",
           flush_interval_s: float = 0.5, params_timeout_s: float = 1.0,
           first_message_timeout_s: float | None = None,
           on_ready: Callable[[], None] | None = None,
           on_first: Callable[[float], None] | None = None,
           node: str | None = None, overwrite: bool = False) -> RecordSummary:
    """Record every sample on ``key_expr`` into ``out_path`` until a stop condition.

    The file is created at the first sample; ``duration_s`` counts from its receive time.

    Parameters
    ----------
    session : zenoh.Session
        Open session (from :func:`gyro_ident.nodes.session.open_session`).
    out_path : Path
        MCAP file to create once the first sample arrives (left untouched when none
        does); an existing file is refused unless ``overwrite``.
    key_expr : str
        Key expression to subscribe to.
    duration_s : float, optional
        Record the samples received within this many seconds of the first one (receive
        times, the MCAP ``log_time``); stop when that window has closed. Samples
        received later are counted in ``after_window``, not written.
    count : int, optional
        Stop after this many samples written (later ones: ``beyond_count``).
    stop : threading.Event, optional
        Set it (e.g. from a signal handler) to stop cleanly.
    queue_size : int
        Capacity of the FIFO between the subscriber and the writer (samples).
    chunk_size, compression, flush_interval_s
        See :class:`~gyro_ident.offline.recording.RecordingWriter`.
    params_timeout_s : float
        Timeout of each ``gyro/<id>/params`` query (0 disables the queries).
    first_message_timeout_s : float or None
        Give up when no sample arrived within this many seconds of subscribing (the
        summary then has ``first_wait_s`` None and no file is written); None waits
        without limit.
    on_ready, on_first : callable, optional
        Called once the subscriber is declared; with the seconds from subscribing to the
        first sample, once the file is created.
    node : str, optional
        Recorder name of the liveliness token ``gyro/recorder/<node>/alive`` held while
        recording (default ``rec-<pid>``).
    overwrite : bool
        Replace an existing ``out_path`` once complete (:func:`_written_path`); without
        it one is refused, never truncated.

    Raises
    ------
    RecordingError
        Bad options (:func:`check_options`) or an output file that cannot be created.
    """
    canonical = check_options(out_path, key_expr, duration_s, count, first_message_timeout_s,
                              overwrite=overwrite)
    stop = stop or threading.Event()
    params = _ParamsFetcher(session, params_timeout_s)
    sub = _Subscription(session, canonical, queue_size, node or f"rec-{os.getpid()}")
    if canonical.startswith(KEY_ROOT):
        params.ask(PARAMS_PATTERN)
    if on_ready is not None:
        on_ready()
    first = sub.wait_first(stop, first_message_timeout_s)
    if first is None:
        sub.close(lambda _: None)
        return RecordSummary(out_path, sub.received, Counter(), Counter(), Counter(),
                             stopped_by="signal" if stop.is_set() else "first-message-timeout")
    with _output(out_path, sub, overwrite) as fh:
        rec = _Recording(RecordingWriter(fh, chunk_size=chunk_size, compression=compression,
                                         flush_interval_s=flush_interval_s),
                         params, first, first.mono_s - sub.t_ready, count, duration_s)
        rec.start(software_metadata(canonical), on_first)
        stopped_by = rec.run(first, sub.fifo, stop)
        sub.close(rec.take)
        params.join(min(params_timeout_s, 2.0))
        summary = rec.finish(out_path, sub.received, stopped_by)
    return summary
