"""Test helper for the fleet, fault and deploy tests (not a test module).

* :class:`Node`: one of our console scripts (``gyro-sim``, ``gyro-estimator``,
  ``gyro-ident router``) as a real subprocess, output to a log file, SIGKILL-able.
* :class:`Observer`: a Zenoh client session that records what the nodes publish:
  rate messages, estimator statuses and the seq of every signal chunk.
* :class:`WorkerGate`: a node gate (``GyroGate``) that serves every gyro, for tests
  that inject into the estimator's worker thread by overriding ``serves``;
  :class:`HeldWorkerGate` holds the worker on a chunk of gyro ``busy``.
* :func:`settled` / :func:`settled_params`: parameters (SET5 by default) starting at
  the steady state of the slow flow, computed with the slow-flow integrator of
  gyro_ident.model (independent of the simulator and the estimator).

Import style, everywhere: ``from tests.fleet_harness import ...``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from gyro_ident.model.slow_flow import integrate_slow_flow
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.keys import RATES_PATTERN, gyro_id_from_key
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.wire import decode_signals
from tests.router_process import (
    MIN_WAIT_S,
    ROOT,
    gyro_ident_command,
    gyro_node_command,
    stop_process,
    wait_for,
)

#: ω1 of every fleet test: 1 kHz drive, 20 samples per period → ≈ 20 kS/s per gyro.
OMEGA1_RAD_S = 2 * np.pi * 1000.0
#: ωz of SET5 (constant profile).
OMEGA_Z = 0.0008
#: "Accurate": relative error of the published ωz below this (the demo's settled error
#: is ≈ 1e-3, docs/demo.md).
ACCURATE_REL = 0.01


#: Slow-flow time integrated to reach the steady state: 20 relaxation times 2/c of SET5
#: (c = 5e-4): what is left of the start-up transient is e^-20 ≈ 2e-9 relative (measured:
#: the fixed point of (59) found by root finding agrees to 5e-9).
SETTLE_TAU = 80000.0


class WorkerGate:
    """A ``GyroGate`` that serves every gyro; ``worker`` is the estimator's worker thread
    id (set by the test's thread before ``node.run``), for ``serves`` overrides that act
    in it only."""

    def __init__(self) -> None:
        self.worker: int | None = None

    def in_worker(self) -> bool:
        """Whether the caller is the worker thread."""
        return threading.get_ident() == self.worker

    def ready(self) -> bool:
        return True

    def serves(self, gyro_id: str) -> bool:
        return True

    def describe(self, gyro_id: str) -> str:
        return "this node"

    def refusals(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        """Nothing declared."""


class HeldWorkerGate(WorkerGate):
    """Serves every gyro; the worker thread's ``serves("busy")`` waits for ``release``
    (at most 60 s), setting ``held`` first: a test holds the worker deterministically."""

    def __init__(self) -> None:
        super().__init__()
        self.held = threading.Event()
        self.release = threading.Event()

    def serves(self, gyro_id: str) -> bool:
        if gyro_id == "busy" and self.in_worker():
            self.held.set()
            self.release.wait(60.0)
        return True


def settled(prm: GyroParams) -> GyroParams:
    """``prm`` with (a10, ψ10, a20, ψ20) at the steady state of the slow flow (50)-(53).

    A simulator started (or restarted) from these starts where the running device was
    (no start-up transient of ≈ 4000 τ), so what a test measures is the estimator.
    """
    sol = integrate_slow_flow(prm, np.array([0.0, SETTLE_TAU]))
    return prm.replace(a10=float(sol.a1[-1]), a20=float(sol.a2[-1]),
                       psi10=float(sol.psi1[-1]), psi20=float(sol.psi2[-1]))


def settled_params(path: Path, prm: GyroParams | None = None) -> Path:
    """:func:`settled` of ``prm`` (default SET5) written to ``path`` as a params file."""
    path.write_text(json.dumps(settled(prm or preset("SET5")).model_dump()))
    return path


class Node:
    """A console script of the project in a subprocess (stdout+stderr to ``log``)."""

    def __init__(self, name: str, argv: Sequence[str], log_dir: Path) -> None:
        self.name = name
        self.argv = list(argv)
        self.log = log_dir / f"{name}.log"
        self.proc: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> Node:
        with open(self.log, "ab") as out:
            out.write(f"--- start {time.time():.3f}: {' '.join(self.argv)}\n".encode())
            out.flush()
            self.proc = subprocess.Popen(self.argv, cwd=ROOT, stdout=out,
                                         stderr=subprocess.STDOUT,
                                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL and reap."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)  # once a loaded machine took over 10 s to reap a killed node

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM (SIGKILL after ``timeout_s``); the exit code."""
        if self.proc is None:
            return None
        return stop_process(self.proc, timeout_s)

    def output(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]


def sim_command(*args: str) -> list[str]:
    return [*gyro_node_command("gyro-sim"), *args]


#: The fleet tests check node mechanics on one estimate per 1000-sample chunk (a repeated
#: seq means two owners): the quasi-static 50-period window, every block.
ONE_ESTIMATE_PER_WINDOW = ("--method", "corrected", "--window-periods", "50", "--every", "1")


def estimator_command(*args: str) -> list[str]:
    return [*gyro_node_command("gyro-estimator"), *ONE_ESTIMATE_PER_WINDOW, *args]


def router_command(*args: str) -> list[str]:
    return [*gyro_ident_command(), "router", *args]


@dataclass(frozen=True)
class Rate:
    """One received rate message."""

    t_recv: float
    gyro: str
    seq: int
    window_start_seq: int
    omega_z: float
    t: float  # the instant the estimate describes: one estimate per instant and gyro

    @property
    def accurate(self) -> bool:
        return abs(self.omega_z / OMEGA_Z - 1.0) < ACCURATE_REL


class Observer:
    """Records rate, status and signal seqs through one Zenoh client session."""

    def __init__(self, config: zenoh.Config, signals: bool = True) -> None:
        self.lock = threading.Lock()
        self.rates: list[Rate] = []
        self.statuses: list[tuple[float, dict[str, object]]] = []
        self.signals: dict[str, list[tuple[float, int]]] = {}
        self.session = zenoh.open(config)
        self._subs = [
            self.session.declare_subscriber(RATES_PATTERN, self._on_rates),
            self.session.declare_subscriber("gyro/*/status", self._on_status),
        ]
        if signals:
            self._subs.append(self.session.declare_subscriber("gyro/*/signals",
                                                              self._on_signals))

    def _on_rates(self, s: zenoh.Sample) -> None:
        now = time.time()
        rows = [Rate(now, m.gyro_id, m.seq, m.window_start_seq, m.omega_z, m.t)
                for m in rates_of(str(s.key_expr), s.payload.to_bytes())]
        with self.lock:
            self.rates.extend(rows)

    def _on_status(self, s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        with self.lock:
            self.statuses.append((time.time(), m))

    def _on_signals(self, s: zenoh.Sample) -> None:
        att = s.attachment
        chunk = decode_signals(s.payload.to_bytes(), None if att is None else att.to_bytes())
        gid = gyro_id_from_key(str(s.key_expr)) or "?"
        with self.lock:
            self.signals.setdefault(gid, []).append((time.time(), chunk.seq))

    def rates_since(self, t: float, gyro: str | None = None) -> list[Rate]:
        with self.lock:
            return [r for r in self.rates if r.t_recv >= t and (gyro is None or r.gyro == gyro)]

    def statuses_since(self, t: float) -> list[dict[str, object]]:
        with self.lock:
            return [m for (tr, m) in self.statuses if tr >= t]

    def signals_of(self, gyro: str) -> list[tuple[float, int]]:
        with self.lock:
            return list(self.signals.get(gyro, []))

    def serving(self, t: float) -> dict[str, set[str]]:
        """Gyro -> estimator nodes that published a 'running' status for it since ``t``."""
        out: dict[str, set[str]] = {}
        for m in self.statuses_since(t):
            if m.get("state") == "running":
                out.setdefault(str(m["gyro_id"]), set()).add(str(m["node"]))
        return out

    def describe(self, gyros: Sequence[str], since: float, accurate_rel: float) -> str:
        """What was observed of ``gyros`` since ``since`` (for a failed wait): per gyro
        the last statuses (node, state, nonzero fault counts) and the last rates (arrival
        time and relative error), times relative to ``since``."""
        with self.lock:
            statuses = [(tr, m) for tr, m in self.statuses if tr >= since]
            rates = [r for r in self.rates if r.t_recv >= since]
            chunks = {g: [tr for tr, _ in self.signals.get(g, []) if tr >= since]
                      for g in gyros}
        lines = []
        for g in gyros:
            st = [f"{tr - since:.2f} {m.get('node')}:{m.get('state')} "
                  + str({k: v for k, v in dict(m.get('faults') or {}).items() if v})
                  for tr, m in statuses if m.get("gyro_id") == g][-8:]
            rs = [r for r in rates if r.gyro == g]
            err = [f"{r.t_recv - since:.2f}:{r.omega_z / OMEGA_Z - 1:+.1e}" for r in rs[-12:]]
            bad = sum(not r.accurate for r in rs)
            lines.append(f"{g}: {len(chunks[g])} chunks, {len(rs)} rates ({bad} beyond "
                         f"{accurate_rel:g}); last rates {' '.join(err)}")
            lines += [f"  status {x}" for x in st]
        return "\n".join(lines)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def first_accurate_run(rates: Sequence[Rate]) -> Rate | None:
    """The first rate after which every rate (in order of arrival) is accurate."""
    good: Rate | None = None
    for r in rates:
        if r.accurate:
            good = good or r
        else:
            good = None
    return good


def accurate_for(rates: Sequence[Rate], hold_s: float) -> bool:
    """An accurate run (:func:`first_accurate_run`) has started and lasted ``hold_s``."""
    good = first_accurate_run(rates)
    return good is not None and rates[-1].t_recv - good.t_recv >= hold_s


def spanning(rates: Sequence[Rate], last_before: int, first_after: int) -> list[Rate]:
    """Rates whose window covers the hole between seq ``last_before`` and ``first_after``."""
    return [r for r in rates if r.window_start_seq <= last_before and r.seq >= first_after]


def wait_until(predicate: Callable[[], object], timeout_s: float, what: str,
               nodes: Sequence[Node], view: Callable[[], str] | None = None) -> None:
    """``wait_for`` that fails with the nodes' logs (and ``view()``, what was observed)."""
    if not wait_for(lambda: bool(predicate()), timeout_s, 0.05):
        logs = "\n".join(f"== {n.name} (alive={n.alive()}):\n{n.output()}" for n in nodes)
        seen = "" if view is None else f"\n== observed:\n{view()}"
        raise AssertionError(f"timed out after {max(timeout_s, MIN_WAIT_S)} s: "
                             f"{what}{seen}\n{logs}")
