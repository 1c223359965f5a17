#!/usr/bin/env python3
"""Cost of signed chunks (wire v3): signing, and verification beside decoding.

Measures, in one process, side by side, per chunk of 1000 samples per channel (float32,
8 kB, as ``gyro-sim`` publishes by default; and float64, 16 kB):

``encode_us`` / ``sign_us``
    :func:`~gyro_ident.protocol.wire.encode_signals` unsigned, and signed with a key (the
    difference is the simulator's cost of signing).
``decode_us`` / ``verify_us``
    :func:`~gyro_ident.protocol.wire.decode_signals`, and
    :func:`~gyro_ident.protocol.auth.authenticate` of the decoded chunk (the estimator's
    added cost per chunk; target ≤ 15 µs for the float32 chunk).
``rate_sign_us`` / ``rate_verify_us``
    :func:`~gyro_ident.protocol.auth.sign_output` of one ``gyro/<id>/rates`` sample (the
    estimator's added cost per chunk with estimates) and
    :func:`~gyro_ident.protocol.auth.judge_output` of it (the ROS 2 bridge's), on a rate
    batch of ``rate_batch_rows`` estimates (the estimator's defaults: five per
    1000-sample chunk) as the estimator publishes it
    (:func:`~gyro_ident.protocol.rates.rate_batch`); ``rate_sign_us_per_estimate`` and
    ``rate_verify_us_per_estimate`` divide them by the rows.

Each figure is the median over ``--repeats`` rounds of ``--n`` calls. ``--quick``
(< 60 s): 7 rounds of 2,000. The last line printed is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gyro_ident.protocol.auth import (
    AuthPolicy,
    authenticate,
    judge_output,
    load_keys,
    sign_output,
    write_key,
)
from gyro_ident.protocol.rates import encode_rate_attachment, rate_batch
from gyro_ident.protocol.wire import decode_signals, encode_signals


def _median_us(fn: Callable[[], object], n: int, repeats: int) -> float:
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rounds.append((time.perf_counter() - t0) / n * 1e6)
    return round(statistics.median(rounds), 2)


def _measure(dtype: str, key: bytes, policy: AuthPolicy, n: int,
             repeats: int) -> dict[str, float]:
    """The four figures of one sample type."""
    x = np.sin(0.3 * np.arange(1000))

    def enc(k: bytes | None = None) -> bytes:
        return encode_signals(gyro_id="g1", seq=1, t0=0.0, dt=1e-4, time_unit="s",
                              drive=x, sense=x, p=1.0, omega1_rad_s=6283.0, stream_epoch=7,
                              dtype=dtype, key=k)[0]  # type: ignore[arg-type]

    signed = enc(key)
    chunk = decode_signals(signed)
    now = chunk.signed_ns or 0
    assert authenticate(signed, chunk, policy, None, now)[0] is None
    return {
        "payload_bytes": len(signed),
        "encode_us": _median_us(enc, n, repeats),
        "sign_us": _median_us(lambda: enc(key), n, repeats),
        "decode_us": _median_us(lambda: decode_signals(signed), n, repeats),
        "verify_us": _median_us(lambda: authenticate(signed, chunk, policy, None, now),
                                n, repeats),
    }


#: Estimates per rate batch measured: the estimator's defaults give five per chunk.
BATCH_ROWS = 5


def _rate_figures(key: bytes, policy: AuthPolicy, n: int,
                  repeats: int) -> dict[str, float]:
    """Signing and verifying one rate batch sample."""
    rows = [{"gyro_id": "g1", "seq": 12345 + 200 * k, "t": 1.25 + 0.01 * k, "time_unit": "s",
             "omega_z": 0.000800012, "omega_z_rad_s": 5.0267, "omega_z_std": 1.1e-7,
             "a1": 0.0049, "a2": 0.0039, "psi1": 0.1, "psi2": 1.6, "method": "dynamic",
             "warnings": []} for k in range(BATCH_ROWS)]
    conv = rate_batch("g1", rows)
    assert len(conv.payloads) == 1 and len(conv.rows) == BATCH_ROWS, conv.errors
    payload = conv.payloads[0]
    lat = encode_rate_attachment(1.8e9, 1.8e9 + 1e-3)
    now = time.time_ns()
    att = sign_output(key, "gyro/g1/rates", lat, payload, now)
    assert judge_output(policy, "g1", "gyro/g1/rates", payload, att, len(lat), None,
                        now)[0] is None
    sign = _median_us(lambda: sign_output(key, "gyro/g1/rates", lat, payload, now), n,
                      repeats)
    verify = _median_us(lambda: judge_output(policy, "g1", "gyro/g1/rates", payload, att,
                                             len(lat), None, now), n, repeats)
    return {"rate_payload_bytes": len(payload), "rate_batch_rows": BATCH_ROWS,
            "rate_sign_us": sign, "rate_verify_us": verify,
            "rate_sign_us_per_estimate": round(sign / BATCH_ROWS, 2),
            "rate_verify_us_per_estimate": round(verify / BATCH_ROWS, 2)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="7 rounds of 2,000 calls")
    ap.add_argument("--n", type=int, default=None, help="calls per round")
    ap.add_argument("--repeats", type=int, default=None, help="rounds")
    args = ap.parse_args()
    n = args.n or (2000 if args.quick else 20000)
    repeats = args.repeats or (7 if args.quick else 15)
    keys = Path(tempfile.mkdtemp(prefix="bench-auth-")) / "keys"
    write_key(keys, "g1")
    ring = load_keys(keys)
    policy = AuthPolicy(ring)
    result: dict[str, object] = {"bench": "auth", "samples": 1000, "n": n,
                                 "repeats": repeats}
    for dtype in ("float32", "float64"):
        result[dtype] = _measure(dtype, ring.require("g1"), policy, n, repeats)
    result.update(_rate_figures(ring.require("g1"), policy, n, repeats))
    f32 = result["float32"]
    assert isinstance(f32, dict)
    result["verify_us_per_1000_sample_chunk"] = f32["verify_us"]
    result["target_us"] = 15.0
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
