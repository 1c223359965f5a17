"""``gyro-ident ros2``: every gyro's rate as ``sensor_msgs/msg/Imu`` for ROS 2 (rmw_zenoh).

A bridge node: it subscribes to every ``gyro/<id>/rates`` and ``gyro/<id>/status`` and
publishes, as the ROS 2 node ``<namespace>/<node name>`` on domain ``ROS_DOMAIN_ID``
(default 0), ``<namespace>/<ros name>/imu`` per gyro (best effort, volatile, keep last 5:
ROS's sensor-data profile) and ``/diagnostics`` every second (reliable, volatile, keep
last 1), with rmw_zenoh's attachments and liveliness tokens, so that ``ros2 topic list``
and ``ros2 topic echo /gyro/g1/imu`` see them. Target: ROS 2 Jazzy (rmw_zenoh_cpp 0.2);
layout in docs/ros2.md. ROS 2 nodes on rmw_zenoh reach it through their router
(``ros2 run rmw_zenoh_cpp rmw_zenohd``): connect the bridge to it in client mode,
``--mode client --connect tcp/<router>:7447``.

The bridge is a node of its own rather than an option of ``gyro-estimator``: a slow ROS
consumer, a ROS name rule or a CDR type costs the bridge, never the estimator's worker;
one bridge serves a whole fleet, and it can run on the ROS host.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
from typing import Any

from gyro_ident.cli.auth_options import add_auth_args, auth_policy
from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.protocol.keys import RATES_PATTERN

__all__ = ["add_parser", "run", "validate"]

#: ROS 2's domain ids (0-232 are valid for DDS; rmw_zenoh takes the same range).
MAX_DOMAIN_ID = 232


def add_parser(subparsers: Any) -> None:
    """Register the ``ros2`` command."""
    p = subparsers.add_parser("ros2", help="republish every gyro's rate as ROS 2 Imu "
                              "(rmw_zenoh) with /diagnostics", description=__doc__)
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="ROS domain (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--namespace", default="/gyro",
                   help="ROS namespace of the node and of the gyros' topics (default: /gyro)")
    p.add_argument("--node-name", default="gyro_ident_ros2",
                   help="ROS node name (default: gyro_ident_ros2)")
    p.add_argument("--frame-id", default="{id}", metavar="TEMPLATE",
                   help="header.frame_id, {id} replaced by the gyro id (default: {id})")
    p.add_argument("--max-gyros", type=int, default=1024, metavar="N",
                   help="gyros bridged at once (default: 1024)")
    p.add_argument("--gyro-ttl", type=float, default=60.0, metavar="S",
                   help="unpublish a gyro silent for S seconds (default: 60)")
    p.add_argument("--stale", type=float, default=2.0, metavar="S",
                   help="a gyro without an estimate for S seconds is STALE in /diagnostics "
                        "(default: 2)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until SIGINT/SIGTERM)")
    add_auth_args(p, "rate and status samples")
    add_zenoh_args(p)
    p.set_defaults(func=run)


def domain_id(args: argparse.Namespace) -> int:
    """``--domain-id``, else ``$ROS_DOMAIN_ID``, else 0; ``UsageError`` when not valid."""
    if args.domain_id is not None:
        value, source = args.domain_id, "--domain-id"
    else:
        text = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
        source = "ROS_DOMAIN_ID"
        try:
            value = int(text)
        except ValueError:
            raise UsageError(f"{source}: not an integer: {text!r}") from None
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise UsageError(f"{source}: {value} is not a ROS domain id (0-{MAX_DOMAIN_ID})")
    return int(value)


def validate(args: argparse.Namespace) -> tuple[int, Any]:
    """Check every option before a session opens; returns the domain id and the
    :class:`~gyro_ident.protocol.auth.AuthPolicy` of ``--keys`` (None without)."""
    from gyro_ident.protocol.ros2_names import (
        validate_frame_template,
        validate_namespace,
        validate_ros_name,
    )

    try:
        validate_namespace(args.namespace)
        validate_frame_template(args.frame_id)
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    try:
        validate_ros_name(args.node_name, "--node-name")
    except ValueError as err:
        raise UsageError(str(err)) from None
    for option, value, ok in (
            ("--max-gyros", args.max_gyros, 1 <= args.max_gyros <= 100_000),
            ("--gyro-ttl", args.gyro_ttl, math.isfinite(args.gyro_ttl) and args.gyro_ttl > 0),
            ("--stale", args.stale, math.isfinite(args.stale) and args.stale > 0),
            ("--duration", args.duration, args.duration is None
             or (math.isfinite(args.duration) and args.duration > 0))):
        if not ok:
            raise UsageError(f"{option}: out of range or not finite: {value}")
    validate_zenoh_args(args)
    auth = auth_policy(args)
    return domain_id(args), auth


def run(args: argparse.Namespace) -> int:
    """Bridge until SIGINT/SIGTERM (or ``--duration``); counts on stderr at the end."""
    from gyro_ident.nodes.runtime import stop_on_signals

    domain, auth = validate(args)
    with stop_on_signals(logging.getLogger("gyro_ident.ros2")) as stop:
        return _bridge(args, domain, auth, stop)


def _bridge(args: argparse.Namespace, domain: int, auth: Any, stop: threading.Event) -> int:
    """Open the session and bridge until ``stop`` (or ``--duration``)."""
    from gyro_ident.nodes.ros2_bridge import run_bridge
    from gyro_ident.protocol.rmw_zenoh import DISTRO
    from gyro_ident.protocol.ros2_bridge import BridgeConfig

    timer = None
    if args.duration is not None:
        timer = threading.Timer(args.duration, stop.set)
        timer.daemon = True
    with open_session(args) as session:
        config = BridgeConfig(domain_id=domain, zid=str(session.info.zid()),
                              node=args.node_name, namespace=args.namespace,
                              frame_id=args.frame_id, max_gyros=args.max_gyros,
                              ttl_s=args.gyro_ttl, stale_s=args.stale, auth=auth)

        def ready(_core: object) -> None:
            print(f"gyro-ident ros2: node {args.namespace.rstrip('/')}/{args.node_name} on "
                  f"ROS domain {domain} (rmw_zenoh, {DISTRO}), zid {config.zid}: bridging "
                  f"{RATES_PATTERN}", file=sys.stderr, flush=True)
            if timer is not None:
                timer.start()

        core = run_bridge(session, config, stop, on_ready=ready)
    counts = ", ".join(f"{k} {n}" for k, n in sorted(core.counts.items())) or "nothing"
    print(f"gyro-ident ros2: {counts}", file=sys.stderr)
    return 0
