"""Estimator throughput and latency: kernel in-process, end to end through Zenoh.

``python bench/estimator_throughput.py --quick`` (under 60 s) prints a JSON object as
its last line:

``kernel_msps``
    Demodulation + identification (:func:`demod_step` + :func:`identify`), in process,
    one thread, on pre-generated float64 chunks of ``kernel_chunk`` samples per
    channel: million samples (per channel) per second per core. ``pipeline_msps`` is
    the whole per-gyro :func:`step` (Kalman, warnings with ``fold_check="index"``,
    messages models) on the same chunks, at the e2e window.
``pipeline_us_per_chunk``
    The fleet's case (``bench/fleet_load.py``): SET5 at 20 samples per drive period in
    1000-sample chunks, the estimator's defaults (dynamic method, 5-period blocks, every
    2nd published: five estimates per chunk, ``fold_check="index"``); µs per chunk of
    :func:`step` alone (best of three passes over 400 chunks), and ``node_path_us_per_chunk``
    of what the node does per chunk without Zenoh: wire decode, stream guard, the step
    and the chunk's JSON rate batch (``rate_batch``: one ``gyro/<id>/rates`` payload of
    its estimates), publishing excluded.
``e2e_msps``
    A source process publishes pre-generated float32 chunks (reliable, congestion
    control BLOCK, as fast as possible) to a ``gyro-estimator`` process over loopback
    TCP; the figure is the estimator's own consumption rate, Δ``samples_ok`` over
    Δ``uptime_s`` of its status messages while the stream flows (window
    ``e2e_window_periods``). ``e2e_msps_window50`` is the same at the default
    50-period window (one estimate per 1000 samples: per-estimate cost dominates).
``latency_p99_ms``
    A paced source (real time, ω1 given: one 50-period window = ``window_ms`` per
    chunk, each chunk completing exactly one window) against the same estimator: the
    99th percentile of (estimate publish time − publish time of the chunk that
    completed it), wall clock, both from the attachment of the ``gyro/<id>/rates``
    sample that carries it (one per chunk, here with one estimate each). Nothing is
    subtracted; the averaging window itself is reported as ``window_ms``.

``python bench/estimator_throughput.py --source ...`` is the source process (used
internally). Ports: 17780-17789.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PORT = 17780
SPP = 20  # samples per drive period
DTAU = 2.0 * math.pi / SPP


def pregenerate(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """n samples of settled SET5 from (10)-(11) (periodic: n multiple of SPP)."""
    from gyro_ident.params import preset
    from gyro_ident.sim.simulation import SimConfig, simulate

    cfg = SimConfig(params=preset("SET5"), engine="full", samples_per_period=float(SPP),
                    seed=seed, dtype="float32")
    settle = 30 * SPP * 1000  # 30000 periods ≈ 47 relaxation times 2/c
    c = simulate(cfg, "bench", settle + n)
    return c.drive[settle:].copy(), c.sense[settle:].copy()


# --------------------------------------------------------------------------- kernel

def kernel(drive: np.ndarray, sense: np.ndarray, chunk: int, window: float,
           repeats: int) -> float:
    from gyro_ident.estimator.demodulation.demod import demod_init, demod_step
    from gyro_ident.estimator.demodulation.identify import identify
    from gyro_ident.params import preset

    prm = preset("SET5")
    d64, s64 = drive.astype(np.float64), sense.astype(np.float64)
    best = math.inf
    for _ in range(repeats + 1):  # the first pass compiles / warms caches
        st = demod_init(prm.p, DTAU, 0.0, window)
        t = time.perf_counter()
        for i in range(0, d64.size, chunk):
            st, b = demod_step(st, d64[i:i + chunk], s64[i:i + chunk])
            identify(b.a1, b.a2, b.psi1 - b.psi2, prm)
        best = min(best, time.perf_counter() - t)
    return d64.size / best / 1e6


def pipeline(drive: np.ndarray, sense: np.ndarray, chunk: int, window: float) -> float:
    from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
    from gyro_ident.params import preset

    cfg = EstimatorConfig.model_validate({"params": preset("SET5"), "window_periods": window,
                                          "warnings": {"fold_check": "index"}})
    best = math.inf
    for _ in range(2):
        st = initial_state("bench")
        t = time.perf_counter()
        for k, i in enumerate(range(0, drive.size, chunk)):
            st, _ = step(st, Chunk(gyro_id="bench", seq=k, t0=i * DTAU, dt=DTAU,
                                   time_unit="tau", drive=drive[i:i + chunk],
                                   sense=sense[i:i + chunk]), cfg)
        best = min(best, time.perf_counter() - t)
    return drive.size / best / 1e6


def per_chunk(drive: np.ndarray, sense: np.ndarray, chunk: int = 1000,
              n_chunks: int = 400) -> dict[str, float]:
    """µs per chunk of the pure step and of the node's path without Zenoh (defaults)."""
    from gyro_ident.estimator.pipeline import EstimatorConfig, initial_state, step
    from gyro_ident.params import preset
    from gyro_ident.protocol.rates import rate_batch
    from gyro_ident.protocol.stream import StreamState, guard
    from gyro_ident.protocol.wire import decode_signals, encode_signals

    cfg = EstimatorConfig.model_validate({"params": preset("SET5"),
                                          "warnings": {"fold_check": "index"}})
    payloads = [encode_signals(gyro_id="bench", seq=k, t0=k * chunk * DTAU, dt=DTAU,
                               time_unit="tau", drive=drive[k * chunk:(k + 1) * chunk],
                               sense=sense[k * chunk:(k + 1) * chunk], p=1.0,
                               dtype="float32", publish_time_unix_s=1.0)
                for k in range(n_chunks)]
    decoded = [decode_signals(pl, att) for pl, att in payloads]

    def pure() -> None:
        st = initial_state("bench")
        for c in decoded:
            st, _ = step(st, c, cfg)

    def node_path() -> None:
        st, stream = initial_state("bench"), StreamState()
        for pl, att in payloads:
            c = decode_signals(pl, att, key="gyro/bench/signals")
            stream, _ = guard(stream, c, time.monotonic())
            st, estimates = step(st, c, cfg)
            if estimates:
                rate_batch("bench", estimates)

    out = {}
    for name, fn in (("pipeline_us_per_chunk", pure), ("node_path_us_per_chunk", node_path)):
        fn()  # compiles / warms caches
        best = math.inf
        for _ in range(3):
            t = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t)
        out[name] = round(best / n_chunks * 1e6, 1)
    return out


# --------------------------------------------------------------------------- source

def source(argv: list[str]) -> int:
    """The source process: publish pre-generated chunks, patched seq/t0 only."""
    import zenoh

    from gyro_ident.nodes.session import add_zenoh_args, open_session
    from gyro_ident.protocol.wire import encode_signals

    ap = argparse.ArgumentParser()
    ap.add_argument("--gyro-id", required=True)
    ap.add_argument("--chunk", type=int, required=True)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--omega1", type=float, default=None)
    ap.add_argument("--paced", action="store_true")
    add_zenoh_args(ap)
    args = ap.parse_args(argv)
    drive, sense = pregenerate(args.chunk)
    unit = "s" if args.omega1 else "tau"
    dt = DTAU / args.omega1 if args.omega1 else DTAU
    payload, _ = encode_signals(gyro_id=args.gyro_id, seq=0, t0=0.0, dt=dt, time_unit=unit,
                                drive=drive, sense=sense, p=1.0, omega1_rad_s=args.omega1,
                                dtype="float32")
    buf = bytearray(payload)
    session = open_session(args)
    pub = session.declare_publisher(f"gyro/{args.gyro_id}/signals",
                                    congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    deadline = time.monotonic() + 20.0
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # the estimator's params are local (--params): nothing else to wait for
    period = args.chunk * dt if args.paced else 0.0
    start = time.monotonic()
    seq = 0
    while time.monotonic() - start < args.seconds:
        struct.pack_into("<Qd", buf, 16, seq, seq * args.chunk * dt)  # seq, t0 (wire.py)
        pub.put(bytes(buf), attachment=struct.pack("<4sd", b"GYTA", time.time()))
        seq += 1
        if period:
            due = start + seq * period
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    sys.stdout.write(f"{seq}\n")
    pub.undeclare()
    time.sleep(0.2)
    session.close()
    return 0


# --------------------------------------------------------------------------- e2e

class Watch:
    """Collects the estimator's status and rate batch samples for one gyro."""

    def __init__(self, session: Any, gyro_id: str) -> None:
        from gyro_ident.nodes.estimator import decode_rate_attachment

        self._decode = decode_rate_attachment
        self.status: list[tuple[float, int]] = []  # (uptime_s, samples_ok)
        self.latency_s: list[float] = []
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(f"gyro/{gyro_id}/status", self.on_status),
                     session.declare_subscriber(f"gyro/{gyro_id}/rates", self.on_rates)]

    def on_status(self, sample: Any) -> None:
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.status.append((float(d["uptime_s"]), int(d["samples_ok"])))

    def on_rates(self, sample: Any) -> None:
        att = sample.attachment
        times = self._decode(None if att is None else att.to_bytes())
        if times is not None:
            with self.lock:
                self.latency_s.append(times[1] - times[0])

    def consumption_msps(self) -> float:
        with self.lock:
            st = sorted(self.status)
        flowing = [(t, n) for t, n in st if n > 0]
        # from the first status with samples to the first one showing the final count
        if len(flowing) < 2:
            return 0.0
        final = flowing[-1][1]
        t_end = min(t for t, n in flowing if n == final)
        t0, n0 = flowing[0]
        return (final - n0) / (t_end - t0) / 1e6 if t_end > t0 else 0.0

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def run_source(gyro: str, chunk: int, seconds: float, *extra: str) -> int:
    res = subprocess.run([sys.executable, __file__, "--source", "--gyro-id", gyro,
                          "--chunk", str(chunk), "--seconds", str(seconds),
                          "--connect", f"tcp/127.0.0.1:{PORT}", *extra],
                         capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        raise RuntimeError(f"source failed: {res.stderr[-2000:]}")
    return int(res.stdout.split()[-1])


def settle_watch(w: Watch, timeout: float = 20.0) -> None:
    """Wait until the status counts stop moving."""
    last, stable_since = -1, time.monotonic()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with w.lock:
            n = w.status[-1][1] if w.status else 0
        if n == 0:
            stable_since = time.monotonic()
        if n != last:
            last, stable_since = n, time.monotonic()
        elif time.monotonic() - stable_since > 0.8:
            return
        time.sleep(0.1)


def start_estimator(window: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", f"tcp/127.0.0.1:{PORT}", "--params", "SET5",
         "--fold-check", "index", "--window-periods", str(window), "--status-period", "0.1",
         "--node-name", "est-bench"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def connect() -> Any:
    from gyro_ident.nodes.session import add_zenoh_args, open_session

    ap = argparse.ArgumentParser()
    add_zenoh_args(ap)
    return open_session(ap.parse_args(["--connect", f"tcp/127.0.0.1:{PORT}"]))


def wait_ready(session: Any, est: subprocess.Popen[str], timeout: float = 300.0) -> None:
    """Wait for the estimator's first node status: it declares its subscribers after its
    kernel warm-up (seconds on a fresh numba cache: possibly longer than the source's
    wait for a subscriber)."""
    up = threading.Event()
    sub = session.declare_subscriber("gyro/estimator/est-bench/status", lambda _s: up.set())
    try:
        deadline = time.monotonic() + timeout
        while not up.wait(0.2):
            if est.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"gyro-estimator not ready (exit {est.poll()})")
    finally:
        sub.undeclare()


def e2e(window: float, chunk: int, seconds: float, paced_omega1: float | None = None,
        paced_chunk: int = 0) -> dict[str, Any]:
    est = start_estimator(window)
    session = connect()
    out: dict[str, Any] = {}
    try:
        wait_ready(session, est)
        w = Watch(session, "flood")
        sent = run_source("flood", chunk, seconds)
        settle_watch(w)
        out["e2e_msps"] = w.consumption_msps()
        out["chunks_sent"] = sent
        out["latency_flood_p99_ms"] = (float(np.percentile(w.latency_s, 99)) * 1e3
                                       if w.latency_s else None)
        w.close()
        if paced_omega1:
            lat = Watch(session, "paced")
            run_source("paced", paced_chunk, seconds, "--omega1", str(paced_omega1),
                       "--paced")
            settle_watch(lat)
            arr = np.array(lat.latency_s)
            out["latency_n"] = int(arr.size)
            out["latency_p50_ms"] = float(np.percentile(arr, 50)) * 1e3 if arr.size else None
            out["latency_p99_ms"] = float(np.percentile(arr, 99)) * 1e3 if arr.size else None
            lat.close()
    finally:
        est.send_signal(signal.SIGTERM)
        try:
            est.wait(timeout=20)
        except subprocess.TimeoutExpired:
            est.kill()
        session.close()
    return out


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--source":
        return source(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="under 60 s")
    args = ap.parse_args()
    seconds = 3.0 if args.quick else 10.0
    e2e_chunk = 1 << 20 if args.quick else 1 << 21
    e2e_chunk -= e2e_chunk % SPP  # whole drive periods: the repeated buffer is continuous
    e2e_window = 2000.0
    drive, sense = pregenerate(1 << 22 if args.quick else 1 << 24)
    res: dict[str, Any] = {"cpu_count": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]}
    res["kernel_chunk"] = e2e_chunk
    res["kernel_msps"] = kernel(drive, sense, e2e_chunk, 50.0, 2)
    res["kernel_msps_window2000"] = kernel(drive, sense, e2e_chunk, e2e_window, 2)
    res["kernel_msps_chunk65536"] = kernel(drive, sense, 65536, 50.0, 2)
    res["pipeline_msps"] = pipeline(drive, sense, e2e_chunk, e2e_window)
    res["pipeline_msps_window50"] = pipeline(drive[: 1 << 20], sense[: 1 << 20], e2e_chunk, 50.0)
    res.update(per_chunk(drive, sense))
    # paced latency: f_drive = 10 kHz (ω1 = 2π·1e4 rad/s, p = 1), 20 samples per period;
    # one 50-period window = 1000 samples = 5 ms per chunk
    omega1 = 2.0 * math.pi * 1e4
    res.update(e2e(e2e_window, e2e_chunk, seconds))
    res["e2e_window_periods"] = e2e_window
    res["e2e_chunk"] = e2e_chunk
    small = e2e(50.0, e2e_chunk, seconds / 2, paced_omega1=omega1, paced_chunk=50 * SPP)
    res["e2e_msps_window50"] = small.pop("e2e_msps")
    res["latency_flood_p99_ms_window50"] = small.pop("latency_flood_p99_ms")
    small.pop("chunks_sent")
    res.update(small)
    res["window_ms"] = 50 * 2.0 * math.pi / omega1 * 1e3
    res["targets"] = {"kernel_msps": 100.0, "e2e_msps": 20.0,
                      "latency_p99_ms_beyond_window": 2.0}
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
