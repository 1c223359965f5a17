#!/usr/bin/env python3
"""Throughput of ``gyro-ident record`` and ``gyro-ident replay --max`` on loopback.

Measures
--------
``record_chunks_per_s`` / ``record_mb_per_s``
    Signal chunks (1024 float32 samples per channel, about 8 KiB, with an attachment;
    white noise, so zstd gains little: ``file_mb_per_payload_mb``) put
    as fast as possible by an in-process publisher (reliable, congestion control BLOCK)
    into a ``gyro-ident record --count N`` subprocess: N divided by the time from the
    first put to the recorder's exit (so it includes the final flush and summary).
    ``record_lost`` is N minus the messages in the file (must be 0).
``record_small_msgs_per_s``
    The same with 64-byte payloads (per-message overhead).
``replay_chunks_per_s``
    ``gyro-ident replay --max`` of the chunk recording into an in-process subscriber:
    chunks per second between the first and the last received sample;
    ``replay_lost`` = N minus the samples received (must be 0).

``--quick`` (< 60 s): N = 3000 chunks and 20000 small messages (full run: 20000 and
100000). Ports 17950-17959 on 127.0.0.1. The last line printed is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from mcap.reader import make_reader

from gyro_ident.nodes.session import add_zenoh_args, open_session
from gyro_ident.protocol.wire import encode_signals

ROOT = Path(__file__).resolve().parents[1]


def _session(*opts: str) -> zenoh.Session:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return open_session(parser.parse_args(list(opts)))


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "gyro_ident.cli.main", *args]


def _wait_matching(pub: zenoh.Publisher) -> None:
    deadline = time.monotonic() + 20
    while not pub.matching_status.matching:  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            raise RuntimeError("recorder never subscribed")
        time.sleep(0.01)


def bench_record(out: Path, port: int, payloads: list[tuple[bytes, bytes | None]]) -> float:
    """Seconds from the first put to the recorder's exit."""
    proc = subprocess.Popen(_cli("record", str(out), "--count", str(len(payloads)),
                                 "--params-timeout", "0", "--listen", f"tcp/127.0.0.1:{port}"),
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    proc.stderr.readline()
    with _session("--connect", f"tcp/127.0.0.1:{port}") as session:
        pub = session.declare_publisher("gyro/b1/signals",
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        _wait_matching(pub)
        t0 = time.perf_counter()
        for payload, att in payloads:
            pub.put(payload, attachment=att)
        _, err = proc.communicate(timeout=300)
        elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(err)
    return elapsed


def count_in_file(path: Path) -> int:
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics is not None
    raw = [c.id for c in summary.channels.values() if c.message_encoding == "zenoh-sample/1"]
    return sum(summary.statistics.channel_message_counts.get(i, 0) for i in raw)


def bench_replay(path: Path, port: int, n: int) -> tuple[float, int]:
    times: list[float] = []
    lock = threading.Lock()

    def on_sample(_: zenoh.Sample) -> None:
        with lock:
            times.append(time.perf_counter())

    with _session("--listen", f"tcp/127.0.0.1:{port}") as session:
        sub = session.declare_subscriber("gyro/**", on_sample)
        subprocess.run(_cli("replay", str(path), "--max", "--connect",
                            f"tcp/127.0.0.1:{port}"), cwd=ROOT, check=True,
                       capture_output=True, timeout=300)
        deadline = time.monotonic() + 10
        while len(times) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    span = times[-1] - times[0] if len(times) > 1 else float("nan")
    return span, len(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small counts (< 60 s)")
    args = parser.parse_args()
    n_chunks, n_small = (3000, 20000) if args.quick else (20000, 100000)
    rng = np.random.default_rng(0)
    chunks = [encode_signals(gyro_id="b1", seq=i, t0=i * 10.24, dt=0.01, time_unit="tau",
                             drive=rng.standard_normal(1024), sense=rng.standard_normal(1024),
                             p=1.0, publish_time_unix_s=1.7e9 + i)
              for i in range(n_chunks)]
    small: list[tuple[bytes, bytes | None]] = [(i.to_bytes(8, "little") * 8, None)
                                               for i in range(n_small)]
    with tempfile.TemporaryDirectory() as tmp:
        big_file, small_file = Path(tmp) / "chunks.mcap", Path(tmp) / "small.mcap"
        t_big = bench_record(big_file, 17950, chunks)
        t_small = bench_record(small_file, 17951, small)
        lost_big = n_chunks - count_in_file(big_file)
        lost_small = n_small - count_in_file(small_file)
        span, received = bench_replay(big_file, 17952, n_chunks)
        file_mb = big_file.stat().st_size / 1e6
    payload_mb = sum(len(p) + len(a or b"") for p, a in chunks) / 1e6
    result = {
        "record_chunks_per_s": round(n_chunks / t_big, 1),
        "record_mb_per_s": round(payload_mb / t_big, 2),
        "record_lost": lost_big + lost_small,
        "record_small_msgs_per_s": round(n_small / t_small, 1),
        "replay_chunks_per_s": round(n_chunks / span, 1) if span == span else None,
        "replay_lost": n_chunks - received,
        "chunk_payload_bytes": len(chunks[0][0]),
        "file_mb_per_payload_mb": round(file_mb / payload_mb, 3),
        "n_chunks": n_chunks,
        "n_small": n_small,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
