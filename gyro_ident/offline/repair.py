"""Rewrite a damaged MCAP recording (e.g. its recorder was killed) into a valid file.

A recorder killed with SIGKILL leaves a file without summary and footer, possibly with
a half-written chunk at its end: seeking readers (``mcap.reader.make_reader`` on a file)
need the footer, and a non-seeking reader stops with an error at the torn tail.
:func:`repair_recording` reads every complete record up to the damage with mcap's
``StreamReader`` (CRCs checked) and writes schemas, channels, messages, metadata and
attachments into a new file with the same profile, complete with summary and footer,
which every standard MCAP reader accepts. The damaged file is never modified.

Loss bound: what the recorder had not flushed when it died, i.e. at most the samples
of the last ``--flush-interval`` seconds (default 0.5 s) plus those still in its queue.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, cast

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from gyro_ident.offline.recording import RecordingError

__all__ = ["RepairResult", "repair_recording"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RepairResult:
    """Outcome of :func:`repair_recording`."""

    source: Path
    output: Path
    messages: int
    channels: int
    complete: bool  # the source already had its footer
    damage: str | None  # what stopped the reading, None when the source was intact


def _open(path: Path, mode: str, what: str) -> BinaryIO:
    """``path`` opened in ``mode``, or a one-line :class:`RecordingError` naming it."""
    try:
        return cast(BinaryIO, path.open(mode))
    except OSError as err:
        raise RecordingError(f"--repair: cannot {what} {path}: {err.strerror or err}") from None


def repair_recording(source: str | Path, output: str | Path) -> RepairResult:
    """Copy every complete record of ``source`` into the new valid MCAP file ``output``.

    Raises
    ------
    RecordingError
        If ``source`` is missing, a directory, unreadable or not MCAP, or ``output``
        exists (never overwritten) or cannot be created (its directory missing); one
        line each.
    """
    src, out = Path(source), Path(output)
    if src.is_dir():
        raise RecordingError(f"--repair: {src} is a directory, not a recording")
    if not src.is_file():
        raise RecordingError(f"--repair: no such file: {src}")
    if out.exists():
        raise RecordingError(f"--repair: {out} exists; it is not overwritten")
    if not out.parent.is_dir():
        why = "is not a directory" if out.parent.exists() else "does not exist"
        raise RecordingError(f"--repair: cannot create {out}: the directory {out.parent} "
                             f"{why}")
    if src.resolve() == out.resolve():
        raise RecordingError("--repair: the output must differ from the damaged file")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    n = 0
    complete = False
    damage: str | None = None
    with _open(src, "rb", "read") as fh, _open(out, "xb", "create") as dst:
        writer: Writer | None = None
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                if isinstance(record, Header):
                    writer = Writer(dst, compression=CompressionType.ZSTD)
                    writer.start(profile=record.profile, library=record.library)
                    continue
                if writer is None:
                    raise RecordingError(f"{src}: not an MCAP file (no header)")
                if isinstance(record, Schema):
                    if record.id not in schemas:  # the summary repeats them
                        schemas[record.id] = writer.register_schema(
                            name=record.name, encoding=record.encoding, data=record.data)
                elif isinstance(record, Channel):
                    if record.id not in channels:
                        channels[record.id] = writer.register_channel(
                            topic=record.topic, message_encoding=record.message_encoding,
                            schema_id=schemas.get(record.schema_id, 0),
                            metadata=dict(record.metadata))
                elif isinstance(record, Message):
                    cid = channels.get(record.channel_id)
                    if cid is None:
                        damage = f"message on unknown channel {record.channel_id}"
                        break
                    writer.add_message(cid, log_time=record.log_time, data=record.data,
                                       publish_time=record.publish_time,
                                       sequence=record.sequence)
                    n += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(create_time=record.create_time,
                                          log_time=record.log_time, name=record.name,
                                          media_type=record.media_type, data=record.data)
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, ValueError, EOFError, OSError) as err:  # the torn tail
            damage = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        except Exception as err:  # zstd/lz4 errors on a corrupt chunk
            damage = f"{type(err).__name__}: {err}"
        if writer is None:
            dst.close()
            out.unlink()
            raise RecordingError(f"{src}: not an MCAP file ({damage or 'empty'})")
        writer.finish()
    if damage:
        log.info("%s: read up to the damage (%s)", src, damage)  # the result says it
    return RepairResult(src, out, n, len(channels), complete, damage)
