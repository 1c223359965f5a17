"""``gyro-ident record`` / ``replay``: real subprocesses, real Zenoh sessions on 127.0.0.1.

Ports come from the free-port helper. The MCAP files are read back with the
``mcap`` package's own readers and the raw frames are parsed here from the layout
documented in docs/recording.md (not with gyro_ident.offline.recording's decoder), so a wrong
writer and a matching wrong reader cannot cancel out.
"""

from __future__ import annotations

import json
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from gyro_ident.offline.recording import RawSample, RecordingWriter
from gyro_ident.protocol.messages import (
    EstimatorStatus,
    RateBatch,
    RateMessage,
    SimStatus,
    TruthMessage,
    to_json_bytes,
)
from gyro_ident.protocol.wire import encode_signals
from tests.router_process import free_port, has_match, holds, session_for, wait_for

ROOT = Path(__file__).resolve().parents[1]
LOOP = "tcp/127.0.0.1:{}"
JSON = "application/json"


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "gyro_ident.cli.main", *args]


@dataclass(frozen=True)
class Sent:
    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    kind: int = 0  # 0 put, 1 delete
    priority: int = 5
    express: bool = False


def parse_frame(data: bytes) -> dict[str, object]:
    """The raw frame of docs/recording.md, parsed independently of gyro_ident."""
    magic, version, kind, prio, flags, n_enc, n_ts, n_att = struct.unpack_from("<4sBBBBHHI",
                                                                               data)
    assert (magic, version) == (b"ZSMP", 1)
    pos = 16
    enc = data[pos:pos + n_enc].decode()
    pos += n_enc + n_ts
    att = data[pos:pos + n_att] if flags & 1 else None
    pos += n_att
    return {"encoding": enc, "attachment": att, "payload": data[pos:], "kind": kind,
            "priority": prio, "express": bool(flags & 4)}


def start_recorder(out: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(cli("record", str(out), "--listen", LOOP.format(port), *extra),
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert line.startswith("recording"), line + proc.stderr.read()
    return proc


def wait_matching(pub: zenoh.Publisher, timeout_s: float = 60.0) -> None:
    assert wait_for(lambda: has_match(pub), timeout_s, 0.01), "no matching subscriber"


class Publishers:
    """Reliable, BLOCK publishers of a test session; ``send`` remembers what went out."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.pubs: dict[tuple[str, int, bool], zenoh.Publisher] = {}
        self.sent: list[Sent] = []

    def send(self, msg: Sent) -> None:
        key = (msg.key, msg.priority, msg.express)
        if key not in self.pubs:
            prio = {4: zenoh.Priority.DATA_HIGH, 5: zenoh.Priority.DATA}[msg.priority]
            pub = self.session.declare_publisher(
                msg.key, congestion_control=zenoh.CongestionControl.BLOCK, priority=prio,
                express=msg.express, reliability=zenoh.Reliability.RELIABLE)
            wait_matching(pub)
            self.pubs[key] = pub
        pub = self.pubs[key]
        if msg.kind == 1:
            pub.delete(attachment=msg.attachment)
        else:
            pub.put(msg.payload, encoding=zenoh.Encoding(msg.encoding),
                    attachment=msg.attachment)
        self.sent.append(msg)


def signal_chunk(gyro: str, seq: int, n: int = 64, attach: bool = True) -> Sent:
    rng = np.random.default_rng(seq)
    payload, att = encode_signals(
        gyro_id=gyro, seq=seq, t0=seq * n * 0.01, dt=0.01, time_unit="tau",
        drive=rng.standard_normal(n), sense=rng.standard_normal(n), p=1.0,
        publish_time_unix_s=1.7e9 + seq if attach else None)
    return Sent(f"gyro/{gyro}/signals", payload, "zenoh/bytes", att)


def mixed_stream() -> list[Sent]:
    """Signals with and without attachments, every JSON message type, a delete, express."""
    out: list[Sent] = []
    for seq in range(120):
        out.append(signal_chunk("g1", seq, attach=seq % 3 != 0))
        out.append(Sent("gyro/g1/truth", to_json_bytes(TruthMessage(
            gyro_id="g1", seq=seq, t=seq * 0.64, time_unit="tau", dt=0.01, count=64,
            omega_z=8e-4, omega_z_mean=8e-4, sigma2=0.0, sigma2_mean=0.0)), JSON, None))
        if seq % 4 == 3:  # the estimator's batch of the chunk's estimates
            rows = [RateMessage(gyro_id="g1", seq=seq - k, t=(seq - k) * 0.64,
                                time_unit="tau", omega_z=8e-4 + (seq - k) * 1e-9,
                                omega_z_std=1e-6, a1=0.0025, a2=0.004, psi1=0.1, psi2=0.2,
                                method="88") for k in (1, 0)]
            out.append(Sent("gyro/g1/rates", to_json_bytes(RateBatch(gyro_id="g1",
                                                                     rates=rows)),
                            JSON + ";gyro-ident/rates", b"att-rates"))
            if seq % 8 == 7:  # and, as with --per-estimate-rate, the last row alone
                out.append(Sent("gyro/g1/rate", to_json_bytes(rows[-1]),
                                JSON + ";gyro-ident/rate", b"att-rate"))
        if seq % 40 == 0:
            out.append(Sent("gyro/g1/status", to_json_bytes(EstimatorStatus(
                gyro_id="g1", node="est", state="tracking", chunks_ok=seq)), JSON, None))
            out.append(Sent("gyro/sim/n1/status", to_json_bytes(SimStatus(
                node="n1", state="running", gyro_ids=["g1"], chunks_published=seq,
                samples_published=64 * seq, t_sim=seq * 0.64, time_unit="tau",
                wall_elapsed_s=0.1, realtime=False, realtime_factor=None, lag_s=None)),
                JSON, None))
            out.append(Sent("gyro/g1/misc", json.dumps({"note": seq}).encode(), JSON, None))
            out.append(Sent("gyro/g1/express", bytes([seq]) * 5, "application/octet-stream",
                            b"\x00\x01", priority=4, express=True))
    out.append(Sent("gyro/g1/misc", b"", "zenoh/bytes", b"bye", kind=1))
    out.append(Sent("gyro/g1/misc", b"{not json", JSON, None))
    out.append(Sent("gyro/g1/misc", b"[1, 2]", JSON, None))  # JSON, but not an object
    return out


def raw_messages(path: Path) -> list[tuple[str, Message, Channel]]:
    """Raw-channel messages in file order, via mcap's seeking reader (complete file)."""
    with path.open("rb") as fh:
        reader = make_reader(fh)
        return [(ch.metadata["zenoh_key"], msg, ch)
                for _, ch, msg in reader.iter_messages(log_time_order=False)
                if ch.message_encoding == "zenoh-sample/1"]


def as_sent(key: str, data: bytes) -> Sent:
    f = parse_frame(data)
    return Sent(key, f["payload"], f["encoding"], f["attachment"], f["kind"],  # type: ignore[arg-type]
                f["priority"], f["express"])  # type: ignore[arg-type]


def by_key(items: list[Sent]) -> dict[str, list[Sent]]:
    out: dict[str, list[Sent]] = {}
    for s in items:
        out.setdefault(s.key, []).append(s)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Sent], str]:
    """A real recorder subprocess records the mixed stream of an in-test publisher."""
    out = tmp_path_factory.mktemp("rec") / "mixed.mcap"
    stream = mixed_stream()
    port = free_port()
    proc = start_recorder(out, port, "--count", str(len(stream)))
    with session_for("--connect", LOOP.format(port)) as session:
        params = b'{"gyro_id": "g1", "note": "params of g1"}'
        queryable = session.declare_queryable(
            "gyro/g1/params", lambda q: q.reply("gyro/g1/params", params, encoding=JSON))
        pubs = Publishers(session)
        for msg in stream:
            pubs.send(msg)
        _, err = proc.communicate(timeout=60)
        queryable.undeclare()
    assert proc.returncode == 0, err
    return out, pubs.sent, err


def test_record_is_bit_exact_per_key(recorded: tuple[Path, list[Sent], str]) -> None:
    path, sent, stderr = recorded
    got = [as_sent(key, msg.data) for key, msg, _ in raw_messages(path)]
    assert len(got) == len(sent)
    # ordering is guaranteed per key (and priority), not across priorities
    assert by_key(got) == by_key(sent)
    last = stderr.strip().splitlines()[-1]
    assert last.startswith(f"recorded {len(sent)} of {len(sent)} received messages to ")
    assert last.endswith(f"stopped by --count {len(sent)}")
    for key, n in ((k, len(v)) for k, v in by_key(sent).items()):
        assert any(line.split() == [key, str(n)] for line in stderr.splitlines()), key


def test_record_metadata_and_times(recorded: tuple[Path, list[Sent], str]) -> None:
    path, sent, _ = recorded
    with path.open("rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = reader.get_summary()
    from gyro_ident import __version__

    assert meta["gyro-ident"]["software_version"] == __version__
    assert meta["gyro-ident"]["key_expr"] == "gyro/**"
    assert json.loads(meta["params gyro/g1/params"]["payload"]) == {
        "gyro_id": "g1", "note": "params of g1"}
    assert meta["recording-stats"]["written"] == str(len(sent))
    assert summary is not None and summary.statistics is not None
    msgs = raw_messages(path)
    seqs: dict[str, list[int]] = {}
    for key, msg, _ in msgs:
        seqs.setdefault(key, []).append(msg.sequence)
        assert abs(msg.log_time - time.time_ns()) < 600e9  # receive time, ns since epoch
    assert all(v == list(range(len(v))) for v in seqs.values())


def test_json_channels_validate_against_their_schemas(
        recorded: tuple[Path, list[Sent], str]) -> None:
    path, sent, _ = recorded
    with path.open("rb") as fh:
        items = list(make_reader(fh).iter_messages(log_time_order=False))
    json_items = [(s, c, m) for s, c, m in items if c.message_encoding == "json"]
    expected = [m for m in sent if m.kind == 0 and m.encoding.startswith(JSON)
                and m.payload not in (b"{not json", b"[1, 2]")]
    assert sorted((c.topic, m.data) for _, c, m in json_items) == sorted(
        (m.key, m.payload) for m in expected)
    names = {}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    for schema, channel, msg in json_items:
        assert schema is not None and schema.encoding == "jsonschema"
        if schema.id not in validators:
            doc = json.loads(schema.data)
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[schema.id] = cls(doc)
        validators[schema.id].validate(json.loads(msg.data))
        names[channel.topic] = schema.name
    assert names["gyro/g1/rates"].endswith("RateBatch")
    assert names["gyro/g1/rate"].endswith("RateMessage")
    assert names["gyro/g1/truth"].endswith("TruthMessage")
    assert names["gyro/g1/status"].endswith("EstimatorStatus")
    assert names["gyro/sim/n1/status"].endswith("SimStatus")
    assert names["gyro/g1/misc"] == "permissive"
    # the typed schemas are the published ones, and they do reject a bad message
    rate_schema = next(json.loads(s.data) for s, c, _ in json_items
                       if s is not None and c.topic == "gyro/g1/rate")
    assert rate_schema == json.loads((ROOT / "docs/schemas/rate.json").read_text())
    bad = json.loads(sent[[m.key for m in sent].index("gyro/g1/rate")].payload)
    del bad["omega_z"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, rate_schema)
    batch_schema = next(json.loads(s.data) for s, c, _ in json_items
                        if s is not None and c.topic == "gyro/g1/rates")
    assert batch_schema == json.loads((ROOT / "docs/schemas/rate_batch.json").read_text())
    batch = json.loads(sent[[m.key for m in sent].index("gyro/g1/rates")].payload)
    del batch["rates"][1]["omega_z"]  # a row without its required rate
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(batch, batch_schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**batch, "rates": []}, batch_schema)  # an empty batch


def stream_read(path: Path) -> tuple[list[Sent], bool]:
    """Raw messages of a possibly truncated file with mcap's StreamReader (CRCs checked):
    everything before the first error, and whether the footer was reached."""
    got: list[Sent] = []
    channels: dict[int, Channel] = {}
    complete = False
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels[rec.channel_id]
                    if ch.message_encoding == "zenoh-sample/1":
                        got.append(as_sent(ch.metadata["zenoh_key"], rec.data))
            complete = True
        except Exception:  # truncated tail: mcap raises whatever it trips over
            pass
    return got, complete


def standard_read(path: Path) -> tuple[list[Sent], list[Sent]]:
    """Raw messages as the standard mcap readers see them: the seeking reader (needs the
    summary and footer) and the non-seeking one."""
    out = []
    for seeking in (True, False):
        with path.open("rb") as fh:
            reader = make_reader(fh) if seeking else NonSeekingReader(fh, validate_crcs=True)
            out.append([as_sent(ch.metadata["zenoh_key"], msg.data)
                        for _, ch, msg in reader.iter_messages()
                        if ch.message_encoding == "zenoh-sample/1"])
    return out[0], out[1]


def test_sigkill_leaves_a_readable_file(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "killed.mcap"
    port = free_port()
    proc = start_recorder(out, port, "--flush-interval", "0.2", "--params-timeout", "0")
    try:
        with session_for("--connect", LOOP.format(port)) as session:
            pubs = Publishers(session)
            for seq in range(300):
                pubs.send(signal_chunk("g3", seq))
            # every sample in closed chunks on disk (the flush interval is 0.2 s; the file
            # is created at the first message)
            assert wait_for(lambda: out.exists() and stream_read(out)[0] == pubs.sent,
                            60.0, 0.1)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
    finally:
        proc.kill()
    got, complete = stream_read(out)
    assert not complete  # no footer: the recorder really died mid-file
    assert got == pubs.sent
    # replay refuses the truncated file unless asked, then replays every complete chunk
    from gyro_ident.cli.main import main

    assert main(["replay", str(out), "--max"]) == 2
    assert "--allow-truncated" in capsys.readouterr().err
    # cut a copy inside a chunk: the complete chunks before it survive
    data = out.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    prefix, _ = stream_read(cut)
    assert 0 < len(prefix) < len(got) and prefix == got[: len(prefix)]
    from gyro_ident.offline.recording import scan_recording

    assert scan_recording(cut, allow_truncated=True).n_raw == len(prefix)
    # record --repair: a new, valid file every standard reader accepts; never overwrites
    assert main(["record", "--repair", str(out)]) == 0
    fixed = tmp_path / "killed.repaired.mcap"
    assert standard_read(fixed) == (got, got)
    assert main(["record", "--repair", str(out)]) == 2  # the output exists
    assert main(["record", "--repair", str(cut), "--output", str(tmp_path / "c.mcap")]) == 0
    assert standard_read(tmp_path / "c.mcap") == (prefix, prefix)


@pytest.mark.parametrize("bad", [
    ["--chunk-size", "0"], ["--queue-size", "0"], ["--queue-size", "-3"],
    ["--flush-interval", "nan"], ["--params-timeout", "nan"], ["--duration", "nan"],
    ["--count", "0"], ["--node-name", "a/b"], ["--output", "x.mcap"],
    ["--first-message-timeout", "nan"], ["--first-message-timeout", "-1"],
])
def test_bad_record_options_never_touch_the_recording(tmp_path: Path, bad: list[str]) -> None:
    precious = tmp_path / "good.mcap"
    precious.write_bytes(b"an existing recording")
    res = subprocess.run(cli("record", str(precious), "--connect", LOOP.format(free_port()),
                             *bad), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert bad[0] in res.stderr
    assert precious.read_bytes() == b"an existing recording"


def test_under_load_nothing_is_lost(tmp_path: Path) -> None:
    """20,000 chunks as fast as possible through a 64-sample FIFO: back-pressure, no drop."""
    n = 20_000
    out = tmp_path / "load.mcap"
    port = free_port()
    proc = start_recorder(out, port, "--count", str(n), "--queue-size", "64",
                          "--params-timeout", "0")
    with session_for("--connect", LOOP.format(port)) as session:
        pub = session.declare_publisher("gyro/g4/signals",
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        wait_matching(pub)
        body = bytes(range(256)) * 2
        for i in range(n):
            pub.put(struct.pack("<Q", i) + body, attachment=struct.pack("<I", i))
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    msgs = raw_messages(out)
    assert len(msgs) == n
    idx = [struct.unpack_from("<Q", parse_frame(m.data)["payload"])[0]  # type: ignore[arg-type]
           for _, m, _ in msgs]
    assert idx == list(range(n))
    assert f"recorded {n} of {n} received" in err


def test_sigterm_under_back_pressure_loses_nothing_received(tmp_path: Path) -> None:
    """Stop while the subscriber callback is blocked on a full FIFO: no deadlock, and
    every received sample is written (an exact prefix of what was published)."""
    out = tmp_path / "term_load.mcap"
    port = free_port()
    proc = start_recorder(out, port, "--queue-size", "8", "--params-timeout", "0")
    with session_for("--connect", LOOP.format(port)) as session:
        pub = session.declare_publisher("gyro/g6/signals",
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        wait_matching(pub)

        stopped = threading.Event()

        published = [0]

        def flood() -> None:
            for i in range(200_000):
                if stopped.is_set():
                    return
                pub.put(struct.pack("<Q", i) + bytes(200))
                published[0] = i + 1

        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        # far more than the 8-sample FIFO holds: the callback is blocked on it by now,
        # once the first sample has reached the recorder (it creates the file then: 500
        # puts alone can sit in the transport's buffers before the first arrives)
        assert wait_for(lambda: published[0] >= 500 and out.exists(), 60.0), published
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        stopped.set()
        thread.join(timeout=60)
    assert proc.returncode == 0, err
    msgs = raw_messages(out)
    idx = [struct.unpack_from("<Q", parse_frame(m.data)["payload"])[0]  # type: ignore[arg-type]
           for _, m, _ in msgs]
    assert 0 < len(idx) < 200_000
    assert idx == list(range(len(idx)))
    assert f"recorded {len(idx)} of {len(idx)} received" in err
    assert stream_read(out)[1]  # a clean stop: complete file with footer


@pytest.fixture
def subscriber() -> Iterator[tuple[list[tuple[Sent, float]], int]]:
    """An in-test subscriber on gyro/** listening on a free port; collects (sample, t)."""
    port = free_port()
    got: list[tuple[Sent, float]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        att = s.attachment
        item = Sent(str(s.key_expr), s.payload.to_bytes(), str(s.encoding),
                    att.to_bytes() if att is not None else None,
                    1 if s.kind == zenoh.SampleKind.DELETE else 0,
                    5 if s.priority == zenoh.Priority.DATA else 4, bool(s.express))
        with lock:
            got.append((item, time.perf_counter()))

    with session_for("--listen", LOOP.format(port)) as session:
        sub = session.declare_subscriber("gyro/**", on_sample)
        yield got, port
        sub.undeclare()


def replay(path: Path, port: int, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli("replay", str(path), "--connect", LOOP.format(port), *extra),
                          cwd=ROOT, capture_output=True, text=True, timeout=60)


def replayed(res: subprocess.CompletedProcess[str]) -> int:
    """Samples the replay says it published (its summary line on stderr)."""
    found = re.search(r"^replay (?:done|interrupted): (\d+) samples", res.stderr, re.M)
    assert found, res.stderr
    return int(found.group(1))


def settle(got: list[tuple[Sent, float]], res: subprocess.CompletedProcess[str],
           n: int) -> list[Sent]:
    """The samples received, once the replay (exited) reports exactly ``n`` published
    and ``n`` have arrived (a count: no quiet window to wait out)."""
    assert res.returncode == 0, res.stderr
    assert replayed(res) == n
    assert wait_for(lambda: len(got) >= n, 60.0, 0.01), (len(got), n)
    return [s for s, _ in got]


def test_replay_max_is_identical_to_the_live_stream(
        recorded: tuple[Path, list[Sent], str],
        subscriber: tuple[list[tuple[Sent, float]], int]) -> None:
    path, sent, _ = recorded
    got_t, port = subscriber
    res = replay(path, port, "--max")
    got = settle(got_t, res, len(sent))
    assert by_key(got) == by_key(sent)
    live_order = [as_sent(k, m.data) for k, m, _ in raw_messages(path)]
    same_prio = [s for s in got if s.priority == 5]
    assert same_prio == [s for s in live_order if s.priority == 5]  # file order kept


def start_replay(path: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    """A replay subprocess into the loopback ``port`` (stderr piped)."""
    return subprocess.Popen(cli("replay", str(path), *extra, "--connect", LOOP.format(port)),
                            cwd=ROOT, stderr=subprocess.PIPE, text=True)


def sigterm(proc: subprocess.Popen[str]) -> str:
    """SIGTERM ``proc``; its stderr once it exited (within the minute), exit code 0."""
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    return err


def test_replay_serves_recorded_params_and_stops_on_sigterm(
        recorded: tuple[Path, list[Sent], str]) -> None:
    path, _, _ = recorded
    port = free_port()
    first = threading.Event()
    with session_for("--listen", LOOP.format(port)) as session:
        sub = session.declare_subscriber("gyro/g8/**", lambda _s: first.set())
        proc = start_replay(path, port, "--max", "--linger", "3600",
                            "--remap", "gyro/g1=gyro/g8")
        try:
            assert first.wait(30), "replay never published"
            replies = [r.ok for r in session.get("gyro/g8/params", timeout=30)
                       if r.ok is not None]
            assert [(str(r.key_expr), r.payload.to_bytes()) for r in replies] == [
                ("gyro/g8/params", b'{"gyro_id": "g1", "note": "params of g1"}')]
        finally:
            # the linger is an hour: an exit within the minute means SIGTERM cut it short
            err = sigterm(proc)
        sub.undeclare()
    # "done" when SIGTERM came during the linger, "interrupted" if the file was still going
    assert re.search(r"^replay (?:done|interrupted): ", err, re.M), err


def _stalled_subscriber_receives(tmp_path: Path, linger: str) -> tuple[int, int, str]:
    """(samples sent, received, replay's stderr): a --max replay into a subscriber whose
    callback holds Zenoh's receive path for 8 s on the first sample (a stalled node)."""
    path = tmp_path / "burst.mcap"
    n = len(synthetic(path, ["gyro/g6/signals"], 3000, 0.001))
    port = free_port()
    count = [0]
    lock = threading.Lock()
    held = threading.Event()

    def on_sample(_s: zenoh.Sample) -> None:
        if not held.is_set():
            held.set()
            threading.Event().wait(8.0)  # the stall: the receive thread is held
        with lock:
            count[0] += 1

    with session_for("--listen", LOOP.format(port)) as session:
        sub = session.declare_subscriber("gyro/g6/signals", on_sample)
        proc = start_replay(path, port, "--max", "--linger", linger)
        try:
            wait_for(lambda: count[0] >= n, 60.0, 0.01)
        finally:
            err = sigterm(proc)
        sub.undeclare()
    return n, count[0], err


def test_replay_lingers_until_a_stalled_subscriber_has_every_sample(tmp_path: Path) -> None:
    """While it lingers the replay's session stays open, so samples queued for a slow
    subscriber still arrive (a replay that closes at once leaves them in its queues)."""
    n, got, err = _stalled_subscriber_receives(tmp_path, "600")
    assert got == n
    assert "replay done:" in err


def test_replay_warns_when_its_subscribers_go_away(tmp_path: Path) -> None:
    """A subscriber gone while the replay runs (exited, or its link closed under a stall)
    may have missed samples: the replay says so for that key, and only for it."""
    path = tmp_path / "two.mcap"
    synthetic(path, ["gyro/g6/signals", "gyro/g6/truth"], 50, 0.001)
    port = free_port()
    first = threading.Event()
    with session_for("--listen", LOOP.format(port)) as session:
        stays = session.declare_subscriber("gyro/g6/truth", lambda _s: None)
        with session_for("--connect", LOOP.format(port)) as other:
            goes = other.declare_subscriber("gyro/g6/signals", lambda _s: first.set())
            # lingering 10 s, well past the news of the subscriber leaving
            proc = start_replay(path, port, "--max", "--linger", "10")
            try:
                assert first.wait(60), "replay never published"
                goes.undeclare()
            except BaseException:
                proc.kill()
                raise
        try:
            _, err = proc.communicate(timeout=120)
        finally:
            proc.kill()
        stays.undeclare()
    assert proc.returncode == 0, err
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert warnings == ["gyro-ident replay: warning: every subscriber of gyro/g6/signals "
                        "went away during the replay (exited, or its link closed): it may "
                        "have missed samples"], err


def synthetic(path: Path, keys: list[str], n: int, dt_s: float,
              compression: str = "zstd", times_s: list[float] | None = None
              ) -> list[RawSample]:
    """A recording written directly with known receive times (n samples per key, every
    ``dt_s``, or at ``times_s``)."""
    samples = []
    at = times_s if times_s is not None else [i * dt_s for i in range(n)]
    with path.open("wb") as fh:
        w = RecordingWriter(fh, compression=compression)
        w.start({"software": "test"})
        t0 = 1_700_000_000_000_000_000
        for i, t in enumerate(at):
            for key in keys:
                s = RawSample(key=key, payload=struct.pack("<I", i) + key.encode(),
                              encoding="zenoh/bytes", attachment=struct.pack("<I", i))
                w.write(s, t0 + int(t * 1e9))
                samples.append(s)
        w.finish()
    return samples


def test_replay_speed_scales_the_recorded_timing(
        tmp_path: Path, subscriber: tuple[list[tuple[Sent, float]], int]) -> None:
    """Recorded at 0 s, 200 s and 36000 s, replayed with --speed 100: the second sample
    (due 2 s after the first) arrives within a minute, which an unscaled replay (200 s)
    cannot do, and the third (due after 360 s) is still held back when SIGTERM stops the
    replay, which a burst cannot do: an order and a count, no stopwatch."""
    path = tmp_path / "paced.mcap"
    synthetic(path, ["gyro/g5/signals"], 3, 0.0, times_s=[0.0, 200.0, 36000.0])
    got_t, port = subscriber
    proc = subprocess.Popen(cli("replay", str(path), "--speed", "100", "--connect",
                                LOOP.format(port)), cwd=ROOT, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert wait_for(lambda: len(got_t) >= 2, 60.0, 0.01), len(got_t)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert re.search(r"^replay interrupted: 2 samples", err, re.M), err
    got = [s for s, _ in got_t]
    assert [struct.unpack_from("<I", s.payload)[0] for s in got] == [0, 1]


def test_replay_remap_and_key_filter(
        tmp_path: Path, subscriber: tuple[list[tuple[Sent, float]], int]) -> None:
    path = tmp_path / "keys.mcap"
    keys = ["gyro/g1/signals", "gyro/g1/truth", "gyro/g10/signals", "gyro/g2/signals"]
    samples = synthetic(path, keys, 5, 0.001)
    got_t, port = subscriber
    res = replay(path, port, "--max", "--remap", "gyro/g1=gyro/g7",
                 "--key", "gyro/g1/**", "--key", "gyro/g10/*")
    got = settle(got_t, res, 15)
    rename = {"gyro/g1/signals": "gyro/g7/signals", "gyro/g1/truth": "gyro/g7/truth",
              "gyro/g10/signals": "gyro/g10/signals"}
    want = [(rename[s.key], s.payload, s.attachment) for s in samples if s.key in rename]
    assert [(s.key, s.payload, s.attachment) for s in got] == want


def test_bad_files_and_options_exit_2(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file at all")
    good = tmp_path / "good.mcap"
    synthetic(good, ["gyro/g1/signals"], 50, 0.001, compression="none")
    corrupt = tmp_path / "corrupt.mcap"
    data = bytearray(good.read_bytes())
    pos = data.index(struct.pack("<I", 25) + b"gyro/g1/signals")
    data[pos] ^= 0xFF  # one payload bit inside the chunk: its CRC no longer matches
    corrupt.write_bytes(bytes(data))
    # a real subprocess (exit status of the command) ...
    proc = subprocess.Popen(cli("replay", str(tmp_path / "nope.mcap")), cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    # ... and the same dispatcher in-process for the rest (all fail before any Zenoh I/O)
    from gyro_ident.cli.main import main

    expect = {"garbage": (["replay", str(garbage)], "not an MCAP file"),
              "corrupt": (["replay", str(corrupt), "--max"], "corrupt"),
              "remap": (["replay", str(good), "--remap", "nonsense"], "OLD=NEW"),
              "speed": (["replay", str(good), "--speed", "0"], "--speed"),
              "linger": (["replay", str(good), "--linger", "nan"], "--linger"),
              "keys": (["replay", str(good), "--keys", str(tmp_path / "nokeys")], "--keys"),
              "key": (["replay", str(good), "--key", "gyro//x"], "--key"),
              "record-dir": (["record", str(tmp_path / "no" / "dir.mcap")], "no such directory"),
              "record-key": (["record", str(tmp_path / "r.mcap"), "--key", "a//b"], "--key"),
              "record-count": (["record", str(tmp_path / "r.mcap"), "--count", "0"], "--count")}
    for name, (args, words) in expect.items():
        assert main(args) == 2, name
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err, (name, err)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "does not exist" in err, err


def test_duration_counts_from_the_first_message(tmp_path: Path) -> None:
    """Nodes still starting: the first message comes when the recorder has been
    subscribed for longer than --duration. The recorder keeps waiting, creates the file at
    the first message and keeps the messages received within --duration of it (receive
    times, the file's log_time); the last line says so."""
    duration = 1.5
    path = tmp_path / "late.mcap"
    port = free_port()
    proc = start_recorder(path, port, "--duration", str(duration), "--params-timeout", "0",
                          "--flush-interval", "0.2")
    subscribed = time.monotonic()  # the recorder printed its first line after subscribing
    sent = [0]
    try:
        with session_for("--connect", LOOP.format(port)) as session:
            pub = session.declare_publisher("gyro/g2/signals",
                                            congestion_control=zenoh.CongestionControl.BLOCK,
                                            reliability=zenoh.Reliability.RELIABLE)
            wait_matching(pub)
            # more than --duration without a message: the recorder keeps running and has
            # no file yet (created at the first message), at every poll
            assert holds(lambda: proc.poll() is None and not path.exists(),
                         max(0.0, subscribed + duration + 1.0 - time.monotonic())), (
                "stopped --duration after subscribing, or wrote a file before a message")
            def put_until_the_recorder_stops() -> bool:
                pub.put(struct.pack("<Q", sent[0]))
                sent[0] += 1
                return proc.poll() is not None
            # one message per poll, every 10 ms, until --duration stops the recorder
            assert wait_for(put_until_the_recorder_stops, 120, 0.01), "recorder ran on"
            _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    msgs = raw_messages(path)
    idx = [struct.unpack_from("<Q", parse_frame(m.data)["payload"])[0]  # type: ignore[arg-type]
           for _, m, _ in msgs]
    assert idx == list(range(len(idx)))  # from the first message published on, none lost
    assert 1 < len(idx) < sent[0]  # the window closed while messages kept coming
    log = [m.log_time for _, m, _ in msgs]
    span_ns = max(log) - min(log)
    assert span_ns <= duration * 1e9  # every receive time within the window of the first
    last = err.strip().splitlines()[-1]
    found = re.fullmatch(
        r"recorded (\d+) of (\d+) received messages to (\S+), spanning ([\d.]+) s from "
        r"the first message \(received ([\d.]+) s after subscribing\) to the last; "
        r"stopped by --duration 1.5 s from the first message"
        r"(?:; (\d+) received after the --duration window not written)?", last)
    assert found, last
    written, received = int(found.group(1)), int(found.group(2))
    assert written == len(idx) and found.group(3) == str(path)
    assert found.group(4) == f"{span_ns * 1e-9:.3f}"
    assert received - written == int(found.group(6) or 0)
    assert err.splitlines()[0].startswith("first message ")  # announced when it came
    with path.open("rb") as fh:  # a clean stop: footer and summary present
        assert make_reader(fh).get_summary() is not None
    assert stream_read(path)[1]


def test_no_first_message_is_one_line_and_exit_1(tmp_path: Path) -> None:
    """Nothing published: after --first-message-timeout the recorder says so in one
    line, exits 1 and leaves an existing file as it was; a signal before the first
    message says that instead."""
    precious = tmp_path / "run.mcap"
    precious.write_bytes(b"an existing recording")
    proc = start_recorder(precious, free_port(), "--duration", "20",
                          "--first-message-timeout", "2", "--params-timeout", "0",
                          "--overwrite")  # allowed to replace it, but nothing arrives
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "no message on gyro/** within 2 s" in err and "--first-message-timeout" in err
    assert "nothing recorded" in err
    assert precious.read_bytes() == b"an existing recording"

    fresh = tmp_path / "never.mcap"
    proc = start_recorder(fresh, free_port(), "--first-message-timeout", "0",
                          "--params-timeout", "0")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert err.strip().splitlines() == [
        f"gyro-ident record: stopped before the first message on gyro/**: nothing "
        f"recorded, {fresh} not written"]
    assert not fresh.exists()


@pytest.mark.parametrize(("opts", "bound"), [
    (["--duration", "20"], 60.0),  # docs/recording.md: 60 s with --duration
    ([], None),  # records until stopped: waits without limit
    (["--count", "5"], None),
    (["--duration", "20", "--first-message-timeout", "0"], None),
    (["--first-message-timeout", "7.5"], 7.5),
])
def test_first_message_timeout_defaults(opts: list[str], bound: float | None) -> None:
    from gyro_ident.cli.main import build_parser
    from gyro_ident.cli.record import first_message_timeout

    assert first_message_timeout(build_parser().parse_args(["record", "x.mcap", *opts])) == bound


def test_a_recording_cut_inside_its_header_is_named_so(tmp_path: Path) -> None:
    from mcap.writer import MCAP0_MAGIC

    from gyro_ident.offline.recording import RecordingError, scan_recording

    for n_after, words in ((0, "ends before its header"), (12, "ends before its header")):
        cut = tmp_path / f"cut{n_after}.mcap"
        cut.write_bytes(MCAP0_MAGIC + b"\x01" * n_after)
        with pytest.raises(RecordingError, match=words):
            scan_recording(cut)
    for junk in (b"", b"\x89MC", b"hello, not a recording at all"):
        bad = tmp_path / "junk.mcap"
        bad.write_bytes(junk)
        with pytest.raises(RecordingError, match="not an MCAP file"):
            scan_recording(bad)
