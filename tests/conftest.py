"""Fixtures shared by the whole suite; the functions behind them live in
tests/router_process.py and tests/fleet_harness.py (import them as ``tests.<module>``).

* ``settled_set5`` / ``settled_set5_file``: SET5 started on its slow-flow steady state
  (no start-up transient), as parameters and as a ``--params`` file.
* ``loopback_endpoint``: ``tcp/127.0.0.1:<free port>`` from the one free-port helper.
* ``zenoh_session``: opens sessions with the project's options on loopback
  (``zenoh_session("--listen", ep)``); every one is closed after the test.
* ``start_router``: starts ``gyro-ident router ARGS`` (deploy/router.json5 on
  ``tcp/127.0.0.1:0`` by default) and waits for its ready line; stopped after the test.
* ``poll``: ``poll(predicate, timeout_s, what)`` waits with a deadline and fails naming
  ``what``; never ``time.sleep`` then assert.

Before the first test (once, in the controlling process: the xdist workers start after
it) ``gyro-ident warmup`` compiles the nodes' kernels into numba's cache, so that the
node subprocesses the tests start side by side load them instead of each compiling the
same kernels on a fresh machine.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from gyro_ident.params import GyroParams, preset
from tests.fleet_harness import settled, settled_params
from tests.router_process import (
    DEPLOY,
    MIN_WAIT_S,
    RouterProcess,
    session_for,
    wait_for,
)
from tests.router_process import loopback_endpoint as _loopback_endpoint


def pytest_sessionstart(session: pytest.Session) -> None:
    """Run ``gyro-ident warmup`` once, in the controller (not in an xdist worker)."""
    if hasattr(session.config, "workerinput"):
        return
    proc = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "warmup"],
                          capture_output=True, text=True, timeout=600, check=False)
    if proc.returncode != 0:
        raise pytest.UsageError(f"gyro-ident warmup failed: {proc.stderr.strip()}")
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        for line in proc.stderr.strip().splitlines():
            reporter.write_line(line)


@pytest.fixture(scope="session")
def settled_set5() -> GyroParams:
    """SET5 with (a10, ψ10, a20, ψ20) on the steady state of the slow flow (50)-(53)."""
    return settled(preset("SET5"))


@pytest.fixture(scope="session")
def settled_set5_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """:func:`settled_set5` as a params file (for ``gyro-sim --params``)."""
    return settled_params(tmp_path_factory.mktemp("settled") / "set5-settled.json")


@pytest.fixture
def loopback_endpoint() -> str:
    """A fresh ``tcp/127.0.0.1:<port>`` endpoint nobody listens on yet."""
    return _loopback_endpoint()


@pytest.fixture
def zenoh_session() -> Iterator[Callable[..., zenoh.Session]]:
    """Factory of sessions built from the project's command-line options; all closed."""
    opened: list[zenoh.Session] = []

    def open_one(*opts: str) -> zenoh.Session:
        opened.append(session_for(*opts))
        return opened[-1]

    yield open_one
    for s in reversed(opened):
        if not s.is_closed():
            s.close()


@pytest.fixture
def start_router() -> Iterator[Callable[..., RouterProcess]]:
    """Factory of ready ``gyro-ident router`` subprocesses; all stopped after the test."""
    started: list[RouterProcess] = []

    def start(*args: str) -> RouterProcess:
        argv = args or ("--config", str(DEPLOY / "router.json5"),
                        "--listen", "tcp/127.0.0.1:0")
        started.append(RouterProcess(*argv))
        return started[-1].wait_ready()

    yield start
    for r in reversed(started):
        r.stop()


@pytest.fixture
def poll() -> Callable[[Callable[[], object], float, str], None]:
    """``poll(predicate, timeout_s, what)``: wait until true, else fail naming ``what``."""

    def wait(predicate: Callable[[], object], timeout_s: float, what: str) -> None:
        assert wait_for(lambda: bool(predicate()), timeout_s), (
            f"timed out after {max(timeout_s, MIN_WAIT_S)} s: {what}")

    return wait
