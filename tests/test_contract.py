"""The status and liveliness contract matches what the nodes emit.

Static half: the fault kinds of :mod:`gyro_ident.protocol.messages` are exactly those the
code can count (the pipeline's counters, the decoder's kinds, every ``fault("…")`` of
the node modules), and every kind and node key is named in docs/wire-format.md;
deploy/README.md names only keys the code builds. Dynamic half: a real estimator, a
simulator and a recorder (processes on loopback) fed with good and bad chunks emit only
documented fault kinds, and ``gyro-ident fleet status`` lists the simulator and the
recorder by their liveliness tokens.
"""

from __future__ import annotations

import json
import re
import subprocess
import threading
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from router_process import (
    ROOT,
    free_port,
    gyro_ident_command,
    gyro_node_command,
    stop_process,
    wait_for,
)

from gyro_ident.estimator.pipeline import FaultCounters
from gyro_ident.nodes.stepping import ALIASES, NOT_FAULTS
from gyro_ident.protocol import keys
from gyro_ident.protocol.auth import AUTH_FAULT_KINDS
from gyro_ident.protocol.messages import (
    ALL_FAULT_KINDS,
    FLEET_FAULT_KINDS,
    NODE_FAULT_KINDS,
    NODE_LEVEL_FAULT_KINDS,
    STREAM_FAULT_KINDS,
    EstimatorNodeStatus,
    EstimatorStatus,
)
from gyro_ident.protocol.stream import GUARD_FAULT_KINDS
from gyro_ident.protocol.wire import FAULT_KINDS, encode_signals

NODES = ROOT / "gyro_ident" / "nodes"
WIRE_DOC = (ROOT / "docs" / "wire-format.md").read_text()
DEPLOY_DOC = (ROOT / "deploy" / "README.md").read_text()


def test_stream_kinds_are_the_pipeline_counters() -> None:
    counters = [k for k in FaultCounters.model_fields if k not in NOT_FAULTS]
    assert set(STREAM_FAULT_KINDS) == set(counters) | set(ALIASES.values())


def test_node_kinds_are_the_faults_the_node_modules_count() -> None:
    source = "\n".join(p.read_text() for p in NODES.glob("*.py"))
    counted = set(re.findall(r"(?:\.fault|_failed)\(\s*(?:g,\s*)?\"(\w+)\"", source))
    counted |= {"implausible_seq", "conflicting_sources"}  # g.fault(verdict.kind): the guard's
    counted |= set(re.findall(r"\.count\(\s*gid,\s*\"(\w+)\"", source)) - set(FAULT_KINDS)
    assert counted == set(NODE_FAULT_KINDS), counted ^ set(NODE_FAULT_KINDS)
    level = set(re.findall(r"(?:refusals|self)\.count\(\s*\"(\w+)\"", source))
    level |= set(re.findall(r"\.count\(\s*gid,\s*\"(\w+)\"", source))  # node or gyro
    level |= set(FAULT_KINDS)  # decode kinds of untracked gyros: refusals.refuse(err.kind)
    level |= set(AUTH_FAULT_KINDS)  # the auth refusals: refusals.refuse(kind) and count
    level |= set(FLEET_FAULT_KINDS)  # the fleet gate's refusals: GyroGate.refusals()
    assert level == set(NODE_LEVEL_FAULT_KINDS), level ^ set(NODE_LEVEL_FAULT_KINDS)
    assert set(GUARD_FAULT_KINDS) <= set(ALL_FAULT_KINDS)
    assert set(FAULT_KINDS) <= set(ALL_FAULT_KINDS)


def test_every_kind_and_node_key_is_documented() -> None:
    for kind in (*ALL_FAULT_KINDS, *NODE_LEVEL_FAULT_KINDS):
        assert f"`{kind}`" in WIRE_DOC, kind
    for layout in ("gyro/sim/<node>/alive", "gyro/recorder/<node>/alive",
                   "gyro/estimator/<node>/alive", "gyro/estimator/<node>/status",
                   "gyro/sim/<node>/status"):
        assert layout in WIRE_DOC, layout


def test_deploy_readme_names_only_keys_the_code_builds() -> None:
    built = {"gyro/<id>/signals", "gyro/<id>/truth", "gyro/<id>/params", "gyro/<id>/alive",
             "gyro/<id>/rates", "gyro/<id>/rate", "gyro/<id>/rate/last", "gyro/<id>/status"}
    built |= {keys.node_alive_key(r, "N").replace("/N/", "/<node>/") for r in keys.NODE_ROLES}
    built |= {"gyro/sim/<node>/status", "gyro/estimator/<node>/status"}
    named = set(re.findall(r"`(gyro/<[a-z]+>/[a-z/]+|gyro/(?:sim|estimator|recorder)/<node>/"
                           r"[a-z]+)`", DEPLOY_DOC))
    assert named, "deploy/README.md names no keys"
    assert named <= built, named - built


def _bad_payloads(gid: str) -> list[tuple[str, bytes]]:
    good, _ = encode_signals(gyro_id=gid, seq=0, t0=0.0, dt=0.1, time_unit="tau",
                             drive=np.ones(8), sense=np.ones(8), p=1.0)
    wrong_key, _ = encode_signals(gyro_id="other", seq=0, t0=0.0, dt=0.1, time_unit="tau",
                                  drive=np.ones(8), sense=np.ones(8), p=1.0)
    return [(gid, good[:20]), (gid, b"XXXX" + good[4:]), (gid, good + b"\0" * 8),
            (gid, wrong_key), ("a.b", good)]


def _start_estimator(endpoint: str) -> subprocess.Popen[str]:
    """A ``gyro-estimator`` listening on ``endpoint`` (node est-c, 0.3 s statuses, no
    params source answering), its output piped as text."""
    return subprocess.Popen(
        [*gyro_node_command("gyro-estimator"), "--listen", endpoint, "--node-name", "est-c",
         "--status-period", "0.3", "--params-timeout", "0.5", "--params-retry", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _open_session(endpoint: str) -> zenoh.Session:
    """A Zenoh peer session connected to ``endpoint`` (no multicast scouting)."""
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class _StatusCollector:
    """The gyro and estimator-node statuses received, under one lock."""

    def __init__(self) -> None:
        self.statuses: list[EstimatorStatus] = []
        self.node_statuses: list[EstimatorNodeStatus] = []
        self.lock = threading.Lock()

    def on_status(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.statuses.append(EstimatorStatus.model_validate_json(sample.payload.to_bytes()))

    def on_node_status(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.node_statuses.append(
                EstimatorNodeStatus.model_validate_json(sample.payload.to_bytes()))

    def subscribe(self, session: zenoh.Session) -> list[Any]:
        """Subscribe to gyro/*/status and gyro/estimator/*/status; the subscribers."""
        return [session.declare_subscriber("gyro/*/status", self.on_status),
                session.declare_subscriber("gyro/estimator/*/status", self.on_node_status)]

    def seen(self) -> bool:
        """c1 has estimates, c3 counts no_params, the node counts bad_key and key_mismatch."""
        with self.lock:
            c1 = any(s.gyro_id == "c1" and s.estimates_published > 0 for s in self.statuses)
            c3 = any(s.gyro_id == "c3" and s.faults.get("no_params") for s in self.statuses)
            bad = any(s.faults.get("bad_key") and s.faults.get("key_mismatch")
                      for s in self.node_statuses)
        return c1 and c3 and bad

    def fault_kinds(self) -> tuple[set[str], set[str], EstimatorNodeStatus]:
        """(gyro fault kinds, node fault kinds) seen in any status, and the last node status."""
        with self.lock:
            kinds = {k for s in self.statuses for k in s.faults}
            level = {k for s in self.node_statuses for k in s.faults}
            return kinds, level, self.node_statuses[-1]


def _start_sim(endpoint: str) -> subprocess.Popen[bytes]:
    """A real-time ``gyro-sim`` of gyro c1 (node sim-c) for 60 s, connected to ``endpoint``."""
    return subprocess.Popen(
        [*gyro_node_command("gyro-sim"), "--connect", endpoint, "--gyro-id", "c1",
         "--node-name", "sim-c", "--omega1", "6283.185307", "--fs", "20x", "--realtime",
         "--duration", "60s", "--chunk", "1000"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _start_recorder(endpoint: str, path: Path) -> subprocess.Popen[bytes]:
    """``gyro-ident record`` of gyro/c1/rates into ``path`` (node rec-c)."""
    return subprocess.Popen(
        [*gyro_ident_command(), "record", str(path), "--connect", endpoint,
         "--key", "gyro/c1/rates", "--node-name", "rec-c"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _put_test_chunks(session: zenoh.Session) -> None:
    """Put :func:`_bad_payloads` of c2 and one valid chunk of c3 (which has no params)."""
    for gid, payload in _bad_payloads("c2"):
        session.put(f"gyro/{gid}/signals", payload)
    ok, _ = encode_signals(gyro_id="c3", seq=0, t0=0.0, dt=0.1, time_unit="tau",
                           drive=np.ones(8), sense=np.ones(8), p=1.0)
    session.put("gyro/c3/signals", ok)  # no params source: params_unavailable, no_params


def test_nodes_emit_only_documented_kinds_and_fleet_status_lists_every_node(
        tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    est = _start_estimator(endpoint)
    session = _open_session(endpoint)
    status = _StatusCollector()
    subs = status.subscribe(session)
    sim = rec = None
    try:
        assert wait_for(lambda: bool(status.node_statuses), 60), est.stdout
        sim = _start_sim(endpoint)
        rec = _start_recorder(endpoint, tmp_path / "c.mcap")
        _put_test_chunks(session)
        assert wait_for(status.seen, 90), status.statuses[-3:]
        nodes: set[tuple[str, str]] = set()

        def listed() -> bool:
            out = subprocess.run(
                [*gyro_ident_command(), "fleet", "status", "--json", "--connect", endpoint,
                 "--timeout", "2"], capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stderr
            nodes.update((n["role"], n["node"]) for n in json.loads(out.stdout)["nodes"])
            return {("sim", "sim-c"), ("recorder", "rec-c")} <= nodes

        assert wait_for(listed, 60, step_s=0.5), nodes
        kinds, level, last_node = status.fault_kinds()
        assert kinds <= set(ALL_FAULT_KINDS), kinds - set(ALL_FAULT_KINDS)
        assert level <= set(NODE_LEVEL_FAULT_KINDS), level - set(NODE_LEVEL_FAULT_KINDS)
        assert set(STREAM_FAULT_KINDS) <= kinds  # always present
        # c2 never sent a valid chunk: its refusals are on the node status, no state for it
        assert {"truncated", "bad_header", "length_mismatch", "key_mismatch"} <= {
            k for k, v in last_node.faults.items() if v > 0}
        assert not any(s.gyro_id == "c2" for s in status.statuses)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
        for proc in (rec, sim, est):
            if proc is not None:
                stop_process(proc, 10)
