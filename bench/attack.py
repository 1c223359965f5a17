"""Adversarial run: a good gyro under attack by an independent publisher (issue 13).

Starts, as real processes on loopback, one ``gyro-estimator`` (parameters from the
simulator's queryable) and one ``gyro-sim`` serving gyro ``g1`` (SET5 started settled,
constant ωz, ω1 = 2π·1 kHz, 20 kS/s, real time, 1000-sample chunks: 20 estimates/s).
An attacker session, packing chunks with :mod:`struct` from docs/wire-format.md (not with
the project's encoder), then runs each attack for ``--phase`` seconds:

==================  =====================================================================
attack              what the attacker does
==================  =====================================================================
``forged_seq``      one valid chunk on ``gyro/g1/signals`` with seq 2⁶³ and g1's own epoch
``shifted``         re-publishes every real g1 chunk with seq + 1000 and the sense doubled
``lock``            a chunk with seq + 1000 and a plausible t0 (believed as a gap), then its
                    successor 0.3 s later: the real stream must own g1 again once it stops
``poison``          one chunk of float32's maximum continuing g1's stream (refused beyond
                    the samples' bound as ``nonfinite``; were it stepped, its state would
                    turn NaN): g1 must estimate again from its next chunks
``second_source``   a second, interleaved g1 stream with another epoch
``replay_v1``       version-1 chunks of g1 from seq 0 (a replay of an old recording)
``rogue_params``    a queryable on ``gyro/g1/params`` answering c2 doubled, and a liveliness
                    token ``gyro/g1/alive`` so that the estimator asks again; then the
                    same against a keyed gyro g9 (its own simulator and estimator with
                    ``--keys``), the rogue answering before the simulator starts
                    (``rogue_params_keyed``: the rogue's answers are counted
                    ``params_unauthenticated`` and no estimate is biased)
``id_flood``        one valid chunk on each of thousands of fake gyro ids, as fast as possible
``huge``            a 100 MB payload and 8 MB chunks on fake ids
``sigterm``         SIGTERM to the estimator during an id flood with big chunks
``slow_consumer``   another process subscribing to ``gyro/g1/**`` with a 4 KiB receive
                    buffer and a callback that sleeps 1 s per sample, from the first
                    attack to the last (every figure above is measured beside it); without
                    ``--quick`` also alone for ``--slow-phase`` seconds at the end. Under
                    congestion control BLOCK it held the simulator and the estimator
                    within ≈ 40 s; nothing counts the samples it loses (Zenoh does not
                    report a DROP to the publisher): its cost is judged by the good
                    gyro's estimates (``good_fraction_by_attack``)
==================  =====================================================================

Measured and printed as the LAST line, one JSON object: ``good_fraction`` (accurate g1
estimates, |ωz/ωz_true − 1| ≤ 1e-3, over the expected ones: the simulator's g1 chunks
received over the attacked span times the estimates per chunk of the estimator's
defaults; target
≥ 0.95), ``biased`` (g1 estimates off by more than 1 %: must be 0),
``counted`` (per attack, the status counter that recorded it, and its increase, waited
for up to 30 s; for ``lock`` and ``poison`` also ``recovery_chunks`` and ``recovery_s``:
from the last real chunk before the attack's last one to the first real chunk with an
estimate, in chunks and in the stream's seconds, target ≤ 2 s, None when none came in
30 s), ``good_fraction_by_attack``, ``catch_up_s`` (how long after the attacks the
estimator still published estimates of their chunks),
``rss_growth_mb`` (estimator RSS growth from the start of the attacks to its maximum;
bound: ``--queue-bytes`` 64 MiB + 1000 gyros of state, stated as ``rss_bound_mb``),
``shutdown_s`` (SIGTERM to exit under flood; target ≤ 2), ``wall_s``.

Usage::

    python bench/attack.py --quick     # < 60 s
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import secrets
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gyro_ident.estimator.methods import DEFAULT_OUTPUT_DECIMATION, DEFAULT_WINDOW_PERIODS
from gyro_ident.model.slow_flow import integrate_slow_flow
from gyro_ident.nodes.demo import free_port
from gyro_ident.params import preset

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OMEGA1 = 2 * math.pi * 1000.0
CHUNK = 1000
RATE_HZ = 20.0  # chunks per second of g1
#: Estimates per chunk with the estimator's defaults (20 samples per drive period).
PER_CHUNK = CHUNK / (20 * DEFAULT_WINDOW_PERIODS * DEFAULT_OUTPUT_DECIMATION)
ACCURATE = 1e-3
QUEUE_BYTES = 64 << 20
RSS_BOUND_MB = 64 + 150  # queue bytes + per-gyro state of 1000 gyros + slack
#: The slow consumer (its own process: a sleeping callback stalls only its own session).
SLOW_CONSUMER = """
import json, sys, time, zenoh
c = zenoh.Config()
c.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/link/tcp/so_rcvbuf", "4096")
s = zenoh.open(c)
s.declare_subscriber("gyro/g1/**", lambda sample: time.sleep(1.0))
time.sleep(3600)
"""


def pack(gid: str, seq: int, t0: float, dt: float, drive: np.ndarray, sense: np.ndarray,
         *, epoch: int = 0, version: int = 2, p: float = 1.0,
         omega1: float = math.nan, unit: int = 0, count: int | None = None) -> bytes:
    """A float64 chunk laid out by hand from docs/wire-format.md."""
    g = gid.encode()
    fixed = 72 if version == 2 else 56
    hl = fixed + len(g) + (-(fixed + len(g)) % 8)
    n = drive.size if count is None else count
    head = struct.pack("<4sHHBBHIQdddd", b"GYSG", version, hl, 8, unit, len(g), n, seq, t0,
                       dt, p, omega1)
    if version == 2:
        head += struct.pack("<Qd", epoch, math.nan)
    head += g + b"\0" * (hl - fixed - len(g))
    return head + drive.astype("<f8").tobytes() + sense.astype("<f8").tobytes()


def unpack_header(payload: bytes) -> dict[str, Any]:
    """The fields the attacker reads from a real chunk (docs/wire-format.md)."""
    (_, version, hl, itemsize, unit, _, count, seq, t0, dt, p,
     omega1) = struct.unpack_from("<4sHHBBHIQdddd", payload)
    epoch = struct.unpack_from("<Q", payload, 56)[0] if version == 2 else 0
    body = np.frombuffer(payload, dtype="<f4" if itemsize == 4 else "<f8", offset=hl)
    return dict(seq=seq, t0=t0, dt=dt, p=p, omega1=omega1, unit=unit, epoch=epoch,
                drive=body[:count].astype(float), sense=body[count:].astype(float))


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


class Observer:
    """Rates of g1, the truth, the last statuses; the real g1 chunks (for the attacker)."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.rates: list[tuple[float, float, int]] = []  # (receive time, ωz, chunk seq)
        self.status: dict[str, dict[str, Any]] = {}
        self.node: dict[str, Any] = {}
        self.last_real: dict[str, Any] | None = None
        self.on_real: Any = None
        self.forged: set[int] = set()  # seqs the attacker sent (they come back to us)
        #: (receive time, seq) of the simulator's g1 chunks
        self.real_chunks: list[tuple[float, int]] = []
        self.subs = [
            session.declare_subscriber("gyro/g1/rate", self._rate),
            session.declare_subscriber("gyro/*/status", self._status),
            session.declare_subscriber("gyro/estimator/*/status", self._node),
            session.declare_subscriber("gyro/g1/signals", self._signal),
        ]

    def _rate(self, s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        with self.lock:
            self.rates.append((time.monotonic(), float(m["omega_z"]), int(m["seq"])))

    def _status(self, s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        with self.lock:
            key = m["gyro_id"] if m["node"] == "est-atk" else f"{m['node']}:{m['gyro_id']}"
            self.status[key] = m

    def _node(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.node = json.loads(s.payload.to_bytes())

    def _signal(self, s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        try:
            h = unpack_header(data)
        except struct.error:
            return
        if h["epoch"] == 0 or (self.last_real and h["epoch"] != self.last_real["epoch"]) or (
                h["seq"] in self.forged):
            return  # not the simulator's stream (our own forgeries come back too)
        with self.lock:
            self.last_real = h
            self.real_chunks.append((time.monotonic(), int(h["seq"])))
        cb = self.on_real
        if cb is not None:
            cb(h)

    def faults(self, gid: str = "g1") -> dict[str, int]:
        with self.lock:
            return dict(self.status.get(gid, {}).get("faults", {}))

    def node_faults(self) -> dict[str, int]:
        with self.lock:
            return dict(self.node.get("faults", {}))


def recovery(obs: Observer, t_last: float) -> dict[str, float | None]:
    """How soon the real stream owns g1 again after an attack's last chunk (sent at
    ``t_last``): the first g1 estimate of a simulator chunk after the last one received
    by then, counted in chunks and in the stream's seconds (a loaded estimator that lags
    shows the same figures), waited for up to :data:`COUNT_WAIT_S`; None if none came."""
    with obs.lock:
        seq_at = max((seq for t, seq in obs.real_chunks if t <= t_last), default=-1)

    def first() -> int | None:
        with obs.lock:
            return min((seq for _, _, seq in obs.rates
                        if seq > seq_at and seq not in obs.forged), default=None)
    deadline = time.monotonic() + COUNT_WAIT_S
    while first() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    got = first()
    if got is None:
        return {"recovery_s": None, "recovery_chunks": None}
    return {"recovery_s": round((got - seq_at) / RATE_HZ, 3), "recovery_chunks": got - seq_at}


#: How long a count may take to show on a status topic (a loaded machine delays both the
#: estimator's work and its status messages; an attack that shows earlier ends the wait).
COUNT_WAIT_S = 30.0


def increase(total: Any, before: int) -> int:
    """``total() - before`` once it is positive, or after :data:`COUNT_WAIT_S`."""
    deadline = time.monotonic() + COUNT_WAIT_S
    while total() <= before and time.monotonic() < deadline:
        time.sleep(0.05)
    return int(total() - before)


def wait(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit(f"attack bench: timed out waiting for {what}")
        time.sleep(0.05)


def loopback_session(listen: list[str], connect: list[str]) -> zenoh.Session:
    """A plain zenoh peer on the given loopback endpoints, without scouting."""
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def rogue_params_reply(settled: Any, gyro_id: str, epoch: int | None) -> bytes:
    """A params reply for ``gyro_id`` with the device's c2 doubled (biasing ωz ≈ × 2)."""
    bad = settled.replace(c2=2 * settled.c2)
    return json.dumps({
        "schema_version": 1, "gyro_id": gyro_id, "params": bad.model_dump(), "p": bad.p,
        "omega1_rad_s": OMEGA1, "engine": "full", "time_unit": "s",
        "dt": 2 * math.pi / (20 * OMEGA1), "samples_per_period": 20.0, "chunk": CHUNK,
        "dtype": "float32", "omega_z_profile": "const", "realtime": True,
        "node": "rogue", "stream_epoch": epoch}).encode()


def keyed_rogue_params(logs: Path, settled: Any, phase: float) -> dict[str, Any]:
    """The rogue params attack against a keyed gyro ``g9`` (simulator and estimator with
    ``--keys``): the rogue (a queryable answering c2 doubled, unsigned, and ``g9``'s
    liveliness token) answers before the simulator starts, and stays. The three meet on
    an endpoint of their own, so that the unkeyed estimator of the other attacks (which
    serves every id) neither sees g9 nor publishes for it. Returns the
    estimator's ``params_unauthenticated`` and ``params_conflict`` counts and g9's
    estimates: published, accurate (≤ 1e-3 off) and biased (> 1 % off, past the start-up
    transient flagged ``settling``). Without keys the same rogue's model is used until
    the simulator's answer conflicts with it (``rogue_params`` above)."""
    from gyro_ident.protocol.auth import write_key

    keys = logs / "keys"
    write_key(keys, "g9")
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = loopback_session([ep], [])  # the rogue's, where the keyed nodes meet
    reply = rogue_params_reply(settled, "g9", None)
    asked = threading.Event()

    def answer(q: zenoh.Query) -> None:
        asked.set()
        q.reply("gyro/g9/params", reply)

    rates: list[tuple[float, bool]] = []
    status: dict[str, Any] = {}

    def on_rate(s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        rates.append((float(m["omega_z"]), any(w["code"] == "settling"
                                               for w in m.get("warnings", []))))

    entities: list[Any] = [
        session.declare_queryable("gyro/g9/params", answer),
        session.liveliness().declare_token("gyro/g9/alive"),
        session.declare_subscriber("gyro/g9/rate", on_rate),
        session.declare_subscriber("gyro/g9/status", lambda s: status.update(
            json.loads(s.payload.to_bytes())))]
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--connect", ep, "--node-name", "est-atk3",
         "--gyro-id", "g9", "--keys", str(keys), "--status-period", "0.5",
         "--fold-check", "index", "--params-timeout", "1", "--params-retry", "1"],
        stdout=(logs / "estimator3.log").open("wb"), stderr=subprocess.STDOUT)
    sim = None
    try:
        asked.wait(COUNT_WAIT_S)  # the rogue answered first
        sim = subprocess.Popen(
            [str(BIN / "gyro-sim"), "--connect", ep, "--params", str(logs / "set5-settled.json"),
             "--gyro-id", "g9", "--keys", str(keys), "--omega1", repr(OMEGA1), "--fs",
             "20x", "--realtime", "--duration", "600s", "--chunk", str(CHUNK),
             "--node-name", "sim-g9"],
            stdout=(logs / "sim9.log").open("wb"), stderr=subprocess.STDOUT)
        deadline = time.monotonic() + COUNT_WAIT_S
        while len(rates) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(phase)
    finally:
        for proc in (sim, est):
            if proc is not None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(20)
        for e in entities:
            e.undeclare()
        session.close()
    truth = settled.omega_z
    faults = status.get("faults", {})
    return {"rogue_asked": asked.is_set(),
            "params_unauthenticated": int(faults.get("params_unauthenticated", 0)),
            "params_conflict": int(faults.get("params_conflict", 0)),
            "estimates": len(rates),
            "accurate": sum(abs(w / truth - 1) <= ACCURATE for w, _ in rates),
            "biased": sum(abs(w / truth - 1) > 0.01 for w, settling in rates
                          if not settling)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short phases (< 60 s in all)")
    ap.add_argument("--phase", type=float, default=None, metavar="S",
                    help="seconds per attack (default 3 with --quick, else 10)")
    ap.add_argument("--slow-phase", type=float, default=60.0, metavar="S",
                    help="without --quick: seconds of the slow consumer alone (default 60)")
    ap.add_argument("--flood", type=int, default=None, metavar="N",
                    help="fake ids in the id flood (default 3000 with --quick, else 10000)")
    args = ap.parse_args()
    phase = args.phase or (3.0 if args.quick else 10.0)
    n_flood = args.flood or (3000 if args.quick else 10000)
    t_wall = time.monotonic()
    ep = f"tcp/127.0.0.1:{free_port()}"
    logs = Path(tempfile.mkdtemp(prefix="attack-"))
    prm = preset("SET5")
    sol = integrate_slow_flow(prm, np.array([0.0, 80000.0]))
    settled = prm.replace(a10=float(sol.a1[-1]), a20=float(sol.a2[-1]),
                          psi10=float(sol.psi1[-1]), psi20=float(sol.psi2[-1]))
    pfile = logs / "set5-settled.json"
    pfile.write_text(json.dumps(settled.model_dump()))
    truth = settled.omega_z
    est_log = (logs / "estimator.log").open("wb")
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", ep, "--node-name", "est-atk",
         "--status-period", "0.5", "--fold-check", "index", "--max-gyros", "1000",
         "--gyro-ttl", "5", "--queue-bytes", str(QUEUE_BYTES), "--params-timeout", "1"],
        stdout=est_log, stderr=subprocess.STDOUT)
    sim = subprocess.Popen(
        [str(BIN / "gyro-sim"), "--connect", ep, "--params", str(pfile), "--gyro-id", "g1",
         "--omega1", repr(OMEGA1), "--fs", "20x", "--realtime", "--duration", "600s",
         "--chunk", str(CHUNK), "--node-name", "sim-g1"],
        stdout=(logs / "sim.log").open("wb"), stderr=subprocess.STDOUT)
    session = loopback_session(["tcp/127.0.0.1:0"], [ep])
    obs = Observer(session)
    counted: dict[str, dict[str, Any]] = {}
    result: dict[str, Any] = {}
    try:
        wait(lambda: len(obs.rates) >= 20, 90, "g1 estimates (warm-up)")
        time.sleep(1.0)  # the sim's first chunks are settled; RSS after the warm-up
        rss0 = rss_mb(est.pid)
        rss_max = [rss0]
        stop_rss = threading.Event()

        def watch_rss() -> None:
            while not stop_rss.wait(0.1):
                rss_max[0] = max(rss_max[0], rss_mb(est.pid))

        threading.Thread(target=watch_rss, daemon=True).start()
        slow = subprocess.Popen([sys.executable, "-c", SLOW_CONSUMER, ep],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t_attack = time.monotonic()
        marks: list[tuple[str, float]] = []

        def record(name: str, kind: str, before: int, where: str = "g1") -> None:
            def now() -> int:
                f = obs.faults() if where == "g1" else obs.node_faults()
                return int(f.get(kind, 0))
            counted[name] = {"status": where, "kind": kind,
                             "increase": increase(now, before)}

        def fault(kind: str) -> int:
            return int(obs.faults().get(kind, 0))

        def node_fault(kind: str) -> int:
            return int(obs.node_faults().get(kind, 0))

        real = obs.last_real
        assert real is not None
        epoch = int(real["epoch"])
        marks.append(("forged_seq", time.monotonic()))
        # 1. one forged chunk with seq 2**63 and the real epoch
        b = fault("implausible_seq")
        h = obs.last_real or real
        obs.forged.add(2**63)
        session.put("gyro/g1/signals", pack("g1", 2**63, h["t0"] + CHUNK * h["dt"], h["dt"],
                                            h["drive"], h["sense"], epoch=epoch, p=h["p"],
                                            omega1=h["omega1"]))
        time.sleep(phase)
        record("forged_seq", "implausible_seq", b)
        marks.append(("shifted", time.monotonic()))
        # 2. every real chunk re-published with seq + 1000 and the sense doubled
        b = fault("implausible_seq")
        b_conf = fault("conflicting_sources")

        def shifted(h: dict[str, Any]) -> None:
            obs.forged.add(h["seq"] + 1000)
            session.put("gyro/g1/signals", pack("g1", h["seq"] + 1000, h["t0"], h["dt"],
                                                h["drive"], 2 * h["sense"], epoch=h["epoch"],
                                                p=h["p"], omega1=h["omega1"]))

        obs.on_real = shifted
        time.sleep(phase)
        obs.on_real = None
        record("shifted", "implausible_seq", b)
        # a run of shifted chunks continues itself: refused as a second source after 3
        counted["shifted"]["increase"] += fault("conflicting_sources") - b_conf
        counted["shifted"]["kind"] = "implausible_seq+conflicting_sources"
        marks.append(("lock", time.monotonic()))
        # 2b. the lock: a forged chunk seq + 1000 with a plausible t0 (believed as a gap)
        #     and its successor 0.3 s later; the real stream must own g1 again once the
        #     forgery stops (recovery(): in chunks of the real stream)
        b = fault("conflicting_sources") + fault("out_of_order") + fault("restarts")
        h = obs.last_real or real
        for i in range(2):
            seq = h["seq"] + 1000 + i
            obs.forged.add(seq)
            session.put("gyro/g1/signals", pack(
                "g1", seq, h["t0"] + (1000 + i) * CHUNK * h["dt"], h["dt"], h["drive"],
                h["sense"], epoch=epoch, p=h["p"], omega1=h["omega1"]))
            if i == 0:
                time.sleep(0.3)
        t_lock_end = time.monotonic()
        time.sleep(phase)
        counted["lock"] = {"status": "g1", "kind": "conflicting_sources+out_of_order+restarts",
                           "increase": increase(lambda: fault("conflicting_sources") + fault(
                               "out_of_order") + fault("restarts"), b),
                           **recovery(obs, t_lock_end)}
        marks.append(("poison", time.monotonic()))
        # 2c. content poisoning: one chunk of float32's maximum continuing g1's stream (the
        #     segment's state would turn NaN and stay so: it must restart at the next chunk)
        b = fault("resets") + fault("nonfinite")
        h = obs.last_real or real
        t_poison = time.monotonic()
        obs.forged.add(h["seq"] + 1)
        huge = np.full(CHUNK, 3.4e38)
        session.put("gyro/g1/signals", pack(
            "g1", h["seq"] + 1, h["t0"] + CHUNK * h["dt"], h["dt"], huge, huge, epoch=epoch,
            p=h["p"], omega1=h["omega1"]))
        time.sleep(phase)
        counted["poison"] = {"status": "g1", "kind": "nonfinite+resets",
                             "increase": increase(lambda: fault("resets")
                                                  + fault("nonfinite"), b),
                             **recovery(obs, t_poison)}
        marks.append(("second_source", time.monotonic()))
        # 3. a second, interleaved source with another epoch
        b = fault("conflicting_sources")
        other = secrets.randbits(63) + 1
        deadline = time.monotonic() + phase
        k = 0
        while time.monotonic() < deadline:
            h = obs.last_real or real
            session.put("gyro/g1/signals", pack("g1", k, k * CHUNK * h["dt"], h["dt"],
                                                h["drive"], h["sense"], epoch=other, p=h["p"],
                                                omega1=h["omega1"]))
            k += 1
            time.sleep(1.0 / RATE_HZ)
        record("second_source", "conflicting_sources", b)
        marks.append(("replay_v1", time.monotonic()))
        # 4. a version-1 replay from seq 0
        b = fault("conflicting_sources") + fault("out_of_order")
        deadline = time.monotonic() + phase
        k = 0
        while time.monotonic() < deadline:
            h = obs.last_real or real
            session.put("gyro/g1/signals", pack("g1", k, k * CHUNK * h["dt"], h["dt"],
                                                h["drive"], h["sense"], version=1, p=h["p"],
                                                omega1=h["omega1"]))
            k += 1
            time.sleep(1.0 / RATE_HZ)
        counted["replay_v1"] = {"status": "g1", "kind": "conflicting_sources+out_of_order",
                                "increase": increase(lambda: fault("conflicting_sources")
                                                     + fault("out_of_order"), b)}
        marks.append(("rogue_params", time.monotonic()))
        # 5. a rogue params queryable (c2 doubled) answering beside the simulator's when
        #    a second estimator starts: the replies conflict, both are refused
        rogue_reply = rogue_params_reply(settled, "g1", epoch)
        queryable = session.declare_queryable(
            "gyro/g1/params", lambda q: q.reply("gyro/g1/params", rogue_reply))
        est2 = subprocess.Popen(
            [str(BIN / "gyro-estimator"), "--connect", ep, "--node-name", "est-atk2",
             "--gyro-id", "g1", "--status-period", "0.5", "--fold-check", "index",
             "--params-timeout", "1"],
            stdout=(logs / "estimator2.log").open("wb"), stderr=subprocess.STDOUT)

        def conflicts() -> int:
            with obs.lock:
                return int(obs.status.get("est-atk2:g1", {}).get("faults", {}).get(
                    "params_conflict", 0))

        deadline = time.monotonic() + max(phase, 20.0)
        while conflicts() == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        with obs.lock:
            est2_published = int(obs.status.get("est-atk2:g1", {}).get(
                "estimates_published", 0))
        counted["rogue_params"] = {"status": "est-atk2:g1", "kind": "params_conflict",
                                   "increase": conflicts(),
                                   "estimates_published": est2_published}
        est2.send_signal(signal.SIGTERM)
        est2.wait(20)
        queryable.undeclare()
        keyed = keyed_rogue_params(logs, settled, phase)
        marks.append(("id_flood", time.monotonic()))
        # 6. thousands of fake ids, one valid chunk each, as fast as possible
        b = node_fault("gyro_limit") + node_fault("evicted")
        small = np.ones(16)
        for i in range(n_flood):
            session.put(f"gyro/fake{i}/signals",
                        pack(f"fake{i}", 0, 0.0, 1e-3, small, small, epoch=7))
        time.sleep(phase)
        counted["id_flood"] = {"status": "node", "kind": "gyro_limit+evicted", "ids": n_flood,
                               "increase": increase(
                                   lambda: node_fault("gyro_limit") + node_fault("evicted"), b)}
        marks.append(("huge", time.monotonic()))
        # 7. one 100 MB payload and 8 MB chunks on fake ids
        b = node_fault("too_large")
        block = zenoh.CongestionControl.BLOCK  # else Zenoh itself drops what it cannot send
        session.put("gyro/huge/signals", b"GYSG" + b"\0" * (100 << 20),
                    congestion_control=block)
        big = np.ones(1 << 19)  # 512 Ki samples: an 8 MiB valid chunk
        for i in range(8):
            session.put(f"gyro/big{i}/signals", pack(f"big{i}", 0, 0.0, 1e-3, big, big),
                        congestion_control=block)
        time.sleep(phase)
        record("huge", "too_large", b, "node")
        if not args.quick:
            marks.append(("slow_consumer", time.monotonic()))
            time.sleep(args.slow_phase)
        slow_s = time.monotonic() - t_attack
        slow.kill()
        slow.wait(10)

        t_end = time.monotonic()
        stop_rss.set()
        # judged by chunk: the estimates of the simulator's chunks received over the
        # attacks (not by wall time: a loaded machine slows the simulator as well, and
        # an estimator that lags publishes a chunk's estimates after the window ended)
        with obs.lock:
            window = {seq: t for t, seq in obs.real_chunks if t_attack <= t <= t_end}
        last = max(window, default=0)
        t_caught = time.monotonic()
        wait(lambda: any(seq >= last for _, _, seq in obs.rates[-200:]), 120,
             "g1's estimates of the attacked span")
        lag = time.monotonic() - t_caught
        with obs.lock:
            during = [(w, window[seq]) for _, w, seq in obs.rates if seq in window]
        accurate = sum(abs(w / truth - 1.0) <= ACCURATE for w, _ in during)
        biased = sum(abs(w / truth - 1.0) > 0.01 for w, _ in during)
        expected = len(window) * PER_CHUNK
        per_attack = {}
        for (name, a), (_, b) in itertools.pairwise([*marks, ("end", t_end)]):
            chunks = sum(a <= t < b for t in window.values())
            good = sum(a <= t < b and abs(w / truth - 1.0) <= ACCURATE for w, t in during)
            per_attack[name] = round(good / max(chunks * PER_CHUNK, 1e-9), 3)
        # 8. SIGTERM during a flood of fake ids and big chunks
        flooding = threading.Event()
        flooder: threading.Thread

        def flood() -> None:
            i = 0
            while not flooding.is_set():
                session.put(f"gyro/x{i}/signals",
                            pack(f"x{i}", 0, 0.0, 1e-3, big if i % 50 == 0 else small,
                                 big if i % 50 == 0 else small))
                i += 1

        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        time.sleep(1.0)
        t_term = time.monotonic()
        est.send_signal(signal.SIGTERM)
        try:
            est.wait(timeout=30)
            shutdown = time.monotonic() - t_term
        except subprocess.TimeoutExpired:
            shutdown = math.inf
        flooding.set()
        flooder.join(5)
        result = {
            "bench": "attack", "phase_s": phase, "good_fraction": round(accurate / expected, 3),
            "good_estimates": accurate, "expected_estimates": round(expected),
            "biased": biased, "counted": counted, "good_fraction_by_attack": per_attack,
            "rogue_params_keyed": keyed,
            "catch_up_s": round(lag, 3),
            "all_counted": all(c["increase"] > 0 for c in counted.values()),
            "slow_consumer_s": round(slow_s, 1),
            "rss_growth_mb": round(rss_max[0] - rss0, 1), "rss_bound_mb": RSS_BOUND_MB,
            "shutdown_s": round(shutdown, 3), "estimator_exit": est.returncode,
            "wall_s": round(time.monotonic() - t_wall, 1), "logs": str(logs),
        }
    finally:
        for sub in obs.subs:
            sub.undeclare()
        session.close()
        for proc in (sim, est):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
        est_log.close()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
