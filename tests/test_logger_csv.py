"""``gyro-ident estimate`` on files written the way data loggers write them, and on MCAP.

Signals are the steady state (55)-(56) of SET5 (estimator.signals.steady_signals), whose
rate is the preset's ωz = 0.0008 exactly; the reference is that value and, for the
logger formats, the estimates of the same samples with exact times.
"""

from __future__ import annotations

import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gyro_ident.cli.main import main
from gyro_ident.offline.csv_input import fit_grid
from gyro_ident.offline.recording import RawSample, RecordingWriter, params_metadata
from gyro_ident.params import preset
from gyro_ident.protocol.messages import ParamsMessage
from gyro_ident.protocol.wire import encode_signals
from gyro_ident.testing.signals import steady_signals

OMEGA1 = 2 * math.pi * 1000.0
FS = 48_000.0
SET5 = preset("SET5")
PRM_S = SET5.replace(omega1_rad_s=OMEGA1)
N_ROWS = 24_000  # 0.5 s: 500 drive periods


def signals(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return steady_signals(SET5, t_s * OMEGA1)


def write(path: Path, t: np.ndarray, phi: np.ndarray, theta: np.ndarray, tfmt: str,
          newline: str = "\n", tail: str = "") -> Path:
    lines = ["t,phi,theta"] + [f"{a:{tfmt}},{b:.9e},{c:.9e}" for a, b, c in zip(t, phi, theta,
                                                                            strict=True)]
    path.write_bytes((newline.join(lines) + newline + tail).encode())
    return path


def estimate(capsys: pytest.CaptureFixture[str], path: Path, *extra: str) -> tuple[list[dict],
                                                                                  str]:
    code = main(["estimate", str(path), "--params", "params.json", "--window-periods", "10",
                 *extra])
    out = capsys.readouterr()
    assert code == 0, out.err
    return [json.loads(x) for x in out.out.splitlines()], out.err


@pytest.fixture(autouse=True)
def _params_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.json").write_text(json.dumps({"base": "SET5",
                                                      "omega1_rad_s": OMEGA1}))


def exact_rows() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(N_ROWS) / FS + 10.0  # a logger that started 10 s into its clock
    phi, theta = signals(t)
    return t, phi, theta


def test_rounded_quantised_jittered_times_give_the_exact_estimates(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t, phi, theta = exact_rows()
    ref, _ = estimate(capsys, write(tmp_path / "exact.csv", t, phi, theta, ".17g"))
    assert ref[-1]["omega_z"] == pytest.approx(0.0008, rel=1e-6)
    rng = np.random.default_rng(3)
    variants = {
        "rounded7": (t, ".6e"),  # 7 significant digits (savetxt %.6e)
        "rounded10": (t, ".10e"),
        "quantised_1us": (np.round(t * 1e6) / 1e6, ".6f"),
        "jitter10pct": (t + rng.uniform(-0.1, 0.1, t.size) / FS, ".12e"),
    }
    for name, (tt, fmt) in variants.items():
        got, err = estimate(capsys, write(tmp_path / f"{name}.csv", tt, phi, theta, fmt))
        assert len(got) == len(ref), name
        assert "1 segment(s)" in err, err
        rate = float(re.search(r"fitted rate ([0-9.]+) Hz", err).group(1))  # type: ignore[union-attr]
        assert rate == pytest.approx(FS, rel=1e-6), name
        # the estimates describe the same samples: equal to the printed digits of the signal
        assert got[-1]["omega_z"] == pytest.approx(ref[-1]["omega_z"], rel=1e-6), name
        assert got[-1]["t"] == pytest.approx(ref[-1]["t"], abs=0.2 / FS), name


def test_fit_grid_reports_rate_and_residual() -> None:
    rng = np.random.default_rng(4)
    k = np.arange(100_000)
    t = 0.5 + k / FS + rng.uniform(-0.1, 0.1, k.size) / FS
    dt, segs, resid = fit_grid(t)
    assert 1 / dt == pytest.approx(FS, rel=1e-6)
    assert len(segs) == 1 and 0.09 < resid <= 0.1 + 1e-3


def test_gap_splits_into_segments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t, phi, theta = exact_rows()
    keep = np.r_[0:10_000, 11_000:N_ROWS]  # 1000 samples lost
    got, err = estimate(capsys, write(tmp_path / "gap.csv", t[keep], phi[keep], theta[keep],
                                      ".10e"))
    assert "2 segment(s)" in err and "1000 samples missing" in err
    times = np.array([g["t"] for g in got])
    assert (times < t[10_000]).any() and (times > t[11_000]).any()
    # no estimate uses samples from both sides of the hole
    assert not ((times > t[10_000 - 1]) & (times < t[11_000])).any()
    assert all(g["omega_z"] == pytest.approx(0.0008, rel=1e-5) for g in got[-3:])


def test_crlf_and_trailing_partial_line(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    t, phi, theta = exact_rows()
    path = write(tmp_path / "crlf.csv", t, phi, theta, ".10e", newline="\r\n",
                 tail="10.5000208,1.2345e-0")  # the logger died mid-row
    got, err = estimate(capsys, path)
    assert "incomplete last line dropped" in err and f"{N_ROWS} rows" in err
    assert got[-1]["omega_z"] == pytest.approx(0.0008, rel=1e-6)


def test_irregular_sampling_refused_in_one_plain_line(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0, N_ROWS / FS, N_ROWS))
    phi, theta = signals(t)
    path = write(tmp_path / "irregular.csv", t, phi, theta, ".10e")
    (tmp_path / "params.json").write_text(json.dumps({"base": "SET5", "omega1_rad_s": OMEGA1}))
    res = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "estimate", str(path),
                          "--params", str(tmp_path / "params.json")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "irregular sampling" in lines[0], res.stderr
    assert "np.float64" not in res.stderr and res.stdout == ""


def test_csv_output_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t, phi, theta = exact_rows()
    src = write(tmp_path / "in.csv", t, phi, theta, ".10e")
    # the quasi-static readout, one estimate per window: the test is about the file format
    code = main(["estimate", str(src), "--params", "params.json", "--window-periods", "10",
                 "--every", "1", "--method", "corrected",
                 "--format", "csv", "-o", str(tmp_path / "out.csv")])
    assert code == 0
    rows = np.genfromtxt(tmp_path / "out.csv", delimiter=",", names=True, dtype=None,
                         encoding="utf-8")
    assert rows.size == 50 and rows["omega_z"][-1] == pytest.approx(0.0008, rel=1e-6)
    assert rows["omega_z_rad_s"][-1] == pytest.approx(0.0008 * OMEGA1, rel=1e-6)


def test_mcap_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    t, phi, theta = exact_rows()
    pm = ParamsMessage(gyro_id="g1", params=PRM_S, p=PRM_S.p, omega1_rad_s=OMEGA1,
                       engine="full", time_unit="s", dt=1 / FS, fs_hz=FS,
                       samples_per_period=48.0, chunk=1000, dtype="float64", seed=0,
                       omega_z_profile="const", realtime=False, node="test")
    buf = io.BytesIO()
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"tool": "test"})
        w.add_metadata("params gyro/g1/params", params_metadata(
            "gyro/g1/params", "application/json", pm.model_dump_json().encode()))
        for seq, a in enumerate(range(0, N_ROWS, 1000)):
            payload, att = encode_signals(gyro_id="g1", seq=seq, t0=float(t[a]), dt=1 / FS,
                                          time_unit="s", drive=phi[a:a + 1000],
                                          sense=theta[a:a + 1000], p=PRM_S.p,
                                          omega1_rad_s=OMEGA1, dtype="float64")
            w.write(RawSample(key="gyro/g1/signals", payload=payload, encoding="zenoh/bytes",
                              attachment=att), log_time_ns=seq)
        w.finish()
    del buf
    code = main(["estimate", str(path), "--window-periods", "10", "--every", "1",
                 "--method", "corrected"])
    out = capsys.readouterr()
    assert code == 0, out.err
    got = [json.loads(x) for x in out.out.splitlines()]
    assert len(got) == 50 and {g["gyro_id"] for g in got} == {"g1"}
    assert got[-1]["omega_z_rad_s"] == pytest.approx(0.0008 * OMEGA1, rel=1e-6)
