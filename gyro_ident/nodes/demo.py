"""``gyro-ident demo``: simulator and estimator as real subprocesses on a private port.

The demo process opens its own Zenoh peer listening on a free loopback port
(``tcp/127.0.0.1:<free>``, so it never meets a user's running nodes on the default
rendezvous 7447), then starts ``gyro-estimator`` and ``gyro-sim`` (our own console
scripts, or ``python -m`` of their modules when the scripts are not beside the
interpreter) connecting to it. It subscribes to ``gyro/g1/rate``, ``gyro/g1/truth`` and
``gyro/g1/status``, shows the live estimate, and when the simulator has finished the
scenario (:mod:`gyro_ident.offline.scenario`) stops the estimator and writes into the
output directory:

* ``demo.png``: estimate vs truth, its error with the ±3 std band, a lane of warnings
  per code, and σ2;
* ``summary.json``: the phase table and counts;
* ``demo.mcap``: the rate/truth/status messages (:mod:`gyro_ident.offline.recording` layout),
  for ``gyro-ident report``;
* ``gyro-sim.log``, ``gyro-estimator.log``: the subprocesses' output.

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
import json
import logging
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TextIO

import zenoh
from pydantic import ValidationError

from gyro_ident.errors import GyroIdentError
from gyro_ident.estimator.warmup import warm_up_kernels
from gyro_ident.kernel_cache import compile_notice
from gyro_ident.nodes.recorder import sample_from_zenoh, software_metadata
from gyro_ident.nodes.session import add_zenoh_args, open_session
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
from gyro_ident.protocol.keys import rate_key, status_key, truth_key
from gyro_ident.protocol.messages import RateMessage, TruthMessage

__all__ = ["DemoResult", "run_demo"]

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


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bound and released: taken again at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


@contextmanager
def _signals_as_interrupt() -> Iterator[None]:
    """SIGTERM and SIGINT raise KeyboardInterrupt in the main thread (the cleanup of
    Ctrl-C). SIGINT explicitly: a process started from a non-interactive shell's
    background job inherits SIGINT ignored, and Python then leaves it ignored, so
    ``kill -INT`` (or a test's Ctrl-C) did nothing and the scenario ran to its end."""
    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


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
            if parts[2] == "rate":
                trace.rates.append(RateMessage.model_validate_json(raw.payload))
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


def run_demo(sc: DemoScenario, out: Path, *, stream: TextIO | None = None,
             tty: bool | None = None, device_errors: DeviceErrorDemo | None = None
             ) -> DemoResult:
    """Run the scenario live; write the PNG, summary and recording into ``out``.

    With ``device_errors`` the device-error gyros run beside it (module docstring).
    Returns a :class:`DemoResult` whose ``code`` is 0 on success, 1 when the estimator
    produced no estimate (or a node failed, or the deadline passed), 130 on Ctrl-C.
    """
    stream = stream or sys.stdout
    tty = stream.isatty() if tty is None else tty
    out.mkdir(parents=True, exist_ok=True)
    gyros = ["g1"] + ([PILOT_GYRO, NOMINAL_GYRO] if device_errors is not None else [])
    traces = {gid: Trace() for gid in gyros}
    trace = traces["g1"]
    fifo: queue.Queue[tuple[RawSample, int]] = queue.Queue()
    children = _Children()
    session: zenoh.Session | None = None
    live: _Live | None = None
    rec_fh = (out / "demo.mcap").open("wb")
    writer = RecordingWriter(rec_fh)
    demo_keys = [key(gid) for gid in gyros for key in (rate_key, truth_key, status_key)]
    writer.start(software_metadata(" ".join(demo_keys)))
    code = 0
    problem: str | None = None
    keys = Path(tempfile.mkdtemp(prefix="gyro-demo-keys-"))
    for gid in gyros:
        write_key(keys, gid)
    signed = ["--keys", str(keys)]
    t0 = time.monotonic()
    deadline = t0 + START_TIMEOUT_S
    started = False
    ready_s: float | None = None
    try:
        with _signals_as_interrupt():
            session, endpoint = open_private_session()
            for key_expr in demo_keys:
                session.declare_subscriber(key_expr, _receive(fifo))
            node_opts = ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0", *signed]
            extra = ("; device errors: g2 with a pilot tone, g3 without, through a "
                     "temperature ramp" if device_errors is not None else "")
            stream.write(f"gyro-ident demo: {sc.params} at ω1 = {sc.omega1_rad_s:.1f} rad/s, "
                         f"{sc.duration_s:.1f} s scenario (constant, step, σ2 drift){extra}; "
                         f"private Zenoh peer {endpoint}, signed chunks (a key per gyro in "
                         f"{keys}, deleted at the end)\n")
            stream.flush()
            notice = compile_notice(warm_up_kernels())
            if notice is not None:
                stream.write(f"gyro-ident demo: the nodes are {notice}; the scenario starts "
                             "when they are ready\n")
                stream.flush()
            est_args = sc.estimator_args()
            if device_errors is not None:  # every device from its simulator's params
                est_args = [a for gid in gyros for a in ("--gyro-id", gid)] + [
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
            live = _Live(sc, stream, tty)
            while any(p.poll() is None for p in sims.values()):
                if not started and trace.truths:  # the scenario's clock starts
                    started = True
                    ready_s = time.monotonic() - t0
                    deadline = time.monotonic() + sc.duration_s + START_ALLOWANCE_S
                    log.info("nodes ready after %.1f s", ready_s)
                if time.monotonic() > deadline:
                    problem = (f"the scenario did not finish within "
                               f"{sc.duration_s + START_ALLOWANCE_S:.0f} s of its start"
                               if started else f"the nodes did not start within "
                               f"{START_TIMEOUT_S:.0f} s")
                    break
                est = children.procs["gyro-estimator"]
                if est.poll() is not None:
                    problem = f"gyro-estimator exited early with status {est.returncode}"
                    break
                time.sleep(0.25)
                _drain(fifo, traces, writer)
                writer.maybe_flush()
                live.update(trace)
            for name, proc in sims.items():
                if problem is None and proc.returncode not in (0, None):
                    problem = f"{name} exited with status {proc.returncode}"
            # the last chunks: wait until the estimates stop coming (bounded)
            quiet_since = time.monotonic()
            while time.monotonic() - quiet_since < 0.6 and time.monotonic() < deadline + 5:
                time.sleep(0.1)
                if _drain(fifo, traces, writer):
                    quiet_since = time.monotonic()
            live.update(trace)
    except KeyboardInterrupt:
        problem, code = "interrupted", 130
    finally:
        if live is not None:
            live.close()
        children.stop_all()
        if session is not None:
            session.close()
        _drain(fifo, traces, writer)
        writer.finish()
        rec_fh.close()
        shutil.rmtree(keys, ignore_errors=True)
    if problem is not None:
        stream.write(f"gyro-ident demo: {problem}\n")
        for name in list(children.procs):
            tail = _tail(out / f"{name}.log")
            if tail and code != 130:
                stream.write(f"  last lines of {out / (name + '.log')}:\n{tail}\n")
        code = code or 1
    if not trace.rates:
        stream.write("gyro-ident demo: the estimator produced no estimate\n")
        return DemoResult(code or 1, trace)
    stats = phase_summary(sc, trace)
    png = plot_demo(sc, trace, out / "demo.png")
    summary = {
        "scenario": sc.model_dump(mode="json"),
        "omega1_rad_s": sc.omega1_rad_s,
        "estimates": len(trace.rates),
        "truth_messages": len(trace.truths),
        "completed": problem is None,
        "wall_s": time.monotonic() - t0,
        "startup_s": ready_s,
        "phases": [s.as_dict() for s in stats],
    }
    pngs = [png]
    dev: dict[str, Any] | None = None
    if device_errors is not None:
        dev = device_summary(sc, device_errors, traces)
        summary["device_errors"] = dev
        pngs.append(plot_device_errors(sc, device_errors, traces, out / "device-errors.png"))
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    stream.write("\n" + format_phase_table(stats) + "\n")
    if dev is not None:
        stream.write("\n" + format_device_summary(dev) + "\n")
    stream.write(f"\nwrote {', '.join(str(p) for p in pngs)}, {out / 'summary.json'} and "
                 f"{out / 'demo.mcap'} ({len(trace.rates)} estimates in "
                 f"{summary['wall_s']:.1f} s, {ready_s or 0.0:.1f} s of it starting the "
                 "nodes); see also: gyro-ident report "
                 f"{out / 'demo.mcap'}\n")
    stream.flush()
    return DemoResult(code, trace, summary)
