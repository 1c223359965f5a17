"""The pilot stage on a quadrature-dominated device from a cold start (issue 20): the
device class of docs/device-errors.md with quadrature 10× the rate, the estimator told a
nominal c2 (10 % off), σ2 = 0 and kq = 0. Truth: the simulator's parameters and its
per-chunk σ2, c2 (the engine itself is checked against solve_ivp in
tests/test_device_errors.py). And the sense cubic's mixing products (E17) against a
least-squares fit of the simulated sense signal at their frequencies.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest

from gyro_ident.estimator.device.device_id import mixing_coefficients, mixing_products
from gyro_ident.estimator.device.pilot import SenseEstimate
from gyro_ident.estimator.pipeline import step
from gyro_ident.estimator.state import Chunk, Estimate, EstimatorConfig, initial_state
from gyro_ident.params import GyroParams, PilotTone
from gyro_ident.sim.simulation import Chunk as SimChunk
from gyro_ident.sim.simulation import GyroSimulation, make_config

SPP = 16
DT = 2.0 * math.pi / SPP
C2 = 5e-4
TC = 2.0 / C2  # sense time constant


def _device() -> GyroParams:
    """c1 = c2 = 5e-4, α = 1, kq = 1e-4 (kq² = 0.04 c1 c2), ωz = 1e-5: quadrature 10×."""
    return GyroParams(sigma1=0.0, sigma2=1e-4, f0=4.5e-6, alpha1=1.0, alpha2=1.0, c1=5e-4,
                      c2=C2, omega_z=1e-5, j3=1.0, kq=1e-4)


TONE = PilotTone(amplitude=2e-6, frequency=1.0 + 3.0 * C2, phase_rad=0.0)


def _chunks(prm: GyroParams, tone: PilotTone, span_tau: float, noise: float,
            temperature: dict[str, Any] | None = None,
            ) -> Iterator[tuple[int, SimChunk, Sequence[Estimate]]]:
    """The device with the pilot ``tone`` from a cold start over ``span_tau``, pick-off
    noise ``noise`` per sample (and the simulator's ``temperature`` profile): each
    1024-sample chunk's first sample, the chunk, and the estimates it completed, the
    estimator told a nominal device (c2 10 % high, σ2 = kq = 0) and the tone."""
    density = noise * math.sqrt(DT)  # σ per sample
    sim = GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=SPP,
        pilot=tone.model_dump(), temperature=temperature,
        noise=dict(drive_noise_density=density, sense_noise_density=density)), "g")
    cfg = EstimatorConfig(params=prm.replace(c2=1.1 * C2, sigma2=0.0, kq=0.0, omega_z=0.0),
                          pilot={"tone": tone})
    st = initial_state("g")
    n = 0
    while n * DT < span_tau:
        c = sim.next_chunk(1024)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        yield n, c, ests
        n += 1024


def _run(span_tau: float, noise: float) -> tuple[list[Estimate], np.ndarray]:
    """The cold-start run: estimates and the simulator's (τ, c2, σ2) per chunk."""
    out: list[Estimate] = []
    truth = []
    for n, c, ests in _chunks(_device(), TONE, span_tau, noise):
        out += ests
        truth.append(((n + 512) * DT, C2, float(c.sigma2_true.mean())))
    return out, np.asarray(truth)


@pytest.fixture(scope="module")
def cold_start() -> tuple[list[Estimate], np.ndarray]:
    return _run(15.0 * TC, 2e-6)


def test_locks_within_8_sense_time_constants(
        cold_start: tuple[list[Estimate], np.ndarray]) -> None:
    """From 8 sense time constants on (the hold-out took 25) the published c2 stays within
    0.1 % and σ2 within 1e-6 of the device's, and the rate within 3 % (measured: from
    3.1 tc; after 8 tc c2 within 2e-4, σ2 within 4e-8, rate 0.1 % median)."""
    ests, _ = cold_start
    late = [e for e in ests if e.tau >= 8.0 * TC]
    assert len(late) > 100
    assert max(abs(e.c2_est / C2 - 1.0) for e in late if e.c2_est) <= 1e-3
    assert max(abs(e.sigma2_est - 1e-4) for e in late) <= 1e-6
    assert float(np.median([abs(e.omega_z / 1e-5 - 1.0) for e in late])) <= 0.03
    assert all(e.sense_model == "pilot" for e in late)


def test_honest_from_the_first_estimate(
        cold_start: tuple[list[Estimate], np.ndarray]) -> None:
    """Over the whole run, start-up included, ≤ 3 % of the estimates lie beyond 3 std of
    the true rate (the told kq = 0 and σ2 = 0 put the first rates at 20–30× the truth);
    every estimate before the first lock-in block carries ``unidentified``, and none
    after it."""
    ests, _ = cold_start
    z = np.array([abs(e.omega_z - 1e-5) / e.omega_z_std for e in ests])
    assert float(np.mean(z > 3.0)) <= 0.03
    unknown = [any(w.code == "unidentified" for w in e.warnings) for e in ests]
    first = unknown.index(False)
    assert first > 0 and not any(unknown[first:])
    assert all(e.sense_model == "assumed" for e in ests[:first])
    early = ests[:first]
    assert max(abs(e.omega_z / 1e-5 - 1.0) for e in early) > 5.0  # they were far off


def test_mixing_products_match_the_simulated_sense_signal() -> None:
    """Noise-free, the sense signal's lines at 2p − pp and 2pp − p (fitted by least
    squares with the drive and pilot tones over the steady state) are the cubic's mixing
    products of (E17) computed from the fitted Bϑ and Z and the device's σ2, c2, within
    5 % (the third-order terms of the describing function left out)."""
    prm = _device()
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=SPP, pilot=TONE.model_dump()), "g")
    sim.next_chunk(int(20.0 * TC / DT))  # the start-up decayed (e^-20)
    n = int(4.0 * 2.0 * math.pi / (3.0 * C2) / DT)  # four drive-pilot beats
    c = sim.next_chunk(n)
    tau = (c.k0 + np.arange(n)) * DT
    pp = TONE.frequency
    freqs = [1.0, pp, 2.0 - pp, 2.0 * pp - 1.0]
    a = np.column_stack([f(w * tau) for w in freqs for f in (np.cos, np.sin)])
    coef, *_ = np.linalg.lstsq(a, np.asarray(c.sense, dtype=float), rcond=None)
    ph = [complex(coef[2 * i], -coef[2 * i + 1]) for i in range(4)]  # Re[X e^{iωτ}]
    b_theta, z = ph[0], ph[1]
    sense = SenseEstimate(sigma2=prm.sigma2, sigma2_std=0.0, c2=C2, c2_std=0.0,
                          q_factor=(1 + prm.sigma2) / C2, q_factor_std=0.0)
    mix = mixing_coefficients(b_theta, z, 1.0, pp, sense, prm.alpha2)
    pred = mixing_products(mix, np.full(n, z), tau, pp * tau)
    fit = (a[:, 4:] @ coef[4:])
    assert float(np.std(fit)) > 1e-8  # the lines are there
    assert float(np.std(pred - fit)) <= 0.05 * float(np.std(fit))


def test_the_std_holds_a_ramp_that_starts_between_two_lock_in_blocks() -> None:
    """(E18): the worst device of the lock-in bench (quadrature 10×, kq² = 0.001 c1 c2,
    the pilot 2 c2 from p, where a lock-in block lasts 3.1 sense time constants), locked,
    then a temperature ramp moving c2 by 1 % per sense time constant. Against the
    simulator's rate, at most 3 % of the estimates of the 3 time constants after the
    ramp's start lie beyond 3 published std (without (E18): 34 % in the second)."""
    c1 = c2 = C2
    kq = math.sqrt(0.001 * c1 * c2)
    prm = GyroParams(sigma1=0.0, sigma2=1e-4, f0=4.5e-6, alpha1=1.0, alpha2=1.0, c1=c1,
                     c2=c2, omega_z=kq / 10.0, j3=1.0, kq=kq)
    tone = PilotTone(amplitude=2e-6, frequency=1.0 + 2.0 * C2, phase_rad=0.0)
    start, span, kelvin = 60_000.0, 80_000.0, 20.0
    temperature = dict(profile=f"ramp:{start!r},0,{start + span!r},{kelvin!r}",
                       sigma2_per_k=2e-4 / kelvin, c2_per_k=0.2 / kelvin)
    z: list[float] = []
    for _, _, ests in _chunks(prm, tone, start + 3.0 * TC, 2e-6, temperature):
        z += [abs(e.omega_z - prm.omega_z) / e.omega_z_std for e in ests
              if e.tau >= start]
    assert len(z) > 150
    assert float(np.mean(np.asarray(z) > 3.0)) <= 0.03


def _ramp_start_c2_error() -> float:
    """The largest |c2/truth − 1| published over a temperature ramp's first 5 sense time
    constants (c2 +5 % and σ2 +5e-5 over them, from τ = 15 tc on: the lock-in bench's
    ramp rate), the device locked before it."""
    start, end = 15.0 * TC, 20.0 * TC
    temperature = dict(profile=f"ramp:{start!r},0,{end!r},1.0", sigma2_per_k=5e-5,
                       c2_per_k=0.05)
    worst = 0.0
    for _, c, ests in _chunks(_device(), TONE, end, 2e-6, temperature):
        c2_true = float(c.c2_true.mean()) if c.c2_true is not None else C2
        worst = max([worst] + [abs(e.c2_est / c2_true - 1.0) for e in ests
                               if e.tau >= start and e.c2_est])
    return worst


def test_the_block_holding_a_ramps_start_does_not_set_the_slope(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The block that holds a ramp's start misfits at the drive tone (the near-resonant
    drive-frequency response's lag steps there, and leaks into the pilot's bins, where a
    line through the block reads it as a c2 slope of the wrong sign): its c2 slope is not
    taken, only doubted. Over the ramp's first 5 sense time constants the published c2
    stays within 2.5 % of the truth (measured 2.0 %); with the misfit test off
    (threshold infinite) it runs beyond 3 % (measured 3.9 %: the wrong-way slope carried
    a block ahead). Where the start falls in the blocks decides how wrong that slope is
    (started 5 sense time constants sooner, both read 2.3 %)."""
    assert _ramp_start_c2_error() <= 0.025
    from gyro_ident.estimator.device import device_id
    monkeypatch.setattr(device_id, "MISFIT_VARIANCE_RATIO", math.inf)
    assert _ramp_start_c2_error() > 0.03
