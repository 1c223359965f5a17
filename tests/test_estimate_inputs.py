"""``gyro-ident estimate``: what it refuses before any work, as a real subprocess.

The output path (never the input, never a directory or an empty name, an existing file
only with ``--overwrite``, the scratch file never an existing file), the parameters (the
live estimator's physical check, from ``--params`` and from a recording) and
``--gyro-id`` (a key-expression chunk). Every refusal is one line on stderr, exit 2, and
writes nothing.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gyro_ident.offline.recording import RawSample, RecordingWriter, params_metadata
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.messages import ParamsMessage
from gyro_ident.protocol.wire import encode_signals
from gyro_ident.testing.signals import steady_signals
from tests.cli_checks import one_error_line

ROOT = Path(__file__).resolve().parents[1]
SET5 = preset("SET5")
DTAU = 2 * np.pi / 40  # 40 samples per drive period
N = 4000  # 100 drive periods: 20 windows of 5 (the default), 10 estimates printed
CHUNK = 500


def _run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "estimate", *args],
                          capture_output=True, text=True, timeout=120, cwd=cwd)


def _one_error_line(res: subprocess.CompletedProcess[str], *named: str) -> str:
    return one_error_line(res, "gyro-ident estimate", *named)


def _signals() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tau = DTAU * np.arange(N)
    phi, theta = steady_signals(SET5, tau)
    return tau, phi, theta


def _csv(path: Path) -> Path:
    tau, phi, theta = _signals()
    np.savetxt(path, np.column_stack([tau, phi, theta]), delimiter=",",
               header="tau,phi,theta", comments="", fmt="%.17g")
    return path


def _mcap(path: Path, stored: GyroParams = SET5) -> Path:
    """A recording of gyro g1 (SET5 signals, dimensionless time) whose stored parameters
    are ``stored``."""
    tau, phi, theta = _signals()
    pm = ParamsMessage(gyro_id="g1", params=stored, p=SET5.p, omega1_rad_s=None,
                       engine="full", time_unit="tau", dt=DTAU, samples_per_period=40.0,
                       chunk=CHUNK, dtype="float64", seed=0, omega_z_profile="const",
                       realtime=False, node="test")
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"tool": "test"})
        w.add_metadata("params gyro/g1/params", params_metadata(
            "gyro/g1/params", "application/json", pm.model_dump_json().encode()))
        for seq, a in enumerate(range(0, N, CHUNK)):
            payload, att = encode_signals(gyro_id="g1", seq=seq, t0=float(tau[a]), dt=DTAU,
                                          time_unit="tau", drive=phi[a:a + CHUNK],
                                          sense=theta[a:a + CHUNK], p=SET5.p,
                                          omega1_rad_s=None, dtype="float64")
            w.write(RawSample(key="gyro/g1/signals", payload=payload, encoding="zenoh/bytes",
                              attachment=att), log_time_ns=seq)
        w.finish()
    return path


def _estimates(path: Path) -> list[dict]:
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    assert rows and abs(rows[-1]["omega_z"] / SET5.omega_z - 1) < 1e-3
    return rows


# --------------------------------------------------------------- the output path


@pytest.mark.parametrize("overwrite", [(), ("--overwrite",)])
def test_output_that_is_the_input_is_refused(tmp_path: Path, overwrite: tuple[str, ...]):
    """Even with --overwrite: the same name, another spelling of it, a symbolic and a
    hard link to it; MCAP and CSV input."""
    rec = _mcap(tmp_path / "same.mcap")
    table = _csv(tmp_path / "same.csv")
    (tmp_path / "link.mcap").symlink_to(rec)
    os.link(rec, tmp_path / "hard.mcap")
    before = {p: p.read_bytes() for p in (rec, table)}
    for args in [("same.mcap", "-o", "same.mcap"),
                 ("same.mcap", "-o", "./same.mcap", "--format", "csv"),
                 ("same.mcap", "-o", str(rec)),
                 ("same.mcap", "-o", "link.mcap"),
                 ("same.mcap", "-o", "hard.mcap"),
                 ("same.csv", "--params", "SET5", "-o", "same.csv")]:
        _one_error_line(_run(*args, *overwrite, cwd=tmp_path), "--output", "input file")
        assert {p: p.read_bytes() for p in (rec, table)} == before, args
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "hard.mcap", "link.mcap", "same.csv", "same.mcap"]


def test_existing_output_needs_overwrite(tmp_path: Path):
    table = _csv(tmp_path / "in.csv")
    out = tmp_path / "rates.jsonl"
    out.write_text("precious\n")
    _one_error_line(_run(str(table), "--params", "SET5", "-o", str(out)),
                    str(out), "exists", "--overwrite")
    assert out.read_text() == "precious\n"
    res = _run(str(table), "--params", "SET5", "-o", str(out), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert len(_estimates(out)) == 10
    fresh = tmp_path / "new.jsonl"  # a new file needs no flag
    res = _run(str(table), "--params", "SET5", "-o", str(fresh))
    assert res.returncode == 0, res.stderr
    assert fresh.read_text() == out.read_text()


def test_scratch_file_is_new_and_never_left_behind(tmp_path: Path):
    """An unrelated ``<output>.part`` is not touched; the scratch file is removed after a
    failed run and renamed into place (with the permissions of a new file) after a
    successful one."""
    table = _csv(tmp_path / "in.csv")
    neighbour = tmp_path / "rates.jsonl.part"
    neighbour.write_text("not mine\n")
    out = tmp_path / "rates.jsonl"
    short = tmp_path / "short.csv"
    short.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    res = _run(str(short), "--params", "SET5", "-o", str(out))
    assert res.returncode == 2 and "too short" in res.stderr
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "in.csv", "rates.jsonl.part", "short.csv"]
    res = _run(str(table), "--params", "SET5", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert neighbour.read_text() == "not mine\n"
    assert len(_estimates(out)) == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "in.csv", "rates.jsonl", "rates.jsonl.part", "short.csv"]
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask


@pytest.mark.parametrize(("output", "named"), [
    ("adir", ("adir", "is a directory")),
    ("adir/", ("adir/", "is a directory")),
    (".", ("is a directory",)),
    ("", ("--output", "empty")),
    ("missing/rates.jsonl", ("missing/rates.jsonl", "missing does not exist")),
    ("in.csv/rates.jsonl", ("in.csv is not a directory",)),
])
def test_bad_output_path_is_refused_before_any_work(tmp_path: Path, output: str,
                                                    named: tuple[str, ...]):
    _csv(tmp_path / "in.csv")
    (tmp_path / "adir").mkdir()
    line = _one_error_line(_run("in.csv", "--params", "SET5", "-o", output, cwd=tmp_path),
                           *named)
    assert "rows, fitted rate" not in line  # refused before the input was read
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["adir", "in.csv"]


def test_output_that_is_not_a_regular_file_is_refused(tmp_path: Path):
    """``--overwrite`` replaces a file, never a device or a pipe."""
    table = _csv(tmp_path / "in.csv")
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    _one_error_line(_run(str(table), "--params", "SET5", "-o", str(fifo), "--overwrite"),
                    str(fifo), "not a regular file")
    assert fifo.is_fifo()


# --------------------------------------------------------------- the parameters


@pytest.mark.parametrize(("text", "named"), [
    ('base = "SET5"\nc2 = 0\n', ("c2 = 0.0 must be in (0, 1)",)),
    ('base = "SET5"\nf0 = 0\n', ("f0 = 0",)),
    ('base = "SET5"\nc1 = 0\nc2 = 0\n', ("c1 = 0.0 must be in (0, 1)", "; plate damping c2 = 0.0")),
])
def test_unusable_parameter_file_is_refused(tmp_path: Path, text: str,
                                            named: tuple[str, ...]):
    table = _csv(tmp_path / "s.csv")
    params = tmp_path / "p_bad.toml"
    params.write_text(text)
    _one_error_line(_run(str(table), "--params", str(params)),
                    f"--params {params}", "not usable for estimation", *named)
    rec = _mcap(tmp_path / "ok.mcap")  # the same file for a recording's gyros
    _one_error_line(_run(str(rec), "--params", str(params)), "not usable", *named)
    _one_error_line(_run(str(rec), "--params", str(params), "--gyro", "g1"), "not usable",
                    *named)


def test_unusable_recorded_parameters_are_refused(tmp_path: Path):
    rec = _mcap(tmp_path / "zero.mcap", SET5.replace(c2=0.0))
    _one_error_line(_run(str(rec)), "zero.mcap", "gyro g1", "not usable for estimation",
                    "c2 = 0.0 must be in (0, 1)")
    _one_error_line(_run(str(rec), "--gyro", "g1"), "gyro g1", "c2 = 0.0")
    out = tmp_path / "rates.jsonl"  # given parameters replace the recorded ones
    res = _run(str(rec), "--params", "SET5", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert len(_estimates(out)) == 10


# --------------------------------------------------------------- --gyro-id


@pytest.mark.parametrize("gyro_id", ["a/b", "", "g*", "gyró", "x" * 300, "g 1", "sim"])
def test_invalid_gyro_id_is_refused(tmp_path: Path, gyro_id: str):
    table = _csv(tmp_path / "s.csv")
    _one_error_line(_run(str(table), "--params", "SET5", "--gyro-id", gyro_id),
                    "--gyro-id", f"gyro id {gyro_id!r}")


def test_valid_gyro_id_names_the_estimates(tmp_path: Path):
    table = _csv(tmp_path / "s.csv")
    res = _run(str(table), "--params", "SET5", "--gyro-id", "Bench_7-a")
    assert res.returncode == 0, res.stderr
    assert {json.loads(x)["gyro_id"] for x in res.stdout.splitlines()} == {"Bench_7-a"}


def test_output_dash_is_standard_output(tmp_path: Path) -> None:
    """``-o -`` writes to stdout, as Unix tools read it (it wrote a file named '-')."""
    rec = _mcap(tmp_path / "in.mcap")
    res = _run(str(rec), "-o", "-", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    assert rows and abs(rows[-1]["omega_z"] / SET5.omega_z - 1) < 1e-3
    assert not (tmp_path / "-").exists()
