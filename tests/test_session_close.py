"""Bounded session close: a real session closes at once, a close that hangs is left."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from gyro_ident.nodes.session import close_session


def test_a_real_session_closes_within_the_bound(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    session = zenoh_session("--listen", loopback_endpoint)
    assert close_session(session, timeout_s=30.0)
    assert session.is_closed()


class _HangingClose:
    """Anything whose close never returns (a closeable, not a Zenoh stand-in)."""

    def __init__(self) -> None:
        self.entered = threading.Event()

    def close(self) -> None:
        self.entered.set()
        threading.Event().wait()


def test_a_close_that_never_returns_is_left_after_its_bound() -> None:
    hanging = _HangingClose()
    t0 = time.monotonic()
    assert not close_session(hanging, timeout_s=0.5)
    assert hanging.entered.is_set() and time.monotonic() - t0 >= 0.5


class _FailingClose:
    def close(self) -> None:
        raise RuntimeError("link gone")


def test_a_close_that_fails_is_logged_not_raised(caplog) -> None:  # type: ignore[no-untyped-def]
    assert close_session(_FailingClose(), timeout_s=30.0)
    assert "closing the Zenoh session failed: link gone" in caplog.text


def test_the_undeclarations_run_first_in_the_bounded_time(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    session = zenoh_session("--listen", loopback_endpoint)
    token = session.liveliness().declare_token("gyro/close-test/alive")
    order: list[str] = []

    def undeclare() -> None:
        order.append(f"undeclare, closed: {session.is_closed()}")
        token.undeclare()

    assert close_session(session, timeout_s=30.0, before=undeclare)
    assert order == ["undeclare, closed: False"] and session.is_closed()
    hanging = _HangingClose()
    t0 = time.monotonic()
    assert not close_session(_FailingClose(), timeout_s=0.5, before=hanging.close)
    assert hanging.entered.is_set() and time.monotonic() - t0 >= 0.5
