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

import copy
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import allantools
import numpy as np
import pytest

from gyro_ident.cli.characterize import QUICK, build_config
from gyro_ident.cli.main import build_parser
from gyro_ident.errors import UsageError
from gyro_ident.offline.allan import AllanFit, allan_fit, noise_json
from gyro_ident.offline.campaign import Run, RunResult, make_pool, run_all, run_one
from gyro_ident.offline.characterize import (
    AMPLITUDE,
    SETTLE_TC,
    CampaignConfig,
    characterize,
    frequency_result,
    frequency_runs,
    full_scale_test,
    operating_rate,
    scale_factor_result,
    scale_factor_runs,
    sigma2_result,
    sigma2_runs,
    static_result,
    static_run,
    turn_on_result,
)
from gyro_ident.offline.datasheet import datasheet_figures, datasheet_table, write_datasheet
from gyro_ident.params import preset
from gyro_ident.sim.noise import NoiseConfig, RateNoise

OMEGA1 = 2 * math.pi * 1000.0
DOCS = Path(__file__).resolve().parents[1] / "docs" / "characterize.md"
#: A fast device (T = 2/c = 64 ms at 1 kHz) for campaigns of a few seconds.
FAST = preset("SET5").replace(omega1_rad_s=OMEGA1, c1=5e-3, c2=5e-3, f0=4.5e-5)


def _tiny(**change: Any) -> CampaignConfig:
    """The smallest campaign that runs every test (a few seconds, noise-free)."""
    fields: dict[str, Any] = dict(params=FAST, static_s=2.0, settle_tc=4.0, measure_tc=2.0,
                                  rate_fractions=(1.0,), frequencies=2,
                                  sigma2_steps=(0.0, 1.0), bisections=0)
    fields.update(change)
    return CampaignConfig(**fields)


@pytest.fixture(scope="module")
def tiny() -> tuple[dict[str, Any], AllanFit | None]:
    """Datasheet dict and Allan fit of a tiny noise-free campaign."""
    sheet, arrays = characterize(_tiny(), workers=1)
    return sheet, arrays["allan"]


def _row(rows: list[list[str]], name: str) -> list[str]:
    return next(r for r in rows if r[0] == name)


def _result(name: str, t: np.ndarray, y: np.ndarray, truth: np.ndarray) -> RunResult:
    z = np.zeros_like(t)
    return RunResult(name=name, t=t, y=y, y88=y, ycorr=y, truth=truth, std=z, a1=z,
                     codes=tuple(frozenset() for _ in t), method="synthetic")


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
    fast = tmp_path / "fast.json"  # 10x shorter time constants than SET5: shorter runs
    fast.write_text(json.dumps(FAST.model_dump(mode="json")))
    res = subprocess.run(
        [sys.executable, "-m", "gyro_ident.cli.main", "characterize", "--params", str(fast),
         "--omega1", str(OMEGA1), "--sense-noise", "1e-7", "--drive-noise", "1e-7",
         "--quick", "--static-duration", "10", "--out", str(out)],
        capture_output=True, text=True, timeout=600)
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
    (["--params", "SET5"], "--omega1 6283.19 for a 1 kHz drive"),  # SET5: p = 1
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

    fast = tmp_path / "fast.json"  # 10x shorter time constants: the same runs, shorter
    fast.write_text(json.dumps(FAST.model_dump(mode="json")))
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "gyro_ident.cli.main", "characterize", "--params", str(fast),
         "--omega1", str(OMEGA1), "--quick", "--static-duration", "5",
         "--out", str(tmp_path / "o")],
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


# ----------------------------------------------------------------------------- datasheet

def test_noise_free_run_has_no_allan_numbers(
        tiny: tuple[dict[str, Any], AllanFit | None], tmp_path: Path) -> None:
    """Without noise the static error is residue and round-off: ARW, B, K read n/a."""
    sheet, fit = tiny
    assert sheet["static"]["noise_sources"] == []
    rows = datasheet_table(sheet)
    for name in ("Angle random walk", "Bias instability", "Rate random walk"):
        row = _row(rows, name)
        assert row[1] == "n/a (no noise in this run)", row
        assert not re.search(r"\d", row[1] + row[4]), row  # no number, no dimensionless one
        assert "no noise" in row[3]
    write_datasheet(sheet, fit, tmp_path)
    js = json.loads((tmp_path / "datasheet.json").read_text())
    for key in ("arw", "bias_instability", "rate_random_walk"):
        assert js["static"]["noise"][key]["value"] is None
        assert js["static"]["noise"][key]["datasheet"]["value"] is None
    md = (tmp_path / "datasheet.md").read_text()
    assert "| Angle random walk | n/a (no noise in this run) |" in md
    assert "Noise: none" in md


def test_noise_free_residue_level_is_the_largest_allan_deviation() -> None:
    """The level stated for a noise-free run is the largest σ_A of its estimate − truth
    (allantools on the error, at the τ of the analysis)."""
    cfg = _tiny()
    r = run_one(static_run(cfg))
    sheet, fit = static_result(r, cfg)
    assert fit is not None
    _, ad, _, _ = allantools.oadev(r.y - r.truth, rate=1 / cfg.output_interval_s(),
                                   data_type="freq", taus=fit.taus)
    assert sheet["noise"]["adev_max"] == pytest.approx(float(np.max(ad)), rel=1e-9)
    # a run with noise keeps its coefficients
    noisy = cfg.model_copy(update={"noise": NoiseConfig(angle_random_walk=1e-3)})
    sheet_n, fit_n = static_result(run_one(static_run(noisy)), noisy)
    assert sheet_n["noise_sources"] == ["angle_random_walk"] and fit_n is not None
    assert sheet_n["noise"]["arw"]["value"] == fit_n.arw.value


def _frequency_sheet(cfg: CampaignConfig, fs: float, gain: Any) -> dict[str, Any]:
    """frequency_result of synthetic runs: the input sine through ``gain(f)`` (complex)."""
    op = operating_rate(cfg, fs)
    dt = cfg.output_interval_s()
    res = {}
    for run in frequency_runs(cfg, fs):
        f = float(run.name[3:])
        t = np.arange(cfg.settle_s, run.duration_s, dt)
        h = complex(gain(f))
        y = op + AMPLITUDE * op * abs(h) * np.sin(2 * math.pi * f * t + np.angle(h))
        res[run.name] = _result(run.name, t, y, run.sim.profile().values(t))
    return frequency_result(res, cfg, fs)


def test_bandwidth_beyond_the_probed_band_is_a_lower_bound(
        tiny: tuple[dict[str, Any], AllanFit | None]) -> None:
    sheet = copy.deepcopy(tiny[0])
    cfg = _tiny(frequencies=5)
    fs = 1.0
    f_top = 0.45 * 0.5 / cfg.output_interval_s()  # 0.45 × Nyquist of the estimate stream
    flat = _frequency_sheet(cfg, fs, lambda f: 1.0)
    assert flat["bandwidth_bound"] == "lower"
    sheet["frequency_response"] = flat
    row = _row(datasheet_table(sheet), "Bandwidth (−3 dB)")
    assert row[1] == f"≥ {f_top:.4g}", row
    assert row[4].startswith("≥ ")
    # below −3 dB from the lowest frequency on: an upper bound at the lowest one
    low = _frequency_sheet(cfg, fs, lambda f: 0.1)
    sheet["frequency_response"] = low
    f_low = 0.1 * FAST.c2 / 2 * OMEGA1 / (2 * math.pi)
    assert _row(datasheet_table(sheet), "Bandwidth (−3 dB)")[1] == f"≤ {f_low:.4g}"
    # a first-order low-pass at 2.5 Hz: crossed inside the grid, a value without a sign,
    # between the grid frequencies that bracket 2.5 Hz
    fc = 2.5
    lp = _frequency_sheet(cfg, fs, lambda f: 1 / (1 + 1j * f / fc))
    f = np.array([p["f_hz"] for p in lp["points"]])
    i = int(np.searchsorted(f, fc))
    assert lp["bandwidth_bound"] == "measured"
    assert f[i - 1] < lp["bandwidth_3db_hz"] < f[i]
    sheet["frequency_response"] = lp
    assert _row(datasheet_table(sheet), "Bandwidth (−3 dB)")[1][0].isdigit()


def test_turn_on_bounds_and_first_order_settling(
        tiny: tuple[dict[str, Any], AllanFit | None]) -> None:
    cfg = _tiny()
    dt = cfg.output_interval_s()
    t = np.arange(dt, cfg.settle_s + 40 * cfg.tc_s, dt)
    r, t0 = 0.5, 0.02  # e^(−settle/t0) = 4e−6: the settled mean is r
    # first order: |y − r| = r e^(−t/t0) stays below 1 % from t0·ln 100 on; the first
    # estimate after that instant
    first = turn_on_result(_result("on", t, r * (1 - np.exp(-t / t0)), t * 0 + r), cfg)
    assert first["bound"] == "measured"
    assert t0 * math.log(100) - 1e-4 <= first["time_s"] < t0 * math.log(100) + dt
    sheet = copy.deepcopy(tiny[0])
    sheet["turn_on"] = first
    assert _row(datasheet_table(sheet), "Turn-on time to 1 %")[1][0].isdigit()
    # within 1 % from the first estimate: at most its time
    at_once = turn_on_result(_result("on", t, t * 0 + r, t * 0 + r), cfg)
    assert at_once["bound"] == "upper" and at_once["time_s"] == t[0]
    sheet["turn_on"] = at_once
    assert _row(datasheet_table(sheet), "Turn-on time to 1 %")[1] == f"≤ {t[0]:.4g}"
    # ±2 % from one estimate to the next, to the end: at least the last estimate's time
    ripple = r * (1 + 0.02 * (-1.0) ** np.arange(t.size))
    never = turn_on_result(_result("on", t, ripple, t * 0 + r), cfg)
    assert never["bound"] == "lower"
    sheet["turn_on"] = never
    assert _row(datasheet_table(sheet), "Turn-on time to 1 %")[1] == f"≥ {t[-1]:.4g}"


def test_every_bound_in_the_value_column_carries_its_sign(
        tiny: tuple[dict[str, Any], AllanFit | None]) -> None:
    """Full scale beyond the search cap (≥), Allan bounds of white noise (B, K ≤) and of
    a random walk (B ≤ from the shortest τ), measured values without a sign."""
    sheet = copy.deepcopy(tiny[0])
    cfg = _tiny(fs_search_max=2e-4)  # probes ωz = 1e-4, 2e-4: both clean
    fs = full_scale_test(cfg, None)
    assert fs["bound"] == "lower"
    sheet["full_scale"] = fs
    rng = np.random.default_rng(3)
    white = allan_fit(1e-4 * rng.standard_normal(4096), 0.01)
    sheet["static"]["noise"] = noise_json(white, physical=True)
    rows = datasheet_table(sheet)
    deg_s = 2e-4 * OMEGA1 * 180 / math.pi
    assert _row(rows, "Full-scale input range")[1] == f"≥ ±{deg_s:.4g}"
    assert _row(rows, "Full-scale input range")[4].startswith("|ωz| ≥ ")
    assert _row(rows, "Angle random walk")[1][0].isdigit()  # measured: no sign
    assert _row(rows, "Bias instability")[1].startswith("≤ ")
    assert _row(rows, "Rate random walk")[1].startswith("≤ ")
    walk = allan_fit(np.cumsum(1e-5 * rng.standard_normal(4096)), 0.01)
    sheet["static"]["noise"] = noise_json(walk, physical=True)
    rows = datasheet_table(sheet)
    b = _row(rows, "Bias instability")
    assert b[1].startswith("≤ ") and "shortest" in b[3], b
    assert _row(rows, "Rate random walk")[1][0].isdigit()


def _legend_complete(figs: dict[str, Any]) -> None:
    for name, fig in figs.items():
        for ax in fig.axes:
            lines = ax.get_lines()
            if not lines:
                continue
            legend = ax.get_legend()
            assert legend is not None, (name, ax.get_ylabel())
            texts = {t.get_text() for t in legend.get_texts()}
            for line in lines:
                assert line.get_label() in texts, (name, line.get_label())


def test_every_line_of_every_figure_has_a_legend_entry(
        tiny: tuple[dict[str, Any], AllanFit | None]) -> None:
    sheet, fit = tiny
    figs = datasheet_figures(sheet, fit)
    assert set(figs) == {"adev.png", "scale_factor_residuals.png", "bode.png"}
    _legend_complete(figs)
    bode = figs["bode.png"].axes[0]
    assert any(line.get_label().startswith("−3 dB bandwidth ≥") for line in bode.get_lines())
    # with noise: the fitted N, B, K lines are drawn and labelled, bounds with their sign
    noisy = copy.deepcopy(sheet)
    noisy["static"]["noise_sources"] = ["angle_random_walk"]
    white = allan_fit(1e-4 * np.random.default_rng(4).standard_normal(4096), 0.01)
    figs = datasheet_figures(noisy, white)
    _legend_complete(figs)
    labels = [line.get_label() for line in figs["adev.png"].axes[0].get_lines()]
    assert any(lb.startswith("0.664·B, B ≤") for lb in labels), labels
    assert len(labels) == 5


def test_start_up_exclusion_is_stated_alike_in_code_datasheet_and_docs(
        tiny: tuple[dict[str, Any], AllanFit | None]) -> None:
    assert CampaignConfig(params=FAST).settle_tc == SETTLE_TC
    sheet = tiny[0]
    assert sheet["static"]["start_up_criterion"].startswith(
        f"first {sheet['settings']['settle_tc']:g} time constants")
    text = DOCS.read_text(encoding="utf-8")
    stated = re.findall(r"\*\*(\d+(?:\.\d+)?) time constants\*\*", text)
    assert stated == [f"{SETTLE_TC:g}"], stated
    assert f"{QUICK['settle_tc']:g} with `--quick`" in text
    assert "20 time constants" not in text.replace(f"**{SETTLE_TC:g} time constants**", "")


def test_omega1_from_the_parameters_or_a_message_saying_what_to_pass(tmp_path: Path) -> None:
    carried = tmp_path / "carried.toml"
    carried.write_text('base = "SET5"\nomega1_rad_s = 5000.0\n', encoding="utf-8")
    args = build_parser().parse_args(["characterize", "--params", str(carried), "--quick"])
    assert build_config(args).omega1 == 5000.0
    args = build_parser().parse_args(["characterize", "--params", str(carried),
                                      "--omega1", "7000", "--quick"])
    assert build_config(args).omega1 == 7000.0
    # without ω1: the ω1 of a 1 kHz drive, 2π·1000/p (p = 1 + σ1 = 1.01 here)
    detuned = tmp_path / "detuned.toml"
    detuned.write_text('base = "SET5"\nsigma1 = 0.01\n', encoding="utf-8")
    args = build_parser().parse_args(["characterize", "--params", str(detuned), "--quick"])
    with pytest.raises(UsageError, match=f"--omega1 {2 * math.pi * 1000 / 1.01:.6g} "):
        build_config(args)
