"""Binary wire format of the signal chunks on ``gyro/<id>/signals`` (pure: no Zenoh).

A payload is a fixed little-endian header, the gyro id, zero padding to a multiple of
8 bytes, then the drive block φ[0..n) and the sense block ϑ[0..n) as float32 or float64.
The optional Zenoh attachment carries the publisher's wall-clock publish time (for
latency measurements) and nothing the decoder needs. ``docs/wire-format.md`` is the
reference; this module is its implementation. :func:`encode_signals` writes version 2, or
version 3 (signed) when given the gyro's key; :func:`decode_signals` reads versions 1 to 3.

Header of version 2 (``struct`` format ``<4sHHBBHIQddddQd``, 72 bytes, then the id);
version 1 is the same without the last two fields (``<4sHHBBHIQdddd``, 56 bytes):

==========  ======  =====================================================================
offset      type    field
==========  ======  =====================================================================
0           4s      magic ``b"GYSG"``
4           u16     ``schema_version`` (:data:`SCHEMA_VERSION`)
6           u16     ``header_len``: bytes before the drive block (56 + id + padding)
8           u8      ``itemsize``: 4 (float32) or 8 (float64)
9           u8      ``time_unit``: 0 = seconds, 1 = τ (dimensionless time, τ = ω1 t)
10          u16     ``id_len``: bytes of the UTF-8 gyro id
12          u32     ``count`` n: samples per channel
16          u64     ``seq``: chunk sequence number, 0, 1, 2, … without gaps per gyro
24          f64     ``t0``: time of the first sample (in ``time_unit``)
32          f64     ``dt``: sample interval (in ``time_unit``), > 0
40          f64     ``p``: drive frequency ratio p = P/ω1 (9) (reference cos(pτ))
48          f64     ``omega1_rad_s``: ω1 in rad/s, NaN when unknown
56          u64     ``stream_epoch``: publisher stream id, random per publisher start;
                    0 = none (v2 only)
64          f64     ``drive_effort``: drive-force amplitude of the AGC for this chunk,
                    NaN when absent (v2 only)
72          bytes   gyro id (UTF-8), then zero padding to ``header_len``
==========  ======  =====================================================================

Version 3 (signed, ``<4sHHBBHIQddddQdQq``, 88 bytes, then the id) adds two fields after
``drive_effort`` and a trailer after the sense block:

==========  ======  =====================================================================
72          u64     ``key_id``: id of the gyro's key (:func:`gyro_ident.protocol.auth.key_id`)
80          i64     ``signed_ns``: the publisher's wall-clock time of signing, ns since 1970
88          bytes   gyro id (UTF-8), then zero padding to ``header_len``
end − 32    32 B    tag: HMAC-SHA256 under the gyro's key of every byte before it
==========  ======  =====================================================================

:func:`decode_signals` reads the two fields and checks the layout; the tag is verified
by :func:`gyro_ident.protocol.auth.authenticate`, which needs the key.

Limits: at most :data:`MAX_CHUNK_SAMPLES` samples per channel (a payload of at most
:data:`MAX_PAYLOAD_BYTES`); the decoder checks the announced count against its limit
before it touches the samples (kind ``too_large``), and the encoder refuses more.

Samples k = 0..n-1 are at t0 + k·dt; the drive channel is φ (gimbal angle, rad) and the
sense channel is ϑ (plate angle, rad), dimensionless angles of (10)-(11).

Decoding errors are :class:`SignalDecodeError` subclasses with a machine-readable
``kind`` (one of :data:`FAULT_KINDS`) so that a node can count each kind.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np
import numpy.typing as npt

from gyro_ident.errors import WireFormatError
from gyro_ident.protocol.auth import TAG_BYTES, key_id, mac
from gyro_ident.protocol.keys import gyro_id_from_key, validate_gyro_id

__all__ = [
    "FAULT_KINDS",
    "HEADER_FORMAT",
    "HEADER_FORMAT_V1",
    "HEADER_FORMAT_V3",
    "MAGIC",
    "MAX_CHUNK_SAMPLES",
    "MAX_PAYLOAD_BYTES",
    "READ_VERSIONS",
    "SCHEMA_VERSION",
    "SIGNED_VERSION",
    "NonFiniteSamplesError",
    "SignalChunk",
    "SignalDecodeError",
    "decode_signals",
    "encode_signals",
    "max_payload_bytes",
    "resign_signals",
    "signing_fields",
]

MAGIC = b"GYSG"
#: Version written by :func:`encode_signals`.
SCHEMA_VERSION = 2
#: Version written by :func:`encode_signals` when it signs.
SIGNED_VERSION = 3
#: Versions :func:`decode_signals` reads.
READ_VERSIONS = (1, 2, 3)
HEADER_FORMAT = "<4sHHBBHIQddddQd"
HEADER_FORMAT_V1 = "<4sHHBBHIQdddd"
HEADER_FORMAT_V3 = "<4sHHBBHIQddddQdQq"
_HEADER = struct.Struct(HEADER_FORMAT)
_HEADER_V1 = struct.Struct(HEADER_FORMAT_V1)
_HEADER_V3 = struct.Struct(HEADER_FORMAT_V3)
_HEADERS = {1: _HEADER_V1, 2: _HEADER, 3: _HEADER_V3}
#: Most samples per channel in one chunk (the simulator's ``--chunk`` limit too).
MAX_CHUNK_SAMPLES = 1 << 20


def max_payload_bytes(max_count: int = MAX_CHUNK_SAMPLES) -> int:
    """The largest valid payload of a chunk of at most ``max_count`` samples per channel
    (float64, version 3, the longest gyro id)."""
    return _HEADER_V3.size + 64 + 2 * 8 * int(max_count) + TAG_BYTES


#: Largest payload a valid chunk can have (float64, longest id).
MAX_PAYLOAD_BYTES = max_payload_bytes()
_ATTACHMENT = struct.Struct("<4sd")
_ATTACHMENT_MAGIC = b"GYTA"
_UNITS: dict[int, Literal["s", "tau"]] = {0: "s", 1: "tau"}
_UNIT_CODES = {v: k for k, v in _UNITS.items()}
_DTYPES: dict[int, Literal["float32", "float64"]] = {4: "float32", 8: "float64"}
#: item size -> (little-endian wire dtype, native dtype) of the samples.
_SAMPLE_DTYPES = {k: (np.dtype(v).newbyteorder("<"), np.dtype(v).newbyteorder("="))
                  for k, v in _DTYPES.items()}

TimeUnit = Literal["s", "tau"]
Dtype = Literal["float32", "float64"]

# --------------------------------------------------------------------------- errors

class SignalDecodeError(WireFormatError):
    """A signal payload cannot be decoded; ``kind`` says why (see :data:`FAULT_KINDS`)."""

    kind: ClassVar[str] = "bad_header"

    def __init__(self, message: str) -> None:
        super().__init__(f"{self.kind}: {message}")


class NonFiniteSamplesError(ValueError):
    """:func:`encode_signals`: a sample is NaN or infinite in the wire dtype (a float64
    beyond float32's range included)."""


class TruncatedError(SignalDecodeError):
    """Payload shorter than its header or than the sample blocks the header announces."""

    kind = "truncated"


class BadHeaderError(SignalDecodeError):
    """Wrong magic, inconsistent header length, bad id, bad time fields or unit code."""

    kind = "bad_header"


class SchemaVersionError(SignalDecodeError):
    """The header's schema version is not one of :data:`READ_VERSIONS`."""

    kind = "schema_version"


class TooLargeError(SignalDecodeError):
    """The header announces more samples than the decoder's limit."""

    kind = "too_large"


class DtypeError(SignalDecodeError):
    """Item size other than 4 (float32) or 8 (float64)."""

    kind = "dtype"


class LengthMismatchError(SignalDecodeError):
    """Payload longer than header + 2·count·itemsize, or an empty chunk."""

    kind = "length_mismatch"


class NonFiniteError(SignalDecodeError):
    """A sample is NaN or infinite."""

    kind = "nonfinite"


class KeyMismatchError(SignalDecodeError):
    """The header's gyro id differs from the ``<id>`` of the key it arrived on."""

    kind = "key_mismatch"


class BadAttachmentError(SignalDecodeError):
    """The attachment is present but is not a publish-time attachment."""

    kind = "bad_attachment"


#: Every ``kind`` a decode error can carry.
FAULT_KINDS: tuple[str, ...] = tuple(
    c.kind
    for c in (TruncatedError, BadHeaderError, SchemaVersionError, DtypeError, TooLargeError,
              LengthMismatchError, NonFiniteError, KeyMismatchError, BadAttachmentError)
)


# --------------------------------------------------------------------------- chunk

@dataclass(frozen=True, eq=False)
class SignalChunk:
    """One decoded signal chunk (arrays are read-only).

    Attributes
    ----------
    gyro_id, seq
        Gyro id and chunk sequence number.
    t0, dt, time_unit
        First-sample time and sample interval, in seconds (``"s"``) or τ (``"tau"``).
    p
        Drive frequency ratio p = P/ω1 (9); the drive reference is cos(pτ).
    omega1_rad_s
        ω1 in rad/s (None when unknown; then ``time_unit`` is ``"tau"``).
    drive, sense
        φ and ϑ samples, dtype ``dtype``.
    publish_time_unix_s
        Publisher wall-clock time from the attachment, or None.
    stream_epoch
        The publisher's stream id (version 2; None for version 1 or 0 on the wire).
    drive_effort
        Drive-force amplitude of the AGC for this chunk (version 2), or None.
    version
        Schema version of the payload.
    key_id, signed_ns
        The key id and signing time of a signed chunk (version 3), else None.
    """

    gyro_id: str
    seq: int
    t0: float
    dt: float
    time_unit: TimeUnit
    p: float
    omega1_rad_s: float | None
    drive: npt.NDArray[np.floating]
    sense: npt.NDArray[np.floating]
    publish_time_unix_s: float | None = None
    stream_epoch: int | None = None
    drive_effort: float | None = None
    version: int = SCHEMA_VERSION
    key_id: int | None = None
    signed_ns: int | None = None

    @property
    def count(self) -> int:
        """Samples per channel."""
        return int(self.drive.shape[0])

    @property
    def dtype(self) -> Dtype:
        """``"float32"`` or ``"float64"``."""
        return _DTYPES[self.drive.dtype.itemsize]

    def times(self) -> npt.NDArray[np.float64]:
        """Sample times t0 + k·dt, k = 0..count-1 (in ``time_unit``)."""
        return self.t0 + self.dt * np.arange(self.count, dtype=np.float64)


# --------------------------------------------------------------------------- encode

def encode_signals(
    *,
    gyro_id: str,
    seq: int,
    t0: float,
    dt: float,
    time_unit: TimeUnit,
    drive: npt.ArrayLike,
    sense: npt.ArrayLike,
    p: float,
    omega1_rad_s: float | None = None,
    dtype: Dtype = "float32",
    publish_time_unix_s: float | None = None,
    stream_epoch: int | None = None,
    drive_effort: float | None = None,
    version: int = SCHEMA_VERSION,
    key: bytes | None = None,
    signed_ns: int | None = None,
) -> tuple[bytes, bytes | None]:
    """Encode one chunk (schema version 2; 3, signed, with ``key``); returns
    ``(payload, attachment)``.

    The attachment is None unless ``publish_time_unix_s`` is given. ``stream_epoch``
    (1 … 2⁶⁴−1) names the publisher's stream (None: 0 on the wire, no epoch);
    ``drive_effort`` is the AGC's drive-force amplitude (None: NaN on the wire).
    ``version=1`` writes the old layout (for consumers and recordings of version 1;
    then neither of the two may be given). With ``key`` (the gyro's, 32 bytes) the
    chunk is signed (version 3, ``version`` ignored): its key id, ``signed_ns`` (default
    now, ns since 1970) and the HMAC-SHA256 tag.

    Raises
    ------
    ValueError
        If an argument cannot be represented (bad id, lengths differ, empty chunk,
        non-finite time fields or samples, unknown dtype or time unit).
    """
    validate_gyro_id(gyro_id)
    if dtype not in _DTYPES.values():
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    if time_unit not in _UNIT_CODES:
        raise ValueError(f"time_unit must be 's' or 'tau', got {time_unit!r}")
    np_dtype = np.dtype(dtype).newbyteorder("<")
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported below
        d = np.ascontiguousarray(drive, dtype=np_dtype).reshape(-1)
        s = np.ascontiguousarray(sense, dtype=np_dtype).reshape(-1)
    _check_encode_samples(d, s)
    _check_encode_header(seq, t0, dt, p, omega1_rad_s)
    version = _encode_version(version, key, stream_epoch, drive_effort)
    payload = _encode_payload(
        gyro_id=gyro_id, version=version, unit_code=_UNIT_CODES[time_unit], seq=seq, t0=t0,
        dt=dt, p=p, omega1_rad_s=omega1_rad_s, stream_epoch=stream_epoch,
        drive_effort=drive_effort, key=key, signed_ns=signed_ns, d=d, s=s)
    attachment = (
        None
        if publish_time_unix_s is None
        else _ATTACHMENT.pack(_ATTACHMENT_MAGIC, float(publish_time_unix_s))
    )
    return payload, attachment


def _check_encode_samples(d: npt.NDArray[np.floating], s: npt.NDArray[np.floating]) -> None:
    """Check the wire-dtype sample blocks ``d`` and ``s`` of :func:`encode_signals`.

    Raises
    ------
    ValueError
        If their lengths differ, the length is not 1..:data:`MAX_CHUNK_SAMPLES`, or a
        sample is not finite (:class:`NonFiniteSamplesError`; checked in that order).
    """
    if d.shape != s.shape:
        raise ValueError(f"drive and sense lengths differ: {d.shape[0]} != {s.shape[0]}")
    if d.shape[0] == 0 or d.shape[0] > MAX_CHUNK_SAMPLES:
        raise ValueError(f"chunk length must be 1..{MAX_CHUNK_SAMPLES}, got {d.shape[0]}")
    if not (np.isfinite(d).all() and np.isfinite(s).all()):
        raise NonFiniteSamplesError("samples must be finite (after conversion to the wire "
                                    "dtype)")


def _check_encode_header(
    seq: int, t0: float, dt: float, p: float, omega1_rad_s: float | None
) -> None:
    """Check the numeric header fields given to :func:`encode_signals`.

    Raises
    ------
    ValueError
        If ``seq`` is not a u64, ``t0``/``dt`` are not finite with ``dt`` > 0, ``p`` is
        not finite > 0, or ``omega1_rad_s`` is neither None nor finite > 0 (in that order).
    """
    if seq < 0 or seq >= 1 << 64:
        raise ValueError(f"seq must be a 64-bit unsigned integer, got {seq}")
    if not (math.isfinite(t0) and math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"t0 must be finite and dt finite and > 0 (got t0={t0}, dt={dt})")
    if not (math.isfinite(p) and p > 0.0):
        raise ValueError(f"p must be finite and > 0, got {p}")
    if omega1_rad_s is not None and not (math.isfinite(omega1_rad_s) and omega1_rad_s > 0):
        raise ValueError(f"omega1_rad_s must be finite and > 0, got {omega1_rad_s}")


def _encode_version(
    version: int, key: bytes | None, stream_epoch: int | None, drive_effort: float | None
) -> int:
    """The schema version :func:`encode_signals` writes: :data:`SIGNED_VERSION` when
    ``key`` is given, else ``version``, checked with the fields it must (not) carry.

    Raises
    ------
    ValueError
        If the version is not readable, is 3 without ``key``, is 1 with ``stream_epoch``
        or ``drive_effort``, or either of those two is out of range (in that order).
    """
    if key is not None:
        version = SIGNED_VERSION
    if version not in READ_VERSIONS:
        raise ValueError(f"version must be one of {READ_VERSIONS}, got {version}")
    if version == SIGNED_VERSION and key is None:
        raise ValueError("version 3 is written with the gyro's key (key=...)")
    if version == 1 and (stream_epoch is not None or drive_effort is not None):
        raise ValueError("version 1 has no stream_epoch and no drive_effort")
    if stream_epoch is not None and not 0 < stream_epoch < 1 << 64:
        raise ValueError(f"stream_epoch must be 1..2**64-1, got {stream_epoch}")
    if drive_effort is not None and not math.isfinite(drive_effort):
        raise ValueError(f"drive_effort must be finite, got {drive_effort}")
    return version


def _encode_payload(
    *,
    gyro_id: str,
    version: int,
    unit_code: int,
    seq: int,
    t0: float,
    dt: float,
    p: float,
    omega1_rad_s: float | None,
    stream_epoch: int | None,
    drive_effort: float | None,
    key: bytes | None,
    signed_ns: int | None,
    d: npt.NDArray[np.floating],
    s: npt.NDArray[np.floating],
) -> bytes:
    """The payload of validated fields: header of ``version``, id, padding, the sample
    blocks ``d`` and ``s`` (wire dtype), and the tag when ``key`` is given."""
    gid = gyro_id.encode("utf-8")
    head = _HEADERS[version]
    header_len = -(-(head.size + len(gid)) // 8) * 8
    fields: tuple[object, ...] = (
        MAGIC, version, header_len, d.dtype.itemsize, unit_code,
        len(gid), d.shape[0], seq, float(t0), float(dt), float(p),
        math.nan if omega1_rad_s is None else float(omega1_rad_s))
    if version >= 2:
        fields += (0 if stream_epoch is None else int(stream_epoch),
                   math.nan if drive_effort is None else float(drive_effort))
    if key is not None:
        fields += (key_id(key), time.time_ns() if signed_ns is None else int(signed_ns))
    header = head.pack(*fields)
    pad = b"\0" * (header_len - head.size - len(gid))
    payload = b"".join((header, gid, pad, d.tobytes(), s.tobytes()))
    if key is not None:
        payload += mac(key, payload)
    return payload


# --------------------------------------------------------------------------- decode

def _decode_attachment(attachment: bytes | None) -> float | None:
    if attachment is None:
        return None
    if len(attachment) != _ATTACHMENT.size:
        raise BadAttachmentError(f"attachment of {len(attachment)} bytes, expected "
                                 f"{_ATTACHMENT.size}")
    magic, t_pub = _ATTACHMENT.unpack(attachment)
    if magic != _ATTACHMENT_MAGIC or not math.isfinite(t_pub):
        raise BadAttachmentError("attachment is not a publish-time attachment")
    return float(t_pub)


def signing_fields(payload: bytes | bytearray | memoryview) -> tuple[int, int | None]:
    """``(version, key_id)`` read from a payload's header alone, without decoding it:
    the key id of a version-3 header long enough to hold it, else None; version 0 for
    a payload too short or without the magic. What
    :func:`gyro_ident.protocol.auth.screen` judges before a chunk is queued."""
    buf = memoryview(payload).cast("B")
    if len(buf) < 6 or bytes(buf[:4]) != MAGIC:
        return 0, None
    version = int.from_bytes(buf[4:6], "little")
    if version < SIGNED_VERSION or len(buf) < _HEADER_V3.size:
        return version, None
    return version, int(_HEADER_V3.unpack_from(buf, 0)[14])


def _decode_preamble(buf: memoryview) -> struct.Struct:
    """The header struct of the payload ``buf`` (bytes), judged by its magic and version
    and checked to fit in ``buf``.

    Raises
    ------
    BadHeaderError, TruncatedError, SchemaVersionError
        Bad magic, ``buf`` shorter than the version field or the header, or a version
        not in :data:`READ_VERSIONS`.
    """
    if len(buf) < 6:
        if len(buf) >= 4 and bytes(buf[:4]) != MAGIC:
            raise BadHeaderError(f"bad magic {bytes(buf[:4])!r}")
        raise TruncatedError(f"{len(buf)} bytes, shorter than the header")
    if bytes(buf[:4]) != MAGIC:
        raise BadHeaderError(f"bad magic {bytes(buf[:4])!r}, expected {MAGIC!r}")
    version = int.from_bytes(buf[4:6], "little")
    head = _HEADERS.get(version)
    if head is None:
        raise SchemaVersionError(f"schema version {version}, this decoder reads "
                                 f"{', '.join(map(str, READ_VERSIONS))}")
    if len(buf) < head.size:
        raise TruncatedError(f"{len(buf)} bytes, shorter than the {head.size}-byte header")
    return head


def _check_layout(
    size: int, head_size: int, header_len: int, itemsize: int, unit_code: int, id_len: int
) -> None:
    """Check the layout fields of a header of ``head_size`` bytes in a payload of
    ``size`` bytes.

    Raises
    ------
    DtypeError, BadHeaderError, TruncatedError
        Unknown item size, unknown time unit code, ``header_len`` other than
        ``head_size + id_len`` rounded up to 8, or a payload shorter than ``header_len``
        (checked in that order).
    """
    if itemsize not in _DTYPES:
        raise DtypeError(f"item size {itemsize}, expected 4 (float32) or 8 (float64)")
    if unit_code not in _UNITS:
        raise BadHeaderError(f"unknown time unit code {unit_code}")
    expected_header = -(-(head_size + id_len) // 8) * 8
    if header_len != expected_header:
        raise BadHeaderError(f"header_len {header_len} inconsistent with id length "
                             f"{id_len} (expected {expected_header})")
    if size < header_len:
        raise TruncatedError(f"{size} bytes, shorter than the {header_len}-byte header")


def _decode_gyro_id(buf: memoryview, start: int, id_len: int) -> str:
    """The valid gyro id in ``buf[start:start + id_len]`` (UTF-8).

    Raises
    ------
    BadHeaderError
        If the bytes are not UTF-8 or not a valid gyro id.
    """
    try:
        return validate_gyro_id(bytes(buf[start:start + id_len]).decode())
    except (UnicodeDecodeError, ValueError) as err:
        raise BadHeaderError(f"bad gyro id: {err}") from None


def _check_header_values(t0: float, dt: float, p: float, omega1: float, effort: float) -> None:
    """Check the float header fields (``effort`` NaN when the version has none).

    Raises
    ------
    BadHeaderError
        If ``t0``/``dt`` are not finite with ``dt`` > 0, ``p`` is not finite > 0,
        ``omega1`` is neither NaN nor finite > 0, or ``effort`` is infinite (in that
        order).
    """
    if not (math.isfinite(t0) and math.isfinite(dt) and dt > 0.0):
        raise BadHeaderError(f"t0 must be finite and dt finite and > 0 (t0={t0}, dt={dt})")
    if not (math.isfinite(p) and p > 0.0):
        raise BadHeaderError(f"p must be finite and > 0 (p={p})")
    if not (math.isnan(omega1) or (math.isfinite(omega1) and omega1 > 0.0)):
        raise BadHeaderError(f"omega1_rad_s must be NaN or finite > 0 ({omega1})")
    if not (math.isnan(effort) or math.isfinite(effort)):
        raise BadHeaderError(f"drive_effort must be NaN or finite ({effort})")


def _check_count(count: int, max_count: int, body: int, itemsize: int) -> None:
    """Check the announced ``count`` against ``max_count`` and the ``body`` bytes
    between header and trailer; touches no sample.

    Raises
    ------
    LengthMismatchError, TooLargeError, TruncatedError
        An empty chunk, more than ``max_count`` samples, a body shorter or longer than
        ``2 * count * itemsize`` (checked in that order).
    """
    if count == 0:
        raise LengthMismatchError("empty chunk (count = 0)")
    if count > max_count:
        raise TooLargeError(f"{count} samples per channel, the limit is {max_count}")
    expected_body = 2 * count * itemsize
    if body < expected_body:
        raise TruncatedError(f"{body} sample bytes, header announces {expected_body}")
    if body > expected_body:
        raise LengthMismatchError(f"{body} sample bytes, header announces {expected_body}")


def _decode_samples(
    buf: memoryview, itemsize: int, count: int, header_len: int
) -> npt.NDArray[np.floating]:
    """The ``2 * count`` samples at ``header_len`` in ``buf``, drive then sense, as one
    aligned, native, read-only array.

    Raises
    ------
    NonFiniteError
        If a sample is NaN or infinite.
    """
    wire_dtype, native_dtype = _SAMPLE_DTYPES[itemsize]
    samples = np.frombuffer(buf, dtype=wire_dtype, count=2 * count, offset=header_len)
    samples = samples.astype(native_dtype, copy=True)  # aligned, native
    if not np.isfinite(samples).all():
        bad = int(np.count_nonzero(~np.isfinite(samples)))
        raise NonFiniteError(f"{bad} of {2 * count} samples are NaN or infinite")
    samples.setflags(write=False)
    return samples


def decode_signals(
    payload: bytes | bytearray | memoryview,
    attachment: bytes | None = None,
    *,
    key: str | None = None,
    max_count: int = MAX_CHUNK_SAMPLES,
) -> SignalChunk:
    """Decode one payload (and optional attachment) into a :class:`SignalChunk`.

    Parameters
    ----------
    payload, attachment
        The sample's payload and attachment bytes.
    key
        The key the sample arrived on; when given, its ``<id>`` must equal the header's.
    max_count
        Most samples per channel accepted (checked before the samples are read).

    Raises
    ------
    SignalDecodeError
        A subclass whose ``kind`` names the fault (see :data:`FAULT_KINDS`).
    """
    buf = memoryview(payload).cast("B")
    head = _decode_preamble(buf)
    fields = head.unpack_from(buf, 0)
    (_, version, header_len, itemsize, unit_code, id_len, count, seq, t0, dt, p,
     omega1) = fields[:12]
    epoch, effort = (fields[12], fields[13]) if version >= 2 else (0, math.nan)
    kid, signed = (int(fields[14]), int(fields[15])) if version >= 3 else (None, None)
    trailer = TAG_BYTES if version >= 3 else 0
    _check_layout(len(buf), head.size, header_len, itemsize, unit_code, id_len)
    gyro_id = _decode_gyro_id(buf, head.size, id_len)
    _check_header_values(t0, dt, p, omega1, effort)
    _check_count(count, max_count, len(buf) - header_len - trailer, itemsize)
    if key is not None and gyro_id_from_key(key) != gyro_id:
        raise KeyMismatchError(f"header gyro id {gyro_id!r} arrived on key {key!r}")
    publish_time = _decode_attachment(attachment)
    samples = _decode_samples(buf, itemsize, count, header_len)
    return SignalChunk(
        gyro_id=gyro_id,
        seq=int(seq),
        t0=float(t0),
        dt=float(dt),
        time_unit=_UNITS[unit_code],
        p=float(p),
        omega1_rad_s=None if math.isnan(omega1) else float(omega1),
        drive=samples[:count],
        sense=samples[count:],
        publish_time_unix_s=publish_time,
        stream_epoch=int(epoch) or None,
        drive_effort=None if math.isnan(effort) else float(effort),
        version=version,
        key_id=kid,
        signed_ns=signed,
    )


def resign_signals(c: SignalChunk, key: bytes, signed_ns: int) -> bytes:
    """The payload of the decoded chunk ``c`` signed again (version 3) with ``key`` at
    ``signed_ns``: every header field and sample kept, the key id, signing time and tag
    new (``gyro-ident replay --keys``: a recording made fresh for estimators that
    verify)."""
    out, _ = encode_signals(
        gyro_id=c.gyro_id, seq=c.seq, t0=c.t0, dt=c.dt, time_unit=c.time_unit,
        drive=c.drive, sense=c.sense, p=c.p, omega1_rad_s=c.omega1_rad_s, dtype=c.dtype,
        stream_epoch=c.stream_epoch, drive_effort=c.drive_effort, key=key,
        signed_ns=signed_ns)
    return out
