"""``gyro-ident estimate`` as a real subprocess on small CSV files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gyro_ident.estimator.signals import steady_signals
from gyro_ident.params import preset


def _run(*args):
    return subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "estimate", *args],
                          capture_output=True, text=True, timeout=120)


def test_estimate_csv_tau(tmp_path):
    prm = preset("SET5")
    dtau = 2 * np.pi / 40
    tau = dtau * np.arange(4000)
    phi, theta = steady_signals(prm, tau)
    path = tmp_path / "s.csv"
    np.savetxt(path, np.column_stack([tau, phi, theta]), delimiter=",", header="tau,phi,theta",
               comments="", fmt="%.17g")
    res = _run(str(path), "--params", "SET5", "--window-periods", "10", "--chunk", "333")
    assert res.returncode == 0, res.stderr
    lines = [json.loads(x) for x in res.stdout.splitlines()]
    assert len(lines) == 5  # 10 blocks, every 2nd printed by default
    last = lines[-1]
    # the dynamic filter's fixed point is the exact linear relation: settled input, exact rate
    assert abs(last["omega_z"] / 0.0008 - 1) < 1e-6
    assert last["gyro_id"] == "offline" and last["time_unit"] == "tau"
    assert last["method"] == "dynamic" and last["warnings"] == []
    assert [w["code"] for w in lines[0]["warnings"]] == ["settling"]  # first block: a prior
    res = _run(str(path), "--params", "SET5", "--window-periods", "10", "--chunk", "333",
               "--method", "corrected", "--every", "1")
    lines = [json.loads(x) for x in res.stdout.splitlines()]
    assert len(lines) == 10 and lines[-1]["method"] == "kalman(corrected)"
    assert abs(lines[-1]["omega_z"] / 0.0008 - 1) < 1e-6


def test_seconds_need_omega1_and_bad_csv(tmp_path):
    good = tmp_path / "t.csv"
    good.write_text("t,phi,theta\n0,0.1,0.2\n0.001,0.1,0.2\n")
    res = _run(str(good), "--params", "SET5")
    assert res.returncode == 2 and "omega1_rad_s" in res.stderr
    bad = tmp_path / "b.csv"
    bad.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,abc,0.2\n")
    res = _run(str(bad), "--params", "SET5")
    assert res.returncode == 2
    assert "b.csv:3" in res.stderr and "'phi'" in res.stderr
    hdr = tmp_path / "h.csv"
    hdr.write_text("time,x,y\n0,1,2\n")
    res = _run(str(hdr), "--params", "SET5")
    assert res.returncode == 2 and "header" in res.stderr


def test_bad_method_and_missing_params_exit_2(tmp_path):
    good = tmp_path / "t.csv"
    good.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    res = _run(str(good), "--params", "SET5", "--method", "bogus")
    assert res.returncode == 2 and "method" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = _run(str(good))
    assert res.returncode == 2 and "--params" in res.stderr
    out = tmp_path / "keep.jsonl"
    out.write_text("precious\n")
    res = _run(str(tmp_path / "missing.csv"), "--params", "SET5", "-o", str(out))
    assert res.returncode == 2 and "cannot read" in res.stderr
    assert out.read_text() == "precious\n"  # a failed run never truncates the output
    short = tmp_path / "short.csv"
    short.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    res = _run(str(short), "--params", "SET5", "-o", str(out))
    assert res.returncode == 2 and "too short" in res.stderr
    assert out.read_text() == "precious\n" and not (tmp_path / "keep.jsonl.part").exists()


def test_binary_file_is_refused_in_one_line(tmp_path):
    blob = tmp_path / "blob.dat"
    blob.write_bytes(bytes(range(256)) * 8)  # NUL bytes: not a text file
    res = _run(str(blob), "--params", "SET5")
    assert res.returncode == 2 and "binary data, not a CSV" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize(("option", "values", "named"), [
    ("--thermal-variance", ("nan", "-1e-14", "inf", "1e300"), "thermal"),
    ("--c2-tolerance", ("nan", "-0.1", "inf", "1.5"), "--c2-tolerance"),
])
def test_bad_device_option_exits_2_with_one_line(tmp_path, option, values, named):
    good = tmp_path / "t.csv"
    good.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    for value in values:
        res = _run(str(good), "--params", "SET5", f"{option}={value}")
        assert res.returncode == 2 and named in res.stderr, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
