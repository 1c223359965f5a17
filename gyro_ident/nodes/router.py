"""A Zenoh router in a Python process (``gyro-ident router``): load its configuration,
report its actual locators, route until stopped.

A zenoh-python session in ``router`` mode routes, authenticates (TLS, mutual TLS,
user/password) and enforces access control exactly like ``zenohd`` (same Rust core, same
json5 configuration); see deploy/README.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from pathlib import Path

import zenoh

from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import config_from_args, open_session, zenoh_reason

__all__ = ["LOCATORS_TIMEOUT_S", "config_mode", "locators", "serve"]

log = logging.getLogger("gyro_ident.cli.router")

#: How long to wait for the router's own admin-space answer (its actual locators).
LOCATORS_TIMEOUT_S = 2.0


def _load(path: str) -> zenoh.Config:
    """Load a json5 configuration file, or raise UsageError naming the file and the fault."""
    if not Path(path).is_file():
        raise UsageError(f"--config: no such file: {path}")
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as err:
        raise UsageError(f"--config: {path}: invalid Zenoh configuration: "
                         f"{zenoh_reason(str(err))}") from None


def config_mode(path: str) -> object:
    """The ``mode`` a json5 configuration file sets (None when it sets none).

    Raises
    ------
    UsageError
        If the file is missing or is no valid Zenoh configuration.
    """
    return json.loads(_load(path).get_json("mode"))


def locators(session: zenoh.Session, fallback: list[str]) -> list[str]:
    """The router's actual locators from its admin space, else ``fallback``."""
    zid = session.info.zid()
    try:
        for reply in session.get(f"@/{zid}/router", timeout=LOCATORS_TIMEOUT_S):
            if reply.ok is not None:
                found = json.loads(reply.ok.payload.to_bytes()).get("locators")
                if found:
                    return [str(x) for x in found]
    except Exception as err:  # the admin space is optional; never fail the router on it
        log.debug("admin space query failed: %s", err)
    return fallback


def serve(args: argparse.Namespace, stop: threading.Event) -> None:
    """Open the router session of ``args``, print its one start line to stdout, and
    route until ``stop`` is set; then close the session."""
    configured = json.loads(config_from_args(args).get_json("listen/endpoints"))
    if isinstance(configured, dict):  # per-mode form {router: [...], peer: [...]}
        configured = configured.get("router", [])
    session = open_session(args)
    try:
        zid = str(session.info.zid())
        where = locators(session, [str(e) for e in configured or []])
        print(f"gyro-ident router: zid {zid} listening on {' '.join(where)}", flush=True)
        log.info("router %s up (config %s)", zid, args.zenoh_config)
        while not stop.wait(0.5):
            continue
        log.info("router %s stopping", zid)
    finally:
        session.close()
