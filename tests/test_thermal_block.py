"""Brownian noise in a lock-in block (gyro_ident/estimator/device/thermal_block.py, (E15)) and
the blocks' quadrature std on a device whose sense noise is mostly Brownian.

References: the closed-form variance of the mean of an Ornstein–Uhlenbeck process, a
Monte-Carlo of the process by its exact discretisation (numpy's seeded generator, not
our code), and the simulator's full equations with Brownian torque noise (itself
checked against fluctuation–dissipation in tests/test_device_errors.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gyro_ident.estimator.device.pilot import (
    PROBE_BINS,
    BlockPhasors,
    PilotTone,
    default_block_samples,
    initial_lockin_state,
    lockin_step,
)
from gyro_ident.estimator.device.quadrature import identify_block
from gyro_ident.estimator.device.thermal_block import thermal_block_variances
from gyro_ident.params import GyroParams
from gyro_ident.sim.device_errors import kq_from_quadrature_rate
from gyro_ident.sim.simulation import GyroSimulation, make_config


def test_block_mean_variance_is_the_ornstein_uhlenbeck_closed_form() -> None:
    """ν = 0: var(mean) = (q/(a² T)) [1 − (1 − e^{−aT})/(aT)] per component."""
    q, a, span = 2e-12, 5e-4, 16755.0
    centre, _, _ = thermal_block_variances(q, a, 0.0, span, PROBE_BINS, m=1024)
    at = a * span
    exact = q / (a * a * span) * (1.0 - (1.0 - math.exp(-at)) / at)
    assert centre == pytest.approx(exact, rel=2e-3)


def test_block_variances_match_a_monte_carlo_of_the_process() -> None:
    """Θ' = −(a − iν)Θ + w sampled exactly (AR(1) with the matching innovation) over
    2,000 blocks: the block mean's, the u-coefficient's and a probe's variance agree
    with (E15)'s integrals within the Monte-Carlo's sampling error."""
    rng = np.random.default_rng(3)
    q, a, nu, span, n = 2e-12, 5e-4, 3e-4, 16755.0, 400
    h = span / n
    rho = np.exp(-(a - 1j * nu) * h)
    sd = math.sqrt(q / (2.0 * a) * (1.0 - math.exp(-2.0 * a * h)))  # per component
    blocks = 2000
    w = sd * (rng.standard_normal((blocks, n)) + 1j * rng.standard_normal((blocks, n)))
    theta = np.empty((blocks, n), dtype=complex)
    theta[:, 0] = math.sqrt(q / (2.0 * a)) * (rng.standard_normal(blocks)
                                              + 1j * rng.standard_normal(blocks))
    for k in range(1, n):
        theta[:, k] = rho * theta[:, k - 1] + w[:, k]
    u = (np.arange(n) + 0.5) / n - 0.5
    mean = theta.mean(axis=1)
    slope = (theta * u).mean(axis=1) / np.mean(u * u)
    probe = (theta * np.exp(-2j * math.pi * 2.0 * u)).mean(axis=1)  # 2 bins off
    centre, rate_u, _ = thermal_block_variances(q, a, nu, span, PROBE_BINS, m=n)
    _, _, at_2 = thermal_block_variances(q, a, nu, span, (2.0,), m=n)

    def per_component(z: np.ndarray) -> float:
        return float(np.mean(np.concatenate([z.real, z.imag]) ** 2))

    assert per_component(mean) == pytest.approx(centre, rel=0.1)
    assert per_component(slope) == pytest.approx(rate_u, rel=0.1)
    assert per_component(probe) == pytest.approx(at_2, rel=0.1)
    # tuned (ν = 0), the probes see the Lorentzian's shoulders only
    centre_0, _, probes_0 = thermal_block_variances(q, a, 0.0, span, PROBE_BINS)
    assert probes_0 < 0.3 * centre_0


def _brownian_blocks(beats: float, count: int
                     ) -> tuple[GyroParams, PilotTone, list[BlockPhasors]]:
    """A mode-matched device, 100 °/s quadrature, a pilot tone 3 c2 above the drive,
    Brownian θ1 = 1e-14 and a quiet pick-off (1e-10): the device, the tone and its first
    ``count`` lock-in blocks of ``beats`` drive–pilot beats."""
    prm = GyroParams(sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0, omega1_rad_s=1e5)
    prm = prm.replace(kq=kq_from_quadrature_rate(prm, 100.0 * math.pi / 180.0 / 1e5))
    tone = PilotTone(amplitude=2e-6, frequency=prm.p + 3.0 * prm.c2)
    dt = 2.0 * math.pi / (20.0 * prm.p)
    sim = GyroSimulation(make_config(
        params=prm, engine="full", dtype="float64", samples_per_period=20,
        pilot=tone.model_dump(), brownian=dict(thermal_variance_rad2=1e-14),
        noise=dict(drive_noise_density=1e-10, sense_noise_density=1e-10)), "g")
    n_blk = default_block_samples(prm.p, tone.frequency, dt, beats=beats)
    st = initial_lockin_state(n_blk, tone.frequency, dt, p=prm.p)
    blocks: list[BlockPhasors] = []
    while len(blocks) < count:
        c = sim.next_chunk(8192)
        st, done = lockin_step(st, c.drive, c.sense, prm.p)
        blocks += done
    return prm, tone, blocks


def test_quadrature_std_honest_on_a_brownian_dominated_device() -> None:
    """A mode-matched device, 100 °/s quadrature, a pilot tone, Brownian θ1 = 1e-14 and
    a quiet pick-off: over 30 blocks the quadrature's errors, each over its own std,
    have an rms between 0.6 and 1.5 when the blocks are told θ1 (measured 0.90);
    counted from the probes alone (θ1 not told) the std is too small by a third or more
    (measured rms 1.32; without the centre phasor's noise at all, as before (E15), the
    bench's blocks scattered 2× their std)."""
    prm, tone, blocks = _brownian_blocks(8.0, 33)
    wq = prm.kq / ((1.0 - prm.j4) * prm.p)  # (E8)
    z_told, z_probes = [], []
    for b in blocks[3:]:
        for told, out in ((1e-14, z_told), (0.0, z_probes)):
            _, sep = identify_block(b, tone, prm.p, prm, thermal_variance_rad2=told)
            out.append((sep.quadrature - wq) / sep.quadrature_std)
    rms_told = float(np.sqrt(np.mean(np.square(z_told))))
    rms_probes = float(np.sqrt(np.mean(np.square(z_probes))))
    assert 0.6 < rms_told < 1.5, rms_told
    assert rms_probes > 1.25 * rms_told, (rms_probes, rms_told)


def test_pilot_c2_std_holds_the_brownian_noise_in_2_beat_blocks() -> None:
    """The same device with the stage's default 2-beat blocks, whose noise probes sit on
    each tone's far side (they see less of the resonant Brownian noise than the pilot
    does): over 30 blocks c2's errors, each over its own std, have an rms between 0.6
    and 1.5 when the blocks are told θ1 (E15 for the pilot phasor; measured 0.78); from
    the probes alone the std is too small by more than half (measured rms 4.1)."""
    prm, tone, blocks = _brownian_blocks(2.0, 34)
    z_told, z_probes = [], []
    for b in blocks[4:]:
        for told, out in ((1e-14, z_told), (0.0, z_probes)):
            sense, _ = identify_block(b, tone, prm.p, prm, thermal_variance_rad2=told)
            out.append((sense.c2 - prm.c2) / sense.c2_std)
    rms_told = float(np.sqrt(np.mean(np.square(z_told))))
    rms_probes = float(np.sqrt(np.mean(np.square(z_probes))))
    assert 0.6 < rms_told < 1.5, rms_told
    assert rms_probes > 2.0 * rms_told, (rms_probes, rms_told)
