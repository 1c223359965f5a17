"""Whether numba's on-disk cache holds a command's compiled kernels (pure; no Zenoh).

The numerical kernels are ``numba.njit(cache=True)`` functions: the first run on a
machine compiles them (tens of seconds on two cores) and writes them to numba's cache
(``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``); later runs load them in
about a second. A command that is about to compile says so first
(:func:`compile_notice`), so that a first run's silence is not mistaken for a hang.

The check reads the cache index file of each dispatcher it is given: the kernels that the
command's warm-up always compiles (:func:`gyro_ident.estimator.warmup.warm_up_kernels`,
:func:`gyro_ident.sim.simulation.warm_up_kernels`). An index holds every compiled signature of
its function, so a kernel met first with new argument types can still compile later.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

__all__ = ["compile_notice", "uncached_kernels"]


def _index_path(kernel: object) -> str | None:
    """The cache index file of a cached numba dispatcher; None for anything else."""
    cache = getattr(kernel, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    path = getattr(cache_file, "_index_path", None)
    return path if isinstance(path, str) else None


def uncached_kernels(kernels: Iterable[object]) -> list[str]:
    """Qualified names of the kernels with no cache index on disk.

    Parameters
    ----------
    kernels : iterable of numba dispatchers
        ``numba.njit(cache=True)`` functions (compiled or not); other objects are skipped.

    Returns
    -------
    list of str
        ``module.qualname`` of each kernel whose cache index file does not exist: empty
        when every one has been compiled and cached on this machine.
    """
    missing = []
    for kernel in kernels:
        path = _index_path(kernel)
        if path is not None and not os.path.exists(path):
            func = getattr(kernel, "py_func", kernel)
            missing.append(f"{getattr(func, '__module__', '?')}."
                           f"{getattr(func, '__qualname__', repr(func))}")
    return missing


def compile_notice(kernels: Iterable[object]) -> str | None:
    """The one line a command prints before it compiles, or None when all is cached.

    Parameters
    ----------
    kernels : iterable of numba dispatchers
        The kernels the command's warm-up always compiles.
    """
    missing = uncached_kernels(kernels)
    if not missing:
        return None
    return (f"compiling numerical kernels ({len(missing)} not in numba's cache: the first "
            "run on this machine takes about half a minute on two cores; cached afterwards)")
