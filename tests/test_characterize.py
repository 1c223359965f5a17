"""Datasheet figures of ``gyro-ident characterize`` against values known in closed form.

* ARW: white rate noise of coefficient N injected on Ωz (sim_node ``angle_random_walk``)
  is low-passed by the sense mode, so at τ well above its time constant the Allan
  deviation of estimate − truth is N/√τ (IEEE 952): the fitted ARW is N.
* Scale factor of a linear device (α1 = α2 = 0): the identified rate
  Ωz = −c2·a2·ω1/(a1 cos Δ) (identify.py, exact for the linear sense oscillator) is
  linear in the c2 the readout assumes, so a readout told c2' has scale factor c2'/c2.
* (88) = a2 c2/a1 ignores the phase: for the linear sense oscillator at detuning σ2 its
  scale factor is c2/√(c2² + 4σ2²) (|Θ| ∝ 1/|w² − p² + i c2 p| with w² − p² ≈ 2σ2).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import allantools
import numpy as np
import pytest

from gyro_ident.offline.allan import allan_fit
from gyro_ident.offline.campaign import Run, make_pool, run_all, run_one
from gyro_ident.offline.characterize import (
    CampaignConfig,
    scale_factor_result,
    scale_factor_runs,
    sigma2_result,
    sigma2_runs,
    static_result,
    static_run,
)
from gyro_ident.params import preset
from sim_node.noise import NoiseConfig, RateNoise

OMEGA1 = 2 * math.pi * 1000.0


def test_white_rate_noise_stream_has_allan_n() -> None:
    n_coef, dt = 2e-3, 1e-3
    rn = RateNoise(NoiseConfig(angle_random_walk=n_coef), dt, physical=True)
    rngs = [np.random.default_rng(i) for i in range(rn.streams)]
    _, x = rn.run(rn.initial_state(np.random.default_rng(9)), 200_000, rngs)
    assert np.std(x) == pytest.approx(n_coef / math.sqrt(dt), rel=0.01)
    assert allan_fit(x, dt).arw.value == pytest.approx(n_coef, rel=0.02)


@pytest.mark.parametrize(("method", "tol"), [("corrected", 0.04), ("dynamic", 0.15)])
def test_static_chain_recovers_band_limited_white_rate_noise(
        tmp_path: Path, method: str, tol: float) -> None:
    """ARW through device + readout: white rate noise below the drive frequency (a 200 Hz
    sequence, linearly interpolated: no content near 2p, see docs/characterize.md) of
    coefficient N on a constant rate; σ_A of the published estimate is N/√τ.

    The quasi-static readout passes it within 4 %. The dynamic readout (bandwidth capped
    at half the output Nyquist frequency) reads 3-15 % high for τ ≥ 40 time constants on
    this wide-band input and its fitted ARW 20 % high: measured, documented in
    docs/estimator.md, bounded here."""
    prm = preset("SET5").replace(omega1_rad_s=OMEGA1, c1=5e-3, c2=5e-3, f0=4.5e-5)
    n_coef, rate, step = 1e-3, 0.5, 0.005  # rad/√s (3.44 °/√h), rad/s, s
    cfg = CampaignConfig(params=prm, static_s=120.0, window_periods=20.0, method=method)
    duration = cfg.settle_s + cfg.static_s
    t = np.arange(0.0, duration + 1.0, step)
    w = rate + n_coef / math.sqrt(step) * np.random.default_rng(21).standard_normal(t.size)
    prof = tmp_path / "rate.csv"
    np.savetxt(prof, np.column_stack([t, w]), delimiter=",", header="t,omega",
               comments="", fmt="%.17g")
    run = Run("arw", cfg.sim(f"csv:{prof}"), cfg.estimator(), duration, cfg.settle_s)
    res = run_one(run)
    fit = allan_fit(res.y - rate, cfg.output_interval_s())  # the noise is the sensor's
    # independent reference: allantools on the injected sequence over the same span
    keep = t >= cfg.settle_s
    ti, ai, _, _ = allantools.oadev(w[keep] - rate, rate=1 / step, data_type="freq",
                                    taus=fit.taus)
    ratio = fit.adev / np.interp(fit.taus, ti, ai)
    band = (fit.taus >= 40 * cfg.tc_s) & (fit.taus <= cfg.static_s / 10)
    assert band.sum() >= 5
    assert np.all(np.abs(ratio[band] - 1) < tol), ratio[band]  # the readout passes it 1:1
    assert fit.arw.bound == "measured"
    half = (fit.arw.high - fit.arw.low) / 2
    if method == "corrected":
        assert abs(fit.arw.value - n_coef) < 3 * half, (fit.arw, n_coef)
    else:  # the dynamic readout's known excess on this input (fitted at its shortest τ)
        assert abs(fit.arw.value / n_coef - 1) < 0.25, (fit.arw, n_coef)


def test_static_result_units_and_startup() -> None:
    prm = preset("SET5").replace(omega1_rad_s=OMEGA1, c1=5e-3, c2=5e-3, f0=4.5e-5)
    cfg = CampaignConfig(params=prm, noise=NoiseConfig(angle_random_walk=1e-3),
                         static_s=30.0, window_periods=20.0)
    r = run_one(static_run(cfg))
    assert r.t[0] >= cfg.settle_s  # start-up excluded by the stated criterion
    sheet, fit = static_result(r, cfg)
    arw = sheet["noise"]["arw"]
    assert arw["datasheet"]["unit"] == "deg/sqrt(h)"
    assert arw["datasheet"]["value"] == pytest.approx(fit.arw.value * 180 / math.pi * 60)
    assert "time constants" in sheet["start_up_criterion"]


@pytest.mark.parametrize("c2_factor", [1.0, 1.1])
def test_linear_device_scale_factor_is_c2_ratio(c2_factor: float) -> None:
    dev = preset("SET5").replace(omega1_rad_s=OMEGA1, alpha1=0.0, alpha2=0.0)
    readout = dev.replace(c2=dev.c2 * c2_factor)
    cfg = CampaignConfig(params=dev, readout_params=readout, settle_tc=12.0, measure_tc=4.0,
                         rate_fractions=(0.5, 1.0))
    fs = 1.0  # rad/s: well inside the linear range ((c2/2)·ω1 = 1.57 rad/s)
    res = run_all(scale_factor_runs(cfg, fs))
    sf = scale_factor_result(res, fs)
    assert sf["scale_factor"] == pytest.approx(c2_factor, rel=2e-4)
    assert abs(sf["bias_rad_s"]) < 1e-4 * fs


def test_sigma2_sensitivity_of_88_matches_linear_oscillator() -> None:
    dev = preset("SET5").replace(omega1_rad_s=OMEGA1, alpha1=0.0, alpha2=0.0)
    span = dev.c2 / 5
    cfg = CampaignConfig(params=dev, settle_tc=12.0, measure_tc=4.0, sigma2_span=span,
                         sigma2_steps=(-1.0, 0.0, 1.0))
    fs = 3.0
    res = run_all(sigma2_runs(cfg, fs))
    out = sigma2_result(res, cfg, fs)
    k88 = np.array(out["uncorrected_88"]["scale_factor"])
    expect = dev.c2 / math.sqrt(dev.c2**2 + 4 * span**2)  # 0.9285
    assert k88[0] / k88[1] == pytest.approx(expect, abs=1e-3)
    assert k88[2] / k88[1] == pytest.approx(expect, abs=1e-3)
    # the σ2-corrected estimate keeps its scale factor within 300 ppm
    kc = np.array(out["corrected"]["scale_factor"])
    assert np.max(np.abs(kc / kc[1] - 1)) < 3e-4


def test_characterize_cli_quick(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    res = subprocess.run(
        [sys.executable, "-m", "gyro_ident.cli.main", "characterize", "--params", "SET5",
         "--omega1", str(OMEGA1), "--sense-noise", "1e-7", "--drive-noise", "1e-7",
         "--quick", "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    for name in ("datasheet.md", "datasheet.json", "adev.png", "scale_factor_residuals.png",
                 "bode.png"):
        assert (out / name).stat().st_size > 0, name
    sheet = json.loads((out / "datasheet.json").read_text())
    fs = sheet["full_scale"]
    assert fs["bound"] == "measured" and fs["limited_by"]
    # every probe below full scale was clean, the first one above it was not
    below = [p for p in fs["probes"] if p["omega_z"] <= fs["omega_z"]]
    assert below and all(not p["limited_by"] for p in below)
    assert sheet["static"]["noise"]["arw"]["datasheet"]["unit"] == "deg/sqrt(h)"
    md = (out / "datasheet.md").read_text()
    assert "| Angle random walk |" in md and "°/√h" in md and "ppm of FS" in md
    assert res.stderr == ""  # no progress bar when stderr is not a terminal


@pytest.mark.parametrize("args,msg", [
    (["--params", "SET5"], "omega1"),
    (["--omega1", "nan"], "finite"),
    (["--omega1", "6283", "--sense-noise", "-1"], "sense_noise"),
    (["--omega1", "6283", "--method", "bogus"], "method"),
])
def test_characterize_bad_options(args: list[str], msg: str) -> None:
    res = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "characterize", *args,
                          "--quick", "--out", "/nonexistent-never-written"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0], res.stderr


def test_results_do_not_depend_on_the_worker_count() -> None:
    dev = preset("SET5").replace(omega1_rad_s=OMEGA1)
    cfg = CampaignConfig(params=dev, noise=NoiseConfig(sense_noise_density=1e-7),
                         settle_tc=4.0, measure_tc=2.0, rate_fractions=(1.0,))
    runs = scale_factor_runs(cfg, 2.0)
    one = run_all(runs)
    pool = make_pool(2)
    assert pool is not None
    try:
        two = run_all(runs, pool)
    finally:
        pool.shutdown()
    assert list(one) != [] and sorted(one) == sorted(two)
    for name in one:
        assert np.array_equal(one[name].y, two[name].y) and one[name].codes == two[name].codes


def test_progress_bar_on_a_terminal(tmp_path: Path) -> None:
    """On a terminal stderr carries the tqdm bar; piped, nothing (test above)."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gyro_ident.cli.main", "characterize", "--omega1",
         str(OMEGA1), "--quick", "--static-duration", "20", "--out", str(tmp_path / "o")],
        stdout=subprocess.PIPE, stderr=follower, text=True)
    os.close(follower)
    chunks: list[bytes] = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    out, _ = proc.communicate(timeout=600)
    os.close(leader)
    assert proc.returncode == 0
    err = b"".join(chunks).decode("utf-8", "replace")
    assert "run/s" in err or "s/run" in err, err[-500:]
    assert "wrote datasheet.md" in out
