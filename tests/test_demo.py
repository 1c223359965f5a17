"""``gyro-ident demo``: a real subprocess running real ``gyro-sim`` and ``gyro-estimator``
subprocesses over Zenoh on a private loopback port.

Expected values are the scenario's own inputs (the truth Ωz = ωz ω1 of (9) at the
scenario's levels, the σ2 ramp crossing the estimator's tolerance only in the drift
phase), never the estimator's output."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from matplotlib.image import imread

from gyro_ident.offline.recording import scan_recording
from gyro_ident.offline.scenario import DemoScenario


def demo_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "gyro_ident.cli.main", "demo", *args]


def processes_using(endpoint: str) -> list[int]:
    """Pids whose command line names the demo's private endpoint (its subprocesses)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if endpoint in cmdline:
            pids.append(int(entry.name))
    return pids


def endpoint_of(text: str) -> str:
    m = re.search(r"private Zenoh peer (tcp/127\.0\.0\.1:\d+)", text)
    assert m, text
    return m.group(1)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                                 Path, float]:
    out = tmp_path_factory.mktemp("demo") / "out"
    t0 = time.monotonic()
    proc = subprocess.run(demo_cmd("--quick", "--out", str(out)), capture_output=True,
                          text=True, timeout=400, env=dict(os.environ, MPLBACKEND="Agg"))
    return proc, out, time.monotonic() - t0


def test_quick_demo_exits_0_with_png_and_table(
        quick_run: tuple[subprocess.CompletedProcess[str], Path, float]) -> None:
    proc, out, _ = quick_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["startup_s"] is not None
    assert summary["startup_s"] < summary["wall_s"]  # the scenario's clock ran after it
    png = out / "demo.png"
    assert png.stat().st_size > 20_000
    img = imread(png)
    assert img.shape[0] > 500 and float(img[..., :3].std()) > 0.05
    assert "phase" in proc.stdout and "mean est" in proc.stdout
    # not a terminal: plain progress lines, one per simulated second or so
    assert len(re.findall(r"^t=\s*\d+\.\d\d s ", proc.stdout, re.M)) >= 10
    assert (out / "demo.mcap").stat().st_size > 1000
    # the estimator's output as it sends it: a batch per chunk, no per-estimate messages
    counts = scan_recording(out / "demo.mcap").raw_counts
    assert counts["gyro/g1/rates"] > 10 and counts["gyro/g1/rate"] == 0, counts
    # every subprocess is gone
    assert processes_using(endpoint_of(proc.stdout)) == []


def test_quick_demo_tracks_truth_and_warns_in_drift_phase_only(
        quick_run: tuple[subprocess.CompletedProcess[str], Path, float]) -> None:
    proc, out, _ = quick_run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True
    sc = DemoScenario.model_validate({"scale": 0.6})
    w1 = 2 * math.pi * 1000.0 / 0.6
    assert summary["omega1_rad_s"] == pytest.approx(w1, rel=1e-12)
    phases = {p["name"]: p for p in summary["phases"]}
    assert list(phases) == ["constant", "step", "drift"]
    # truth = the scenario's ωz levels times ω1 (9)
    assert phases["constant"]["truth_rad_s"] == pytest.approx(0.0008 * w1, rel=1e-6)
    assert phases["step"]["truth_rad_s"] == pytest.approx(0.0004 * w1, rel=1e-6)
    for name in ("constant", "step"):
        p = phases[name]
        assert p["n_settled"] >= 50
        assert abs(p["mean_estimate_rad_s"] - p["truth_rad_s"]) <= 0.005 * p["truth_rad_s"]
        assert abs(p["error_pct"]) <= 0.5
        assert 0.0 < p["std_reported_rad_s"] < 0.01 * p["truth_rad_s"]
    # σ2 ramps from 0 to 0.8e-4 by the drift phase start: quiet before, warning after
    assert phases["constant"]["warnings"].get("sigma2_large", 0) == 0
    assert phases["drift"]["warnings"].get("sigma2_large", 0) >= 10
    assert phases["drift"]["sigma2_true_end"] == pytest.approx(
        sc.sigma2_drift_per_s * sc.duration_s, rel=0.02)
    assert phases["drift"]["sigma2_true_end"] > sc.sigma2_tol


def test_device_errors_demo_compares_pilot_and_nominal(tmp_path: Path) -> None:
    """``--device-errors``: two more simulators (quadrature 10× the rate, PLL/AGC,
    Brownian noise, a 40 K ramp moving Q by 20 %), one with a pilot tone; every device
    from its simulator's ParamsMessage. Against the simulators' truth over the ramp: the
    pilot gyro's median error within 2 % of the rate (measured 0.19 %), ≤ 3 % of its
    estimates beyond 3 std (measured 0) and its published Q within 1 % (0.01 %); the
    nominal gyro misses by far more (measured 196 %), but its std, holding the c2 spread
    gyro-sim states (E16), says so: ≤ 3 % beyond 3 std (measured 0) and
    ``quadrature_ambiguous`` on ≥ 90 % (100 %). Over the whole run, start and ramp end
    included, ≤ 1 % of either beyond 3 std (measured 0 and 0.03 %). The SET5 gyro is
    still followed."""
    out = tmp_path / "o"
    proc = subprocess.run(demo_cmd("--quick", "--device-errors", "--out", str(out)),
                          capture_output=True, text=True, timeout=400,
                          env=dict(os.environ, MPLBACKEND="Agg"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (out / "device-errors.png").stat().st_size > 20_000
    summary = json.loads((out / "summary.json").read_text())
    dev = summary["device_errors"]
    pilot, nominal = dev["pilot"], dev["nominal"]
    assert pilot["estimates"] > 100 and nominal["estimates"] > 100
    assert pilot["median_rel_err"] < 0.02, pilot
    assert pilot["beyond_3_std"] <= 0.03, pilot
    assert pilot["median_q_rel_err"] < 0.01, pilot
    assert nominal["median_rel_err"] > 5 * pilot["median_rel_err"], (nominal, pilot)
    assert nominal["beyond_3_std"] <= 0.03, nominal
    assert nominal["warnings"].get("quadrature_ambiguous", 0.0) >= 0.9, nominal
    assert pilot["beyond_3_std_whole_run"] <= 0.01, pilot
    assert nominal["beyond_3_std_whole_run"] <= 0.01, nominal
    assert "with pilot tone" in proc.stdout and "nominal parameters" in proc.stdout
    step = {p["name"]: p for p in summary["phases"]}["step"]
    assert abs(step["error_pct"]) <= 0.5
    assert processes_using(endpoint_of(proc.stdout)) == []


def test_ctrl_c_stops_demo_and_its_subprocesses(tmp_path: Path) -> None:
    """SIGINT while estimates flow: exit 130, both subprocesses gone, and a completed
    run's files in the output directory untouched (the interrupted run's are
    ``*.partial.*``)."""
    out = tmp_path / "o"
    out.mkdir()
    earlier = {name: f"an earlier run's {name}".encode() for name in
               ("demo.mcap", "demo.png", "summary.json")}
    for name, data in earlier.items():
        (out / name).write_bytes(data)
    proc = subprocess.Popen(demo_cmd("--quick", "--out", str(tmp_path / "o")),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, MPLBACKEND="Agg"))
    assert proc.stdout is not None
    seen = ""
    endpoint = None
    deadline = time.monotonic() + 40
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            seen += line
            if endpoint is None and "private Zenoh peer" in line:
                endpoint = endpoint_of(line)
            if line.startswith("t=") and endpoint and len(processes_using(endpoint)) >= 2:
                break  # estimates are flowing: both subprocesses are up
        assert endpoint is not None, seen
        assert len(processes_using(endpoint)) >= 2, seen
        proc.send_signal(signal.SIGINT)  # to the demo only, not its process group
        t_int = time.monotonic()
        try:  # ~1 s here; bounded by the shared 5 s grace, SIGKILL, and a lingering exit
            rest, _ = proc.communicate(timeout=45)
        except subprocess.TimeoutExpired:
            proc.kill()
            rest, _ = proc.communicate()
            raise AssertionError(f"no exit {time.monotonic() - t_int:.0f} s after SIGINT:\n"
                                 + seen + rest) from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, seen + rest
    assert "interrupted" in rest
    assert processes_using(endpoint) == []
    assert {name: (out / name).read_bytes() for name in earlier} == earlier
    assert (out / "demo.partial.mcap").stat().st_size > 0
    if "summary.partial.json" in rest:  # written when estimates had arrived
        assert json.loads((out / "summary.partial.json").read_text())["completed"] is False


def test_no_estimates_is_a_failure(tmp_path: Path) -> None:
    """Nodes that cannot start (unknown device) give no estimate: status 1, their
    messages shown, no PNG."""
    import io

    from gyro_ident.nodes.demo import run_demo

    buf = io.StringIO()
    result = run_demo(DemoScenario.model_validate({"params": "NOPE", "scale": 0.5}),
                      tmp_path / "o", stream=buf)
    text = buf.getvalue()
    assert result.code == 1, text
    assert "produced no estimate" in text and "NOPE" in text
    assert not (tmp_path / "o" / "demo.png").exists()
    assert processes_using(endpoint_of(text)) == []


def test_a_second_demo_in_the_same_directory_is_refused(tmp_path: Path) -> None:
    """While a demo holds its output directory's lock (flock on ``.demo.lock``, taken
    here as a running demo takes it), another demo there exits 2 in one line and writes
    nothing: two demos in one directory renamed each other's files (a traceback, and the
    first one's recording corrupt)."""
    import fcntl

    out = tmp_path / "o"
    out.mkdir()
    (out / "demo.mcap").write_bytes(b"the running demo's")
    fd = os.open(out / ".demo.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        proc = subprocess.run(demo_cmd("--quick", "--plain", "--out", str(out)),
                              capture_output=True, text=True, timeout=120)
    finally:
        os.close(fd)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "another gyro-ident demo is writing there" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == [".demo.lock", "demo.mcap"]
    assert (out / "demo.mcap").read_bytes() == b"the running demo's"
