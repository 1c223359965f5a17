"""Start-up pieces shared by the node commands (``gyro-sim``, ``gyro-estimator``, tools)."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import faulthandler
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterable, Iterator
from types import FrameType

from gyro_ident.kernel_cache import compile_notice

__all__ = ["EXIT_GRACE_S", "LOG_FORMAT", "MMAP_THRESHOLD_BYTES", "announce_compiling",
           "configure_logging", "exit_now", "lenient_streams", "pin_mmap_threshold",
           "stop_on_signals"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def lenient_streams() -> None:
    """Standard output and error write what their encoding cannot hold as escapes
    (``\\u221a``) instead of raising: a terminal or pipe in ASCII or Latin-1
    (``PYTHONIOENCODING``, ``LC_ALL=C`` without UTF-8 mode) gets every line, σ and √
    included. Called first by each command."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            reconfigure(errors="backslashreplace")


def configure_logging(verbose: int) -> None:
    """WARNING by default, INFO with ``-v``, DEBUG with ``-vv``."""
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), format=LOG_FORMAT)


#: glibc's ``mallopt`` parameter of the mmap threshold (malloc.h).
_M_MMAP_THRESHOLD = -3
#: Allocations from this size on are mapped, and given back to the system when freed.
MMAP_THRESHOLD_BYTES = 1 << 20


def pin_mmap_threshold(nbytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Pin glibc's mmap threshold at ``nbytes``; True if it was set.

    glibc raises the threshold to the size of each mapped block freed (up to 32 MiB),
    so that after a few large messages (a 16 MiB chunk, one refused) the next ones come
    from the heap and stay in the process's resident memory when freed. Pinned, every
    allocation of ``nbytes`` or more is mapped and returned when freed. A no-op (False)
    where the C library is not glibc.
    """
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt if name else None
    except (OSError, AttributeError):
        return False
    return bool(mallopt is not None and mallopt(_M_MMAP_THRESHOLD, int(nbytes)) == 1)


#: The signals a command stops on.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_handled(handler: Callable[[int, FrameType | None], object]) -> Iterator[None]:
    """SIGINT and SIGTERM go to ``handler`` while the block runs; the previous handlers
    are restored after it, however the block ends. SIGINT is set explicitly: a process
    started as a non-interactive shell's background job inherits SIGINT ignored, and
    Python leaves it ignored. The one owner of signal handling: :func:`stop_on_signals`
    and :func:`signals_as_interrupt` are its two uses."""
    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


#: How long a node's way out may take after its first stop signal (the watchdog's grace).
EXIT_GRACE_S = 15.0


@contextlib.contextmanager
def stop_on_signals(log: logging.Logger | None = None, what: str = "stopping",
                    exit_grace_s: float = EXIT_GRACE_S) -> Iterator[threading.Event]:
    """An event that SIGINT and SIGTERM set while the block runs (:func:`signals_handled`).

    The node loops poll the event and stop cleanly. The first signal also arms an exit
    watchdog (:func:`faulthandler.dump_traceback_later`, a C thread that needs neither
    the GIL nor the main thread): should the process still run ``exit_grace_s`` later,
    its way out held up in a call that never returns (a Zenoh close, the interpreter's
    teardown), every thread's traceback goes to stderr and the process exits with
    status 1. The watchdog stays armed after the block: the way out is what it guards.
    """
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        if not stop.is_set():
            faulthandler.dump_traceback_later(exit_grace_s, exit=True)
        if log is not None:
            log.info("signal %d: %s", signum, what)
        stop.set()

    with signals_handled(_on_signal):
        yield stop


def exit_now(code: int) -> None:
    """End the process with ``code`` at once, once a node has closed its session.

    Logging is shut down and the standard streams flushed; the interpreter's teardown
    (the Zenoh runtime's threads, the Rust side of every declared entity, thousands of
    per-gyro objects after a flood) is skipped: it can take seconds, or wait forever on
    a runtime thread that needs the GIL. The node console scripts end through it.
    """
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def signals_as_interrupt() -> contextlib.AbstractContextManager[None]:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread while the block runs
    (:func:`signals_handled`): for a command that waits in blocking calls and cleans up
    as on Ctrl-C (``gyro-ident demo``)."""
    return signals_handled(_interrupt)


def announce_compiling(prog: str, kernels: Iterable[object]) -> bool:
    """Print ``<prog>: compiling numerical kernels (...)`` on stderr when any of ``kernels``
    is not in numba's cache (:func:`gyro_ident.kernel_cache.compile_notice`); True if it
    printed. Called by each command just before the work that compiles."""
    notice = compile_notice(kernels)
    if notice is not None:
        print(f"{prog}: {notice}", file=sys.stderr, flush=True)
    return notice is not None
