"""The one conversion from an estimator estimate to a :class:`RateMessage` (pure: no Zenoh).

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
:func:`rate_message`; nothing else builds a ``RateMessage`` from an estimate.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import Any, NamedTuple, Protocol

from pydantic import ValidationError

from gyro_ident.protocol.messages import RateMessage

__all__ = [
    "RATE_ATTACHMENT",
    "EstimateLike",
    "RateConversion",
    "decode_rate_attachment",
    "encode_rate_attachment",
    "omega1_of",
    "rate_message",
]


class EstimateLike(Protocol):
    """Anything that can list its ``RateMessage`` fields (the estimator's ``Estimate``)."""

    def rate_fields(self) -> dict[str, Any]:
        """The message fields as a JSON-ready mapping (floats may be non-finite)."""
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
