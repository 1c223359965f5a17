"""``gyro-ident ros2`` live: a 20 s run of real ``gyro-sim``, ``gyro-estimator``, the
bridge and ``gyro-ident record`` as Zenoh clients of a real ``gyro-ident router`` on
loopback, watched by an independent subscriber (plain zenoh, rosbags' CDR deserialiser,
``struct`` for the attachment), then ``gyro-ident export-ros2`` of the recording read by
rosbags.

Reference values: the estimates on ``gyro/g1/rates`` (the Imu must carry the same
rate, and (std ω1)² with the ω1 the simulator was given), the Jazzy type hash, and the
rmw_zenoh key and token layouts (docs/ros2.md).
"""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from gyro_ident.protocol.rates import rates_of
from tests.router_process import (
    DEPLOY,
    ROOT,
    RouterProcess,
    client_session,
    gyro_ident_command,
    gyro_node_command,
    stop_process,
    wait_for,
)

pytestmark = pytest.mark.timeout(240)

JAZZY = get_typestore(Stores.ROS2_JAZZY)
JAZZY_IMU = "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
IMU_KEY = f"0/gyro/g1/imu/sensor_msgs::msg::dds_::Imu_/{JAZZY_IMU}"
OMEGA1 = 6283.19
#: Device seconds simulated (paced at real time).
RUN_S = 20
#: Bound on anything that should happen (start-up, delivery, shutdown).
TIMEOUT_S = 90.0


@dataclass
class Seen:
    """What the independent subscriber received."""

    rates: list[dict[str, Any]] = field(default_factory=list)
    imus: list[tuple[str, bytes, bytes | None]] = field(default_factory=list)
    diagnostics: list[bytes] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class Run:
    seen: Seen
    bridge_err: str
    bridge_code: int
    recording: Path
    tokens_after_exit: list[str]


def _popen(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(argv, cwd=ROOT, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)


def _tokens(session: zenoh.Session) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=5)
            if r.ok is not None]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    out = tmp_path_factory.mktemp("ros2")
    router = RouterProcess("--config", str(DEPLOY / "router.json5"),
                           "--listen", "tcp/127.0.0.1:0").wait_ready()
    ep = router.endpoints[0]
    client = ["--mode", "client", "--connect", ep]
    seen = Seen()
    observer = client_session(ep)
    procs: list[subprocess.Popen[str]] = []
    try:
        def on_rates(sample: zenoh.Sample) -> None:
            rows = rates_of(str(sample.key_expr), sample.payload.to_bytes())
            with seen.lock:
                seen.rates.extend(r.model_dump() for r in rows)

        def on_ros(sample: zenoh.Sample) -> None:
            key, data = str(sample.key_expr), sample.payload.to_bytes()
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            with seen.lock:
                if "Imu_" in key:
                    seen.imus.append((key, data, att))
                elif "DiagnosticArray_" in key:
                    seen.diagnostics.append(data)

        subs = [observer.declare_subscriber("gyro/g1/rates", on_rates),
                observer.declare_subscriber("0/**", on_ros)]
        bridge = _popen([*gyro_ident_command(), "ros2", *client])
        procs.append(bridge)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(bridge.stderr or []), daemon=True).start()
        assert wait_for(lambda: any("bridging" in ln for ln in lines), TIMEOUT_S), lines
        est = _popen([*gyro_node_command("gyro-estimator"), *client])
        rec = _popen([*gyro_ident_command(), "record", str(out / "rec.mcap"), *client])
        procs += [est, rec]
        sim = _popen([*gyro_node_command("gyro-sim"), *client, "--params", "SET5",
                      "--omega1", str(OMEGA1), "--fs", "20x", "--omega-z",
                      "steps:0=5.0,10=2.5", "--duration", f"{RUN_S}s",
                      "--wait-subscriber", "60"])
        procs.append(sim)
        assert wait_for(lambda: sim.poll() is not None, RUN_S + TIMEOUT_S), "simulator ran on"
        assert sim.returncode == 0, sim.communicate()[1]

        def drained() -> bool:
            with seen.lock:
                return bool(seen.rates) and len(seen.imus) >= len(seen.rates)

        wait_for(drained, TIMEOUT_S)  # a shortfall is the test's to report
        seen.tokens = _tokens(observer)
        bridge.send_signal(signal.SIGINT)
        assert wait_for(lambda: bridge.poll() is not None, TIMEOUT_S), "bridge kept running"
        after: list[str] = []

        def withdrawn() -> bool:
            after[:] = _tokens(observer)
            return not after

        wait_for(withdrawn, TIMEOUT_S)
        rec.send_signal(signal.SIGINT)
        assert wait_for(lambda: rec.poll() is not None, TIMEOUT_S), "recorder kept running"
        for sub in subs:
            sub.undeclare()
        yield Run(seen, "".join(lines), int(bridge.returncode), out / "rec.mcap", after)
    finally:
        for proc in procs:
            stop_process(proc, 10)
        observer.close()
        router.stop()


def test_every_rate_becomes_an_equal_imu(run: Run) -> None:
    """One Imu per rate message, equal in value and std. Pairs are found by value (the
    rates are distinct floats): both topics are DROP outputs, so on a loaded machine the
    watcher may miss a sample of either, which it may not blame on the bridge; at most
    1 % may be missing, and every Imu it saw must equal a rate it saw or was sent."""
    rates, imus = run.seen.rates, run.seen.imus
    assert len(rates) > 50 * RUN_S  # the estimator's rate (100/s by default), roughly
    by_value = {r["omega_z_rad_s"]: r for r in rates}
    assert len(imus) >= 0.99 * len(rates) and len(imus) <= len(rates) + len(rates) // 100
    seqs, matched = [], 0
    for key, data, att in imus:
        assert key == IMU_KEY
        imu = JAZZY.deserialize_cdr(data, "sensor_msgs/msg/Imu")
        rate = by_value.get(imu.angular_velocity.z)
        if rate is not None:
            matched += 1
            assert imu.angular_velocity_covariance[8] == pytest.approx(
                (rate["omega_z_std"] * OMEGA1) ** 2, rel=1e-9)
        assert imu.header.frame_id == "g1"
        assert imu.orientation_covariance[0] == -1.0
        assert att is not None and len(att) == 33
        seq, stamp_ns, gid_len = struct.unpack_from("<qqB", att)
        assert gid_len == 16 and abs(stamp_ns / 1e9 - time.time()) < 3600
        seqs.append(seq)
    assert matched >= 0.99 * len(imus)
    assert seqs == sorted(seqs) and seqs[0] == 1 and len(set(seqs)) == len(seqs)


def test_stamps_advance_with_the_device_clock(run: Run) -> None:
    """Each Imu's stamp minus its estimate's device time (paired by value) is one offset
    for the whole steady run, to rounding: no re-anchoring, no network jitter."""
    t_of = {r["omega_z_rad_s"]: round(r["t"] * 1e9) for r in run.seen.rates}
    offsets, last = set(), 0
    for _, data, _ in run.seen.imus:
        imu = JAZZY.deserialize_cdr(data, "sensor_msgs/msg/Imu")
        h = imu.header.stamp
        last = h.sec * 10**9 + h.nanosec
        t = t_of.get(imu.angular_velocity.z)
        if t is not None:
            offsets.add(last - t)
    assert offsets and max(offsets) - min(offsets) <= 2
    assert abs(last / 1e9 - time.time()) < 60


def test_liveliness_names_node_and_topic(run: Run) -> None:
    node = [k for k in run.seen.tokens if "/NN/" in k]
    imu = [k for k in run.seen.tokens if "/MP/" in k and "%gyro%g1%imu" in k]
    assert len(node) == 1 and node[0].endswith("/NN/%/%gyro/gyro_ident_ros2")
    assert len(imu) == 1
    assert imu[0].endswith(f"/MP/%/%gyro/gyro_ident_ros2/%gyro%g1%imu/"
                           f"sensor_msgs::msg::dds_::Imu_/{JAZZY_IMU}/2:2:,5:,:,:,,")
    assert node[0].split("/")[2] == imu[0].split("/")[2]  # one session id
    assert run.tokens_after_exit == []


def test_diagnostics_and_clean_exit(run: Run) -> None:
    assert len(run.seen.diagnostics) >= RUN_S // 2
    array = JAZZY.deserialize_cdr(run.seen.diagnostics[-1],
                                  "diagnostic_msgs/msg/DiagnosticArray")
    names = [s.name for s in array.status]
    assert "gyro_ident: g1" in names and names[-1].startswith("gyro_ident: ros2 bridge")
    assert run.bridge_code == 0
    assert f"published {len(run.seen.imus)}" in run.bridge_err


def test_export_of_the_run_opens_in_rosbags(run: Run, tmp_path: Path) -> None:
    res = subprocess.run([*gyro_ident_command(), "export-ros2", str(run.recording),
                          str(tmp_path / "bag")], cwd=ROOT, capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    live = [r["omega_z_rad_s"] for r in run.seen.rates]
    z: list[float] = []
    with AnyReader([tmp_path / "bag"], default_typestore=JAZZY) as reader:
        assert {c.topic for c in reader.connections} == {"/gyro/g1/imu", "/diagnostics"}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/gyro/g1/imu":
                z.append(msg.angular_velocity.z)
    # the recorder and the watcher each receive DROP outputs: on a loaded machine either
    # may miss a sample, so the two sets agree but for at most 1 %
    assert len(set(z) ^ set(live)) <= 0.01 * len(live), (len(z), len(live))
    assert len(z) == len(set(z))
    again = subprocess.run([*gyro_ident_command(), "export-ros2", str(run.recording),
                            str(tmp_path / "bag")], cwd=ROOT, capture_output=True, text=True,
                           timeout=TIMEOUT_S)
    assert again.returncode == 2 and "exists" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1


def test_with_keys_a_forged_rate_never_reaches_ros(tmp_path: Path) -> None:
    """``gyro-sim``, ``gyro-estimator`` and the bridge with g1's key, and a forger putting
    rate batches of its own on ``gyro/g1/rates`` (unsigned, ωz = 1.0 rad/τ: nothing the
    simulator's constant rate gives) all along: every Imu comes from the estimator's
    signed rates, none carries the forged value, and the bridge counts the forgeries as
    ``unauthenticated``."""
    from gyro_ident.protocol.auth import write_key

    keys = tmp_path / "keys"
    write_key(keys, "g1")
    router = RouterProcess("--config", str(DEPLOY / "router.json5"),
                           "--listen", "tcp/127.0.0.1:0").wait_ready()
    client = ["--mode", "client", "--connect", router.endpoints[0]]
    observer = client_session(router.endpoints[0])
    imus: list[float] = []
    procs: list[subprocess.Popen[str]] = []
    lines: list[str] = []
    row = {"schema_version": 2, "gyro_id": "g1", "seq": 1, "t": 0.01, "time_unit": "s",
           "omega_z": 1.0, "omega_z_rad_s": OMEGA1, "omega_z_std": 1e-6, "a1": 1.0,
           "a2": 0.1, "psi1": 0.0, "psi2": 0.0, "method": "dynamic"}
    forged = json.dumps({"schema_version": 1, "gyro_id": "g1", "rates": [row]}).encode()
    sent = [0]
    try:
        sub = observer.declare_subscriber(IMU_KEY, lambda s: imus.append(
            float(JAZZY.deserialize_cdr(s.payload.to_bytes(),
                                         "sensor_msgs/msg/Imu").angular_velocity.z)))
        bridge = _popen([*gyro_ident_command(), "ros2", *client, "--keys", str(keys)])
        procs.append(bridge)
        threading.Thread(target=lambda: lines.extend(bridge.stderr or []), daemon=True).start()
        assert wait_for(lambda: any("bridging" in ln for ln in lines), TIMEOUT_S), lines
        procs.append(_popen([*gyro_node_command("gyro-estimator"), *client, "--keys",
                             str(keys)]))
        sim = _popen([*gyro_node_command("gyro-sim"), *client, "--params", "SET5",
                      "--omega1", str(OMEGA1), "--fs", "20x", "--duration", "10s",
                      "--keys", str(keys), "--wait-subscriber", "60"])
        procs.append(sim)
        pub = observer.declare_publisher("gyro/g1/rates")

        def forge_until_the_simulator_ends() -> bool:
            pub.put(forged)
            sent[0] += 1
            return sim.poll() is not None
        # one forgery per poll, every 20 ms, for as long as the simulator runs
        assert wait_for(forge_until_the_simulator_ends, 10 + TIMEOUT_S, 0.02), "sim ran on"
        assert sim.returncode == 0
        assert wait_for(lambda: len(imus) >= 200, TIMEOUT_S), len(imus)
        pub.undeclare()
        sub.undeclare()
        bridge.send_signal(signal.SIGINT)
        assert wait_for(lambda: bridge.poll() is not None, TIMEOUT_S), "bridge kept running"
    finally:
        for proc in procs:
            stop_process(proc, 10)
        observer.close()
        router.stop()
    assert sent[0] >= 100
    assert not [z for z in imus if abs(z - OMEGA1) < 1.0], "a forged rate reached ROS"
    counts = lines[-1]
    assert "unauthenticated" in counts, lines[-3:]
    n = int(counts.split("unauthenticated ")[1].split(",")[0])
    assert n >= sent[0] // 2, (n, sent[0], counts)  # DROP outputs: a few may be lost
