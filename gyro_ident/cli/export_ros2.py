"""``gyro-ident export-ros2 IN.mcap OUT``: a recording as a rosbag2 bag for ROS 2 tools.

OUT is a new bag directory (metadata.yaml and one MCAP file, rosbag2 format version 9)
with ``<namespace>/<ros name>/imu`` (``sensor_msgs/msg/Imu``) per gyro and
``/diagnostics`` (``diagnostic_msgs/msg/DiagnosticArray``), built from the recording's
``gyro/<id>/rate`` and ``gyro/<id>/status`` samples exactly as ``gyro-ident ros2``
publishes them live (docs/ros2.md). ``ros2 bag info OUT``, ``ros2 bag play OUT`` and
rosbags' readers open it. OUT must not exist.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from gyro_ident.errors import UsageError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register the ``export-ros2`` command."""
    p = subparsers.add_parser("export-ros2", help="write a recording's rates as a ROS 2 "
                              "bag (rosbag2, MCAP storage)", description=__doc__)
    p.add_argument("recording", type=Path, metavar="IN.mcap", help="a gyro-ident recording")
    p.add_argument("out", type=Path, metavar="OUT", help="bag directory to create")
    p.add_argument("--namespace", default="/gyro",
                   help="ROS namespace of the gyros' topics (default: /gyro)")
    p.add_argument("--frame-id", default="{id}", metavar="TEMPLATE",
                   help="header.frame_id, {id} replaced by the gyro id (default: {id})")
    p.add_argument("--allow-truncated", action="store_true",
                   help="export what a recording cut short holds (its complete chunks)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export; one line per topic and the refusals on stderr."""
    from gyro_ident.offline.ros2_export import export_ros2
    from gyro_ident.protocol.ros2_names import validate_frame_template, validate_namespace

    try:
        validate_namespace(args.namespace)
        validate_frame_template(args.frame_id)
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    if not args.recording.is_file():
        raise UsageError(f"{args.recording}: no such recording")
    summary = export_ros2(args.recording, args.out, namespace=args.namespace,
                          frame_id=args.frame_id, allow_truncated=args.allow_truncated)
    for topic, n in sorted(summary.messages.items()):
        print(f"{topic}: {n} messages", file=sys.stderr)
    refused = {k: n for k, n in summary.counts.items()
               if k not in ("received", "published", "diagnostics") and n}
    if refused:
        print("rate messages without an Imu: " + ", ".join(
            f"{k} {n}" for k, n in sorted(refused.items())), file=sys.stderr)
    print(f"wrote {summary.path}", file=sys.stderr)
    return 0 if summary.messages else 1
