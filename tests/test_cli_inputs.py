"""Bad command-line input: one line on stderr naming the option or file and the fault,
a non-zero exit (2 for usage errors), never a traceback, and no data destroyed.

Every command runs as a real subprocess from the repository. The networked ones (record,
replay, sub, router, gyro-sim) are given loopback endpoints in 17700-17799 with no
multicast scouting, and are refused before any session is opened (record --overwrite,
the one exception, records on loopback).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.router_process import gyro_node_command, session_for, wait_for
from tests.test_record_replay import start_recorder, wait_matching
from tests.test_report import synthetic

ROOT = Path(__file__).resolve().parents[1]
RECORDING = ROOT / "tests" / "data" / "recordings" / "set5_const.mcap"
MCAP_MAGIC = b"\x89MCAP0\r\n"
TIMEOUT_S = 120


def loop(port: int) -> str:
    assert 17700 <= port <= 17799
    return f"tcp/127.0.0.1:{port}"


def gyro_ident(*args: str, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def one_line(res: subprocess.CompletedProcess[str], code: int = 2) -> str:
    """The single stderr line of a refused command (exit ``code``, no traceback)."""
    err = res.stderr.strip()
    assert res.returncode == code, (res.returncode, res.stderr)
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    """A copy of a small valid recording (signals, truth and params of g1)."""
    return Path(shutil.copy(RECORDING, tmp_path / "run.mcap"))


@pytest.fixture
def rates_recording(tmp_path: Path) -> Path:
    """A small recording with rate messages, which ``report`` analyses."""
    path, _ = synthetic(tmp_path / "rates.mcap", n=200, dt=0.05, sigma=1e-3, bias=0.0,
                        truth=0.2, seed=3)
    return path


# ------------------------------------------------------------------ record --overwrite

def test_record_refuses_an_existing_file_without_overwrite(recording: Path) -> None:
    before = recording.read_bytes()
    res = gyro_ident("record", str(recording), "--count", "5", "--connect", loop(17710),
                     "--first-message-timeout", "5", "--params-timeout", "0")
    err = one_line(res)
    assert str(recording) in err and "--overwrite" in err, err
    assert recording.read_bytes() == before


def test_record_overwrite_replaces_the_file(tmp_path: Path) -> None:
    out = tmp_path / "victim.mcap"
    out.write_bytes(b"an existing recording")
    proc = start_recorder(out, 17711, "--count", "3", "--params-timeout", "0",
                          "--overwrite")
    try:
        with session_for("--connect", loop(17711)) as session:
            pub = session.declare_publisher("gyro/o1/status")
            wait_matching(pub)
            assert wait_for(lambda: (pub.put(b'{"x": 1}'), proc.poll() is not None)[1],
                            TIMEOUT_S, 0.05), "the recorder ran on"
            _, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert out.read_bytes().startswith(MCAP_MAGIC)


def test_record_overwrite_keeps_the_old_file_until_the_new_one_is_complete(
        tmp_path: Path) -> None:
    """A recorder killed while it replaces a file (SIGKILL: no clean-up at all) leaves
    the old file byte for byte, and what it recorded in a part file beside it."""
    out = tmp_path / "old.mcap"
    out.write_bytes(b"an earlier recording")
    proc = start_recorder(out, 17712, "--params-timeout", "0", "--overwrite")
    try:
        with session_for("--connect", loop(17712)) as session:
            pub = session.declare_publisher("gyro/o2/status")
            wait_matching(pub)
            assert wait_for(lambda: (pub.put(b'{"x": 1}'),
                                     list(tmp_path.glob(".old.mcap.*.part")))[1],
                            TIMEOUT_S, 0.05), "no part file"
            proc.kill()
            proc.communicate(timeout=TIMEOUT_S)
    finally:
        proc.kill()
    assert out.read_bytes() == b"an earlier recording"
    (part,) = tmp_path.glob(".old.mcap.*.part")
    assert part.read_bytes().startswith(MCAP_MAGIC)


def test_record_overwrite_refuses_a_fifo(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    res = gyro_ident("record", str(fifo), "--overwrite", "--count", "1", "--connect",
                     loop(17713), "--first-message-timeout", "5", "--params-timeout", "0")
    assert "not a regular file" in one_line(res)


def test_record_help_offers_overwrite_and_promises_no_overwriting() -> None:
    """The help states the rule the command keeps: an existing file needs --overwrite."""
    res = gyro_ident("record", "--help")
    assert res.returncode == 0
    assert "(overwritten)" not in res.stdout and "--overwrite" in res.stdout


# ------------------------------------------------------------------ report --out

@pytest.mark.parametrize("where", ["afile", "afile/sub", "/proc/gyro-ident-x"])
def test_report_bad_out_is_one_line(tmp_path: Path, rates_recording: Path,
                                    where: str) -> None:
    (tmp_path / "afile").write_text("keep me")
    out = where if where.startswith("/") else str(tmp_path / where)
    err = one_line(gyro_ident("report", str(rates_recording), "--out", out))
    assert "--out" in err and out in err, err
    assert (tmp_path / "afile").read_text() == "keep me"


def test_report_checks_out_before_reading(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("keep me")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file" * 10)
    err = one_line(gyro_ident("report", str(junk), "--out", str(tmp_path / "afile")))
    assert "--out" in err and "not an MCAP" not in err, err


def test_report_failure_leaves_no_new_out_directory(tmp_path: Path) -> None:
    """--out is created before the recording is read: a failed report removes it again."""
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file" * 10)
    err = one_line(gyro_ident("report", str(junk), "--out", str(tmp_path / "new" / "dir")))
    assert "not an MCAP" in err, err
    assert not (tmp_path / "new").exists()


# ------------------------------------------------------------------ keygen --out

@pytest.mark.parametrize("where", ["afile", "keys/g1.key", "afile/sub"])
def test_keygen_bad_out_is_one_line(tmp_path: Path, where: str) -> None:
    (tmp_path / "afile").write_text("keep me")
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "g1.key").write_text("0" * 64 + "\n")
    out = str(tmp_path / where)
    err = one_line(gyro_ident("keygen", "--gyro", "g1", "--out", out))
    assert "--out" in err and out in err, err
    assert (tmp_path / "keys" / "g1.key").read_text() == "0" * 64 + "\n"


# ------------------------------------------------------------------ record --repair

def test_repair_output_in_a_missing_directory(tmp_path: Path, recording: Path) -> None:
    out = tmp_path / "nodir" / "x" / "y.mcap"
    err = one_line(gyro_ident("record", str(recording), "--repair", "--output", str(out)))
    assert "--repair" in err and str(out) in err, err
    assert not (tmp_path / "nodir").exists()


@pytest.mark.parametrize("extra", [["--duration", "5"], ["--count", "3", "--key", "gyro/g1/**"],
                                   ["--connect", "tcp/127.0.0.1:17712"]])
def test_repair_refuses_options_it_does_not_use(recording: Path, extra: list[str]) -> None:
    err = one_line(gyro_ident("record", str(recording), "--repair", *extra))
    for option in extra:
        if option.startswith("--"):
            assert option in err, err
    assert not recording.with_name("run.repaired.mcap").exists()


def test_repair_of_a_directory_says_so(tmp_path: Path) -> None:
    (tmp_path / "adir").mkdir()
    err = one_line(gyro_ident("record", str(tmp_path / "adir"), "--repair"))
    assert "directory" in err and "no such file" not in err, err


def test_repair_of_a_file_damaged_before_its_first_message_fails(recording: Path) -> None:
    """Damage before any complete message: exit 1, one line, no empty output left."""
    data = bytearray(recording.read_bytes())
    for i in range(300, 2300):  # inside the first chunk, after the header
        data[i] ^= 0x5A
    recording.write_bytes(bytes(data))
    err = one_line(gyro_ident("record", str(recording), "--repair"), code=1)
    assert "nothing recovered" in err, err
    assert not recording.with_name("run.repaired.mcap").exists()


# ------------------------------------------------------------------ replay options

@pytest.mark.parametrize("linger", ["1e12", "86401"])
def test_replay_linger_is_bounded(recording: Path, linger: str) -> None:
    err = one_line(gyro_ident("replay", str(recording), "--max", "--wait", "0",
                              "--linger", linger, "--connect", loop(17720)))
    assert "--linger" in err, err


def test_replay_linger_help_states_the_bound() -> None:
    res = gyro_ident("replay", "--help")
    assert res.returncode == 0 and "86400" in " ".join(res.stdout.split())


@pytest.mark.parametrize("remap", ["gyro/g1=gyro/**", "gyro/g1=gyro/*/x", "gyro/g1=gyro/g$*",
                                   "gyro/*=gyro/g2"])
def test_replay_remap_to_a_wildcard_is_refused(recording: Path, remap: str) -> None:
    err = one_line(gyro_ident("replay", str(recording), "--max", "--wait", "0",
                              "--linger", "0", "--remap", remap, "--connect", loop(17721)))
    assert "--remap" in err and remap in err, err


# ------------------------------------------------------------------ sub KEYEXPR

@pytest.mark.parametrize("key", ["a//b", "", "gyro/g1/"])
def test_sub_bad_keyexpr_is_one_line(key: str) -> None:
    err = one_line(gyro_ident("sub", key, "--timeout", "5", "--connect", loop(17730)))
    assert "KEYEXPR" in err and "not a key expression" in err and ".rs:" not in err, err


def test_sub_query_bad_keyexpr_is_one_line() -> None:
    err = one_line(gyro_ident("sub", "a//b?x=1", "--query", "--timeout", "5",
                              "--connect", loop(17731)))
    assert "KEYEXPR" in err, err


@pytest.mark.parametrize("modes", [["--table", "--query"], ["--liveliness", "--query"],
                                   ["--table", "--liveliness"]])
def test_sub_modes_one_at_a_time(modes: list[str]) -> None:
    err = one_line(gyro_ident("sub", "gyro/**", *modes, "--timeout", "5",
                              "--connect", loop(17732)))
    assert all(m in err for m in modes) and "one of them" in err, err


# ------------------------------------------------------------------ router --config

def test_router_config_syntax_error_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text('{\n  mode: "router",\n'
                   '  listen: { endpoints: [ "tcp/127.0.0.1:17740" ,, ] }\n}\n')
    err = one_line(gyro_ident("router", "--config", str(bad), "--print-config"))
    assert str(bad) in err and "line 3" in err and ".rs:" not in err, err


def test_router_config_schema_error_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "router", listen: { endpoints: 5 } }')
    err = one_line(gyro_ident("router", "--config", str(bad), "--print-config"))
    assert str(bad) in err and "line 1" in err and ".rs:" not in err, err


def test_router_config_directory_says_so(tmp_path: Path) -> None:
    err = one_line(gyro_ident("router", "--config", str(tmp_path), "--print-config"))
    assert "directory" in err and "no such file" not in err, err


@pytest.mark.parametrize("name", ["sub", "record"])
def test_zenoh_config_errors_are_one_line(tmp_path: Path, name: str) -> None:
    """Every command's --zenoh-config: a syntax error in one line naming the file and the
    line (not Zenoh's caret diagram), a directory said to be one; nothing opened."""
    command = {"sub": ("sub", "gyro/**", "--count", "1"),
               "record": ("record", str(tmp_path / "never.mcap"), "--count", "1")}[name]
    bad = tmp_path / "bad.json5"
    bad.write_text('{\n  mode: "peer",\n'
                   '  connect: { endpoints: [ "tcp/127.0.0.1:17741" ,, ] }\n}\n')
    err = one_line(gyro_ident(*command, "--zenoh-config", str(bad)))
    assert str(bad) in err and "line 3" in err and ".rs:" not in err, err
    err = one_line(gyro_ident(*command, "--zenoh-config", str(tmp_path)))
    assert "is a directory" in err and "no such file" not in err, err


# ------------------------------------------------------------------ gyro-sim messages

def gyro_sim(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*gyro_node_command("gyro-sim"), *args, "--duration", "100tau",
                           "--connect", loop(17750)], cwd=ROOT, capture_output=True,
                          text=True, timeout=TIMEOUT_S)


def test_sim_negative_seed_names_seed() -> None:
    err = one_line(gyro_sim("--seed", "-1"))
    assert "--seed" in err, err


def test_sim_bad_temperature_profile_names_its_option() -> None:
    err = one_line(gyro_sim("--temperature-profile", "garbage"))
    assert "--temperature-profile" in err and "omega-z" not in err, err



def test_a_reader_that_goes_away_ends_the_command_quietly() -> None:
    """``gyro-ident estimate FILE | head -n1``: the closed pipe ends it as SIGPIPE would
    (status 141), without a BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "gyro_ident.cli.main", "estimate",
                             str(RECORDING), "--every", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert first.startswith(b"{") and "Traceback" not in err and "Broken" not in err, err


def test_an_ascii_terminal_gets_every_line() -> None:
    """Help and messages with σ, √, ≠ on an ASCII stream: escaped, not a
    UnicodeEncodeError traceback."""
    env = {**os.environ, "PYTHONIOENCODING": "ascii"}
    for argv in (["gyro_ident.cli.main", "estimate", "--help"],
                 ["sim_node.cli", "--help"], ["gyro_ident.cli.estimator", "--help"]):
        res = subprocess.run([sys.executable, "-m", *argv], capture_output=True, env=env,
                             timeout=120)
        assert res.returncode == 0, (argv, res.stderr.decode()[-300:])
        assert b"Traceback" not in res.stderr and res.stdout.isascii(), argv
    res = subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", "estimate", "--help"],
                         capture_output=True, env=env, timeout=120)
    assert b"\\u2260" in res.stdout  # f0 != 0, escaped
