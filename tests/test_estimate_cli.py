"""``gyro-ident estimate`` as a real subprocess on small CSV files."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from router_process import gyro_ident_command, gyro_node_command

from gyro_ident.cli.helptext import plain_help
from gyro_ident.cli.main import COMMANDS
from gyro_ident.params import preset
from gyro_ident.testing.signals import steady_signals
from tests.cli_checks import one_error_line

RECORDING = Path(__file__).resolve().parent / "data" / "recordings" / "set5_const.mcap"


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
    res = _run(str(tmp_path / "missing.csv"), "--params", "SET5", "-o", str(out), "--overwrite")
    assert res.returncode == 2 and "cannot read" in res.stderr
    assert out.read_text() == "precious\n"  # a failed run never truncates the output
    short = tmp_path / "short.csv"
    short.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    res = _run(str(short), "--params", "SET5", "-o", str(out), "--overwrite")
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


def _one_error_line(res, *named):
    return one_error_line(res, "gyro-ident estimate", *named)


@pytest.mark.parametrize("body", [
    "tau,phi,theta\n",  # the header only
    "tau,phi,theta",  # the header only, unterminated
    "tau,phi,theta\r\n\r\n\r\n",  # blank lines
    "tau,phi,theta\n# a comment\n",  # loadtxt skips it: no rows
    "tau,phi,theta\n0,0.1",  # only an incomplete (dropped) last line
])
def test_csv_without_sample_rows_is_one_error_line(tmp_path, body):
    path = tmp_path / "rows.csv"
    path.write_text(body, newline="")
    res = _run(str(path), "--params", "SET5")
    _one_error_line(res, "rows.csv", "sample row", "need at least two")
    assert "Warning" not in res.stderr


def test_empty_csv_is_named_empty(tmp_path):
    path = tmp_path / "nothing.csv"
    path.write_bytes(b"")
    _one_error_line(_run(str(path), "--params", "SET5"), "nothing.csv", "empty file")


@pytest.mark.parametrize("params", [(), ("--params", "SET5")])
def test_empty_or_foreign_mcap_is_named_an_invalid_recording(tmp_path, params):
    empty = tmp_path / "run.mcap"
    empty.write_bytes(b"")
    res = _run(str(empty), *params)
    _one_error_line(res, "run.mcap", "not a valid MCAP recording", "empty")
    assert "CSV" not in res.stderr
    foreign = tmp_path / "rows.mcap"  # a CSV under an MCAP name
    foreign.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    _one_error_line(_run(str(foreign), *params), "rows.mcap", "not a valid MCAP recording",
                    "MCAP magic")


@pytest.mark.parametrize(("file_name", "text", "named"), [
    ("typo.toml", 'base = "SET5"\nsigam2 = 1e-4\n', ("sigam2", "did you mean 'sigma2'?")),
    ("typo.json", json.dumps({"base": "SET5", "sigam2": 1e-4}),
     ("sigam2", "did you mean 'sigma2'?")),
    ("base.toml", 'base = "SET55"\n', ("'SET55'", "did you mean 'SET5'?")),
    ("phys.toml", "Ix = 1\nIy = 1\nIz = 1\nJx = 1\nJy = 1\nJz = 1\nk11 = 1\nk21 = 1\n"
                  "C1 = 0\nC2 = 0\nM0 = 1\nP = 1\nKQ = 0.1\n", ("KQ", "did you mean 'Kq'?")),
])
def test_misspelt_parameter_key_gets_the_closest(tmp_path, file_name, text, named):
    (tmp_path / file_name).write_text(text)
    csv_path = tmp_path / "t.csv"
    csv_path.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    _one_error_line(_run(str(csv_path), "--params", str(tmp_path / file_name)), *named)


@pytest.mark.parametrize(("args", "named"), [
    (("--params", "SET55"), ("'SET55'", "did you mean 'SET5'?")),
    (("--params", "fig4x"), ("'fig4x'", "did you mean 'FIG4'?")),
    (("--params", "SET5", "--method", "dynamc"), ("'dynamc'", "did you mean 'dynamic'?")),
    (("--params", "SET5", "--method", "crrected"),
     ("'crrected'", "did you mean 'corrected'?")),
])
def test_unknown_preset_or_method_gets_the_closest(tmp_path, args, named):
    csv_path = tmp_path / "t.csv"
    csv_path.write_text("tau,phi,theta\n0,0.1,0.2\n0.1,0.1,0.2\n")
    _one_error_line(_run(str(csv_path), *args), *named)


@pytest.mark.parametrize("params", [(), ("--params", "SET5")])
def test_unknown_gyro_of_a_recording_gets_the_closest(params):
    """The recording holds gyro g1 (tests/data/README.md)."""
    _one_error_line(_run(str(RECORDING), "--gyro", "g11", *params), "g11",
                    "did you mean 'g1'?")


def test_given_parameters_apply_to_every_gyro_of_a_recording_without_gyro():
    """``--params`` without ``--gyro``: every gyro of the recording, with the given model
    (the recording holds g1 only, so the result is the ``--gyro g1`` one)."""
    every = _run(str(RECORDING), "--params", "SET5")
    assert every.returncode == 0, every.stderr
    one = _run(str(RECORDING), "--params", "SET5", "--gyro", "g1")
    assert one.returncode == 0, one.stderr
    rows = [json.loads(line) for line in every.stdout.splitlines()]
    assert rows and {r["gyro_id"] for r in rows} == {"g1"}
    assert every.stdout == one.stdout


#: reST that must not reach a terminal: ``literal``, :role:`x`, `interpreted`, *emphasis*,
#: **strong**, a literal-block marker ``::``.
MARKUP = re.compile(r"``|:[a-z]+:`|`[^`\n]+`|(?<![\w/*])\*{1,2}[A-Za-z][^*\n]*\*{1,2}(?![\w/*])"
                    r"|::$", re.M)


def _help(command):
    res = subprocess.run([*command, "--help"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout


def test_markup_pattern_finds_rest():
    for text in ("``tau``", ":mod:`x`", ":func:`a.b`", "`x`", "*emph*", "**strong**", "a::"):
        assert MARKUP.search(text), text
    for text in ("gyro/*/rate", "gyro/**", "* an item", "a: b", "x*y*z"):
        assert not MARKUP.search(text), text


@pytest.mark.parametrize("command", [(), *((c.replace("_", "-"),) for c in COMMANDS)])
def test_gyro_ident_help_is_plain_text(command):
    text = _help([*gyro_ident_command(), *command])
    assert not MARKUP.search(text), MARKUP.search(text)
    if command == ("estimate",):  # a docstring description, its roles and literals unwrapped
        flat = " ".join(text.split())
        assert "header tau,phi,theta (dimensionless time)" in flat
        assert "(gyro_ident.estimator.pipeline.step)" in flat


@pytest.mark.parametrize("script", ["gyro-sim", "gyro-estimator"])
def test_node_help_is_plain_text(script):
    text = _help(gyro_node_command(script))
    assert not MARKUP.search(text), MARKUP.search(text)


def test_plain_help_unwraps_markup_and_keeps_structure():
    doc = """``cmd FILE``: do a thing.

    Reads :class:`~pkg.mod.Thing` through :func:`pkg.
    mod.read` (see :mod:`the reader <pkg.mod>`), `x` and *this*, **that**:

    * first ``item``
      continued;
    * second item.

    Example::

        cmd --flag "*literal*"
    """
    assert plain_help(doc, width=40) == (
        "cmd FILE: do a thing.\n"
        "\n"
        "Reads Thing through pkg.mod.read (see\n"
        "the reader), x and this, that:\n"
        "\n"
        "* first item continued;\n"
        "* second item.\n"
        "\n"
        "Example:\n"
        "\n"
        '    cmd --flag "*literal*"')
    assert plain_help(None) is None
