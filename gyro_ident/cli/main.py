"""``gyro-ident``: the project's tools, one sub-command per module of this package.

Each command module defines ``add_parser(subparsers)`` (which registers its parser and
sets ``func``) and keeps its own logic; this module dispatches, turns the project's
errors into a clear message and a non-zero exit, and passes every command's description
(often its module docstring, reST) through :func:`gyro_ident.cli.helptext.plain_help`,
so that ``--help`` shows plain text.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from gyro_ident import __version__
from gyro_ident.cli.helptext import plain_help
from gyro_ident.errors import GyroIdentError
from gyro_ident.nodes.runtime import configure_logging, lenient_streams

#: Command modules under ``gyro_ident.cli``, in the order ``--help`` lists them (a
#: module's command is its name with ``-`` for ``_``: ``export_ros2`` is ``export-ros2``).
COMMANDS: tuple[str, ...] = ("paper", "validity", "sub", "record", "replay", "estimate", "router",
                              "report", "demo", "fleet", "characterize", "warmup",
                              "keygen", "ros2", "export_ros2")

log = logging.getLogger("gyro_ident")


def build_parser() -> argparse.ArgumentParser:
    """The full ``gyro-ident`` parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog="gyro-ident",
        description="Angular-rate identification for nonlinear MEMS gyroscopes.",
    )
    parser.add_argument("--version", action="version", version=f"gyro-ident {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"gyro_ident.cli.{name}")
        module.add_parser(sub)
    for command in sub.choices.values():  # reST docstrings -> plain, pre-filled text
        command.description = plain_help(command.description)
        command.epilog = plain_help(command.epilog)
        command.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``gyro-ident``; returns the process exit code."""
    lenient_streams()
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    try:
        code = args.func(args)
    except GyroIdentError as err:
        print(f"gyro-ident {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (``| head``): end as SIGPIPE would
        _quiet_stdout()
        return 128 + 13
    return int(code or 0)


def _quiet_stdout() -> None:
    """Standard output to the null device, so that the interpreter's last flush of what
    a closed pipe did not take raises nothing more (Python's ``signal`` docs, SIGPIPE)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())
