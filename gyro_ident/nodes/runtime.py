"""Start-up pieces shared by the node commands (``gyro-sim``, ``gyro-estimator``, tools)."""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterable, Iterator
from types import FrameType

from gyro_ident.kernel_cache import compile_notice

__all__ = ["LOG_FORMAT", "announce_compiling", "configure_logging", "stop_on_signals"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(verbose: int) -> None:
    """WARNING by default, INFO with ``-v``, DEBUG with ``-vv``."""
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), format=LOG_FORMAT)


@contextlib.contextmanager
def stop_on_signals(log: logging.Logger | None = None,
                    what: str = "stopping") -> Iterator[threading.Event]:
    """An event that SIGINT and SIGTERM set while the block runs; the previous handlers
    are restored after it. The node loops poll the event and stop cleanly. Every command
    that runs until a signal uses this one helper (``gyro-ident demo`` alone turns the
    signals into ``KeyboardInterrupt``, to leave a blocking wait)."""
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        if log is not None:
            log.info("signal %d: %s", signum, what)
        stop.set()

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def announce_compiling(prog: str, kernels: Iterable[object]) -> bool:
    """Print ``<prog>: compiling numerical kernels (...)`` on stderr when any of ``kernels``
    is not in numba's cache (:func:`gyro_ident.kernel_cache.compile_notice`); True if it
    printed. Called by each command just before the work that compiles."""
    notice = compile_notice(kernels)
    if notice is not None:
        print(f"{prog}: {notice}", file=sys.stderr, flush=True)
    return notice is not None
