"""Runs of the simulated device through the estimator: the unit of a virtual test campaign.

A :class:`Run` is one simulation (``gyro_ident.sim.simulation``, pure) of a device under a
rate profile, streamed chunk by chunk through the estimator pipeline
(:func:`gyro_ident.estimator.pipeline.step`) exactly as the node streams it; the
estimates are kept as arrays (:class:`RunResult`). Runs are independent, so
:func:`run_all` spreads them over worker processes (the estimator is Python; processes,
not threads, use both cores), in a deterministic order of results.

Symbols
-------
=============  =============================================================
ω1             drive natural frequency, rad/s (9)
ωz, Ωz         dimensionless rate and rate in rad/s (Ωz = ωz ω1)
ŷ              published estimate ``omega_z_rad_s``
ŷ88            (88) = a2 c2/a1 in rad/s, given the sign of ŷ ((88) has none)
ŷc             the σ2-corrected value ``omega_z_corrected`` in rad/s
x              truth: the rate profile (the measurand) at the estimate time
=============  =============================================================
"""

from __future__ import annotations

import ctypes
import math
import multiprocessing as mp
import os
import signal
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.sim.simulation import GyroSimulation, SimConfig

__all__ = ["Run", "RunResult", "make_pool", "run_all", "run_one", "stop_pool", "submit"]

FloatArray = NDArray[np.float64]

#: Samples per chunk fed to the estimator (chunking never changes its output).
CHUNK = 8192


@dataclass(frozen=True)
class Run:
    """One simulation through the estimator.

    Attributes
    ----------
    name : str
        Label (unique within a campaign).
    sim : SimConfig
        Device, sample rate, rate profile (rad/s, seconds) and noise.
    est : EstimatorConfig
        The readout (its parameters are what the readout believes about the device).
    duration_s : float
        Simulated time.
    keep_from_s : float
        Estimates before this time are dropped (a start-up transient not analysed).
    """

    name: str
    sim: SimConfig
    est: EstimatorConfig
    duration_s: float
    keep_from_s: float = 0.0


@dataclass(frozen=True)
class RunResult:
    """The estimates of one :class:`Run` (rates in rad/s, times in s)."""

    name: str
    t: FloatArray
    y: FloatArray
    y88: FloatArray
    ycorr: FloatArray
    truth: FloatArray
    std: FloatArray
    a1: FloatArray
    codes: tuple[frozenset[str], ...]
    method: str

    def with_code(self, codes: Sequence[str]) -> NDArray[np.bool_]:
        """Per estimate: carries one of ``codes``."""
        want = set(codes)
        return np.array([bool(c & want) for c in self.codes], dtype=bool)


def run_one(run: Run) -> RunResult:
    """Simulate ``run`` and stream it through the estimator."""
    w1 = run.sim.params.omega1_rad_s
    if w1 is None:
        raise ValueError("campaign runs need physical time (params.omega1_rad_s)")
    sim = GyroSimulation(run.sim, run.name)
    profile = run.sim.profile()
    total = math.ceil(run.duration_s / run.sim.dt)
    state = initial_state(run.name)
    cols: dict[str, list[float]] = {k: [] for k in ("t", "y", "y88", "yc", "std", "a1")}
    codes: list[frozenset[str]] = []
    method = ""
    done = 0
    while done < total:
        c = sim.next_chunk(min(CHUNK, total - done))
        done += c.n
        state, estimates = step(state, Chunk(gyro_id=run.name, seq=c.seq, t0=c.t0, dt=c.dt,
                                             time_unit=c.time_unit, drive=c.drive,
                                             sense=c.sense), run.est)
        for e in estimates:
            if e.t < run.keep_from_s:
                continue
            y = e.omega_z * w1
            cols["t"].append(e.t)
            cols["y"].append(y)
            cols["y88"].append(math.copysign(abs(e.omega_z_88), y) * w1)
            cols["yc"].append(e.omega_z_corrected * w1)
            cols["std"].append(e.omega_z_std * w1)
            cols["a1"].append(e.a1)
            codes.append(frozenset(w.code for w in e.warnings))
            method = e.method
    t = np.asarray(cols["t"], dtype=float)
    return RunResult(name=run.name, t=t, y=np.asarray(cols["y"]), y88=np.asarray(cols["y88"]),
                     ycorr=np.asarray(cols["yc"]), truth=np.asarray(profile.values(t), float),
                     std=np.asarray(cols["std"]), a1=np.asarray(cols["a1"]),
                     codes=tuple(codes), method=method)


#: prctl(2) option: the signal a process gets when its parent (thread) exits.
_PR_SET_PDEATHSIG = 1


def _worker_init(parent: int) -> None:
    """In each worker: leave SIGINT to the main process (it stops the pool), and on Linux
    get SIGTERM when the main process dies, even by SIGKILL (no orphan keeps computing)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
            pass
    if os.getppid() != parent:  # the main process died before prctl
        os._exit(1)


def stop_pool(pool: ProcessPoolExecutor, grace_s: float = 5.0) -> None:
    """Stop ``pool`` now: cancel what waits, terminate the workers (SIGTERM, then SIGKILL
    after ``grace_s``) and join them. For every exit path but the normal one, where
    ``shutdown()`` waits for the runs."""
    # ProcessPoolExecutor has no public terminate before Python 3.14 (terminate_workers)
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(grace_s)
        if p.is_alive():
            p.kill()
            p.join(grace_s)
    # the pool's manager thread closes its wake-up pipe as it ends; were it still
    # running at interpreter exit, concurrent.futures' exit hook could write into the
    # closing pipe (Python 3.11: "OSError: Bad file descriptor" printed on stop)
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(grace_s)


def make_pool(workers: int) -> ProcessPoolExecutor | None:
    """A process pool of ``workers`` (None for one worker: run in this process).

    Workers are started with ``spawn``: forking a process that runs threads (a progress
    bar's monitor, numba's) can deadlock the child. Each is set up by
    :func:`_worker_init`; :func:`stop_pool` ends them on any exit but the normal one.
    """
    if workers <= 1:
        return None
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))


def submit(pool: Executor | None, run: Run) -> Future[RunResult]:
    """``run`` on the pool (or now, in this process, when there is none)."""
    if pool is not None:
        return pool.submit(run_one, run)
    fut: Future[RunResult] = Future()
    fut.set_result(run_one(run))
    return fut


def run_all(runs: Sequence[Run], pool: Executor | None = None,
            progress: Callable[[str], None] | None = None) -> dict[str, RunResult]:
    """Every run, on ``pool`` (None: in this process); ``progress(name)`` after each.
    Results are keyed by run name, so their order never depends on scheduling."""
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise ValueError("run names must be unique")
    out: dict[str, RunResult] = {}
    futures = {submit(pool, r): r.name for r in runs}
    for fut in as_completed(futures):
        out[futures[fut]] = fut.result()
        if progress:
            progress(futures[fut])
    return out
