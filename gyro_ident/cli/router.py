"""``gyro-ident router --config deploy/router.json5``: a Zenoh router in a Python process.

No ``zenohd`` package is available from our registries; a zenoh-python session in
``router`` mode does the same job (:mod:`gyro_ident.nodes.router`). The router runs
until SIGINT or SIGTERM and then exits 0.

On start it prints one line to stdout, for people and for scripts::

    gyro-ident router: zid <ZID> listening on <ENDPOINT> [<ENDPOINT> ...]

The endpoints are the router's actual locators (a ``:0`` port shows as the port the
system picked) when the configuration enables the admin space (``adminspace: {enabled:
true}``, as the deploy/ configurations do), otherwise the configured endpoints.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gyro_ident.errors import UsageError
from gyro_ident.nodes.router import config_mode, serve
from gyro_ident.nodes.runtime import stop_on_signals
from gyro_ident.nodes.session import add_zenoh_args, config_error_line, config_from_args


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``router``."""
    p = subparsers.add_parser(
        "router", help="run a Zenoh router (the hub of a multi-host deployment)",
        description="Run a Zenoh session in router mode with a zenohd-compatible json5 "
        "configuration (deploy/router.json5, deploy/router-tls.json5) until SIGINT/SIGTERM. "
        "--listen replaces the configuration's listen endpoints.")
    p.add_argument("--config", dest="zenoh_config", metavar="FILE", default=None,
                   help="Zenoh json5 router configuration (the same file zenohd -c takes); "
                        "without it: listen on the rendezvous endpoint, no security")
    p.add_argument("--print-config", action="store_true",
                   help="print the effective configuration as JSON and exit")
    add_zenoh_args(p)
    # --zenoh-config is an alias of --config; the mode of this command is always router.
    for action in p._actions:
        if action.dest == "mode":
            action.help = "must be router, the default here"
    p.set_defaults(func=run, mode="router")


#: What :func:`config_mode` says before Zenoh's own message.
_INVALID = "invalid Zenoh configuration: "


def check_config_file(path: str) -> object:
    """The ``mode`` the ``--config`` file sets (:func:`config_mode`), refusing a file that
    is not a valid Zenoh json5 configuration in one line.

    Raises
    ------
    UsageError
        Naming the file and the fault (a directory, missing, or the line, column and
        reason of a syntax or schema error).
    """
    if Path(path).is_dir():
        raise UsageError(f"--config: {path} is a directory, not a configuration file")
    try:
        return config_mode(path)
    except UsageError as err:
        head, sep, detail = str(err).partition(_INVALID)
        if not sep:
            raise
        raise UsageError(f"{head}{sep}{config_error_line(detail)}") from None


def check_args(args: argparse.Namespace) -> None:
    """Reject a non-router ``--mode`` or configuration file before anything is opened.

    Raises
    ------
    UsageError
        If ``--mode`` is not ``router``, the configuration file is not a valid one
        (:func:`check_config_file`) or its ``mode`` is not ``router``.
    """
    if args.mode != "router":
        raise UsageError(f"--mode: the router command runs in router mode, not {args.mode!r}")
    if args.zenoh_config is not None:
        mode = check_config_file(args.zenoh_config)
        if mode not in (None, "router"):
            raise UsageError(
                f"--config: {args.zenoh_config} sets mode {mode!r}; a router configuration "
                "must set mode \"router\" (or leave it out)")


def run(args: argparse.Namespace) -> int:
    """Run the router until SIGINT/SIGTERM; 0 on a clean stop."""
    check_args(args)
    if args.print_config:
        print(json.dumps(json.loads(str(config_from_args(args))), indent=2))
        return 0
    with stop_on_signals() as stop:
        serve(args, stop)
    print("gyro-ident router: stopped", file=sys.stderr, flush=True)
    return 0
