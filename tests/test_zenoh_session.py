"""Shared Zenoh session options and the automatic loopback rendezvous scheme.

Real Zenoh sessions on 127.0.0.1 only; each test takes a free port (bound to port 0 and
released) so tests never touch the default 7447 or each other.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from gyro_ident.errors import UsageError
from gyro_ident.nodes.session import (
    EPHEMERAL_LOOPBACK,
    RX_MAX_MESSAGE_BYTES,
    add_zenoh_args,
    config_from_args,
)
from gyro_ident.protocol.wire import MAX_CHUNK_SAMPLES, MAX_PAYLOAD_BYTES, encode_signals
from tests.router_process import free_port, is_listening, wait_for

BIN = Path(sys.executable).parent


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return parser.parse_args(list(argv))


def get(conf: zenoh.Config, key: str) -> object:
    return json.loads(conf.get_json(key))



# ------------------------------------------------------------------ configuration

def test_default_is_loopback_rendezvous_without_multicast() -> None:
    args = parse("--rendezvous", "tcp/127.0.0.1:17001")
    first = config_from_args(args, take_rendezvous=True)
    assert get(first, "mode") == "peer"
    assert get(first, "listen/endpoints") == ["tcp/127.0.0.1:17001"]
    assert get(first, "connect/endpoints") == []
    assert get(first, "scouting/multicast/enabled") is False
    fallback = config_from_args(args, take_rendezvous=False)
    assert get(fallback, "listen/endpoints") == [EPHEMERAL_LOOPBACK]
    assert get(fallback, "connect/endpoints") == ["tcp/127.0.0.1:17001"]
    assert get(fallback, "scouting/multicast/enabled") is False


def test_default_rendezvous_is_7447_on_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GYRO_IDENT_RENDEZVOUS", raising=False)
    assert parse().rendezvous == "tcp/127.0.0.1:7447"
    monkeypatch.setenv("GYRO_IDENT_RENDEZVOUS", "tcp/127.0.0.1:17002")
    assert parse().rendezvous == "tcp/127.0.0.1:17002"


def test_modes_and_explicit_endpoints() -> None:
    rdv = "tcp/127.0.0.1:17003"
    client = config_from_args(parse("--mode", "client", "--rendezvous", rdv))
    assert get(client, "mode") == "client" and get(client, "connect/endpoints") == [rdv]
    router = config_from_args(parse("--mode", "router", "--rendezvous", rdv))
    assert get(router, "listen/endpoints") == [rdv]
    explicit = config_from_args(parse("--connect", "tcp/127.0.0.1:1", "--connect",
                                      "tcp/127.0.0.1:2"))
    assert get(explicit, "connect/endpoints") == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert get(explicit, "listen/endpoints") == [EPHEMERAL_LOOPBACK]  # not tcp/[::]:0
    multicast = config_from_args(parse("--listen", "tcp/127.0.0.1:0", "--multicast-scouting"))
    assert get(multicast, "scouting/multicast/enabled") is True


def test_config_file_is_applied_then_overridden(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:17004"] },'
                 ' scouting: { multicast: { enabled: true } } }')
    conf = config_from_args(parse("--zenoh-config", str(f), "--mode", "peer"))
    assert get(conf, "mode") == "peer"  # the option overrides the file
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:17004"]
    assert get(conf, "scouting/multicast/enabled") is True  # the file's explicit choice
    conf = config_from_args(parse("--zenoh-config", str(f)))
    assert get(conf, "mode") == "client"  # without --mode the file's mode stands
    f.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:17004"] } }')
    conf = config_from_args(parse("--zenoh-config", str(f)))
    assert get(conf, "scouting/multicast/enabled") is False


WAIT = "transport/link/tx/queue/congestion_control/block/wait_before_close"
ROOT = Path(__file__).resolve().parents[1]


def test_block_senders_wait_30_s_before_closing_a_link_as_in_every_deploy_config(
        tmp_path: Path) -> None:
    """A stalled receiver must not make a BLOCK sender close its link within Zenoh's 5 s
    (a replay would lose what it had queued); a config file's own value is kept."""
    assert get(zenoh.Config(), WAIT) == 5_000_000  # Zenoh's default, which is raised
    assert get(config_from_args(parse()), WAIT) == 30_000_000
    deployed = {get(zenoh.Config.from_file(str(f)), WAIT)
                for f in sorted((ROOT / "deploy").glob("*.json5"))}
    assert deployed == {30_000_000}
    f = tmp_path / "z.json5"
    f.write_text("{ transport: { link: { tx: { queue: { congestion_control: "
                 "{ block: { wait_before_close: 7000000 } } } } } } }")
    assert get(config_from_args(parse("--zenoh-config", str(f))), WAIT) == 7_000_000


RX_MAX = "transport/link/rx/max_message_size"


def test_a_session_reassembles_no_message_above_the_largest_valid_chunk(
        tmp_path: Path) -> None:
    """Zenoh's 1 GiB receive bound is lowered to RX_MAX_MESSAGE_BYTES (a config file's
    own value is kept); over real loopback sessions the largest valid signed chunk
    arrives, a message above the bound is dropped, and the link stays up for the next."""
    assert get(zenoh.Config(), RX_MAX) == 1 << 30
    assert get(config_from_args(parse()), RX_MAX) == RX_MAX_MESSAGE_BYTES
    f = tmp_path / "z.json5"
    f.write_text("{ transport: { link: { rx: { max_message_size: 2000000000 } } } }")
    assert get(config_from_args(parse("--zenoh-config", str(f))), RX_MAX) == 2_000_000_000
    n = MAX_CHUNK_SAMPLES
    largest, _ = encode_signals(gyro_id="g1", seq=0, t0=0.0, dt=1e-3, time_unit="s", p=1.0,
                                drive=np.ones(n),
                                sense=np.ones(n), dtype="float64", key=os.urandom(32))
    assert len(largest) <= MAX_PAYLOAD_BYTES < RX_MAX_MESSAGE_BYTES
    ep = f"tcp/127.0.0.1:{free_port()}"
    rx = zenoh.open(config_from_args(parse("--listen", ep)))
    tx = zenoh.open(config_from_args(parse("--connect", ep)))
    got: list[tuple[str, int]] = []
    try:
        sub = rx.declare_subscriber("t/**", lambda s: got.append((str(s.key_expr),
                                                                  len(s.payload))))
        assert wait_for(lambda: (tx.put("t/hello", b"x"), bool(got))[1], 60)
        tx.put("t/largest", largest, congestion_control=zenoh.CongestionControl.BLOCK)
        tx.put("t/above", b"\0" * (RX_MAX_MESSAGE_BYTES + 1),
               congestion_control=zenoh.CongestionControl.BLOCK)
        tx.put("t/after", b"y", congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for(lambda: ("t/after", 1) in got, 60), got
        assert ("t/largest", len(largest)) in got
        assert all(key != "t/above" for key, _ in got)
        sub.undeclare()
    finally:
        tx.close()
        rx.close()


def test_peer_or_router_with_a_config_without_listen_stays_on_loopback(
        tmp_path: Path) -> None:
    f = tmp_path / "client.json5"  # a client config used with --mode peer (issue 13)
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:17004"] } }')
    peer = config_from_args(parse("--zenoh-config", str(f), "--mode", "peer"))
    assert get(peer, "listen/endpoints") == [EPHEMERAL_LOOPBACK]  # not tcp/[::]:0
    rdv = "tcp/127.0.0.1:17005"
    router = config_from_args(parse("--zenoh-config", str(f), "--mode", "router",
                                    "--rendezvous", rdv))
    assert get(router, "listen/endpoints") == [rdv]  # not tcp/[::]:7447
    client = config_from_args(parse("--zenoh-config", str(f)))
    assert not isinstance(get(client, "listen/endpoints"), list)  # a client: untouched
    f.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:17006"] } }')  # the file decides
    own = config_from_args(parse("--zenoh-config", str(f), "--mode", "peer"))
    assert get(own, "listen/endpoints") == ["tcp/127.0.0.1:17006"]


@pytest.mark.parametrize("argv", [
    ("--connect", "127.0.0.1:7447"), ("--listen", "nonsense"), ("--rendezvous", "x"),
    ("--zenoh-config", "/nonexistent/z.json5"),
])
def test_bad_options_are_usage_errors(argv: tuple[str, ...]) -> None:
    with pytest.raises(UsageError):
        config_from_args(parse(*argv))


def test_invalid_config_file_is_usage_error(tmp_path: Path) -> None:
    f = tmp_path / "bad.json5"
    f.write_text('{ bogus_key: 1 }')
    with pytest.raises(UsageError, match="bogus_key"):
        config_from_args(parse("--zenoh-config", str(f)))


# ------------------------------------------------------------------ in-process sessions

def _links_loopback(session: zenoh.Session) -> bool:
    links = session.info.links()
    return bool(links) and all("127.0.0.1" in ln.src and "127.0.0.1" in ln.dst
                               for ln in links)


def test_rendezvous_fallback_and_mesh_outlives_holder(
        zenoh_session: Callable[..., zenoh.Session]) -> None:
    opts = ("--rendezvous", f"tcp/127.0.0.1:{free_port()}")
    holder, a, b = (zenoh_session(*opts) for _ in range(3))
    got: list[bytes] = []
    sub = b.declare_subscriber("t/x", lambda s: got.append(s.payload.to_bytes()))
    pub = a.declare_publisher("t/x", congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: pub.matching_status.matching, 5.0)
    pub.put(b"1")
    assert wait_for(lambda: got == [b"1"], 5.0)
    assert _links_loopback(a) and _links_loopback(b) and _links_loopback(holder)
    # a and b met through the holder but gossip connected them directly
    assert wait_for(lambda: b.info.zid() in a.info.peers_zid(), 5.0)
    holder_zid = holder.info.zid()
    holder.close()
    assert wait_for(lambda: holder_zid not in a.info.peers_zid(), 5.0)
    pub.put(b"2")
    assert wait_for(lambda: got == [b"1", b"2"], 5.0)
    # the port is free again: the next node takes it, and a (retrying) joins it
    late = zenoh_session(*opts)
    assert wait_for(lambda: late.info.zid() in a.info.peers_zid(), 10.0)
    sub.undeclare()


# ------------------------------------------------------------------ two processes

# publishes once a subscriber matches (no fixed pacing), then waits for it to leave
_PUBLISHER = """
import argparse, sys, threading
import zenoh
from gyro_ident.nodes.session import add_zenoh_args, open_session
p = argparse.ArgumentParser(); add_zenoh_args(p)
s = open_session(p.parse_args(sys.argv[1:]))
pub = s.declare_publisher("gyrotest/ping")
matched, gone = threading.Event(), threading.Event()
listener = pub.declare_matching_listener(
    lambda status: (matched if status.matching else gone).set())
if pub.matching_status.matching:
    matched.set()
print("ready", flush=True)
if matched.wait(60.0):
    for k in range(50):
        pub.put(('{"k": %d}' % k).encode())
    gone.wait(60.0)
s.close()
"""


@pytest.mark.parametrize("publisher_first", [True, False])
def test_two_processes_find_each_other_with_no_router(publisher_first: bool) -> None:
    port = free_port()
    env = dict(os.environ, GYRO_IDENT_RENDEZVOUS=f"tcp/127.0.0.1:{port}")
    pub_cmd = [sys.executable, "-c", _PUBLISHER]
    sub_cmd = [str(BIN / "gyro-ident"), "sub", "gyrotest/ping", "--count", "3",
               "--timeout", "20"]
    first, second = (pub_cmd, sub_cmd) if publisher_first else (sub_cmd, pub_cmd)
    p1 = subprocess.Popen(first, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)
    procs = [p1]
    try:
        if publisher_first:
            assert p1.stdout is not None and p1.stdout.readline().strip() == "ready"
        else:
            assert wait_for(lambda: is_listening(port), 20.0, 0.05), (  # took the port
                p1.poll(), p1.stderr.read() if p1.poll() is not None else "")
        procs.append(subprocess.Popen(second, env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
        sub = procs[1] if publisher_first else procs[0]
        out, err = sub.communicate(timeout=30)
        assert sub.returncode == 0, err
        lines = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
        assert len(lines) == 3
        ks = [x["k"] for x in lines]
        assert ks == list(range(ks[0], ks[0] + 3))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=60)



def test_sub_formats_signal_chunks_json_and_garbage() -> None:
    import numpy as np

    from gyro_ident.cli.sub import format_sample
    from gyro_ident.protocol.wire import encode_signals

    payload, att = encode_signals(gyro_id="g1", seq=4, t0=0.0, dt=0.5, time_unit="tau",
                                  drive=np.array([3.0, -3.0]), sense=np.array([0.0, 0.0]),
                                  p=1.0, publish_time_unix_s=2.0)
    line = format_sample("gyro/g1/signals", payload, att)
    assert line["seq"] == 4 and line["count"] == 2 and line["drive_rms"] == 3.0
    assert line["sense_rms"] == 0.0 and line["publish_time_unix_s"] == 2.0
    bad = format_sample("gyro/g2/signals", payload, att)
    assert bad["kind"] == "key_mismatch"
    assert format_sample("k", b'{"a": 1}', None) == {"a": 1}
    assert format_sample("k", b'{"a": 1}', None, with_key=True) == {"key": "k",
                                                                    "value": {"a": 1}}
    assert format_sample("k", b"\xff\x00", None)["kind"] == "unknown_payload"
