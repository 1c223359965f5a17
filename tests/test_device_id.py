"""The pipeline's device-error fields (gyro_ident/estimator/device/device_id.py, device_fields.py)
on full-equation signals of the simulator: with a pilot tone the published quadrature,
c2 and Q are the simulated device's (truth from the simulator's parameters, the engine
itself checked against solve_ivp in tests/test_device_errors.py); without one the
quadrature comes from the assumed σ2, and ``quadrature_ambiguous`` says so when that
assumption is what separates it from the rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gyro_ident.estimator.pipeline import step
from gyro_ident.estimator.state import Chunk, Estimate, EstimatorConfig, initial_state
from gyro_ident.params import GyroParams, PilotTone, preset
from gyro_ident.sim.device_errors import kq_from_quadrature_rate
from gyro_ident.sim.simulation import GyroSimulation, make_config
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


def test_pilot_response_softens_the_sense_spring_for_the_drive_motion() -> None:
    """The cubic −α2 ϑ³ with the pilot's motion Z in it softens the spring the
    drive-frequency motion sees by (3/2) α2 |Z|² (its cross term), i.e. σ2 by ¾ α2 |Z|²
    (closed form: 4.0e−8 for |Z| = |F/D2(pp)| = 3.3e−4), which the 100 °/s quadrature
    turns into 2 ωq δσ2/c2 = 29 °/h of rate, 0.081 % of 10 °/s. Handed the pilot's σ2
    without it the published rate was off by 0.088 %; with it the error is below a
    quarter of that (measured 0.02 %), and the published σ2 is the device's."""
    prm = _device()
    tone = PilotTone(amplitude=2e-6, frequency=1.0 + 3e-3)
    pp = tone.frequency
    z_abs = tone.amplitude / abs(1.0 - pp * pp + 1j * prm.c2 * pp)  # (E10)
    d_sigma2 = 0.75 * prm.alpha2 * z_abs**2
    wq = prm.kq / ((1.0 - prm.j4) * prm.p)  # (E8)
    bias = 2.0 * wq * d_sigma2 / prm.c2 * OMEGA1  # rad/s
    rate = 0.1745
    assert bias / rate == pytest.approx(8.1e-4, rel=0.02)
    ests = [e for e in _run(prm, prm, tone, 36) if e.sense_model == "pilot"]
    late = ests[len(ests) // 2:]
    assert len(late) > 10
    err = float(np.median([e.omega_z * OMEGA1 - rate for e in late]))
    assert abs(err) < 0.25 * bias, (err, bias)
    assert abs(late[-1].sigma2_est - prm.sigma2) < 0.25 * d_sigma2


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


@pytest.mark.parametrize("start", ["settled", "paper"])
def test_no_quadrature_no_ambiguity_warning(start: str) -> None:
    """The paper's device (kq = 0), started at its steady state or at the paper's initial
    amplitudes: quadrature ≈ 0 at the end and no ambiguity warning, the start-up
    transient included (where (E12), a steady-state relation, read a quadrature; judged
    there, 4 false warnings)."""
    prm = preset("SET5").replace(omega1_rad_s=2 * math.pi * 1000.0)
    if start == "settled":
        prm = settled(prm)
    sim = GyroSimulation(make_config(params=prm, dtype="float64", samples_per_period=20),
                         "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    ests: list[Estimate] = []
    for i in range(40 if start == "settled" else 200):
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


def test_c1_follows_the_agc_effort_under_a_pll() -> None:
    """PLL/AGC drive with the gimbal damping c1 ramped by 10 % (a temperature ramp): with
    ``drive_locked`` each estimate's c1 by (E11) from the chunk's AGC effort follows the
    simulator's c1 (its truth, per chunk) to 1 %; without it there is no c1."""
    prm = _device()
    span_s = 40 * 20000 / (OMEGA1 * 20 / (2 * math.pi))  # the 40 chunks, in s
    sim = GyroSimulation(make_config(
        params=prm.replace(omega1_rad_s=OMEGA1), engine="full", dtype="float64",
        samples_per_period=20, omega_z=f"const:{10 * DEG}",
        drive=dict(mode="pll-agc", amplitude_setpoint=0.01),
        temperature=dict(profile=f"ramp:{0.2 * span_s},0,{span_s},10", c1_per_k=0.01)), "g")
    cfgs = {locked: EstimatorConfig(params=prm.replace(omega1_rad_s=OMEGA1),
                                    drive_locked=locked) for locked in (True, False)}
    states = {locked: initial_state("g") for locked in cfgs}
    worst = 0.0
    first_c1 = c1 = math.nan
    for i in range(40):
        c = sim.next_chunk(20000)
        assert c.c1_true is not None and c.drive_effort is not None
        chunk = Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt, time_unit=c.time_unit,
                      drive=c.drive, sense=c.sense, p=c.drive_frequency,
                      drive_effort=c.drive_effort)
        for locked, cfg in cfgs.items():
            states[locked], ests = step(states[locked], chunk, cfg)
            if not locked:
                assert all(e.c1_est is None for e in ests)
            elif i >= 10:  # past the drive's start-up
                c1 = float(c.c1_true.mean())
                first_c1 = c1 if math.isnan(first_c1) else first_c1
                assert ests and all(e.c1_est is not None for e in ests)
                worst = max(worst, max(abs(float(e.c1_est or 0.0) / c1 - 1.0) for e in ests))
    assert c1 / first_c1 - 1.0 > 0.05  # the ramp moved c1 (by 9 % over the checked chunks)
    assert worst < 0.01, worst  # measured: 0.08 %


def _ramp_rows(noise: float) -> list[tuple[float, float, float, float, float, float]]:
    """A temperature ramp moving σ2 by 3e-4 and c2 by −15 % in 1.3 s against a quadrature
    of 100 °/s, at 10 °/s, with pick-off noise of density ``noise``: per estimate (t,
    rate, std, σ2 error, c2 relative error, σ2 truth), against the simulator's σ2 and c2
    per chunk."""
    prm = _device()
    tone = PilotTone(amplitude=2e-6, frequency=1.0 + 3e-3)
    fs = OMEGA1 * 20 / (2 * math.pi)
    sim = GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=20,
        omega_z=f"const:{10 * DEG}", pilot=tone.model_dump(),
        temperature=dict(profile=f"ramp:0.3,0,{_RAMP_SPAN_S},10", sigma2_per_k=3e-5,
                         c2_per_k=-0.015),
        noise=dict(drive_noise_density=noise, sense_noise_density=noise) if noise else {}),
        "g")
    cfg = EstimatorConfig(params=prm, pilot={"tone": tone})
    st = initial_state("g")
    chunk = 1024
    rows: list[tuple[float, float, float, float, float, float]] = []
    for i in range(int(_RAMP_SPAN_S * fs / chunk)):
        c = sim.next_chunk(chunk)
        assert c.sigma2_true is not None and c.c2_true is not None
        st, ests = step(st, Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        s2_t, c2_t = float(c.sigma2_true.mean()), float(c.c2_true.mean())
        rows += [(c.t0 * 1.0, e.omega_z * OMEGA1, e.omega_z_std * OMEGA1, e.sigma2_est - s2_t,
                  float(e.c2_est or math.nan) / c2_t - 1.0, s2_t) for e in ests]
    return rows


_RAMP_SPAN_S = 1.6


def test_pilot_follows_a_temperature_ramp_of_sigma2_and_c2() -> None:
    """A temperature ramp moves σ2 by 3e-4 and c2 by −15 % in 1.3 s against a quadrature
    of 100 °/s: the pilot's trends (E13) hand σ2, c2 and kq with their rates to the
    dynamic filter (D11), where they are consider states. Noise-free (what is left is
    systematic), from 0.4 s after the ramp starts the filter holds σ2 to the
    simulator's truth within 1e-6 (a held σ2 would lag by up to a block's drift, which
    the quadrature turns into rate error), the published c2 follows within 0.5 % and
    the 10 °/s rate within 2 % (measured 0.15 %); through the start of the ramp, where
    the trends take up the new drift rate, the rate stays within 3× its value. With
    pick-off noise (1e-9 rad/√Hz, the realism bench's), ≤ 3 % of the estimates after
    0.4 s lie beyond 3 published std. (Noise-free, the std holds only the blocks'
    noise and the subtraction's residual, and the filter's systematic 0.1 % lies beyond
    it.)"""
    rows = _ramp_rows(0.0)
    late = [r for r in rows if 0.7 < r[0] < _RAMP_SPAN_S]
    assert late and late[-1][5] > 2e-4  # the ramp did move σ2
    assert max(abs(r[3]) for r in late) < 1e-6  # measured 4.1e-7 (the estimate lags its chunk)
    assert max(abs(r[4]) for r in late) < 5e-3  # measured 2.4e-4
    assert max(abs(r[1] / (10 * DEG) - 1.0) for r in late) < 0.02  # measured 0.15 %
    ramp = [r for r in rows if 0.3 < r[0] < _RAMP_SPAN_S]
    assert max(abs(r[1] / (10 * DEG) - 1.0) for r in ramp) < 3.0  # measured 0.35
    noisy = [r for r in _ramp_rows(1e-9) if 0.7 < r[0] < _RAMP_SPAN_S]
    beyond = sum(abs(r[1] - 10 * DEG) > 3.0 * r[2] for r in noisy) / len(noisy)
    assert beyond <= 0.03, beyond  # measured 1.2 %


def _thermal_run(told: float, pickoff: float = 1e-9, rms: bool = False
                 ) -> tuple[float, float]:
    """A device without quadrature or pilot, 10 °/s, Brownian θ1 = 1e-14 and pick-off
    noise of density ``pickoff``; the estimator told θ1 = ``told``: (fraction beyond 3
    published std, median |relative error|, or with ``rms`` the rms of |error|/std) of
    the estimates after ``settling``."""
    prm = _device().replace(kq=0.0)
    sim = GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=20,
        omega_z=f"const:{10 * DEG}", brownian=dict(thermal_variance_rad2=1e-14),
        noise=dict(drive_noise_density=pickoff, sense_noise_density=pickoff)), "g")
    cfg = EstimatorConfig(params=prm, dynamic={"thermal_variance_rad2": told})
    st = initial_state("g")
    z: list[float] = []
    err: list[float] = []
    for i in range(300):
        c = sim.next_chunk(1024)
        st, ests = step(st, Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        for e in ests:
            if i < 60 or any(w.code == "settling" for w in e.warnings):
                continue
            z.append(abs(e.omega_z * OMEGA1 - 10 * DEG) / (e.omega_z_std * OMEGA1))
            err.append(abs(e.omega_z * OMEGA1 / (10 * DEG) - 1.0))
    assert len(z) > 1000
    if rms:
        return sum(v > 3.0 for v in z) / len(z), math.sqrt(sum(v * v for v in z) / len(z))
    return sum(v > 3.0 for v in z) / len(z), sorted(err)[len(err) // 2]


def test_brownian_noise_told_to_the_filter_makes_its_std_honest() -> None:
    """The Brownian force noise moves the sense envelope as a rate noise does (E5); told
    θ1 (D12: process noise c2 θ1/(j3 p²) on each component of Θ) the dynamic filter's
    std covers ≥ 97 % of its errors against the simulator's constant rate; not told, it
    believes the envelope's thermal wander is rate and is overconfident."""
    z3_told, med_told = _thermal_run(1e-14)
    z3_not, med_not = _thermal_run(0.0)
    assert z3_told <= 0.03, (z3_told, med_told)  # measured 0 (median error 0.7 %)
    assert z3_not > 0.05, (z3_not, med_not)  # measured 0.18 (median error 1.4 %)


def test_std_not_inflated_by_the_thermal_wander_of_the_rate_slope() -> None:
    """On a device whose sense noise is almost all Brownian (pick-off 1e−12), the
    filter's ω̇z wanders with the thermal noise, and (D13) read that wander as rate
    acceleration: rms |error|/std was 0.60 (a std 1.45× too wide; without (D13) 0.87).
    With the noise part of ω̇z's motion, (K S Kᵀ)_ω̇ω̇ per block, taken off, the rms is
    between 0.8 and 1.2 (measured 0.87) and no estimate lies beyond 3 std (≤ 1 %)."""
    z3, rms = _thermal_run(1e-14, pickoff=1e-12, rms=True)
    assert 0.8 <= rms <= 1.2, rms
    assert z3 <= 0.01, z3


def test_pilot_prediction_is_exact_for_a_linearly_drifting_stiffness() -> None:
    """(E14): the pilot response Z(τ) = F/D2(τ) to a sense stiffness that drifts linearly
    (a temperature ramp) is predicted from Z and Ż at τ_ref exactly, closed form, up to
    the reach where the straight line is used; the straight line Z + Ż d would be off by
    |Z| (Ż d/Z)² (1.6e-4 of |Z| here, a block ahead)."""
    from gyro_ident.estimator.device.device_id import _line

    force, d0, d_rate = 2e-6 + 0j, complex(-6e-3, 1e-3), complex(-4.6e-9, -5e-11)
    z0, z_rate = force / d0, -force * d_rate / d0**2
    line = (z0, z_rate, 0.5 * z0, 0.5 * z_rate, 1000.0)
    d = np.linspace(-16750.0, 25000.0, 7)  # up to 1.5 lock-in blocks ahead
    exact = force / (d0 + d_rate * d)
    zs, zp = _line(line, 1000.0 + d)
    assert np.max(np.abs(zs / exact - 1.0)) < 1e-12
    assert np.max(np.abs(zp / (0.5 * exact) - 1.0)) < 1e-12
    straight = z0 + z_rate * d
    assert np.max(np.abs(straight / exact - 1.0)) > 1e-5  # what (E14) removes
