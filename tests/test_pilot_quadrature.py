"""Pilot-tone sense identification, quadrature/Coriolis separation and c1 from the AGC
effort (gyro_ident/estimator/device/pilot.py, quadrature.py, agc.py) on full-equation signals.

The truth is the simulated device's parameters (the simulator integrates (E1)-(E2) and
is itself checked against solve_ivp in tests/test_device_errors.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gyro_ident.errors import ParameterError
from gyro_ident.estimator.device.agc import C1Tracker, C1TrackerState, c1_from_effort
from gyro_ident.estimator.device.pilot import (
    BlockPhasors,
    PilotTone,
    default_block_samples,
    identify_sense,
    initial_lockin_state,
    lockin_step,
)
from gyro_ident.estimator.device.quadrature import (
    identify_block,
    quadrature_ambiguous,
    rate_bias_per_sigma2,
    separate,
)
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.simulation import GyroSimulation, make_config

DEVICE = GyroParams(sigma1=0.0, sigma2=3e-4, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=2e-3,
                    c2=2e-3, omega_z=2e-6, j3=1.0, kq=2e-4)
DT = 2.0 * math.pi / 20.0
TONE = PilotTone(amplitude=5e-6, frequency=1.006, phase_rad=0.4)


def _blocks(prm: GyroParams, n_chunks: int, chunk: int = 4000, pilot: bool = True,
            **kw: object) -> tuple[list[BlockPhasors], list[float], list[float]]:
    extra = dict(pilot=TONE.model_dump()) if pilot else {}
    sim = GyroSimulation(make_config(params=prm, dtype="float64", samples_per_period=20,
                                     **extra, **kw), "g1")
    st = initial_lockin_state(default_block_samples(prm.p, TONE.frequency, DT),
                              TONE.frequency, DT, p=prm.p)
    out: list[BlockPhasors] = []
    efforts: list[float] = []
    freqs: list[float] = []
    for _ in range(n_chunks):
        c = sim.next_chunk(chunk)
        assert c.drive_frequency is not None and c.drive_effort is not None
        st, done = lockin_step(st, c.drive, c.sense, c.drive_frequency)
        out.extend(done)
        efforts += [c.drive_effort] * len(done)
        freqs += [c.drive_frequency] * len(done)
    return out, efforts, freqs


def test_lockin_is_chunking_invariant() -> None:
    sim = GyroSimulation(make_config(params=DEVICE, dtype="float64", samples_per_period=20,
                                     pilot=TONE.model_dump()), "g1")
    c = sim.next_chunk(120000)
    results = []
    for sizes in ([120000], [1, 26666, 2, 93331], [14001] * 8 + [8000 - 8]):
        st = initial_lockin_state(26668, TONE.frequency, DT, p=1.0)
        blocks: list[BlockPhasors] = []
        pos = 0
        for s in sizes:
            st, done = lockin_step(st, c.drive[pos:pos + s], c.sense[pos:pos + s], 1.0)
            blocks += done
            pos += s
        results.append([(b.b_phi, b.b_theta, b.z_phi, b.z_theta) for b in blocks])
    assert len(results[0]) == 4
    with pytest.raises(ParameterError, match="beats"):
        initial_lockin_state(5000, TONE.frequency, DT, p=1.0)
    assert results[0] == results[1] == results[2]


def test_pilot_identifies_sigma2_c2_and_separates_rate_from_quadrature() -> None:
    blocks, _, _ = _blocks(DEVICE, 40)
    sense, sep = identify_block(blocks[-1], TONE, 1.0, DEVICE)
    assert abs(sense.sigma2 - DEVICE.sigma2) < 1e-8
    assert sense.c2 == pytest.approx(DEVICE.c2, rel=1e-5)
    assert sense.q_factor == pytest.approx((1 + DEVICE.sigma2) / DEVICE.c2, rel=1e-5)
    wq = DEVICE.kq / ((1 - DEVICE.j4) * DEVICE.p)  # (E8)
    assert sep.quadrature == pytest.approx(wq, rel=1e-5)
    assert sep.omega_z == pytest.approx(DEVICE.omega_z, rel=1e-4)  # quadrature is 100×


@pytest.mark.parametrize("rate_over_c2", [0.5, 1.6, 3.2])
def test_a_rate_as_large_as_the_sense_bandwidth_is_identified(rate_over_c2: float) -> None:
    """SET5 (c2 = 5e-4) at ωz up to 3.2 c2, no noise, a pilot 3 c2 above p: the Coriolis
    coupling of the pilot (G12 = i pp ωz) is solved for, not iterated a fixed number of
    times (3 passes left c2 3 % off at 1.6 c2; at 3.2 c2 the iteration diverges)."""
    set5 = preset("SET5")
    prm = set5.replace(omega_z=rate_over_c2 * set5.c2)
    tone = PilotTone(amplitude=2e-6, frequency=prm.p + 3.0 * prm.c2, phase_rad=0.0)
    sim = GyroSimulation(make_config(params=prm, dtype="float64", samples_per_period=20,
                                     pilot=tone.model_dump()), "g1")
    st = initial_lockin_state(default_block_samples(prm.p, tone.frequency, DT),
                              tone.frequency, DT, p=prm.p)
    blocks: list[BlockPhasors] = []
    while len(blocks) < 12:  # 5 sense time constants: the start-up has decayed
        c = sim.next_chunk(20000)
        st, done = lockin_step(st, c.drive, c.sense, prm.p)
        blocks += done
    sense, sep = identify_block(blocks[-1], tone, prm.p, prm)
    assert sense.c2 == pytest.approx(prm.c2, rel=2e-4)
    assert abs(sense.sigma2) < 1e-7
    assert sep.omega_z == pytest.approx(prm.omega_z, rel=2e-4)


def test_stds_cover_the_errors_with_noise() -> None:
    blocks, _, _ = _blocks(DEVICE, 60, noise=dict(sense_noise_density=2e-6,
                                                  drive_noise_density=2e-6),
                           brownian=dict(thermal_variance_rad2=1e-12))
    wq = DEVICE.kq / DEVICE.p
    errs = []
    for b in blocks[3:]:
        sense, sep = identify_block(b, TONE, 1.0, DEVICE)
        assert sense.sigma2_std > 0 and sense.c2_std > 0 and sep.omega_z_std > 0
        errs.append(((sense.sigma2 - DEVICE.sigma2) / sense.sigma2_std,
                     (sense.c2 - DEVICE.c2) / sense.c2_std,
                     (sep.omega_z - DEVICE.omega_z) / sep.omega_z_std,
                     (sep.quadrature - wq) / sep.quadrature_std))
        assert abs(sense.sigma2 - DEVICE.sigma2) < 1e-5
    assert np.max(np.abs(errs)) < 6.0


def test_without_pilot_a_wrong_sigma2_biases_the_rate_as_predicted() -> None:
    blocks, _, _ = _blocks(DEVICE, 40, pilot=False)
    b = blocks[-1]
    delta = 1e-5
    good = separate(b.b_phi, b.b_theta, 1.0, DEVICE.sigma2, DEVICE.c2, DEVICE)
    bad = separate(b.b_phi, b.b_theta, 1.0, DEVICE.sigma2 + delta, DEVICE.c2, DEVICE)
    # true σ2, c2: within 1e-3 of the rate, i.e. 1e-5 of the quadrature (E12's
    # harmonic balance neglects higher harmonics of the cubic)
    assert good.omega_z == pytest.approx(DEVICE.omega_z, rel=1e-3)
    predicted = rate_bias_per_sigma2(b.b_phi, b.b_theta, 1.0, DEVICE.sigma2, DEVICE) * delta
    assert abs(bad.omega_z - good.omega_z) == pytest.approx(predicted, rel=0.02)
    # the tuned-device estimate 2 ωq δσ2/c2 (docs/device-errors.md); σ2 − σ1 = 0.15 c2 here
    assert predicted == pytest.approx(2 * (DEVICE.kq / DEVICE.p) * delta / DEVICE.c2, rel=0.15)
    amb, bias = quadrature_ambiguous(b.b_phi, b.b_theta, 1.0, DEVICE.sigma2, DEVICE,
                                     sigma2_uncertainty=delta, tolerance=0.01 * DEVICE.omega_z,
                                     pilot=False)
    assert amb and bias == pytest.approx(predicted)
    assert not quadrature_ambiguous(b.b_phi, b.b_theta, 1.0, DEVICE.sigma2, DEVICE, delta,
                                    0.01 * DEVICE.omega_z, pilot=True)[0]


def test_separation_reduces_to_88_on_the_paper_device() -> None:
    """σ2 = 0, kq = 0, Ψ1 − Ψ2 = π: ωz = a2 c2/a1 (88)."""
    prm = preset("SET5").replace(alpha2=0.0)
    a1, a2 = 2.49e-4, 4.0e-3
    sep = separate(complex(a1, 0.0), complex(-a2, 0.0), 1.0, 0.0, prm.c2, prm)
    assert sep.omega_z == pytest.approx(a2 * prm.c2 / a1, rel=1e-14)
    assert sep.quadrature == pytest.approx(0.0, abs=1e-18)


def test_c1_tracked_from_the_agc_effort() -> None:
    blocks, efforts, freqs = _blocks(DEVICE, 50, drive=dict(mode="pll-agc"))
    tracker = C1Tracker(horizon=4)
    st = C1TrackerState()
    for b, f, p in zip(blocks[-4:], efforts[-4:], freqs[-4:], strict=True):
        _, sep = identify_block(b, TONE, p, DEVICE)
        kq = sep.quadrature * p
        st = tracker.step(st, c1_from_effort(f, b.b_phi, b.b_theta, p, sep.omega_z, kq,
                                             DEVICE))
    assert st.mean == pytest.approx(DEVICE.c1, rel=1e-3)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ParameterError, match="block_samples"):
        initial_lockin_state(40, 1.0, DT)
    st = initial_lockin_state(100, 1.0, DT)
    with pytest.raises(ParameterError, match="same length"):
        lockin_step(st, np.zeros(3), np.zeros(4), 1.0)
    with pytest.raises(ParameterError, match="p must be"):
        lockin_step(st, np.zeros(3), np.zeros(3), math.nan)
    blk = BlockPhasors(0, 100, 0.0, 1j, 0j, 0j, 0j, np.eye(4), np.eye(4))
    with pytest.raises(ParameterError, match="no pilot"):
        identify_sense(blk, TONE)


def test_envelope_rate_term_removes_the_lag_of_a_drifting_sense_mode() -> None:
    """A linear sense oscillator whose σ2 ramps (a temperature ramp), driven by a known
    drive motion φ = a1 cos τ with quadrature kq and Coriolis, integrated by scipy's
    solve_ivp (not our engine): the block fit's Ḃϑ in (E12) recovers ωz and ωq at the
    block centre; without it the lag of the sense phasor behind its fixed point, through
    the 100× larger quadrature, is a rate error of several % (the bias of bench/realism.py
    before the envelope term; here −78 %)."""
    from scipy.integrate import solve_ivp

    a1, c2, kq, wz = 0.01, 1e-3, 2e-5, 2e-7  # ωq = kq/p = 100 ωz
    s2_0, ramp = 0.0, 2e-9  # dσ2/dτ: 3.4e-5 per block, as the quick realism ramp
    prm = GyroParams(sigma1=0.0, sigma2=s2_0, f0=1e-5, alpha1=0.0, alpha2=0.0, c1=1e-3,
                     c2=c2, omega_z=wz, kq=kq)

    def rhs(tau: float, y: np.ndarray) -> list[float]:
        s2 = s2_0 + ramp * tau
        phi, dphi = a1 * math.cos(tau), -a1 * math.sin(tau)
        return [y[1], -c2 * y[1] - (1.0 + s2) ** 2 * y[0] - kq * phi - wz * dphi]  # (E2)

    nblk = 20 * 800  # 800 drive periods per block, pilot-free
    t_end = 5 * nblk * DT
    t_eval = np.arange(round(t_end / DT)) * DT
    # start at the fixed point of the initial σ2 (no start-up transient)
    d0 = complex((1.0 + s2_0) ** 2 - 1.0, c2)
    b0 = -complex(kq, wz) * a1 / d0
    sol = solve_ivp(rhs, (0.0, t_eval[-1]), [b0.real, -b0.imag], t_eval=t_eval,
                    method="DOP853", rtol=1e-11, atol=1e-15)
    drive = a1 * np.cos(t_eval)
    st = initial_lockin_state(nblk, 1.5, DT, p=1.0)  # a far, absent pilot regressor
    st, blocks = lockin_step(st, drive, sol.y[0], 1.0)
    assert len(blocks) == 5
    for b in blocks[2:]:  # the lag builds up over ~2/c2 after the ramp starts
        s2_mid = s2_0 + ramp * b.tau_mid
        with_rate = separate(b.b_phi, b.b_theta, b.p, s2_mid, c2, prm,
                             b_theta_rate=b.b_theta_rate)
        without = separate(b.b_phi, b.b_theta, b.p, s2_mid, c2, prm)
        # what is left is of second order in the drift: (Δσ2 per block/c2)²/12 ≈ 3e-5 of ωq
        assert abs(with_rate.omega_z / wz - 1.0) < 1e-3, with_rate
        assert abs(with_rate.quadrature / kq - 1.0) < 1e-4, with_rate
        assert abs(without.omega_z / wz - 1.0) > 0.5, without


def test_block_centre_from_the_curvature_of_a_drifting_response() -> None:
    """A sense phasor f(u) = carrier(u) · K/D(u) with D and the carrier linear over the
    block (u ∈ [−½, ½]), fitted by least squares to a line (numpy's lstsq, independent
    of the lock-in): the fit's constant is off the centre value f(0) by ≈ (ΔD/D)²/12
    (8e-4 for a 10 % change), the curvature correction recovers f(0) to 1e-5."""
    from gyro_ident.estimator.device.pilot import _centre

    u = (np.arange(4000) - 1999.5) / 4000
    k, d0, d1 = 3e-6 + 1e-6j, 6e-3 + 1e-3j, 6e-4 - 1e-4j
    b0, b1 = 0.01 + 0j, 2e-4 + 1e-4j
    for carrier0, carrier1 in ((1.0 + 0j, 0j), (b0, b1)):
        f = (carrier0 + carrier1 * u) * k / (d0 + d1 * u)
        a = np.stack([np.ones_like(u), u], axis=1)
        (c0, c1), *_ = np.linalg.lstsq(a.astype(complex), f, rcond=None)
        exact = carrier0 * k / d0
        assert abs(c0 / exact - 1.0) > 5e-4  # the block mean is biased
        centred = _centre(complex(c0), complex(c1), carrier0, carrier1)
        assert abs(centred / exact - 1.0) < 1e-5


def _synthetic_blocks(n_blk: int, blocks: int, sense: np.ndarray, p: float, pp: float,
                      dt: float) -> list[BlockPhasors]:
    st = initial_lockin_state(n_blk, pp, dt, p=p)
    st, done = lockin_step(st, np.zeros_like(sense), sense, p)
    assert len(done) == blocks
    return done


def test_a_curving_drive_tone_does_not_leak_into_the_pilot() -> None:
    """Synthetic samples (numpy, not the simulator): a drive-frequency tone of 1.75e−4
    (the bench's quadrature) whose envelope curves within the block, as when a PLL
    settles, B(u) = B0 (1 + 0.05 u + 0.02 (u² − 1/12)), beside a steady pilot response of
    3.3e−4. The fit holds the curvature (closed form: the model contains the signal), so
    the pilot phasor is exact to rounding; with a straight-line envelope the curvature
    leaks into the pilot's bins 8 bins away at ~1e−6 of Z, which the quadrature turns
    into tens of °/h."""
    p, c2 = 1.0, 1e-3
    pp = p + 3.0 * c2
    dt = 2.0 * math.pi / (20.0 * p)
    n_blk = default_block_samples(p, pp, dt)
    k = np.arange(n_blk)
    u = (k - 0.5 * (n_blk - 1)) / n_blk
    tau = k * dt
    b0, z0 = 1.75e-4 * np.exp(0.3j), 3.3e-4 * np.exp(-1.1j)
    envelope = b0 * (1.0 + 0.05 * u + 0.02 * (u * u - 1.0 / 12.0))
    sense = (envelope * np.exp(1j * p * tau)).real + (z0 * np.exp(1j * pp * tau)).real
    (blk,) = _synthetic_blocks(n_blk, 1, sense, p, pp, dt)
    assert abs(blk.z_theta / z0 - 1.0) < 1e-9
    assert abs(blk.z_theta_rate) * n_blk * dt < 1e-9 * abs(z0)
    # the straight-line fit alone (numpy's lstsq on the same regressors without the
    # curvature term) is off by far more
    cols = [np.ones_like(u)]
    for f in (p, pp):
        for w in (1.0, u):
            cols += [w * np.cos(f * tau), w * np.sin(f * tau)]
    sol, *_ = np.linalg.lstsq(np.stack(cols, axis=1), sense, rcond=None)
    z_line = complex(sol[5], -sol[6])
    assert abs(z_line / z0 - 1.0) > 1e-7


def test_rate_variance_matches_the_scatter_of_the_rates() -> None:
    """White noise of known density on steady tones (numpy's seeded generator): the
    variance the fit reports for a phasor rate (the probes' noise times the Gram
    factor) matches the scatter of the rates over 1,000 blocks (±12 %: the sampling
    error of a variance from 2,000 components is ±3 % at 1σ; with the factor 12 the
    pilot's was 22 % too small). The Gram factor is about 16, not
    1/mean(u²) = 12: the probes and the envelope terms share part of their span."""
    rng = np.random.default_rng(12)
    p, c2 = 1.0, 1e-3
    pp = p + 10.0 * c2
    dt = 2.0 * math.pi / (20.0 * p)
    n_blk = default_block_samples(p, pp, dt)
    blocks = 1000
    tau = np.arange(n_blk * blocks) * dt
    sigma = 1e-6
    sense = (1e-4 * np.cos(p * tau + 0.2) + 2e-4 * np.cos(pp * tau - 0.4)
             + sigma * rng.standard_normal(tau.size))
    done = _synthetic_blocks(n_blk, blocks, sense, p, pp, dt)
    for tone, attr in ((0, "b_theta_rate"), (1, "z_theta_rate")):
        rates = np.array([getattr(b, attr) for b in done])
        scatter = float(np.mean(np.concatenate([rates.real, rates.imag]) ** 2))
        reported = float(np.mean([b.rate_variance(tone, 1) for b in done]))
        assert reported == pytest.approx(scatter, rel=0.12), (tone, reported, scatter)
        assert 14.0 < done[0].rate_factor[tone] < 19.0


def _free_oscillation_block(free: tuple[float, float] | None, noise: float, seed: int = 0
                            ) -> tuple[BlockPhasors, complex]:
    """One 2-beat block of synthetic samples (numpy): a steady pilot response Z0 and a
    drive-frequency tone beside the sense mode's free oscillation A e^{(i w − a) τ} the
    block starts with (a start-up's, at w = 1 + 1e−4 decaying at c2/2 = 2.5e−4, 3 × Z0
    at the block's start: the bench's device 2 sense time constants after rest)."""
    p, c2 = 1.0, 5e-4
    pp, w, a = p + 3.0 * c2, 1.0 + 1e-4, 0.5 * c2
    dt = 2.0 * math.pi / 16.0
    n_blk = default_block_samples(p, pp, dt, beats=2.0)
    tau = np.arange(n_blk) * dt
    z0, b0 = 6.6e-4 * np.exp(-0.7j), 1.7e-3 * np.exp(0.4j)
    sense = ((z0 * np.exp(1j * pp * tau)).real + (b0 * np.exp(1j * p * tau)).real
             + (3.0 * abs(z0) * np.exp(0.9j) * np.exp((1j * w - a) * tau)).real)
    sense += np.random.default_rng(seed).normal(0.0, noise, n_blk)
    st = initial_lockin_state(n_blk, pp, dt, p=p, free=free)
    st, done = lockin_step(st, np.zeros_like(sense), sense, p)
    assert len(done) == 1
    return done[0], z0


def test_the_free_oscillation_a_block_starts_with_is_fitted_beside_the_pilot() -> None:
    """Synthetic samples: with the free oscillation in the fit (its w and decay known)
    the pilot phasor is exact to rounding (the model contains the signal); without it the
    transient leaks into the pilot's bins by more than 1e−3 of Z (0.6 % of c2 through
    (E10) on this device)."""
    blk, z0 = _free_oscillation_block((1.0 + 1e-4, 2.5e-4), 0.0)
    assert abs(blk.z_theta / z0 - 1.0) < 1e-9
    blk_without, _ = _free_oscillation_block(None, 0.0)
    assert abs(blk_without.z_theta / z0 - 1.0) > 1e-3


def test_a_free_oscillation_lost_in_the_noise_leaves_the_plain_fit() -> None:
    """With the free oscillation's amplitude below the noise's evidence (the transient
    decayed: here the samples have no transient term beyond noise) the block keeps the
    fit without it and its noise: Z and its std equal those of the fit that never had the
    free regressors; with a strong transient the two differ."""
    p, c2 = 1.0, 5e-4
    pp = p + 3.0 * c2
    dt = 2.0 * math.pi / 16.0
    n_blk = default_block_samples(p, pp, dt, beats=2.0)
    tau = np.arange(n_blk) * dt
    z0 = 6.6e-4 * np.exp(-0.7j)
    sense = ((z0 * np.exp(1j * pp * tau)).real
             + np.random.default_rng(3).normal(0.0, 2e-6, n_blk))
    blocks = []
    for free in ((1.0 + 1e-4, 2.5e-4), None):
        st = initial_lockin_state(n_blk, pp, dt, p=p, free=free)
        blocks.append(lockin_step(st, np.zeros_like(sense), sense, p)[1][0])
    assert blocks[0].z_theta == blocks[1].z_theta
    assert np.array_equal(blocks[0].cov_sense, blocks[1].cov_sense)
    strong, _ = _free_oscillation_block((1.0 + 1e-4, 2.5e-4), 2e-6)
    plain, _ = _free_oscillation_block(None, 2e-6)
    assert strong.z_theta != plain.z_theta


@pytest.mark.parametrize("pp_over_p", [0.5, 0.89, 1.0, 1.11, 2.0, 3.0])
def test_a_pilot_far_from_the_drive_or_on_it_is_refused(pp_over_p: float) -> None:
    """The pilot probes the sense resonance a few c2 from p: beyond 10 % of p (where
    its lock-in solve turned singular at 0.5 p and 2 p) or on p the configuration is
    invalid, with a message naming both frequencies."""
    from pydantic import ValidationError

    from gyro_ident.estimator.state import EstimatorConfig

    prm = preset("SET5")
    tone = {"amplitude": 1e-6, "frequency": pp_over_p * prm.p}
    with pytest.raises(ValidationError, match="pilot frequency pp"):
        EstimatorConfig.model_validate({"params": prm, "pilot": {"tone": tone}})
    near = {"amplitude": 1e-6, "frequency": prm.p * (1.0 + 3 * prm.c2)}
    assert EstimatorConfig.model_validate({"params": prm, "pilot": {"tone": near}}).pilot
