"""``gyro-estimator`` against ``gyro-sim``: separate real processes over Zenoh on 127.0.0.1.

Ports come from the free-port helper. One estimator process (no ``--params``:
it asks each simulator's ``gyro/<id>/params`` queryable) serves every gyro of the
module; four simulator processes (constant, step, ramp, σ2-detuned) and the test's own
publisher (bad payloads, a gyro without a params source) feed it at the same time.

Device: SET5 (c1 = c2 = 5e-4, the paper's Fig. 13 identification set), engine ``full``
(the equations of motion (10)-(11), the ground truth), started on the steady state of
the slow flow (a10, ψ10, a20, ψ20 from the slow-flow integration of
:func:`tests.fleet_harness.settled`), so a constant rate needs no
settling beyond the O(ε) difference between (10)-(11) and (50)-(56) (a transient of
~1e-6 relative, measured), and a change of rate relaxes with the device's own time
constant 2/c = 4000 τ. Reference values: the simulator's ωz profile (the truth), not
the estimator. 20 samples per drive period, 50-period windows: 1000 samples per window.
"""

from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from gyro_ident.nodes.estimator import decode_rate_attachment
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.keys import rate_key, rates_key
from gyro_ident.protocol.messages import (
    EstimatorNodeStatus,
    EstimatorStatus,
    ParamsMessage,
    RateMessage,
)
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.wire import encode_signals
from gyro_ident.sim.noise import NoiseConfig
from gyro_ident.sim.simulation import SimConfig, simulate
from tests.fleet_harness import settled
from tests.router_process import free_port, holds, session_for, wait_for

BIN = Path(sys.executable).parent
PORT = free_port()
ENDPOINT = f"tcp/127.0.0.1:{PORT}"
WINDOW = 1000  # samples per 50-period window at 20 samples per period (Δτ = 2π/20)
DT = 2.0 * math.pi / 20.0
W0, W1 = 0.0008, 0.0004  # SET5's ωz and the value after the step / ramp
TAU_C = 2.0 / 5e-4  # amplitude relaxation time 2/c of SET5 (c1 = c2 = 5e-4)
SIGMA2_DETUNED = 5e-4  # 5× the default warning tolerance sigma2_tol = 1e-4
#: The pilot tone's device: weakly coupled (ωz ≪ c2; on SET5, where ωz > c2, the pilot's
#: c2 reads 3 % low, docs/device-errors.md), Q = 1000.
PILOT_DEVICE = GyroParams(sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3,
                          c2=1e-3, omega_z=2e-6, j3=1.0)
PILOT_PP = 1.0 + 3e-3  # pilot frequency: 3 c2 above the drive
PILOT_TAU = 80000.0  # 4.8 lock-in blocks of 8 drive-pilot beats (2π·8/(3 c2) τ each)


def n_samples(duration_tau: float) -> int:
    return math.ceil(duration_tau / DT - 1e-9)  # as gyro-sim --duration does



@dataclass
class Sim:
    gyro: str
    params: Path
    duration_tau: float
    profile: str | None = None
    noise: float | None = None
    seed: int = 5
    chunk: int = 1024
    extra: tuple[str, ...] = ()
    proc: subprocess.Popen[str] | None = None

    def argv(self) -> list[str]:
        out = [str(BIN / "gyro-sim"), "--connect", ENDPOINT, "--params", str(self.params),
               "--gyro-id", self.gyro, "--engine", "full", "--fs", "20x",
               "--duration", f"{self.duration_tau}tau", "--as-fast-as-possible",
               "--chunk", str(self.chunk), "--seed", str(self.seed),
               "--wait-subscriber", "30", "--node-name", f"sim-{self.gyro}"]
        if self.profile:
            out += ["--omega-z", self.profile]
        if self.noise:
            out += ["--drive-noise", str(self.noise), "--sense-noise", str(self.noise)]
        return [*out, *self.extra]

    def config(self) -> SimConfig:
        from gyro_ident.params import load_params

        noise = (NoiseConfig(drive_noise_density=self.noise, sense_noise_density=self.noise)
                 if self.noise else NoiseConfig())
        return SimConfig(params=load_params(self.params), engine="full",
                         samples_per_period=20.0, omega_z=self.profile, noise=noise,
                         seed=self.seed, dtype="float32")


@dataclass
class World:
    tmp: Path
    est: subprocess.Popen[str]
    session: zenoh.Session
    sims: dict[str, Sim]
    rates: dict[str, list[tuple[RateMessage, bytes | None]]] = field(default_factory=dict)
    status: dict[str, list[EstimatorStatus]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    subs: list[Any] = field(default_factory=list)
    sent_bad: list[int] = field(default_factory=list)
    node_status: list[EstimatorNodeStatus] = field(default_factory=list)

    def node_faults(self) -> dict[str, int]:
        with self.lock:
            return dict(self.node_status[-1].faults) if self.node_status else {}

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        att = None if sample.attachment is None else sample.attachment.to_bytes()
        with self.lock:
            try:
                gid = key.split("/")[1]
                if key == rates_key(gid):  # one batch per chunk: its rows, in order
                    self.rates.setdefault(gid, []).extend(
                        (r, att) for r in rates_of(key, data))
                elif key == rate_key(gid):  # only with --per-estimate-rate, not given here
                    self.errors.append(f"{key}: a per-estimate rate without the option")
                elif key.startswith("gyro/estimator/") and key.endswith("/status"):
                    self.node_status.append(EstimatorNodeStatus.model_validate_json(data))
                elif key.endswith("/status") and not key.startswith("gyro/sim/"):
                    self.status.setdefault(gid, []).append(
                        EstimatorStatus.model_validate_json(data))
            except Exception as err:  # asserted empty
                self.errors.append(f"{key}: {err}")

    def rate_list(self, gid: str) -> list[RateMessage]:
        with self.lock:
            return [r for r, _ in self.rates.get(gid, [])]

    def last_status(self, gid: str) -> EstimatorStatus | None:
        with self.lock:
            got = self.status.get(gid)
            return got[-1] if got else None

    def stop_estimator(self) -> int:
        if self.est.poll() is None:
            self.est.send_signal(signal.SIGTERM)
        return self.est.wait(timeout=60)


def bad_params_message(prm: GyroParams, gyro: str) -> bytes:
    msg = ParamsMessage(gyro_id=gyro, params=prm, p=prm.p, engine="full", time_unit="tau",
                        dt=DT, samples_per_period=20.0, chunk=WINDOW, dtype="float64",
                        omega_z_profile=f"const:{prm.omega_z}", realtime=False, node="test")
    return msg.model_dump_json().encode()


def good_chunks(prm: GyroParams, n: int, gyro: str = "bad"
                ) -> list[tuple[bytes, bytes | None]]:
    """n in-process chunks ((10)-(11)) of one window each, float64, encoded for the wire."""
    cfg = SimConfig(params=prm, engine="full", samples_per_period=20.0, dtype="float64")
    c = simulate(cfg, gyro, n * WINDOW)
    out = []
    for k in range(n):
        s = slice(k * WINDOW, (k + 1) * WINDOW)
        out.append(encode_signals(gyro_id=gyro, seq=k, t0=k * WINDOW * c.dt, dt=c.dt,
                                  time_unit="tau", drive=c.drive[s], sense=c.sense[s],
                                  p=prm.p, dtype="float64", publish_time_unix_s=time.time()))
    return out


def send_bad_stream(session: zenoh.Session, prm: GyroParams) -> list[int]:
    """Good chunks with every kind of fault between them; returns the good seqs sent."""
    chunks = good_chunks(prm, 11)
    pub = session.declare_publisher("gyro/bad/signals",
                                    congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    assert wait_for(lambda: pub.matching_status.matching, 20)
    sent: list[int] = []

    def good(k: int) -> None:
        pub.put(chunks[k][0], attachment=chunks[k][1])
        sent.append(k)

    for k in range(4):
        good(k)
    p4 = chunks[4][0]
    header_len = struct.unpack_from("<H", p4, 6)[0]
    pub.put(p4[:100])  # truncated
    pub.put(p4[:4] + struct.pack("<H", 99) + p4[6:])  # schema version 99
    pub.put(p4[:header_len] + struct.pack("<d", math.nan) + p4[header_len + 8:])  # NaN
    pub.put(p4 + b"\0" * 8)  # longer than the header announces
    pub.put(b"GYSG")  # 4 bytes: shorter than any header
    good(4)
    pub.put(chunks[4][0])  # duplicate seq 4
    good(6)  # seq 5 missing: a gap
    pub.put(chunks[5][0])  # seq 5 now: out of order
    for k in (7, 8, 9):
        good(k)
    # seq 10 with the sample interval halved: a rate change
    payload10 = bytearray(chunks[10][0])
    struct.pack_into("<d", payload10, 32, DT / 2)
    pub.put(bytes(payload10))
    pub.undeclare()
    return sent


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory,
          settled_set5: GyroParams) -> Iterator[World]:
    tmp = tmp_path_factory.mktemp("estimator_node")
    nominal, detuned = tmp / "set5_settled.json", tmp / "set5_detuned.json"
    nominal.write_text(settled_set5.model_dump_json())
    detuned.write_text(settled(preset("SET5").replace(sigma2=SIGMA2_DETUNED)).model_dump_json())
    pilot_dev = tmp / "pilot_device.json"
    pilot_dev.write_text(PILOT_DEVICE.model_dump_json())
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", ENDPOINT, "--fold-check", "index",
         # node mechanics on the quasi-static 50-period windows (one estimate per window)
         "--method", "corrected", "--window-periods", "50", "--every", "1",
         # 10 s: a simulator compiling its kernels on a fresh install answers late
         "--params-timeout", "10", "--params-retry", "0.5", "--status-period", "0.5",
         "--node-name", "est-test"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    opened: list[zenoh.Session] = []

    def connected() -> bool:  # the estimator takes the port after its imports
        if est.poll() is not None:
            pytest.fail(f"gyro-estimator exited: {est.communicate()[1]}")
        try:
            opened.append(session_for("--connect", ENDPOINT))
        except Exception:
            return False
        return True

    assert wait_for(connected, 20.0, 0.2), "no session to gyro-estimator"
    session = opened[0]
    sims = {
        "const": Sim("const", nominal, 30000.0, noise=1e-8, seed=11),
        # step at τ = 20000; 40000 τ = 10 relaxation times follow
        "step": Sim("step", nominal, 60000.0, profile=f"steps:0={W0},20000={W1}"),
        # ramp τ = 10000 → 30000, then 40000 τ at the final value
        "ramp": Sim("ramp", nominal, 70000.0, profile=f"ramp:10000,{W0},30000,{W1}"),
        # started on the slow flow's fixed point, which differs from the attractor of
        # (10)-(11) in a2 by the Coriolis factor (σ2 − 2)/(−2) (docs/estimator.md):
        # 2.5e-4 relative, relaxing with 2/c = 4000 τ; 40000 τ leaves 30000 τ settled
        "detuned": Sim("detuned", detuned, 40000.0),
        # a sense pilot tone 3 c2 above p (E4), announced in the simulator's params reply
        # the PLL/AGC drive (E7): the params reply says so, and the estimator follows c1
        # (the AGC's own transient from SET5's state to its set point lasts ~75000 τ)
        "pll": Sim("pll", nominal, 120000.0, extra=("--drive", "pll-agc")),
        "pilot": Sim("pilot", pilot_dev, PILOT_TAU, extra=(
            "--pilot-amplitude", "2e-6", "--pilot-frequency", repr(PILOT_PP))),
    }
    w = World(tmp=tmp, est=est, session=session, sims=sims)
    w.subs.append(session.declare_subscriber("gyro/**", w.on_sample))
    # the whole path is up once the estimator reports a fault on a probe key (on its node
    # status: a gyro that never sent a valid chunk gets no per-gyro state)
    probe = session.declare_publisher("gyro/probe/signals")
    assert wait_for(lambda: (probe.put(b"junk"), w.node_faults().get("bad_header", 0))[1]
                    > 0, 30)
    probe.undeclare()
    for sim in sims.values():
        sim.proc = subprocess.Popen(sim.argv(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
    prm = settled_set5
    params_reply = bad_params_message(prm, "bad")
    w.subs.append(session.declare_queryable(
        "gyro/bad/params", lambda q: q.reply("gyro/bad/params", params_reply)))
    w.sent_bad = send_bad_stream(session, prm)
    # a gyro nobody serves parameters for
    orphan, _ = encode_signals(gyro_id="orphan", seq=0, t0=0.0, dt=DT, time_unit="tau",
                               drive=np.zeros(8), sense=np.zeros(8), p=1.0)
    session.put("gyro/orphan/signals", orphan)
    for sim in sims.values():
        assert sim.proc is not None
        _, err = sim.proc.communicate(timeout=120)
        assert sim.proc.returncode == 0, err
    for gid, sim in sims.items():
        expected = n_samples(sim.duration_tau) // WINDOW
        assert wait_for(lambda g=gid, e=expected: len(w.rate_list(g)) >= e, 60), (
            gid, len(w.rate_list(gid)), expected)
    yield w
    for s in w.subs:
        s.undeclare()
    w.stop_estimator()
    session.close()


def truth_at(sim: Sim, t: np.ndarray) -> np.ndarray:
    from gyro_ident.sim.profiles import OmegaProfile

    if sim.profile is None:
        return np.full_like(t, W0)
    return np.asarray(OmegaProfile.from_spec(sim.profile, False)(t), dtype=float)


def series(w: World, gid: str) -> tuple[np.ndarray, np.ndarray]:
    rates = w.rate_list(gid)
    return np.array([r.t for r in rates]), np.array([r.omega_z for r in rates])


def test_constant_rate_recovered(world: World) -> None:
    t, wz = series(world, "const")
    assert t.size == n_samples(30000.0) // WINDOW  # every window, once, in order
    assert np.all(np.diff(t) > 0)
    # Start-up transient (10)-(11) vs (50)-(56): ~1e-6. White pick-off noise 1e-8/√τ on
    # both channels: per-sample noise 1e-8/√Δτ = 1.8e-8 rad against a1 ≈ 2.5e-3,
    # averaged over 1000 samples, ~4e-7 relative per window. 1e-5 is > 5× both, far
    # below the 0.1 % SET5 target of issue 4.
    assert np.max(np.abs(wz / W0 - 1.0)) < 1e-5
    assert not world.errors


def test_step_rate_recovered(world: World) -> None:
    t, wz = series(world, "step")
    before = t < 20000.0 - 0.5 * WINDOW * DT  # windows ending before the step
    # Before the step the device sits on its fixed point: as for the constant case
    # (noise-free here, so only float32 rounding ~1e-7 remains).
    assert np.max(np.abs(wz[before] / W0 - 1.0)) < 1e-5
    # The amplitudes relax towards the new fixed point like exp(-τ/(2/c)) (c = 5e-4)
    # from a 50 % jump: after 35000 τ (8.75 time constants) the envelope is
    # 0.5·e^-8.75 ≈ 8e-5; 5e-4 allows for the ringing of the coupled modes.
    late = t > 20000.0 + 35000.0
    assert late.sum() >= 10
    assert np.max(np.abs(wz[late] / W1 - 1.0)) < 5e-4
    # and the estimate really moved: mid-way it is far from the old value
    mid = (t > 30000.0) & (t < 40000.0)
    assert np.all(wz[mid] < 0.5 * (W0 + W1) + 0.1 * (W0 - W1))


def test_ramp_rate_tracked(world: World) -> None:
    sim = world.sims["ramp"]
    t, wz = series(world, "ramp")
    truth = truth_at(sim, t)
    assert np.max(np.abs(wz[t < 10000.0 - WINDOW * DT] / W0 - 1.0)) < 1e-5
    # During the ramp the device lags by about its time constant 2/c = 4000 τ, i.e.
    # 4000 τ · 2e-8/τ = 8e-5 = 10-20 % of the value: the estimate stays within the
    # truth's range over the last 2·2/c and falls with it.
    ramp = (t > 12000.0) & (t < 30000.0)
    lo = truth_at(sim, t[ramp]) - 0.05 * W1
    hi = truth_at(sim, t[ramp] - 2 * TAU_C) + 0.05 * W1
    assert np.all((wz[ramp] >= lo) & (wz[ramp] <= hi))
    first, second = wz[ramp][: ramp.sum() // 2].mean(), wz[ramp][ramp.sum() // 2:].mean()
    assert first - second > 0.3 * (W0 - W1)
    # 35000 τ after the ramp's end, as for the step
    late = t > 30000.0 + 35000.0
    assert late.sum() >= 10
    assert np.max(np.abs(wz[late] / truth[late] - 1.0)) < 5e-4


def test_sigma2_warning_fires_when_detuned_and_quiet_otherwise(world: World) -> None:
    detuned = world.rate_list("detuned")
    assert detuned
    for r in detuned:
        codes = {x.code for x in r.warnings}
        assert "sigma2_large" in codes, r
        # the σ2 estimate is the simulator's σ2 (steady state of (61), (63)); 1e-3
        # relative allows the O(ε) difference of (10)-(11) from the slow flow
        assert r.sigma2_est == pytest.approx(SIGMA2_DETUNED, rel=1e-3)
        # (88) ignores σ2 and is far off, the corrected value is not
        assert r.omega_z_88 is not None and abs(r.omega_z_88 / W0 - 1.0) > 0.1
        assert "sigma2_bias" in codes
        # the corrected value is right once the start-up offset (2.5e-4 · e^(-τ c/2))
        # has decayed below 1e-6: 2.5e-4 · e^(-7.5) = 1.4e-7 at τ = 30000
        if r.t > 30000.0:
            assert abs(r.omega_z / W0 - 1.0) < 1e-5
        else:
            assert abs(r.omega_z / W0 - 1.0) < 5e-4
    for gid in ("const", "step"):
        for r in world.rate_list(gid):
            codes = {x.code for x in r.warnings}
            assert not codes & {"sigma2_large", "sigma2_bias"}, (gid, r)
            assert r.sigma2_est is not None and abs(r.sigma2_est) < 1e-4


def test_params_taken_from_the_simulator_queryable(world: World) -> None:
    # the estimator was started without --params: every sim gyro got estimates, and
    # never lacked parameters
    for gid in world.sims:
        st = world.last_status(gid)
        assert st is not None and st.node == "est-test"
        assert st.faults.get("params_unavailable", 0) == 0
        assert st.faults.get("no_params", 0) == 0
    # a gyro nobody serves parameters for: counted, retried, never crashes the node
    assert wait_for(lambda: (world.last_status("orphan") or EstimatorStatus(
        gyro_id="orphan", node="x", state="x", chunks_ok=0)).faults.get("no_params", 0) >= 1,
        20)
    st = world.last_status("orphan")
    assert st is not None and st.faults["params_unavailable"] >= 1
    assert st.state == "waiting_params" and st.chunks_ok == 0
    assert world.est.poll() is None


def test_parameters_asked_again_after_a_query_without_reply(world: World) -> None:
    """A gyro whose parameters are not served yet when its first chunk arrives (its
    queryable not routed yet: the query ends without a reply) is counted
    ``params_unavailable``; its later chunks ask again after ``--params-retry``, so once
    the queryable answers, it is estimated (before, only a new liveliness token asked
    again, and a fleet node dropped such a gyro's chunks for good)."""
    chunks = good_chunks(world.sims["const"].config().params, 60, gyro="late")
    pub = world.session.declare_publisher("gyro/late/signals",
                                          reliability=zenoh.Reliability.RELIABLE)
    assert wait_for(lambda: pub.matching_status.matching, 20)
    sent = iter(chunks)

    def put_next() -> None:
        payload, att = next(sent)
        pub.put(payload, attachment=att)

    def unavailable() -> int:
        st = world.last_status("late")
        return 0 if st is None else st.faults.get("params_unavailable", 0)

    put_next()
    assert wait_for(lambda: (put_next(), unavailable())[1] >= 1, 20)
    reply = bad_params_message(world.sims["const"].config().params, "late")
    world.subs.append(world.session.declare_queryable(
        "gyro/late/params", lambda q: q.reply("gyro/late/params", reply)))
    assert wait_for(lambda: (put_next(), len(world.rate_list("late")))[1] >= 1, 20, 0.1)
    pub.undeclare()


def test_bad_payloads_counted_and_recovered(world: World) -> None:
    expected_estimates = len(world.sent_bad)  # one window per good chunk
    assert wait_for(lambda: len(world.rate_list("bad")) >= expected_estimates, 10)

    def faults() -> dict[str, int]:
        st = world.last_status("bad")
        return {} if st is None else st.faults

    assert wait_for(lambda: faults().get("rate_change", 0) >= 1, 10)
    f = faults()
    for kind, n in (("truncated", 2), ("schema_version", 1), ("nonfinite", 1),
                    ("length_mismatch", 1), ("duplicate", 1), ("gap", 1), ("missing", 1),
                    ("out_of_order", 1), ("rate_change", 1)):
        assert f.get(kind) == n, (kind, f)
    rates = world.rate_list("bad")[:expected_estimates]
    assert [r.seq for r in rates] == world.sent_bad
    for r in rates:
        assert abs(r.omega_z / W0 - 1.0) < 1e-5
    after_gap = rates[world.sent_bad.index(6)]
    assert after_gap.window_start_seq == 6 and after_gap.kalman_reset  # not across the gap
    # the probe key's junk was counted too (4 bytes "junk": bad magic), on the node status
    assert world.node_faults().get("bad_header", 0) >= 1
    assert world.last_status("probe") is None  # no per-gyro state for junk
    assert world.est.poll() is None


def test_offline_estimate_matches_node(world: World) -> None:
    sim = world.sims["const"]
    c = simulate(sim.config(), sim.gyro, n_samples(sim.duration_tau))
    csv = world.tmp / "const.csv"
    with csv.open("w") as fh:
        fh.write("tau,phi,theta\n")
        for tk, x, y in zip(c.times().tolist(), c.drive.astype(float).tolist(),
                            c.sense.astype(float).tolist(), strict=True):
            fh.write(f"{tk!r},{x!r},{y!r}\n")
    res = subprocess.run([str(BIN / "gyro-ident"), "estimate", str(csv), "--params",
                          str(sim.params), "--window-periods", "50", "--chunk", "4096",
                          "--method", "corrected", "--every", "1",
                          "--gyro-id", "const"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    offline = [RateMessage.model_validate_json(line) for line in res.stdout.splitlines()]
    node = world.rate_list("const")
    assert len(offline) == len(node)
    # Same samples (float32 on the wire, written exactly into the CSV), same pipeline,
    # other chunking (1024 vs 4096): the only difference is the time base, the node's
    # dt from the header, the offline dt = (t[-1]-t[0])/(n-1) from the CSV (last bits):
    # that moves the reference table by ~1e-16, the estimate by ~1e-13.
    for a, b in zip(node, offline, strict=True):
        assert a.t == pytest.approx(b.t, rel=1e-12)
        assert a.omega_z == pytest.approx(b.omega_z, rel=1e-12)
        assert a.omega_z_raw == pytest.approx(b.omega_z_raw, rel=1e-12)
    assert node[-1].omega_z_std == pytest.approx(offline[-1].omega_z_std, rel=1e-9)
    assert node[-1].sigma2_est == pytest.approx(offline[-1].sigma2_est, rel=1e-6, abs=1e-15)


def test_rate_last_queryable(world: World) -> None:
    got = {}
    t_ask = time.time()
    for reply in world.session.get("gyro/*/rate/last", timeout=5.0):
        assert reply.ok is not None
        got[str(reply.ok.key_expr)] = RateMessage.model_validate_json(
            reply.ok.payload.to_bytes())
    t_answered = time.time()
    for gid in world.sims:
        last = got[f"gyro/{gid}/rate/last"]
        assert last.model_copy(update={"age_s": None}) == world.rate_list(gid)[-1]
        # age_s: the reply is as old as the estimate, whose publish time (wall clock) its
        # attachment carries; the sims finished before this test. (Not the time this
        # process's callback saw it: that lags whenever the test process itself is busy,
        # e.g. compiling for the offline estimate on a fresh install.)
        with world.lock:
            att = world.rates[gid][-1][1]
        times = decode_rate_attachment(att)
        assert times is not None and last.age_s is not None
        t_est = times[1]
        assert t_ask - t_est - 0.5 <= last.age_s <= t_answered - t_est + 0.5
    one = list(world.session.get("gyro/step/rate/last", timeout=5.0))
    assert len(one) == 1 and one[0].ok is not None
    assert str(one[0].ok.key_expr) == "gyro/step/rate/last"


def test_every_rate_carries_its_chunk_publish_time(world: World) -> None:
    with world.lock:
        atts = [a for gid in world.sims for _, a in world.rates[gid]]
    for a in atts:
        times = decode_rate_attachment(a)
        assert times is not None
        t_chunk, t_est = times
        assert 0.0 <= t_est - t_chunk < 60.0
        assert abs(t_est - time.time()) < 600.0


def test_quadrature_signal_without_a_finite_rate_is_counted(
        world: World, settled_set5: GyroParams) -> None:
    """Sense in quadrature with the drive (Δ = π/2): (61) divides by cos Δ = 0."""
    q = world.session.declare_queryable(
        "gyro/quad/params",
        lambda query: query.reply("gyro/quad/params",
                                  bad_params_message(settled_set5, "quad")))
    try:
        k = np.arange(WINDOW)
        payload, _ = encode_signals(gyro_id="quad", seq=0, t0=0.0, dt=DT, time_unit="tau",
                                    drive=2.5e-3 * np.cos(DT * k),
                                    sense=4e-3 * np.sin(DT * k), p=1.0, dtype="float64")
        world.session.put("gyro/quad/signals", payload)

        def counted() -> bool:
            st = world.last_status("quad")
            return st is not None and st.chunks_ok == 1 and (
                st.faults.get("nonfinite_output", 0) + st.faults.get("encode_error", 0)
                + len(world.rate_list("quad"))) >= 1

        assert wait_for(counted, 15), world.last_status("quad")
        assert world.est.poll() is None
        for r in world.rate_list("quad"):  # whatever went out is valid JSON of the schema
            assert r.gyro_id == "quad"
    finally:
        q.undeclare()


def test_bad_options_exit_2_before_any_session(tmp_path: Path) -> None:
    no_damping = tmp_path / "c2-zero.json"  # valid for the integrator, useless for (87)
    no_damping.write_text(preset("SET5").replace(c2=0.0).model_dump_json())
    cases: list[list[str]] = []
    for argv in (["--window-periods", "-1"], ["--params", "NO_SUCH_SET"],
                 ["--connect", "not-an-endpoint"], ["--gyro-id", "a/b"],
                 ["--sigma2-tol", "0"], ["--fleet", "--node-name", "a/b"],
                 ["--node-name", "sim"], ["--params-timeout", "nan"],
                 ["--stale-after", "inf"], ["--max-gyros", "0"], ["--queue-bytes", "1"],
                 ["--gyro-ttl", "-1"], ["--params", str(no_damping)]):
        cases.append(["--listen", f"tcp/127.0.0.1:{free_port()}", *argv])
    # the console script once, then every case through its main() in one interpreter
    res = subprocess.run([str(BIN / "gyro-estimator"), *cases[0]],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, (cases[0], res.stderr)
    assert "gyro-estimator: error" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run([sys.executable, "-c", _MAIN_EACH, json.dumps(cases)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    for argv, (code, err) in zip(cases, json.loads(res.stdout.splitlines()[-1]), strict=True):
        assert code == 2, (argv, err)
        assert "gyro-estimator: error" in err and "Traceback" not in err, (argv, err)


#: Runs gyro-estimator's main() on each argv of a JSON list; prints [[code, stderr], ...].
_MAIN_EACH = """
import contextlib, io, json, sys
from gyro_ident.cli.estimator import main
out = []
for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        except Exception as exc:  # a crash is a finding, not a test error
            code, _ = -1, err.write(f"Traceback: {exc!r}")
    out.append([code, err.getvalue()])
print(json.dumps(out))
"""


def test_full_buffer_drops_are_counted_and_the_gyro_filter_holds() -> None:
    """A one-chunk FIFO that never waits: overflow is counted, nothing goes missing."""
    port = free_port()
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", f"tcp/127.0.0.1:{port}", "--params", "SET5",
         "--gyro-id", "keep", "--queue-size", "1", "--overflow-wait", "0.001",
         "--fold-check", "index", "--status-period", "0.2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = session_for("--connect", f"tcp/127.0.0.1:{port}")
    status: list[EstimatorStatus] = []
    node: list[EstimatorNodeStatus] = []
    other: list[str] = []

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key.startswith("gyro/estimator/") and key.endswith("/status"):
            node.append(EstimatorNodeStatus.model_validate_json(sample.payload.to_bytes()))
        elif key == "gyro/keep/status":
            status.append(EstimatorStatus.model_validate_json(sample.payload.to_bytes()))
        elif key.startswith("gyro/other/") and not key.endswith("/signals"):
            other.append(key)

    sub = session.declare_subscriber("gyro/**", on_sample)
    try:
        n = 1 << 18  # 262144 samples: ~262 windows of work per chunk for the node
        k = np.arange(n)
        payload, _ = encode_signals(gyro_id="keep", seq=0, t0=0.0, dt=DT, time_unit="tau",
                                    drive=2.5e-3 * np.cos(DT * k),
                                    sense=-4e-3 * np.cos(DT * k), p=1.0)  # Δ = π
        buf = bytearray(payload)
        pub = session.declare_publisher("gyro/keep/signals",
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        junk = 0

        def probe() -> bool:  # matching_status also counts our own gyro/** subscriber
            nonlocal junk
            pub.put(b"junk")
            junk += 1
            return bool(node) and node[-1].faults.get("bad_header", 0) > 0

        assert wait_for(probe, 30)
        ov0 = 0  # junk makes no per-gyro state: keep's faults start at zero
        # a drop before keep's state exists (its first chunk not yet decoded) is counted on
        # the node's status, not keep's
        node_ov0 = node[-1].faults.get("overflow", 0)
        sent = 30
        for seq in range(sent):
            struct.pack_into("<Qd", buf, 16, seq, seq * n * DT)  # seq, t0: wire.py layout
            pub.put(bytes(buf))
        other_payload, _ = encode_signals(gyro_id="other", seq=0, t0=0.0, dt=DT,
                                          time_unit="tau", drive=np.ones(8),
                                          sense=np.ones(8), p=1.0)
        session.put("gyro/other/signals", other_payload)

        def node_dropped() -> int:
            return int(node[-1].faults.get("overflow", 0)) - node_ov0

        def accounted(n: int) -> bool:
            st = status[-1] if status else None
            return st is not None and (st.chunks_ok + st.faults.get("overflow", 0) - ov0
                                       + node_dropped() == n)

        assert wait_for(lambda: accounted(sent), 30), (status[-1:], est.poll())
        # one more chunk once the node is idle: every drop before it shows as a gap
        struct.pack_into("<Qd", buf, 16, sent, sent * n * DT)
        pub.put(bytes(buf))
        assert wait_for(lambda: accounted(sent + 1), 30), (status[-1:], est.poll())
        st = status[-1]
        dropped = st.faults["overflow"] - ov0
        assert dropped + node_dropped() >= 1  # the node cannot keep up with a one-chunk buffer
        assert st.faults["missing"] == dropped  # each drop of keep's is a hole the pipeline saw
        assert holds(lambda: not other, 0.5), other  # --gyro-id keep: nothing about 'other'
    finally:
        sub.undeclare()
        est.send_signal(signal.SIGTERM)
        assert est.wait(timeout=60) == 0
        session.close()


def test_chunks_above_max_chunk_samples_are_refused() -> None:
    """``--max-chunk-samples 2048``: a valid 4096-sample chunk is counted ``too_large``
    on the node status, before any state of the gyro; a 1024-sample chunk is estimated."""
    port = free_port()
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", f"tcp/127.0.0.1:{port}", "--params", "SET5",
         "--gyro-id", "g1", "--max-chunk-samples", "2048", "--status-period", "0.2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = session_for("--connect", f"tcp/127.0.0.1:{port}")
    node: list[EstimatorNodeStatus] = []
    gyro: list[EstimatorStatus] = []

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key.startswith("gyro/estimator/"):
            node.append(EstimatorNodeStatus.model_validate_json(sample.payload.to_bytes()))
        elif key == "gyro/g1/status":
            gyro.append(EstimatorStatus.model_validate_json(sample.payload.to_bytes()))

    sub = session.declare_subscriber("gyro/**/status", on_sample)
    try:
        def chunk(n: int, seq: int) -> bytes:
            k = np.arange(n) + seq * n
            return encode_signals(gyro_id="g1", seq=seq, t0=seq * n * DT, dt=DT,
                                  time_unit="tau", drive=2.5e-3 * np.cos(DT * k),
                                  sense=-4e-3 * np.cos(DT * k), p=1.0)[0]
        big = chunk(4096, 0)
        assert wait_for(lambda: (session.put("gyro/g1/signals", big), bool(node) and
                                 node[-1].faults.get("too_large", 0) > 0)[1], 60), node[-1:]
        assert not gyro  # refused before any state of g1
        small = chunk(1024, 0)
        assert wait_for(lambda: (session.put("gyro/g1/signals", small), bool(gyro))[1], 60)
    finally:
        sub.undeclare()
        est.send_signal(signal.SIGTERM)
        assert est.wait(timeout=60) == 0
        session.close()


def test_sigterm_exits_0_with_a_final_status(world: World) -> None:
    assert world.stop_estimator() == 0
    assert wait_for(lambda: (world.last_status("const") or EstimatorStatus(
        gyro_id="const", node="x", state="x", chunks_ok=0)).state == "stopped", 5)
    st = world.last_status("const")
    const = world.sims["const"]
    n = n_samples(const.duration_tau)
    assert st is not None and st.samples_ok == n
    assert st.chunks_ok == math.ceil(n / const.chunk)  # every chunk gyro-sim published


def test_pilot_tone_identified_and_subtracted(world: World) -> None:
    """The simulator announces its pilot (``ParamsMessage.pilot``); the estimator
    identifies c2 and Q from it (the device's c2 = 1e-3, Q = (1 + σ2)/c2 = 1000) and
    reads no quadrature (kq = 0), and the rate stays right: the tone, 0.9 beat cycles per
    50-period window and 160× the Coriolis response, is subtracted before the rate
    demodulation (left in, it modulates the quasi-static ωz by its full size)."""
    rates = world.rate_list("pilot")
    wz = PILOT_DEVICE.omega_z
    assert len(rates) == n_samples(PILOT_TAU) // WINDOW
    assert rates[0].sense_model == "assumed"  # no lock-in block yet
    assert any(w.code == "settling" for w in rates[0].warnings)
    known = [r for r in rates if r.sense_model == "pilot"]
    assert len(known) > len(rates) // 2
    last = known[-1]
    assert last.c2_est == pytest.approx(1e-3, rel=2e-3)
    assert last.q_factor == pytest.approx(1000.0, rel=2e-3)
    assert last.quadrature is not None and abs(last.quadrature) < 1e-2 * wz
    late = known[len(known) // 2:]
    assert all(abs(r.omega_z / wz - 1.0) < 1e-2 for r in late), [r.omega_z for r in late]


def test_c1_from_the_agc_effort_of_a_pll_drive(world: World) -> None:
    """``gyro-sim --drive pll-agc`` announces its drive (``ParamsMessage.drive_mode``) and
    sends the AGC effort with each chunk; the estimator publishes c1 by (E11), the plate's
    Coriolis loading of SET5 (ωz = 8e-4 > c2) included: SET5's c1 = 5e-4. The open-loop
    simulators' estimates carry none."""
    rates = world.rate_list("pll")
    assert rates and all(r.c1_est is None for r in world.rate_list("const"))
    late = [r for r in rates if r.t > 90000.0]  # past the AGC's transient (τ)
    assert len(late) > 50 and all(r.c1_est is not None for r in late)
    worst = max(abs(float(r.c1_est or 0.0) / 5e-4 - 1.0) for r in late)
    assert worst < 0.01, worst

