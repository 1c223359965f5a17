"""Noise model: white density (Welch), IEEE 952 terms (Allan deviation), ADC, seeding."""

from __future__ import annotations

import math
from typing import Literal

import allantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from scipy.signal import welch

from gyro_ident.params import preset
from gyro_ident.sim.noise import NoiseConfig, RateNoise, quantise
from gyro_ident.sim.simulation import GyroSimulation, SimConfig, simulate

FS = 48000.0


def _cfg(**noise: float | int) -> SimConfig:
    return SimConfig(params=preset("SET1"), fs_hz=FS, dtype="float64",
                     noise=NoiseConfig(**noise))  # type: ignore[arg-type]


def test_white_pickoff_density_from_welch() -> None:
    """One-sided PSD of (noisy − clean) equals ρ² within 5 % (Welch, 2^17 samples)."""
    rho_d, rho_s = 2e-8, 5e-8
    n = 2**17
    clean = simulate(_cfg(), "g", n)
    noisy = simulate(_cfg(drive_noise_density=rho_d, sense_noise_density=rho_s), "g", n,
                     chunk=10_000)
    for got, clean_x, rho in ((noisy.drive, clean.drive, rho_d), (noisy.sense, clean.sense, rho_s)):
        _, pxx = welch(got - clean_x, fs=FS, nperseg=4096)
        level = float(np.mean(pxx[1:-1]))
        assert level == pytest.approx(rho**2, rel=0.05)


def _adev(x: np.ndarray, dt: float, taus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t, ad, _, _ = allantools.oadev(x, rate=1.0 / dt, data_type="freq", taus=taus)
    return np.asarray(t), np.asarray(ad)


def test_rate_random_walk_allan_slope() -> None:
    """IEEE 952 rate random walk: σ(T) = K·√(T/3), slope +1/2."""
    k_rrw = 0.02
    rn = RateNoise(NoiseConfig(rate_random_walk=k_rrw), dt=1e-3, physical=True)
    rngs = np.random.default_rng(3).spawn(rn.streams)
    st = rn.initial_state(np.random.default_rng(4))
    _, x = rn.run(st, 400_000, rngs)
    taus, ad = _adev(x, 1e-3, np.array([0.1, 0.3, 1.0, 3.0]))
    np.testing.assert_allclose(ad, k_rrw * np.sqrt(taus / 3.0), rtol=0.15)
    slope = np.polyfit(np.log(taus), np.log(ad), 1)[0]
    assert slope == pytest.approx(0.5, abs=0.08)


def _gm_avar(var: float, corr: float, tau: np.ndarray) -> np.ndarray:
    """Closed-form Allan variance of a first-order Gauss-Markov process."""
    x = tau / corr
    return var / x**2 * (2.0 * x - 3.0 + 4.0 * np.exp(-x) - np.exp(-2.0 * x))


@pytest.mark.parametrize(("dt", "n", "taus", "decimation"), [
    (0.1, 1_000_000, [10.0, 30.0, 100.0, 300.0], 1),
    (0.01, 3_000_000, [10.0, 30.0, 100.0], 5),  # processes updated every 5 samples
])
def test_bias_instability_flat_floor(dt: float, n: int, taus: list[float],
                                     decimation: int) -> None:
    """Flicker floor B·√(2 ln2/π) ≈ 0.664 B for averaging times well inside [T_min, T_max]."""
    b = 1e-3
    cfg = NoiseConfig(bias_instability=b, bias_corr_time_min=1.0, bias_corr_time_max=1e4)
    rn = RateNoise(cfg, dt=dt, physical=True)
    assert rn.decimation == decimation
    rngs = np.random.default_rng(5).spawn(rn.streams)
    st = rn.initial_state(np.random.default_rng(6))
    _, x = rn.run(st, n, rngs)
    t_avg, ad = _adev(x, dt, np.array(taus))
    floor = b * math.sqrt(2.0 * math.log(2.0) / math.pi)
    np.testing.assert_allclose(ad, floor, rtol=0.2)
    assert ad.max() / ad.min() < 1.3  # flat (white: ratio 5.5, random walk: 5.5)
    # and the model's own closed form (sum of Gauss-Markov processes) within 12 %
    expected = np.sqrt(sum(_gm_avar(rn.sigma**2, tc, t_avg) for tc in rn.corr_times))
    np.testing.assert_allclose(ad, expected, rtol=0.12)


def test_rate_noise_enters_dynamics_but_not_truth() -> None:
    cfg = _cfg(bias_instability=50.0, rate_random_walk=100.0)
    out = simulate(cfg, "g", 5000, chunk=1234)
    clean = simulate(_cfg(), "g", 5000)
    np.testing.assert_array_equal(out.omega_z_true, clean.omega_z_true)
    assert out.omega_z_applied is not None
    assert np.std(out.omega_z_applied - out.omega_z_true) > 0.0
    assert not np.array_equal(out.sense, clean.sense)


def test_adc_step_and_clipping() -> None:
    bits, fs = 8, 0.01
    step = 2 * fs / 2**bits
    x = np.linspace(-0.02, 0.02, 20001)
    q = quantise(x, bits, fs)
    levels = np.unique(q)
    np.testing.assert_allclose(np.diff(levels), step, rtol=1e-9)
    assert levels.size == 2**bits
    assert q.min() == pytest.approx(-fs)
    assert q.max() == pytest.approx(fs - step)
    assert np.abs(q - x)[np.abs(x) < fs - step].max() <= step / 2 + 1e-15
    # through the simulator: every sample on the grid
    out = simulate(_cfg(adc_bits=12, adc_full_scale=0.02, sense_noise_density=1e-6), "g", 3000)
    codes = out.sense / (2 * 0.02 / 2**12)
    np.testing.assert_allclose(codes, np.rint(codes), atol=1e-9)
    assert np.unique(out.drive).size > 100


def test_seeding_reproducible_and_independent() -> None:
    noise = dict(drive_noise_density=1e-7, sense_noise_density=1e-7, bias_instability=10.0,
                 rate_random_walk=10.0)
    a1 = simulate(_cfg(**noise), "g1", 4000, chunk=999)
    a2 = simulate(_cfg(**noise), "g1", 4000, chunk=4000)
    b = simulate(_cfg(**noise), "g2", 4000)
    c = SimConfig(params=preset("SET1"), fs_hz=FS, dtype="float64", seed=1,
                  noise=NoiseConfig(**noise))  # type: ignore[arg-type]
    d = simulate(c, "g1", 4000)
    np.testing.assert_array_equal(a1.drive, a2.drive)  # chunking changes nothing
    np.testing.assert_array_equal(a1.omega_z_applied, a2.omega_z_applied)
    assert not np.allclose(a1.drive, b.drive, rtol=0, atol=1e-9)  # other gyro, other noise
    assert not np.allclose(a1.drive, d.drive, rtol=0, atol=1e-9)  # other seed
    # an explicit generator replaces the default one
    g = GyroSimulation(_cfg(**noise), "g1", rng=np.random.default_rng(123))
    assert not np.array_equal(g.next_chunk(4000).drive, a1.drive)


def test_sigma2_drift() -> None:
    out = simulate(_cfg(sigma2_drift_per_s=0.1), "g", 4800)
    t = out.times()
    np.testing.assert_allclose(out.sigma2_true, preset("SET1").sigma2 + 0.1 * t, atol=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(adc_bits=12), "adc_full_scale"),
        (dict(adc_full_scale=1.0), "adc_bits"),
        (dict(drive_noise_density=-1.0), "greater than or equal"),
        (dict(bias_corr_time_min=10.0, bias_corr_time_max=1.0), "bias_corr_time_max"),
        (dict(colour="pink"), "Extra inputs"),
    ],
)
def test_noise_config_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        NoiseConfig(**kwargs)


_ALL_NOISE = NoiseConfig(drive_noise_density=1e-8, sense_noise_density=2e-8,
                         bias_instability=20.0, rate_random_walk=50.0, adc_bits=18,
                         adc_full_scale=0.05, sigma2_drift_per_s=1e-3)


@pytest.fixture(scope="module")
def unchunked() -> dict[str, np.ndarray]:
    out = {}
    for engine in ("full", "msm"):
        cfg = SimConfig(params=preset("SET1"), fs_hz=FS, engine=engine,
                        noise=_ALL_NOISE)
        out[engine] = simulate(cfg, "h", 3000).sense
    return out


@settings(max_examples=12, deadline=None)
@given(sizes=st.lists(st.integers(1, 900), min_size=1, max_size=8),
       engine=st.sampled_from(["full", "msm"]))
def test_random_chunking_with_all_noise(unchunked: dict[str, np.ndarray], sizes: list[int],
                                        engine: Literal["full", "msm"]) -> None:
    """Any chunking of a run with every noise term on gives the same samples."""
    cfg = SimConfig(params=preset("SET1"), fs_hz=FS, engine=engine, noise=_ALL_NOISE)
    sim = GyroSimulation(cfg, "h")
    parts: list[np.ndarray] = []
    done = i = 0
    while done < 3000:
        n = min(sizes[i % len(sizes)], 3000 - done)
        c = sim.next_chunk(n)
        assert c.seq == len(parts)
        assert c.k0 == done
        parts.append(c.sense)
        done += n
        i += 1
    np.testing.assert_array_equal(np.concatenate(parts), unchunked[engine])
