#!/usr/bin/env python3
"""Cost of the ROS 2 output: one rate message to one rmw_zenoh Imu publication.

Measures, in one process, side by side, per rate message:

``parse_us``
    ``RateMessage.model_validate_json`` of the rate payload (what any subscriber pays).
``imu_us``
    :func:`~gyro_ident.protocol.ros2_messages.imu_message` alone: the Imu built and
    CDR-serialised by rosbags.
``bridge_us``
    :meth:`~gyro_ident.protocol.ros2_bridge.BridgeCore.on_rate`: parse, stamp, Imu and
    attachment: the bridge's whole cost per message before the Zenoh put.
``diagnostics_us``
    One ``/diagnostics`` array of ``--gyros`` gyros (published once a second).
``export_us_per_message``
    ``gyro-ident export-ros2`` of a recording of ``--gyros`` × ``--n`` rate messages, per
    message (reading, deciding, writing the bag).

``bridge_messages_per_s_per_core`` is 1e6 / ``bridge_us``: at the estimator's default of
100 estimates per second per gyro, the gyros one bridge core serves is a hundredth of it.
Each figure is the median over ``--repeats`` rounds. ``--quick`` (< 60 s): 5 rounds of
2,000. The last line printed is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from gyro_ident.offline.recording import RawSample, RecordingWriter
from gyro_ident.offline.ros2_export import export_ros2
from gyro_ident.protocol.messages import RateMessage
from gyro_ident.protocol.rates import encode_rate_attachment
from gyro_ident.protocol.ros2_bridge import BridgeConfig, BridgeCore
from gyro_ident.protocol.ros2_messages import imu_message

OMEGA1 = 6283.19


def _rate(gyro_id: str, seq: int) -> RateMessage:
    return RateMessage(
        gyro_id=gyro_id, seq=seq, t=0.01 * seq, omega_z=1e-3, omega_z_rad_s=1e-3 * OMEGA1,
        omega_z_std=2e-6, a1=1.0, a2=0.1, psi1=0.0, psi2=0.0, method="dynamic",
        warnings=[{"code": "sigma2_bias", "severity": "warning", "message": "bias",
                   "value": 1e-6}], omega_z_88=1e-3, omega_z_87=1e-3, c2_est=4e-3,
        c2_std=1e-6, quadrature=1e-2, quadrature_std=1e-5)


def _median_us(fn: Callable[[int], object], n: int, repeats: int) -> float:
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        rounds.append((time.perf_counter() - t0) / n * 1e6)
    return round(statistics.median(rounds), 2)


def _export_us(gyros: int, n: int, tmp: Path) -> float:
    path = tmp / "rec.mcap"
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"bench": "ros2"})
        t0 = 1_800_000_000_000_000_000
        for i in range(n):
            for g in range(gyros):
                ns = t0 + i * 10_000_000 + g
                w.write(RawSample(key=f"gyro/g{g}/rate",
                                  payload=_rate(f"g{g}", i).model_dump_json().encode(),
                                  encoding="application/json",
                                  attachment=encode_rate_attachment(ns / 1e9, ns / 1e9)), ns)
        w.finish()
    start = time.perf_counter()
    summary = export_ros2(path, tmp / "bag")
    elapsed = time.perf_counter() - start
    assert sum(summary.messages.values()) >= gyros * n
    return round(elapsed / (gyros * n) * 1e6, 2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="5 rounds of 2,000 messages")
    ap.add_argument("--n", type=int, default=None, help="messages per round")
    ap.add_argument("--repeats", type=int, default=None, help="rounds")
    ap.add_argument("--gyros", type=int, default=50, help="gyros in the diagnostics and "
                    "the exported recording (default 50)")
    args = ap.parse_args()
    n = args.n or (2000 if args.quick else 20000)
    repeats = args.repeats or (5 if args.quick else 11)
    payloads = [_rate("g1", i).model_dump_json().encode() for i in range(n)]
    att = encode_rate_attachment(1_800_000_000.0, 1_800_000_000.0)
    core = BridgeCore(BridgeConfig(domain_id=0, zid="bench"))
    msg = _rate("g1", 1)
    bridge_us = _median_us(lambda i: core.on_rate("gyro/g1/rate", payloads[i], att,
                                                  1_800_000_000.0 + 0.01 * i), n, repeats)
    diag = BridgeCore(BridgeConfig(domain_id=0, zid="bench"))
    for g in range(args.gyros):
        diag.on_rate(f"gyro/g{g}/rate", _rate(f"g{g}", 1).model_dump_json().encode(), att,
                     1_800_000_000.0)
    result: dict[str, object] = {
        "bench": "ros2", "n": n, "repeats": repeats, "gyros": args.gyros,
        "payload_bytes": len(payloads[0]),
        "parse_us": _median_us(lambda i: RateMessage.model_validate_json(payloads[i]), n,
                               repeats),
        "imu_us": _median_us(lambda i: imu_message(msg, "g1", 1_800_000_000_000_000_000 + i),
                             n, repeats),
        "bridge_us": bridge_us,
        "diagnostics_us": _median_us(lambda i: diag.diagnostics(1_800_000_000.5), max(
            1, n // 100), repeats),
    }
    with tempfile.TemporaryDirectory(prefix="bench-ros2-") as tmp:
        result["export_us_per_message"] = _export_us(args.gyros, max(1, n // 20), Path(tmp))
    result["bridge_messages_per_s_per_core"] = round(1e6 / bridge_us)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
