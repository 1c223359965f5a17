"""``gyro-ident characterize``: every option's range is checked before the campaign, and
the worker pool never outlives the command.

The refusals run the real command (a subprocess) and expect exit 2 with one line on
stderr naming the option; they happen before any simulation. The process tests watch
the command's descendants through ``/proc/<pid>/task/<tid>/children``.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from router_process import wait_for

from gyro_ident.errors import ConvergenceError
from gyro_ident.offline.campaign import RunResult
from gyro_ident.offline.characterize import CampaignConfig, static_result
from gyro_ident.params import preset

REPO = Path(__file__).resolve().parents[1]
CMD = [sys.executable, "-m", "gyro_ident.cli.main", "characterize"]
OMEGA1 = 2 * math.pi * 1000.0
#: A fast device (T = 2/c = 64 ms at 1 kHz), as in tests/test_characterize.py.
FAST = preset("SET5").replace(omega1_rad_s=OMEGA1, c1=5e-3, c2=5e-3, f0=4.5e-5)


def _refused(args: list[str], timeout: float = 120) -> str:
    """Run the command with ``args``; assert exit 2 and one line on stderr; return it."""
    res = subprocess.run([*CMD, *args], cwd=REPO, capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("gyro-ident characterize: error: "), lines[0]
    return lines[0]


@pytest.mark.parametrize(("args", "msg"), [
    (["--omega1", "1e300"], "--omega1: must be within"),
    (["--omega1", "-6283"], "--omega1: must be within"),
    (["--static-duration", "1e12"], "--static-duration: the campaign would simulate"),
    (["--samples-per-period", "1e9"], "--samples-per-period, --static-duration: the campaign"),
    (["--samples-per-period", "2"], "--samples-per-period: must be above 2"),
    (["--fs", "1e15"], "--fs, --static-duration: the campaign would simulate"),
    (["--fs", "100"], "--fs: must be above 2 samples per drive period"),
    (["--seed", "-1"], "--seed: must be an integer from 0"),
    (["--static-rate", "1e9"], "--static-rate: must be within ±6283.19 rad/s"),
    (["--workers", "0"], "--workers: must be at least 1"),
    (["--workers", "-3"], "--workers: must be at least 1"),
    (["--static-duration", "0.1"], "--static-duration: 0.1 s gives 10 estimates"),
    (["--static-duration", "-5"], "--static-duration: must be positive"),
    (["--window-periods", "0.5"], "--window-periods: must be at least 1"),
    (["--window-periods", "200"], "--window-periods: 200 gives one estimate per"),
    (["--sense-noise", "1"], "--sense-noise: 1 rad/√Hz is 100 rad per sample"),
    (["--bias-instability", "1e6"], "--bias-instability: B = 1e+06 rad/s, more than ω1"),
    (["--angle-random-walk", "1e3"], "--angle-random-walk: N·√fs"),
    (["--sigma2-span", "1"], "--sigma2-span: must be above 0 and at most 0.05"),
])
def test_out_of_range_option_is_refused_before_the_campaign(
        tmp_path: Path, args: list[str], msg: str) -> None:
    out = tmp_path / "out"
    line = _refused(["--omega1", "6283.19", "--quick", *args, "--out", str(out)])
    assert msg in line, line
    assert not out.exists()  # refused before anything was written


def test_omega1_of_a_parameter_file_is_range_checked(tmp_path: Path) -> None:
    prm = tmp_path / "huge.toml"
    prm.write_text('base = "SET5"\nomega1_rad_s = 1e300\n', encoding="utf-8")
    line = _refused(["--params", str(prm), "--quick", "--out", str(tmp_path / "o")])
    assert f"--params {prm}: omega1_rad_s: must be within" in line, line


def test_readout_parameters_are_checked_as_estimate_checks_them(tmp_path: Path) -> None:
    """What the readout estimates with must be usable for estimation (f0 = 0: no drive,
    no a1 to divide by in (88)): refused before the campaign, as ``estimate`` does."""
    prm = tmp_path / "nodrive.toml"
    prm.write_text('base = "SET5"\nf0 = 0\n', encoding="utf-8")
    out = tmp_path / "o"
    line = _refused(["--omega1", "6283.19", "--quick", "--readout-params", str(prm),
                     "--out", str(out)])
    assert f"--readout-params {prm}: not usable for estimation" in line, line
    assert not out.exists()


def test_out_that_is_a_file_is_refused_before_the_campaign(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("keep me\n", encoding="utf-8")
    line = _refused(["--omega1", "6283.19", "--quick", "--out", str(afile)])
    assert f"--out {afile}: exists and is not a directory" in line, line
    line = _refused(["--omega1", "6283.19", "--quick", "--out", str(afile / "sub")])
    assert f"--out {afile / 'sub'}: cannot be created ({afile} is not a directory)" in line
    assert afile.read_text(encoding="utf-8") == "keep me\n"


def test_a_diverged_static_run_is_an_error_not_a_datasheet() -> None:
    """The backstop behind the --static-rate bound: a static run without a finite
    estimate (the simulation diverged) raises, naming the rate, instead of giving an
    empty bias and "no noise" (in-process: the CLI refuses such a rate up front)."""
    cfg = CampaignConfig(params=FAST, static_s=2.0, static_rate=1e9)
    empty = np.zeros(0)
    res = RunResult(name="static", t=empty, y=empty, y88=empty, ycorr=empty, truth=empty,
                    std=empty, a1=empty, codes=(), method="")
    with pytest.raises(ConvergenceError, match=r"diverged at the static rate 1e\+09 rad/s"):
        static_result(res, cfg)


# ----------------------------------------------------------------------------- processes

def _children(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/children", encoding="ascii") as f:
                out |= {int(x) for x in f.read().split()}
        except OSError:
            pass
    return out


def _start_time(pid: int) -> str | None:
    """Field 22 of /proc/<pid>/stat (its start time), None when gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] in ("Z", "X") else fields[19]


class _Tree:
    """The descendants of a process seen so far, by (pid, start time): a pid reused
    later by an unrelated process does not count as alive."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.seen: dict[int, str] = {}

    def poll(self) -> set[int]:
        """The descendants alive now (recorded)."""
        now: set[int] = set()
        todo = [self.root]
        while todo:
            for c in _children(todo.pop()):
                st = _start_time(c)
                if st is not None and c not in now:
                    self.seen.setdefault(c, st)
                    now.add(c)
                    todo.append(c)
        return now

    def workers(self) -> set[int]:
        """Alive descendants that are pool workers (spawn_main)."""
        out = set()
        for pid in self.poll():
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as f:
                    if b"spawn_main" in f.read():
                        out.add(pid)
            except OSError:
                pass
        return out

    def alive(self) -> list[int]:
        """Recorded descendants still alive (same start time)."""
        return [p for p, st in self.seen.items() if _start_time(p) == st]


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used; 0 once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait_gone(tree: _Tree, timeout_s: float) -> list[int]:
    """The processes of ``tree`` still alive once they are gone or ``timeout_s`` passed."""
    wait_for(lambda: not tree.alive(), timeout_s, 0.2)
    return tree.alive()


@pytest.fixture()
def proc_children() -> None:
    if not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"):
        pytest.skip("needs /proc/<pid>/task/<tid>/children (Linux)")


@pytest.mark.usefixtures("proc_children")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_stopped_by_a_signal_leaves_no_process(tmp_path: Path, sig: signal.Signals) -> None:
    """A campaign long enough to be running (3000 s static run) is stopped once both
    pool workers exist: the command exits non-zero within 150 s (a signal waits while
    the main process compiles a kernel, on a cold numba cache) and every process it
    started (workers, the multiprocessing resource tracker) is gone."""
    proc = subprocess.Popen(
        [*CMD, "--omega1", "6283.19", "--quick", "--static-duration", "3000", "--workers",
         "2", "--out", str(tmp_path / "out")],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    tree = _Tree(proc.pid)
    try:
        deadline = time.monotonic() + 240
        assert wait_for(lambda: len(tree.workers()) >= 2 or proc.poll() is not None,
                        deadline - time.monotonic(), 0.2), "the workers never started"
        assert proc.poll() is None, proc.communicate()[1]
        # the workers are past their start: each has used some CPU (importing, running)
        assert wait_for(lambda: all(_cpu_s(w) >= 0.3 for w in tree.workers())
                        or proc.poll() is not None,
                        deadline - time.monotonic(), 0.1), "the workers never ran"
        tree.poll()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=150)
        assert proc.returncode == 128 + sig, (proc.returncode, err)
        assert "Traceback" not in err, err
        assert err.strip().splitlines()[-1] == \
            f"gyro-ident characterize: stopped by {sig.name}", err
        assert _wait_gone(tree, 30.0) == [], tree.seen
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in tree.alive():  # only what this test started
            os.kill(pid, signal.SIGKILL)


@pytest.mark.usefixtures("proc_children")
def test_workers_capped_at_the_cpus_and_gone_after_a_normal_run(tmp_path: Path) -> None:
    """--workers 1000 starts at most one worker per CPU (said in one line on stderr),
    and after a normal run no process the command started is left."""
    cpus = len(os.sched_getaffinity(0))
    fast = tmp_path / "fast.json"
    fast.write_text(json.dumps(FAST.model_dump(mode="json")))
    out = tmp_path / "ds"
    proc = subprocess.Popen(
        [*CMD, "--params", str(fast), "--quick", "--static-duration", "5",
         "--workers", "1000", "--out", str(out)],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    tree = _Tree(proc.pid)
    seen_workers: list[int] = [0]

    def finished() -> bool:
        seen_workers.append(len(tree.workers()))  # the most at once, while it runs
        return proc.poll() is not None

    try:
        assert wait_for(finished, 600, 0.1), "the campaign did not finish"
        most = max(seen_workers)
        err = proc.stderr.read() if proc.stderr else ""
        assert proc.returncode == 0, err
        assert f"--workers 1000: capped at {cpus}, the CPUs available" in err, err
        assert (out / "datasheet.json").stat().st_size > 0
        assert 1 <= most <= cpus, (most, tree.seen)
        assert _wait_gone(tree, 30.0) == [], tree.seen
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in tree.alive():
            os.kill(pid, signal.SIGKILL)
