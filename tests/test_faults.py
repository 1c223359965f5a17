"""Faults mid-stream (issue 6 item 4): SIGKILL and restart of a simulator, an estimator
and the router, with real subprocesses of our commands on loopback (a free port).

Topology (one for the module, restored by each test): ``gyro-ident router`` (deploy/
router.json5, plain TCP), two ``gyro-estimator --fleet --fleet-key`` clients ``fa`` and
``fb`` (membership by signed node statuses), one
``gyro-sim`` client with 4 gyros (SET5 starting settled, ω1 = 2π·1 kHz, 20 kS/s each,
real time, 256-sample chunks), and an observer client. Each test checks: the fault is
flagged on the status topic, no estimate comes from a window spanning the hole, accurate
estimates (|ωz/ωz_true − 1| < 1 %) are back within 2 s of the stream's return, each gyro
is served by exactly one estimator afterwards, and no process needed a manual restart
(every process still runs; only the killed one was started again, by the test, as
systemd's Restart= would).

The 2 s are the device's: counted in signal chunks (the estimate's chunk seq against the
first chunk of the returned stream), so that a loaded machine, which delays every
process, cannot fail them. How long the take-over and the recovery take in wall time is
printed, not asserted; every wall-clock wait has a deadline of 30 s or more.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from gyro_ident.nodes.assignment import assign
from gyro_ident.protocol.auth import write_key
from tests.fleet_harness import (
    ACCURATE_REL,
    OMEGA1_RAD_S,
    OMEGA_Z,
    Node,
    Observer,
    accurate_for,
    estimator_command,
    first_accurate_run,
    router_command,
    sim_command,
    spanning,
    wait_until,
)
from tests.router_process import (
    DEPLOY,
    READY_RE,
    ROOT,
    client_config,
    free_port,
    gyro_ident_command,
)

PORT = free_port()
ENDPOINT = f"tcp/127.0.0.1:{PORT}"
GYROS = ("g1", "g2", "g3", "g4")
MEMBERS = ("fa", "fb")
OWNERS = assign(GYROS, MEMBERS)
#: Bound on the return of accurate estimates after the stream is back (issue 6), in
#: seconds of the device's stream.
RECOVERY_S = 2.0
#: Samples per signal chunk of the fleet's simulator (``--chunk``).
CHUNK = 256
#: RECOVERY_S in signal chunks: 20 samples per drive period at ω1.
RECOVERY_CHUNKS = math.ceil(RECOVERY_S * 20 * OMEGA1_RAD_S / (2 * math.pi) / CHUNK)
CLIENT = ("--mode", "client", "--connect", ENDPOINT)


class Fleet:
    def __init__(self, tmp: Path, prm: Path) -> None:
        self.tmp = tmp
        self.router = Node("router", router_command(
            "--config", str(DEPLOY / "router.json5"), "--listen", ENDPOINT), tmp)
        self.wait_router()
        fleet_key = write_key(tmp / "keys", "fleet")
        self.est = {m: Node(m, estimator_command(
            "--fleet", "--fleet-key", str(fleet_key), "--params", "SET5", "--node-name", m,
            "--status-period", "0.25", "-v", *CLIENT), tmp)
            for m in MEMBERS}  # -v: a failure shows the handovers
        self.sim = Node("sim", sim_command(
            "--params", str(prm), "--omega1", repr(OMEGA1_RAD_S), "--realtime", "--count",
            str(len(GYROS)), "--chunk", str(CHUNK), "--node-name", "sim-a", *CLIENT), tmp)
        self.obs = Observer(client_config(ENDPOINT))
        self.nodes = [self.router, *self.est.values(), self.sim]

    def wait_router(self) -> None:
        def ready() -> bool:
            text = self.router.log.read_text(errors="replace").split("--- start")[-1]
            return any(READY_RE.match(line) for line in text.splitlines())
        wait_until(ready, 60.0, "router ready", [self.router])

    def steady(self, timeout_s: float = 60.0) -> float:
        """Wait until every gyro has accurate estimates from exactly its owner; the time."""
        def ok() -> bool:
            t = time.time() - 1.0
            serving = self.obs.serving(t)
            for g in GYROS:
                rates = self.obs.rates_since(t, g)
                if not rates or not all(r.accurate for r in rates):
                    return False
                if serving.get(g) != {OWNERS[g]}:
                    return False
            return True
        wait_until(ok, timeout_s, "steady fleet (accurate, one owner per gyro)", self.nodes,
                   lambda: self.obs.describe(GYROS, time.time() - 3.0, ACCURATE_REL))
        return time.time()

    def revive(self) -> None:
        """Start again any node a failed test left dead (as systemd's Restart= would), so
        that one failure is reported once, not again by every later test of the module."""
        dead = [n for n in self.nodes if not n.alive()]
        for n in dead:
            n.start()
            if n is self.router:
                self.wait_router()

    def check_all_alive(self) -> None:
        for n in self.nodes:
            assert n.alive(), f"{n.name} exited:\n{n.output()}"

    def close(self) -> None:
        self.obs.close()
        for n in [self.sim, *self.est.values(), self.router]:
            n.stop()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory, settled_set5_file: Path) -> Iterator[Fleet]:
    assert set(OWNERS.values()) == set(MEMBERS)  # both members serve some gyros
    f = Fleet(tmp_path_factory.mktemp("faults"), settled_set5_file)
    try:
        f.steady()
        yield f
    finally:
        f.close()


def _faults_since(obs: Observer, t: float, gyro: str, kind: str) -> int:
    counts = [int(m["faults"].get(kind, 0)) for m in obs.statuses_since(t)  # type: ignore
              if m["gyro_id"] == gyro]
    return max(counts, default=0)


def test_fleet_status_lists_nodes_owners_and_last_estimates(fleet: Fleet) -> None:
    fleet.revive()
    fleet.steady()
    cmd = [*gyro_ident_command(), "fleet", "status", "--timeout", "2", *CLIENT]
    out = subprocess.run([*cmd, "--json"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    status = json.loads(out.stdout.splitlines()[-1])
    assert len(status["routers"]) == 1
    assert {"role": "estimator", "node": "fa"} in status["nodes"]
    assert {"role": "estimator", "node": "fb"} in status["nodes"]
    by_id = {g["gyro_id"]: g for g in status["gyros"]}
    assert sorted(by_id) == sorted(GYROS)
    for g in GYROS:
        assert by_id[g]["alive"] and by_id[g]["owner"] == OWNERS[g]
        assert by_id[g]["served_by"] == [OWNERS[g]]
        assert abs(by_id[g]["last"]["omega_z"] / OMEGA_Z - 1) < ACCURATE_REL
    table = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert table.returncode == 0, table.stderr
    rows = [r for r in (line.split() for line in table.stdout.splitlines()) if r and r[0] in GYROS]
    assert sorted((r[0], r[2], r[3]) for r in rows) == sorted(
        (g, OWNERS[g], OWNERS[g]) for g in GYROS)


def test_each_member_receives_only_the_chunks_of_its_own_gyros(fleet: Fleet) -> None:
    """``--fleet-subscribe owned`` (the default): a member subscribes to its own gyros'
    signals only, so it is never handed another member's chunk. Reference: the node
    status counts every chunk the gate refuses as ``not_served`` (a member subscribed to
    ``gyro/*/signals`` counts the other member's two gyros there, ~160 chunks/s)."""
    fleet.revive()
    fleet.steady()
    seen: dict[str, tuple[float, dict[str, int]]] = {}

    def on_status(s: zenoh.Sample) -> None:
        m = json.loads(s.payload.to_bytes())
        seen[str(m["node"])] = (float(m["uptime_s"]),
                                {k: int(v) for k, v in m.get("faults", {}).items()})

    sub = fleet.obs.session.declare_subscriber("gyro/estimator/*/status", on_status)
    try:
        # the counts once the fleet is steady (a member that joined later took gyros the
        # first one was subscribed to until it saw the change: those chunks counted)
        wait_until(lambda: set(seen) >= set(MEMBERS), 30.0, "node statuses", fleet.nodes)
        before = {m: seen[m] for m in MEMBERS}
        t0 = time.time()
        wait_until(lambda: all(seen[m][0] >= before[m][0] + 1.5 for m in MEMBERS), 30.0,
                   "statuses 1.5 s of uptime later", fleet.nodes)
        chunks = sum(1 for g in GYROS for tr, _ in fleet.obs.signals_of(g) if tr >= t0)
        after = {m: seen[m] for m in MEMBERS}
    finally:
        sub.undeclare()
    assert chunks > 100  # the stream flowed meanwhile
    for member in MEMBERS:
        grew = after[member][1].get("not_served", 0) - before[member][1].get("not_served", 0)
        assert grew == 0, (member, before[member], after[member])
    assert fleet.obs.serving(t0) == {g: {OWNERS[g]} for g in GYROS}


def _hold_outage(fleet: Fleet, silent_s: float) -> None:
    """Wait (with a deadline) until the observer has seen no signal chunk for
    ``silent_s``: the outage under test has happened, whatever the machine's load."""
    def silent() -> bool:
        last = max((tr for g in GYROS for tr, _ in fleet.obs.signals_of(g)), default=0.0)
        return time.time() - last >= silent_s
    wait_until(silent, 30.0, f"no signal chunk for {silent_s:g} s after the kill", fleet.nodes)


def test_simulator_sigkill_and_restart(fleet: Fleet) -> None:
    fleet.revive()
    fleet.steady()
    t_kill = time.time()
    fleet.sim.kill()
    _hold_outage(fleet, 1.0)
    fleet.sim.start()

    def returned() -> bool:
        return all(any(tr > t_kill + 1.0 for tr, _ in fleet.obs.signals_of(g)) for g in GYROS)
    wait_until(returned, 60.0, "simulator stream back", fleet.nodes)
    t_back, seq_back = {}, {}
    for g in GYROS:
        t_back[g], seq_back[g] = min((tr, seq) for tr, seq in fleet.obs.signals_of(g)
                                     if tr > t_kill + 1.0)
    wait_until(lambda: all(accurate_for(fleet.obs.rates_since(t_back[g], g), 1.0)
                           for g in GYROS), 60.0, "accurate again for 1 s", fleet.nodes)
    for g in GYROS:
        after = fleet.obs.rates_since(t_back[g], g)
        assert after, g
        # a window spanning the restart would start in the old stream (high seq) and
        # end in the new one (seq from 0)
        assert all(r.window_start_seq <= r.seq for r in fleet.obs.rates_since(t_kill, g))
        good = first_accurate_run(after)
        assert good is not None and good.seq - seq_back[g] <= RECOVERY_CHUNKS, (g, good)
        assert _faults_since(fleet.obs, t_back[g], g, "restarts") >= 1, g
        print(f"sim restart {g}: accurate {good.seq - seq_back[g]} chunks, "
              f"{good.t_recv - t_back[g]:.3f} s of wall time after return")
    fleet.check_all_alive()
    fleet.steady(30.0)


def test_estimator_sigkill_takeover_and_rejoin(fleet: Fleet) -> None:
    fleet.revive()
    fleet.steady()
    victim = "fb"
    survivor = "fa"
    moved = [g for g in GYROS if OWNERS[g] == victim]
    t_kill = time.time()
    fleet.est[victim].kill()

    def taken_over() -> bool:
        serving = fleet.obs.serving(t_kill + 0.3)
        return all(serving.get(g) == {survivor} and
                   first_accurate_run(fleet.obs.rates_since(t_kill, g)) for g in moved)
    wait_until(taken_over, 60.0, "survivor takes over", fleet.nodes,
               lambda: fleet.obs.describe(moved, t_kill - 0.5, ACCURATE_REL))
    for g in moved:
        # rates carry no node name: the survivor's first estimate is the one after the
        # longest pause in the arrivals (the victim's in-flight estimates come before it)
        rates = fleet.obs.rates_since(t_kill - 0.2, g)
        pause, resume = max((b.t_recv - a.t_recv, i + 1) for i, (a, b) in
                            enumerate(itertools.pairwise(rates)) if b.t_recv > t_kill)
        t_resume = rates[resume].t_recv
        good = first_accurate_run(rates[resume:])
        # the survivor's own stream: its first estimate's window onwards
        assert rates[resume].window_start_seq > max(r.seq for r in rates[:resume]), g
        assert good is not None and (good.seq - rates[resume].window_start_seq
                                     <= RECOVERY_CHUNKS), (g, good)
        assert _faults_since(fleet.obs, t_kill, g, "takeover") >= 1, g
        print(f"estimator kill {g}: {survivor} estimates {t_resume - t_kill:.3f} s after "
              f"SIGKILL (pause {pause:.3f} s), accurate {good.t_recv - t_resume:.3f} s later")
    # the restarted member gets its gyros back (same name, same assignment)
    t_restart = time.time()
    fleet.est[victim].start()
    wait_until(lambda: all(fleet.obs.serving(time.time() - 0.5).get(g) == {victim}
                           for g in moved), 60.0, "rejoined member serves again", fleet.nodes)
    t_join = min(t for t, m in fleet.obs.statuses
                 if t > t_restart and m["node"] == victim and m["state"] == "running")
    wait_until(lambda: all(accurate_for(fleet.obs.rates_since(t_join, g), 0.5)
                           for g in moved), 60.0, "accurate again for 0.5 s", fleet.nodes)
    for g in moved:
        joined = fleet.obs.rates_since(t_join, g)
        good = first_accurate_run(joined)
        assert good is not None and (good.seq - joined[0].window_start_seq
                                     <= RECOVERY_CHUNKS), (g, good)
        arrivals = [r.t_recv for r in fleet.obs.rates_since(t_restart, g)]
        handover = max(b - a for a, b in itertools.pairwise(arrivals))
        print(f"estimator rejoin {g}: accurate {good.t_recv - t_join:.3f} s after it runs; "
              f"longest pause between estimates {handover:.3f} s")
        released = [m for m in fleet.obs.statuses_since(t_restart)
                    if m["gyro_id"] == g and m["node"] == survivor
                    and m["state"] == "released"]
        assert released, g
    # exactly once again: no instant estimated twice in the last second (a chunk may
    # complete several estimates, each stamped with the time it describes)
    t = time.time() - 1.0
    for g in GYROS:
        stamps = [r.t for r in fleet.obs.rates_since(t, g)]
        assert stamps and len(stamps) == len(set(stamps)), (g, stamps)
    fleet.check_all_alive()
    fleet.steady(30.0)


def test_router_sigkill_and_restart(fleet: Fleet) -> None:
    fleet.revive()
    fleet.steady()
    t_kill = time.time()
    last_before = {g: fleet.obs.signals_of(g)[-1][1] for g in GYROS}
    gaps_before = {g: _faults_since(fleet.obs, t_kill - 1.0, g, "gap") for g in GYROS}
    fleet.router.kill()
    _hold_outage(fleet, 1.0)
    fleet.router.start()
    fleet.wait_router()
    t_router = time.time()

    def returned() -> bool:
        return all(any(tr > t_router for tr, _ in fleet.obs.signals_of(g)) for g in GYROS)
    wait_until(returned, 60.0, "clients reconnected by themselves", fleet.nodes)
    first_after = {}
    t_back = {}
    for g in GYROS:
        tr, seq = min((tr, s) for tr, s in fleet.obs.signals_of(g) if tr > t_router)
        first_after[g], t_back[g] = seq, tr
    wait_until(lambda: all(accurate_for(fleet.obs.rates_since(t_back[g], g), 1.0)
                           for g in GYROS), 60.0, "accurate again for 1 s", fleet.nodes)
    for g in GYROS:
        assert first_after[g] > last_before[g] + 1, (g, last_before[g], first_after[g])
        rates = fleet.obs.rates_since(t_kill, g)
        assert not spanning(rates, last_before[g], first_after[g]), g
        good = first_accurate_run(fleet.obs.rates_since(t_back[g], g))
        assert good is not None and good.seq - first_after[g] <= RECOVERY_CHUNKS, (g, good)
        assert _faults_since(fleet.obs, t_back[g], g, "gap") > gaps_before[g], g
        print(f"router restart {g}: stream back {t_back[g] - t_router:.3f} s after the "
              f"router, accurate {good.t_recv - t_back[g]:.3f} s after that; hole "
              f"{last_before[g]}..{first_after[g]}")
    fleet.check_all_alive()
    fleet.steady(30.0)
