"""``gyro-sim`` as a real subprocess against an in-test Zenoh subscriber on 127.0.0.1."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from gyro_ident.params import preset
from gyro_ident.protocol.messages import ParamsMessage, SimStatus, TruthMessage
from gyro_ident.protocol.wire import SignalChunk, decode_signals
from gyro_ident.sim.noise import NoiseConfig
from gyro_ident.sim.simulation import GyroSimulation, SimConfig
from sim_node import cli as sim_cli
from sim_node.cli import parse_duration, parse_fs
from tests.router_process import holds, session_for, wait_for

GYRO_SIM = str(Path(sys.executable).parent / "gyro-sim")




@dataclass
class Listener:
    """A Zenoh peer listening on a loopback port, recording everything under gyro/**."""

    endpoint: str
    session: zenoh.Session
    signals: list[SignalChunk] = field(default_factory=list)
    truth: list[TruthMessage] = field(default_factory=list)
    status: list[SimStatus] = field(default_factory=list)
    other: list[str] = field(default_factory=list)
    alive: list[tuple[str, bool]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    #: congestion control of every sample received, by key leaf (signals, truth, status)
    congestion: dict[str, set[str]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        cc = "BLOCK" if sample.congestion_control == zenoh.CongestionControl.BLOCK else "DROP"
        payload = sample.payload.to_bytes()
        att = None if sample.attachment is None else sample.attachment.to_bytes()
        with self.lock:
            self.congestion.setdefault(key.rsplit("/", 1)[-1], set()).add(cc)
            try:
                if key.endswith("/signals"):
                    self.signals.append(decode_signals(payload, att, key=key))
                elif key.endswith("/truth"):
                    self.truth.append(TruthMessage.model_validate_json(payload))
                elif key.startswith("gyro/sim/") and key.endswith("/status"):
                    self.status.append(SimStatus.model_validate_json(payload))
                else:
                    self.other.append(key)
            except Exception as err:  # recorded, asserted empty by the tests
                self.errors.append(f"{key}: {err}")

    def on_alive(self, sample: Any) -> None:
        with self.lock:
            self.alive.append((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def count(self) -> int:
        with self.lock:
            return len(self.signals) + len(self.truth) + len(self.status) + len(self.other)


@pytest.fixture
def listener(zenoh_session: Callable[..., zenoh.Session],
             loopback_endpoint: str) -> Iterator[Listener]:
    session = zenoh_session("--listen", loopback_endpoint)  # closed by the fixture
    lst = Listener(loopback_endpoint, session)
    subs = [session.declare_subscriber("gyro/**", lst.on_sample),
            session.liveliness().declare_subscriber("gyro/*/alive", lst.on_alive,
                                                    history=True)]
    yield lst
    for s in subs:
        s.undeclare()


def run_sim(listener: Listener, *argv: str,
            timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([GYRO_SIM, "--connect", listener.endpoint, *argv],
                          capture_output=True, text=True, timeout=timeout)


def direct(config: SimConfig, gyro_id: str, total: int, chunk: int) -> list[Any]:
    sim = GyroSimulation(config, gyro_id)
    out, done = [], 0
    while done < total:
        out.append(sim.next_chunk(min(chunk, total - done)))
        done += out[-1].n
    return out


def test_two_process_stream_equals_in_process_simulation(listener: Listener) -> None:
    chunk, seed = 256, 7
    res = run_sim(listener, "--params", "SET5", "--count", "2", "--duration", "1500tau",
                  "--threads", "2",
                  "--fs", "20x", "--chunk", str(chunk), "--seed", str(seed),
                  "--sense-noise", "1e-6", "--as-fast-as-possible", "--wait-subscriber", "10",
                  "--node-name", "simtest")
    assert res.returncode == 0, res.stderr
    config = SimConfig(params=preset("SET5"), engine="full", samples_per_period=20.0,
                       noise=NoiseConfig(sense_noise_density=1e-6), seed=seed,
                       dtype="float32")
    total = int(np.ceil(1500.0 / config.dt - 1e-9))
    n_chunks = -(-total // chunk)
    assert wait_for(lambda: any(s.state == "finished" for s in listener.status), 10.0)
    assert wait_for(lambda: len(listener.signals) == 2 * n_chunks and
                      len(listener.truth) == 2 * n_chunks, 5)
    assert not listener.errors and not listener.other
    # as fast as possible the consumers set the pace: nothing may be dropped
    assert listener.congestion == {"signals": {"BLOCK"}, "truth": {"BLOCK"},
                                   "status": {"BLOCK"}}
    for gid in ("g1", "g2"):
        got = [c for c in listener.signals if c.gyro_id == gid]
        assert [c.seq for c in got] == list(range(n_chunks))  # in order, no gaps
        ref = direct(config, gid, total, chunk)
        for c, r in zip(got, ref, strict=True):
            assert (c.time_unit, c.dtype, c.omega1_rad_s, c.p) == ("tau", "float32", None, 1.0)
            assert c.dt == config.dt and c.t0 == r.t0 and c.count == r.n
            assert c.publish_time_unix_s is not None
            np.testing.assert_array_equal(c.drive, r.drive)
            np.testing.assert_array_equal(c.sense, r.sense)
        truth = [t for t in listener.truth if t.gyro_id == gid]
        assert [t.seq for t in truth] == list(range(n_chunks))
        assert all(t.omega_z == 0.0008 and t.sigma2 == 0.0 and t.time_unit == "tau"
                   for t in truth)
    g1 = [c for c in listener.signals if c.gyro_id == "g1"]
    g2 = [c for c in listener.signals if c.gyro_id == "g2"]
    assert not np.array_equal(g1[0].sense, g2[0].sense)  # independent noise per gyro id
    final = [s for s in listener.status if s.state == "finished"][-1]
    assert final.node == "simtest" and final.chunks_published == 2 * n_chunks
    assert final.samples_published == 2 * total and final.gyro_ids == ["g1", "g2"]
    # tokens were there while running and are gone now
    assert wait_for(lambda: {("gyro/g1/alive", False), ("gyro/g2/alive", False)}
                      <= set(listener.alive), 5)
    assert ("gyro/g1/alive", True) in listener.alive


def _chunks_through_a_stall(endpoint: str, linger: str) -> tuple[int, int]:
    """(chunks the as-fast-as-possible simulator published, chunks received) by a
    subscriber whose callback holds Zenoh's receive path for 8 s on the first chunk."""
    count, held = [0], threading.Event()

    def on_chunk(_s: zenoh.Sample) -> None:
        if not held.is_set():
            held.set()
            threading.Event().wait(8.0)  # the stall: the receive thread is held
        count[0] += 1

    with session_for("--listen", endpoint) as session:
        sub = session.declare_subscriber("gyro/g1/signals", on_chunk)
        proc = subprocess.Popen([GYRO_SIM, "--connect", endpoint, "--params", "SET5",
                                 "--duration", "10000tau", "--chunk", "16", "--fs", "20x",
                                 "--as-fast-as-possible", "--wait-subscriber", "30",
                                 "--linger", linger],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        total = int(np.ceil(10000.0 / (2 * np.pi / 20) - 1e-9))
        n_chunks = -(-total // 16)
        try:
            wait_for(lambda: count[0] >= n_chunks or proc.poll() is not None, 60.0)
            wait_for(lambda: count[0] >= n_chunks, 30.0)  # after an exit: what still comes
        finally:
            proc.send_signal(signal.SIGTERM)  # ends the linger
            _, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        sub.undeclare()
    return n_chunks, count[0]


def test_a_finished_run_lingers_until_a_stalled_consumer_has_every_chunk(
        loopback_endpoint: str) -> None:
    """The session stays open after the last chunk, so chunks queued for a slow consumer
    still arrive (closing at once leaves them in the simulator's queues)."""
    published, received = _chunks_through_a_stall(loopback_endpoint, "60")
    assert received == published


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_signal_mid_stream_is_clean(listener: Listener, signum: int) -> None:
    proc = subprocess.Popen(
        [GYRO_SIM, "--connect", listener.endpoint, "--params", "SET1", "--fs", "20x",
         "--chunk", "500", "--realtime", "--gyro-id", "unit-7", "--node-name", "rt",
         "--drive-noise", "1e-8", "--status-period", "0.2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: len(listener.signals) >= 3, 20)
        assert ("gyro/unit-7/alive", True) in listener.alive
        replies = list(listener.session.get("gyro/unit-7/params", timeout=5))
        assert len(replies) == 1 and replies[0].ok is not None
        msg = ParamsMessage.model_validate_json(replies[0].ok.payload.to_bytes())
        assert msg.params == preset("SET1") and msg.engine == "full" and msg.realtime
        assert msg.time_unit == "s" and msg.chunk == 500
        assert msg.samples_per_period == pytest.approx(20.0, rel=1e-12)
        assert msg.noise["drive_noise_density"] == 1e-8
        # realtime: about 1 chunk per 500·dt seconds of wall time, not as fast as possible
        t_before, wall_before = listener.signals[-1].t0, time.monotonic()
        assert wait_for(lambda: listener.signals[-1].t0 - t_before >= 0.5, 20)
        advanced = listener.signals[-1].t0 - t_before
        assert advanced <= time.monotonic() - wall_before + 0.1
        # in real time a sensor does not wait for a consumer: a slow link drops
        with listener.lock:
            assert listener.congestion["signals"] == {"DROP"}
            assert listener.congestion["truth"] == {"DROP"}
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert wait_for(lambda: any(s.state == "stopped" for s in listener.status), 5)
    assert wait_for(lambda: ("gyro/unit-7/alive", False) in listener.alive, 5)
    final = [s for s in listener.status if s.state == "stopped"][-1]
    seqs = [c.seq for c in listener.signals]
    assert seqs == list(range(len(seqs)))
    assert final.last_seq == seqs[-1] and final.chunks_published == len(seqs)
    assert all(c.count == 500 for c in listener.signals)  # the last chunk went out whole
    c = listener.signals[-1]
    assert c.time_unit == "s" and c.omega1_rad_s == preset("SET1").omega1_rad_s
    assert not listener.errors


BAD = [
    ("--params", "NOSUCHSET"),
    ("--duration", "-3"),
    ("--fs", "48000"),                      # Hz without omega1 (SET5)
    ("--gyro-id", "a/b"),
    ("--count", "0"),
    ("--realtime",),                         # SET5 has no omega1
    ("--connect", "not-an-endpoint"),
    ("--engine", "rk4"),                     # argparse
    ("--chunk", "0"),
    ("--omega-z", "bogus:1"),                # rejected by the profile parser
    ("--drive-noise", "-1"),                 # rejected by NoiseConfig
    ("--chunk", str(2**20 + 1)),             # above the estimator's decoder limit
    ("--omega1", "nan"),                     # NaN options never pass
    ("--status-period", "nan"),
    ("--wait-subscriber", "nan"),
    ("--linger", "nan"),
    ("--linger", "-1"),
    ("--sense-noise", "nan"),
    ("--node-name", "estimator"),            # a reserved key chunk
]


@pytest.mark.parametrize("bad", BAD, ids=lambda b: " ".join(b))
def test_bad_options_exit_2_and_publish_nothing(
    listener: Listener, bad: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """In-process ``main`` (the same code path as the console script, see below)."""
    common = ["--duration", "100tau", "--as-fast-as-possible"]
    argv = ["--connect", listener.endpoint, *(common if bad[0] != "--realtime" else []), *bad]
    try:
        code = sim_cli.main(argv)
    except SystemExit as exc:  # argparse
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, (bad, out, err)
    assert err.strip().splitlines()[-1].startswith("gyro-sim: error: "), (bad, err)
    assert out == ""
    assert holds(lambda: listener.count() == 0 and listener.alive == [], 0.1)


def test_bad_options_console_script_exit_2(listener: Listener) -> None:
    procs = [subprocess.Popen([GYRO_SIM, "--connect", listener.endpoint, *bad],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for bad in (("--engine", "rk4"), ("--omega-z", "bogus:1"))]
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2 and "gyro-sim: error: " in err and out == ""
    assert holds(lambda: listener.count() == 0 and listener.alive == [], 0.3)


def test_warm_up_compiles_and_exits_without_publishing(listener: Listener) -> None:
    """``gyro-sim --warm-up`` and ``python -m sim_node.warmup`` (several configurations
    in one process): one JSON line, exit 0, nothing on the network; bad input exits 2."""
    one = subprocess.run([GYRO_SIM, "--connect", listener.endpoint, "--params", "SET5",
                          "--duration", "100tau", "--warm-up"],
                         capture_output=True, text=True, timeout=600)
    assert one.returncode == 0, one.stderr
    got = json.loads(one.stdout.strip().splitlines()[-1])
    assert isinstance(got["compiled"], int) and got["seconds"] >= 0.0
    many = subprocess.run([sys.executable, "-m", "sim_node.warmup"], text=True,
                          input=json.dumps([["--params", "SET5"], ["--params", "SET1",
                                                                   "--engine", "msm"]]),
                          capture_output=True, timeout=600)
    assert many.returncode == 0, many.stderr
    assert isinstance(json.loads(many.stdout.strip().splitlines()[-1])["compiled"], int)
    for bad in ("[1, 2]", json.dumps([["--engine", "rk4"]])):
        res = subprocess.run([sys.executable, "-m", "sim_node.warmup"], input=bad,
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 2 and res.stdout == ""
        assert "error: " in res.stderr.strip().splitlines()[-1]
    assert holds(lambda: listener.count() == 0 and listener.alive == [], 0.3)


def test_bad_option_messages_name_the_problem(capsys: pytest.CaptureFixture[str]) -> None:
    assert sim_cli.main(["--fs", "48000"]) == 2
    err = capsys.readouterr().err
    assert "--fs" in err and "omega1" in err
    assert sim_cli.main(["--params", "NOSUCHSET"]) == 2
    assert "NOSUCHSET" in capsys.readouterr().err


def test_plan_physical_units_closed_form() -> None:
    """dt = 1/fs, total = duration·fs, τ step = ω1/fs: by hand, before any Zenoh call."""
    args = sim_cli.build_parser().parse_args(
        ["--params", "SET5", "--omega1", "10000", "--fs", "50kHz", "--duration", "0.01s",
         "--chunk", "64", "--gyro-id", "a", "--gyro-id", "b"])
    plan = sim_cli.build_plan(args)
    st = plan.settings
    assert st.dt_s == pytest.approx(2e-5, rel=1e-14) and st.total_samples == 500
    assert st.realtime and st.p == 1.0 and st.omega1_rad_s == 10000.0
    msg = plan.params_messages["b"]
    assert msg.time_unit == "s" and msg.fs_hz == pytest.approx(5e4, rel=1e-12)
    assert msg.samples_per_period == pytest.approx(5e4 * 2 * np.pi / 1e4, rel=1e-12)
    assert msg.params == preset("SET5").replace(omega1_rad_s=10000.0)
    chunk = plan.simulations["a"].next_chunk(3)
    assert chunk.time_unit == "s" and chunk.dt == pytest.approx(2e-5, rel=1e-14)
    args = sim_cli.build_parser().parse_args(["--params", "SET5", "--duration", "100tau",
                                              "--samples-per-period", "25"])
    st = sim_cli.build_plan(args).settings
    assert st.dt_s is None and not st.realtime
    assert st.total_samples == int(np.ceil(100 / (2 * np.pi / 25)))


def test_option_parsers() -> None:
    assert parse_duration("2s", 1e4) == (2.0, "s")
    assert parse_duration("20000tau", None) == (20000.0, "tau")
    assert parse_duration("1.5", None) == (1.5, "tau")
    assert parse_duration("1.5", 1e4) == (1.5, "s")
    assert parse_fs("20x") == (None, 20.0)
    assert parse_fs("48kHz") == (48000.0, None)
    assert parse_fs("1e5") == (1e5, None)
    for bad in ("x", "-2s", "0tau", "3min"):
        with pytest.raises(ValueError):
            parse_duration(bad, 1e4)
    with pytest.raises(ValueError):
        parse_duration("2s", None)
    for bad in ("0x", "fast", "-1"):
        with pytest.raises(ValueError):
            parse_fs(bad)


def test_help_lists_shared_zenoh_options() -> None:
    res = subprocess.run([GYRO_SIM, "--help"], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0
    for opt in ("--mode", "--connect", "--listen", "--zenoh-config", "--omega-z", "--fs",
                "--as-fast-as-possible", "--engine", "--sigma2-drift"):
        assert opt in res.stdout
