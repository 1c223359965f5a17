"""``gyro-estimator``: identify the angular rate of every gyro publishing signal chunks.

Subscribes to ``gyro/*/signals`` (or ``gyro/<id>/signals`` for each ``--gyro-id``),
runs the pure estimator core (:mod:`gyro_ident.estimator.pipeline`) per gyro and
publishes ``gyro/<id>/rate``, ``gyro/<id>/status`` and the queryable
``gyro/<id>/rate/last`` (see :mod:`gyro_ident.nodes.estimator`). The device model
comes from ``--params NAME|FILE`` or, when omitted, from the simulator's queryable
``gyro/<id>/params`` (a bounded query; failures are counted as ``params_unavailable``
on the status topic and retried, the chunks meanwhile counted as ``no_params``).

Every option is validated before the Zenoh session is opened: bad options give a
message on stderr and exit status 2. SIGINT/SIGTERM stop the node cleanly (exit 0).

Examples
--------
With the simulator's parameters (asked over Zenoh)::

    gyro-sim --params SET5 --as-fast-as-possible &
    gyro-estimator

A fixed device model, one gyro, the (88) formula fed to the filter::

    gyro-estimator --params SET5 --gyro-id g1 --method 88 --window-periods 100
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from gyro_ident.cli.auth_options import add_auth_args, auth_policy
from gyro_ident.cli.pilot_args import add_pilot_args, readout_fields
from gyro_ident.errors import GyroIdentError, UsageError
from gyro_ident.estimator.methods import (
    DEFAULT_OUTPUT_DECIMATION,
    DEFAULT_WINDOW_PERIODS,
    METHODS,
    RATE_BANDWIDTHS_HELP,
    bandwidths_arg,
)
from gyro_ident.nodes.runtime import (
    announce_compiling,
    configure_logging,
    exit_now,
    lenient_streams,
    pin_mmap_threshold,
    stop_on_signals,
)
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.params import GyroParams, load_params, preset
from gyro_ident.protocol.keys import validate_gyro_id
from gyro_ident.protocol.params_check import check_physical
from gyro_ident.protocol.wire import MAX_CHUNK_SAMPLES, MAX_PAYLOAD_BYTES
from gyro_ident.validation import format_validation_error

__all__ = ["build_parser", "build_settings", "main"]

log = logging.getLogger("gyro_ident.cli.estimator")


def build_parser() -> argparse.ArgumentParser:
    """The ``gyro-estimator`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="gyro-estimator",
        description="Identify the angular rate ωz of MEMS gyroscopes from their drive and "
                    "sense signals on Zenoh (lock-in demodulation, (87)/(88)/σ2-corrected "
                    "identification, Kalman filter, σ2-sensitivity warnings).",
    )
    _add_device_args(parser)
    _add_estimator_args(parser)
    add_auth_args(parser, "chunks", " (counted as unsigned_accepted)")
    _add_node_args(parser)
    add_pilot_args(parser)
    add_zenoh_args(parser)
    return parser


def _add_device_args(parser: argparse.ArgumentParser) -> None:
    """Add the "device and gyros" option group (model source, gyro selection)."""
    dev = parser.add_argument_group("device and gyros")
    dev.add_argument("--params", default=None, metavar="NAME|FILE",
                     help="device model: preset (SET5, ...) or TOML/JSON file; default: "
                          "ask the simulator's gyro/<id>/params queryable")
    dev.add_argument("--params-timeout", type=float, default=2.0, metavar="S",
                     help="bound of one params query (default 2 s)")
    dev.add_argument("--params-retry", type=float, default=5.0, metavar="S",
                     help="wait before asking again after a failed query (default 5 s)")
    dev.add_argument("--gyro-id", action="append", default=None, metavar="ID",
                     help="serve only this gyro (repeatable; default: every gyro)")


def _add_estimator_args(parser: argparse.ArgumentParser) -> None:
    """Add the "estimator" option group (window, method, Kalman and warning tuning)."""
    est = parser.add_argument_group("estimator")
    est.add_argument("--window-periods", type=float, default=DEFAULT_WINDOW_PERIODS,
                     metavar="N", help="demodulation window, drive periods "
                                       f"(default {DEFAULT_WINDOW_PERIODS:g})")
    est.add_argument("--every", type=int, default=DEFAULT_OUTPUT_DECIMATION, metavar="K",
                     help="publish every K-th window estimate "
                          f"(default {DEFAULT_OUTPUT_DECIMATION})")
    est.add_argument("--method", choices=METHODS, default=METHODS[0],
                     help="what is published as omega_z: the dynamic filter or a "
                          f"quasi-static formula (default {METHODS[0]})")
    est.add_argument("--rate-bandwidths", type=bandwidths_arg, default=None, metavar="B,B,..",
                     help=RATE_BANDWIDTHS_HELP)
    est.add_argument("--tracking-index", type=float, default=None, metavar="L",
                     help="Kalman tracking index q T³/R (default 1e-3)")
    est.add_argument("--chi2-gate", type=float, default=None, metavar="G",
                     help="Kalman jump gate on the normalised innovation (default 16)")
    est.add_argument("--sigma2-tol", type=float, default=None, metavar="X",
                     help="warn when |σ2| exceeds X (default 1e-4)")
    est.add_argument("--bias-tol", type=float, default=None, metavar="X",
                     help="warn when |ω88 − ωcorrected|/|ωcorrected| exceeds X (default 0.01)")
    est.add_argument("--fold-check", choices=("exact", "index", "off"), default=None,
                     help="jump-risk test (default exact; 'index' is much cheaper)")
    est.add_argument("--min-drive-amplitude", type=float, default=None, metavar="A",
                     help="a1 below A: drive collapsed (default 1e-7)")
    est.add_argument("--saturation-level", type=float, default=None, metavar="X",
                     help="warn when |φ| or |ϑ| reaches X (default: off)")


def _add_node_args(parser: argparse.ArgumentParser) -> None:
    """Add the "node" option group (status, buffering, limits, fleet, verbosity)."""
    node = parser.add_argument_group("node")
    node.add_argument("--node-name", default=None, metavar="NAME",
                      help="node name in the status messages (default est-<pid>)")
    node.add_argument("--status-period", type=float, default=1.0, metavar="S",
                      help="seconds between status messages (default 1)")
    node.add_argument("--per-estimate-rate", action="store_true",
                      help="also publish every estimate on gyro/<id>/rate, one RateMessage "
                           "per sample, beside the chunk's batch on gyro/<id>/rates (for "
                           "subscribers that read gyro/<id>/rate)")
    node.add_argument("--queue-size", type=int, default=4096, metavar="N",
                      help="chunks buffered between Zenoh and the worker (default 4096)")
    node.add_argument("--overflow-wait", type=float, default=1.0, metavar="S",
                      help="how long a full buffer holds up the sender before a chunk is "
                           "dropped and counted as overflow (default 1 s)")
    node.add_argument("--queue-bytes", type=int, default=256 << 20, metavar="BYTES",
                      help="payload bytes buffered between Zenoh and the worker (default "
                           "256 MiB); the buffer is shared fairly between the gyros")
    node.add_argument("--max-chunk-samples", type=int, default=None, metavar="N",
                      help="refuse a chunk of more than N samples per channel before it is "
                           f"copied (too_large; default {MAX_CHUNK_SAMPLES}, the wire "
                           "format's limit): bounds what a flood of large chunks costs")
    node.add_argument("--max-gyros", type=int, default=1000, metavar="N",
                      help="most gyros served at once; chunks of further ids are refused and "
                           "counted as gyro_limit (default 1000)")
    node.add_argument("--gyro-ttl", type=float, default=60.0, metavar="S",
                      help="drop a gyro's state after S s without a chunk (default 60)")
    node.add_argument("--stale-after", type=float, default=3.0, metavar="S",
                      help="status 'stale' after S s without a chunk (default 3)")
    node.add_argument("--fleet", action="store_true",
                      help="share the gyros with the other --fleet estimators: serve only "
                           "those the rendezvous assignment over the live members gives "
                           "this node, take over a dead member's (gyro_ident.nodes.fleet; "
                           "--node-name must be unique in the fleet)")
    node.add_argument("--fleet-subscribe", choices=("owned", "all"), default="owned",
                      help="with --fleet: 'owned' (default) subscribes to the signals of each "
                           "gyro this member serves, found by its simulator's liveliness "
                           "token gyro/<id>/alive (a gyro without one is not served); 'all' "
                           "subscribes to gyro/*/signals and drops the other members' chunks")
    node.add_argument("--fleet-key", type=Path, default=None, metavar="FILE",
                      help="with --fleet: a key file shared by every member (e.g. "
                           "gyro-ident keygen --gyro fleet --out DIR, mode 0600): the node "
                           "status is signed with it and only members whose statuses "
                           "verify count (a forged token or status takes no gyro)")
    node.add_argument("-v", "--verbose", action="count", default=0, help="more logging")


def _estimator_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The EstimatorConfig fields given on the command line (without params)."""
    kalman = {k: v for k, v in (("tracking_index", args.tracking_index),
                                ("chi2_gate", args.chi2_gate)) if v is not None}
    warn = {k: v for k, v in (("sigma2_tol", args.sigma2_tol), ("bias_tol", args.bias_tol),
                              ("fold_check", args.fold_check),
                              ("min_drive_amplitude", args.min_drive_amplitude),
                              ("saturation_level", args.saturation_level)) if v is not None}
    out: dict[str, Any] = {"window_periods": args.window_periods,
                           "output_decimation": args.every, "method": args.method}
    if args.max_chunk_samples is not None:
        if not 1 <= args.max_chunk_samples <= MAX_CHUNK_SAMPLES:
            raise UsageError(f"--max-chunk-samples: must be 1..{MAX_CHUNK_SAMPLES}, got "
                             f"{args.max_chunk_samples}")
        out["max_chunk_samples"] = args.max_chunk_samples
    if kalman:
        out["kalman"] = kalman
    if warn:
        out["warnings"] = warn
    out.update(readout_fields(args))  # else each simulator's statement (ParamsMessage)
    return out


def build_settings(args: argparse.Namespace) -> Any:
    """Validate every option (no Zenoh involved); return the node's settings.

    Raises
    ------
    GyroIdentError
        On any invalid option or parameter file.
    """
    from gyro_ident.estimator.pipeline import EstimatorConfig
    from gyro_ident.nodes.estimator import NodeSettings

    validate_zenoh_args(args)
    for name, value in sorted(vars(args).items()):  # NaN and inf never pass
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--{name.replace('_', '-')}: must be finite, got {value}")
    params: GyroParams | None = load_params(args.params) if args.params is not None else None
    if params is not None:
        try:
            check_physical(params)
        except ValueError as err:
            raise UsageError(f"--params {args.params}: not usable for estimation: {err}") \
                from None
    fields = _estimator_fields(args)
    try:  # check the estimator options now, against the real or a stand-in device
        cfg = EstimatorConfig.model_validate({**fields, "params": params or preset("SET5")})
    except ValidationError as err:
        raise UsageError(format_validation_error(err, "config")) from None
    ids = None
    if args.gyro_id:
        for gid in args.gyro_id:
            try:
                validate_gyro_id(gid)
            except ValueError as err:
                raise UsageError(f"--gyro-id: {err}") from None
        ids = tuple(dict.fromkeys(args.gyro_id))
    for name in ("params_timeout", "params_retry", "status_period", "overflow_wait",
                 "gyro_ttl", "stale_after"):
        value = getattr(args, name)
        if not value > 0 or value == float("inf"):
            raise UsageError(f"--{name.replace('_', '-')}: must be > 0 and finite, got {value}")
    if not 1 <= args.queue_size <= 1 << 20:
        raise UsageError(f"--queue-size: must be 1..{1 << 20}, got {args.queue_size}")
    if not MAX_PAYLOAD_BYTES <= args.queue_bytes <= 1 << 36:
        raise UsageError(f"--queue-bytes: must be {MAX_PAYLOAD_BYTES}..{1 << 36} (at least "
                         f"one largest chunk), got {args.queue_bytes}")
    if not 1 <= args.max_gyros <= 100_000:
        raise UsageError(f"--max-gyros: must be 1..100000, got {args.max_gyros}")
    auth = auth_policy(args, ids)
    fleet_key = None
    if args.fleet_key is not None:
        if not args.fleet:
            raise UsageError("--fleet-key needs --fleet")
        from gyro_ident.protocol.auth import read_key

        fleet_key = read_key(args.fleet_key)
    node_name = args.node_name or f"est-{os.getpid()}"
    try:  # the name is a key chunk: gyro/estimator/<node>/status and .../alive
        validate_gyro_id(node_name)
    except ValueError as err:
        raise UsageError(f"--node-name: {err}".replace("gyro id", "node name")) from None
    # only what the options set: a simulator's statements (θ1, the c2 spread, its pilot)
    # apply where the command line says nothing (ParamsResolver.config)
    config = cfg.model_dump(exclude={"params"}, exclude_unset=True)
    return NodeSettings(
        node=node_name, config=config, params=params, gyro_ids=ids,
        params_timeout_s=args.params_timeout, params_retry_s=args.params_retry,
        status_period_s=args.status_period, queue_size=args.queue_size,
        queue_bytes=args.queue_bytes, overflow_wait_s=args.overflow_wait,
        max_gyros=args.max_gyros, gyro_ttl_s=args.gyro_ttl, stale_after_s=args.stale_after,
        auth=auth, fleet_key=fleet_key, per_estimate_rate=args.per_estimate_rate,
        subscribe_owned=bool(args.fleet) and args.fleet_subscribe == "owned",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``gyro-estimator``; returns the exit status."""
    lenient_streams()
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    pin_mmap_threshold()  # refused large chunks leave no heap behind
    with stop_on_signals(log) as stop:
        return _run(args, stop)


def _run(args: argparse.Namespace, stop: threading.Event) -> int:
    """Check the options, open the session and run the node until ``stop``."""
    try:
        settings = build_settings(args)
    except GyroIdentError as err:
        print(f"gyro-estimator: error: {err}", file=sys.stderr)
        return 2
    if stop.is_set():
        return 0
    from gyro_ident.nodes.estimator import EstimatorNode

    try:
        session = open_session(args)
    except GyroIdentError as err:
        print(f"gyro-estimator: error: {err}", file=sys.stderr)
        return 1
    from gyro_ident.estimator.warmup import warm_up_kernels

    announce_compiling("gyro-estimator", warm_up_kernels())
    if args.fleet:  # fleet membership gate: which gyros this node serves
        from gyro_ident.nodes.fleet import fleet_estimator
        fleet_estimator(session, settings).run(stop)
    else:
        EstimatorNode(session, settings).run(stop)
    return 0


def console_main() -> None:
    """The ``gyro-estimator`` console script: :func:`main`, then an immediate exit
    (:func:`gyro_ident.nodes.runtime.exit_now`)."""
    exit_now(main())


if __name__ == "__main__":
    console_main()
