"""Test helpers shared by the suite (not a test module; tests/conftest.py wraps them in
fixtures):

* bounded polling: :func:`wait_for` (until true, with a deadline) and :func:`holds`
  (stays true for a while: the check of something that must not happen);
* ports: :func:`free_port` / :func:`loopback_endpoint`, the one source of test ports
  (never a hard-coded port: concurrent runs on one machine would collide);
* Zenoh sessions on loopback: :func:`session_for` (the project's own session options),
  :func:`client_config` / :func:`client_session` (a plain client of one endpoint);
* our console scripts: :func:`gyro_ident_command`, :func:`gyro_node_command`,
  :class:`RouterProcess` (``gyro-ident router`` in a subprocess), :func:`stop_process`;
* the deploy/ files with their certificate directory rewritten: :func:`deploy_config`.

Import style, everywhere: ``from tests.router_process import ...``.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

# the project's one free-port function (bound to port 0 and released), for the tests too
from gyro_ident.nodes.session import add_zenoh_args, open_session
from gyro_ident.nodes.session import free_port as free_port

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
#: The line ``gyro-ident router`` prints once it routes.
READY_RE = re.compile(r"^gyro-ident router: zid (?P<zid>[0-9a-f]+) listening on (?P<eps>.+)$")
#: Bound on the router's start (imports are slow when the machine is shared).
START_TIMEOUT_S = 60.0


def gyro_ident_command() -> list[str]:
    """The installed ``gyro-ident`` console script beside this interpreter."""
    exe = Path(sys.executable).with_name("gyro-ident")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "gyro_ident.cli.main"]


def gyro_node_command(script: str) -> list[str]:
    """An installed console script of the project (``gyro-sim``, ``gyro-estimator``)."""
    exe = Path(sys.executable).with_name(script)
    assert exe.exists(), exe
    return [str(exe)]


def deploy_text(name: str, certs: Path) -> str:
    """deploy/<name> with its ``deploy/certs/`` paths pointing into ``certs``."""
    text = (DEPLOY / name).read_text()
    assert "deploy/certs/" in text, name
    return text.replace("deploy/certs/", f"{certs}/")


def deploy_config(name: str, certs: Path, out_dir: Path,
                  replace: dict[str, str] | None = None) -> Path:
    """Write deploy/<name> into ``out_dir`` with ``certs`` and text replacements, e.g.
    ``{'"tls/127.0.0.1:7447"': '"tls/127.0.0.1:0"'}`` (each must occur)."""
    text = deploy_text(name, certs)
    for old, new in (replace or {}).items():
        assert old in text, (name, old)
        text = text.replace(old, new)
    out = out_dir / name
    out.write_text(text)
    return out


#: The shortest deadline of any wait of the suite: a loaded machine slows every process,
#: and a test that waits for something that does happen must not fail for its delay
#: (speed is measured in bench/, not asserted here).
MIN_WAIT_S = 30.0


def wait_for(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true or the deadline has passed; its last value.

    The deadline is ``timeout_s``, or :data:`MIN_WAIT_S` when that is longer.
    """
    deadline = time.monotonic() + max(timeout_s, MIN_WAIT_S)
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(step_s)


def holds(predicate: Callable[[], bool], duration_s: float, step_s: float = 0.02) -> bool:
    """Poll ``predicate`` for ``duration_s``: False at the first poll where it is false,
    True if it held throughout (for "X must not arrive": fails as soon as X shows)."""
    deadline = time.monotonic() + duration_s
    while True:
        if not predicate():
            return False
        if time.monotonic() >= deadline:
            return True
        time.sleep(step_s)


def loopback_endpoint(proto: str = "tcp") -> str:
    """``<proto>/127.0.0.1:<free port>`` (see :func:`free_port`)."""
    return f"{proto}/127.0.0.1:{free_port()}"


def is_listening(port: int) -> bool:
    """Something accepts TCP connections on 127.0.0.1:``port``."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def session_for(*opts: str) -> zenoh.Session:
    """A session opened by the project's session module from command-line options, e.g.
    ``session_for("--listen", endpoint)`` or ``session_for("--connect", endpoint)``."""
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return open_session(parser.parse_args(list(opts)))


def session_when_listening(endpoint: str, proc: subprocess.Popen[Any],
                           timeout_s: float = 60.0) -> zenoh.Session:
    """A session connected to ``endpoint`` once ``proc`` (still running) listens there;
    fails the test with ``proc``'s stderr if it exited, or after ``timeout_s``."""
    opened: list[zenoh.Session] = []

    def attempt() -> bool:
        assert proc.poll() is None, f"{proc.args!r} exited: {proc.communicate()[1]}"
        try:
            opened.append(session_for("--connect", endpoint))
        except Exception:
            return False
        return True
    assert wait_for(attempt, timeout_s), f"nothing listened on {endpoint}"
    return opened[0]


def client_config(endpoint: str, config_file: Path | None = None) -> zenoh.Config:
    """A client session config: ``config_file`` (or empty) connecting to ``endpoint``."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def client_session(endpoint: str, config_file: Path | None = None) -> zenoh.Session:
    """A Zenoh client of ``endpoint`` only (no scouting), built with plain zenoh."""
    return zenoh.open(client_config(endpoint, config_file))


def stop_process(proc: subprocess.Popen[Any], timeout_s: float) -> int:
    """SIGTERM a running process, SIGKILL it after ``timeout_s``; its exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def close_all(session: zenoh.Session, entities: list[Any],
              procs: list[subprocess.Popen[Any] | None], timeout_s: float = 10.0) -> None:
    """A test's teardown: undeclare ``entities``, close ``session``, stop ``procs``."""
    for entity in entities:
        entity.undeclare()
    session.close()
    for proc in procs:
        if proc is not None:
            stop_process(proc, timeout_s)


def has_match(entity: object) -> bool:
    """A publisher's matching status (the 1.10 stub says ``bool``, the runtime returns a
    ``MatchingStatus`` with ``.matching``)."""
    status = entity.matching_status  # type: ignore[attr-defined]
    return bool(getattr(status, "matching", status))


class RouterProcess:
    """``gyro-ident router ARGS...`` in a subprocess; stdout/stderr collected by threads."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [*gyro_ident_command(), "router", *args], cwd=ROOT, text=True,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._threads = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.stdout),
                             daemon=True),
            threading.Thread(target=self._pump, args=(self.proc.stderr, self.stderr),
                             daemon=True),
        ]
        for t in self._threads:
            t.start()
        self.zid = ""
        self.endpoints: list[str] = []

    @staticmethod
    def _pump(stream: object, sink: list[str]) -> None:
        for line in stream:  # type: ignore[attr-defined]
            sink.append(line.rstrip("\n"))

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> RouterProcess:
        """Wait for the ready line; fail with the router's output if it exits or hangs."""
        def ready() -> bool:
            return any(READY_RE.match(line) for line in self.stdout) or (
                self.proc.poll() is not None)
        wait_for(ready, timeout_s, 0.05)
        for line in self.stdout:
            m = READY_RE.match(line)
            if m:
                self.zid = m["zid"]
                self.endpoints = m["eps"].split()
                return self
        self.stop()
        raise AssertionError(f"router not ready (rc={self.proc.returncode}): "
                             f"stdout={self.stdout} stderr={self.stderr}")

    def endpoint(self, proto: str) -> str:
        """The first actual locator of protocol ``proto`` (e.g. ``tls/127.0.0.1:41234``)."""
        for ep in self.endpoints:
            if ep.startswith(proto + "/"):
                return ep
        raise AssertionError(f"no {proto} locator in {self.endpoints}")

    def stop(self, timeout_s: float = 20.0) -> int:
        """SIGTERM, wait (SIGKILL after ``timeout_s``); the exit code."""
        stop_process(self.proc, timeout_s)
        for t in self._threads:
            t.join(5.0)
        return self.proc.returncode
