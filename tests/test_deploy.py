"""deploy/ works as documented (issue 6, "What done looks like"): router + 2 estimators +
simulators as separate processes FROM THE DEPLOY CONFIGS, TLS + mutual TLS + user/password
+ access control (default deny) on, certificates made by deploy/make-dev-ca.sh; every
gyroscope gets accurate estimates (within 1 % of ωz), each from exactly one estimator
(one status source per gyro, no instant estimated twice); after SIGKILL of one
estimator the other serves every gyro. The router's port comes from the free-port helper.

The configs are the files of deploy/ with only their certificate directory and the port
rewritten (tests/router_process.py ``deploy_config``). The estimators run with
``--fleet`` and no ``--params`` (they ask each simulator's ``gyro/<id>/params`` through
the ACL); the observer uses the read-only recorder identity.
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from gyro_ident.nodes.assignment import assign
from tests.fleet_harness import (
    OMEGA1_RAD_S,
    Node,
    Observer,
    estimator_command,
    router_command,
    sim_command,
    wait_until,
)
from tests.router_process import DEPLOY, READY_RE, client_config, deploy_config, free_port

PORT = free_port()
ENDPOINT = f"tls/127.0.0.1:{PORT}"
PORT_FIX = {'"tls/127.0.0.1:7447"': f'"{ENDPOINT}"'}
MEMBERS = ("e1", "e2")
SIMS = {"rack-a": ("a1", "a2", "a3"), "rack-b": ("b1", "b2", "b3")}
GYROS = tuple(g for ids in SIMS.values() for g in ids)
#: Samples per chunk = one 50-period estimator window (20 samples per period): every chunk
#: completes exactly one estimate, so an estimate seq seen twice means two estimators
#: served the gyro. (With 1024-sample chunks one chunk in ~42 completes two windows, both
#: published with that chunk's seq by the same estimator.)
CHUNK = 1000


def takeover_view(obs: Observer, t: float) -> str:
    """What the observer saw of each gyro since ``t`` (for a failed take-over)."""
    lines = []
    for g in GYROS:
        rates = obs.rates_since(t, g)
        last = [m for m in obs.statuses_since(t) if m.get("gyro_id") == g][-1:]
        status = {k: last[0].get(k) for k in ("node", "state", "chunks_ok", "faults", "last_fault")
                  } if last else None
        lines.append(f"{g}: {len(rates)} rates ({sum(r.accurate for r in rates)} accurate), "
                     f"last status {status}")
    return "\n".join(lines)


def test_deploy_configs_tls_acl_fleet(tmp_path: Path, settled_set5_file: Path) -> None:
    certs = tmp_path / "certs"
    subprocess.run(["bash", str(DEPLOY / "make-dev-ca.sh"), str(certs)], check=True,
                   capture_output=True, timeout=60)
    cfg = {name: deploy_config(name, certs, tmp_path, PORT_FIX)
           for name in ("router-tls.json5", "client-estimator.json5", "client-sim.json5",
                        "client-recorder.json5")}
    owners = assign(GYROS, MEMBERS)
    prm = settled_set5_file  # no start-up transient
    assert set(owners.values()) == set(MEMBERS)  # both estimators have work
    router = Node("router", router_command("--config", str(cfg["router-tls.json5"])),
                  tmp_path)
    nodes = [router]
    obs = None
    try:
        wait_until(lambda: any(READY_RE.match(line) for line in
                               router.log.read_text(errors="replace").splitlines()),
                   60.0, "router ready", nodes)
        nodes += [Node(m, estimator_command(
            "--fleet", "--node-name", m, "--status-period", "0.25", "--mode", "client", "-v",
            "--zenoh-config", str(cfg["client-estimator.json5"])), tmp_path)
            for m in MEMBERS]
        for name, ids in SIMS.items():
            gyro_args = [a for g in ids for a in ("--gyro-id", g)]
            nodes.append(Node(name, sim_command(
                "--params", str(prm), "--omega1", repr(OMEGA1_RAD_S), "--realtime",
                "--chunk", str(CHUNK),
                *gyro_args, "--node-name", name, "--mode", "client",
                "--zenoh-config", str(cfg["client-sim.json5"])), tmp_path))
        obs = Observer(client_config(ENDPOINT, cfg["client-recorder.json5"]), signals=False)

        def served_once() -> bool:
            t = time.time() - 1.0
            serving = obs.serving(t)
            return all(obs.rates_since(t, g) and serving.get(g) == {owners[g]}
                       for g in GYROS)
        wait_until(served_once, 45.0, "every gyro estimated by exactly its owner", nodes)
        t = time.time()  # steady state from here: ≈ 20 estimates per second and gyro
        wait_until(lambda: all(len(obs.rates_since(t, g)) >= 10 for g in GYROS), 30.0,
                   "10 estimates of every gyro", nodes)
        serving = obs.serving(t)
        for g in GYROS:
            rates = obs.rates_since(t, g)
            stamps = [r.t for r in rates]  # the instants estimated (several per chunk)
            assert len(stamps) >= 10, (g, stamps)
            assert len(stamps) == len(set(stamps)), (g, "an instant estimated twice", stamps)
            assert serving[g] == {owners[g]}, (g, serving[g])
            assert all(r.accurate for r in rates[-5:]), (g, rates[-5:])
        for n in nodes:
            assert n.alive(), f"{n.name} exited:\n{n.output()}"
        # take-over through the ACL: the survivor asks the dead member's gyros' params
        victim = next(n for n in nodes if n.name == "e2")
        t_kill = time.time()
        victim.kill()

        def e1_serves_all() -> bool:
            t = time.time() - 0.5
            serving = obs.serving(t)
            return all(serving.get(g) == {"e1"} and obs.rates_since(t, g)
                       and all(r.accurate for r in obs.rates_since(t, g)) for g in GYROS)
        # the survivor sees the token go at once (the router's link to the killed process
        # closes); the deadline is generous for a loaded CI machine, the time is printed
        wait_until(e1_serves_all, 30.0, "e1 took over every gyro", nodes[:2] + nodes[3:],
                   lambda: takeover_view(obs, time.time() - 2.0))
        print(f"deploy take-over: {time.time() - t_kill:.2f} s")
    finally:
        if obs is not None:
            obs.close()
        for n in reversed(nodes):
            n.stop()
