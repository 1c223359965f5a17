"""MCAP layout of gyro-ident recordings (no Zenoh here: pure file format).

A recording holds every Zenoh sample seen on the recorded key expression twice over:

* one **raw channel per key** (topic ``raw/<key>``, message encoding
  :data:`RAW_MESSAGE_ENCODING`, no schema, channel metadata ``zenoh_key=<key>``) whose
  message data is a :class:`RawSample` framed by :func:`pack_sample` - encoding string,
  attachment bytes, payload bytes, kind, priority, express and the lossless source
  timestamp, all bit-exact. This is what ``gyro-ident replay`` republishes;
* for samples whose encoding is JSON, a **JSON channel** (topic ``<key>``, message
  encoding ``json``, schema encoding ``jsonschema``) carrying the payload as is, with the
  JSON schema of the matching :mod:`gyro_ident.protocol.messages` model when the key's last segment
  names a known message (``rate``, ``truth``, ``status``) and the message validates against
  it, else a permissive schema (``{"type": "object"}``). Foxglove opens these directly.
  A JSON-encoded payload that is not a JSON object stays on the raw channel only.

Message timestamps: ``log_time`` is the receive time (ns since the Unix epoch),
``publish_time`` the Zenoh source timestamp when the sample had one (else the receive
time), ``sequence`` a per-key receive counter (0, 1, 2, ... on each raw channel).

Raw frame (little-endian), see :func:`pack_sample`::

    offset size  field
    0      4     magic b"ZSMP"
    4      1     frame version (1)
    5      1     kind (0 put, 1 delete)
    6      1     priority (Zenoh's numeric value, 1 real-time ... 7 background)
    7      1     flags: bit0 attachment present, bit1 timestamp present, bit2 express,
                 bit3 congestion control BLOCK
    8      2     E = length of the encoding string (UTF-8)
    10     2     T = length of the timestamp string (Zenoh's lossless "<ntp64>/<id hex>")
    12     4     A = length of the attachment
    16     E     encoding
    16+E   T     timestamp
    ...    A     attachment
    ...    rest  payload

Metadata records: ``gyro-ident`` (software and library versions, key expression, start
time, command line), one ``params <key>`` per parameter set obtained from a
``gyro/<id>/params`` queryable (``key``, ``encoding``, ``payload`` and, for a JSON object,
each field as ``param.<name>`` in JSON), and ``recording-stats`` (counts) at a clean stop.

Files are written in small chunks flushed regularly, so a recorder killed with SIGKILL
leaves a file whose complete chunks read back (:func:`iter_recorded_samples` with
``allow_truncated=True``).
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import struct
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from gyro_ident.errors import GyroIdentError

log = logging.getLogger(__name__)

#: MCAP message encoding of the raw channels.
RAW_MESSAGE_ENCODING = "zenoh-sample/1"
#: Prefix of the raw channels' topics (``raw/<key>``).
RAW_TOPIC_PREFIX = "raw/"
#: MCAP profile string written in the header.
PROFILE = "gyro-ident"
FRAME_MAGIC = b"ZSMP"
FRAME_VERSION = 1
_HEADER = struct.Struct("<4sBBBBHHI")

FLAG_ATTACHMENT = 0x01
FLAG_TIMESTAMP = 0x02
FLAG_EXPRESS = 0x04
FLAG_BLOCK = 0x08

KIND_PUT = 0
KIND_DELETE = 1
PRIORITY_DATA = 5

#: Key segment -> names of the :mod:`gyro_ident.protocol.messages` models it may carry.
KEY_MESSAGE_HINTS: Mapping[str, tuple[str, ...]] = {
    "rates": ("RateBatch",),
    "rate": ("RateMessage",),
    "truth": ("TruthMessage",),
    "status": ("EstimatorStatus", "SimStatus"),
    "params": ("ParamsMessage",),
    "last": ("RateMessage",),
}
PERMISSIVE_SCHEMA: Mapping[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "any JSON object",
    "description": "No gyro-ident message model matched this key or message.",
    "type": "object",
}
COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4,
                "zstd": CompressionType.ZSTD}


class RecordingError(GyroIdentError, ValueError):
    """A recording is missing, not an MCAP file, corrupt, truncated or malformed."""


@dataclass(frozen=True, slots=True)
class RawSample:
    """One Zenoh sample, as received: every field needed to republish it identically.

    Attributes
    ----------
    key : str
        Key expression the sample was published on.
    payload : bytes
        Payload bytes.
    encoding : str
        Zenoh encoding string (e.g. ``application/json``, ``zenoh/bytes``).
    attachment : bytes or None
        Attachment bytes (``None`` when the sample had none, ``b""`` when empty).
    kind : int
        :data:`KIND_PUT` or :data:`KIND_DELETE`.
    priority : int
        Zenoh priority value (1 real-time ... 7 background).
    express : bool
        Zenoh express flag.
    congestion_block : bool
        Whether the sample was published with congestion control BLOCK.
    timestamp : str or None
        Zenoh source timestamp in its lossless string form ``<ntp64>/<id hex>``.
    timestamp_ns : int or None
        The same timestamp in ns since the Unix epoch (``None`` without timestamp).
    """

    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None = None
    kind: int = KIND_PUT
    priority: int = PRIORITY_DATA
    express: bool = False
    congestion_block: bool = False
    timestamp: str | None = None
    timestamp_ns: int | None = None


@dataclass(frozen=True, slots=True)
class RecordedSample:
    """A :class:`RawSample` read back with its MCAP message times (ns) and sequence."""

    sample: RawSample
    log_time_ns: int
    publish_time_ns: int
    sequence: int


def pack_sample(sample: RawSample) -> bytes:
    """Frame a sample as the message data of a raw channel (layout in the module doc)."""
    enc = sample.encoding.encode("utf-8")
    ts = (sample.timestamp or "").encode("ascii")
    att = sample.attachment if sample.attachment is not None else b""
    if len(enc) > 0xFFFF or len(ts) > 0xFFFF:
        raise RecordingError("encoding or timestamp string longer than 65535 bytes")
    flags = ((FLAG_ATTACHMENT if sample.attachment is not None else 0)
             | (FLAG_TIMESTAMP if sample.timestamp is not None else 0)
             | (FLAG_EXPRESS if sample.express else 0)
             | (FLAG_BLOCK if sample.congestion_block else 0))
    head = _HEADER.pack(FRAME_MAGIC, FRAME_VERSION, sample.kind, sample.priority, flags,
                        len(enc), len(ts), len(att))
    return b"".join((head, enc, ts, att, sample.payload))


def unpack_sample(key: str, data: bytes, publish_time_ns: int | None = None) -> RawSample:
    """Inverse of :func:`pack_sample`; raises :class:`RecordingError` on a bad frame."""
    if len(data) < _HEADER.size:
        raise RecordingError(f"raw frame on {key!r} too short ({len(data)} bytes)")
    magic, version, kind, priority, flags, n_enc, n_ts, n_att = _HEADER.unpack_from(data)
    if magic != FRAME_MAGIC or version != FRAME_VERSION:
        raise RecordingError(f"raw frame on {key!r}: bad magic/version {magic!r}/{version}")
    pos = _HEADER.size
    if pos + n_enc + n_ts + n_att > len(data):
        raise RecordingError(f"raw frame on {key!r}: field lengths exceed the frame")
    enc = data[pos:pos + n_enc].decode("utf-8")
    pos += n_enc
    ts = data[pos:pos + n_ts].decode("ascii") if flags & FLAG_TIMESTAMP else None
    pos += n_ts
    att = data[pos:pos + n_att] if flags & FLAG_ATTACHMENT else None
    pos += n_att
    return RawSample(key=key, payload=data[pos:], encoding=enc, attachment=att, kind=kind,
                     priority=priority, express=bool(flags & FLAG_EXPRESS),
                     congestion_block=bool(flags & FLAG_BLOCK), timestamp=ts,
                     timestamp_ns=publish_time_ns if ts is not None else None)


def is_json_encoding(encoding: str) -> bool:
    """Whether a Zenoh encoding string denotes JSON (``application/json[;schema]`` etc.)."""
    mime = encoding.split(";", 1)[0].strip().lower()
    return mime in ("application/json", "text/json") or mime.endswith("+json")


def _message_models() -> dict[str, Any]:
    """The models of :data:`gyro_ident.protocol.messages.MESSAGES` by class name ({} if absent)."""
    try:
        from gyro_ident.protocol.messages import MESSAGES
    except ImportError:
        return {}
    return {model.__name__: model for model in MESSAGES.values()}


def match_message_model(key: str, payload: bytes,
                        models: Mapping[str, Any] | None = None) -> Any | None:
    """The :mod:`gyro_ident.protocol.messages` model a JSON payload on ``key`` validates against.

    Candidates come from the key's last segment (:data:`KEY_MESSAGE_HINTS`); returns
    ``None`` when no candidate exists or none validates.
    """
    models = _message_models() if models is None else models
    for name in KEY_MESSAGE_HINTS.get(key.rsplit("/", 1)[-1], ()):
        model = models.get(name)
        if model is None:
            continue
        try:
            model.model_validate_json(payload)
        except ValueError:
            continue
        return model
    return None


def schema_of(model: Any | None) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of a message model, or of the permissive schema.

    A model's schema is the text of ``docs/schemas/<name>.json``
    (:func:`gyro_ident.protocol.messages.schema_texts`).
    """
    if model is None:
        return "permissive", json.dumps(PERMISSIVE_SCHEMA).encode()
    from gyro_ident.protocol.messages import MESSAGES, schema_texts

    for file_stem, candidate in MESSAGES.items():
        if candidate is model:
            text = schema_texts()[f"{file_stem}.json"]
            return f"gyro_ident.protocol.messages.{model.__name__}", text.encode("utf-8")
    schema = model.model_json_schema(mode="serialization")
    return f"gyro_ident.protocol.messages.{model.__name__}", json.dumps(schema).encode()


@dataclass
class WriterStats:
    """Counts kept by :class:`RecordingWriter` (messages per key, raw and JSON)."""

    raw: Counter[str] = field(default_factory=Counter)
    json: Counter[str] = field(default_factory=Counter)
    json_invalid: Counter[str] = field(default_factory=Counter)
    chunks_flushed: int = 0

    @property
    def total(self) -> int:
        """Number of raw messages written."""
        return sum(self.raw.values())


class RecordingWriter:
    """Writes :class:`RawSample` objects into an MCAP file in the layout of this module.

    Parameters
    ----------
    stream : binary file
        Open, writable, seekable file (``tell`` is used by the MCAP writer).
    chunk_size : int
        Chunk size in bytes (small chunks: little is lost when the recorder is killed).
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    flush_interval_s : float
        A chunk in progress is closed and flushed to the OS at least this often when
        :meth:`maybe_flush` is called.
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 64 * 1024,
                 compression: str = "zstd", flush_interval_s: float = 0.5) -> None:
        if compression not in COMPRESSIONS:
            raise RecordingError(f"unknown compression {compression!r}; "
                                 f"choose one of {sorted(COMPRESSIONS)}")
        if chunk_size <= 0 or flush_interval_s <= 0:
            raise RecordingError("chunk size and flush interval must be positive")
        self._stream = stream
        self._writer = Writer(stream, chunk_size=chunk_size,
                              compression=COMPRESSIONS[compression])
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self._raw_channels: dict[str, int] = {}
        self._seq: Counter[str] = Counter()
        self._json_channels: dict[tuple[str, str], int] = {}
        self._json_model: dict[str, Any | None] = {}
        self._schemas: dict[str, int] = {}
        self._schema_cache: dict[Any, tuple[str, bytes]] = {}
        self._models = _message_models()
        self.stats = WriterStats()

    def start(self, metadata: Mapping[str, str]) -> None:
        """Write the header and the ``gyro-ident`` metadata record, then flush."""
        self._writer.start(profile=PROFILE, library="gyro-ident")
        self._writer.add_metadata("gyro-ident", dict(metadata))
        self.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record (string map)."""
        self._writer.add_metadata(name, dict(data))

    def _raw_channel(self, key: str) -> int:
        cid = self._raw_channels.get(key)
        if cid is None:
            cid = self._writer.register_channel(
                topic=RAW_TOPIC_PREFIX + key, message_encoding=RAW_MESSAGE_ENCODING,
                schema_id=0, metadata={"zenoh_key": key, "layout": "gyro_ident.offline.recording"})
            self._raw_channels[key] = cid
        return cid

    def _json_channel(self, key: str, model: Any | None) -> int:
        cached = self._schema_cache.get(model)
        if cached is None:  # schema_of regenerates every schema: once per model only
            cached = self._schema_cache[model] = schema_of(model)
        name, data = cached
        cid = self._json_channels.get((key, name))
        if cid is None:
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(name=name, encoding="jsonschema", data=data)
                self._schemas[name] = sid
            cid = self._writer.register_channel(topic=key, message_encoding="json",
                                                schema_id=sid, metadata={"zenoh_key": key})
            self._json_channels[(key, name)] = cid
        return cid

    def _json_target(self, key: str, payload: bytes) -> int | None:
        """JSON channel for a JSON payload; None when it is not a JSON object (Foxglove
        needs objects), which then stays on the raw channel only."""
        try:
            is_object = isinstance(json.loads(payload), dict)
        except ValueError:
            is_object = False
        if not is_object:
            self.stats.json_invalid[key] += 1
            return None
        if key not in self._json_model:  # first JSON message on this key picks the schema
            self._json_model[key] = match_message_model(key, payload, self._models)
        model = self._json_model[key]
        if model is not None:
            try:
                model.model_validate_json(payload)
            except ValueError:
                model = None
        return self._json_channel(key, model)

    def write(self, sample: RawSample, log_time_ns: int) -> None:
        """Write one sample on its raw channel (and its JSON channel when JSON)."""
        key = sample.key
        publish = sample.timestamp_ns if sample.timestamp_ns is not None else log_time_ns
        seq = self._seq[key]
        self._seq[key] = seq + 1
        self._writer.add_message(self._raw_channel(key), log_time=log_time_ns,
                                 data=pack_sample(sample), publish_time=publish,
                                 sequence=seq & 0xFFFFFFFF)
        self.stats.raw[key] += 1
        if sample.kind == KIND_PUT and is_json_encoding(sample.encoding):
            cid = self._json_target(key, sample.payload)
            if cid is not None:
                self._writer.add_message(cid, log_time=log_time_ns, data=sample.payload,
                                         publish_time=publish, sequence=seq & 0xFFFFFFFF)
                self.stats.json[key] += 1

    def flush(self) -> None:
        """Close the chunk in progress and push everything to the operating system."""
        flush = getattr(self._writer, "flush", None)
        if flush is not None:  # mcap >= 1.2
            flush()
        else:  # older mcap: close the chunk through the writer's private method
            self._writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self._stream.flush()
        self.stats.chunks_flushed += 1
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        """:meth:`flush` when the flush interval has passed since the last flush."""
        if time.monotonic() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def finish(self) -> None:
        """Write the summary and footer (the file is then complete and indexed)."""
        self._writer.finish()
        self._stream.flush()


@dataclass
class RecordingScan:
    """What :func:`scan_recording` found in a file."""

    path: Path
    complete: bool
    raw_counts: Counter[str]
    json_counts: Counter[str]
    metadata: dict[str, dict[str, str]]
    start_ns: int | None
    end_ns: int | None
    error: str | None = None

    @property
    def n_raw(self) -> int:
        """Number of raw messages (samples) read."""
        return sum(self.raw_counts.values())


@dataclass
class _ReadState:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    error: str | None = None


def _records(path: Path, state: _ReadState, allow_truncated: bool) -> Iterator[Any]:
    """MCAP records of a file, CRCs checked; tolerant of a truncated/corrupt tail if asked."""
    if not path.is_file():
        raise RecordingError(f"recording {str(path)!r} does not exist or is not a file")
    with path.open("rb") as fh:
        reader = StreamReader(fh, validate_crcs=True)
        got_header = False
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    got_header = True
                elif isinstance(record, Footer):
                    state.complete = True
                yield record
        except Exception as err:  # mcap, struct, zstd/lz4 errors on a damaged file
            what = str(err) or type(err).__name__
            if not got_header and not isinstance(err, InvalidMagic) and _starts_mcap(path):
                raise RecordingError(f"{path}: an MCAP file that ends before its header "
                                     "record; was the recorder killed as it started?"
                                     ) from err
            if isinstance(err, InvalidMagic) or not got_header:
                raise RecordingError(f"{path}: not an MCAP file ({what})") from err
            state.error = (f"{path}: incomplete or corrupt after byte {fh.tell()} "
                           f"({what}); was the recorder killed?")
            if not allow_truncated:
                raise RecordingError(state.error + " (use --allow-truncated to read the "
                                     "complete chunks before that point)") from err
            _warn_once(state.error)


def _starts_mcap(path: Path) -> bool:
    """Whether the file begins with the MCAP magic."""
    with path.open("rb") as fh:
        return fh.read(len(MCAP0_MAGIC)) == MCAP0_MAGIC


@functools.lru_cache(maxsize=64)
def _warn_once(message: str) -> None:
    """Log a damaged recording's warning once per process (a command reads a file more
    than once: its parameters, then its chunks)."""
    log.warning("%s", message)


def _messages(path: Path, state: _ReadState,
              allow_truncated: bool) -> Iterator[tuple[Channel, Message]]:
    """(channel, message) pairs in file order; schemas, channels, metadata kept in state."""
    for record in _records(path, state, allow_truncated):
        if isinstance(record, Schema):
            state.schemas[record.id] = record
        elif isinstance(record, Channel):
            state.channels[record.id] = record
        elif isinstance(record, Metadata):
            state.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            channel = state.channels.get(record.channel_id)
            if channel is None:
                raise RecordingError(f"{path}: message on unknown channel {record.channel_id}")
            yield channel, record


def _raw_key(channel: Channel) -> str:
    return channel.metadata.get("zenoh_key") or channel.topic[len(RAW_TOPIC_PREFIX):]


def iter_recorded_samples(path: str | Path, *,
                          allow_truncated: bool = False) -> Iterator[RecordedSample]:
    """Raw samples of a recording in file (= receive) order.

    Parameters
    ----------
    path : str or Path
        The MCAP file.
    allow_truncated : bool
        Stop quietly (with a logged warning) at a truncated or corrupt tail instead of
        raising :class:`RecordingError`: every complete chunk before it is read.

    Raises
    ------
    RecordingError
        Missing file, not MCAP, a malformed raw frame, or (unless allowed) a truncated or
        corrupt file.
    """
    for channel, msg in _messages(Path(path), _ReadState(), allow_truncated):
        if channel.message_encoding == RAW_MESSAGE_ENCODING:
            sample = unpack_sample(_raw_key(channel), msg.data, msg.publish_time)
            yield RecordedSample(sample, msg.log_time, msg.publish_time, msg.sequence)


def scan_recording(path: str | Path, *, allow_truncated: bool = False) -> RecordingScan:
    """Read a whole recording once (every raw frame decoded): counts per key, time span,
    metadata, completeness. Raises like :func:`iter_recorded_samples`."""
    state = _ReadState()
    raw: Counter[str] = Counter()
    json_counts: Counter[str] = Counter()
    start: int | None = None
    end: int | None = None
    for channel, msg in _messages(Path(path), state, allow_truncated):
        if channel.message_encoding == RAW_MESSAGE_ENCODING:
            key = _raw_key(channel)
            unpack_sample(key, msg.data, msg.publish_time)
            raw[key] += 1
            start = msg.log_time if start is None else min(start, msg.log_time)
            end = msg.log_time if end is None else max(end, msg.log_time)
        else:
            json_counts[channel.topic] += 1
    return RecordingScan(Path(path), state.complete, raw, json_counts, state.metadata,
                         start, end, state.error)


def params_metadata(key: str, encoding: str, payload: bytes) -> dict[str, str]:
    """The ``params <key>`` metadata map of a parameter set received from a queryable."""
    data = {"key": key, "encoding": encoding}
    with contextlib.suppress(UnicodeDecodeError):
        text = payload.decode("utf-8")
        data["payload"] = text
        try:
            obj = json.loads(text)
        except ValueError:
            obj = None
        if isinstance(obj, dict):
            data.update({f"param.{k}": json.dumps(v) for k, v in obj.items()})
    return data


def format_counts(counts: Mapping[str, int], title: str) -> str:
    """A small per-key table for the commands' summaries."""
    lines = [title]
    width = max((len(k) for k in counts), default=3)
    for key in sorted(counts):
        lines.append(f"  {key:<{width}}  {counts[key]:>9d}")
    lines.append(f"  {'total':<{width}}  {sum(counts.values()):>9d}")
    return "\n".join(lines)
