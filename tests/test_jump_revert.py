"""A refuted forward jump (gyro_ident.protocol.stream's ``revert``) undone on the node's
book (gyro_ident.nodes.stepping.GyroBook.state_before_jump), pure: no Zenoh.

Reference: the same chunks of the real stream stepped without the forgery. After the
revert the pipeline must give exactly those estimates, so the forged chunk leaves no
trace in the state, while every chunk it made the pipeline count stays counted.
"""

from __future__ import annotations

import math

import numpy as np

from gyro_ident.estimator.configuration import EstimatorConfig
from gyro_ident.estimator.pipeline import initial_state
from gyro_ident.nodes.stepping import GyroBook, step_chunk, take_verdict
from gyro_ident.params import preset
from gyro_ident.protocol.stream import StreamState, guard
from gyro_ident.protocol.wire import SignalChunk, decode_signals, encode_signals
from gyro_ident.sim.simulation import SimConfig, simulate

N = 1000
CFG = EstimatorConfig.model_validate({"params": preset("SET5"),
                                      "warnings": {"fold_check": "index"}})


def _chunks(n: int) -> list[SignalChunk]:
    prm = preset("SET5")
    c = simulate(SimConfig(params=prm, engine="full", samples_per_period=20.0,
                           dtype="float64"), "g", n * N)
    out = []
    for k in range(n):
        s = slice(k * N, (k + 1) * N)
        payload, att = encode_signals(gyro_id="g", seq=k, t0=k * N * c.dt, dt=c.dt,
                                      time_unit="tau", drive=c.drive[s], sense=c.sense[s],
                                      p=prm.p, dtype="float64", stream_epoch=5)
        out.append(decode_signals(payload, att))
    return out


def _forged(real: SignalChunk, jump: int) -> SignalChunk:
    """``real`` sent ``jump`` chunks ahead, with the time base moved along (plausible)."""
    payload, att = encode_signals(
        gyro_id="g", seq=real.seq + jump, t0=real.t0 + jump * N * real.dt, dt=real.dt,
        time_unit="tau", drive=-3.0 * np.asarray(real.drive), sense=np.asarray(real.sense),
        p=1.0, dtype="float64", stream_epoch=5)
    return decode_signals(payload, att)


def _handle(g: GyroBook, chunk: SignalChunk, now: float) -> list[float]:
    """The node's handling of a configured gyro's chunk (EstimatorNode._handle and _step,
    without Zenoh): the guard's verdict taken by the book, then the chunk stepped."""
    stream, verdict = guard(g.stream, chunk, now)
    if not verdict.accept:
        g.moved(stream)
        return []
    take_verdict(g, verdict, stream)
    if verdict.snapshot:
        g.state_before_jump("keep")
    accepted = g.state.counters.accepted
    estimates = step_chunk(g, chunk)
    if g.state.counters.accepted > accepted:
        g.moved(stream)
    return [e.omega_z for e in estimates]


def test_a_refuted_jump_leaves_the_estimates_of_the_undisturbed_stream() -> None:
    chunks = _chunks(12)
    ref = GyroBook(gyro_id="g", state=initial_state("g"), config=CFG)
    want = [_handle(ref, c, 0.01 * k) for k, c in enumerate(chunks)]
    g = GyroBook(gyro_id="g", state=initial_state("g"), config=CFG)
    got = [_handle(g, c, 0.01 * k) for k, c in enumerate(chunks[:6])]
    forged = _handle(g, _forged(chunks[5], 1000), 0.055)
    assert forged and all(math.isfinite(w) for w in forged)  # believed: estimated once
    got += [_handle(g, c, 0.01 * k) for k, c in enumerate(chunks[6:], start=6)]
    assert got == want  # bit for bit: the revert restored the state of before the jump
    assert g.node_faults.get("conflicting_sources") == 1
    counters = g.state.counters
    assert counters.received == len(chunks) + 1 and counters.accepted == len(chunks) + 1
    assert g.pre_gap_state is None and g.stream.pre_gap is None


def test_a_revert_without_a_kept_state_starts_a_new_segment() -> None:
    """The jumped chunk waited for parameters (nothing was kept): the continuation of the
    stream before the jump is estimated from a new segment, counted as a restart."""
    chunks = _chunks(3)
    g = GyroBook(gyro_id="g", state=initial_state("g"), config=CFG)
    for k, c in enumerate(chunks[:2]):
        _handle(g, c, 0.01 * k)
    stream, verdict = guard(g.stream, _forged(chunks[1], 1000), 0.015)
    assert verdict.accept and verdict.snapshot
    g.moved(stream)  # held, not stepped: no state kept
    assert g.pre_gap_state is None
    restarts = g.state.counters.restarts
    assert _handle(g, chunks[2], 0.02) is not None
    assert g.state.counters.restarts == restarts + 1
    assert g.state.counters.accepted == 3 and g.stream == StreamState(
        g.stream.current, None, None)
