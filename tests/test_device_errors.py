"""Device-error terms of the simulator (docs/device-errors.md) against closed forms and scipy.

References: scipy's ``solve_ivp`` on (E1)-(E2) (:func:`gyro_ident.model.equations.accelerations`,
independent of the compiled engines); the linear forced response of the sense oscillator
ϑ̈ + c2ϑ̇ + w²ϑ = F e^{iντ} → ϑ = F e^{iντ}/(w² − ν² + i c2 ν); fluctuation–dissipation
(one-sided PSD 4D|H|², variance D/(c w²)); the Duffing backbone (86).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import welch

from gyro_ident.model.equations import accelerations
from gyro_ident.model.slow_flow import msm_initial_state
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.device_errors import kq_from_quadrature_rate, quadrature_rate
from gyro_ident.sim.simulation import Chunk, GyroSimulation, make_config, simulate

SPP = 20

#: A linear device (α = 0, j4 = 0, ωz = 0): the sense mode is exactly a forced oscillator.
LINEAR = GyroParams(sigma1=1e-3, sigma2=2e-3, f0=1e-6, alpha1=0.0, alpha2=0.0, c1=1e-3,
                    c2=1e-3, omega_z=0.0, j3=1.0)


def _dt(prm: GyroParams) -> float:
    return 2.0 * math.pi / prm.p / SPP


def _phasor(tau: np.ndarray, x: np.ndarray, nus: tuple[float, ...]) -> list[complex]:
    """B_i with x ≈ Σ Re[B_i e^{iν_i τ}] + const (least squares)."""
    cols = [np.ones_like(tau)]
    for nu in nus:
        cols += [np.cos(nu * tau), np.sin(nu * tau)]
    sol, *_ = np.linalg.lstsq(np.stack(cols, axis=1), x, rcond=None)
    return [complex(sol[1 + 2 * i], -sol[2 + 2 * i]) for i in range(len(nus))]


def _run(prm: GyroParams, n: int, engine: str = "full", chunk: int | None = None,
         **kw: object) -> Chunk:
    return simulate(make_config(params=prm, engine=engine, dtype="float64", **kw), "g1", n,
                    chunk)


PILOT = dict(amplitude=2e-7, frequency=1.0 + 2e-3, phase_rad=0.3)


def test_full_engine_with_quadrature_and_pilot_matches_solve_ivp() -> None:
    prm = preset("SET5").replace(kq=2e-4)
    dt = _dt(prm)
    n = int(2000.0 / dt)
    tau = np.arange(n) * dt
    pil = (PILOT["amplitude"], PILOT["frequency"], PILOT["phase_rad"])

    def rhs(t: float, y: np.ndarray) -> list[float]:
        a, b = accelerations(t, y[0], y[1], y[2], y[3], prm, pilot=pil)
        return [y[1], float(a), y[3], float(b)]

    ref = solve_ivp(rhs, (0.0, tau[-1]), msm_initial_state(prm), method="DOP853",
                    t_eval=tau, rtol=1e-11, atol=1e-14)
    c = _run(prm, n, pilot=PILOT)
    for got, want in ((c.drive, ref.y[0]), (c.sense, ref.y[2])):
        assert np.abs(got - want).max() / np.abs(want).max() < 1e-7


def test_msm_with_quadrature_and_pilot_matches_full() -> None:
    prm = preset("SET5").replace(kq=2e-4)
    n = int(20000.0 / _dt(prm))
    full = _run(prm, n, pilot=PILOT)
    msm = _run(prm, n, engine="msm", pilot=PILOT)
    for a, b in ((msm.drive, full.drive), (msm.sense, full.sense)):
        assert np.abs(a - b).max() / np.abs(b).max() < 2e-3


def test_linear_sense_response_to_quadrature_closed_form() -> None:
    """ϑ̈ + c2ϑ̇ + w²ϑ = −kq φ: Bϑ/Bφ = −kq/(w² − p² + i c2 p) (E2)."""
    prm = LINEAR.replace(kq=3e-5)
    dt = _dt(prm)
    n = int(40000.0 / dt)
    c = _run(prm, n)
    tail = slice(n // 2, n)
    tau = np.arange(n)[tail] * dt
    (bphi,) = _phasor(tau, c.drive[tail], (prm.p,))
    (bth,) = _phasor(tau, c.sense[tail], (prm.p,))
    want = -prm.kq / (prm.w**2 - prm.p**2 + 1j * prm.c2 * prm.p)
    assert abs(bth / bphi - want) < 1e-4 * abs(want)


def test_equivalent_quadrature_rate_is_a_coriolis_forcing_in_quadrature() -> None:
    """kq = (1 − j4) p ωq (E8): same sense amplitude as the rate ωq, phase +π/2."""
    dt = _dt(LINEAR)
    n = int(40000.0 / dt)
    wq = 2e-5
    kq = kq_from_quadrature_rate(LINEAR, wq)
    assert quadrature_rate(LINEAR, kq) == pytest.approx(wq, rel=1e-15)
    tail = slice(n // 2, n)
    tau = np.arange(n)[tail] * dt
    ratios = []
    for prm in (LINEAR.replace(omega_z=wq), LINEAR.replace(kq=kq)):
        c = _run(prm, n)
        (bphi,) = _phasor(tau, c.drive[tail], (prm.p,))
        (bth,) = _phasor(tau, c.sense[tail], (prm.p,))
        ratios.append(bth / bphi)
    # Coriolis −(1−j4)ωz φ̇ = Re[−i p ωz Bφ e^{ipτ}]; quadrature −kq φ = Re[−kq Bφ e^{ipτ}]
    assert ratios[0] / ratios[1] == pytest.approx(1j, abs=1e-4)


@pytest.mark.parametrize(("engine", "tol"), [("full", 1e-5), ("msm", 3e-3)])
def test_pilot_tone_transfer_function(engine: str, tol: float) -> None:
    """fp sin(ppτ + ψp) on (11) alone: Bϑ = −i fp e^{iψp}/(w² − pp² + i c2 pp) (E10)."""
    prm = LINEAR.replace(f0=0.0)
    dt = _dt(prm)
    n = int(40000.0 / dt)
    pp = prm.w + 1.5 * prm.c2
    c = _run(prm, n, engine=engine, pilot=dict(amplitude=1e-7, frequency=pp, phase_rad=0.7))
    tail = slice(n // 2, n)
    (bth,) = _phasor(np.arange(n)[tail] * dt, c.sense[tail], (pp,))
    want = -1j * 1e-7 * np.exp(0.7j) / (prm.w**2 - pp**2 + 1j * prm.c2 * pp)
    assert abs(bth - want) < tol * abs(want)


NOISY = GyroParams(sigma1=0.0, sigma2=1e-3, f0=0.0, alpha1=0.0, alpha2=0.0, c1=1e-2,
                   c2=1.5e-2, omega_z=0.0, j3=0.8)
THETA1 = 1e-10


@pytest.fixture(scope="module")
def brownian_full() -> tuple[np.ndarray, np.ndarray]:
    c = _run(NOISY, 2_000_000, chunk=250_000,
             brownian=dict(thermal_variance_rad2=THETA1, temperature_k=300.0))
    return c.drive[20000:], c.sense[20000:]


def test_brownian_psd_is_fluctuation_dissipation(brownian_full: tuple) -> None:
    """One-sided PSD of ϑ = 4 D2 |H|², D2 = θ1 c2/j3, H = 1/(w² − ν² + i c2 ν) (E5)."""
    _, theta = brownian_full
    dt = _dt(NOISY)
    f, pxx = welch(theta, fs=1.0 / dt, nperseg=1 << 15)
    nu = 2.0 * np.pi * f
    d2 = THETA1 * NOISY.c2 / NOISY.j3
    model = 4.0 * d2 / np.abs(NOISY.w**2 - nu**2 + 1j * NOISY.c2 * nu) ** 2
    band = np.abs(nu - NOISY.w) < 2.0 * NOISY.c2
    ratio = pxx[band].mean() / model[band].mean()
    assert ratio == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("engine", ["full", "msm"])
def test_brownian_variance_is_equipartition(engine: str, brownian_full: tuple) -> None:
    """⟨φ²⟩ = θ1 and ⟨ϑ²⟩ = θ1/(j3 w²) (E5); the msm engine against the same law."""
    if engine == "full":
        phi, theta = brownian_full
    else:
        c = _run(NOISY, 2_000_000, engine="msm", brownian=dict(thermal_variance_rad2=THETA1))
        phi, theta = c.drive[20000:], c.sense[20000:]
    assert np.var(phi) / THETA1 == pytest.approx(1.0, abs=0.08)
    assert np.var(theta) / (THETA1 / (NOISY.j3 * NOISY.w**2)) == pytest.approx(1.0, abs=0.08)


@pytest.mark.parametrize("engine", ["full", "msm"])
def test_pll_agc_holds_the_duffing_shifted_resonance(engine: str) -> None:
    """At resonance (86) gives σ1 = −⅜α1a1² and f = c1 a1 (ωz = 0): the loop must find it."""
    prm = GyroParams(sigma1=0.0, sigma2=0.01, f0=1e-5, alpha1=1.0, alpha2=0.0, c1=1e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0)
    a_set = 0.05
    sim = GyroSimulation(make_config(params=prm, engine=engine, dtype="float64",
                                     drive=dict(mode="pll-agc", amplitude_setpoint=a_set)), "g1")
    for _ in range(60):
        c = sim.next_chunk(4096)
    assert c.drive_frequency is not None and c.drive_effort is not None
    backbone = 1.0 - 0.375 * prm.alpha1 * a_set**2  # (86)
    assert abs(c.drive_frequency - backbone) < 0.05 * prm.c1
    assert c.drive_effort == pytest.approx(prm.c1 * a_set, rel=0.02)
    assert np.abs(c.drive).max() == pytest.approx(a_set, rel=0.02)


def test_pll_follows_a_drifting_drive_resonance() -> None:
    """A temperature ramp of the drive detuning ε1 (E9): the PLL frequency tracks 1 + ε1."""
    prm = GyroParams(sigma1=0.0, sigma2=0.01, f0=1e-5, alpha1=0.0, alpha2=0.0, c1=2e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0)
    sim = GyroSimulation(make_config(
        params=prm, dtype="float64", drive=dict(mode="pll-agc"),
        temperature=dict(profile="ramp:20000,0,200000,10", drive_detuning_per_k=1e-4)), "g1")
    errs = []
    for _ in range(100):
        c = sim.next_chunk(8192)
        assert c.drive_detuning_true is not None
        errs.append(c.drive_frequency - (1.0 + float(c.drive_detuning_true.mean())))
    assert float(c.drive_detuning_true[-1]) > 5e-4  # the resonance moved by > c1/4
    assert max(abs(e) for e in errs[-20:]) < 0.05 * prm.c1


def test_temperature_scenario_truth_and_constant_offset_equivalence() -> None:
    """A constant ΔT equals the device with the shifted parameters, sample for sample."""
    prm = preset("SET5").replace(a10=0.0, a20=0.0)  # initial state independent of c, σ2
    temp = dict(profile="const:10", sigma2_per_k=1e-5, c1_per_k=2e-3, c2_per_k=-3e-3)
    a = _run(prm, 3000, temperature=temp)
    b = _run(prm.replace(sigma2=prm.sigma2 + 1e-4, c1=prm.c1 * 1.02, c2=prm.c2 * 0.97), 3000)
    assert np.array_equal(a.sense, b.sense) and np.array_equal(a.drive, b.drive)
    assert a.c2_true is not None and a.temperature_k is not None
    assert np.allclose(a.c2_true, prm.c2 * 0.97, rtol=1e-15)
    assert np.allclose(a.temperature_k, 310.0)
    ramp = _run(prm, 2000, temperature=dict(profile="ramp:0,0,1000,5", c2_per_k=0.01))
    tau = np.arange(2000) * _dt(prm)
    assert ramp.c2_true is not None
    np.testing.assert_allclose(ramp.c2_true, prm.c2 * (1 + 0.01 * np.interp(tau, [0, 1000],
                                                                            [0, 5])), rtol=1e-14)


ALL_ON = dict(pilot=PILOT, brownian=dict(thermal_variance_rad2=1e-12),
              drive=dict(mode="pll-agc"),
              temperature=dict(profile="sine:0,3,0.0005", c2_per_k=1e-3, sigma2_per_k=1e-6,
                               drive_detuning_per_k=1e-5))


@pytest.mark.parametrize("engine", ["full", "msm"])
def test_everything_on_chunking_never_changes_the_output(engine: str) -> None:
    prm = preset("SET5").replace(kq=1e-4)
    cfg = make_config(params=prm, engine=engine, dtype="float64", **ALL_ON,
                      noise=dict(drive_noise_density=1e-8, sense_noise_density=1e-8))
    one = simulate(cfg, "g1", 9000)
    for sizes in ([1000, 1, 2999, 5000], [4500, 4500], [777] * 11 + [453]):
        sim = GyroSimulation(cfg, "g1")
        parts = [sim.next_chunk(s) for s in sizes]
        assert np.array_equal(np.concatenate([p.sense for p in parts]), one.sense)
        assert np.array_equal(np.concatenate([p.drive for p in parts]), one.drive)
    other = simulate(cfg.model_copy(update={"seed": 1}), "g1", 9000)
    assert not np.array_equal(other.sense, one.sense)
    again = simulate(cfg, "g1", 9000)
    assert np.array_equal(again.sense, one.sense)
