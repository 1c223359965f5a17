"""``gyro-ident report``: recordings built here with the project's recording writer from a
KNOWN process (white rate noise of known σ at a known output interval, a known bias, a
known truth), checked against closed forms (IEEE 952: σ_A(τ) = σ √(Δt/τ), so the angle
random walk is N = σ √Δt) and against an Allan deviation computed here by hand from its
definition (not with allantools)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from gyro_ident.cli.main import main
from gyro_ident.offline.recording import RawSample, RecordingWriter, params_metadata
from gyro_ident.params import preset
from gyro_ident.protocol.messages import (
    ParamsMessage,
    RateBatch,
    RateMessage,
    RateWarning,
    TruthMessage,
    to_json_bytes,
)

JSON = "application/json"
#: Estimates per ``gyro/<id>/rates`` batch in the recordings built here (a chunk's worth).
BATCH_ROWS = 10
W1 = 2.0 * math.pi * 5000.0  # ω1 rad/s (physical recordings)
FLICKER = math.sqrt(2 * math.log(2) / math.pi)  # IEEE 952 flicker floor factor, 0.6643
#: SET5's start-up time constant 2/min(c1, c2) at ω1 = W1 (the paper's c1 = c2 = 5e-4), s;
#: the report excludes 20 of them from the device's start: 2.546 s.
TC_S = 2.0 / 5e-4 / W1
SETTLING = RateWarning(code="settling", severity="warning", value=1.0,
                       message="rate not identified yet")


def _rate(gid: str, i: int, t: float, omega: float, std: float, *, physical: bool,
          warnings: list[RateWarning] | None = None) -> RawSample:
    w = omega / W1 if physical else omega
    msg = RateMessage(gyro_id=gid, seq=i, t=t, time_unit="s" if physical else "tau",
                      omega_z=w, omega_z_rad_s=omega if physical else None,
                      omega_z_std=std / W1 if physical else std, a1=0.0025, a2=0.004,
                      psi1=0.1, psi2=0.2, sigma2_est=0.0, method="kalman",
                      warnings=warnings or [])
    return RawSample(key=f"gyro/{gid}/rate", payload=to_json_bytes(msg), encoding=JSON)


def _truth(gid: str, i: int, t: float, dt: float, count: int, omega: float, *,
           physical: bool) -> RawSample:
    w = omega / W1 if physical else omega
    msg = TruthMessage(gyro_id=gid, seq=i, t=t, time_unit="s" if physical else "tau",
                       dt=dt, count=count, omega_z=w, omega_z_mean=w,
                       omega_z_rad_s=omega if physical else None,
                       omega_z_mean_rad_s=omega if physical else None,
                       sigma2=0.0, sigma2_mean=0.0)
    return RawSample(key=f"gyro/{gid}/truth", payload=to_json_bytes(msg), encoding=JSON)


def _params(w: RecordingWriter, dt: float) -> None:
    """SET5 at ω1 = W1 as the recorder stores a simulator's parameters."""
    prm = preset("SET5").replace(omega1_rad_s=W1)
    pm = ParamsMessage(gyro_id="g1", params=prm, p=prm.p, omega1_rad_s=W1,
                       engine="full", time_unit="s", dt=dt / 10, fs_hz=10 / dt,
                       samples_per_period=20.0, chunk=10, dtype="float32", seed=0,
                       omega_z_profile="const", realtime=False, node="t")
    w.add_metadata("params gyro/g1/params", params_metadata(
        "gyro/g1/params", JSON, pm.model_dump_json().encode()))


def as_batches(samples: list[RawSample], rows: int = BATCH_ROWS) -> list[RawSample]:
    """``samples`` as the estimator sends them: each run of consecutive rate messages of
    one gyro as ``gyro/<id>/rates`` batches of at most ``rows`` estimates (the other
    samples as they are, in place)."""
    out: list[RawSample] = []
    run: list[RateMessage] = []

    def flush() -> None:
        if run:
            gid = run[0].gyro_id
            out.append(RawSample(key=f"gyro/{gid}/rates", payload=to_json_bytes(
                RateBatch(gyro_id=gid, rates=list(run))), encoding=JSON))
            run.clear()

    for s in samples:
        if not s.key.endswith("/rate"):
            flush()
            out.append(s)
            continue
        msg = RateMessage.model_validate_json(s.payload)
        if len(run) == rows or (run and run[0].gyro_id != msg.gyro_id):
            flush()
        run.append(msg)
    flush()
    return out


def write_recording(path: Path, samples: list[RawSample],
                    params_dt: float | None = None, *, batched: bool = True) -> Path:
    """A recording of ``samples`` (the rate messages batched as on ``gyro/<id>/rates``,
    or, not ``batched``, each on ``gyro/<id>/rate`` as an older estimator sent them)."""
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"software": "test_report"})
        if params_dt is not None:
            _params(w, params_dt)
        for i, s in enumerate(as_batches(samples) if batched else samples):
            w.write(s, log_time_ns=1_000_000_000 + i * 1000)
        w.finish()
    return path


def synthetic(path: Path, *, n: int, dt: float, sigma: float, bias: float, truth: float,
              seed: int, physical: bool = True, gid: str = "g1", drop: range = range(0),
              rrw: float = 0.0, t0: float = 0.0, params: bool = False, batched: bool = True
              ) -> tuple[Path, np.ndarray]:
    """Estimates truth + bias + white noise σ (+ an optional random walk of the rate of
    step rrw per sample) every dt from device time t0; truth chunks of 10 estimate
    intervals; SET5's parameters recorded when ``params``."""
    rng = np.random.default_rng(seed)
    noise = sigma * rng.standard_normal(n) + rrw * np.cumsum(rng.standard_normal(n))
    est = truth + bias + noise
    chunk_dt = 10 * dt
    samples = []
    for j in range(n // 10 + 1):
        samples.append(_truth(gid, j, t0 + j * chunk_dt, dt / 10, 100, truth,
                              physical=physical))
    for i in range(n):
        if i in drop:
            continue
        warn = ([RateWarning(code="sigma2_tol", severity="warning", message="|σ2| large",
                             value=2e-4)] if i % 100 == 0 else [])
        samples.append(_rate(gid, i, t0 + (i + 0.5) * dt, float(est[i]), sigma,
                             physical=physical, warnings=warn))
    return write_recording(path, samples, dt if params else None, batched=batched), est


def hand_oadev(x: np.ndarray, m: int) -> float:
    """Overlapping Allan deviation of frequency data at τ = m Δt, from IEEE 952 /
    NIST SP1065 eq. (11) with phase = cumulative sum (Δt cancels for rate data)."""
    phase = np.concatenate(([0.0], np.cumsum(x)))
    d = phase[2 * m:] - 2.0 * phase[m:-m] + phase[:-2 * m]
    return float(np.sqrt(np.mean(d**2) / (2.0 * m * m)))


@pytest.fixture(scope="module")
def white(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, np.ndarray]:
    tmp = tmp_path_factory.mktemp("white")
    rec, est = synthetic(tmp / "white.mcap", n=8000, dt=0.01, sigma=2e-3, bias=5e-4,
                         truth=0.5, seed=1, drop=range(3000, 3005))
    assert main(["report", str(rec), "--out", str(tmp / "out")]) == 0
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    return tmp / "out", summary, est


def test_arw_equals_sigma_sqrt_dt(white: tuple[Path, dict, np.ndarray]) -> None:
    _, summary, _ = white
    g = summary["gyros"]["g1"]
    assert g["rate_unit"] == "rad/s" and g["time_unit"] == "s"
    expected = 2e-3 * math.sqrt(0.01)  # IEEE 952 white rate noise: N = σ √Δt
    assert g["arw"] == pytest.approx(expected, rel=0.05)
    assert g["arw_method"] == "fit of the -1/2 slope region"
    # datasheet units beside: 1 rad/√s = 3437.75 °/√h
    assert g["arw_deg_sqrt_h"] == pytest.approx(g["arw"] * 180 / math.pi * 60)
    assert g["allan"]["source"] == "error" and g["allan"]["stationary"] is True
    assert g["allan"]["arw"]["datasheet"]["unit"] == "deg/sqrt(h)"
    lo, hi = g["allan"]["arw"]["ci68"]
    assert lo < g["arw"] < hi


def test_bias_instability_consistent_with_adev_minimum(
        white: tuple[Path, dict, np.ndarray]) -> None:
    _, summary, est = white
    g = summary["gyros"]["g1"]
    # pure white noise: no floor, the minimum sits at the largest τ computed
    assert g["bias_instability_at_largest_tau"] is True
    m = round(g["bias_instability_tau"] / g["output_interval"])
    kept = np.delete(est, range(3000, 3005))  # the report sees the 5 lost ones missing
    assert FLICKER * g["bias_instability"] == pytest.approx(hand_oadev(kept, m), rel=1e-6)
    # and that minimum lies on the white line within the large-τ statistical spread
    line = 2e-3 * math.sqrt(0.01 / g["bias_instability_tau"])
    assert 0.5 * line < 0.664 * g["bias_instability"] < 1.5 * line


def test_bias_instability_interior_minimum(tmp_path: Path) -> None:
    """White noise plus a rate random walk: the ADEV curve has an interior minimum."""
    rec, est = synthetic(tmp_path / "rrw.mcap", n=6000, dt=0.01, sigma=2e-3, bias=0.0,
                         truth=0.1, seed=2, rrw=2e-5)
    assert main(["report", str(rec), "--out", str(tmp_path / "o")]) == 0
    g = json.loads((tmp_path / "o" / "summary.json").read_text())["gyros"]["g1"]
    assert g["bias_instability_at_largest_tau"] is False
    m = round(g["bias_instability_tau"] / g["output_interval"])
    assert FLICKER * g["bias_instability"] == pytest.approx(hand_oadev(est, m), rel=1e-6)
    # white + random walk (IEEE 952): σ_A² = σ²Δt/τ + K²τ/3, K² = rrw²/Δt; the minimum
    # of that closed form: (2/√3) σ K^(1/2)... compared loosely (curve is flat there)
    k2 = (2e-5) ** 2 / 0.01
    taus = np.logspace(-2, 2, 2000)
    floor = float(np.min(np.sqrt((2e-3) ** 2 * 0.01 / taus + k2 * taus / 3.0)))
    assert 0.7 * floor < 0.664 * g["bias_instability"] < 1.3 * floor


def test_bias_is_mean_error_and_other_summary_fields(
        white: tuple[Path, dict, np.ndarray]) -> None:
    _, summary, _ = white
    g = summary["gyros"]["g1"]
    n = 8000 - 5
    assert g["count"] == n and g["compared"] == n
    assert g["mean_error"] == pytest.approx(5e-4, abs=4 * 2e-3 / math.sqrt(n))
    assert g["rms_error"] == pytest.approx(math.hypot(5e-4, 2e-3), rel=0.05)
    assert 3 * 2e-3 < g["max_abs_error"] < 6 * 2e-3
    assert g["lost_estimates"] == 5
    assert g["warnings"] == {"sigma2_tol": 79}  # every 100th, 3000 lost
    assert g["mean_std"] == pytest.approx(2e-3, rel=1e-9)
    assert set(g) >= {"count", "rms_error", "mean_error", "max_abs_error", "arw",
                      "bias_instability", "warnings", "lost_estimates"}


def test_per_estimate_recordings_read_as_the_batched_one(tmp_path: Path) -> None:
    """A recording of an older estimator (each estimate alone on ``gyro/<id>/rate``, no
    batches) is read as the same estimates in batches; one of a ``--per-estimate-rate``
    node (every estimate in a batch and alone) counts each estimate once. Reference: the
    estimates written (count, lost seqs, mean error computed here)."""
    n, dt, lost = 1000, 0.01, range(400, 403)
    kw: dict[str, Any] = {"n": n, "dt": dt, "sigma": 2e-3, "bias": 5e-4, "truth": 0.5,
                          "seed": 21, "drop": lost}
    batched, est = synthetic(tmp_path / "b.mcap", **kw)
    single, _ = synthetic(tmp_path / "s.mcap", batched=False, **kw)
    warn = RateWarning(code="sigma2_tol", severity="warning", message="|σ2| large",
                       value=2e-4)  # as synthetic() flags every 100th
    rates = [_rate("g1", i, (i + 0.5) * dt, float(est[i]), 2e-3, physical=True,
                   warnings=[warn] if i % 100 == 0 else None)
             for i in range(n) if i not in lost]
    both = [_truth("g1", j, j * 10 * dt, dt / 10, 100, 0.5, physical=True)
            for j in range(n // 10 + 1)]
    for k, batch in enumerate(as_batches(rates)):  # the batch, then its rows alone
        both += [batch, *rates[k * BATCH_ROWS:(k + 1) * BATCH_ROWS]]
    assert sum(s.key == "gyro/g1/rates" for s in both) == math.ceil((n - 3) / BATCH_ROWS)
    both_rec = write_recording(tmp_path / "both.mcap", both, batched=False)
    kept = np.delete(est, list(lost))
    got = {}
    for name, rec in (("batched", batched), ("single", single), ("both", both_rec)):
        got[name] = g = _summary(rec, tmp_path / name)
        assert g["count"] == n - 3 and g["lost_estimates"] == 3, name
        assert g["mean_error"] == pytest.approx(float(np.mean(kept - 0.5)), rel=1e-9), name
        assert g["warnings"] == {"sigma2_tol": 9}, name  # i = 0, 100, …, 900 but 400 (lost)
    assert got["single"] == got["batched"] == got["both"]


def test_pngs_exist_and_are_not_blank(white: tuple[Path, dict, np.ndarray]) -> None:
    out, summary, _ = white
    names = ["estimate_vs_truth_g1.png", "error_hist_g1.png", "allan_g1.png"]
    assert summary["files"] == names
    for name in names:
        path = out / name
        assert path.stat().st_size > 10_000
        img = imread(path)
        assert img.shape[0] > 300 and img.shape[1] > 500
        assert float(np.std(img[..., :3])) > 0.05  # lines and text, not a blank canvas


def test_dimensionless_arw_at_tau_unit_one(tmp_path: Path) -> None:
    dtau = 50 * 2 * math.pi  # one estimate per 50 drive periods
    rec, _ = synthetic(tmp_path / "tau.mcap", n=4000, dt=dtau, sigma=1e-6, bias=0.0,
                       truth=8e-4, seed=3, physical=False, gid="a7")
    assert main(["report", str(rec), "--out", str(tmp_path / "o"), "--gyro", "a7"]) == 0
    g = json.loads((tmp_path / "o" / "summary.json").read_text())["gyros"]["a7"]
    assert g["rate_unit"] == "dimensionless" and g["time_unit"] == "tau"
    assert g["arw"] == pytest.approx(1e-6 * math.sqrt(dtau), rel=0.06)
    assert abs(g["mean_error"]) < 4e-6 / math.sqrt(4000)


def test_bad_inputs_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path / "missing.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    assert main(["report", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    only_truth = write_recording(tmp_path / "truth.mcap",
                                 [_truth("g1", 0, 0.0, 0.1, 10, 1.0, physical=True)])
    assert main(["report", str(only_truth), "--out", str(tmp_path / "o")]) == 2
    assert "no rate messages" in capsys.readouterr().err
    rec, _ = synthetic(tmp_path / "ok.mcap", n=50, dt=0.1, sigma=1e-3, bias=0.0, truth=0.0,
                       seed=4)
    assert main(["report", str(rec), "--gyro", "g9", "--out", str(tmp_path / "o")]) == 2
    assert "g9" in capsys.readouterr().err


def test_cli_subprocess(tmp_path: Path) -> None:
    rec, _ = synthetic(tmp_path / "s.mcap", n=400, dt=0.05, sigma=1e-3, bias=0.0,
                       truth=0.2, seed=5)
    out = tmp_path / "rep"
    proc = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "report", str(rec),
                           "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "g1" in proc.stdout and (out / "summary.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "report",
                          str(tmp_path / "nope.mcap")], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "nope.mcap" in bad.stderr


def test_skip_drops_the_start_up_transient(tmp_path: Path) -> None:
    """The first 2 s of estimates are off by 1 rad/s; --skip 2 leaves only the bias."""
    rng = np.random.default_rng(6)
    dt, n = 0.1, 300
    samples = [_truth("g1", j, j * 1.0, 0.01, 100, 0.3, physical=True) for j in range(31)]
    for i in range(n):
        t = (i + 0.5) * dt
        off = 1.0 if t < 2.0 else 0.0
        samples.append(_rate("g1", i, t, 0.3 + 1e-3 + off + 1e-4 * rng.standard_normal(),
                             1e-4, physical=True))
    rec = write_recording(tmp_path / "skip.mcap", samples)
    assert main(["report", str(rec), "--out", str(tmp_path / "a")]) == 0
    full = json.loads((tmp_path / "a" / "summary.json").read_text())["gyros"]["g1"]
    assert full["max_abs_error"] > 0.9
    assert main(["report", str(rec), "--out", str(tmp_path / "b"), "--skip", "2"]) == 0
    cut = json.loads((tmp_path / "b" / "summary.json").read_text())["gyros"]["g1"]
    assert cut["count"] == n - 20
    assert cut["mean_error"] == pytest.approx(1e-3, abs=4e-4 / math.sqrt(n - 20) * 4)
    assert cut["max_abs_error"] < 1e-3 + 6e-4
    assert main(["report", str(rec), "--out", str(tmp_path / "c"), "--skip", "-1"]) == 2


def _estimates_only(path: Path, est: np.ndarray, dt: float, *, params: bool = False,
                    truth: np.ndarray | None = None, settling: int = 0) -> Path:
    """Estimates every dt from t = 0.5 dt (the first ``settling`` flagged ``settling``),
    optionally the truth at the same times and SET5's parameters."""
    samples = [_rate("g1", i, (i + 0.5) * dt, float(v), 1e-3, physical=True,
                     warnings=[SETTLING] if i < settling else None)
               for i, v in enumerate(est)]
    if truth is not None:
        samples += [_truth("g1", j, (j + 0.5) * dt, dt / 10, 10, float(truth[j]),
                           physical=True) for j in range(truth.size)]
    return write_recording(path, samples, dt if params else None)


def _summary(rec: Path, out: Path, *extra: str) -> dict:
    assert main(["report", str(rec), "--out", str(out), *extra]) == 0
    return json.loads((out / "summary.json").read_text())["gyros"]["g1"]


def test_scripted_step_without_truth_is_not_analysed_as_noise(tmp_path: Path) -> None:
    """The demo's case: a rate step in the output and no truth. The curve of the whole
    output would describe the step; the report analyses the longest stationary stretch,
    says so, and gets the white noise's N = σ√Δt."""
    rng = np.random.default_rng(8)
    dt, n, sigma = 0.05, 6000, 1e-3
    est = np.where(np.arange(n) < 2000, 5.0, 2.5) + sigma * rng.standard_normal(n)
    g = _summary(_estimates_only(tmp_path / "step.mcap", est, dt), tmp_path / "o")
    assert g["allan"]["source"] == "estimate" and g["allan"]["stationary"] is False
    assert "not stationary" in g["allan_note"] and "change" in g["allan_note"]
    t0, t1 = g["allan"]["segment"]
    assert t0 >= 2000 * dt and t1 == pytest.approx((n - 0.5) * dt)
    assert g["arw"] == pytest.approx(sigma * math.sqrt(dt), rel=0.05)
    # --segment overrides the detection
    g2 = _summary(_estimates_only(tmp_path / "step2.mcap", est, dt), tmp_path / "o2",
                  "--segment", "10:90")
    assert g2["allan"]["segment_from"] == "user"
    assert 10 <= g2["allan"]["segment"][0] and g2["allan"]["segment"][1] <= 90
    assert g2["arw"] == pytest.approx(sigma * math.sqrt(dt), rel=0.08)


def test_ramp_without_truth_is_flagged(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    dt, n = 0.05, 4000
    est = 1.0 + 1e-4 * np.arange(n) + 1e-3 * rng.standard_normal(n)
    g = _summary(_estimates_only(tmp_path / "ramp.mcap", est, dt), tmp_path / "o")
    assert g["allan"]["stationary"] is False and "trend" in g["allan_note"]


def test_error_against_truth_and_recorded_startup(tmp_path: Path) -> None:
    """A recording that starts with the device (its truth from t = 0.005 s): the error is
    analysed after 20 time constants 2/min(c1, c2) of the device's own time (SET5:
    8e4 τ = 2.546 s at ω1 = 2π·5 kHz), which leaves its start-up transient out."""
    rng = np.random.default_rng(10)
    dt, n, sigma = 0.01, 6000, 2e-3
    t = (np.arange(n) + 0.5) * dt
    truth = np.where(t < 30.0, 0.5, 1.5)  # a scripted step the error does not see
    start = 3.0 * np.exp(-t / 0.2)  # device start-up transient
    est = truth + start + sigma * rng.standard_normal(n)
    rec = _estimates_only(tmp_path / "truth.mcap", est, dt, params=True,
                          truth=np.append(truth, truth[-1]))
    g = _summary(rec, tmp_path / "o")
    a, st = g["allan"], g["startup"]
    assert a["source"] == "error" and a["stationary"] is True, g["allan_note"]
    assert st["rule"] == "device_time"
    assert st["excluded_until"] == pytest.approx(20 * TC_S, rel=1e-9)
    kept = t[t >= 20 * TC_S]
    assert st["excluded_estimates"] == n - kept.size == 255
    assert "time constants" in st["criterion"] and "255 of 6000" in st["criterion"]
    assert a["segment"] == pytest.approx([kept[0], kept[-1]], rel=1e-12)
    assert a["samples"] == kept.size
    # the start-up is out of the settled error, not out of the whole-run one
    assert a["error_rms"] == pytest.approx(sigma, rel=0.05)
    assert g["rms_error"] > 10 * sigma
    assert g["arw"] == pytest.approx(sigma * math.sqrt(dt), rel=0.05)
    assert g["bias_instability_deg_h"] == pytest.approx(g["bias_instability"] * 206264.806,
                                                        rel=1e-6)


def test_startup_by_device_time_keeps_a_recording_begun_late(tmp_path: Path) -> None:
    """A recording begun late: the device had run 100 s when the recording began, and the
    recording (6 s) is barely longer than two start-ups (2.546 s). The start-up lies in
    the device's past: every estimate is analysed (counting the start-up from the
    recording's first sample would drop 2.546 s of the 6)."""
    dt, n, sigma = 0.002, 3000, 2e-3
    rec, _ = synthetic(tmp_path / "late.mcap", n=n, dt=dt, sigma=sigma, bias=0.0,
                       truth=0.5, seed=11, t0=100.0, params=True)
    g = _summary(rec, tmp_path / "o")
    st, a = g["startup"], g["allan"]
    assert st["rule"] == "device_time"
    assert st["excluded_until"] == pytest.approx(20 * TC_S, rel=1e-9)
    assert st["excluded_estimates"] == 0 and "0 of 3000 excluded" in st["criterion"]
    t = 100.0 + (np.arange(n) + 0.5) * dt
    assert a["segment"] == pytest.approx([t[0], t[-1]], rel=1e-12)
    assert a["segment_from"] == "whole" and a["samples"] == n
    assert g["arw"] == pytest.approx(sigma * math.sqrt(dt), rel=0.08)


def test_startup_by_the_settling_flag_without_truth(tmp_path: Path) -> None:
    """No truth: the estimator's own settling flag marks the start-up, also when the
    device's parameters are recorded (without the truth's clock they do not say where
    the device's start lies). Flagged first 400 estimates (and a transient): excluded;
    the same device settled before the recording began (no flag): nothing excluded."""
    rng = np.random.default_rng(12)
    dt, n, k, sigma = 0.01, 5000, 400, 1e-3
    t = (np.arange(n) + 0.5) * dt
    noise = sigma * rng.standard_normal(n)
    est = 2.0 + 0.5 * np.exp(-t / 0.2) + noise
    g = _summary(_estimates_only(tmp_path / "flag.mcap", est, dt, params=True, settling=k),
                 tmp_path / "o")
    st, a = g["startup"], g["allan"]
    assert st["rule"] == "settling_flag" and "no simulator truth" in st["criterion"]
    assert st["excluded_estimates"] == k
    assert st["excluded_until"] == pytest.approx(t[k], rel=1e-12)
    assert a["source"] == "estimate" and a["segment"][0] >= t[k]
    assert a["segment"][0] == pytest.approx(t[k], rel=1e-12), g["allan_note"]
    assert a["samples"] == n - k
    assert g["arw"] == pytest.approx(sigma * math.sqrt(dt), rel=0.06)
    assert g["warnings"] == {"settling": k}

    g = _summary(_estimates_only(tmp_path / "settled.mcap", 2.0 + noise, dt, params=True),
                 tmp_path / "o2")
    st, a = g["startup"], g["allan"]
    assert st["rule"] == "settling_flag" and st["excluded_estimates"] == 0
    assert st["excluded_until"] is None and "none excluded" in st["criterion"]
    assert a["segment"] == pytest.approx([t[0], t[-1]], rel=1e-12) and a["samples"] == n


def test_truth_without_parameters_falls_back_to_the_settling_flag(
        white: tuple[Path, dict, np.ndarray]) -> None:
    _, summary, _ = white
    st = summary["gyros"]["g1"]["startup"]
    assert st["rule"] == "settling_flag" and st["excluded_estimates"] == 0
    assert "no device parameters" in st["criterion"]


def _cells(line: str) -> list[str]:
    return re.split(r"\s{2,}", line.strip())


def test_table_columns_name_their_units(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """Every column of the printed table names its unit; gyros of different units get a
    table each; the numbers are those of summary.json, the °-units converted here."""
    rng = np.random.default_rng(13)
    n, dt, sigma = 2000, 0.01, 2e-3
    est = 0.5 + sigma * rng.standard_normal(n)
    samples = [_truth("g1", j, j * 10 * dt, dt, 10, 0.5, physical=True)
               for j in range(n // 10 + 1)]
    samples += [_rate("g1", i, (i + 0.5) * dt, float(est[i]), sigma, physical=True)
                for i in range(n)]
    samples += [_rate("a7", i, (i + 0.5) * 300.0, 8e-4 + 1e-6 * float(rng.standard_normal()),
                      1e-6, physical=False) for i in range(n)]
    rec = write_recording(tmp_path / "two.mcap", samples)
    assert main(["report", str(rec), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    gyros = json.loads((tmp_path / "o" / "summary.json").read_text())["gyros"]
    dimensionless, physical = out.split("\n\n")[:2]
    names = ["gyro", "count", "rms err", "mean err", "ARW", "ARW", "bias inst", "bias inst",
             "lost", "warnings"]
    for block, units in ((physical, ["rad/s", "rad/s", "rad/√s", "°/√h", "rad/s", "°/h"]),
                         (dimensionless, ["ωz", "ωz", "ωz·√τ", "°/√h", "ωz", "°/h"])):
        head, unit_row = block.splitlines()[:2]
        assert _cells(head) == names
        assert _cells(unit_row) == ["[estimates]", *(f"[{u}]" for u in units), "[estimates]",
                                    "[estimates per code]"]
    cells = _cells(physical.splitlines()[2])
    g = gyros["g1"]
    assert cells[:2] == ["g1", str(n)]
    assert cells[2] == format(float(np.sqrt(np.mean((est - 0.5) ** 2))), ".3g")
    bound = "≤" if g["allan"]["arw"]["bound"] == "upper" else ""
    assert cells[4] == bound + format(g["arw"], ".3g")
    assert cells[5] == bound + format(g["arw"] * 180 / math.pi * 60, ".3g")  # rad/√s -> °/√h
    bound = "≤" if g["allan"]["bias_instability"]["bound"] == "upper" else ""
    assert cells[7] == bound + format(g["bias_instability"] * 180 / math.pi * 3600, ".3g")
    assert _cells(dimensionless.splitlines()[2])[5] == "-"  # no ω1: no °/√h
    assert "g1: start-up (settling_flag): " in out and "a7: start-up (settling_flag): " in out
