"""``gyro-ident record OUT.mcap``: record Zenoh samples into an MCAP file.

Layout of the file: :mod:`gyro_ident.offline.recording`; docs/recording.md. Every option
is checked before the output file is touched or a session opened (bad values: one line,
exit 2; an existing recording is never truncated by a rejected command).
``gyro-ident record --repair DAMAGED.mcap [--output FIXED.mcap]`` rewrites a recording
whose recorder was killed into a valid file (:mod:`gyro_ident.offline.repair`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.offline.recording import COMPRESSIONS, format_counts
from gyro_ident.protocol.keys import validate_gyro_id


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``record``."""
    p = subparsers.add_parser(
        "record", help="record Zenoh samples (bit-exact) into an MCAP file",
        description="Record every sample on the key expression into OUT.mcap: raw samples "
        "bit-exact for replay, JSON messages also on JSON-schema channels for Foxglove. "
        "Stops on SIGINT/SIGTERM, --duration or --count and prints messages per key.")
    p.add_argument("out", type=Path, metavar="OUT.mcap", help="file to write (overwritten)")
    p.add_argument("--key", default="gyro/**", help="key expression (default: gyro/**)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds")
    p.add_argument("--count", type=int, default=None, metavar="N",
                   help="stop after N samples")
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
    p.set_defaults(func=run)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs (previous handlers restored)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def validate(args: argparse.Namespace) -> None:
    """Every option's range, before any file or session is touched.

    Raises
    ------
    UsageError
        Naming the first bad option.
    """
    checks: list[tuple[str, float | int | None, bool]] = [
        ("--chunk-size", args.chunk_size, 1 <= args.chunk_size <= 1 << 30),
        ("--queue-size", args.queue_size, 1 <= args.queue_size <= 10_000_000),
        ("--flush-interval", args.flush_interval,
         math.isfinite(args.flush_interval) and 0 < args.flush_interval <= 3600),
        ("--params-timeout", args.params_timeout,
         math.isfinite(args.params_timeout) and 0 <= args.params_timeout <= 600),
    ]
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
    print(f"repaired {result.source} ({state}): {result.messages} messages on "
          f"{result.channels} channels -> {result.output}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    """Record until stopped; the summary goes to stderr."""
    validate(args)
    if args.repair:
        return repair(args)
    from gyro_ident.nodes.recorder import check_options, record

    check_options(args.out, args.key, args.duration, args.count)  # before any Zenoh I/O
    with stop_on_signals() as stop, open_session(args) as session:
        summary = record(
            session, args.out, key_expr=args.key, duration_s=args.duration,
            count=args.count, stop=stop, queue_size=args.queue_size,
            chunk_size=args.chunk_size, compression=args.compression,
            flush_interval_s=args.flush_interval, params_timeout_s=args.params_timeout,
            node=args.node_name,
            on_ready=lambda: print(f"recording {args.key} -> {args.out}", file=sys.stderr,
                                   flush=True))
    print(format_counts(summary.written, f"recorded {summary.total_written} of "
                        f"{summary.received} received samples in {summary.elapsed_s:.1f} s "
                        f"to {summary.path} (messages per key):"), file=sys.stderr)
    if summary.discarded:
        print(f"{summary.discarded} samples received after --count was reached were not "
              "written", file=sys.stderr)
    if summary.json_invalid:
        print(format_counts(summary.json_invalid,
                            "JSON-encoded but not a JSON object (raw channel only):"),
              file=sys.stderr)
    if summary.params_keys:
        print("parameters stored as metadata: " + ", ".join(summary.params_keys),
              file=sys.stderr)
    return 0
