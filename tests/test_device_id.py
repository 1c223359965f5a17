"""The pipeline's device-error fields (gyro_ident/estimator/device_id.py, device_fields.py)
on full-equation signals of the simulator: with a pilot tone the published quadrature,
c2 and Q are the simulated device's (truth from the simulator's parameters, the engine
itself checked against solve_ivp in tests/test_device_errors.py); without one the
quadrature comes from the assumed σ2, and ``quadrature_ambiguous`` says so when that
assumption is what separates it from the rate.
"""

from __future__ import annotations

import math

import pytest

from gyro_ident.estimator.pipeline import step
from gyro_ident.estimator.state import Chunk, Estimate, EstimatorConfig, initial_state
from gyro_ident.params import GyroParams, PilotTone, preset
from sim_node.device_errors import kq_from_quadrature_rate
from sim_node.simulation import GyroSimulation, make_config
from tests.fleet_harness import settled

OMEGA1 = 1e5
DEG = math.pi / 180.0


def _device() -> GyroParams:
    prm = GyroParams(sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0, omega1_rad_s=OMEGA1)
    return prm.replace(kq=kq_from_quadrature_rate(prm, 100.0 * DEG / OMEGA1))  # 100 °/s


def _run(sim_prm: GyroParams, est_prm: GyroParams, pilot: PilotTone | None, chunks: int,
         told: bool = True) -> list[Estimate]:
    extra = {} if pilot is None else {"pilot": pilot.model_dump()}
    sim = GyroSimulation(make_config(params=sim_prm, engine="full", dtype="float64",
                                     samples_per_period=20, omega_z="const:0.1745",
                                     **extra), "g")
    cfg = EstimatorConfig(params=est_prm, pilot=None if (pilot is None or not told)
                          else {"tone": pilot})
    st = initial_state("g")
    out: list[Estimate] = []
    for i in range(chunks):
        c = sim.next_chunk(20000)
        st, ests = step(st, Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        out += ests
    return out


def test_pilot_tone_gives_quadrature_c2_and_q_of_the_device() -> None:
    """The device's c2 is 10 % off the parameters the estimator is given: the pilot finds
    the true one (and Q), and the quadrature of 100 °/s within 1 %."""
    true = _device().replace(c2=1.1e-3)
    told = _device()
    tone = PilotTone(amplitude=2e-6, frequency=1.0 + 3e-3)
    ests = _run(true, told, tone, 30)
    settled = [e for e in ests if e.sense_model == "pilot"]
    assert settled and len(settled) < len(ests)  # the first lock-in block takes a while
    assert all(any(w.code == "settling" for w in e.warnings) for e in ests
               if e.sense_model == "assumed")
    e = settled[-1]
    assert e.c2_est is not None and e.q_factor is not None and e.quadrature is not None
    assert e.c2_est == pytest.approx(1.1e-3, rel=0.005)
    assert e.q_factor == pytest.approx(1.0 / 1.1e-3, rel=0.005)  # (1 + σ2)/c2, σ2 = 0
    wq_true = true.kq / ((1.0 - true.j4) * true.p)  # (E8)
    assert e.quadrature == pytest.approx(wq_true, rel=0.01)
    assert e.quadrature_std is not None and 0.0 < e.quadrature_std < 0.01 * wq_true


def test_without_pilot_the_quadrature_is_assumed_and_flagged() -> None:
    """No pilot: quadrature by (E12) with the parameters' σ2; 100 °/s of it against a rate
    of 10 °/s is ambiguous (a σ2 error of 1e-5 moves ≈ 2 °/s into the rate)."""
    prm = _device()
    ests = _run(prm, prm, None, 4)
    late = ests[len(ests) // 2:]
    assert late and all(e.sense_model == "assumed" for e in late)
    wq_true = prm.kq / ((1.0 - prm.j4) * prm.p)
    assert all(e.quadrature == pytest.approx(wq_true, rel=0.02) for e in late)
    flagged = [any(w.code == "quadrature_ambiguous" for w in e.warnings) for e in late]
    steady = [not any(w.code in ("transient", "settling") for w in e.warnings) for e in late]
    assert all(f for f, s in zip(flagged, steady, strict=True) if s)  # judged when steady
    assert sum(flagged) >= 0.9 * len(late)


def test_no_quadrature_no_ambiguity_warning() -> None:
    """The paper's device (kq = 0), started at its steady state: quadrature ≈ 0 and no
    ambiguity warning."""
    prm = settled(preset("SET5")).replace(omega1_rad_s=2 * math.pi * 1000.0)
    sim = GyroSimulation(make_config(params=prm, dtype="float64", samples_per_period=20),
                         "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    ests: list[Estimate] = []
    for i in range(40):
        c = sim.next_chunk(1000)
        st, e = step(st, Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt, time_unit=c.time_unit,
                               drive=c.drive, sense=c.sense), cfg)
        ests += e
    assert ests
    assert not any(w.code == "quadrature_ambiguous" for e in ests for w in e.warnings)
    late = ests[-10:]
    assert all(e.quadrature is not None and abs(e.quadrature) < 1e-3 * abs(e.omega_z)
               for e in late)


def test_pilot_stage_output_does_not_depend_on_the_chunking() -> None:
    """The lock-in, the pilot subtraction (switching at block ends) and the hand-over to
    the dynamic filter (D11) (at block ends too) give the same estimates, bit for bit,
    for any chunking of the same samples."""
    prm = _device().replace(kq=0.0, omega_z=2e-6)
    tone = PilotTone(amplitude=2e-6, frequency=1.0 + 3e-3)
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, pilot=tone.model_dump()), "g")
    whole = sim.next_chunk(200_000)
    cfg = EstimatorConfig(params=prm, pilot={"tone": tone})
    results = []
    for sizes in ([200_000], [20_000] * 10, [1, 53_333, 7, 90_000, 56_659]):
        assert sum(sizes) == 200_000
        st = initial_state("g")
        out: list[Estimate] = []
        pos = 0
        for i, n in enumerate(sizes):
            sl = slice(pos, pos + n)
            st, ests = step(st, Chunk(gyro_id="g", seq=i, t0=whole.t0 + pos * whole.dt,
                                      dt=whole.dt, time_unit=whole.time_unit,
                                      drive=whole.drive[sl], sense=whole.sense[sl]), cfg)
            out += ests
            pos += n
        results.append([(e.tau, e.omega_z, e.omega_z_std, e.quadrature, e.c2_est,
                         e.sense_model) for e in out])
    assert len(results[0]) > 100
    assert any(r[5] == "pilot" for r in results[0])
    assert results[0] == results[1] == results[2]
