"""``gyro-ident sub KEYEXPR``: watch gyro-ident topics.

Prints one JSON line per sample: JSON payloads as they are (compact), a rate batch
(``gyro/<id>/rates``, validated) as one line per estimate, its rows, binary signal
chunks as one line of their header fields (``{"key", "gyro_id", "seq", "t0", "dt",
"time_unit", "count", "dtype", "p", "omega1_rad_s", "drive_rms", "sense_rms"}``), and
anything undecodable as ``{"key", "error", "kind"}``. ``--with-key`` wraps JSON payloads
as ``{"key": ..., "value": ...}``. ``--table`` shows rate messages as a live table (one
row per gyro; under each column name its unit: ``omega_z`` and ``omega_z_std`` both in
rad/s when ω1 is known, both dimensionless otherwise, each kind under its own header);
``--liveliness`` watches liveliness tokens instead (``{"key", "alive"}``);
``--query`` sends one query (``gyro/g1/params``, ``gyro/*/rate/last``) and prints the replies.
``--keys DIR`` verifies what gyro-ident signs (rate, status and signal samples of the
gyros in DIR, :mod:`gyro_ident.protocol.verifier`): a sample that does not verify is
printed as ``{"key", "error", "kind"}`` with ``kind`` ``unauthenticated`` or
``replayed`` (and left out of ``--table``), and the refusals are summed up on stderr at
the end; samples of other keys are never signed and are printed as they are.
``--fleet-key FILE`` verifies the estimators' node statuses under the fleet's key the
same way. Stops
after ``--count N`` lines or ``--timeout S`` seconds (exit 0), or on Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gyro_ident.cli.auth_options import add_auth_args, auth_policy, replay_window_s
from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.protocol.auth import AuthPolicy, KeyRing, read_key
from gyro_ident.protocol.keys import EVERYTHING, RATES_PATTERN, rate_output_gyro, rates_key
from gyro_ident.protocol.rates import omega1_of, rates_of
from gyro_ident.protocol.verifier import SampleVerifier
from gyro_ident.protocol.wire import MAGIC, SignalDecodeError, decode_signals

__all__ = ["RateTable", "add_parser", "format_sample", "format_samples", "run",
           "table_header", "table_row", "table_units"]

#: The ``--table`` columns: (header name, width, format, unit); a unit of None is the
#: rate's (``rad/s`` when ω1 is known, else ``dimensionless``) or, for ``t``, the time's.
_TABLE_COLUMNS: tuple[tuple[str, int, str, str | None], ...] = (
    ("gyro_id", 8, "s", "id"), ("seq", 8, "d", "chunk"), ("t", 11, ".4f", None),
    ("omega_z", 15, "", None), ("omega_z_std", 15, ".3e", None),
    ("sigma2_est", 15, ".3e", "dimensionless"), ("method", 9, "s", "name"),
    ("warnings", 24, "s", "codes"),
)
#: Format of the rate cell: rad/s and dimensionless.
_RATE_FORMATS = {"rad/s": ".6g", "dimensionless": ".6e"}
#: Unit of ``t`` by the message's ``time_unit``.
_TIME_UNITS = {"s": "s", "tau": "τ"}


def add_parser(subparsers: Any) -> None:
    """Register ``sub``."""
    parser = subparsers.add_parser(
        "sub", help="print samples of a key expression as JSON lines",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    parser.add_argument("keyexpr", nargs="?", default=RATES_PATTERN, metavar="KEYEXPR",
                        help=f"key expression (default {RATES_PATTERN}), e.g. '{EVERYTHING}'")
    parser.add_argument("--count", type=int, default=None, metavar="N",
                        help="exit after N lines (a rate batch prints one per estimate)")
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
    add_auth_args(parser, "rate, status and signal samples")
    parser.add_argument("--fleet-key", type=Path, default=None, metavar="FILE",
                        help="the fleet's key (gyro-estimator --fleet-key): estimator node "
                             "statuses (gyro/estimator/<node>/status) are verified with it, "
                             "what does not verify is refused")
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


def format_samples(key: str, payload: bytes, attachment: bytes | None,
                   with_key: bool = False) -> list[dict[str, Any]]:
    """The JSON objects printed for one sample: a rate batch's rows (each as
    :func:`format_sample` prints a rate message), or the one of :func:`format_sample`."""
    gid = rate_output_gyro(key)
    if gid is None:
        return [format_sample(key, payload, attachment, with_key)]
    try:
        rates_of(key, payload)  # validated before it is shown
    except ValueError as err:
        why = str(err).splitlines()[0]
        return [{"key": key, "error": f"not a valid rate message: {why}", "kind": "invalid"}]
    if key != rates_key(gid):
        return [format_sample(key, payload, attachment, with_key)]
    rows: list[dict[str, Any]] = json.loads(payload)["rates"]
    return [{"key": key, "value": r} if with_key else r for r in rows]


def _cell(value: Any, width: int, fmt: str, last: bool = False) -> str:
    """``value`` right-aligned in ``width`` characters (cut to them); the ``last`` column
    left-aligned and whole."""
    if value is None:
        text = "-"
    elif fmt == "s":
        text = str(value)
    else:
        try:
            text = format(value, fmt)
        except (TypeError, ValueError):
            text = str(value)
    return text.ljust(width) if last else text[:width].rjust(width)


def table_units(msg: dict[str, Any], omega1_rad_s: float | None) -> tuple[str, str]:
    """(rate unit, time unit) of a message's table row: ``rad/s`` when it carries
    ``omega_z_rad_s`` and ω1 is known (``omega1_rad_s``, e.g. the last :func:`omega1_of` of
    the gyro), so that its std converts too; else ``dimensionless``."""
    rate = "rad/s" if msg.get("omega_z_rad_s") is not None and omega1_rad_s else "dimensionless"
    unit = msg.get("time_unit", "s")
    return rate, _TIME_UNITS.get(str(unit), str(unit))


def table_header(units: tuple[str, str]) -> str:
    """Two lines: the column names, and below each its unit in brackets (``units`` as
    from :func:`table_units`)."""
    rate, time_unit = units
    names, brackets = [], []
    for k, (name, width, _, unit) in enumerate(_TABLE_COLUMNS):
        u = unit if unit is not None else (time_unit if name == "t" else rate)
        last = k == len(_TABLE_COLUMNS) - 1
        names.append(_cell(name, width, "s", last))
        brackets.append(_cell(f"[{u}]", width, "s", last))
    return " ".join(names).rstrip() + "\n" + " ".join(brackets).rstrip()


def table_row(msg: dict[str, Any], omega1_rad_s: float | None) -> str:
    """One row of the table in the units of :func:`table_units`: with rad/s, ``omega_z``
    is the message's ``omega_z_rad_s`` and ``omega_z_std`` its std × ω1."""
    rate, _ = table_units(msg, omega1_rad_s)
    row = dict(msg)
    row["warnings"] = ",".join(w.get("code", "?") for w in msg.get("warnings") or []) or None
    fmts = {"omega_z": _RATE_FORMATS[rate]}
    if rate == "rad/s" and omega1_rad_s:
        row["omega_z"] = msg.get("omega_z_rad_s")
        std = msg.get("omega_z_std")
        row["omega_z_std"] = std * omega1_rad_s if isinstance(std, (int, float)) else std
    return " ".join(_cell(row.get(name), width, fmts.get(name, fmt),
                          k == len(_TABLE_COLUMNS) - 1)
                    for k, (name, width, fmt, _) in enumerate(_TABLE_COLUMNS)).rstrip()


class RateTable:
    """The ``--table`` view: one row per gyro, under the header of its units (rows in
    rad/s and dimensionless ones under their own headers).

    Live (a terminal): every message redraws the table, rows grouped by units. Otherwise:
    one line per message, a header before the first row and whenever the units change.
    """

    def __init__(self, out: TextIO, live: bool) -> None:
        self.out, self.live = out, live
        self.omega1: dict[str, float] = {}
        self.rows: dict[str, tuple[tuple[str, str], str]] = {}
        self.last_units: tuple[str, str] | None = None

    def add(self, msg: dict[str, Any]) -> None:
        """Show one rate message (a dict with ``gyro_id`` and ``omega_z``)."""
        gid = str(msg["gyro_id"])
        w1 = omega1_of(msg)
        if w1 is not None:
            self.omega1[gid] = w1
        w1 = self.omega1.get(gid)
        units = table_units(msg, w1)
        row = table_row(msg, w1)
        self.rows[gid] = (units, row)
        if self.live:
            parts = []
            for u in sorted({u for u, _ in self.rows.values()}):
                parts.append(table_header(u))
                parts += [r for k, (uk, r) in sorted(self.rows.items()) if uk == u]
            self.out.write("\x1b[H\x1b[J" + "\n".join(parts) + "\n")
        else:
            if units != self.last_units:
                self.out.write(table_header(units) + "\n")
                self.last_units = units
            self.out.write(row + "\n")
        self.out.flush()


def _judged(verifier: SampleVerifier | None, refused: Counter[str], key: str,
            payload: bytes, attachment: bytes | None, with_key: bool
            ) -> list[dict[str, Any]]:
    """The JSON objects printed for one sample: ``{key, error, kind}`` for one that does
    not verify (counted in ``refused``; never a rate, so never in ``--table``)."""
    if verifier is not None:
        kind, why = verifier.judge(key, payload, attachment, time.time_ns())
        if kind is not None:
            refused[kind] += 1
            return [{"key": key, "error": why, "kind": kind}]
    return format_samples(key, payload, attachment, with_key)


def _report_refused(refused: Counter[str]) -> None:
    if refused:
        parts = ", ".join(f"{kind} {n}" for kind, n in sorted(refused.items()))
        sys.stderr.write(f"gyro-ident sub: refused {sum(refused.values())} sample(s) "
                         f"that did not verify ({parts})\n")


def _query(session: Any, args: argparse.Namespace, verifier: SampleVerifier | None) -> int:
    """One ``get`` on ``args.keyexpr``; prints each reply; exit 1 when none arrived."""
    n = 0
    refused: Counter[str] = Counter()
    try:
        for reply in session.get(args.keyexpr, timeout=args.timeout or 5.0):
            if reply.ok is not None:
                s = reply.ok
                att = None if s.attachment is None else s.attachment.to_bytes()
                objs = _judged(verifier, refused, str(s.key_expr), s.payload.to_bytes(),
                               att, args.with_key)
            else:
                objs = [{"error": reply.err.payload.to_string(), "kind": "reply_error"}]
            for obj in objs[:None if args.count is None else args.count - n]:
                sys.stdout.write(json.dumps(obj, separators=(",", ":")) + "\n")
                n += 1
            if args.count is not None and n >= args.count:
                break
    finally:
        session.close()
    _report_refused(refused)
    if n == 0:
        sys.stderr.write(f"gyro-ident sub: no reply to {args.keyexpr}\n")
        return 1
    return 0


def _show(objs: list[dict[str, Any]], table: RateTable | None, out: TextIO,
          seen: int, rates: bool) -> int:
    """Print ``objs`` (with a ``table``, the rate messages of a rate output key, ``rates``,
    into it: an object of another key is never a rate, whatever it holds); the lines
    shown so far."""
    for obj in objs:
        if table is not None and rates and "omega_z" in obj and "gyro_id" in obj:
            table.add(obj)
        else:
            out.write(json.dumps(obj, separators=(",", ":")) + "\n")
            out.flush()
    return seen + len(objs)


def check_keyexpr(keyexpr: str, *, selector: bool = False) -> None:
    """Refuse a KEYEXPR that is not a key expression (the check of ``replay --key``),
    before any session is opened; with ``selector`` (``--query``) the part before a
    ``?`` is checked.

    Raises
    ------
    UsageError
        One line naming KEYEXPR and Zenoh's reason.
    """
    from gyro_ident.nodes.replayer import check_key_expr

    check_key_expr("KEYEXPR", keyexpr.partition("?")[0] if selector else keyexpr)


def _verifier(args: argparse.Namespace) -> SampleVerifier | None:
    """The verifier of ``--keys`` and ``--fleet-key`` (None with neither); with only
    ``--fleet-key`` it judges the node statuses alone."""
    auth = auth_policy(args)
    node_key = None if args.fleet_key is None else read_key(args.fleet_key)
    if node_key is None:
        return None if auth is None else SampleVerifier(auth)
    if auth is None:
        auth = AuthPolicy(KeyRing(), require=False, replay_window_s=replay_window_s(args))
    return SampleVerifier(auth, node_key)


def run(args: argparse.Namespace) -> int:
    """Subscribe and print until ``--count``/``--timeout``/Ctrl-C."""
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count: must be >= 1, got {args.count}")
    if args.timeout is not None and not args.timeout > 0:
        raise UsageError(f"--timeout: must be > 0, got {args.timeout}")
    modes = [f"--{m}" for m in ("table", "liveliness", "query") if getattr(args, m)]
    if len(modes) > 1:
        raise UsageError(f"{' and '.join(modes)}: one of them at a time (each is its own "
                         "way of reading the key expression)")
    check_keyexpr(args.keyexpr, selector=args.query)
    validate_zenoh_args(args)
    verifier = _verifier(args)
    session = open_session(args)
    if args.query:
        return _query(session, args, verifier)
    refused: Counter[str] = Counter()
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
    table = RateTable(out, live=out.isatty()) if args.table else None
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
            if args.liveliness:
                objs: list[dict[str, Any]] = [{"key": key, "alive": kind.endswith("PUT")}]
            else:
                objs = _judged(verifier, refused, key, payload, attachment, args.with_key)
            seen = _show(objs[:None if args.count is None else args.count - seen], table,
                         out, seen, rate_output_gyro(key) is not None)
    except KeyboardInterrupt:
        pass
    finally:
        subscriber.undeclare()
        session.close()
    _report_refused(refused)
    return 0
