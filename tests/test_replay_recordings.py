"""Recorded signals through a real ``gyro-estimator``: replay-driven tests (issue 5 item 3).

For each recording in ``tests/data/recordings/`` (made by ``tests/data/make_recordings.py``)
a REAL ``gyro-estimator`` subprocess and a REAL ``gyro-ident replay --max`` subprocess run
on a private loopback port; an in-test Zenoh session collects ``gyro/g1/rates``,
``gyro/g1/status`` and the replayed ``gyro/g1/truth``, and the messages are checked
against ``<name>.expected.json`` (values and tolerances derived from the simulator's truth
and from theory, see tests/data/README.md). The offline ``gyro-ident estimate`` is run on
the same samples (extracted from the MCAP with the recording reader and
``wire.decode_signals`` into a CSV) and must give the node's final estimate.

Each estimator listens on its own port from the free-port helper. The
estimator gets ``--params`` with the device model stored in the recording's ``params
gyro/g1/params`` metadata (what the replay serves on the queryable). One extra pipeline
(``set5_const`` again) fetches the parameters from the replay instead; it
must lose no chunk (including the one arriving between the query's reply and the worker
applying it). All five pipelines run at once
to keep the wall time down.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gyro_ident.offline.recording import iter_recorded_samples, scan_recording
from gyro_ident.protocol.keys import rates_key
from gyro_ident.protocol.messages import EstimatorStatus, ParamsMessage, RateMessage, TruthMessage
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.wire import SignalDecodeError, decode_signals
from tests.router_process import free_port, session_for, session_when_listening, wait_for

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "recordings"
BIN = Path(sys.executable).parent
NAMES = ("set5_const", "set5_step_noisy", "set5_sigma2_detuned", "set5_faults")
FETCH = "set5_const_fetch"  # the same as set5_const, the estimator asking for its params
DEFAULT = "set5_step_noisy_default"  # the noisy step through the estimator's defaults
#: The expected.json values are derived for the quasi-static estimator on 50-period windows
#: (one estimate per window); these pipelines run it explicitly. DEFAULT runs the defaults
#: (the dynamic filter, one estimate per 10 drive periods) and is checked against theory
#: in test_default_dynamic_estimator_follows_the_step.
QUASI = ("--method", "corrected", "--window-periods", "50", "--every", "1")
GYRO = "g1"
TIMEOUT_S = 60.0  # bound on every wait (a loaded 2-core machine is slow to start processes)
#: Each replay keeps its session open until the fixture has seen every estimate (it is then
#: stopped): a --max replay into an estimator that the loaded machine stalls leaves samples
#: queued in the replay's session, and closing it at once would lose them.
LINGER_S = 10 * TIMEOUT_S
#: Far beyond the fixture's waits, so that one slow pipeline cannot evict the others' gyro
#: before their final status.
GYRO_TTL_S = 10 * TIMEOUT_S


def expected(name: str) -> dict[str, Any]:
    return json.loads((DATA / f"{name}.expected.json").read_text())



@dataclass
class Run:
    """One recording's pipeline: estimator, replay, and what the test session heard."""

    name: str
    port: int
    recording: str = ""
    fetch: bool = False  # no --params: ask gyro/g1/params (served by the replay)
    options: tuple[str, ...] = QUASI
    n_est: int | None = None  # estimates to wait for (default: the expected.json count)
    est: subprocess.Popen[str] | None = None
    replay: subprocess.Popen[str] | None = None
    session: zenoh.Session | None = None
    subs: list[Any] = field(default_factory=list)
    rates: list[RateMessage] = field(default_factory=list)
    status: list[EstimatorStatus] = field(default_factory=list)
    truth: list[TruthMessage] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    replay_rc: int | None = None
    replay_err: str = ""
    est_rc: int | None = None
    est_err: str = ""
    offline: list[dict[str, Any]] = field(default_factory=list)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        with self.lock:
            try:
                if key == rates_key(GYRO):
                    self.rates.extend(rates_of(key, data))
                elif key == f"gyro/{GYRO}/status":
                    self.status.append(EstimatorStatus.model_validate_json(data))
                elif key == f"gyro/{GYRO}/truth":
                    self.truth.append(TruthMessage.model_validate_json(data))
            except Exception as err:  # asserted empty
                self.errors.append(f"{key}: {err}")

    def last_status(self) -> EstimatorStatus | None:
        with self.lock:
            return self.status[-1] if self.status else None


# --------------------------------------------------------------------------- offline

def signal_chunks(name: str) -> list[Any]:
    """Decodable signal chunks of a recording, in file order (duplicates dropped)."""
    out: list[Any] = []
    seen: set[int] = set()
    for rec in iter_recorded_samples(DATA / f"{name}.mcap"):
        if not rec.sample.key.endswith("/signals"):
            continue
        try:
            chunk = decode_signals(rec.sample.payload, rec.sample.attachment,
                                   key=rec.sample.key)
        except SignalDecodeError:
            continue
        if chunk.seq not in seen:
            seen.add(chunk.seq)
            out.append(chunk)
    return out


def write_csv(chunks: list[Any], path: Path) -> None:
    """``tau,phi,theta`` rows; float32 samples written exactly (repr of their float64)."""
    lines = ["tau,phi,theta"]
    for c in chunks:
        for t, d, s in zip(c.times(), c.drive.astype(float), c.sense.astype(float),
                           strict=True):
            lines.append(f"{float(t)!r},{float(d)!r},{float(s)!r}")
    path.write_text("\n".join(lines) + "\n")


def served_params(name: str, path: Path) -> None:
    """The device model the replay serves on gyro/g1/params, as a parameter file."""
    meta = scan_recording(DATA / f"{name}.mcap").metadata[f"params gyro/{GYRO}/params"]
    msg = ParamsMessage.model_validate_json(meta["payload"])
    path.write_text(msg.params.model_dump_json())


def start_offline(name: str, tmp: Path) -> subprocess.Popen[str]:
    chunks = signal_chunks(name)
    holes = expected(name)["checks"].get("faults", {}).get("holes", [])
    if holes:  # only the last contiguous segment: the node's final estimate sees no more
        chunks = [c for c in chunks if c.seq > max(holes)]
    csv, prm = tmp / f"{name}.csv", tmp / f"{name}.params.json"
    write_csv(chunks, csv)
    served_params(name, prm)
    return subprocess.Popen(
        [sys.executable, "-m", "gyro_ident.cli.main", "estimate", str(csv), "--params",
         str(prm), "--gyro-id", GYRO, *QUASI], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


# --------------------------------------------------------------------------- fixture

def _stop(proc: subprocess.Popen[str] | None) -> tuple[int | None, str]:
    if proc is None:
        return None, ""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


def _planned_runs() -> dict[str, Run]:
    """One :class:`Run` per recording of :data:`NAMES`, plus :data:`FETCH` and
    :data:`DEFAULT`, each on its own free port."""
    runs = {name: Run(name, free_port(), name) for name in NAMES}
    runs[FETCH] = Run(FETCH, free_port(), "set5_const", fetch=True)
    n_blocks = expected("set5_step_noisy")["generator"]["chunks"] * 500 // 100  # 5 periods
    runs[DEFAULT] = Run(DEFAULT, free_port(), "set5_step_noisy", options=(),
                        n_est=(n_blocks + 1) // 2)  # every 2nd block, from the first
    return runs


def _start_estimator(r: Run, tmp: Path) -> subprocess.Popen[str]:
    """``gyro-estimator`` of ``r`` listening on its port: ``--params`` from the file
    :func:`start_offline` wrote under ``tmp``, or asking the replay when ``r.fetch``."""
    params = (["--params-timeout", "5", "--params-retry", "0.5"] if r.fetch else
              ["--params", str(tmp / f"{r.recording}.params.json")])
    return subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", r.endpoint, "--fold-check", "index",
         *params, *r.options, "--status-period", "0.5", "--gyro-ttl", str(GYRO_TTL_S),
         "--node-name", f"est-{r.name.replace('_', '-')}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _connect(r: Run) -> None:
    """Open ``r.session`` once the estimator listens and subscribe to its rate, status and
    truth; fail if the estimator exits or never listens."""
    def _open() -> bool:
        assert r.est is not None
        if r.est.poll() is not None:
            pytest.fail(f"gyro-estimator exited: {r.est.communicate()[1]}")
        try:
            r.session = session_for("--connect", r.endpoint)
        except Exception:
            return False
        return True
    assert wait_for(_open, TIMEOUT_S), f"{r.name}: estimator never listened"
    assert r.session is not None
    # not gyro/g1/** : the replay's --wait must see the ESTIMATOR match the signals
    r.subs += [r.session.declare_subscriber(f"gyro/{GYRO}/{leaf}", r.on_sample)
               for leaf in ("rates", "status", "truth")]


def _start_replay(r: Run) -> subprocess.Popen[str]:
    """``gyro-ident replay --max`` of ``r``'s recording into its estimator, waiting for the
    estimator's subscriber and lingering :data:`LINGER_S`."""
    return subprocess.Popen(
        [sys.executable, "-m", "gyro_ident.cli.main", "replay",
         str(DATA / f"{r.recording}.mcap"), "--max", "--connect", r.endpoint,
         "--wait", str(TIMEOUT_S),
         # delivering what is still queued, and answering the fetching estimator's
         # params query (asked when the first chunk comes), until stopped below
         "--linger", str(LINGER_S)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_estimates(r: Run) -> None:
    """Wait until ``r``'s status reports the last chunk and every expected estimate is
    heard; on timeout, record what was heard in ``r.errors``."""
    n_est = r.n_est or expected(r.recording)["checks"]["estimates_published"]["value"]
    last = expected(r.recording)["generator"]["chunks"] - 1

    def done() -> bool:
        st = r.last_status()
        return (st is not None and st.last_seq == last
                and st.estimates_published >= n_est and len(r.rates) >= n_est)
    if not wait_for(done, TIMEOUT_S):
        st = r.last_status()
        r.errors.append(
            f"timeout: {len(r.rates)} rates, seqs {[m.seq for m in r.rates][:5]}..., "
            f"status faults {st and st.faults}, last fault {st and st.last_fault}, "
            f"chunks_ok {st and st.chunks_ok}, last_seq {st and st.last_seq}")


def _wait_for_stopped(r: Run) -> None:
    """Wait up to 5 s for ``r``'s final ("stopped") status."""
    def stopped() -> bool:
        st = r.last_status()
        return st is not None and st.state == "stopped"
    wait_for(stopped, 5.0)


def _collect_offline(runs: dict[str, Run], offline: dict[str, subprocess.Popen[str]]) -> None:
    """Store each offline ``gyro-ident estimate``'s JSON lines in its run; fail on an error."""
    for name, proc in offline.items():
        out, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, f"{name}: gyro-ident estimate failed: {err}"
        runs[name].offline = [json.loads(line) for line in out.splitlines() if line]


def _clean_up(runs: dict[str, Run], offline: dict[str, subprocess.Popen[str]]) -> None:
    """Close every session and stop every process still running."""
    for r in runs.values():
        for sub in r.subs:
            sub.undeclare()
        if r.session is not None:
            r.session.close()
        _stop(r.replay)
        _stop(r.est)
    for proc in offline.values():
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Run]]:
    tmp = tmp_path_factory.mktemp("replay_recordings")
    runs = _planned_runs()
    offline = {name: start_offline(name, tmp) for name in NAMES}
    try:
        for r in runs.values():
            r.est = _start_estimator(r, tmp)
        for r in runs.values():
            _connect(r)
        for r in runs.values():  # --wait: the signals publisher waits for the estimator
            r.replay = _start_replay(r)
        for r in runs.values():
            _wait_for_estimates(r)
        for r in runs.values():
            r.replay_rc, r.replay_err = _stop(r.replay)  # lingering: every sample is out
            r.est_rc, r.est_err = _stop(r.est)
        for r in runs.values():
            _wait_for_stopped(r)
        _collect_offline(runs, offline)
        yield runs
    finally:
        _clean_up(runs, offline)


# --------------------------------------------------------------------------- tests

@pytest.mark.parametrize("name", [*NAMES, FETCH])
def test_processes_ran_cleanly(runs: dict[str, Run], name: str) -> None:
    r = runs[name]
    assert r.errors == []
    assert r.replay_rc == 0, r.replay_err
    assert r.est_rc == 0, r.est_err
    assert "replay done" in r.replay_err, r.replay_err


@pytest.mark.parametrize("name", NAMES)
def test_truth_stream_matches_expected(runs: dict[str, Run], name: str) -> None:
    """The replayed truth (one message per chunk) is what the expected values assume."""
    r, exp = runs[name], expected(name)
    assert len(r.truth) == exp["generator"]["chunks"]
    assert sorted({t.omega_z for t in r.truth}) == exp["checks"]["truth"]["omega_z_values"]
    assert sorted({t.sigma2 for t in r.truth}) == exp["checks"]["truth"]["sigma2_values"]


@pytest.mark.parametrize("name", NAMES)
def test_estimate_count_and_params(runs: dict[str, Run], name: str) -> None:
    r, checks = runs[name], expected(name)["checks"]
    assert len(r.rates) == checks["estimates_published"]["value"]
    st = r.last_status()
    assert st is not None
    assert st.estimates_published == checks["estimates_published"]["value"]
    assert st.faults.get("no_params", 0) == 0 and st.faults.get("params_unavailable", 0) == 0
    assert st.state == "stopped"
    if checks.get("status_faults_zero"):
        assert st.faults.get("gap", 0) == 0 and st.faults.get("duplicate", 0) == 0
        assert {k: v for k, v in st.faults.items() if v and k != "kalman_jumps"} == {}


@pytest.mark.parametrize("name", NAMES)
def test_omega_z_against_truth(runs: dict[str, Run], name: str) -> None:
    """Every published ωz in each checked time span is within its derived tolerance."""
    r = runs[name]
    for span in expected(name)["checks"]["omega_z"]:
        lo, hi = span["tau_from"], span.get("tau_to", math.inf)
        sel = [m for m in r.rates if lo <= m.t <= hi]
        assert len(sel) >= 3, f"{name}: too few estimates in [{lo}, {hi}]"
        worst = max(abs(m.omega_z / span["value"] - 1.0) for m in sel)
        assert worst <= span["rel_tol"], (name, lo, hi, worst, span["rel_tol"])
        # filtered, or (while a suspected jump is held out of the filter) the block's own
        # corrected value, named as such
        assert all(m.time_unit == "tau" and m.method in ("kalman(corrected)", "corrected")
                   for m in sel)


@pytest.mark.parametrize("name", NAMES)
def test_warnings(runs: dict[str, Run], name: str) -> None:
    r, checks = runs[name], expected(name)["checks"]
    absent = checks.get("warnings_absent", {}).get("codes", [])
    present = checks.get("warnings_present", {}).get("codes", [])
    for m in r.rates:
        codes = {w.code for w in m.warnings}
        assert not codes & set(absent), (m.seq, codes)
        assert set(present) <= codes, (m.seq, codes)


@pytest.mark.parametrize("name", ["set5_const", "set5_sigma2_detuned"])
def test_sigma2_estimate(runs: dict[str, Run], name: str) -> None:
    r, chk = runs[name], expected(name)["checks"]["sigma2_est"]
    assert r.rates
    for m in r.rates:
        assert m.sigma2_est is not None
        assert abs(m.sigma2_est - chk["value"]) <= chk["abs_tol"], (m.seq, m.sigma2_est)


def test_detuned_88_is_biased_as_theory_says(runs: dict[str, Run]) -> None:
    """(88) alone reads ωz·c2/|w² − p² + i c2 p| (linear sense oscillator): far off."""
    r = runs["set5_sigma2_detuned"]
    chk = expected("set5_sigma2_detuned")["checks"]["omega_z_88_ratio"]
    truth = r.truth[0].omega_z
    for m in r.rates:
        assert m.omega_z_88 is not None
        assert abs(m.omega_z_88 / truth - chk["value"]) <= chk["abs_tol"], m.omega_z_88
        bias = next(w for w in m.warnings if w.code == "sigma2_bias")
        assert bias.value is not None and bias.value < -0.5  # (88) ~55 % low: a ratio
        assert m.omega_z_corrected is not None and m.omega_z_88_minus_corrected is not None
        assert m.omega_z_88_minus_corrected == pytest.approx(
            m.omega_z_88 - m.omega_z_corrected, rel=1e-12)  # the absolute difference


def test_step_follows_the_device_transient(runs: dict[str, Run]) -> None:
    """After the step the block estimates follow the device's own transient (the undershoot
    the slow flow predicts) instead of smearing 0.0008 into 0.0004; the filter reports a
    jump. (The filtered output is held to the settled spans only, see expected.json.)"""
    r = runs["set5_step_noisy"]
    step = expected("set5_step_noisy")["checks"]["step"]
    after = [m for m in r.rates if m.t > step["tau_step"]]
    assert after
    assert all(m.omega_z_raw is not None for m in after)
    low = min(float(m.omega_z_raw or 0.0) for m in after)
    assert abs(low - step["undershoot_min"]) <= step["undershoot_abs_tol"], low
    st = r.last_status()
    assert st is not None and st.faults.get("kalman_jumps", 0) >= 1


def test_params_fetched_from_the_replay(runs: dict[str, Run]) -> None:
    """Without --params the estimator gets the device from the replay's queryable (the
    recording's metadata) and estimates as well as with it; no chunk is lost."""
    r, exp = runs[FETCH], expected("set5_const")
    st = r.last_status()
    assert st is not None
    n_chunks = exp["generator"]["chunks"]
    assert st.faults.get("params_unavailable", 0) == 0
    assert st.faults.get("no_params", 0) == 0
    assert st.chunks_ok == n_chunks
    assert len(r.rates) >= exp["checks"]["estimates_published"]["value"]
    span = exp["checks"]["omega_z"][0]
    assert all(abs(m.omega_z / span["value"] - 1) <= span["rel_tol"] for m in r.rates)


def test_faults_counted_exactly(runs: dict[str, Run]) -> None:
    r = runs["set5_faults"]
    chk = expected("set5_faults")["checks"]["faults"]
    st = r.last_status()
    assert st is not None
    for kind, n in chk["status_faults"].items():
        assert st.faults.get(kind, 0) == n, (kind, st.faults)
    assert st.chunks_ok == chk["chunks_ok"]
    assert st.samples_ok == chk["samples_ok"]
    assert st.last_seq == chk["last_seq"]


def test_no_estimate_spans_a_hole_and_estimates_resume(runs: dict[str, Run]) -> None:
    r = runs["set5_faults"]
    chk = expected("set5_faults")["checks"]["faults"]
    holes, segments = chk["holes"], chk["segments"]
    for m in r.rates:
        assert m.window_start_seq is not None
        assert not any(m.window_start_seq <= h <= m.seq for h in holes), m
        # the window lies inside one segment
        assert any(a <= m.window_start_seq <= m.seq <= b for a, b in segments), m
    for a, b in segments:  # every segment yields estimates, the first after a restart
        inside = [m for m in r.rates if a <= m.seq <= b]
        assert len(inside) == (b - a + 1) * 500 // 1000, (a, b, len(inside))
        assert inside[0].kalman_reset is True and inside[0].window_start_seq == a
        assert all(m.kalman_reset is False for m in inside[1:])


@pytest.mark.parametrize("name", NAMES)
def test_offline_estimate_equals_node(runs: dict[str, Run], name: str) -> None:
    """``gyro-ident estimate`` on the same samples gives the node's final estimate."""
    r = runs[name]
    tol = expected(name)["checks"]["offline_vs_node"]["rel_tol"]
    assert r.offline and r.rates
    node, off = r.rates[-1].model_dump(), r.offline[-1]
    assert abs(off["t"] - node["t"]) <= tol * abs(node["t"])
    for key in ("omega_z", "omega_z_raw", "omega_z_88", "omega_z_87", "omega_z_corrected",
                "a1", "a2", "omega_z_std"):
        assert abs(off[key] - node[key]) <= tol * abs(node[key]), (key, off[key], node[key])
    for key in ("psi1", "psi2", "sigma2_est"):
        assert abs(off[key] - node[key]) <= tol * max(abs(node[key]), 1e-3), key
    assert off["n_samples"] == node["n_samples"] and off["method"] == node["method"]


def test_default_dynamic_estimator_follows_the_step(runs: dict[str, Run]) -> None:
    """The default estimator (dynamic filter) on the noisy step W0 → W1 = W0/2 at τ = 3000:
    every chunk served, one estimate per 10 drive periods; from 0.6 sense time constants
    (2/c2 = 4000 τ) after its own start (the filter starts from a 100 % prior on ωz) to the
    step, and from 1.5 sense time constants after the step, within the tolerance of the
    quasi-static checks (5 × CRLB std of a 50-period window + 0.1 % method error), within
    1 % from 0.9 (2/c2) after the step; ≥ 97 % of
    all estimates within 3 published std of the truth stream (the std is honest during the
    transient too). Measured on this recording: within 1 % 0.8·(2/c2) after the step."""
    r, exp = runs[DEFAULT], expected("set5_step_noisy")
    assert not r.errors, r.errors
    assert len(r.rates) == r.n_est and all(m.method == "dynamic" for m in r.rates)
    tol0 = 5.0 * exp["checks"]["noise"]["crlb_rel_before"] + 1e-3
    tol1 = 5.0 * exp["checks"]["noise"]["crlb_rel_after"] + 1e-3
    w0, w1, t_step = exp["checks"]["step"]["before"], exp["checks"]["step"]["after"], 3000.0
    tc = 2.0 / 5e-4
    before = [m for m in r.rates if 0.6 * tc <= m.t <= t_step - 16.0]  # block half-width
    within_1pct = [m for m in r.rates if m.t >= t_step + 0.9 * tc]
    after = [m for m in r.rates if m.t >= t_step + 1.5 * tc]
    assert len(before) > 5 and len(after) > 200
    assert max(abs(m.omega_z / w0 - 1) for m in before) <= tol0
    assert max(abs(m.omega_z / w1 - 1) for m in within_1pct) <= 0.01
    assert max(abs(m.omega_z / w1 - 1) for m in after) <= tol1

    def truth(t: float) -> float:
        return w0 if t < t_step else w1
    inside = [abs(m.omega_z - truth(m.t)) <= 3.0 * m.omega_z_std for m in r.rates]
    assert sum(inside) / len(inside) >= 0.97


def test_recordings_regenerate_bit_for_bit() -> None:
    """``make_recordings.py --check`` rebuilds the fault recording byte for byte (same
    seeds, same library versions, same CPU: see tests/data/README.md)."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "data" / "make_recordings.py"), "--check",
         "--only", "set5_faults"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "set5_faults: mcap identical, expected.json identical" in proc.stdout


def test_recordings_are_small() -> None:
    total = sum(p.stat().st_size for p in DATA.glob("*.mcap"))
    assert 0 < total < 3_000_000


def _keyed_run(tmp: Path, resign: bool) -> tuple[list[RateMessage], dict[str, Any]]:
    """set5_const replayed (--max) into a ``gyro-estimator --keys`` that asks the replay
    for g1's params; with ``resign`` the replay signs with g1's key. The rate messages
    and the estimator's last node status."""
    from gyro_ident.protocol.auth import write_key

    keys = tmp / "keys"
    if not keys.exists():
        write_key(keys, GYRO)
    ep = f"tcp/127.0.0.1:{free_port()}"
    rates: list[RateMessage] = []
    node: dict[str, Any] = {}
    est = subprocess.Popen(
        [str(BIN / "gyro-estimator"), "--listen", ep, "--keys", str(keys), *QUASI,
         "--fold-check", "index", "--status-period", "0.3", "--node-name", "est-keyed"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    replay = None
    session = None
    try:
        session = session_when_listening(ep, est, TIMEOUT_S)
        subs = [session.declare_subscriber(rates_key(GYRO), lambda s: rates.extend(
                    rates_of(str(s.key_expr), s.payload.to_bytes()))),
                session.declare_subscriber("gyro/estimator/est-keyed/status", lambda s:
                                           node.update(json.loads(s.payload.to_bytes()))),
                session.declare_subscriber(f"gyro/{GYRO}/truth", lambda s: None)]
        replay = subprocess.Popen(
            [sys.executable, "-m", "gyro_ident.cli.main", "replay",
             str(DATA / "set5_const.mcap"), "--max", "--connect", ep, "--wait",
             str(TIMEOUT_S), "--linger", str(LINGER_S),
             *(["--keys", str(keys)] if resign else [])],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        n = expected("set5_const")["checks"]["estimates_published"]["value"]
        chunks = expected("set5_const")["generator"]["chunks"]
        if resign:
            wait_for(lambda: len(rates) >= n and bool(node), TIMEOUT_S)
        else:
            wait_for(lambda: node.get("faults", {}).get("unauthenticated", 0) >= chunks,
                     TIMEOUT_S)
        for sub in subs:
            sub.undeclare()
    finally:
        rc, err = _stop(replay)
        _stop(est)
        if session is not None:
            session.close()
    assert rc == 0, err
    return rates, node


def test_replay_keys_signs_a_recording_for_an_estimator_that_verifies(
        runs: dict[str, Run], tmp_path: Path) -> None:
    """An estimator with --keys refuses the recording's unsigned chunks (every one counted
    ``unauthenticated``); ``replay --keys`` signs them (and the params reply) anew, and the
    same estimator publishes the recording's expected estimates, equal to the unsigned
    pipeline's (the samples are unchanged)."""
    chunks = expected("set5_const")["generator"]["chunks"]
    refused_rates, refused = _keyed_run(tmp_path, resign=False)
    assert refused_rates == []
    assert refused["faults"]["unauthenticated"] == chunks, refused
    rates, node = _keyed_run(tmp_path, resign=True)
    n = expected("set5_const")["checks"]["estimates_published"]["value"]
    assert len(rates) == n
    assert node and node.get("faults", {}).get("unauthenticated", 0) == 0, node
    unsigned = runs["set5_const"].rates  # the same samples and model through --params
    assert [(m.seq, m.omega_z, m.omega_z_std) for m in rates] == [
        (m.seq, m.omega_z, m.omega_z_std) for m in unsigned]
