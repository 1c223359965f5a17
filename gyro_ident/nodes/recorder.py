"""Zenoh side of ``gyro-ident record``: subscribe, queue, write MCAP (layout in
:mod:`gyro_ident.offline.recording`).

The subscriber callback converts each sample to a :class:`~gyro_ident.offline.recording.RawSample`
and puts it in a bounded FIFO; when the FIFO is full the callback blocks, which pushes
back on the (reliable, congestion-control BLOCK) publishers instead of dropping. One
writer thread (the caller's) drains the FIFO into the file, closing a small chunk at least
every ``flush_interval_s``. While recording it holds the liveliness token
``gyro/recorder/<node>/alive`` (``gyro-ident fleet status`` lists it). On stop the
subscriber is undeclared first and the FIFO is drained, so every received sample is
written (``received == written`` unless ``count`` capped the recording).
"""

from __future__ import annotations

import logging
import os
import platform
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import zenoh

from gyro_ident import __version__
from gyro_ident.offline.recording import (
    KIND_DELETE,
    KIND_PUT,
    PRIORITY_DATA,
    RawSample,
    RecordingError,
    RecordingWriter,
    params_metadata,
)
from gyro_ident.protocol.keys import gyro_id_from_key, node_alive_key, params_key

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
    """Outcome of :func:`record`."""

    path: Path
    received: int
    written: Counter[str]
    json_written: Counter[str]
    json_invalid: Counter[str]
    params_keys: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    discarded: int = 0  # received after --count was reached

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
                  count: int | None) -> str:
    """Validate the recorder's options before anything is opened; returns the canonical
    key expression.

    Raises
    ------
    RecordingError
        On an invalid key expression, a non-positive count or duration, or an output
        path whose directory does not exist.
    """
    try:
        canonical = str(zenoh.KeyExpr(key_expr))
    except zenoh.ZError as err:
        raise RecordingError(f"--key {key_expr!r}: not a key expression: {err}") from None
    if count is not None and count <= 0:
        raise RecordingError(f"--count must be positive, got {count}")
    if duration_s is not None and not duration_s > 0:
        raise RecordingError(f"--duration must be positive, got {duration_s}")
    if not out_path.parent.is_dir():
        raise RecordingError(f"cannot create {str(out_path)!r}: no such directory "
                             f"{str(out_path.parent)!r}")
    if out_path.is_dir():
        raise RecordingError(f"cannot create {str(out_path)!r}: it is a directory")
    return canonical


def record(session: zenoh.Session, out_path: Path, *, key_expr: str = "gyro/**",
           duration_s: float | None = None, count: int | None = None,
           stop: threading.Event | None = None, queue_size: int = 100_000,
           chunk_size: int = 64 * 1024, compression: str = "zstd",
           flush_interval_s: float = 0.5, params_timeout_s: float = 1.0,
           on_ready: Callable[[], None] | None = None,
           node: str | None = None) -> RecordSummary:
    """Record every sample on ``key_expr`` into ``out_path`` until a stop condition.

    Parameters
    ----------
    session : zenoh.Session
        Open session (from :func:`gyro_ident.nodes.session.open_session`).
    out_path : Path
        MCAP file to create (overwritten).
    key_expr : str
        Key expression to subscribe to.
    duration_s, count : float or int, optional
        Stop after this many seconds / after this many samples written.
    stop : threading.Event, optional
        Set it (e.g. from a signal handler) to stop cleanly.
    queue_size : int
        Capacity of the FIFO between the subscriber and the writer (samples).
    chunk_size, compression, flush_interval_s
        See :class:`~gyro_ident.offline.recording.RecordingWriter`.
    params_timeout_s : float
        Timeout of each ``gyro/<id>/params`` query (0 disables the queries).
    on_ready : callable, optional
        Called once the subscriber is declared.
    node : str, optional
        Recorder name of the liveliness token ``gyro/recorder/<node>/alive`` held while
        recording (default ``rec-<pid>``).
    """
    canonical = check_options(out_path, key_expr, duration_s, count)
    stop = stop or threading.Event()
    fifo: queue.Queue[tuple[RawSample, int]] = queue.Queue(maxsize=queue_size)
    received = [0]
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        item = (sample_from_zenoh(sample), time.time_ns())
        with lock:
            received[0] += 1
        fifo.put(item)  # blocks when full: back-pressure, never a drop

    try:
        fh = out_path.open("wb")
    except OSError as err:
        raise RecordingError(f"cannot create {str(out_path)!r}: {err}") from err
    t_start = time.monotonic()
    params = _ParamsFetcher(session, params_timeout_s)
    params_keys: list[str] = []
    discarded = 0
    with fh:
        writer = RecordingWriter(fh, chunk_size=chunk_size, compression=compression,
                                 flush_interval_s=flush_interval_s)
        writer.start(software_metadata(canonical))
        subscriber = session.declare_subscriber(canonical, on_sample)
        token = session.liveliness().declare_token(
            node_alive_key("recorder", node or f"rec-{os.getpid()}"))
        if canonical.startswith("gyro/"):
            params.ask("gyro/*/params")
        if on_ready is not None:
            on_ready()
        deadline = t_start + duration_s if duration_s is not None else None

        def write_one(item: tuple[RawSample, int]) -> None:
            sample, log_ns = item
            writer.write(sample, log_ns)
            gyro_id = gyro_id_from_key(sample.key)
            if gyro_id is not None:
                params.ask(params_key(gyro_id))

        def drain_params() -> None:
            while not params.results.empty():
                key, enc, payload = params.results.get()
                if key not in params_keys:
                    params_keys.append(key)
                    writer.add_metadata(f"params {key}", params_metadata(key, enc, payload))

        def done() -> bool:
            return count is not None and writer.stats.total >= count

        while not stop.is_set() and not done():
            if deadline is not None and time.monotonic() >= deadline:
                break
            try:
                write_one(fifo.get(timeout=0.05))
            except queue.Empty:
                pass
            drain_params()
            writer.maybe_flush()
        # Undeclare in a helper thread while this one keeps draining: a callback blocked
        # on a full FIFO can then finish, and nothing it received is lost.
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
                    break
                continue
            if done():
                discarded += 1  # beyond --count
            else:
                write_one(item)
        params.join(min(params_timeout_s, 2.0))
        drain_params()
        stats = writer.stats
        writer.add_metadata("recording-stats", {
            "received": str(received[0]), "written": str(stats.total),
            "discarded_after_count": str(discarded),
            **{f"count.{k}": str(v) for k, v in stats.raw.items()}})
        writer.finish()
    return RecordSummary(out_path, received[0], stats.raw, stats.json, stats.json_invalid,
                         params_keys, time.monotonic() - t_start, discarded)
