"""``gyro-ident replay IN.mcap``: republish a recording made by ``gyro-ident record``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from gyro_ident.errors import UsageError
from gyro_ident.nodes.replayer import MAX_LINGER_S
from gyro_ident.nodes.runtime import stop_on_signals
from gyro_ident.nodes.session import add_zenoh_args, open_session
from gyro_ident.offline.recording import format_counts


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``replay``."""
    p = subparsers.add_parser(
        "replay", help="republish a recording bit-exact, at its pace or faster",
        description="Republish the raw samples of IN.mcap (payload, encoding, attachment "
        "unchanged; reliable, congestion control BLOCK) with the recorded timing scaled by "
        "--speed, or as fast as possible with --max.")
    p.add_argument("input", type=Path, metavar="IN.mcap", help="recording to replay")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, metavar="X",
                      help="replay X times faster than recorded (default: 1)")
    pace.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--key", action="append", default=None, metavar="KEYEXPR",
                   help="replay only recorded keys intersecting KEYEXPR (repeatable)")
    p.add_argument("--remap", action="append", default=[], metavar="OLD=NEW",
                   help="rewrite the key prefix OLD to NEW, e.g. gyro/g1=gyro/g7 "
                   "(repeatable; the first match wins)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="replay the complete chunks of a truncated recording "
                   "(a recorder killed with SIGKILL) instead of refusing it")
    p.add_argument("--wait", type=float, default=2.0, metavar="S",
                   help="wait up to S seconds for subscribers before starting (default: 2)")
    p.add_argument("--no-params", action="store_true",
                   help="do not serve the recorded gyro/<id>/params on their queryables")
    p.add_argument("--linger", type=float, default=1.0, metavar="S",
                   help="keep the session open S seconds after the last sample, so that "
                   "samples still queued for a slow subscriber arrive and the recorded "
                   "params are still served; Ctrl-C ends it early (default: 1; 0 to "
                   f"{MAX_LINGER_S:g}, i.e. one day)")
    p.add_argument("--keys", type=Path, default=None, metavar="DIR",
                   help="sign every signal chunk anew, and the params replies, with its "
                   "gyro's key DIR/<id>.key, for estimators started with --keys (a signed "
                   "recording as recorded is refused by them as replayed)")
    add_zenoh_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Replay; the summary goes to stderr."""
    from gyro_ident.nodes.replayer import parse_key_filters, parse_remap, replay
    from gyro_ident.offline.recording import scan_recording

    if not args.max and not (0 < args.speed < float("inf")):
        raise UsageError(f"--speed must be a positive finite number, got {args.speed}")
    for name, value in (("--wait", args.wait), ("--linger", args.linger)):
        if not 0 <= value < math.inf:
            raise UsageError(f"{name} must be a finite number >= 0, got {value}")
    if args.linger > MAX_LINGER_S:
        raise UsageError(f"--linger must be at most {MAX_LINGER_S:g} s (one day), got "
                         f"{args.linger:g}")
    from gyro_ident.protocol.auth import load_keys

    keys = None if args.keys is None else load_keys(args.keys)  # bad: exit 2
    remaps = [parse_remap(spec) for spec in args.remap]
    parse_key_filters(args.key)
    scan = scan_recording(args.input, allow_truncated=args.allow_truncated)  # bad: exit 2
    with stop_on_signals() as stop, open_session(args) as session:
        summary = replay(session, args.input, speed=None if args.max else args.speed,
                         key_filters=args.key, remaps=remaps,
                         allow_truncated=args.allow_truncated, wait_s=args.wait,
                         serve_params=not args.no_params, stop=stop, scan=scan,
                         linger_s=args.linger, keys=keys)
    state = "interrupted" if summary.interrupted else "done"
    print(format_counts(summary.published, f"replay {state}: {sum(summary.published.values())}"
                        f" samples in {summary.elapsed_s:.2f} s (recorded span "
                        f"{summary.recorded_span_s:.2f} s), {summary.skipped} filtered out "
                        "(messages per key):"), file=sys.stderr)
    if keys is not None:
        print(f"gyro-ident replay: {summary.resigned} signal chunks signed anew"
              + (f", {summary.not_resigned} that do not decode replayed as recorded"
                 if summary.not_resigned else ""), file=sys.stderr)
    for key in sorted(summary.lost_subscribers):
        print(f"gyro-ident replay: warning: every subscriber of {key} went away during the "
              "replay (exited, or its link closed): it may have missed samples",
              file=sys.stderr)
    return 0
