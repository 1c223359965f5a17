"""Signal chunks and device parameters read back from an MCAP recording (pure: no Zenoh).

``gyro-ident estimate run.mcap`` runs the estimator on the ``gyro/<id>/signals`` samples
of a recording (:mod:`gyro_ident.offline.recording`), decoded by
:func:`gyro_ident.protocol.wire.decode_signals` exactly as the live node decodes them.
The device of each gyro is the ``params gyro/<id>/params`` metadata the recorder stored
(a :class:`~gyro_ident.protocol.messages.ParamsMessage`), unless the caller gives one.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from pydantic import ValidationError

from gyro_ident.offline.recording import KIND_PUT, iter_recorded_samples, scan_recording
from gyro_ident.params import GyroParams
from gyro_ident.protocol.keys import gyro_id_from_key
from gyro_ident.protocol.messages import ParamsMessage
from gyro_ident.protocol.wire import SignalChunk, SignalDecodeError, decode_signals

__all__ = ["iter_signal_chunks", "recorded_params", "recorded_params_messages"]

log = logging.getLogger(__name__)


def recorded_params_messages(path: str | Path, *, allow_truncated: bool = False
                             ) -> dict[str, ParamsMessage]:
    """Per gyro, the ``ParamsMessage`` stored in the recording's ``params`` metadata."""
    scan = scan_recording(path, allow_truncated=allow_truncated)
    out: dict[str, ParamsMessage] = {}
    for name, data in scan.metadata.items():
        if not name.startswith("params ") or "payload" not in data:
            continue
        try:
            msg = ParamsMessage.model_validate_json(data["payload"])
        except (ValidationError, ValueError):
            log.warning("%s: metadata %r is not a valid parameter set; ignored", path, name)
            continue
        out[msg.gyro_id] = msg
    return out


def recorded_params(path: str | Path, *, allow_truncated: bool = False) -> dict[str, GyroParams]:
    """Per gyro, the device stored in the recording's ``params`` metadata (with ω1)."""
    return {gid: msg.device() for gid, msg in
            recorded_params_messages(path, allow_truncated=allow_truncated).items()}


def iter_signal_chunks(path: str | Path, *, allow_truncated: bool = False,
                       bad: Counter[str] | None = None) -> Iterator[SignalChunk]:
    """Decoded signal chunks of every gyro, in file order.

    A payload that does not decode is counted in ``bad`` by its fault kind and skipped
    (the estimator sees the hole as a sequence gap), never raised.
    """
    for rec in iter_recorded_samples(path, allow_truncated=allow_truncated):
        s = rec.sample
        if s.kind != KIND_PUT or not s.key.endswith("/signals"):
            continue
        if gyro_id_from_key(s.key) is None:
            continue
        try:
            yield decode_signals(s.payload, s.attachment, key=s.key)
        except SignalDecodeError as err:
            if bad is not None:
                bad[err.kind] += 1
