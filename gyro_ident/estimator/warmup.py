"""Compile the estimator's kernels before the first real chunk (pure; no Zenoh).

The numba kernels (demodulation, the pilot's lock-in, the IMM filter of (D1)) compile
on their first call for each combination of argument types, or load from the on-disk
cache. On a fresh install one such call takes up to a second (seconds on a loaded
machine), and the node's worker thread holds every gyro's chunks for that long.
:func:`warm_up` therefore steps synthetic streams through
:func:`~gyro_ident.estimator.pipeline.step` with the node's own configuration, in the
form the wire delivers them, over every path a stream can take:

* the samples as :func:`~gyro_ident.protocol.wire.decode_signals` hands them over:
  read-only native float32 and float64 arrays (a read-only array is a type of its own
  to numba, so writable test arrays would leave the real chunks to compile);
* each chunk with its own drive frequency ``p`` and AGC effort (a PLL's stream);
* the first chunk of a segment, the streaming chunks after it, a gap, a publisher
  restart (seq back to 0) and a change of the sample interval: each starts a new
  segment (new demodulator, pilot lock-in and filter);
* the configuration's window capped at 50 drive periods (a longer one only makes the
  synthetic segments longer);
* besides the configuration itself, the one a simulator's parameters reply can turn it
  into (:meth:`gyro_ident.nodes.params_resolution.ParamsResolver.config`): a sense pilot
  tone (:func:`learnable`), a locked drive and a Brownian θ1. The tone of the warm-up
  sits ``0.1 p`` above the drive, so that its lock-in blocks (a few beats) complete
  within a few thousand samples; the kernels depend on the argument types, not on the tone.

The synthetic device is the configuration's own ``params`` in a steady state (Δ = π),
with the nominal response of the sense mode to the pilot tone added when there is one,
so that the lock-in blocks are adopted and handed to the filter as on a real device.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Iterator

import numpy as np

from gyro_ident.estimator.device.device_id import PilotConfig, device_init
from gyro_ident.estimator.pipeline import EstimatorConfig, initial_state, step
from gyro_ident.estimator.pipeline import log as pipeline_log
from gyro_ident.params import PilotTone
from gyro_ident.protocol.wire import decode_signals, encode_signals

__all__ = ["learnable", "warm_up", "warm_up_kernels"]

#: The synthetic stream's gyro id.
_GYRO = "warm-up"
#: Drive periods of synthetic signal per segment: enough for several blocks of any sane
#: window.
_PERIODS = 4.0
#: Pilot frequency of the warm-up above the drive, relative to p.
_PILOT_OFFSET = 0.1
#: Drive-pilot beats needed per segment: two lock-in blocks of 8 beats and a third
#: begun (of the default 2 beats, ten blocks: blocks adopted, their rates taken and
#: handed to the filter).
_PILOT_BEATS = 20.0
#: Chunk lengths of the warm-up stream, in demodulator windows (repeated).
_CHUNK_WINDOWS = (0.37, 0.29, 1.61, 2.0, 0.5)
#: Representative Brownian θ1 (rad²) of the warm-up (a value, not a type: any > 0).
_THERMAL = 1e-12
#: Longest demodulator window of the warm-up, drive periods. The kernels depend on the
#: argument types, not on the window's length, and a segment of several long windows
#: holds thousands of the warm-up pilot's short lock-in blocks, each with its thermal
#: integral (E15).
_WINDOW_PERIODS_MAX = 50.0


def learnable(cfg: EstimatorConfig) -> EstimatorConfig:
    """``cfg`` as a simulator's parameters reply can make it: with a pilot tone (unless
    ``cfg`` has one), a locked drive and a Brownian θ1 (unless ``cfg`` gives one)."""
    prm = cfg.params
    pilot = cfg.pilot or PilotConfig.model_validate({"tone": PilotTone(
        amplitude=max(abs(prm.f0), 1e-12), frequency=prm.p * (1.0 + _PILOT_OFFSET))})
    dynamic = cfg.dynamic
    if not dynamic.thermal_variance_rad2 > 0.0:
        dynamic = dynamic.model_validate({**dynamic.model_dump(),
                                          "thermal_variance_rad2": _THERMAL})
    return cfg.model_validate({**dict(cfg), "pilot": pilot, "drive_locked": True,
                               "dynamic": dynamic})


def _variants(cfg: EstimatorConfig) -> list[EstimatorConfig]:
    """The configurations the node may run with (``cfg`` first), each with its window
    capped at :data:`_WINDOW_PERIODS_MAX`."""
    if cfg.window_periods > _WINDOW_PERIODS_MAX:
        cfg = cfg.model_validate({**dict(cfg), "window_periods": _WINDOW_PERIODS_MAX})
    other = learnable(cfg)
    return [cfg] if other == cfg else [cfg, other]


def _signals(cfg: EstimatorConfig, n: int, dtau: float) -> tuple[np.ndarray, np.ndarray]:
    """Drive and sense of a steady state over ``n`` samples from τ = 0 (float64)."""
    prm = cfg.params
    tau = np.arange(n) * dtau
    drive = 2.5e-3 * np.cos(prm.p * tau)
    sense = -4e-3 * np.cos(prm.p * tau)  # Δ = π: a rate of the sign of (88)
    if cfg.pilot is not None:
        # the nominal response Re[z0 e^{i pp τ}] of the sense mode to the tone (E10)
        z0 = device_init(cfg.pilot, prm, dtau, 0.0).old[0]
        sense = sense + np.real(z0 * np.exp(1j * cfg.pilot.tone.frequency * tau))
    return drive, sense


def _segment_samples(cfg: EstimatorConfig, samples_per_period: int) -> int:
    """Samples of one synthetic segment: several demodulator blocks (and output
    decimations), and with a pilot two lock-in blocks."""
    blocks = max(4, math.ceil(4 * cfg.output_decimation))
    periods = max(_PERIODS, cfg.window_periods * blocks)
    if cfg.pilot is not None:
        prm = cfg.params
        beats = max(_PILOT_BEATS, 2.5 * cfg.pilot.beats)
        periods = max(periods, beats * prm.p / abs(cfg.pilot.tone.frequency - prm.p))
    return math.ceil(samples_per_period * periods)


def _chunks(cfg: EstimatorConfig, samples_per_period: int
            ) -> Iterator[tuple[int, float, float, np.ndarray, np.ndarray, float]]:
    """(seq, t0, dt, drive, sense, p) of the warm-up stream, before encoding."""
    prm = cfg.params
    dtau = 2.0 * math.pi / prm.p / samples_per_period
    n = _segment_samples(cfg, samples_per_period)
    drive, sense = _signals(cfg, n, dtau)
    # chunk lengths that are no multiple of the demodulator's window: chunks shorter than
    # the rest of a window (held back), chunks that complete one begun in an earlier
    # chunk (assembled: a writable copy), and whole windows in place
    window = samples_per_period * cfg.window_periods
    sizes = itertools.cycle([max(1, round(f * window)) for f in _CHUNK_WINDOWS])
    cuts = [0]
    while cuts[-1] < n:
        cuts.append(min(n, cuts[-1] + next(sizes)))
    pieces = list(itertools.pairwise(cuts))
    # a segment: its first chunk, then the streaming path; each chunk with its own p,
    # as a PLL drive reports it (a change of 1e-9 relative: the segment goes on)
    for seq, (a, b) in enumerate(pieces):
        yield seq, a * dtau, dtau, drive[a:b], sense[a:b], prm.p * (1.0 + 1e-9 * seq)
    # a gap (one seq missing): a new segment from the next chunk on, estimating again
    seq = len(pieces) + 1
    for a, b in pieces[:3]:
        yield seq, a * dtau, dtau, drive[a:b], sense[a:b], prm.p
        seq += 1
    # the publisher restarted (seq 0 again), then the sample interval halves
    for k, (a, b) in enumerate(pieces[:2]):
        yield k, a * dtau, dtau, drive[a:b], sense[a:b], prm.p
    a, b = pieces[0]
    yield 2, 0.0, dtau / 2.0, drive[a:b], sense[a:b], prm.p


def warm_up_kernels(with_pilot: bool = True) -> list[object]:
    """The compiled kernels :func:`warm_up` builds whatever the configuration: the
    demodulator's, the IMM filter's and (``with_pilot``) the pilot lock-in's (numba
    dispatchers, for :func:`gyro_ident.kernel_cache.compile_notice`). A run without a
    pilot tone never compiles the lock-in: a notice naming it would never go away."""
    from gyro_ident.estimator import pipeline
    from gyro_ident.estimator.demodulation import demod
    from gyro_ident.estimator.device import pilot
    from gyro_ident.estimator.filtering import dynamic

    return [demod._sums, demod._fit_kernel, *([pilot._accumulate] if with_pilot else []),
            dynamic._imm_kernel, pipeline._all_in_range]


def warm_up(cfg: EstimatorConfig, samples_per_period: int = 20) -> float:
    """Step the synthetic streams of the module docstring through the pipeline.

    Parameters
    ----------
    cfg
        The node's estimator configuration (its window, method and options decide which
        kernels run; :func:`learnable` adds what a parameters reply can change).
    samples_per_period
        Sampling of the synthetic drive period.

    Returns
    -------
    float
        Seconds it took (compilation or cache loading included).
    """
    t0 = time.perf_counter()
    quiet = _Quiet()
    pipeline_log.addFilter(quiet)
    try:
        _run(cfg, samples_per_period)
    finally:
        pipeline_log.removeFilter(quiet)
    return time.perf_counter() - t0


class _Quiet(logging.Filter):
    """Drops the pipeline's log records about the warm-up's own stream faults."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (isinstance(record.args, tuple) and record.args[:1] == (_GYRO,))


def _run(cfg: EstimatorConfig, samples_per_period: int) -> None:
    """Each variant of ``cfg``, each sample type: one warm-up stream through the wire."""
    for variant in _variants(cfg):
        chunks = list(_chunks(variant, samples_per_period))  # the signals made once
        for dtype in ("float32", "float64"):
            st = initial_state(_GYRO)
            for seq, t_start, dt, drive, sense, p in chunks:
                payload, attachment = encode_signals(
                    gyro_id=_GYRO, seq=seq, t0=t_start, dt=dt, time_unit="tau",
                    drive=drive, sense=sense, p=p, dtype=dtype,
                    publish_time_unix_s=time.time(), drive_effort=variant.params.f0)
                st, _ = step(st, decode_signals(payload, attachment), variant)
