"""Fleet load: many simulated gyros at 20 kS/s through a router to two fleet estimators.

Starts, as separate processes of our own commands on loopback (port 17530 by default):
``gyro-ident router --config deploy/router.json5``, two ``gyro-estimator --fleet``
clients and ``--sims`` ``gyro-sim`` clients sharing ``--gyros`` gyros (SET5 at
ω1 = 2π·1 kHz, 20 samples per drive period = 20 kS/s per gyro, real-time pacing,
1000-sample chunks = 50 drive periods; with the estimator's defaults (5-period blocks,
every 2nd published) every chunk completes five estimates carrying the chunk's ``seq``;
``--window-periods 50 --every 1`` gives one). After a warm-up (every gyro
estimated), it measures for ``--measure`` seconds (``--quick``: 20 s; ``--minutes M``:
M minutes) and prints, as its LAST line, one JSON object (below).

``--source replay`` starts, instead of the simulators, ``--sims`` cheap load generators
``bench/chunk_source.py`` (role ``source``) sharing the gyros the same way: each
simulates one settled SET5 block of 200 chunks once at start-up and replays it, looped
(a whole number of drive periods: the phase stays continuous), as real-time paced chunks
of every gyro it owns, in gyro-sim's wire format, keys and liveliness tokens, with the
publish time of each put, the gyros' chunk times staggered over the chunk period
(``--replay-slots 1``: each source's gyros at once, gyro-sim's burst). They integrate
nothing while the bench measures: about 2 ms of CPU per gyro-second (0.5 with
``--replay-slots 1``) against gyro-sim's 7 to 9, so the figures are the estimators' and
not the simulators'. Chunks arriving one gyro at a time cost the router and the
estimators more per chunk than gyro-sim's bursts (more wake-ups, nothing batched):
compare with ``--source sim`` at ``--replay-slots 1``.

``gyros``, ``samples_per_s`` (samples behind the received estimates per second),
``window_periods`` and ``every`` (passed to the estimators), ``estimates_per_s``,
``lost_estimates`` (estimates missing inside each gyro's received seq range, its two end
chunks excluded: every chunk must give ``1000 / (20·window_periods·every)`` of them),
``duplicate_estimates`` (an estimate received twice: two owners), ``overflow`` (chunks
the estimators dropped and counted, from their statuses), ``latency_p99_ms`` /
``latency_p50_ms`` (publish time of the chunk → publish time of its estimate, from the
rate attachment), ``estimator_us_per_chunk`` (estimator CPU per chunk, all of its
estimates included), ``cpu_per_msps`` (CPU seconds of router + simulators or sources +
estimators per million samples, from /proc/<pid>/stat), the CPU per role
(``cpu_s_by_role``: ``router``, ``estimator``, and ``sim`` or ``source``), ``gyros_per_core`` (gyros
one fully used core sustains, whole chain, at 20 kS/s each: gyros·window / CPU seconds)
and ``estimator_gyros_per_core`` (the estimators alone), ``tap_cpu_s`` (CPU of this
process, the measuring tap, over the window: it shares the cores with what it measures),
``load_avg_1m`` (the machine's 1-minute load average at the start and the end of the
window: other work on the machine shows there), ``per_estimator`` (per member: its gyros
by the fleet's assignment, its ``estimator_us_per_chunk``, ``worker_us_per_chunk`` (its
main thread alone: decode, the estimator step, the rate messages and puts; the rest of
the process's CPU is Zenoh's threads and the subscriber callback thread), latency
percentiles, the source tree it ran from), ``source`` (``sim`` or ``replay``), ``engine``
(the simulators', or the one the replayed block was simulated with), ``wall_s``.

Paired comparison. The machine is shared and noisy: two runs a minute apart differ more
than most changes do. ``--compare-tree DIR`` runs one member (``--compare-as e1``, the
default, or ``e2``) from another source tree (``PYTHONPATH=DIR``, e.g. ``git worktree add
/tmp/old <commit>``) and the other from this one, in the same run, under the same load;
their ``per_estimator`` entries are the comparison. The assignment gives the two members
about, not exactly, half the gyros each: run both ``--compare-as`` values.

Usage::

    python bench/fleet_load.py --quick            # < 60 s
    python bench/fleet_load.py --quick --source replay   # cheap sources, not gyro-sim
    python bench/fleet_load.py --quick --source replay --gyros 100
    python bench/fleet_load.py --quick --background-load 1   # beside one busy process
    python bench/fleet_load.py --minutes 10       # the long mode
    python bench/fleet_load.py --quick --compare-tree /tmp/old --compare-as e2
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gyro_ident.estimator.methods import DEFAULT_OUTPUT_DECIMATION, DEFAULT_WINDOW_PERIODS
from gyro_ident.nodes.assignment import owner as hrw_owner
from gyro_ident.nodes.estimator import decode_rate_attachment

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OMEGA1_RAD_S = 2 * math.pi * 1000.0
MEMBERS = ("load-e1", "load-e2")
CHUNK = 1000  # samples = 50 drive periods at 20 samples per period: one window
TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int, tid: int | None = None) -> float:
    """utime + stime of process ``pid`` (s), or of its thread ``tid`` alone."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def worker_seconds(pid: int) -> float:
    """CPU of the main thread of ``pid``: the estimator's worker (EstimatorNode.run)."""
    return cpu_seconds(pid, pid)


class Proc:
    def __init__(self, role: str, argv: list[str], log: Path,
                 env: dict[str, str] | None = None, name: str | None = None) -> None:
        self.role = role
        self.name = name or role
        self.log = log
        with open(log, "wb") as out:
            self.p = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                      env=env)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


class RateTap:
    """Subscriber of gyro/*/rates (and gyro/*/rate) keeping what the summary needs, per
    measurement phase.

    The tap is the instrument, and it shares the two cores with what it measures: at
    ~5,000 rate samples per second a JSON parse per sample in a callback thread cost
    ~0.19 core (more than the router). So the samples wait in a Zenoh FIFO channel (no
    Python callback per sample), a drain thread moves them out every ``DRAIN_S`` keeping
    only the raw payload and attachment bytes, and :meth:`summary` parses them after the
    measurement window. The latencies come from the attachments' publish times, so the
    deferred parse changes no figure.
    """

    DRAIN_S = 0.01
    #: Rate samples the channel holds: 13 s of the --quick load (never blocks the router).
    CAPACITY = 1 << 16

    def __init__(self, session: zenoh.Session, every: int) -> None:
        self.every = every  # blocks per published estimate
        self.lock = threading.Lock()
        self.measuring = False
        self.seen: set[str] = set()
        self.raw: list[tuple[bytes, bytes | None]] = []
        self.overflow: dict[tuple[str, str], int] = {}
        # gyro/<id>/rates (batches) and gyro/<id>/rate (one estimate per sample: a
        # --compare-tree member from before the batches)
        self.sub = session.declare_subscriber("gyro/*/rate$*",
                                              zenoh.handlers.FifoChannel(self.CAPACITY))
        self.status_sub = session.declare_subscriber("gyro/*/status", self.on_status)
        self._stop = threading.Event()
        self._drainer = threading.Thread(target=self._drain, name="tap-drain", daemon=True)
        self._drainer.start()

    def on_status(self, s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        with self.lock:
            key = (str(m["node"]), str(m["gyro_id"]))
            self.overflow[key] = int(m.get("faults", {}).get("overflow", 0))

    def _drain(self) -> None:
        recv = self.sub.try_recv
        while not self._stop.wait(self.DRAIN_S):
            while (s := recv()) is not None:
                if self.measuring:
                    att = s.attachment
                    self.raw.append((s.payload.to_bytes(),
                                     None if att is None else att.to_bytes()))
                elif len(self.seen) < 1 << 16:  # warm-up: which gyros have estimates
                    self.seen.add(str(s.key_expr).split("/")[1])

    def close(self) -> None:
        """Stop the drain thread."""
        self._stop.set()
        self._drainer.join(5.0)

    def summary(self) -> tuple[dict[str, list[tuple[int, float]]], int,
                               dict[str, list[float]]]:
        """Per gyro (seq, t) of every estimate, samples behind them, per gyro latencies (s)."""
        seqs: dict[str, list[tuple[int, float]]] = {}
        samples = 0
        latency_s: dict[str, list[float]] = {}
        for payload, attachment in self.raw:
            batch = json.loads(payload)  # a RateBatch (one sample per chunk) or a RateMessage
            gid = batch["gyro_id"]
            att = decode_rate_attachment(attachment)
            for m in batch.get("rates", [batch]):
                seqs.setdefault(gid, []).append((int(m["seq"]), float(m["t"])))
                samples += int(m.get("n_samples") or 0) * self.every
                if att is not None:  # every estimate of the batch went out with it
                    latency_s.setdefault(gid, []).append(att[1] - att[0])
        return seqs, samples, latency_s


def percentiles_ms(latency_s: list[float]) -> tuple[float | None, float | None]:
    """(p50, p99) in ms, rounded, or Nones without samples."""
    if not latency_s:
        return None, None
    p50, p99 = np.percentile(np.asarray(latency_s) * 1e3, [50, 99])
    return round(float(p50), 2), round(float(p99), 2)


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 s measurement (< 60 s total)")
    ap.add_argument("--minutes", type=float, default=None, help="measure this many minutes")
    ap.add_argument("--measure", type=float, default=None, metavar="S",
                    help="measurement seconds (overrides --quick/--minutes)")
    ap.add_argument("--gyros", type=int, default=50)
    ap.add_argument("--sims", type=int, default=2,
                    help="simulator (with --source replay: source) processes")
    ap.add_argument("--source", choices=("sim", "replay"), default="sim",
                    help="sim: gyro-sim integrating the equations of motion (default); "
                    "replay: bench/chunk_source.py replaying a settled, precomputed block "
                    "(a cheap load: the bench measures the estimators)")
    ap.add_argument("--replay-slots", type=int, default=0, metavar="N",
                    help="--source replay: put times per chunk period each source spreads "
                    "its gyros over (default 0: one per gyro, the sources interleaved; 1: "
                    "all of a source's gyros at once, as gyro-sim publishes)")
    ap.add_argument("--engine", choices=("full", "msm"), default="full")
    ap.add_argument("--port", type=int, default=17530)
    ap.add_argument("--window-periods", type=float, default=DEFAULT_WINDOW_PERIODS,
                    metavar="N", help="estimator block in drive periods (default "
                    f"{DEFAULT_WINDOW_PERIODS:g}, the estimator's)")
    ap.add_argument("--every", type=int, default=DEFAULT_OUTPUT_DECIMATION, metavar="K",
                    help="publish every K-th block (default "
                    f"{DEFAULT_OUTPUT_DECIMATION}, the estimator's: with the default block, "
                    "five estimates per 1000-sample chunk; --window-periods 50 --every 1 "
                    "gives one)")
    ap.add_argument("--method", default=None, help="estimator method (default its own)")
    ap.add_argument("--warmup-timeout", type=float, default=40.0)
    ap.add_argument("--background-load", type=int, default=0, metavar="N",
                    help="N busy processes (a Python loop each) beside the fleet over the "
                         "measurement: a fleet that meets its latency only on an idle "
                         "machine does not meet it (default 0)")
    ap.add_argument("--compare-tree", type=Path, default=None, metavar="DIR",
                    help="paired comparison: run the estimator load-e1 from the source tree "
                    "DIR (e.g. a `git worktree` of an older commit; PYTHONPATH=DIR) and "
                    "load-e2 from this one, in the same run; compare their entries in "
                    "per_estimator (swap with --compare-as e2 to cancel the assignment's "
                    "asymmetry)")
    ap.add_argument("--compare-as", choices=("e1", "e2"), default="e1",
                    help="which estimator runs --compare-tree (default e1)")
    return ap.parse_args()


def estimator_env(args: argparse.Namespace, name: str) -> tuple[dict[str, str] | None, str]:
    """Environment and source tree of estimator ``name`` (``--compare-tree``)."""
    if args.compare_tree is None or name != f"load-{args.compare_as}":
        return None, str(ROOT)
    tree = args.compare_tree.resolve()
    if not (tree / "gyro_ident" / "nodes" / "estimator.py").is_file():
        raise SystemExit(f"--compare-tree: {tree} holds no gyro_ident source tree")
    return {**os.environ, "PYTHONPATH": str(tree)}, str(tree)


def start_router(ep: str, logs: Path) -> Proc:
    """Start ``gyro-ident router`` listening on ``ep``, logging to ``logs/router.log``."""
    return Proc("router", [str(BIN / "gyro-ident"), "router", "--config",
                           str(ROOT / "deploy" / "router.json5"), "--listen", ep],
                logs / "router.log")


def wait_for_router(router: Proc) -> None:
    """Return once ``router`` logs "listening on"; SystemExit if it exits or 60 s pass."""
    deadline = time.monotonic() + 60
    while "listening on" not in router.log.read_text():
        if time.monotonic() > deadline or router.p.poll() is not None:
            raise SystemExit(f"router did not start: {router.log.read_text()}")
        time.sleep(0.1)


def launch_estimators(args: argparse.Namespace, client: list[str], logs: Path,
                      procs: list[Proc]) -> dict[str, str]:
    """Start one ``gyro-estimator --fleet`` per member, appending each to ``procs``.

    Returns the source tree each member runs from.
    """
    trees: dict[str, str] = {}
    for name in MEMBERS:
        env, trees[name] = estimator_env(args, name)
        procs.append(Proc("estimator", [
            str(BIN / "gyro-estimator"), "--fleet", "--params", "SET5", "--node-name",
            name, "--fold-check", "index", "--window-periods", repr(args.window_periods),
            "--every", str(args.every),
            *(["--method", args.method] if args.method else []),
            *client], logs / f"{name}.log", env, name))
    return trees


def launch_sims(args: argparse.Namespace, client: list[str], logs: Path,
                procs: list[Proc]) -> None:
    """Start ``--sims`` ``gyro-sim`` clients sharing ``--gyros`` gyros, appending to ``procs``."""
    ids = [f"L{i:03d}" for i in range(args.gyros)]
    for k in range(args.sims):
        mine = ids[k::args.sims]
        procs.append(Proc("sim", [
            str(BIN / "gyro-sim"), "--params", "SET5", "--omega1", repr(OMEGA1_RAD_S),
            "--realtime", "--chunk", str(CHUNK), "--engine", args.engine,
            "--node-name", f"load-sim{k}", *[a for g in mine for a in ("--gyro-id", g)],
            *client], logs / f"sim{k}.log"))


def launch_replay_sources(args: argparse.Namespace, client: list[str], logs: Path,
                          procs: list[Proc]) -> None:
    """Start ``--sims`` ``bench/chunk_source.py`` clients sharing ``--gyros`` gyros as
    :func:`launch_sims` shares them, appending each (role ``source``) to ``procs``."""
    ids = [f"L{i:03d}" for i in range(args.gyros)]
    for k in range(args.sims):
        mine = ids[k::args.sims]
        procs.append(Proc("source", [
            sys.executable, str(ROOT / "bench" / "chunk_source.py"),
            "--omega1", repr(OMEGA1_RAD_S), "--chunk", str(CHUNK), "--engine", args.engine,
            "--node-name", f"load-source{k}", "--source-index", str(k),
            "--sources", str(args.sims), "--slots", str(args.replay_slots),
            *[a for g in mine for a in ("--gyro-id", g)],
            *client], logs / f"source{k}.log"))


def open_session(ep: str) -> zenoh.Session:
    """A Zenoh client session connected to ``ep`` only (no multicast scouting)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def warm_up(tap: RateTap, procs: list[Proc], args: argparse.Namespace, logs: Path) -> None:
    """Wait until every gyro has an estimate; SystemExit on a dead process or timeout."""
    deadline = time.monotonic() + args.warmup_timeout
    while len(tap.seen) < args.gyros:
        dead = [p.role for p in procs if p.p.poll() is not None]
        if time.monotonic() > deadline or dead:
            raise SystemExit(f"warm-up failed: {len(tap.seen)}/{args.gyros} gyros, "
                             f"exited: {dead}; logs in {logs}")
        time.sleep(0.2)


@dataclass
class Measurement:
    """What one measurement window gives: its length, CPU deltas, load and liveness."""

    window: float  #: measured seconds
    cpu: dict[int, float]  #: CPU seconds per pid
    worker: dict[str, float]  #: main-thread CPU seconds per estimator name
    tap_cpu: float  #: CPU seconds of this process
    load: tuple[float, float]  #: 1-minute load average at the start and the end
    alive: bool  #: every process still running at the end
    overflow0: int  #: summed overflow counters at the start


def measure(tap: RateTap, procs: list[Proc], measure_s: float,
            background_load: int) -> Measurement:
    """Record rate samples for ``measure_s`` beside ``background_load`` busy processes."""
    cpu0 = {p.p.pid: cpu_seconds(p.p.pid) for p in procs}
    worker0 = {p.name: worker_seconds(p.p.pid) for p in procs if p.role == "estimator"}
    tap_cpu0 = cpu_seconds(os.getpid())
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(background_load)]
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    with tap.lock:
        tap.measuring = True
        overflow0_snapshot = sum(tap.overflow.values())
    try:
        time.sleep(measure_s)
    finally:
        for b in busy:
            b.kill()
            b.wait(10)
    with tap.lock:
        tap.measuring = False
    window = time.monotonic() - t0
    cpu = {p.p.pid: cpu_seconds(p.p.pid) - cpu0[p.p.pid] for p in procs}
    worker = {p.name: worker_seconds(p.p.pid) - worker0[p.name]
              for p in procs if p.role == "estimator"}
    tap_cpu = cpu_seconds(os.getpid()) - tap_cpu0
    load1 = os.getloadavg()[0]
    alive = all(p.p.poll() is None for p in procs)
    return Measurement(window, cpu, worker, tap_cpu, (load0, load1), alive,
                       overflow0_snapshot)


def count_lost(seqs: dict[str, list[tuple[int, float]]], per_chunk: int,
               gyros: int) -> tuple[int, int]:
    """(lost, duplicate) estimates: gaps inside each gyro's seq range, end chunks excluded.

    A gyro of the ``gyros`` without any estimate counts as one lost.
    """
    lost = dup = 0
    for pairs in seqs.values():
        uniq = set(pairs)
        dup += len(pairs) - len(uniq)
        first, last = min(q for q, _ in uniq), max(q for q, _ in uniq)
        # the chunks at the two ends may have estimates outside the measured span
        inner = [q for q, _ in uniq if first < q < last]
        lost += max(0, (last - first - 1) * per_chunk - len(inner))
    lost += gyros - len(seqs)  # a gyro without any estimate in the window
    return lost, dup


def per_estimator_entries(seqs: dict[str, list[tuple[int, float]]],
                          latency_by_gyro: dict[str, list[float]], per_chunk: int,
                          cpu_by_name: dict[str, float], worker: dict[str, float],
                          trees: dict[str, str]) -> list[dict[str, Any]]:
    """One ``per_estimator`` entry per member, over its gyros by the fleet's assignment."""
    per_estimator = []
    for name in MEMBERS:  # each member's gyros by the fleet's assignment
        mine = [g for g in seqs if hrw_owner(g, MEMBERS) == name]
        chunks = sum(len(seqs[g]) for g in mine) / per_chunk
        m50, m99 = percentiles_ms([x for g in mine for x in latency_by_gyro.get(g, [])])
        per_estimator.append({
            "node": name, "tree": trees.get(name), "gyros": len(mine),
            "estimator_us_per_chunk": (round(1e6 * cpu_by_name[name] / chunks, 1)
                                       if chunks else None),
            "worker_us_per_chunk": (round(1e6 * worker[name] / chunks, 1)
                                    if chunks else None),
            "latency_p50_ms": m50, "latency_p99_ms": m99})
    return per_estimator


def fleet_result(args: argparse.Namespace, procs: list[Proc], tap: RateTap,
                 trees: dict[str, str], run: Measurement, t_start: float) -> dict[str, Any]:
    """The summary JSON object (keys as in the module docstring) of one run."""
    per_chunk = max(1, round(CHUNK / (20 * args.window_periods * args.every)))
    seqs, samples, latency_by_gyro = tap.summary()
    lost, dup = count_lost(seqs, per_chunk, args.gyros)
    by_role: dict[str, float] = {}
    for p in procs:
        by_role[p.role] = by_role.get(p.role, 0.0) + run.cpu[p.p.pid]
    total_cpu = sum(by_role.values())
    msamples = samples / 1e6
    p50, p99 = percentiles_ms([x for v in latency_by_gyro.values() for x in v])
    cpu_by_name = {p.name: run.cpu[p.p.pid] for p in procs}
    per_estimator = per_estimator_entries(seqs, latency_by_gyro, per_chunk, cpu_by_name,
                                          run.worker, trees)
    window = run.window
    load0, load1 = run.load
    return {
        "gyros": args.gyros,
        "sims": args.sims,
        "source": args.source,
        "engine": args.engine,
        "measure_s": round(window, 2),
        "samples_per_s": round(samples / window),
        "estimates": sum(len(s) for s in seqs.values()),
        "window_periods": args.window_periods,
        "every": args.every,
        "estimates_per_s": round(sum(len(s) for s in seqs.values()) / window, 1),
        "lost_estimates": lost,
        "duplicate_estimates": dup,
        "overflow": sum(tap.overflow.values()) - run.overflow0,
        "estimator_us_per_chunk": (round(1e6 * by_role["estimator"] / (samples / CHUNK),
                                         1) if samples else None),
        "latency_p50_ms": p50,
        "latency_p99_ms": p99,
        "cpu_per_msps": round(total_cpu / msamples, 3) if msamples else None,
        "cpu_s_by_role": {k: round(v, 2) for k, v in by_role.items()},
        "cpu_cores_used": round(total_cpu / window, 3),
        "gyros_per_core": round(args.gyros * window / total_cpu, 1) if total_cpu else None,
        "estimator_gyros_per_core": (round(args.gyros * window / by_role["estimator"], 1)
                                     if by_role.get("estimator") else None),
        "per_estimator": per_estimator,
        "tap_cpu_s": round(run.tap_cpu, 2),
        "load_avg_1m": [round(load0, 2), round(load1, 2)],
        "background_load": args.background_load,
        "all_processes_alive": run.alive,
        "wall_s": round(time.monotonic() - t_start, 1),
    }


def main() -> int:
    args = parse_args()
    measure_s = args.measure or (60.0 * args.minutes if args.minutes else 20.0)
    ep = f"tcp/127.0.0.1:{args.port}"
    client = ["--mode", "client", "--connect", ep]
    logs = Path(tempfile.mkdtemp(prefix="fleet_load-"))
    t_start = time.monotonic()
    procs = [start_router(ep, logs)]
    session = None
    tap: RateTap | None = None
    try:
        wait_for_router(procs[0])
        trees = launch_estimators(args, client, logs, procs)
        (launch_replay_sources if args.source == "replay" else launch_sims)(
            args, client, logs, procs)
        session = open_session(ep)
        tap = RateTap(session, args.every)
        warm_up(tap, procs, args, logs)
        time.sleep(2.0)  # let the fleet settle (both members joined, segments started)
        run = measure(tap, procs, measure_s, args.background_load)
    finally:
        if tap is not None:
            tap.close()
        if session is not None:
            session.close()
        for p in reversed(procs):
            p.stop()
    print(json.dumps(fleet_result(args, procs, tap, trees, run, t_start)))
    return 0 if run.alive else 1


if __name__ == "__main__":
    sys.exit(main())
