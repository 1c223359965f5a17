"""Property test: generated payloads thrown at the decoder and on into the state machine.

Issue 4 item 8: at least 10,000 generated payloads. Each example is a short stream of
payloads, each either random bytes, a valid encoding of random samples and header fields,
or a valid encoding damaged by truncation, extension or byte flips, with random sequence
numbers (duplicates, gaps, reordering) and sample intervals. For every payload the
decoder either returns a chunk or raises a ``SignalDecodeError`` naming a known kind
(never anything else); every decoded chunk goes into the per-gyro estimator, which never
raises; every payload is accounted for exactly once (decoder fault or pipeline class).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from gyro_ident.estimator.pipeline import EstimatorConfig, initial_state, step
from gyro_ident.params import preset
from gyro_ident.protocol.wire import FAULT_KINDS, SignalDecodeError, decode_signals, encode_signals

CFG = EstimatorConfig(params=preset("SET5"), window_periods=2.0,
                      warnings={"fold_check": "index"})  # the state machine, not the fold
DTAU = 2.0 * np.pi / 20.0
N_EXAMPLES = 520
MIN_PAYLOADS = 20  # 520 x >= 20 = 10,400 payloads per run


@st.composite
def payloads(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["valid", "valid", "valid", "damaged", "random"]))
    if kind == "random":
        return draw(st.binary(min_size=0, max_size=200))
    n = draw(st.integers(1, 60))
    # samples from a drawn seed (drawing each float through hypothesis costs ~10x more):
    # noise, or a drive-like sinusoid so that windows complete and estimates come out
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    seq = draw(st.integers(0, 40))
    tau = (seq * n + np.arange(n)) * DTAU
    if draw(st.booleans()):
        drive, sense = 2.5e-3 * np.cos(tau - 3.1), 4e-3 * np.cos(tau)
    else:
        drive, sense = rng.uniform(-1.0, 1.0, (2, n))
    dt = draw(st.sampled_from([DTAU, DTAU, DTAU, DTAU / 2.0, 1e-300, 1e300]))
    payload, _ = encode_signals(
        gyro_id="g1", seq=seq, t0=seq * n * dt if dt < 1e200 else 0.0, dt=dt,
        time_unit="tau", drive=drive, sense=sense, p=1.0,
        dtype=draw(st.sampled_from(["float32", "float64"])),
    )
    if kind == "valid":
        return payload
    data = bytearray(payload)
    damage = draw(st.sampled_from(["truncate", "extend", "flip"]))
    if damage == "truncate":
        return bytes(data[: draw(st.integers(0, len(data) - 1))])
    if damage == "extend":
        return bytes(data) + draw(st.binary(min_size=1, max_size=16))
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= draw(st.integers(1, 255))
    return bytes(data)


@settings(max_examples=N_EXAMPLES, deadline=None, derandomize=True,
          phases=[Phase.explicit, Phase.generate],
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.lists(payloads(), min_size=MIN_PAYLOADS, max_size=24))
def test_decoder_and_state_machine_survive_generated_payloads(stream: list[bytes]) -> None:
    survives(stream)


def test_a_stream_that_once_overflowed_the_filter_start() -> None:
    """A generated stream whose forged sense values (≈ 1e246) made the dynamic filter's
    start raise OverflowError (a float power); it must be survived like any other."""
    stream = json.loads((Path(__file__).parent / "data" / "fuzz_overflow_stream.json")
                        .read_text())
    survives([bytes.fromhex(h) for h in stream])


def survives(stream: list[bytes]) -> None:
    """Decode and step every payload: faults are counted kinds, estimates finite."""
    state = initial_state("g1")
    decode_faults = 0
    for payload in stream:
        try:
            chunk = decode_signals(payload, None, key="gyro/g1/signals")
        except SignalDecodeError as err:
            assert err.kind in FAULT_KINDS
            decode_faults += 1
            continue
        state, estimates = step(state, chunk, CFG)
        for e in estimates:
            assert np.isfinite(e.omega_z) and e.omega_z_std >= 0.0
    c = state.counters
    assert decode_faults + c.received == len(stream)
    assert c.accepted + c.rejected == c.received
