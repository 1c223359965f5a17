"""``gyro-ident demo``: simulator and estimator as real subprocesses on a private port.

The demo process opens its own Zenoh peer listening on a free loopback port
(``tcp/127.0.0.1:<free>``, so it never meets a user's running nodes on the default
rendezvous 7447), then starts ``gyro-estimator`` and ``gyro-sim`` (our own console
scripts, or ``python -m`` of their modules when the scripts are not beside the
interpreter) connecting to it. It subscribes to ``gyro/g1/rates``, ``gyro/g1/truth`` and
``gyro/g1/status``, shows the live estimate, and when the simulator has finished the
scenario (:mod:`gyro_ident.offline.scenario`) stops the estimator and writes into the
output directory:

* ``demo.png``: estimate vs truth, its error with the ±3 std band, a lane of warnings
  per code, and σ2;
* ``summary.json``: the phase table and counts;
* ``demo.mcap``: the rate/truth/status messages (:mod:`gyro_ident.offline.recording` layout),
  for ``gyro-ident report``;
* ``gyro-sim.log``, ``gyro-estimator.log``: the subprocesses' output.

A run that does not complete (Ctrl-C, SIGTERM, a node failure, the deadline) replaces
none of a completed run's files: it writes ``demo.partial.png``,
``summary.partial.json`` (and ``device-errors.partial.png``) and leaves its recording as
``demo.partial.mcap`` (:func:`output_name`), which a completed run renames to
``demo.mcap``.

With ``device_errors`` two more simulators run the device-error gyros of
:mod:`gyro_ident.offline.device_demo` (``g2`` with a pilot tone, ``g3`` without; logs
``gyro-sim-g2.log``, ``gyro-sim-g3.log``), the estimator learns every device from its
simulator's ParamsMessage instead of ``--params``, and ``device-errors.png`` and the
summary's ``device_errors`` compare the two through the temperature ramp.

The nodes run signed (wire v3, :mod:`gyro_ident.protocol.auth`): the demo writes a key
per gyro into a temporary directory, passes it as ``--keys`` to the simulators and the
estimator (which then refuses unsigned chunks), and deletes it at the end.

Every path out of :func:`run_demo` (end of scenario, deadline, Ctrl-C, SIGTERM, an
error) stops both subprocesses (SIGTERM, then SIGKILL after a grace period).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import logging
import os
import queue
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TextIO

import zenoh
from pydantic import ValidationError

from gyro_ident.errors import GyroIdentError, UsageError
from gyro_ident.estimator.warmup import warm_up_kernels
from gyro_ident.kernel_cache import compile_notice
from gyro_ident.nodes.recorder import sample_from_zenoh, software_metadata
from gyro_ident.nodes.runtime import signals_as_interrupt
from gyro_ident.nodes.session import add_zenoh_args, free_port, open_session
from gyro_ident.offline.device_demo import (
    NOMINAL_GYRO,
    PILOT_GYRO,
    DeviceErrorDemo,
    device_summary,
    format_device_summary,
    plot_device_errors,
)
from gyro_ident.offline.recording import RawSample, RecordingWriter
from gyro_ident.offline.scenario import (
    DemoScenario,
    Trace,
    format_phase_table,
    phase_summary,
    plot_demo,
)
from gyro_ident.protocol.auth import write_key
from gyro_ident.protocol.keys import rate_output_gyro, rates_key, status_key, truth_key
from gyro_ident.protocol.messages import TruthMessage
from gyro_ident.protocol.rates import rates_of

__all__ = ["DemoResult", "output_name", "run_demo"]

log = logging.getLogger(__name__)

#: Wall time allowed for the nodes to start (compiling their kernels on a first run) until
#: the simulator's first truth message; the scenario's clock starts there.
START_TIMEOUT_S = 300.0
#: Extra wall time allowed beyond the scenario once it runs (a loaded machine, draining).
START_ALLOWANCE_S = 20.0
#: Grace period between SIGTERM and SIGKILL of a subprocess.
KILL_GRACE_S = 5.0


@dataclass
class DemoResult:
    """Outcome of :func:`run_demo`."""

    code: int
    trace: Trace
    summary: dict[str, Any] | None = None


def command(script: str, module: str) -> list[str]:
    """Our console script beside the interpreter, else ``python -m module``."""
    exe = Path(sys.executable).parent / script
    if exe.is_file() and os.access(exe, os.X_OK):
        return [str(exe)]
    return [sys.executable, "-m", module]


def _session_args(*opts: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(add_help=False)
    add_zenoh_args(parser)
    return parser.parse_args(list(opts))


def open_private_session(attempts: int = 5) -> tuple[zenoh.Session, str]:
    """A peer listening on a free loopback port; returns (session, endpoint)."""
    last: Exception | None = None
    for _ in range(attempts):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            return open_session(_session_args("--listen", endpoint)), endpoint
        except GyroIdentError as err:  # the port was taken in between: try another
            last = err
    raise GyroIdentError(f"could not open a loopback Zenoh session: {last}")


class _Children:
    """The subprocesses of the demo; :meth:`stop_all` ends every one of them."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: list[IO[bytes]] = []

    def start(self, name: str, cmd: list[str], log_path: Path) -> subprocess.Popen[bytes]:
        fh = log_path.open("wb")
        self.logs.append(fh)
        log.info("starting %s", " ".join(cmd))
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh,
                                stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def stop_all(self) -> None:
        """SIGTERM to every child at once, then one shared grace period, then SIGKILL: a
        node's graceful exit can take seconds (its Zenoh session closes its links, which
        set SO_LINGER 10 s), and stopping them one after the other added those up."""
        running = {n: p for n, p in self.procs.items() if p.poll() is None}
        for proc in running.values():
            proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + KILL_GRACE_S
        for name, proc in running.items():
            try:
                proc.wait(max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGTERM within %g s: killing it", name,
                            KILL_GRACE_S)
                proc.kill()
        for proc in running.values():
            proc.wait()
        for fh in self.logs:
            fh.close()


class _Live:
    """Live view: one status line rewritten in place (``\\r``) a few times a second on a
    terminal, else a plain line per simulated second."""

    def __init__(self, sc: DemoScenario, stream: TextIO, tty: bool) -> None:
        self.sc = sc
        self.stream = stream
        self.tty = tty
        self.next_line_t = 0.0
        self.width = max(40, shutil.get_terminal_size((120, 24)).columns or 120) - 1
        self.drawn = False

    def line(self, trace: Trace) -> str | None:
        """The status text of the latest estimate (None before the first one)."""
        if not trace.rates:
            return None
        m = trace.rates[-1]
        w1 = self.sc.omega1_rad_s
        est = m.omega_z_rad_s if m.omega_z_rad_s is not None else m.omega_z * w1
        truth = float(trace.truth_rad_s(_arr(m.t))[0]) if trace.truths else float("nan")
        err = 100.0 * (est - truth) / abs(truth) if truth else float("nan")
        warn = ",".join(w.code for w in m.warnings) or "-"
        s2 = f"{m.sigma2_est:.2e}" if m.sigma2_est is not None else "-"
        return (f"{self.sc.phase_at(m.t):<8} truth {truth:7.4f}  est {est:7.4f} "
                f"± {m.omega_z_std * w1:.1e} rad/s  err {err:+6.2f}%  σ2 {s2}  warn {warn}")

    def update(self, trace: Trace) -> None:
        """Redraw (terminal) or print a line when a simulated second has passed."""
        text = self.line(trace)
        t = trace.rates[-1].t if trace.rates else 0.0
        if self.tty:
            frac = min(1.0, t / self.sc.duration_s)
            bar = "#" * round(12 * frac) + "." * (12 - round(12 * frac))
            full = f"[{bar}] {t:5.1f}/{self.sc.duration_s:.1f} s  {text or 'waiting...'}"
            self.stream.write("\r" + full[:self.width].ljust(self.width))
            self.stream.flush()
            self.drawn = True
        elif text and t >= self.next_line_t:
            self.stream.write(f"t={t:6.2f} s  {text}\n")
            self.stream.flush()
            self.next_line_t = t + 1.0

    def close(self) -> None:
        """End the live line."""
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()


def _arr(x: float) -> Any:
    import numpy as np

    return np.array([x])


def _receive(fifo: queue.Queue[tuple[RawSample, int]]) -> Callable[[zenoh.Sample], None]:
    def on_sample(sample: zenoh.Sample) -> None:
        fifo.put((sample_from_zenoh(sample), time.time_ns()))
    return on_sample


def _drain(fifo: queue.Queue[tuple[RawSample, int]], traces: dict[str, Trace],
           writer: RecordingWriter) -> int:
    """Record what arrived and add each rate/truth message to its gyro's trace."""
    n = 0
    while True:
        try:
            raw, t_ns = fifo.get_nowait()
        except queue.Empty:
            return n
        writer.write(raw, t_ns)
        n += 1
        parts = raw.key.split("/")
        trace = traces.get(parts[1]) if len(parts) == 3 else None
        if trace is None:
            continue
        try:
            if rate_output_gyro(raw.key) is not None:
                trace.rates.extend(rates_of(raw.key, raw.payload))
            elif parts[2] == "truth":
                trace.truths.append(TruthMessage.model_validate_json(raw.payload))
        except (ValidationError, ValueError) as err:
            log.warning("undecodable message on %s: %s", raw.key, err)


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join("    " + ln for ln in lines[-n:])


@dataclass(frozen=True)
class _Run:
    """What every section of one :func:`run_demo` shares: inputs, traces and resources.

    ``rec_fh`` and ``keys`` (the temporary key directory) are released by
    :func:`_teardown`.
    """

    sc: DemoScenario
    out: Path
    stream: TextIO
    tty: bool
    device_errors: DeviceErrorDemo | None
    gyros: list[str]
    traces: dict[str, Trace]
    fifo: queue.Queue[tuple[RawSample, int]]
    children: _Children
    rec_fh: IO[bytes]
    writer: RecordingWriter
    demo_keys: list[str]
    keys: Path

    @property
    def trace(self) -> Trace:
        """The trace of the scenario's gyro ``g1``."""
        return self.traces["g1"]


@dataclass
class _Clock:
    """Wall-clock state of one demo run.

    ``ready_s`` stays None until the simulator's first truth message; that message starts
    the scenario's clock and moves ``deadline`` (a :func:`time.monotonic` value) from the
    start timeout to the scenario's end plus :data:`START_ALLOWANCE_S`.
    """

    t0: float
    deadline: float
    ready_s: float | None = None

    @property
    def started(self) -> bool:
        """Whether the scenario's clock has started."""
        return self.ready_s is not None


def output_name(name: str, complete: bool) -> str:
    """The file name a run writes ``name`` (``demo.mcap``, ``summary.json``…) under:
    itself for a completed run, else with ``.partial`` before its suffix."""
    if complete:
        return name
    stem, dot, suffix = name.rpartition(".")
    return f"{stem}.partial{dot}{suffix}"


def _prepare(sc: DemoScenario, out: Path, stream: TextIO, tty: bool | None,
             device_errors: DeviceErrorDemo | None) -> _Run:
    """Open the recording in ``out`` (created by :func:`_exclusive`) and write a signing
    key per gyro.

    Returns the shared :class:`_Run`; its recording file and key directory are left open
    for :func:`_teardown`.
    """
    tty = stream.isatty() if tty is None else tty
    gyros = ["g1"] + ([PILOT_GYRO, NOMINAL_GYRO] if device_errors is not None else [])
    traces = {gid: Trace() for gid in gyros}
    fifo: queue.Queue[tuple[RawSample, int]] = queue.Queue()
    children = _Children()
    rec_fh = (out / output_name("demo.mcap", complete=False)).open("wb")
    writer = RecordingWriter(rec_fh)
    demo_keys = [key(gid) for gid in gyros for key in (rates_key, truth_key, status_key)]
    writer.start(software_metadata(" ".join(demo_keys)))
    keys = Path(tempfile.mkdtemp(prefix="gyro-demo-keys-"))
    for gid in gyros:
        write_key(keys, gid)
    return _Run(sc=sc, out=out, stream=stream, tty=tty, device_errors=device_errors,
                gyros=gyros, traces=traces, fifo=fifo, children=children, rec_fh=rec_fh,
                writer=writer, demo_keys=demo_keys, keys=keys)


def _announce(run: _Run, endpoint: str) -> None:
    """Print the demo's banner, then warm up the kernels and say if the nodes compile."""
    sc, stream = run.sc, run.stream
    extra = ("; device errors: g2 with a pilot tone, g3 without, through a "
             "temperature ramp" if run.device_errors is not None else "")
    stream.write(f"gyro-ident demo: {sc.params} at ω1 = {sc.omega1_rad_s:.1f} rad/s, "
                 f"{sc.duration_s:.1f} s scenario (constant, step, σ2 drift){extra}; "
                 f"private Zenoh peer {endpoint}, signed chunks (a key per gyro in "
                 f"{run.keys}, deleted at the end)\n")
    stream.flush()
    notice = compile_notice(warm_up_kernels())
    if notice is not None:
        stream.write(f"gyro-ident demo: the nodes are {notice}; the scenario starts "
                     "when they are ready\n")
        stream.flush()


def _start_nodes(run: _Run, node_opts: list[str]) -> dict[str, subprocess.Popen[bytes]]:
    """Start the estimator, then every simulator, each with ``node_opts``.

    Returns the simulators by name (the estimator is ``run.children.procs
    ["gyro-estimator"]``).
    """
    sc, out, device_errors, children = run.sc, run.out, run.device_errors, run.children
    est_args = sc.estimator_args()
    if device_errors is not None:  # every device from its simulator's params
        est_args = [a for gid in run.gyros for a in ("--gyro-id", gid)] + [
            "--sigma2-tol", repr(sc.sigma2_tol)]
    children.start("gyro-estimator",
                   command("gyro-estimator", "gyro_ident.cli.estimator")
                   + est_args + node_opts, out / "gyro-estimator.log")
    sims = {"gyro-sim": children.start(
        "gyro-sim", command("gyro-sim", "sim_node.cli") + sc.sim_args()
        + ["--wait-subscriber", f"{START_TIMEOUT_S:g}"] + node_opts, out / "gyro-sim.log")}
    if device_errors is not None:
        prm_file = device_errors.write_params(sc, out / "device-errors-params.json")
        for seed, gid in enumerate((PILOT_GYRO, NOMINAL_GYRO), start=2):
            sims[f"gyro-sim-{gid}"] = children.start(
                f"gyro-sim-{gid}", command("gyro-sim", "sim_node.cli")
                + device_errors.sim_args(sc, gid, prm_file, gid == PILOT_GYRO, seed)
                + ["--wait-subscriber", f"{START_TIMEOUT_S:g}"] + node_opts,
                out / f"gyro-sim-{gid}.log")
    return sims


def _watch(run: _Run, clock: _Clock, sims: dict[str, subprocess.Popen[bytes]],
           live: _Live) -> str | None:
    """Record and show the messages until every simulator has exited.

    Starts ``clock`` at the first truth message. Returns the problem that ended the run
    early (deadline passed, estimator exited) or made it fail (a simulator's non-zero
    exit status), else None.
    """
    sc, trace = run.sc, run.trace
    problem: str | None = None
    while any(p.poll() is None for p in sims.values()):
        if not clock.started and trace.truths:  # the scenario's clock starts
            clock.ready_s = time.monotonic() - clock.t0
            clock.deadline = time.monotonic() + sc.duration_s + START_ALLOWANCE_S
            log.info("nodes ready after %.1f s", clock.ready_s)
        if time.monotonic() > clock.deadline:
            problem = (f"the scenario did not finish within "
                       f"{sc.duration_s + START_ALLOWANCE_S:.0f} s of its start"
                       if clock.started else f"the nodes did not start within "
                       f"{START_TIMEOUT_S:.0f} s")
            break
        est = run.children.procs["gyro-estimator"]
        if est.poll() is not None:
            problem = f"gyro-estimator exited early with status {est.returncode}"
            break
        time.sleep(0.25)
        _drain(run.fifo, run.traces, run.writer)
        run.writer.maybe_flush()
        live.update(trace)
    for name, proc in sims.items():
        if problem is None and proc.returncode not in (0, None):
            problem = f"{name} exited with status {proc.returncode}"
    return problem


def _drain_last(run: _Run, deadline: float) -> None:
    """Record the last chunks: drain until 0.6 s pass without a message, at most until
    5 s after ``deadline``."""
    quiet_since = time.monotonic()
    while time.monotonic() - quiet_since < 0.6 and time.monotonic() < deadline + 5:
        time.sleep(0.1)
        if _drain(run.fifo, run.traces, run.writer):
            quiet_since = time.monotonic()


def _teardown(run: _Run, live: _Live | None, session: zenoh.Session | None) -> None:
    """End the live line, stop the nodes, close the session and the recording (after a
    last drain), and delete the key directory."""
    if live is not None:
        live.close()
    run.children.stop_all()
    if session is not None:
        session.close()
    _drain(run.fifo, run.traces, run.writer)
    run.writer.finish()
    run.rec_fh.close()
    shutil.rmtree(run.keys, ignore_errors=True)


def _report_problem(run: _Run, problem: str, code: int) -> int:
    """Print ``problem`` and, unless interrupted (``code`` 130), each node's last log
    lines; returns ``code``, or 1 when it is 0."""
    run.stream.write(f"gyro-ident demo: {problem}\n")
    for name in list(run.children.procs):
        tail = _tail(run.out / f"{name}.log")
        if tail and code != 130:
            run.stream.write(f"  last lines of {run.out / (name + '.log')}:\n{tail}\n")
    return code or 1


def _write_results(run: _Run, clock: _Clock, problem: str | None, code: int) -> DemoResult:
    """Write the plots and ``summary.json``, print the tables; returns the result with
    ``code`` and the summary."""
    sc, out, stream, trace, device_errors = (run.sc, run.out, run.stream, run.trace,
                                             run.device_errors)
    ready_s = clock.ready_s
    stats = phase_summary(sc, trace)

    def name(base: str) -> Path:
        return out / output_name(base, complete=problem is None)

    png = plot_demo(sc, trace, name("demo.png"))
    summary = {
        "scenario": sc.model_dump(mode="json"),
        "omega1_rad_s": sc.omega1_rad_s,
        "estimates": len(trace.rates),
        "truth_messages": len(trace.truths),
        "completed": problem is None,
        "wall_s": time.monotonic() - clock.t0,
        "startup_s": ready_s,
        "phases": [s.as_dict() for s in stats],
    }
    pngs = [png]
    dev: dict[str, Any] | None = None
    if device_errors is not None:
        dev = device_summary(sc, device_errors, run.traces)
        summary["device_errors"] = dev
        pngs.append(plot_device_errors(sc, device_errors, run.traces,
                                       name("device-errors.png")))
    name("summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    stream.write("\n" + format_phase_table(stats) + "\n")
    if dev is not None:
        stream.write("\n" + format_device_summary(dev) + "\n")
    rec = name("demo.mcap")
    stream.write(f"\nwrote {', '.join(str(p) for p in pngs)}, {name('summary.json')} and "
                 f"{rec} ({len(trace.rates)} estimates in "
                 f"{summary['wall_s']:.1f} s, {ready_s or 0.0:.1f} s of it starting the "
                 f"nodes); see also: gyro-ident report {shlex.quote(str(rec))}\n")
    stream.flush()
    return DemoResult(code, trace, summary)


#: The lock file a running demo holds in its output directory (:func:`_exclusive`).
LOCK_NAME = ".demo.lock"


@contextlib.contextmanager
def _exclusive(out: Path) -> Iterator[None]:
    """Hold ``out``/:data:`LOCK_NAME` (``flock``, released with the process however it
    ends) while the demo writes in ``out``: a second demo there is refused
    (:class:`~gyro_ident.errors.UsageError`) instead of renaming files under the first."""
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"--out {out}: another gyro-ident demo is writing there; let "
                             "it finish or give another --out") from None
        yield
    finally:
        os.close(fd)


def run_demo(sc: DemoScenario, out: Path, *, stream: TextIO | None = None,
             tty: bool | None = None, device_errors: DeviceErrorDemo | None = None
             ) -> DemoResult:
    """Run the scenario live; write the PNG, summary and recording into ``out``.

    With ``device_errors`` the device-error gyros run beside it (module docstring).
    Returns a :class:`DemoResult` whose ``code`` is 0 on success, 1 when the estimator
    produced no estimate (or a node failed, or the deadline passed), 130 on Ctrl-C.

    Raises
    ------
    UsageError
        Another demo is writing in ``out``.
    """
    with _exclusive(out):
        return _run_demo(_prepare(sc, out, stream or sys.stdout, tty, device_errors))


def _run_demo(run: _Run) -> DemoResult:
    """The demo of :func:`run_demo` once ``run`` is prepared."""
    sc = run.sc
    t0 = time.monotonic()
    clock = _Clock(t0=t0, deadline=t0 + START_TIMEOUT_S)
    session: zenoh.Session | None = None
    live: _Live | None = None
    code = 0
    problem: str | None = None
    try:
        with signals_as_interrupt():
            session, endpoint = open_private_session()
            for key_expr in run.demo_keys:
                session.declare_subscriber(key_expr, _receive(run.fifo))
            node_opts = ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0",
                         "--keys", str(run.keys)]
            _announce(run, endpoint)
            sims = _start_nodes(run, node_opts)
            live = _Live(sc, run.stream, run.tty)
            problem = _watch(run, clock, sims, live)
            _drain_last(run, clock.deadline)
            live.update(run.trace)
    except KeyboardInterrupt:
        problem, code = "interrupted", 130
    finally:
        _teardown(run, live, session)
    if problem is None and run.trace.rates:  # complete: the recording takes its name
        os.replace(run.out / output_name("demo.mcap", complete=False), run.out / "demo.mcap")
    if problem is not None:
        code = _report_problem(run, problem, code)
    if not run.trace.rates:
        run.stream.write("gyro-ident demo: the estimator produced no estimate\n")
        return DemoResult(code or 1, run.trace)
    return _write_results(run, clock, problem, code)
