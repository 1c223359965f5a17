"""Allan slopes and coefficients of synthetic white / flicker / random-walk rate series.

Reference values are the IEEE 952 closed forms of each noise type, not the code: white
rate noise of std σ at Δt has N = σ√Δt; a random walk with increments K√Δt has K; flicker
of one-sided PSD B²/(πf) (synthesised here by FFT shaping, independent of the module) has
the floor √(2 ln 2/π)·B = 0.664 B.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gyro_ident.offline.allan import (
    DEG_H,
    DEG_SQRT_H,
    AllanError,
    allan_fit,
    noise_json,
)

N_SAMPLES = 2**17
DT = 0.01


def flicker(rng: np.random.Generator, n: int, dt: float, b: float) -> np.ndarray:
    """Flicker rate noise, one-sided PSD b²/(π f): an n-sample slice of an 8n FFT series."""
    big = 8 * n
    spec = np.fft.rfft(rng.standard_normal(big))
    f = np.fft.rfftfreq(big, dt)
    spec[0] = 0.0
    spec[1:] *= np.sqrt(b**2 / (math.pi * f[1:]) / (2.0 * dt))  # unit white: PSD 2Δt
    return np.fft.irfft(spec, big)[3 * n:4 * n]


def test_white_rate_noise_gives_arw_on_minus_half_slope() -> None:
    rng = np.random.default_rng(11)
    sigma = 0.3
    fit = allan_fit(sigma * rng.standard_normal(N_SAMPLES), DT)
    n_true = sigma * math.sqrt(DT)
    assert fit.arw.bound == "measured"
    assert fit.arw.value == pytest.approx(n_true, rel=0.01)
    # the interval is an honest ±1σ: within 4 of its half-widths of the truth
    half = (fit.arw.high - fit.arw.low) / 2
    assert abs(fit.arw.value - n_true) < 4 * half
    # the curve has slope −1/2 throughout
    good = fit.edf >= 8
    assert np.median(fit.slopes[good]) == pytest.approx(-0.5, abs=0.05)
    # white noise has no floor and no random walk: both only bounded, never "measured"
    assert fit.bias_instability.bound == "upper"
    assert "longest" in fit.bias_instability.method
    assert fit.rate_random_walk.bound == "upper"


def test_random_walk_gives_rrw_on_plus_half_slope() -> None:
    rng = np.random.default_rng(12)
    k = 0.02
    rate = np.cumsum(k * math.sqrt(DT) * rng.standard_normal(N_SAMPLES))
    fit = allan_fit(rate, DT)
    assert fit.rate_random_walk.bound == "measured"
    assert fit.rate_random_walk.value == pytest.approx(k, rel=0.05)
    good = (fit.edf >= 8) & (fit.taus >= 8 * DT)
    assert np.median(fit.slopes[good]) == pytest.approx(0.5, abs=0.05)
    # σ_A rises from the shortest τ: no floor inside the run, so B is only bounded (from
    # above: σ_A(τ) ≥ 0.664 B at every τ), read where the curve is lowest
    assert fit.bias_instability.bound == "upper"
    assert "shortest" in fit.bias_instability.method
    assert fit.bias_instability.tau == pytest.approx(fit.taus[0])
    assert fit.bias_instability.low == 0.0


def test_flicker_gives_flat_floor_at_0664_b() -> None:
    rng = np.random.default_rng(13)
    b = 0.05
    fit = allan_fit(flicker(rng, N_SAMPLES, DT, b), DT)
    assert fit.bias_instability.bound == "measured"
    # the minimum of a noisy flat curve sits a little below its level
    assert fit.bias_instability.value == pytest.approx(b, rel=0.12)
    mid = (fit.taus > 0.1) & (fit.taus < 10.0)
    assert np.median(fit.slopes[mid]) == pytest.approx(0.0, abs=0.1)


def test_sum_of_three_noises_resolves_all_three() -> None:
    rng = np.random.default_rng(14)
    n_arw, b, k = 0.02, 0.01, 1e-3  # white to 9 s, floor to 130 s, then the walk
    dt = 0.05
    n = 2**18
    rate = (n_arw / math.sqrt(dt) * rng.standard_normal(n) + flicker(rng, n, dt, b)
            + np.cumsum(k * math.sqrt(dt) * rng.standard_normal(n)))
    fit = allan_fit(rate, dt)
    assert fit.arw.bound == "measured" and fit.arw.value == pytest.approx(n_arw, rel=0.1)
    assert fit.bias_instability.bound == "measured"
    assert fit.bias_instability.value == pytest.approx(b, rel=0.35)
    assert fit.rate_random_walk.bound == "measured"
    assert fit.rate_random_walk.value == pytest.approx(k, rel=0.5)


def test_datasheet_units() -> None:
    rng = np.random.default_rng(15)
    fit = allan_fit(1e-3 * rng.standard_normal(4096), DT)
    out = noise_json(fit, physical=True)
    assert out["arw"]["datasheet"]["unit"] == "deg/sqrt(h)"
    assert out["arw"]["datasheet"]["value"] == pytest.approx(fit.arw.value * DEG_SQRT_H)
    # closed form of the conversions: 1 rad/s = 206264.8 °/h, 1 rad/√s = 3437.75 °/√h
    assert DEG_H == pytest.approx(206264.806, rel=1e-8)
    assert DEG_SQRT_H == pytest.approx(3437.7468, rel=1e-7)
    assert "datasheet" not in noise_json(fit, physical=False)["arw"]


@pytest.mark.parametrize("rate,dt", [(np.zeros(5), 1.0), (np.ones(100), 0.0),
                                     (np.full(100, np.nan), 1.0), (np.ones(100), 1.0)])
def test_bad_sequences_refused(rate: np.ndarray, dt: float) -> None:
    with pytest.raises(AllanError):
        allan_fit(rate, dt)
