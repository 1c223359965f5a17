"""Python's ``max`` and ``min`` of two floats, compiled: the row kernels reproduce what the
scalar code they replace computed, NaN included (``max(a, b)`` is ``a`` unless ``b`` is
larger, so a NaN ``b`` gives ``a`` and a NaN ``a`` stays)."""

from __future__ import annotations

import numba

__all__ = ["py_max", "py_min"]


@numba.njit(cache=True, nogil=True)
def py_max(a: float, b: float) -> float:  # pragma: no cover - jitted
    """Python's ``max(a, b)``."""
    return b if b > a else a


@numba.njit(cache=True, nogil=True)
def py_min(a: float, b: float) -> float:  # pragma: no cover - jitted
    """Python's ``min(a, b)``."""
    return b if b < a else a
