"""``gyro-ident sub KEYEXPR``: watch gyro-ident topics.

Prints one JSON line per sample: JSON payloads as they are (compact), binary signal
chunks as one line of their header fields (``{"key", "gyro_id", "seq", "t0", "dt",
"time_unit", "count", "dtype", "p", "omega1_rad_s", "drive_rms", "sense_rms"}``), and
anything undecodable as ``{"key", "error", "kind"}``. ``--with-key`` wraps JSON payloads
as ``{"key": ..., "value": ...}``. ``--table`` shows rate messages as a live table (one
row per gyro); ``--liveliness`` watches liveliness tokens instead (``{"key", "alive"}``);
``--query`` sends one query (``gyro/g1/params``, ``gyro/*/rate/last``) and prints the replies.
Stops after ``--count N`` samples or ``--timeout S`` seconds (exit 0), or on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from typing import Any, TextIO

import numpy as np

from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.protocol.wire import MAGIC, SignalDecodeError, decode_signals

__all__ = ["add_parser", "format_sample", "run"]

_TABLE_COLUMNS = (
    ("gyro_id", 8, "s"), ("seq", 8, "d"), ("t", 10, ".4f"), ("omega_z", 13, ".6e"),
    ("omega_z_rad_s", 13, ".5g"), ("omega_z_std", 11, ".3e"), ("sigma2_est", 11, ".3e"),
    ("method", 9, "s"), ("warnings", 24, "s"),
)


def add_parser(subparsers: Any) -> None:
    """Register ``sub``."""
    parser = subparsers.add_parser(
        "sub", help="print samples of a key expression as JSON lines",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("keyexpr", nargs="?", default="gyro/*/rate", metavar="KEYEXPR",
                        help="key expression (default gyro/*/rate), e.g. 'gyro/**'")
    parser.add_argument("--count", type=int, default=None, metavar="N",
                        help="exit after N samples")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="exit after S seconds")
    parser.add_argument("--table", action="store_true",
                        help="live table of rate messages, one row per gyro")
    parser.add_argument("--with-key", action="store_true",
                        help="wrap JSON payloads as {\"key\": ..., \"value\": ...}")
    parser.add_argument("--liveliness", action="store_true",
                        help="watch liveliness tokens (present ones first)")
    parser.add_argument("--query", action="store_true",
                        help="query KEYEXPR once (e.g. gyro/g1/params, gyro/*/rate/last), "
                             "print the replies and exit")
    add_zenoh_args(parser)
    parser.set_defaults(func=run)


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def format_sample(key: str, payload: bytes, attachment: bytes | None,
                  with_key: bool = False) -> dict[str, Any]:
    """The JSON object printed for one sample."""
    if payload[:4] == MAGIC:
        try:
            c = decode_signals(payload, attachment, key=key)
        except SignalDecodeError as err:
            return {"key": key, "error": str(err), "kind": err.kind}
        return {
            "key": key, "gyro_id": c.gyro_id, "seq": c.seq, "t0": c.t0, "dt": c.dt,
            "time_unit": c.time_unit, "count": c.count, "dtype": c.dtype, "p": c.p,
            "omega1_rad_s": c.omega1_rad_s,
            "drive_rms": _finite(float(np.sqrt(np.mean(np.square(c.drive, dtype=float))))),
            "sense_rms": _finite(float(np.sqrt(np.mean(np.square(c.sense, dtype=float))))),
            "publish_time_unix_s": c.publish_time_unix_s,
        }
    try:
        value = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return {"key": key, "error": f"not JSON and not a signal chunk ({len(payload)} bytes)",
                "kind": "unknown_payload"}
    return {"key": key, "value": value} if with_key or not isinstance(value, dict) else value


def _cell(value: Any, width: int, fmt: str) -> str:
    if value is None:
        text = "-"
    elif fmt == "s":
        text = str(value)
    else:
        try:
            text = format(value, fmt)
        except (TypeError, ValueError):
            text = str(value)
    return text[:width].rjust(width)


def _table_row(msg: dict[str, Any]) -> str:
    row = dict(msg)
    row["warnings"] = ",".join(w.get("code", "?") for w in msg.get("warnings") or []) or None
    return " ".join(_cell(row.get(name), width, fmt) for name, width, fmt in _TABLE_COLUMNS)


_TABLE_HEADER = " ".join(name[:w].rjust(w) for name, w, _ in _TABLE_COLUMNS)


def _draw_table(rows: dict[str, str], out: TextIO, live: bool, row: str) -> None:
    """Live (a terminal): redraw one row per gyro. Otherwise: header once, then rows."""
    if live:
        out.write("\x1b[H\x1b[J" + _TABLE_HEADER + "\n")
        out.write("\n".join(rows[k] for k in sorted(rows)) + "\n")
    else:
        out.write(row + "\n")
    out.flush()


def _query(session: Any, args: argparse.Namespace) -> int:
    """One ``get`` on ``args.keyexpr``; prints each reply; exit 1 when none arrived."""
    n = 0
    try:
        for reply in session.get(args.keyexpr, timeout=args.timeout or 5.0):
            if reply.ok is not None:
                s = reply.ok
                att = None if s.attachment is None else s.attachment.to_bytes()
                obj = format_sample(str(s.key_expr), s.payload.to_bytes(), att, args.with_key)
            else:
                obj = {"error": reply.err.payload.to_string(), "kind": "reply_error"}
            sys.stdout.write(json.dumps(obj, separators=(",", ":")) + "\n")
            n += 1
            if args.count is not None and n >= args.count:
                break
    finally:
        session.close()
    if n == 0:
        sys.stderr.write(f"gyro-ident sub: no reply to {args.keyexpr}\n")
        return 1
    return 0


def run(args: argparse.Namespace) -> int:
    """Subscribe and print until ``--count``/``--timeout``/Ctrl-C."""
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count: must be >= 1, got {args.count}")
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError(f"--timeout: must be > 0, got {args.timeout}")
    validate_zenoh_args(args)
    session = open_session(args)
    if args.query:
        return _query(session, args)
    inbox: queue.Queue[tuple[str, bytes, bytes | None, str]] = queue.Queue()

    def on_sample(sample: Any) -> None:
        att = sample.attachment
        inbox.put((str(sample.key_expr), sample.payload.to_bytes(),
                   None if att is None else att.to_bytes(), str(sample.kind)))

    if args.liveliness:
        subscriber = session.liveliness().declare_subscriber(args.keyexpr, on_sample,
                                                             history=True)
    else:
        subscriber = session.declare_subscriber(args.keyexpr, on_sample)
    out = sys.stdout
    live = args.table and out.isatty()
    rows: dict[str, str] = {}
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    seen = 0
    try:
        while args.count is None or seen < args.count:
            wait = 0.2 if deadline is None else deadline - time.monotonic()
            if wait <= 0:
                break
            try:
                key, payload, attachment, kind = inbox.get(timeout=min(wait, 0.2))
            except queue.Empty:
                continue
            seen += 1
            if args.liveliness:
                obj: dict[str, Any] = {"key": key, "alive": kind.endswith("PUT")}
            else:
                obj = format_sample(key, payload, attachment, args.with_key)
            if args.table and "omega_z" in obj and "gyro_id" in obj:
                if not rows and not live:
                    out.write(_TABLE_HEADER + "\n")
                rows[str(obj["gyro_id"])] = row = _table_row(obj)
                _draw_table(rows, out, live, row)
            else:
                out.write(json.dumps(obj, separators=(",", ":")) + "\n")
                out.flush()
    except KeyboardInterrupt:
        pass
    finally:
        subscriber.undeclare()
        session.close()
    return 0
