"""The node commands' stop signals: the event, the exit watchdog, the immediate exit.

Each case is a real Python subprocess that enters :func:`stop_on_signals` and then does
what a node's way out could do, so that the signal, the C watchdog thread and the exit
status are the operating system's.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

import pytest

from tests.router_process import MIN_WAIT_S

#: A child that enters stop_on_signals, says "ready", waits for the stop and then runs
#: the way out given as AFTER (Python source).
CHILD = textwrap.dedent("""
    import sys, threading
    from gyro_ident.nodes.runtime import stop_on_signals, exit_now
    with stop_on_signals(exit_grace_s=float(sys.argv[1])) as stop:
        print("ready", flush=True)
        stop.wait()
        print("stopped", flush=True)
        AFTER
""")


def _run_child(after: str, grace_s: float, signum: int) -> tuple[int, str, str, float]:
    proc = subprocess.Popen([sys.executable, "-c", CHILD.replace("AFTER", after),
                             str(grace_s)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=MIN_WAIT_S + 2 * grace_s)
        return proc.returncode, out, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_a_way_out_that_never_returns_ends_by_the_watchdog(signum: int) -> None:
    # the main thread blocks for good after the stop (a close that never returns)
    code, out, err, waited = _run_child("threading.Event().wait()", 1.0, signum)
    assert out.strip().splitlines() == ["stopped"]
    assert code == 1, err
    assert "Timeout (0:00:01)!" in err and "most recent call first" in err, err
    assert waited >= 1.0  # not before its grace


def test_a_way_out_that_holds_the_gil_ends_by_the_watchdog() -> None:
    # a main thread in a C call that never gives the GIL back (PyDLL keeps it): the
    # watchdog needs neither
    code, out, err, _ = _run_child(
        "import ctypes; ctypes.PyDLL(None).pause()", 1.0, signal.SIGTERM)
    assert out.strip().splitlines() == ["stopped"]
    assert code == 1, err


def test_a_clean_way_out_keeps_its_status_and_output() -> None:
    code, out, err, _ = _run_child("print('closed', flush=True); exit_now(3)", 30.0,
                                   signal.SIGTERM)
    assert (code, out.split(), err) == (3, ["stopped", "closed"], "")


def test_no_signal_no_watchdog() -> None:
    # a block that ends without a signal leaves nothing armed: a later hang is not ended
    child = textwrap.dedent("""
        import sys, time
        from gyro_ident.nodes.runtime import stop_on_signals
        with stop_on_signals(exit_grace_s=0.2) as stop:
            pass
        time.sleep(1.5)
        print("alive", stop.is_set(), flush=True)
    """)
    res = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                         timeout=MIN_WAIT_S)
    assert (res.returncode, res.stdout.strip()) == (0, "alive False"), res.stderr
