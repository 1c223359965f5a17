"""Compile the estimator's kernels before the first real chunk (pure; no Zenoh).

The numba kernels (demodulation, the IMM filter of (D1)) compile on their first call, or
load from the on-disk cache. On a fresh install that first call takes seconds; a node
that met it on its first real chunk would hold its input queue for that long and, with
a bounded queue, drop (and count) chunks of a fast publisher. :func:`warm_up` runs one
synthetic stream through :func:`~gyro_ident.estimator.pipeline.step` with the node's own
configuration, so every kernel the node will call is ready before it subscribes.
"""

from __future__ import annotations

import math
import time

import numpy as np

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step

__all__ = ["warm_up"]

#: Drive periods of synthetic signal: enough for several blocks of any sane window.
_PERIODS = 4.0


def warm_up(cfg: EstimatorConfig, samples_per_period: int = 20) -> float:
    """Step a short synthetic steady-state stream of the device ``cfg.params``.

    Parameters
    ----------
    cfg
        The node's estimator configuration (its window and method decide which kernels
        run).
    samples_per_period
        Sampling of the synthetic drive period.

    Returns
    -------
    float
        Seconds it took (compilation or cache loading included).
    """
    t0 = time.perf_counter()
    prm = cfg.params
    dtau = 2.0 * math.pi / prm.p / samples_per_period
    blocks = max(4, math.ceil(4 * cfg.output_decimation))
    n = math.ceil(samples_per_period * max(_PERIODS, cfg.window_periods * blocks))
    tau = np.arange(n) * dtau
    drive = 2.5e-3 * np.cos(prm.p * tau)
    sense = -4e-3 * np.cos(prm.p * tau)  # Δ = π: a rate of the sign of (88)
    half = n // 2  # two chunks: the streaming path as well as the first-chunk path
    # both sample types: the wire's float32 reaches the kernels as it is, a specialisation
    # of its own (a node that compiled it on its first real chunk held the GIL for
    # seconds, and the device parameters' reply timed out behind it)
    for dtype in (np.float64, np.float32):
        st = initial_state("warm-up")
        d, s = drive.astype(dtype), sense.astype(dtype)
        for seq, (a, b) in enumerate(((0, half), (half, n))):
            st, _ = step(st, Chunk(gyro_id="warm-up", seq=seq, t0=float(tau[a]), dt=dtau,
                                   time_unit="tau", drive=d[a:b], sense=s[a:b]), cfg)
    return time.perf_counter() - t0
