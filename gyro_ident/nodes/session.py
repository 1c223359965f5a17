"""The one place where gyro-ident opens Zenoh sessions.

Every node and tool of the project (``gyro-sim``, ``gyro-estimator``, ``gyro-ident sub``)
shares the options added by :func:`add_zenoh_args`, after the pattern of zenoh-python's
``examples/common/common.py``:

``--mode peer|client|router``
    Zenoh session mode (default ``peer``).
``--connect ENDPOINT`` (repeatable), ``--listen ENDPOINT`` (repeatable)
    Explicit endpoints, e.g. ``tcp/127.0.0.1:7447``.
``--zenoh-config FILE``
    A Zenoh json5 configuration file, applied first; the options above override it.
``--rendezvous ENDPOINT``
    The loopback meeting point of the automatic scheme below (default
    ``tcp/127.0.0.1:7447``, or the environment variable ``GYRO_IDENT_RENDEZVOUS``).
``--multicast-scouting``
    Opt back in to UDP multicast scouting (off by default: only loopback traffic).

Automatic loopback scheme (no router needed)
--------------------------------------------
When none of ``--connect``, ``--listen`` and ``--zenoh-config`` is given, a ``peer``
first tries to *listen* on the rendezvous endpoint. If that fails (the port is taken,
normally by another gyro-ident node), it listens on an ephemeral loopback port
``tcp/127.0.0.1:0`` and *connects* to the rendezvous endpoint instead. Gossip scouting
(Zenoh's default, carried over the TCP links, no multicast) then tells every peer about
the others' ephemeral listeners, and the peers connect to each other directly; so the
mesh survives the node holding the rendezvous port going away, and the connecting peers
keep retrying the rendezvous endpoint, so whichever node starts next and takes the
free port joins them again. A ``router`` listens on the rendezvous endpoint, a
``client`` connects to it.

A sender whose reliable BLOCK messages cannot be queued closes the link after
``transport/link/tx/queue/congestion_control/block/wait_before_close``; Zenoh's 5 s is
raised to :data:`BLOCK_WAIT_BEFORE_CLOSE_US` (30 s, the value of every deploy config)
unless the ``--zenoh-config`` file sets another value. A replay or an as-fast-as-possible
simulator then waits for an estimator stalled a few seconds (a loaded machine, a paused
process) instead of closing its link and losing what it had queued.

A receiver reassembles a message of up to ``transport/link/rx/max_message_size`` bytes
before any callback sees it; Zenoh's 1 GiB is lowered to :data:`RX_MAX_MESSAGE_BYTES`
(the largest valid signal chunk, :data:`~gyro_ident.protocol.wire.MAX_PAYLOAD_BYTES`,
with room for its key expression, attachment and framing) unless the ``--zenoh-config``
file sets another value. Zenoh's transport drops a larger message (the link stays up)
without reporting it, so it is not counted by the nodes; it costs the receiver at most
this bound of memory.

Multicast scouting is disabled unless ``--multicast-scouting`` is given (or a
``--zenoh-config`` file sets ``scouting/multicast/enabled`` itself), and every default
endpoint is on 127.0.0.1: nothing leaves the machine unless asked to. In particular a
peer or router whose listen endpoints are given neither by ``--listen`` nor by its
``--zenoh-config`` file listens on loopback (peer ``tcp/127.0.0.1:0``, router the
rendezvous endpoint), never on Zenoh's every-interface default ``tcp/[::]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import socket
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import zenoh

from gyro_ident.errors import GyroIdentError, UsageError
from gyro_ident.protocol.wire import MAX_PAYLOAD_BYTES

__all__ = [
    "BLOCK_WAIT_BEFORE_CLOSE_US",
    "CLOSE_TIMEOUT_S",
    "DEFAULT_RENDEZVOUS",
    "EPHEMERAL_LOOPBACK",
    "RX_MAX_MESSAGE_BYTES",
    "ZenohSessionError",
    "add_zenoh_args",
    "close_session",
    "config_error_line",
    "config_from_args",
    "free_port",
    "open_session",
    "validate_zenoh_args",
    "zenoh_reason",
]

log = logging.getLogger(__name__)

#: Default meeting point of the automatic loopback scheme.
DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
#: Environment variable overriding :data:`DEFAULT_RENDEZVOUS`.
RENDEZVOUS_ENV = "GYRO_IDENT_RENDEZVOUS"
#: Listener used by a peer that could not take the rendezvous port.
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"

#: How long a reliable BLOCK message may wait for room before Zenoh closes the link.
BLOCK_WAIT_BEFORE_CLOSE_US = 30_000_000
_WAIT_BEFORE_CLOSE = "transport/link/tx/queue/congestion_control/block/wait_before_close"
_ZENOH_WAIT_BEFORE_CLOSE_US = 5_000_000  # Zenoh's own default
#: The largest message a session of ours reassembles (bytes).
RX_MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + (64 << 10)
_RX_MAX_MESSAGE = "transport/link/rx/max_message_size"
_ZENOH_RX_MAX_MESSAGE = 1 << 30  # Zenoh's own default

_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9+-]*/\S+\Z")
_MODES = ("peer", "client", "router")


class ZenohSessionError(GyroIdentError, RuntimeError):
    """A Zenoh session could not be configured or opened."""


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add the project's shared Zenoh session options to ``parser``."""
    group = parser.add_argument_group("Zenoh session")
    group.add_argument("--mode", choices=_MODES, default=None,
                       help="Zenoh session mode (default: the --zenoh-config file's mode, "
                            "else peer)")
    group.add_argument("--connect", metavar="ENDPOINT", action="append", default=None,
                       help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--listen", metavar="ENDPOINT", action="append", default=None,
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable)")
    group.add_argument("--zenoh-config", metavar="FILE", default=None,
                       help="Zenoh json5 configuration file (the options above override it)")
    group.add_argument("--rendezvous", metavar="ENDPOINT",
                       default=os.environ.get(RENDEZVOUS_ENV, DEFAULT_RENDEZVOUS),
                       help="loopback meeting point used when no --connect/--listen/"
                            f"--zenoh-config is given (default: ${RENDEZVOUS_ENV} or "
                            f"{DEFAULT_RENDEZVOUS})")
    group.add_argument("--multicast-scouting", action="store_true",
                       help="enable UDP multicast scouting (off by default: loopback only)")


def _check_endpoint(option: str, endpoint: str) -> None:
    if not _ENDPOINT_RE.match(endpoint):
        raise UsageError(
            f"{option}: {endpoint!r} is not a Zenoh endpoint (expected PROTO/ADDRESS, "
            "e.g. tcp/127.0.0.1:7447)"
        )


#: Zenoh's json5 syntax error: `` --> LINE:COL`` ... ``= REASON at <rust source>``.
_SYNTAX_AT = re.compile(r"-->\s*(\d+):(\d+)")
_SYNTAX_REASON = re.compile(r"^\s*=\s*(.+)$", re.MULTILINE)
#: Zenoh's schema error: ``Message { msg: "REASON", location: Some(Location { line: L,
#: column: C }) }``.
_SCHEMA = re.compile(r'msg:\s*"((?:[^"\\]|\\.)*)".*?line:\s*(\d+),\s*column:\s*(\d+)',
                     re.DOTALL)


#: The ``at <rust source>:<line>.`` that ends a Zenoh error's message.
_RUST_SOURCE = re.compile(r"\s+at /\S+\.rs:\d+\.?$")


def zenoh_reason(text: str) -> str:
    """A Zenoh error's message without the location in Zenoh's Rust source."""
    return _RUST_SOURCE.sub("", text.strip())


def config_error_line(text: str) -> str:
    """Zenoh's (multi-line, caret-diagram) configuration error as one line: ``line L,
    column C: REASON`` when it says where, else its text joined, without the location
    in zenoh's Rust source."""
    schema = _SCHEMA.search(text)
    if schema:
        return f"line {schema.group(2)}, column {schema.group(3)}: {schema.group(1)}"
    where = _SYNTAX_AT.search(text)
    reason = _SYNTAX_REASON.search(text)
    if where and reason:
        why = zenoh_reason(reason.group(1).strip())
        return f"line {where.group(1)}, column {where.group(2)}: {why}"
    flat = " ".join(part.strip() for part in text.splitlines() if part.strip())
    return zenoh_reason(flat)


def validate_zenoh_args(args: argparse.Namespace) -> None:
    """Check the Zenoh options without opening anything.

    Raises
    ------
    UsageError
        If an endpoint is malformed or the configuration file is missing or invalid.
    """
    if args.mode is not None and args.mode not in _MODES:
        raise UsageError(f"--mode: must be one of {', '.join(_MODES)}, got {args.mode!r}")
    for option, endpoints in (("--connect", args.connect), ("--listen", args.listen)):
        for endpoint in endpoints or ():
            _check_endpoint(option, endpoint)
    _check_endpoint("--rendezvous", args.rendezvous)
    if args.zenoh_config is not None:
        path = Path(args.zenoh_config)
        if path.is_dir():
            raise UsageError(f"--zenoh-config: {path} is a directory, not a configuration "
                             "file")
        if not path.is_file():
            raise UsageError(f"--zenoh-config: no such file: {path}")
        try:
            zenoh.Config.from_file(str(path))
        except zenoh.ZError as err:
            raise UsageError(f"--zenoh-config: {path}: invalid Zenoh configuration: "
                             f"{config_error_line(str(err))}") from None


def effective_mode(args: argparse.Namespace) -> str:
    """The session mode: ``--mode`` if given, else the config file's ``mode``, else peer."""
    if args.mode is not None:
        return str(args.mode)
    if args.zenoh_config is not None:
        try:
            mode = json.loads(zenoh.Config.from_file(str(args.zenoh_config)).get_json("mode"))
        except (zenoh.ZError, ValueError):
            mode = None
        if mode in _MODES:
            return str(mode)
    return "peer"


def _automatic(args: argparse.Namespace) -> bool:
    """True when the automatic loopback scheme applies (no explicit topology given)."""
    return args.connect is None and args.listen is None and args.zenoh_config is None


def _config_listens(conf: zenoh.Config) -> bool:
    """Whether ``conf`` names its listen endpoints (Zenoh's own default is a per-mode map)."""
    try:
        value = json.loads(conf.get_json("listen/endpoints"))
    except (zenoh.ZError, ValueError):
        return False
    return isinstance(value, list)


def config_from_args(
    args: argparse.Namespace, *, take_rendezvous: bool = True
) -> zenoh.Config:
    """Build the :class:`zenoh.Config` described by the shared options.

    Parameters
    ----------
    args
        Parsed options of :func:`add_zenoh_args`.
    take_rendezvous
        Under the automatic scheme, whether a peer listens on the rendezvous endpoint
        (first attempt) or listens on an ephemeral loopback port and connects to it
        (fallback). Ignored when endpoints are given explicitly.

    Raises
    ------
    UsageError
        If the options are invalid.
    """
    validate_zenoh_args(args)
    conf = (
        zenoh.Config.from_file(str(args.zenoh_config))
        if args.zenoh_config is not None
        else zenoh.Config()
    )
    mode = effective_mode(args)
    conf.insert_json5("mode", json.dumps(mode))
    listen: list[str] | None = args.listen
    connect: list[str] | None = args.connect
    if _automatic(args):
        if mode == "router":
            listen, connect = [args.rendezvous], []
        elif mode == "client":
            listen, connect = None, [args.rendezvous]
        elif take_rendezvous:
            listen, connect = [args.rendezvous], []
        else:
            listen, connect = [EPHEMERAL_LOOPBACK], [args.rendezvous]
    elif listen is None and mode in ("peer", "router") and not _config_listens(conf):
        # Zenoh's defaults (peer tcp/[::]:0, router tcp/[::]:7447) bind every interface:
        # listen on loopback unless the options or the config file say otherwise
        listen = [EPHEMERAL_LOOPBACK] if mode == "peer" else [args.rendezvous]
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if args.multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "true")
    elif args.zenoh_config is None or json.loads(
        conf.get_json("scouting/multicast/enabled")
    ) is None:
        conf.insert_json5("scouting/multicast/enabled", "false")
    if json.loads(conf.get_json(_WAIT_BEFORE_CLOSE)) == _ZENOH_WAIT_BEFORE_CLOSE_US:
        conf.insert_json5(_WAIT_BEFORE_CLOSE, str(BLOCK_WAIT_BEFORE_CLOSE_US))
    if json.loads(conf.get_json(_RX_MAX_MESSAGE)) == _ZENOH_RX_MAX_MESSAGE:
        conf.insert_json5(_RX_MAX_MESSAGE, str(RX_MAX_MESSAGE_BYTES))
    return conf


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """Open the Zenoh session described by the shared options.

    Under the automatic scheme a peer first tries to take the rendezvous endpoint and
    falls back to connecting to it (see the module docstring).

    Raises
    ------
    UsageError
        If the options are invalid.
    ZenohSessionError
        If Zenoh cannot open the session.
    """
    if _automatic(args) and effective_mode(args) == "peer":
        try:
            session = zenoh.open(config_from_args(args, take_rendezvous=True))
        except zenoh.ZError as err:
            log.info("rendezvous %s taken (%s); connecting to it", args.rendezvous, err)
        else:
            log.info("listening on rendezvous %s", args.rendezvous)
            return session
        try:
            return zenoh.open(config_from_args(args, take_rendezvous=False))
        except zenoh.ZError as err:
            raise ZenohSessionError(
                f"cannot open a Zenoh peer session via {args.rendezvous}: "
                f"{zenoh_reason(str(err))}"
            ) from err
    try:
        return zenoh.open(config_from_args(args))
    except zenoh.ZError as err:
        raise ZenohSessionError(
            f"cannot open the Zenoh session: {zenoh_reason(str(err))}") from err


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bound and released: taken again at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Closeable(Protocol):
    def close(self) -> object: ...


#: How long a node waits for its Zenoh session to close before it leaves without it.
CLOSE_TIMEOUT_S = 10.0


def close_session(session: _Closeable, timeout_s: float = CLOSE_TIMEOUT_S,
                  before: Callable[[], object] | None = None) -> bool:
    """Close ``session`` (after ``before``, the node's undeclarations), waiting at most
    ``timeout_s``; True if it closed in time.

    Undeclaring and closing take milliseconds; on rare occasions a Zenoh close
    (eclipse-zenoh/zenoh#969) or an undeclaration whose callback waits for the GIL
    (eclipse-zenoh/zenoh-python#434) does not return. Both run in a daemon thread, so
    that a node's way out stays bounded: what still runs after ``timeout_s`` is logged
    and left to end with the process (:func:`gyro_ident.nodes.runtime.exit_now`), whose
    links then close, which withdraws its liveliness tokens. What the node published
    before (its final statuses) is already on its links.
    """
    done = threading.Event()

    def _close() -> None:
        try:
            if before is not None:
                before()
            session.close()
        except Exception as err:  # a close that fails ends nothing more than the session
            log.warning("closing the Zenoh session failed: %s", zenoh_reason(str(err)))
        finally:
            done.set()

    threading.Thread(target=_close, name="zenoh-close", daemon=True).start()
    if done.wait(timeout_s):
        return True
    log.warning("the Zenoh session did not close within %.3g s; leaving without it",
                timeout_s)
    return False
