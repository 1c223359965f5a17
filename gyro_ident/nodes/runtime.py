"""Start-up pieces shared by the node commands (``gyro-sim``, ``gyro-estimator``, tools)."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Iterable
from types import FrameType

from gyro_ident.kernel_cache import compile_notice

__all__ = ["LOG_FORMAT", "announce_compiling", "configure_logging", "stop_on_signals"]

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(verbose: int) -> None:
    """WARNING by default, INFO with ``-v``, DEBUG with ``-vv``."""
    logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), format=LOG_FORMAT)


def stop_on_signals(log: logging.Logger, what: str = "stopping") -> threading.Event:
    """An event that SIGINT and SIGTERM set (the node loops poll it and stop cleanly)."""
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: %s", signum, what)
        stop.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    return stop


def announce_compiling(prog: str, kernels: Iterable[object]) -> bool:
    """Print ``<prog>: compiling numerical kernels (...)`` on stderr when any of ``kernels``
    is not in numba's cache (:func:`gyro_ident.kernel_cache.compile_notice`); True if it
    printed. Called by each command just before the work that compiles."""
    notice = compile_notice(kernels)
    if notice is not None:
        print(f"{prog}: {notice}", file=sys.stderr, flush=True)
    return notice is not None
