"""The conversions between estimator estimates and the rate messages (pure: no Zenoh).

:func:`rate_batch` turns one chunk's estimates into the :class:`RateBatch` payloads of
``gyro/<id>/rates`` (and each row's :class:`RateMessage` JSON), :func:`rate_message`
turns one estimate into a :class:`RateMessage`, and :func:`rates_of` reads the rate
messages of a sample of either key: every consumer (``sub``, ``record``'s report, the
ROS 2 bridge and export, the demo) calls it.

JSON has no NaN or infinity and :class:`~gyro_ident.protocol.messages.RateMessage` refuses
them. :func:`rate_message` therefore replaces every non-finite float of the estimate's
message fields (nested ones such as a warning's ``value`` included) by ``null`` and says
which fields it replaced, so that the caller can count them (the node as the fault
``nonfinite_output``, ``gyro-ident estimate`` in its summary line). A required field that
is not finite (``omega_z``, ``omega_z_std``, ``a1`` …) cannot be published: the result then
carries an ``error`` and no message (the node counts ``encode_error``).

A rate sample on Zenoh carries the latency attachment :data:`RATE_ATTACHMENT`,
``<4sdd`` = (``b"GYRL"``, publish time of the chunk that completed the estimate, publish
time of the estimate), wall-clock Unix seconds, followed by its signature when the
estimator holds the gyro's key.

Every producer of rate messages (``gyro-estimator``, ``gyro-ident estimate``) calls
:func:`rate_batch` or :func:`rate_message`; nothing else builds a rate message from an
estimate.

Validation at the edges. A batch row of an estimator record (``rate_fields()``) is
serialised from its fields without building a pydantic model: the estimator made every
value as its declared type, and a consumer validates what it receives (:func:`rates_of`);
a row given as a mapping is validated (:func:`rate_message`). The row is still held to what
the model requires: a non-finite value, a missing required field or a negative value of
a field the model bounds below by zero sends the row through :func:`rate_message` (the
model's own validation): it then goes out with the non-finite optional values as null,
or is left out with an error.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from operator import itemgetter
from typing import Any, NamedTuple, Protocol, cast

from pydantic import ValidationError
from pydantic_core import PydanticSerializationError, to_json

from gyro_ident.protocol.keys import rate_key, rate_output_gyro, rates_key
from gyro_ident.protocol.messages import MAX_BATCH_RATES, RateBatch, RateMessage

__all__ = [
    "RATE_ATTACHMENT",
    "BatchConversion",
    "EstimateLike",
    "RateConversion",
    "RowsLike",
    "decode_rate_attachment",
    "encode_rate_attachment",
    "omega1_of",
    "rate_batch",
    "rate_message",
    "rates_of",
]


class EstimateLike(Protocol):
    """Anything that can list its ``RateMessage`` fields (the estimator's ``Estimate``)."""

    def rate_fields(self) -> dict[str, Any]:
        """The message fields as a JSON-ready mapping (floats may be non-finite)."""
        ...


class RowsLike(Protocol):
    """Estimates kept as rows that list their ``RateMessage`` fields (the estimator's
    ``EstimateBatch``)."""

    def rate_fields_rows(self) -> list[dict[str, Any]]:
        """Each estimate's message fields as a JSON-ready mapping, oldest first."""
        ...


class RateConversion(NamedTuple):
    """Outcome of :func:`rate_message` (a named tuple: one is made per estimate).

    Attributes
    ----------
    message
        The message, or None when the estimate cannot be published.
    payload
        Compact UTF-8 JSON of ``message`` (None with it).
    nulled
        Dotted names of the fields whose non-finite values went out as null.
    error
        Why there is no message (a required field is not finite, or invalid).
    """

    message: RateMessage | None
    payload: bytes | None
    nulled: tuple[str, ...] = ()
    error: str | None = None


def _finite_or_none(data: Any, path: str, nulled: list[str]) -> Any:
    """``data`` with every non-finite float replaced by None; paths appended to ``nulled``."""
    if isinstance(data, float):
        if math.isfinite(data):
            return data
        nulled.append(path)
        return None
    if isinstance(data, dict):
        return {k: _finite_or_none(v, f"{path}.{k}" if path else str(k), nulled)
                for k, v in data.items()}
    if isinstance(data, list):
        return [_finite_or_none(v, f"{path}[{i}]", nulled) for i, v in enumerate(data)]
    return data


#: ``RateMessage.model_validate`` and ``model_dump_json().encode()`` without their Python
#: wrappers (the same validator and serializer; the JSON comes out as bytes directly): one
#: message per estimate, thousands per second on a fleet node.
_validate = RateMessage.__pydantic_validator__.validate_python
_to_json = RateMessage.__pydantic_serializer__.to_json


def rate_message(estimate: EstimateLike | Mapping[str, Any]) -> RateConversion:
    """Convert one estimate (or its field mapping) into a publishable :class:`RateMessage`.

    Parameters
    ----------
    estimate
        An object with ``rate_fields()`` (the estimator's ``Estimate``) or the mapping
        of message fields itself.

    Returns
    -------
    RateConversion
        The message and its JSON bytes, the fields published as null, or the error.
    """
    fields = dict(estimate) if isinstance(estimate, Mapping) else estimate.rate_fields()
    try:  # the common case: every value finite and valid, validated once
        msg = _validate(fields)
    except ValidationError:
        pass
    else:
        return RateConversion(msg, _to_json(msg))
    nulled: list[str] = []
    clean = _finite_or_none(fields, "", nulled)
    try:
        msg = RateMessage.model_validate(clean)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "message"
        what = (f"required field {where} is not finite" if where in nulled
                else f"{where}: {first['msg']}")
        return RateConversion(None, None, tuple(nulled), what)
    return RateConversion(msg, msg.model_dump_json().encode("utf-8"), tuple(nulled))


class BatchConversion(NamedTuple):
    """Outcome of :func:`rate_batch`.

    Attributes
    ----------
    payloads
        The :class:`RateBatch` JSON payloads, at most :data:`MAX_BATCH_RATES` rows each
        (none when no estimate could be published).
    rows
        Each published row's :class:`RateMessage` JSON, oldest first (the per-estimate
        messages of ``gyro/<id>/rate`` and of ``rate/last``).
    nulled
        (seq, dotted field names) of the rows whose non-finite values went out as null.
    errors
        (seq, why) of the estimates left out.
    sizes
        The rows of each payload.
    """

    payloads: tuple[bytes, ...]
    rows: tuple[bytes, ...]
    nulled: tuple[tuple[int, tuple[str, ...]], ...] = ()
    errors: tuple[tuple[int, str], ...] = ()
    sizes: tuple[int, ...] = ()


def _bounded_below(name: str) -> bool:
    field = RateMessage.model_fields[name]
    return any(getattr(m, "ge", None) == 0 for m in field.metadata)


#: The model's required fields and those it bounds below by zero (read off the model;
#: ``age_s`` is only in ``rate/last`` replies: a row without another of them takes the
#: model's validation).
_required = itemgetter(*(n for n, f in RateMessage.model_fields.items() if f.is_required()))
_nonnegative = itemgetter(*(n for n in RateMessage.model_fields
                            if _bounded_below(n) and n != "age_s"))


def _fast_row(fields: Mapping[str, Any]) -> bytes | None:
    """The row's JSON straight from ``fields``, or None when the row needs the model's
    validation (a non-finite value, a missing required or a negative bounded field, a
    value the serialiser does not know)."""
    try:
        if None in _required(fields):
            return None
        for v in _nonnegative(fields):
            if v is not None and v < 0:
                return None
        row = to_json(fields, inf_nan_mode="constants")
    except (KeyError, TypeError, PydanticSerializationError):
        return None
    # JSON has no NaN/Infinity: the serialiser's tokens mark a non-finite value (or, rarely,
    # a text holding them, which the slow path passes unchanged); one-byte searches first
    if (b"N" in row or b"I" in row) and (b"NaN" in row or b"Infinity" in row):
        return None
    return row


def _batch_payload(gyro_id: str, rows: list[bytes]) -> bytes:
    """:class:`RateBatch` JSON around already serialised rows."""
    head = to_json(gyro_id)
    return b'{"schema_version":1,"gyro_id":' + head + b',"rates":[' + b",".join(rows) + b"]}"


def _fields_of(estimates: Sequence[EstimateLike | Mapping[str, Any]] | RowsLike
               ) -> Iterator[tuple[dict[str, Any], bool]]:
    """Each estimate's message fields, and whether they are the estimator's own (a record,
    or a row of its batch) rather than any mapping."""
    rows = getattr(estimates, "rate_fields_rows", None)
    if rows is not None:  # the estimator's batch: its rows, without making its records
        yield from ((fields, True) for fields in rows())
        return
    for est in cast(Sequence[EstimateLike | Mapping[str, Any]], estimates):
        if isinstance(est, Mapping):
            yield dict(est), False
        else:
            yield est.rate_fields(), True


def rate_batch(gyro_id: str,
               estimates: Sequence[EstimateLike | Mapping[str, Any]] | RowsLike,
               ) -> BatchConversion:
    """The ``gyro/<id>/rates`` payloads of one chunk's estimates of gyro ``gyro_id``.

    Parameters
    ----------
    gyro_id
        The gyro (every estimate's ``gyro_id``; a row of another gyro is left out).
    estimates
        Objects with ``rate_fields()`` (the estimator's ``Estimate``) or their field
        mappings, oldest first; or an object whose ``rate_fields_rows()`` lists them (the
        estimator's ``EstimateBatch``).

    Returns
    -------
    BatchConversion
        The payloads, the rows, the nulled fields and the errors.
    """
    rows: list[bytes] = []
    nulled: list[tuple[int, tuple[str, ...]]] = []
    errors: list[tuple[int, str]] = []
    for fields, own in _fields_of(estimates):
        seq = fields.get("seq", -1)
        if fields.get("gyro_id") != gyro_id:
            errors.append((seq, f"gyro_id {fields.get('gyro_id')!r} in the batch of "
                                f"{gyro_id!r}"))
            continue
        row = _fast_row(fields) if own else None
        if row is None:
            conv = rate_message(fields)
            if conv.payload is None:
                errors.append((seq, conv.error or "not encodable"))
                continue
            if conv.nulled:
                nulled.append((seq, conv.nulled))
            row = conv.payload
        rows.append(row)
    parts = [rows[i:i + MAX_BATCH_RATES] for i in range(0, len(rows), MAX_BATCH_RATES)]
    return BatchConversion(tuple(_batch_payload(gyro_id, part) for part in parts),
                           tuple(rows), tuple(nulled), tuple(errors),
                           tuple(len(part) for part in parts))


def rates_of(key: str, payload: bytes | bytearray | memoryview) -> list[RateMessage]:
    """The rate messages of one sample of ``gyro/<id>/rates`` (a :class:`RateBatch`) or
    ``gyro/<id>/rate`` (one :class:`RateMessage`), validated, oldest first.

    Raises
    ------
    ValueError
        ``key`` is no rate output key, the payload is not a valid message of it (a
        :class:`pydantic.ValidationError`), or it is another gyro's.
    """
    gid = rate_output_gyro(key)
    if gid is None:
        raise ValueError(f"{key}: not a rate output key (gyro/<id>/rates or gyro/<id>/rate)")
    data = bytes(payload)
    if key == rates_key(gid):
        batch = RateBatch.model_validate_json(data)
        if batch.gyro_id != gid:
            raise ValueError(f"{key}: a batch of gyro {batch.gyro_id!r}")
        return list(batch.rates)
    assert key == rate_key(gid)
    msg = RateMessage.model_validate_json(data)
    if msg.gyro_id != gid:
        raise ValueError(f"{key}: a rate message of gyro {msg.gyro_id!r}")
    return [msg]


#: Rate-sample attachment: magic, chunk publish time, estimate publish time (Unix s).
RATE_ATTACHMENT = struct.Struct("<4sdd")
_RATE_MAGIC = b"GYRL"


def encode_rate_attachment(chunk_publish_s: float, estimate_publish_s: float) -> bytes:
    """The latency attachment of a rate sample."""
    return RATE_ATTACHMENT.pack(_RATE_MAGIC, chunk_publish_s, estimate_publish_s)


def decode_rate_attachment(data: bytes | None) -> tuple[float, float] | None:
    """(chunk publish time, estimate publish time), or None if ``data`` does not begin
    with one (a signed rate's attachment continues with its signature,
    :func:`gyro_ident.protocol.auth.sign_output`)."""
    if data is None or len(data) < RATE_ATTACHMENT.size:
        return None
    magic, t_chunk, t_est = RATE_ATTACHMENT.unpack(data[:RATE_ATTACHMENT.size])
    return (t_chunk, t_est) if magic == _RATE_MAGIC else None


def omega1_of(msg: Mapping[str, Any]) -> float | None:
    """ω1 [rad/s] of a rate message, Ωz/ωz (9) from its ``omega_z_rad_s`` and ``omega_z``;
    None without ``omega_z_rad_s`` or at ωz = 0."""
    rad_s, wz = msg.get("omega_z_rad_s"), msg.get("omega_z")
    if not isinstance(rad_s, (int, float)) or not isinstance(wz, (int, float)) or wz == 0:
        return None
    w1 = abs(rad_s / wz)
    return w1 if math.isfinite(w1) and w1 > 0 else None
