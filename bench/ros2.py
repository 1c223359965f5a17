#!/usr/bin/env python3
"""Cost of the ROS 2 output: the estimates of a rate batch to rmw_zenoh Imu publications.

The estimator publishes the estimates of one chunk as one ``gyro/<id>/rates`` batch
(``--batch`` estimates each, default 5: its defaults' estimates per 1000-sample chunk).
Measures, in one process, side by side, per estimate:

``parse_us``
    :func:`~gyro_ident.protocol.rates.rates_of` of a batch payload (what any subscriber
    pays), per row.
``imu_us``
    :func:`~gyro_ident.protocol.ros2_messages.imu_message` alone: the Imu built and
    CDR-serialised by rosbags.
``bridge_us``
    :meth:`~gyro_ident.protocol.ros2_bridge.BridgeCore.on_rates` of a batch: parse, stamp,
    Imu and attachment: the bridge's whole cost per estimate before the Zenoh put.
    ``bridge_single_us``: the same for a ``gyro/<id>/rate`` sample of one estimate
    (``gyro-estimator --per-estimate-rate``).
``diagnostics_us``
    One ``/diagnostics`` array of ``--gyros`` gyros (published once a second).
``export_us_per_message``
    ``gyro-ident export-ros2`` of a recording of ``--gyros`` × ``--n`` estimates in
    batches, per estimate (reading, deciding, writing the bag).

``bridge_messages_per_s_per_core`` is 1e6 / ``bridge_us``: at the estimator's default of
100 estimates per second per gyro, the gyros one bridge core serves is a hundredth of it.
Each figure is the median over ``--repeats`` rounds. ``--quick`` (< 60 s): 5 rounds of
2,000 estimates. The last line printed is a JSON object.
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
from gyro_ident.protocol.messages import RateBatch, RateMessage
from gyro_ident.protocol.rates import encode_rate_attachment, rates_of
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


def _batch(gyro_id: str, first: int, rows: int) -> bytes:
    """The ``gyro/<id>/rates`` payload of ``rows`` estimates from seq ``first``."""
    return RateBatch(gyro_id=gyro_id, rates=[_rate(gyro_id, first + k) for k in range(rows)]
                     ).model_dump_json().encode()


def _median_us(fn: Callable[[int], object], n: int, repeats: int, per: int = 1) -> float:
    """Median over ``repeats`` rounds of ``n`` calls of ``fn`` of the µs per call / ``per``
    (``per`` estimates in each call)."""
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        rounds.append((time.perf_counter() - t0) / (n * per) * 1e6)
    return round(statistics.median(rounds), 2)


def _export_us(gyros: int, n: int, batch: int, tmp: Path) -> float:
    path = tmp / "rec.mcap"
    batches = max(1, n // batch)
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"bench": "ros2"})
        t0 = 1_800_000_000_000_000_000
        for i in range(batches):
            for g in range(gyros):
                ns = t0 + i * batch * 10_000_000 + g
                w.write(RawSample(key=f"gyro/g{g}/rates", payload=_batch(f"g{g}", i * batch,
                                                                         batch),
                                  encoding="application/json",
                                  attachment=encode_rate_attachment(ns / 1e9, ns / 1e9)), ns)
        w.finish()
    start = time.perf_counter()
    summary = export_ros2(path, tmp / "bag")
    elapsed = time.perf_counter() - start
    assert sum(summary.messages.values()) >= gyros * batches * batch
    return round(elapsed / (gyros * batches * batch) * 1e6, 2)


def _bridge_us(n: int, batch: int, repeats: int) -> tuple[float, float]:
    """µs per estimate of :meth:`BridgeCore.on_rates` on batches and on single messages."""
    batches = max(1, n // batch)
    payloads = [_batch("g1", i * batch, batch) for i in range(batches)]
    att = encode_rate_attachment(1_800_000_000.0, 1_800_000_000.0)
    core = BridgeCore(BridgeConfig(domain_id=0, zid="bench"))
    assert len(core.on_rates("gyro/g1/rates", payloads[0], att, 1_800_000_000.0)) == batch
    batched = _median_us(lambda i: core.on_rates(
        "gyro/g1/rates", payloads[i], att, 1_800_000_000.0 + 0.01 * batch * i), batches,
        repeats, batch)
    singles = [_rate("g1", i).model_dump_json().encode() for i in range(n)]
    alone = BridgeCore(BridgeConfig(domain_id=0, zid="bench"))
    single = _median_us(lambda i: alone.on_rates("gyro/g1/rate", singles[i], att,
                                                 1_800_000_000.0 + 0.01 * i), n, repeats)
    return batched, single


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="5 rounds of 2,000 estimates")
    ap.add_argument("--n", type=int, default=None, help="estimates per round")
    ap.add_argument("--repeats", type=int, default=None, help="rounds")
    ap.add_argument("--batch", type=int, default=5, help="estimates per rate batch "
                    "(default 5)")
    ap.add_argument("--gyros", type=int, default=50, help="gyros in the diagnostics and "
                    "the exported recording (default 50)")
    args = ap.parse_args()
    n = args.n or (2000 if args.quick else 20000)
    repeats = args.repeats or (5 if args.quick else 11)
    batch = max(1, args.batch)
    payloads = [_batch("g1", i * batch, batch) for i in range(max(1, n // batch))]
    att = encode_rate_attachment(1_800_000_000.0, 1_800_000_000.0)
    msg = _rate("g1", 1)
    bridge_us, bridge_single_us = _bridge_us(n, batch, repeats)
    diag = BridgeCore(BridgeConfig(domain_id=0, zid="bench"))
    for g in range(args.gyros):
        diag.on_rates(f"gyro/g{g}/rates", _batch(f"g{g}", 1, batch), att, 1_800_000_000.0)
    result: dict[str, object] = {
        "bench": "ros2", "n": n, "repeats": repeats, "gyros": args.gyros, "batch": batch,
        "payload_bytes": len(payloads[0]),
        "parse_us": _median_us(lambda i: rates_of("gyro/g1/rates", payloads[i]),
                               len(payloads), repeats, batch),
        "imu_us": _median_us(lambda i: imu_message(msg, "g1", 1_800_000_000_000_000_000 + i),
                             n, repeats),
        "bridge_us": bridge_us,
        "bridge_single_us": bridge_single_us,
        "diagnostics_us": _median_us(lambda i: diag.diagnostics(1_800_000_000.5), max(
            1, n // 100), repeats),
    }
    with tempfile.TemporaryDirectory(prefix="bench-ros2-") as tmp:
        result["export_us_per_message"] = _export_us(args.gyros, max(1, n // 20), batch,
                                                     Path(tmp))
    result["bridge_messages_per_s_per_core"] = round(1e6 / bridge_us)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
