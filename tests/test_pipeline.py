"""The per-gyro state machine: accuracy on steady signals, gaps, warnings, bad input."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from gyro_ident.estimator.pipeline import (
    MAX_SAMPLE_ABS,
    Chunk,
    Estimate,
    EstimatorConfig,
    initial_state,
    step,
)
from gyro_ident.estimator.warning_codes import estimate_warnings
from gyro_ident.estimator.warnings import jump_risk
from gyro_ident.params import preset
from gyro_ident.testing.signals import steady_signals

DTAU = 2 * np.pi / 40


def _cfg(prm, **kw):
    """The quasi-static estimator on 50-period blocks (these tests are about it)."""
    base = {"window_periods": 50.0, "output_decimation": 1, "method": "corrected"}
    return EstimatorConfig.model_validate({"params": prm, **base, **kw})


@pytest.fixture(scope="session")
def set5_signals():
    out = {}
    for s2 in (0.0, 5e-4):
        prm = preset("SET5").replace(sigma2=s2)
        tau = DTAU * np.arange(60_000)
        out[s2] = (prm, tau, *steady_signals(prm, tau))
    return out


def _feed(cfg, tau, phi, theta, n=5000, skip=()):
    state = initial_state("g")
    ests = []
    for seq, a in enumerate(range(0, tau.size, n)):
        if seq in skip:
            continue
        state, e = step(state, Chunk(gyro_id="g", seq=seq, t0=tau[a], dt=DTAU, time_unit="tau",
                                     drive=phi[a:a + n], sense=theta[a:a + n]), cfg)
        ests += e
    return state, ests


def test_set5_recovered_and_quiet(set5_signals):
    prm, tau, phi, theta = set5_signals[0.0]
    state, ests = _feed(_cfg(prm), tau, phi, theta)
    assert len(ests) == 60_000 // 2000
    assert abs(ests[-1].omega_z / prm.omega_z - 1) < 1e-6
    assert all(not e.warnings for e in ests)  # σ2 = 0, single-valued: no warning
    assert state.counters.accepted == 12 and state.counters.gaps == 0


@pytest.mark.parametrize("method", ["dynamic", "corrected"])
def test_records_hold_every_field(set5_signals, method):
    """The records are made from one mapping (Estimate.from_values) that ``rate_fields``
    copies: each must hold every declared field, the device errors included, and equal
    the record the dataclass constructor makes from the same values."""
    prm, tau, phi, theta = set5_signals[0.0]
    _, ests = _feed(_cfg(prm, method=method, window_periods=5.0), tau[:20_000],
                    phi[:20_000], theta[:20_000])
    assert ests
    for e in ests:
        assert list(vars(e)) == list(Estimate.__dataclass_fields__)
        assert Estimate(**vars(e)) == e
        assert e.sense_model == "assumed" and e.c1_est is None  # set by device_fields


def test_sigma2_warning_fires_and_rate_corrected(set5_signals):
    prm, tau, phi, theta = set5_signals[5e-4]
    # slow-flow signals: the (61) factor (σ2 − 2) is exact for them
    _, ests = _feed(_cfg(prm.replace(sigma2=0.0), coriolis="msm"), tau, phi, theta)
    last = ests[-1]
    codes = {w.code for w in last.warnings}
    assert {"sigma2_large", "sigma2_bias"} <= codes
    assert abs(last.sigma2_est - 5e-4) < 1e-8
    assert abs(last.omega_z / prm.omega_z - 1) < 1e-6
    assert abs(last.omega_z_88 / prm.omega_z - 1) > 0.3
    # two quantities, two names: the absolute difference is a field, the warning's value
    # the relative bias against the block's rate (here the corrected formula's, unfiltered)
    assert last.omega_z_88_minus_corrected == last.omega_z_88 - last.omega_z_corrected
    bias = next(w for w in last.warnings if w.code == "sigma2_bias")
    raw = last.omega_z_raw
    assert bias.value == pytest.approx((last.omega_z_88 - raw) / abs(raw), rel=1e-12)
    msg = last.rate_fields()
    assert "sigma2_bias" not in msg and msg["omega_z_88_minus_corrected"] < 0 < 1 + bias.value


def test_gap_resets_window_and_filter(set5_signals):
    prm, tau, phi, theta = set5_signals[0.0]
    state, ests = _feed(_cfg(prm), tau, phi, theta, n=3000, skip=(7,))
    assert state.counters.gaps == 1 and state.counters.missing == 1
    assert state.counters.resets == 1
    for e in ests:
        assert not (e.window_start_seq <= 7 <= e.seq)
        assert not (e.segment_seq_first <= 7 <= e.seq)
    after = [e for e in ests if e.seq > 7]
    assert after and after[0].kalman_reset and after[0].segment_seq_first == 8
    assert abs(after[-1].omega_z / prm.omega_z - 1) < 1e-6


def test_multivalued_warning_small_damping():
    # paper, SET3 (Fig. 9): single-valued above c1 = c2 = 3.4e-5
    cfg = EstimatorConfig(params=preset("SET3"))
    folded, _ = jump_risk(preset("SET3").replace(c1=1e-5, c2=1e-5), 6e-5, 0.0, 0.43)
    single, _ = jump_risk(preset("SET3").replace(c1=4e-5, c2=4e-5), 6e-5, 0.0, 0.43)
    assert folded and not single
    w = estimate_warnings(preset("SET3").replace(c1=1e-5, c2=1e-5), cfg, a1=1e-3, sigma2=0.0,
                          omega_z=6e-5, omega_z_88=6e-5, peak=1e-3)
    assert [x.code for x in w] == ["multivalued"]


def test_drive_collapse_and_saturation_warnings():
    prm = preset("SET5")
    tau = DTAU * np.arange(8000)
    phi, theta = steady_signals(prm, tau)
    cfg = _cfg(prm, warnings=dict(saturation_level=0.003))
    _, e1 = _feed(cfg, tau, np.clip(phi, -0.003, 0.003), np.clip(theta, -0.003, 0.003))
    assert all("saturated" in {w.code for w in e.warnings} for e in e1)
    _, e2 = _feed(_cfg(prm), tau, 1e-9 * phi, theta)
    assert all(e.method == "none" and e.warnings[0].code == "drive_collapsed" for e in e2)


# ---------------------------------------------------------------- property test
_PRM = preset("SET5")
_CFG = _cfg(_PRM, window_periods=1.0, warnings=dict(fold_check="off"))
_X = 2.5e-3 * np.cos(DTAU * np.arange(400))
_Y = -4e-3 * np.cos(DTAU * np.arange(400))

_chunk = st.tuples(
    st.sampled_from(["next", "next", "next", "next", "dup", "skip", "back", "zero"]),
    st.integers(0, 90),  # length
    st.sampled_from(["ok", "ok", "ok", "ok", "nan", "inf", "short_sense"]),
    st.sampled_from([DTAU, DTAU, DTAU, DTAU, 2 * DTAU, -1.0, math.nan]),
    st.sampled_from(["tau", "tau", "tau", "tau", "s", "furlong"]),
)


def _check_contiguous(sent, first):
    """Chunks that advanced the seq since the segment's first chunk: consecutive, valid,
    one dt (stale/duplicate seqs in between are dropped by the machine and ignored here)."""
    k0 = max(i for i, (s, ok, _) in enumerate(sent) if s == first and ok)
    top, dt = first, sent[k0][2]
    for s, ok, d in sent[k0 + 1:]:
        if s > top:
            assert s == top + 1 and ok and d == dt, (first, sent[k0:])
            top = s
    assert top == sent[-1][0]


@settings(max_examples=110, phases=[Phase.explicit, Phase.generate], deadline=None,
          derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_chunk, min_size=92, max_size=100))
def test_state_machine_never_raises(chunks):
    state = initial_state("g")
    sent: list[tuple[int, bool, float]] = []  # (seq, valid, dt)
    seq, tau = 0, 0.0
    n_est = 0
    for kind, n, content, dt, unit in chunks:
        seq = {"next": seq + 1, "dup": seq, "skip": seq + 3, "back": max(seq - 2, 1),
               "zero": 0}[kind]
        x, y = _X[:n].copy(), _Y[:n].copy()
        if content in ("nan", "inf") and n:
            x[n // 2] = math.nan if content == "nan" else math.inf
        if content == "short_sense":
            y = y[: max(n - 1, 0)]
        state, ests = step(state, Chunk(gyro_id="g", seq=seq, t0=tau, dt=dt, time_unit=unit,
                                        drive=x, sense=y), _CFG)
        valid = (n > 0 and content == "ok" and math.isfinite(dt) and dt > 0 and unit == "tau")
        sent.append((seq, valid, dt))
        if math.isfinite(dt) and dt > 0:
            tau += n * dt
        n_est += len(ests)
        for e in ests:
            assert e.seq == seq and valid
            _check_contiguous(sent, e.segment_seq_first)
            assert e.window_start_seq >= e.segment_seq_first
            assert math.isfinite(e.omega_z) and math.isfinite(e.omega_z_std)
    c = state.counters
    assert c.received == len(chunks)
    assert c.accepted + c.rejected == c.received
    assert c.estimates == n_est


# ------------------------------------------------- against the equations of motion
def _full_equation_estimates(prm, coriolis, settle=6e4, measure=2e3):
    from gyro_ident.model.slow_flow import reconstruct
    from gyro_ident.sim.engine_full import FullState
    from gyro_ident.sim.simulation import GyroSimulation, SimConfig, SimState
    from gyro_ident.testing.signals import steady_amplitudes

    sim = GyroSimulation(SimConfig(params=prm, engine="full", samples_per_period=20,
                                   dtype="float64"), "t")
    a1c, a2c = steady_amplitudes(prm)  # start near the steady state: short settling
    y = reconstruct(np.zeros(1), np.array([a1c]), np.array([a2c]), prm, derivatives=True)
    s = sim.state
    sim.state = SimState(s.seq, s.k, FullState(0, np.array([y[0][0], y[1][0], y[3][0],
                                                            y[4][0]])), s.noise, s.rng_states)
    cfg = _cfg(prm.replace(sigma2=0.0), coriolis=coriolis, warnings=dict(fold_check="off"))
    state, out = initial_state("t"), []
    n = int((settle + measure) / sim.config.dt_tau)
    for _ in range(0, n, 50_000):
        state, e = step(state, sim.next_chunk(50_000), cfg)
        out += e
    return out


@pytest.fixture(scope="session")
def set6_full():
    prm = preset("SET6").replace(c1=2e-4, c2=2e-4, sigma2=5e-4)
    return prm, {c: _full_equation_estimates(prm, c)[-1] for c in ("linear", "msm")}


def test_corrected_rate_on_equations_of_motion(set6_full):
    # (10)-(11) integrated by the simulator: the linear Coriolis factor is exact, the
    # (σ2 − 2) factor of (61) leaves an error of σ2/2 (module docstring of identify)
    prm, est = set6_full
    assert abs(est["linear"].omega_z / prm.omega_z - 1) < 5e-5
    assert abs(est["msm"].omega_z / prm.omega_z - 1) == pytest.approx(prm.sigma2 / 2, rel=0.1)
    assert abs(est["linear"].sigma2_est - prm.sigma2) < 2e-6
    assert abs(est["linear"].omega_z_88 / prm.omega_z - 1) > 0.5


@pytest.mark.parametrize("value", [3.4e38, 1e10, 0.0])
def test_a_poisoned_chunk_costs_its_segment_not_the_stream(value: float) -> None:
    """One in-stream chunk of finite but absurd samples (float32's maximum, 1e10, zeros)
    in a settled SET5 stream (steady_signals: the closed-form rate). No non-finite
    estimate outlives the next chunk: from the second chunk after it every estimate is
    finite and within 10 % of the truth (a new segment settling), the last 100 within
    1e-3, as the estimates before it."""
    prm = preset("SET5")
    cfg = EstimatorConfig.model_validate({"params": prm})
    dtau, n, bad = 2 * np.pi / 20, 256, 300
    tau = dtau * np.arange(n * 700)
    phi, theta = steady_signals(prm, tau)
    state = initial_state("g")
    after: list[Estimate] = []
    for seq, a in enumerate(range(0, tau.size, n)):
        d, s = phi[a:a + n], theta[a:a + n]
        if seq == bad:
            d = s = np.full(n, value)
        state, ests = step(state, Chunk(gyro_id="g", seq=seq, t0=tau[a], dt=dtau,
                                        time_unit="tau", drive=d, sense=s), cfg)
        if seq == bad - 1:
            assert ests and abs(ests[-1].omega_z / prm.omega_z - 1) < 1e-3
        if seq >= bad + 2:
            after += ests
    assert len(after) > 500
    # beyond the physical bound the chunk is refused before it touches any state
    assert state.counters.nonfinite == (1 if value > MAX_SAMPLE_ABS else 0)
    assert all(math.isfinite(e.omega_z) and math.isfinite(e.omega_z_std) for e in after)
    assert all(abs(e.omega_z / prm.omega_z - 1) < 1e-3 for e in after[-100:])
    assert max(abs(e.omega_z / prm.omega_z - 1) for e in after) < 0.1


@pytest.mark.parametrize("forged", [{"p": 1.05}, {"omega1_rad_s": 0.5 * 2e5}])
def test_one_forged_chunk_that_opens_a_segment_does_not_bias_the_stream_after_it(
        forged: dict[str, float]) -> None:
    """Without authentication a forged chunk one seq ahead, its t0 exact, opens a new
    segment (a gap) with another drive frequency p or ω1 in its header (t0 and dt rescaled
    with ω1: the same τ). The real chunks that follow refuse as out of order and duplicate,
    then continue: their p (or ω1) is not the segment's, so they start a segment of their
    own (counted in rate_changes) instead of carrying the forged device on. Truth: the
    simulator's rate; 60 chunks after the forgery the estimates are within 0.5 % of it."""
    from gyro_ident.sim.simulation import GyroSimulation, make_config

    prm = preset("SET5").replace(omega1_rad_s=2e5)
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, seed=3), "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    chunks = [sim.next_chunk(1000) for _ in range(400)]
    late = []
    for k, c in enumerate(chunks):
        head: dict[str, Any] = dict(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                    time_unit=c.time_unit, drive=c.drive, sense=c.sense,
                                    p=prm.p, drive_effort=None)
        if k == 200:  # the forgery: seq + 2 at its exact t0
            nxt = chunks[202]
            scale = prm.omega1_rad_s / forged.get("omega1_rad_s", prm.omega1_rad_s)
            st, _ = step(st, SimpleNamespace(**{  # the wire's chunk carries ω1 as well
                **head, "seq": nxt.seq, "t0": nxt.t0 * scale, "dt": nxt.dt * scale,
                "drive": nxt.drive, "sense": nxt.sense, **forged}), cfg)
        st, ests = step(st, SimpleNamespace(**head, omega1_rad_s=prm.omega1_rad_s), cfg)
        if k >= 260:
            late += ests
    assert st.counters.rate_changes == 1 and st.counters.duplicate == 1
    assert late and all(abs(e.omega_z / prm.omega_z - 1.0) < 5e-3 for e in late)
    assert all(abs(e.omega_z_rad_s / (prm.omega_z * prm.omega1_rad_s) - 1.0) < 5e-3
               for e in late)


def test_a_seq_jump_to_the_end_of_its_range_counts_a_bounded_number_missing() -> None:
    """One chunk at seq 2^64 − 1 (a forgery: 2^64 chunks cannot have been missed) is one
    gap of at most MAX_MISSING_PER_GAP missing chunks, not a counter left at 1.8e19."""
    from gyro_ident.estimator.pipeline import MAX_MISSING_PER_GAP

    prm = preset("SET5")
    cfg = _cfg(prm)
    tau = DTAU * np.arange(2000)
    phi, theta = steady_signals(prm, tau)
    st = initial_state("g")
    for seq, t0 in ((0, 0.0), (2**64 - 1, 1000 * DTAU)):
        st, _ = step(st, Chunk(gyro_id="g", seq=seq, t0=t0, dt=DTAU, time_unit="tau",
                               drive=phi[:1000], sense=theta[:1000]), cfg)
    assert st.counters.gaps == 1 and st.counters.missing == MAX_MISSING_PER_GAP


@pytest.mark.parametrize(("field", "value"), [
    ("window_periods", 0.5), ("window_periods", 1e-300), ("window_periods", 1e10),
    ("output_decimation", 0), ("output_decimation", 10**23),
])
def test_windows_and_decimations_outside_their_range_are_refused(field: str,
                                                                 value: float) -> None:
    """A window under one drive period holds no demodulation period; a decimation of
    10²³ blocks overflowed the compiled kernels' int64: both refused by the model."""
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=field):
        _cfg(_PRM, **{field: value})
