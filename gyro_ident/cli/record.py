"""``gyro-ident record OUT.mcap``: record Zenoh samples into an MCAP file.

Layout of the file: :mod:`gyro_ident.offline.recording`; docs/recording.md. Every option
is checked before the output file is touched or a session opened (bad values: one line,
exit 2; an existing recording is never truncated by a rejected command, and an existing
OUT.mcap is refused unless ``--overwrite`` is given).
``gyro-ident record --repair DAMAGED.mcap [--output FIXED.mcap]`` rewrites a recording
whose recorder was killed into a valid file (:mod:`gyro_ident.offline.repair`).

The output file is created when the first message arrives and ``--duration`` counts from
that message's receive time; when none arrives within ``--first-message-timeout``
(default with ``--duration``: :data:`FIRST_MESSAGE_TIMEOUT_S`; without it no limit),
one line says so, the file is not touched and the exit status is 1. The last line
printed says what was recorded: messages written of those received, the span of receive
times they cover from the first message, and what stopped the recording.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from gyro_ident.errors import UsageError
from gyro_ident.nodes.recorder import RecordSummary
from gyro_ident.nodes.runtime import stop_on_signals
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.offline.recording import COMPRESSIONS, format_counts
from gyro_ident.protocol.keys import EVERYTHING, validate_gyro_id

#: Default bound of the wait for the first message of a ``--duration`` recording, s:
#: nodes started beside the recorder publish by then (a fresh clone compiling its numba
#: kernels included). A recording without ``--duration`` waits without limit.
FIRST_MESSAGE_TIMEOUT_S = 60.0


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``record``."""
    p = subparsers.add_parser(
        "record", help="record Zenoh samples (bit-exact) into an MCAP file",
        description="Record every sample on the key expression into OUT.mcap: raw samples "
        "bit-exact for replay, JSON messages also on JSON-schema channels for Foxglove. "
        "The file is created at the first message; stops on SIGINT/SIGTERM, --duration "
        "(counted from the first message) or --count and prints messages per key.")
    p.add_argument("out", type=Path, metavar="OUT.mcap",
                   help="file to write (must not exist, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing OUT.mcap (at the first message; without this "
                        "flag an existing file is refused, exit 2)")
    p.add_argument("--key", default=EVERYTHING, help=f"key expression (default: {EVERYTHING})")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="record the messages received within S seconds of the first one, "
                        "then stop")
    p.add_argument("--count", type=int, default=None, metavar="N",
                   help="stop after N samples")
    p.add_argument("--first-message-timeout", type=float, default=None, metavar="S",
                   help="give up (exit 1, the file untouched) when no message arrives "
                        "within S seconds of subscribing; 0 waits without limit (default: "
                        f"{FIRST_MESSAGE_TIMEOUT_S:g} with --duration, else no limit)")
    p.add_argument("--compression", choices=sorted(COMPRESSIONS), default="zstd",
                   help="chunk compression (default: zstd)")
    p.add_argument("--chunk-size", type=int, default=64 * 1024, metavar="BYTES",
                   help="MCAP chunk size (default: 65536)")
    p.add_argument("--flush-interval", type=float, default=0.5, metavar="S",
                   help="close and flush a chunk at least every S seconds (default: 0.5)")
    p.add_argument("--queue-size", type=int, default=100_000, metavar="N",
                   help="FIFO capacity between subscriber and writer (default: 100000)")
    p.add_argument("--params-timeout", type=float, default=1.0, metavar="S",
                   help="timeout of the gyro/<id>/params queries, 0 to skip (default: 1)")
    p.add_argument("--repair", action="store_true",
                   help="do not record: rewrite the damaged recording OUT.mcap (recorder "
                        "killed) into a valid file, --output or OUT.repaired.mcap")
    p.add_argument("--output", type=Path, default=None, metavar="FILE",
                   help="with --repair: the file to write (must not exist)")
    p.add_argument("--node-name", default=None, metavar="NAME",
                   help="recorder name of the liveliness token gyro/recorder/<NAME>/alive "
                        "(default rec-<pid>)")
    add_zenoh_args(p)
    # what --repair reads: OUT.mcap, --output; any other option given with it is refused
    unused = {a.dest: (max(a.option_strings, key=len), a.default) for a in p._actions
              if a.option_strings and a.dest not in _REPAIR_USES}
    p.set_defaults(func=run, repair_unused=unused)


#: The ``dest`` of the options ``record --repair`` uses (``help`` is argparse's own).
_REPAIR_USES = frozenset({"repair", "output", "help"})


def repair_unused_options(args: argparse.Namespace) -> list[str]:
    """The recording options given (not at their default) with ``--repair``, which it
    does not use."""
    unused: dict[str, tuple[str, object]] = getattr(args, "repair_unused", {})
    return [option for dest, (option, default) in unused.items()
            if getattr(args, dest, default) != default]


def validate(args: argparse.Namespace) -> None:
    """Every option's range, before any file or session is touched.

    Raises
    ------
    UsageError
        Naming the first bad option (or, with ``--repair``, the options it does not use).
    """
    if args.repair:
        ignored = repair_unused_options(args)
        if ignored:
            raise UsageError(f"--repair does not use {', '.join(ignored)}: leave "
                             f"{'it' if len(ignored) == 1 else 'them'} out")
    checks: list[tuple[str, float | int | None, bool]] = [
        ("--chunk-size", args.chunk_size, 1 <= args.chunk_size <= 1 << 30),
        ("--queue-size", args.queue_size, 1 <= args.queue_size <= 10_000_000),
        ("--flush-interval", args.flush_interval,
         math.isfinite(args.flush_interval) and 0 < args.flush_interval <= 3600),
        ("--params-timeout", args.params_timeout,
         math.isfinite(args.params_timeout) and 0 <= args.params_timeout <= 600),
    ]
    if args.first_message_timeout is not None:
        checks.append(("--first-message-timeout", args.first_message_timeout,
                       math.isfinite(args.first_message_timeout)
                       and args.first_message_timeout >= 0))
    if args.duration is not None:
        checks.append(("--duration", args.duration,
                       math.isfinite(args.duration) and args.duration > 0))
    if args.count is not None:
        checks.append(("--count", args.count, args.count >= 1))
    for option, value, ok in checks:
        if not ok:
            raise UsageError(f"{option}: out of range or not finite: {value}")
    validate_zenoh_args(args)
    if args.node_name is not None:
        try:
            validate_gyro_id(args.node_name)
        except ValueError as err:
            raise UsageError(f"--node-name: {err}".replace("gyro id", "node name")) from None
    if args.output is not None and not args.repair:
        raise UsageError("--output is only for --repair")


def repair(args: argparse.Namespace) -> int:
    """``record --repair``: rewrite a damaged recording into a new valid file."""
    from gyro_ident.offline.repair import repair_recording

    out = args.output or args.out.with_name(args.out.stem + ".repaired.mcap")
    result = repair_recording(args.out, out)
    state = "complete" if result.complete else f"damaged ({result.damage})"
    if result.messages == 0 and not result.complete:
        Path(result.output).unlink(missing_ok=True)  # our own empty file, nothing of theirs
        print(f"gyro-ident record: error: --repair: {result.source} ({state}): no complete "
              "message before the damage; nothing recovered, no output written",
              file=sys.stderr)
        return 1
    print(f"repaired {result.source} ({state}): {result.messages} messages on "
          f"{result.channels} channels -> {result.output}", file=sys.stderr)
    return 0


def first_message_timeout(args: argparse.Namespace) -> float | None:
    """The bound of the wait for the first message, seconds; None for no limit
    (``--first-message-timeout 0``, or no ``--duration`` and no explicit bound)."""
    if args.first_message_timeout is None:
        return FIRST_MESSAGE_TIMEOUT_S if args.duration is not None else None
    return float(args.first_message_timeout) or None


def run(args: argparse.Namespace) -> int:
    """Record until stopped; the summary goes to stderr (exit 1 when nothing arrived)."""
    validate(args)
    if args.repair:
        return repair(args)
    from gyro_ident.nodes.recorder import check_options, record

    timeout = first_message_timeout(args)
    check_options(args.out, args.key, args.duration, args.count, timeout,  # before Zenoh I/O
                  overwrite=args.overwrite)
    wait = "" if timeout is None else f" (up to {timeout:g} s)"
    with stop_on_signals() as stop, open_session(args) as session:
        summary = record(
            session, args.out, key_expr=args.key, duration_s=args.duration,
            count=args.count, stop=stop, queue_size=args.queue_size,
            chunk_size=args.chunk_size, compression=args.compression,
            flush_interval_s=args.flush_interval, params_timeout_s=args.params_timeout,
            first_message_timeout_s=timeout, node=args.node_name, overwrite=args.overwrite,
            on_ready=lambda: print(f"recording {args.key} -> {args.out}: waiting for the "
                                   f"first message{wait}", file=sys.stderr, flush=True),
            on_first=lambda waited: print(
                f"first message {waited:.2f} s after subscribing"
                + (f": recording {args.duration:g} s from it" if args.duration else ""),
                file=sys.stderr, flush=True))
    if summary.first_wait_s is None:
        why = (f"stopped before the first message on {args.key}"
               if summary.stopped_by == "signal" else
               f"no message on {args.key} within {timeout:g} s of subscribing "
               "(--first-message-timeout)")
        print(f"gyro-ident record: {why}: nothing recorded, {args.out} not written",
              file=sys.stderr)
        return 1
    print(format_counts(summary.written, "messages per key:"), file=sys.stderr)
    if summary.json_invalid:
        print(format_counts(summary.json_invalid,
                            "JSON-encoded but not a JSON object (raw channel only):"),
              file=sys.stderr)
    if summary.params_keys:
        print("parameters stored as metadata: " + ", ".join(summary.params_keys),
              file=sys.stderr)
    print(final_line(summary, args), file=sys.stderr)
    return 0


def final_line(summary: RecordSummary, args: argparse.Namespace) -> str:
    """What was recorded: messages written of those received, the span of their receive
    times from the first message, and what stopped the recording."""
    assert summary.first_wait_s is not None
    if summary.stopped_by == "duration":
        stopped = f"--duration {args.duration:g} s from the first message"
    elif summary.stopped_by == "count":
        stopped = f"--count {args.count}"
    else:
        stopped = "a signal"
    late = "".join(f"; {n} received {what} not written" for n, what in (
        (summary.after_window, "after the --duration window"),
        (summary.beyond_count, "after --count was reached")) if n)
    return (f"recorded {summary.total_written} of {summary.received} received messages to "
            f"{summary.path}, spanning {summary.span_s:.3f} s from the first message "
            f"(received {summary.first_wait_s:.2f} s after subscribing) to the last; "
            f"stopped by {stopped}{late}")
