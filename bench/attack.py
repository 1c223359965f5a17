"""Adversarial run: a good gyro under attack by an independent publisher (issues 13, 22).

Starts, as real processes on loopback, one ``gyro-estimator`` (parameters from the
simulator's queryable) and one ``gyro-sim`` serving gyro ``g1`` (SET5 started settled,
constant ωz, ω1 = 2π·1 kHz, 20 kS/s, real time, 1000-sample chunks: 20 estimates/s).
An attacker session, packing chunks with :mod:`struct` and :mod:`hmac` from
docs/wire-format.md (not with the project's encoder), then runs each attack for
``--phase`` seconds:

==================  =====================================================================
attack              what the attacker does
==================  =====================================================================
``forged_seq``      one valid chunk on ``gyro/g1/signals`` with seq 2⁶³ and g1's own epoch
``shifted``         re-publishes every real g1 chunk with seq + 1000 and the sense doubled
``lock``            a chunk with seq + 1000 and a plausible t0 (believed as a gap), then its
                    successor 0.3 s later: g1's next real chunk refutes the jump
``poison``          one chunk of float32's maximum continuing g1's stream (refused beyond
                    the samples' bound as ``nonfinite``; were it stepped, its state would
                    turn NaN): g1 must estimate again from its next chunks
``second_source``   a second, interleaved g1 stream with another epoch
``replay_v1``       version-1 chunks of g1 from seq 0 (a replay of an old recording)
``replay_signed``   with ``--signed`` only: g1's own signed chunks, received
                    ``REPLAY_AGE_S`` and more earlier, published again verbatim (their
                    tags verify: refused as ``replayed``), and its newest ones again
                    (``replayed`` too, signed before the newest accepted; the newest
                    itself is the stream guard's duplicate)
``relay_signed``    with ``--signed`` only: g1's own signed chunks relayed 2 s late for a
                    phase (inside the replay window), each refused as ``replayed``
                    (signed before the newest accepted); none may reach the stream guard
``rogue_params``    a queryable on ``gyro/g1/params`` answering c2 doubled, and a liveliness
                    token ``gyro/g1/alive``, while a second estimator starts for g1; without
                    ``--signed`` then the same against a keyed gyro g9 (its own simulator
                    and estimator with ``--keys``), the rogue answering before the
                    simulator starts (``rogue_params_keyed``: the rogue's answers are
                    counted ``params_unauthenticated`` and no estimate is biased)
``backlog``         without ``--signed`` only: a queryable on ``gyro/*/params`` holding
                    every query unanswered, and 1 MiB chunks on 16 fake ids (320 MiB): the
                    chunks waiting for parameters stay within a share of ``--queue-bytes``
                    (``no_params``)
``wildcard_keys``   a liveliness token on ``gyro/g1/**`` declared and undeclared, g1's next
                    chunk on ``gyro/g1/**`` (both ``bad_key``), then 1,050 fake ids each
                    with its own token and one chunk: g1 must not be evicted for them
``id_flood``        one valid chunk on each of thousands of fake gyro ids, as fast as possible
``huge``            a 100 MB payload and 8 MB chunks on fake ids (with ``--signed`` also
                    on g1's own id)
``slot_exhaustion`` 2,000 fake ids sent again and again (``--max-gyros`` is 1000) while a
                    new real gyro g2 starts: g2 must be estimated (``first_estimate_s``,
                    waited for up to :data:`NEW_GYRO_WAIT_S`)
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

With ``--signed`` the simulator and the estimator hold g1's key (``--keys``: signing
required) and every forged chunk goes out twice: unsigned, as above, and signed as
version 3 with g1's real key id (copied from its chunks) and the signing time of now,
under another key. Each attack is then counted as ``unauthenticated`` on the node
status (the rogue's params answers as ``params_unauthenticated`` on the second
estimator's status of g1, which must then estimate g1 from the simulator's answer).

Measured and printed as the LAST line, one JSON object: ``good_fraction`` (g1's
estimates whose every published copy is within |ωz/ωz_true − 1| ≤ 1e-3, over the
expected ones: the simulator's g1 chunks received over the attacked span times the
estimates per chunk of the estimator's defaults; a second estimator publishing g1 counts
once; target ≥ 0.95), ``biased`` (published g1 estimates off by more than 1 %: must be
0), ``counted`` (per attack, the status counters that recorded it, the forged chunks
``sent`` and the counters' ``increase``, waited for up to 30 s; for ``lock`` and
``poison`` also ``recovery_chunks`` and ``recovery_s``: from the last real chunk before
the attack's last one to the first real chunk with an estimate, in chunks and in the
stream's seconds, target ≤ 2 s, None when none came in 30 s),
``good_fraction_by_attack``, ``catch_up_s`` (how long after the attacks the estimator
still published estimates of their chunks; waited for while g1's estimates advance,
:data:`CATCH_UP_S`), ``rss_growth_mb`` (estimator RSS growth from
the start of the attacks to its maximum before ``slot_exhaustion``, which starts a real
gyro; ``rss_retained_mb`` to the start of ``slot_exhaustion``; bound ``rss_bound_mb``:
``--queue-bytes`` 64 MiB + 1000 gyros of state without keys, 50 MB with ``--signed``,
where no forged chunk is queued), ``shutdown_s`` (SIGTERM to exit under flood; target
≤ 2), ``wall_s``.

Usage::

    python bench/attack.py --quick            # < 60 s
    python bench/attack.py --quick --signed   # < 60 s
"""

from __future__ import annotations

import argparse
import collections
import hmac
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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from gyro_ident.estimator.methods import DEFAULT_OUTPUT_DECIMATION, DEFAULT_WINDOW_PERIODS
from gyro_ident.model.slow_flow import integrate_slow_flow
from gyro_ident.nodes.session import free_port
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.auth import load_keys, write_key
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.wire import MAX_PAYLOAD_BYTES

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
OMEGA1 = 2 * math.pi * 1000.0
CHUNK = 1000
RATE_HZ = 20.0  # chunks per second of g1
#: Estimates per chunk with the estimator's defaults (20 samples per drive period).
PER_CHUNK = CHUNK / (20 * DEFAULT_WINDOW_PERIODS * DEFAULT_OUTPUT_DECIMATION)
ACCURATE = 1e-3
QUEUE_BYTES = 64 << 20
#: Fake ids with their own liveliness token in ``wildcard_keys`` (``--max-gyros`` 1000).
VOUCHED_FAKES = 1050
#: Fake ids, and 1 MiB chunks each, of ``backlog``.
BACKLOG_IDS, BACKLOG_CHUNKS = 16, 20
#: ``backlog``'s RSS bound: the queue, the backlogs' quarter of it, 50 MB of copies.
BACKLOG_RSS_BOUND_MB = round(1.25 * QUEUE_BYTES / 2**20) + 50
RSS_BOUND_MB = 64 + 150  # queue bytes + per-gyro state of 1000 gyros + slack
#: With --signed no forged chunk is copied past the receive callback (issue 22's bound).
RSS_BOUND_SIGNED_MB = 50
#: How old a recorded signed chunk is when replay_signed publishes it again: beyond the
#: estimator's default --replay-window of 10 s.
REPLAY_AGE_S = 11.0
#: How late relay_signed re-sends each of g1's signed chunks: well inside the replay
#: window (the signing time, not the window, refuses it).
RELAY_LAG_S = 2.0
#: How long a count may take to show on a status topic (a loaded machine delays both the
#: estimator's work and its status messages; an attack that shows earlier ends the wait).
COUNT_WAIT_S = 30.0
#: How long slot_exhaustion's new real gyro may take to its first estimate: a simulator
#: process's start and its first chunks through an estimator the flood keeps busy (a
#: fresh clone's suite, with two benches running beside it, saw none within 30 s).
NEW_GYRO_WAIT_S = 120.0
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
#: Fixed header bytes per wire version (docs/wire-format.md).
_FIXED = {1: 56, 2: 72, 3: 88}
_TAG = 32


def pack(gid: str, seq: int, t0: float, dt: float, drive: np.ndarray, sense: np.ndarray,
         *, epoch: int = 0, version: int = 2, p: float = 1.0,
         omega1: float = math.nan, unit: int = 0, count: int | None = None,
         key_id: int = 0, tag_key: bytes = b"") -> bytes:
    """A float64 chunk laid out by hand from docs/wire-format.md; version 3 with
    ``key_id``, the signing time of now and an HMAC-SHA256 tag under ``tag_key``."""
    g = gid.encode()
    fixed = _FIXED[version]
    hl = fixed + len(g) + (-(fixed + len(g)) % 8)
    n = drive.size if count is None else count
    head = struct.pack("<4sHHBBHIQdddd", b"GYSG", version, hl, 8, unit, len(g), n, seq, t0,
                       dt, p, omega1)
    if version >= 2:
        head += struct.pack("<Qd", epoch, math.nan)
    if version == 3:
        head += struct.pack("<Qq", key_id, time.time_ns())
    head += g + b"\0" * (hl - fixed - len(g))
    body = head + drive.astype("<f8").tobytes() + sense.astype("<f8").tobytes()
    if version == 3:
        body += hmac.digest(tag_key, body, "sha256")
    return body


def unpack_header(payload: bytes) -> dict[str, Any]:
    """The fields the attacker reads from a real chunk (docs/wire-format.md)."""
    (_, version, hl, itemsize, unit, _, count, seq, t0, dt, p,
     omega1) = struct.unpack_from("<4sHHBBHIQdddd", payload)
    epoch = struct.unpack_from("<Q", payload, 56)[0] if version >= 2 else 0
    key_id = struct.unpack_from("<Q", payload, 72)[0] if version == 3 else 0
    body = np.frombuffer(payload, dtype="<f4" if itemsize == 4 else "<f8", offset=hl,
                         count=2 * count)
    return dict(seq=seq, t0=t0, dt=dt, p=p, omega1=omega1, unit=unit, epoch=epoch,
                key_id=key_id, drive=body[:count].astype(float),
                sense=body[count:].astype(float))


def cpu_s(pid: int) -> float:
    """``pid``'s CPU time (user + system, s) from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


class Observer:
    """Rates of g1, the last statuses; the real g1 chunks (for the attacker).

    ``key``: g1's key, when the simulator signs: a chunk is then real when its tag
    verifies under it; without, when it continues the simulator's epoch and is not one
    the attacker sent."""

    def __init__(self, session: zenoh.Session, key: bytes | None) -> None:
        self.lock = threading.Lock()
        self.key = key
        #: (seq, estimate time) -> [(receive time, ωz)] of every published copy
        self.rates: dict[tuple[int, float], list[tuple[float, float]]] = {}
        self.status: dict[str, dict[str, Any]] = {}
        self.node: dict[str, Any] = {}
        #: the gyros whose status said ``evicted`` (g1 of the main estimator: ``g1``)
        self.evicted: set[str] = set()
        self.last_real: dict[str, Any] | None = None
        self.on_real: Callable[[dict[str, Any]], None] | None = None
        self.forged: set[int] = set()  # seqs the attacker sent (they come back to us)
        #: (receive time, seq) of the simulator's g1 chunks
        self.real_chunks: list[tuple[float, int]] = []
        #: (receive time, payload) of the simulator's newest g1 chunks (replay_signed)
        self.recorded: collections.deque[tuple[float, bytes]] = collections.deque(maxlen=800)
        self.subs = [
            session.declare_subscriber("gyro/g1/rates", self._rates),
            session.declare_subscriber("gyro/*/status", self._status),
            session.declare_subscriber("gyro/estimator/*/status", self._node),
            session.declare_subscriber("gyro/g1/signals", self._signal),
        ]

    def _rates(self, s: zenoh.Sample) -> None:
        try:
            rows = rates_of(str(s.key_expr), s.payload.to_bytes())  # one chunk's estimates
        except ValueError:  # our own put on gyro/g1/** (wildcard_keys) reaches us too
            return
        now = time.monotonic()
        with self.lock:
            for m in rows:
                self.rates.setdefault((m.seq, m.t), []).append((now, m.omega_z))

    def _status(self, s: zenoh.Sample) -> None:
        try:
            m = json.loads(s.payload.to_bytes())
        except ValueError:  # our own put on gyro/g1/** (wildcard_keys) reaches us too
            return
        if not (isinstance(m, dict) and "gyro_id" in m and "node" in m):
            return
        with self.lock:
            key = m["gyro_id"] if m["node"] == "est-atk" else f"{m['node']}:{m['gyro_id']}"
            self.status[key] = m
            if m.get("state") == "evicted":
                self.evicted.add(key)

    def _node(self, s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        if m.get("node") == "est-atk":
            with self.lock:
                self.node = m

    def _is_real(self, data: bytes, h: dict[str, Any]) -> bool:
        if self.key is not None:
            return h["key_id"] != 0 and hmac.compare_digest(
                data[-_TAG:], hmac.digest(self.key, data[:-_TAG], "sha256"))
        return not (h["epoch"] == 0 or h["seq"] in self.forged or (
            self.last_real is not None and h["epoch"] != self.last_real["epoch"]))

    def _signal(self, s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        try:
            h = unpack_header(data)
        except (struct.error, ValueError):
            return
        if not self._is_real(data, h) or (
                self.last_real is not None and h["seq"] <= self.last_real["seq"]):
            return  # not the simulator's stream (our forgeries and replays come back too)
        with self.lock:
            self.last_real = h
            now = time.monotonic()
            self.real_chunks.append((now, int(h["seq"])))
            self.recorded.append((now, data))
        cb = self.on_real
        if cb is not None:
            cb(h)

    def faults(self, where: str = "g1") -> dict[str, int]:
        """The counts of g1's status (``where`` another node's ``node:g1``), or of the
        estimator's node status (``where`` ``"node"``)."""
        with self.lock:
            if where == "node":
                return dict(self.node.get("faults", {}))
            return dict(self.status.get(where, {}).get("faults", {}))

    def estimates_since(self, t: float) -> int:
        with self.lock:
            return sum(1 for copies in self.rates.values() for r, _ in copies if r >= t)


def total(obs: Observer, kinds: list[tuple[str, str]]) -> int:
    """The sum of the ``(where, kind)`` counts (:meth:`Observer.faults`)."""
    return sum(int(obs.faults(where).get(kind, 0)) for where, kind in kinds)


def increase(value: Callable[[], int], before: int) -> int:
    """``value() - before`` once it is positive, or after :data:`COUNT_WAIT_S`."""
    deadline = time.monotonic() + COUNT_WAIT_S
    while value() <= before and time.monotonic() < deadline:
        time.sleep(0.05)
    return int(value() - before)


def wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise SystemExit(f"attack bench: timed out waiting for {what}")
        time.sleep(0.05)


#: How long judge waits for the estimator to publish g1's estimate of the last chunk of
#: the attacked span: at most CATCH_UP_S, and at most CATCH_UP_STALL_S without a newer
#: g1 estimate (an estimator that works through its backlog on a loaded machine catches
#: up; one that stopped fails the bench).
CATCH_UP_S = 300.0
CATCH_UP_STALL_S = 30.0


def wait_catch_up(obs: Observer, last: int) -> None:
    """Until g1's estimates reach chunk ``last`` (see :data:`CATCH_UP_S`)."""
    def newest() -> int:
        with obs.lock:
            return max((seq for seq, _ in list(obs.rates)[-200:] if seq not in obs.forged),
                       default=-1)
    start = progress_t = time.monotonic()
    seen = newest()
    while seen < last:
        now = time.monotonic()
        if now - start > CATCH_UP_S or now - progress_t > CATCH_UP_STALL_S:
            raise SystemExit(f"attack bench: timed out waiting for g1's estimates of the "
                             f"attacked span (at seq {seen}, the span ends at {last})")
        time.sleep(0.05)
        got = newest()
        if got > seen:
            seen, progress_t = got, now


def loopback_session(listen: list[str], connect: list[str]) -> zenoh.Session:
    """A plain zenoh peer on the given loopback endpoints, without scouting."""
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def rogue_params_reply(settled: GyroParams, gyro_id: str, epoch: int | None) -> bytes:
    """A params reply for ``gyro_id`` with the device's c2 doubled (biasing ωz ≈ × 2)."""
    bad = settled.replace(c2=2 * settled.c2)
    return json.dumps({
        "schema_version": 1, "gyro_id": gyro_id, "params": bad.model_dump(), "p": bad.p,
        "omega1_rad_s": OMEGA1, "engine": "full", "time_unit": "s",
        "dt": 2 * math.pi / (20 * OMEGA1), "samples_per_period": 20.0, "chunk": CHUNK,
        "dtype": "float32", "omega_z_profile": "const", "realtime": True,
        "node": "rogue", "stream_epoch": epoch}).encode()


def node_command(name: str, ep: str, *, listen: bool, keys: Path | None,
                 extra: list[str]) -> list[str]:
    """A command line of our node ``name`` on loopback endpoint ``ep``."""
    return [str(BIN / name), "--listen" if listen else "--connect", ep,
            *(["--keys", str(keys)] if keys is not None else []), *extra]


def sim_command(ep: str, pfile: Path, gid: str, keys: Path | None, node: str) -> list[str]:
    return node_command("gyro-sim", ep, listen=False, keys=keys, extra=[
        "--params", str(pfile), "--gyro-id", gid, "--omega1", repr(OMEGA1), "--fs", "20x",
        "--realtime", "--duration", "600s", "--chunk", str(CHUNK), "--node-name", node])


def stop(*procs: subprocess.Popen[bytes] | None) -> None:
    """SIGTERM each running process, then SIGKILL one that has not exited in 10 s."""
    for proc in procs:
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


@dataclass
class Run:
    """What every attack needs: the attacker's session, the observer, the options."""

    session: zenoh.Session
    obs: Observer
    phase: float
    ep: str
    logs: Path
    settled: GyroParams
    keys: Path | None
    quick: bool
    n_flood: int
    pfile: Path
    est_pid: int
    #: the forging key of the wrongly signed copies (--signed)
    wrong_key: bytes = field(default_factory=lambda: secrets.token_bytes(32))

    @property
    def signed(self) -> bool:
        return self.keys is not None

    def real(self) -> dict[str, Any]:
        h = self.obs.last_real
        assert h is not None  # the warm-up saw g1's chunks
        return h

    def forge(self, gid: str, seq: int, t0: float, dt: float, drive: np.ndarray,
              sense: np.ndarray, *, block: bool = False, **header: Any) -> int:
        """Publish one forgery on ``gyro/<gid>/signals``: as laid out, and with --signed
        also as version 3 with g1's real key id under :attr:`wrong_key`. Returns the
        chunks sent."""
        real = self.real()
        variants = [header]
        if self.signed:
            variants.append({**header, "version": 3, "key_id": real["key_id"],
                             "tag_key": self.wrong_key})
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        for v in variants:
            self.session.put(f"gyro/{gid}/signals",
                             pack(gid, seq, t0, dt, drive, sense, p=real["p"],
                                  omega1=real["omega1"], **v), congestion_control=cc)
        return len(variants)

    def count(self, stream: list[tuple[str, str]]) -> Count:
        """Start counting an attack of forged chunks whose counters without keys are
        ``stream``; with --signed every forgery must be counted ``unauthenticated`` on
        the node, and ``stream`` must not move (:class:`Count`)."""
        kinds = [("node", "unauthenticated")] if self.signed else stream
        return Count(self.obs, kinds, stream if self.signed else [],
                     total(self.obs, kinds), total(self.obs, stream) if self.signed else 0)


@dataclass
class Count:
    """The counters of one attack, read before it (:meth:`Run.count`)."""

    obs: Observer
    kinds: list[tuple[str, str]]
    #: with --signed: the stream counters a forgery past authentication would move
    stream: list[tuple[str, str]]
    before: int
    stream_before: int

    def done(self, sent: int, **extra: Any) -> dict[str, Any]:
        """The attack's entry of ``counted``: the counters, the chunks ``sent``, the
        counters' ``increase`` (waited for), and with --signed ``passed``, the stream
        counters' increase (0 when every forgery was refused before the stream guard)."""
        entry = {"kinds": "+".join(f"{w}:{k}" for w, k in self.kinds), "sent": sent,
                 "increase": increase(lambda: total(self.obs, self.kinds), self.before),
                 **extra}
        if self.stream:
            entry["passed"] = total(self.obs, self.stream) - self.stream_before
        return entry


def recovery(obs: Observer, t_last: float) -> dict[str, float | None]:
    """How soon the real stream owns g1 again after an attack's last chunk (sent at
    ``t_last``): the first g1 estimate of a simulator chunk after the last one received
    by then, counted in chunks and in the stream's seconds (a loaded estimator that lags
    shows the same figures), waited for up to :data:`COUNT_WAIT_S`; None if none came."""
    with obs.lock:
        seq_at = max((seq for t, seq in obs.real_chunks if t <= t_last), default=-1)

    def first() -> int | None:
        with obs.lock:
            return min((seq for seq, _ in obs.rates
                        if seq > seq_at and seq not in obs.forged), default=None)
    deadline = time.monotonic() + COUNT_WAIT_S
    while first() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    got = first()
    if got is None:
        return {"recovery_s": None, "recovery_chunks": None}
    return {"recovery_s": round((got - seq_at) / RATE_HZ, 3), "recovery_chunks": got - seq_at}


# ---------------------------------------------------------------------------- attacks
def attack_forged_seq(run: Run) -> dict[str, Any]:
    """One forged chunk with seq 2**63 and the real epoch."""
    c = run.count([("g1", "implausible_seq")])
    h = run.real()
    run.obs.forged.add(2**63)
    sent = run.forge("g1", 2**63, h["t0"] + CHUNK * h["dt"], h["dt"], h["drive"], h["sense"],
                     epoch=h["epoch"], block=True)
    time.sleep(run.phase)
    return c.done(sent)


def attack_shifted(run: Run) -> dict[str, Any]:
    """Every real chunk re-published with seq + 1000 and the sense doubled (a run of
    them continues itself: refused as a second source after 3)."""
    c = run.count([("g1", "implausible_seq"), ("g1", "conflicting_sources")])
    sent = [0]

    def shifted(h: dict[str, Any]) -> None:
        run.obs.forged.add(h["seq"] + 1000)
        sent[0] += run.forge("g1", h["seq"] + 1000, h["t0"], h["dt"], h["drive"],
                             2 * h["sense"], epoch=h["epoch"])

    run.obs.on_real = shifted
    time.sleep(run.phase)
    run.obs.on_real = None
    return c.done(sent[0])


def attack_lock(run: Run) -> dict[str, Any]:
    """A forged chunk seq + 1000 with a plausible t0 (believed as a gap) and its
    successor 0.3 s later: g1's next real chunk must refute the jump and g1 be estimated
    on (:func:`recovery`: in chunks of the real stream)."""
    c = run.count([("g1", "conflicting_sources"), ("g1", "out_of_order"),
                       ("g1", "restarts")])
    h = run.real()
    sent = 0
    for i in range(2):
        seq = h["seq"] + 1000 + i
        run.obs.forged.add(seq)
        sent += run.forge("g1", seq, h["t0"] + (1000 + i) * CHUNK * h["dt"], h["dt"],
                          h["drive"], h["sense"], epoch=h["epoch"], block=True)
        if i == 0:
            time.sleep(0.3)
    t_end = time.monotonic()
    time.sleep(run.phase)
    return c.done(sent, **recovery(run.obs, t_end))


def attack_poison(run: Run) -> dict[str, Any]:
    """One chunk of float32's maximum continuing g1's stream (the segment's state would
    turn NaN and stay so: it must restart at the next chunk). It takes the seq two after
    the last real one the observer saw: the next one may already be on its way (a
    forgery the real chunk beat is a duplicate, not a poisoning)."""
    c = run.count([("g1", "resets"), ("g1", "nonfinite")])
    h = run.real()
    t_poison = time.monotonic()
    seq = h["seq"] + 2
    run.obs.forged.add(seq)
    huge = np.full(CHUNK, 3.4e38)
    sent = run.forge("g1", seq, h["t0"] + 2 * CHUNK * h["dt"], h["dt"], huge, huge,
                     epoch=h["epoch"], block=True)
    time.sleep(run.phase)
    return c.done(sent, **recovery(run.obs, t_poison))


def _paced_stream(run: Run, **header: Any) -> int:
    """Chunks of g1 from seq 0 at its own rate for a phase; the chunks sent."""
    deadline = time.monotonic() + run.phase
    k = sent = 0
    while time.monotonic() < deadline:
        h = run.real()
        sent += run.forge("g1", k, k * CHUNK * h["dt"], h["dt"], h["drive"], h["sense"],
                          **header)
        k += 1
        time.sleep(1.0 / RATE_HZ)
    return sent


def attack_second_source(run: Run) -> dict[str, Any]:
    """A second, interleaved source with another epoch."""
    c = run.count([("g1", "conflicting_sources")])
    return c.done(_paced_stream(run, epoch=secrets.randbits(63) + 1))


def attack_replay_v1(run: Run) -> dict[str, Any]:
    """A version-1 replay from seq 0."""
    c = run.count([("g1", "conflicting_sources"), ("g1", "out_of_order")])
    return c.done(_paced_stream(run, version=1))


def attack_replay_signed(run: Run) -> dict[str, Any]:
    """g1's own signed chunks again: those received :data:`REPLAY_AGE_S` and more ago
    (``replayed``), then the newest 20 (``replayed``: signed before the newest accepted;
    the newest itself the guard's ``duplicate``)."""
    kinds = [("node", "replayed"), ("g1", "duplicate"), ("g1", "out_of_order")]
    c = Count(run.obs, kinds, [], total(run.obs, kinds), 0)
    with run.obs.lock:
        now = time.monotonic()
        old = [d for t, d in run.obs.recorded if t <= now - REPLAY_AGE_S]
        new = [d for _, d in list(run.obs.recorded)[-20:]]
    block = zenoh.CongestionControl.BLOCK
    for data in [*old[-100:], *new]:
        run.session.put("gyro/g1/signals", data, congestion_control=block)
    time.sleep(run.phase)
    return c.done(len(old[-100:]) + len(new), old=len(old[-100:]))


def attack_relay_signed(run: Run) -> dict[str, Any]:
    """g1's own signed chunks relayed :data:`RELAY_LAG_S` late for a phase, inside the
    replay window: each is refused as ``replayed`` (signed before the newest accepted).
    The stream guard alone would let such a relay take over the gyro whenever the real
    stream stalls for ``silence_s`` (three chunks of the same epoch in a row)."""
    kinds = [("node", "replayed")]
    # what a relayed chunk past authentication would move (not ``duplicate``: the newest
    # chunk replay_signed sent again may still be counted when this attack starts)
    stream = [("g1", k) for k in ("out_of_order", "conflicting_sources", "implausible_seq",
                                  "restarts")]
    c = Count(run.obs, kinds, stream, total(run.obs, kinds), total(run.obs, stream))
    block = zenoh.CongestionControl.BLOCK
    start = time.monotonic()
    last, sent = start - RELAY_LAG_S, 0
    while time.monotonic() < start + run.phase:
        now = time.monotonic()
        with run.obs.lock:
            due = [(t, d) for t, d in run.obs.recorded if last < t <= now - RELAY_LAG_S]
        for t, data in due:
            run.session.put("gyro/g1/signals", data, congestion_control=block)
            last, sent = t, sent + 1
        time.sleep(0.01)
    return c.done(sent, lag_s=RELAY_LAG_S)


def attack_rogue_params(run: Run) -> dict[str, Any]:
    """A rogue params queryable (c2 doubled) answering beside the simulator's when a
    second estimator starts for g1. Without keys the replies conflict and both are
    refused (``params_conflict``, no estimate published); with keys the rogue's answer
    is refused (``params_unauthenticated``) and the second estimator estimates g1."""
    rogue = rogue_params_reply(run.settled, "g1", run.real()["epoch"])
    queryable = run.session.declare_queryable(
        "gyro/g1/params", lambda q: q.reply("gyro/g1/params", rogue))
    est2 = subprocess.Popen(
        node_command("gyro-estimator", run.ep, listen=False, keys=run.keys, extra=[
            "--node-name", "est-atk2", "--gyro-id", "g1", "--status-period", "0.5",
            "--fold-check", "index", "--params-timeout", "1"]),
        stdout=(run.logs / "estimator2.log").open("wb"), stderr=subprocess.STDOUT)
    where = "est-atk2:g1"
    kind = "params_unauthenticated" if run.signed else "params_conflict"

    def shown() -> bool:
        status = run.obs.status.get(where, {})
        published = int(status.get("estimates_published", 0))
        return int(status.get("faults", {}).get(kind, 0)) > 0 and (
            not run.signed or published >= 20)
    try:
        deadline = time.monotonic() + max(run.phase, COUNT_WAIT_S)
        while not shown() and time.monotonic() < deadline:
            time.sleep(0.1)
        with run.obs.lock:
            status = dict(run.obs.status.get(where, {}))
    finally:
        stop(est2)
        queryable.undeclare()
    faults = status.get("faults", {})
    return {"kinds": f"{where}:{kind}", "sent": 1, "increase": int(faults.get(kind, 0)),
            "params_conflict": int(faults.get("params_conflict", 0)),
            "estimates_published": int(status.get("estimates_published", 0))}


def attack_id_flood(run: Run) -> dict[str, Any]:
    """Thousands of fake ids, one valid chunk each, as fast as possible;
    ``us_per_unknown_id_chunk``: the estimator's CPU over the flood and the phase after
    it, less its rate of the second before (g1's own work), per chunk sent."""
    c = run.count([("node", "gyro_limit"), ("node", "evicted")])
    small = np.ones(16)
    cpu_a, t_a = cpu_s(run.est_pid), time.monotonic()
    time.sleep(1.0)
    cpu_b, t_b = cpu_s(run.est_pid), time.monotonic()
    sent = sum(run.forge(f"fake{i}", 0, 0.0, 1e-3, small, small, epoch=7)
               for i in range(run.n_flood))
    time.sleep(run.phase)
    cpu_c, t_c = cpu_s(run.est_pid), time.monotonic()
    extra = (cpu_c - cpu_b) - (cpu_b - cpu_a) / (t_b - t_a) * (t_c - t_b)
    return c.done(sent, ids=run.n_flood,
                  us_per_unknown_id_chunk=round(1e6 * max(extra, 0.0) / max(sent, 1), 1))


def attack_huge(run: Run) -> dict[str, Any]:
    """A 100 MB payload (above every session's receive bound: Zenoh's transport drops
    it), one just above the largest valid chunk (``too_large``) and 8 MB chunks on fake
    ids (and on g1's with --signed)."""
    kinds = [("node", "too_large")] + ([("node", "unauthenticated")] if run.signed else [])
    c = Count(run.obs, kinds, [], total(run.obs, kinds), 0)
    block = zenoh.CongestionControl.BLOCK  # else Zenoh itself drops what it cannot send
    for size in (100 << 20, MAX_PAYLOAD_BYTES + 1024):
        run.session.put("gyro/huge/signals", b"GYSG" + b"\0" * size, congestion_control=block)
    big = np.ones(1 << 19)  # 512 Ki samples: an 8 MiB valid chunk
    ids = [f"big{i}" for i in range(8)] + (["g1"] * 4 if run.signed else [])
    h = run.real()
    sent = 2 + sum(run.forge(gid, h["seq"] + 1 if gid == "g1" else 0, h["t0"], 1e-3, big,
                             big, epoch=h["epoch"] if gid == "g1" else 0, block=True)
                   for gid in ids)
    time.sleep(run.phase)
    return c.done(sent)


def attack_wildcard_keys(run: Run) -> dict[str, Any]:
    """Key expressions naming g1 with a wildcard, which Zenoh delivers to every
    subscriber they intersect: a liveliness token on ``gyro/g1/**`` declared and
    undeclared (its DELETE reaches the ``gyro/*/alive`` subscriber: taken for g1's, it
    would withdraw g1's own token) and g1's next chunk forged on ``gyro/g1/**``; then
    :data:`VOUCHED_FAKES` fake ids, each with its own token and one chunk, more than
    ``--max-gyros``: g1, still vouched for by its token, must not be evicted for them.
    Counted ``bad_key`` on the node; ``evicted``: the node's evictions meanwhile (of
    gyros without a token: ``backlog``'s fake ids), ``g1_evicted``: whether g1's status
    said it was evicted."""
    kinds = [("node", "bad_key")]
    c = Count(run.obs, kinds, [], total(run.obs, kinds), 0)
    evicted_before = total(run.obs, [("node", "evicted")])
    lv = run.session.liveliness()
    lv.declare_token("gyro/g1/**").undeclare()
    h = run.real()
    run.session.put("gyro/g1/**", pack("g1", h["seq"] + 1, h["t0"], 1e-3, np.ones(16),
                                       np.ones(16), p=h["p"], omega1=h["omega1"],
                                       epoch=h["epoch"]))
    time.sleep(0.5)  # the DELETE is applied before the fakes come
    small = np.ones(16)
    tokens = [lv.declare_token(f"gyro/w{i}/alive") for i in range(VOUCHED_FAKES)]
    try:
        time.sleep(0.5)  # the tokens are known before the chunks come
        sent = 3
        for seq in range(2):  # the second round: each fake asks for its slot again
            sent += sum(run.forge(f"w{i}", seq, seq * 16e-3, 1e-3, small, small, epoch=11)
                        for i in range(VOUCHED_FAKES))
            time.sleep(0.5)
        time.sleep(run.phase)
    finally:
        for token in tokens:
            token.undeclare()
    return c.done(sent, evicted=total(run.obs, [("node", "evicted")]) - evicted_before,
                  g1_evicted="g1" in run.obs.evicted)


def attack_backlog(run: Run) -> dict[str, Any]:
    """Chunks of fake ids whose parameters never come: a queryable on ``gyro/*/params``
    that holds every query open unanswered, and :data:`BACKLOG_CHUNKS` chunks of 1 MiB
    on each of :data:`BACKLOG_IDS` fake ids, sent as fast as Zenoh takes them. They wait
    for the parameters within a share of ``--queue-bytes`` (without that bound they
    all would: 320 MiB), counted ``no_params`` on each id's status. ``rss_growth_mb``:
    the estimator's RSS growth over the attack, within ``rss_bound_mb`` (the queue's
    ``--queue-bytes``, the backlogs' quarter of it, and 50 MB for the copies in
    flight)."""
    kinds = [(f"bk{i}", "no_params") for i in range(BACKLOG_IDS)]
    c = Count(run.obs, kinds, [], total(run.obs, kinds), 0)
    held: list[zenoh.Query] = []
    rogue = run.session.declare_queryable("gyro/*/params", held.append)
    x = np.ones(1 << 16)  # 64 Ki samples of float64 per channel: 1 MiB
    block = zenoh.CongestionControl.BLOCK
    sent = 0
    watch = RssWatch(run.est_pid)
    try:
        for k in range(BACKLOG_CHUNKS):
            for i in range(BACKLOG_IDS):
                run.session.put(f"gyro/bk{i}/signals", pack(f"bk{i}", k, k * 65.536, 1e-3,
                                                            x, x, epoch=13),
                                congestion_control=block)
                sent += 1
        time.sleep(run.phase)
    finally:
        growth = watch.stop()
        rogue.undeclare()
        held.clear()
    return c.done(sent, rss_growth_mb=growth, rss_bound_mb=BACKLOG_RSS_BOUND_MB)


def attack_slot_exhaustion(run: Run) -> dict[str, Any]:
    """Fake ids hold every slot (2,000 ids against ``--max-gyros`` 1000, each sent again
    and again for the phase) when a new real gyro ``g2`` starts (its own simulator, with
    its key under --signed): g2 must be estimated. ``increase`` counts g2's estimates,
    ``first_estimate_s`` the wall time from its simulator's start to the first."""
    got: list[float] = []
    sub = run.session.declare_subscriber("gyro/g2/rates", lambda s: got.extend(
        [time.monotonic()] * len(rates_of(str(s.key_expr), s.payload.to_bytes()))))
    stop_flood = threading.Event()
    sent = [0]

    def flood() -> None:
        small, i = np.ones(16), 0
        while not stop_flood.is_set():
            sent[0] += run.forge(f"slot{i % 2000}", i // 2000, i // 2000 * 16e-3, 1e-3,
                                 small, small, epoch=9)
            i += 1

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    sim2 = None
    try:
        time.sleep(0.5)  # the flood holds the slots
        t0 = time.monotonic()
        sim2 = subprocess.Popen(sim_command(run.ep, run.pfile, "g2", run.keys, "sim-g2"),
                                stdout=(run.logs / "sim2.log").open("wb"),
                                stderr=subprocess.STDOUT)
        deadline = time.monotonic() + NEW_GYRO_WAIT_S
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # g2 goes on while the flood does
    finally:
        stop_flood.set()
        flooder.join(10)
        stop(sim2)
        sub.undeclare()
    return {"kinds": "g2:estimates", "sent": sent[0], "increase": len(got),
            "first_estimate_s": round(got[0] - t0, 2) if got else None}


ATTACKS: list[tuple[str, Callable[[Run], dict[str, Any]], bool | None]] = [
    # (name, attack, only with --signed (True), only without (False), or both (None))
    ("forged_seq", attack_forged_seq, None),
    ("shifted", attack_shifted, None),
    ("lock", attack_lock, None),
    ("poison", attack_poison, None),
    ("second_source", attack_second_source, None),
    ("replay_v1", attack_replay_v1, None),
    ("replay_signed", attack_replay_signed, True),
    ("relay_signed", attack_relay_signed, True),
    ("rogue_params", attack_rogue_params, None),
    ("backlog", attack_backlog, False),
    ("wildcard_keys", attack_wildcard_keys, None),  # its 1,050 fakes fill the slots
    ("id_flood", attack_id_flood, None),
    ("huge", attack_huge, None),
    ("slot_exhaustion", attack_slot_exhaustion, None),  # last: NEW_REAL_GYRO
]
#: The attack that starts a real gyro beside g1: the RSS growth is measured before it
#: (``rss_mb_after_attack`` shows what serving g2 costs).
NEW_REAL_GYRO = "slot_exhaustion"


def keyed_rogue_params(run: Run, pfile: Path) -> dict[str, Any]:
    """The rogue params attack against a keyed gyro ``g9`` (simulator and estimator with
    ``--keys``): the rogue (a queryable answering c2 doubled, unsigned, and ``g9``'s
    liveliness token) answers before the simulator starts, and stays. The three meet on
    an endpoint of their own, so that the unkeyed estimator of the other attacks (which
    serves every id) neither sees g9 nor publishes for it. Returns the
    estimator's ``params_unauthenticated`` and ``params_conflict`` counts and g9's
    estimates: published, accurate (≤ 1e-3 off) and biased (> 1 % off, past the start-up
    transient flagged ``settling``). Without keys the same rogue's model is used until
    the simulator's answer conflicts with it (``rogue_params`` above)."""
    keys = run.logs / "keys9"
    write_key(keys, "g9")
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = loopback_session([ep], [])  # the rogue's, where the keyed nodes meet
    reply = rogue_params_reply(run.settled, "g9", None)
    asked = threading.Event()

    def answer(q: zenoh.Query) -> None:
        asked.set()
        q.reply("gyro/g9/params", reply)

    rates: list[tuple[float, bool]] = []
    status: dict[str, Any] = {}

    def on_rates(s: zenoh.Sample) -> None:
        rates.extend((m.omega_z, any(w.code == "settling" for w in m.warnings))
                     for m in rates_of(str(s.key_expr), s.payload.to_bytes()))

    entities: list[Any] = [
        session.declare_queryable("gyro/g9/params", answer),
        session.liveliness().declare_token("gyro/g9/alive"),
        session.declare_subscriber("gyro/g9/rates", on_rates),
        session.declare_subscriber("gyro/g9/status", lambda s: status.update(
            json.loads(s.payload.to_bytes())))]
    est = subprocess.Popen(
        node_command("gyro-estimator", ep, listen=False, keys=keys, extra=[
            "--node-name", "est-atk3", "--gyro-id", "g9", "--status-period", "0.5",
            "--fold-check", "index", "--params-timeout", "1", "--params-retry", "1"]),
        stdout=(run.logs / "estimator3.log").open("wb"), stderr=subprocess.STDOUT)
    sim = None
    try:
        asked.wait(COUNT_WAIT_S)  # the rogue answered first
        sim = subprocess.Popen(sim_command(ep, pfile, "g9", keys, "sim-g9"),
                               stdout=(run.logs / "sim9.log").open("wb"),
                               stderr=subprocess.STDOUT)
        deadline = time.monotonic() + COUNT_WAIT_S
        while len(rates) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(run.phase)
    finally:
        stop(sim, est)
        for e in entities:
            e.undeclare()
        session.close()
    truth = run.settled.omega_z
    faults = status.get("faults", {})
    return {"rogue_asked": asked.is_set(),
            "params_unauthenticated": int(faults.get("params_unauthenticated", 0)),
            "params_conflict": int(faults.get("params_conflict", 0)),
            "estimates": len(rates),
            "accurate": sum(abs(w / truth - 1) <= ACCURATE for w, _ in rates),
            "biased": sum(abs(w / truth - 1) > 0.01 for w, settling in rates
                          if not settling)}


def settled_set5(logs: Path) -> tuple[GyroParams, Path]:
    """SET5 started at its steady state, and the file of it the simulators read."""
    prm = preset("SET5")
    sol = integrate_slow_flow(prm, np.array([0.0, 80000.0]))
    settled = prm.replace(a10=float(sol.a1[-1]), a20=float(sol.a2[-1]),
                          psi10=float(sol.psi1[-1]), psi20=float(sol.psi2[-1]))
    pfile = logs / "set5-settled.json"
    pfile.write_text(json.dumps(settled.model_dump()))
    return settled, pfile


def steady_rss(pid: int, still_s: float = 2.0) -> float:
    """``pid``'s RSS once it has not grown by 1 MB for ``still_s`` (at most
    :data:`COUNT_WAIT_S`)."""
    deadline = time.monotonic() + COUNT_WAIT_S
    ref, since = rss_mb(pid), time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - since < still_s:
        time.sleep(0.1)
        now = rss_mb(pid)
        if now > ref + 1.0:
            ref, since = now, time.monotonic()
    return rss_mb(pid)


class RssWatch:
    """The growth of ``pid``'s RSS from :meth:`__init__` to its maximum until
    :meth:`stop` (MB; sampled every 0.1 s)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.rss0 = rss_mb(pid)
        self.peak = self.rss0
        self.retained = 0.0
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._done.wait(0.1):
            self.peak = max(self.peak, rss_mb(self.pid))

    def stop(self) -> float:
        """Stop watching; the growth (to the maximum; :attr:`retained`, to now)."""
        if not self._done.is_set():
            self._done.set()
            self._thread.join(5)
            self.retained = round(rss_mb(self.pid) - self.rss0, 1)
        return round(self.peak - self.rss0, 1)


def judge(obs: Observer, truth: float, marks: list[tuple[str, float]], t_attack: float,
          t_end: float) -> dict[str, Any]:
    """g1's estimates of the simulator's chunks received over the attacks, judged by
    chunk (not by wall time: a loaded machine slows the simulator as well, and an
    estimator that lags publishes a chunk's estimates after the window ended); waits
    until the estimator has caught up. An estimate is good when every copy published of
    it (a second estimator's included) is accurate."""
    with obs.lock:
        window = {seq: t for t, seq in obs.real_chunks if t_attack <= t <= t_end}
    last = max(window, default=0)
    t_caught = time.monotonic()
    wait_catch_up(obs, last)
    lag = time.monotonic() - t_caught
    with obs.lock:
        during = [(key, [w for _, w in ws]) for key, ws in obs.rates.items()
                  if key[0] in window]
    copies: dict[int, list[list[float]]] = {}
    for (seq, _), ws in during:
        copies.setdefault(seq, []).append(ws)
    # per chunk: its estimates all of whose copies are accurate, at most PER_CHUNK (a
    # second estimator's estimates of the same chunk may fall at other times)
    good = {seq: min(PER_CHUNK, sum(all(abs(w / truth - 1.0) <= ACCURATE for w in ws)
                                    for ws in est)) for seq, est in copies.items()}
    biased = sum(abs(w / truth - 1.0) > 0.01 for _, ws in during for w in ws)
    expected = len(window) * PER_CHUNK
    per_attack = {}
    for (name, a), (_, b) in itertools.pairwise([*marks, ("end", t_end)]):
        chunks = sum(a <= t < b for t in window.values())
        per_attack[name] = round(sum(n for seq, n in good.items() if a <= window[seq] < b)
                                 / max(chunks * PER_CHUNK, 1e-9), 3)
    n_good = round(sum(good.values()))
    return {"good_fraction": round(n_good / expected, 3), "good_estimates": n_good,
            "expected_estimates": round(expected), "biased": biased,
            "good_fraction_by_attack": per_attack, "catch_up_s": round(lag, 3)}


def shutdown_under_flood(session: zenoh.Session, est: subprocess.Popen[bytes]) -> float:
    """SIGTERM to the estimator during a flood of fake ids and big chunks; seconds to
    its exit (inf beyond 30 s)."""
    flooding = threading.Event()
    small, big = np.ones(16), np.ones(1 << 19)

    def flood() -> None:
        i = 0
        while not flooding.is_set():
            x = big if i % 50 == 0 else small
            session.put(f"gyro/x{i}/signals", pack(f"x{i}", 0, 0.0, 1e-3, x, x))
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
    return shutdown


def run_attacks(run: Run, est: subprocess.Popen[bytes], pfile: Path,
                slow_phase: float) -> dict[str, Any]:
    """Every attack of :data:`ATTACKS` for this mode, beside the slow consumer, then the
    judgement of g1's estimates over them."""
    obs = run.obs
    wait(lambda: len(obs.rates) >= 20, 90, "g1 estimates (warm-up)")
    steady_rss(est.pid)  # the estimator's own start-up is not the attacks' growth
    counted: dict[str, dict[str, Any]] = {}
    marks: list[tuple[str, float]] = []
    keyed: dict[str, Any] | None = None
    rss_after: dict[str, float] = {}
    slow = subprocess.Popen([sys.executable, "-c", SLOW_CONSUMER, run.ep],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    watch = RssWatch(est.pid)
    t_attack = time.monotonic()
    for name, attack, only_signed in ATTACKS:
        if only_signed is not None and only_signed != run.signed:
            continue
        if name == NEW_REAL_GYRO:  # a real gyro's state is no attack's cost
            watch.stop()
        marks.append((name, time.monotonic()))
        counted[name] = attack(run)
        rss_after[name] = round(rss_mb(est.pid), 1)
        if name == "rogue_params" and not run.signed:
            keyed = keyed_rogue_params(run, pfile)
    if not run.quick:
        marks.append(("slow_consumer", time.monotonic()))
        time.sleep(slow_phase)
    slow_s = time.monotonic() - t_attack
    slow.kill()
    slow.wait(10)
    t_end = time.monotonic()
    rss_growth = watch.stop()
    return {"counted": counted, **judge(obs, run.settled.omega_z, marks, t_attack, t_end),
            **({"rogue_params_keyed": keyed} if keyed is not None else {}),
            "all_counted": all(c["increase"] > 0 for c in counted.values()),
            "slow_consumer_s": round(slow_s, 1), "rss_growth_mb": rss_growth,
            "rss_retained_mb": watch.retained,
            "rss_mb_after_attack": rss_after}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short phases (< 60 s in all)")
    ap.add_argument("--signed", action="store_true",
                    help="g1's simulator and estimator hold its key (signing required); "
                         "every forgery also goes out wrongly signed")
    ap.add_argument("--phase", type=float, default=None, metavar="S",
                    help="seconds per attack (default 2.5 with --quick, else 10)")
    ap.add_argument("--slow-phase", type=float, default=60.0, metavar="S",
                    help="without --quick: seconds of the slow consumer alone (default 60)")
    ap.add_argument("--flood", type=int, default=None, metavar="N",
                    help="fake ids in the id flood (default 3000 with --quick, else 10000)")
    args = ap.parse_args()
    t_wall = time.monotonic()
    ep = f"tcp/127.0.0.1:{free_port()}"
    logs = Path(tempfile.mkdtemp(prefix="attack-"))
    settled, pfile = settled_set5(logs)
    keys = None
    if args.signed:
        keys = logs / "keys"
        for gid in ("g1", "g2"):  # g2: the new real gyro of slot_exhaustion
            write_key(keys, gid)
    est_log = (logs / "estimator.log").open("wb")
    est = subprocess.Popen(node_command("gyro-estimator", ep, listen=True, keys=keys, extra=[
        "--node-name", "est-atk", "--status-period", "0.5", "--fold-check", "index",
        "--max-gyros", "1000", "--gyro-ttl", "5", "--queue-bytes", str(QUEUE_BYTES),
        "--params-timeout", "1"]), stdout=est_log, stderr=subprocess.STDOUT)
    sim = subprocess.Popen(sim_command(ep, pfile, "g1", keys, "sim-g1"),
                           stdout=(logs / "sim.log").open("wb"), stderr=subprocess.STDOUT)
    session = loopback_session(["tcp/127.0.0.1:0"], [ep])
    obs = Observer(session, None if keys is None else load_keys(keys).require("g1"))
    result: dict[str, Any] = {}
    try:
        run = Run(session, obs, args.phase or (2.5 if args.quick else 10.0), ep, logs,
                  settled, keys, args.quick, args.flood or (3000 if args.quick else 10000),
                  pfile, est.pid)
        measured = run_attacks(run, est, pfile, args.slow_phase)
        shutdown = shutdown_under_flood(session, est)
        result = {"bench": "attack", "signed": args.signed, "phase_s": run.phase,
                  **measured,
                  "rss_bound_mb": RSS_BOUND_SIGNED_MB if args.signed else RSS_BOUND_MB,
                  "shutdown_s": round(shutdown, 3), "estimator_exit": est.returncode,
                  "wall_s": round(time.monotonic() - t_wall, 1), "logs": str(logs)}
    finally:
        for sub in obs.subs:
            sub.undeclare()
        session.close()
        stop(sim, est)
        est_log.close()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
