#!/usr/bin/env python3
"""Cold and warm start of ``gyro-sim``, ``gyro-estimator`` and ``gyro-ident demo``.

A cold start is a first run on a machine: numba's cache is empty, every kernel compiles.
A warm start loads them from the cache. Each command runs as a real subprocess with
``NUMBA_CACHE_DIR`` set to a directory of this benchmark's: empty for the cold run, as
the cold run left it for the warm one (the tree's own ``__pycache__`` is not touched).

Measures
--------
``sim_cold_s`` / ``sim_warm_s``
    From ``gyro-sim``'s start to its first signal chunk received here (its kernels
    compile before it declares itself; SET5 at ω1 = 2π·1 kHz, real time).
``estimator_cold_s`` / ``estimator_warm_s``
    From ``gyro-estimator``'s start to its first node status received here (it
    compiles before it subscribes).
``*_notice``
    Whether the command printed its "compiling numerical kernels" line (expected on
    every cold run and on no warm one).
``demo_cold_s`` / ``demo_warm_s``, ``demo_*_startup_s`` (full run only)
    The wall time of ``gyro-ident demo --quick`` and the part of it before the
    scenario's first truth message (``summary.json``'s ``startup_s``).

``--quick`` (< 60 s on two cores): the simulator and the estimator, cold and warm. The
last line printed is a JSON object. Only 127.0.0.1 is used (a free port).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from gyro_ident.nodes.session import add_zenoh_args, free_port, open_session

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: Deadline of one start (a cold start on a loaded two-core machine included).
START_TIMEOUT_S = 300.0


def _session(endpoint: str) -> zenoh.Session:
    parser = argparse.ArgumentParser()
    add_zenoh_args(parser)
    return open_session(parser.parse_args(["--listen", endpoint]))


def _script(name: str) -> list[str]:
    exe = BIN / name
    if exe.exists():
        return [str(exe)]
    module = {"gyro-sim": "sim_node.cli", "gyro-estimator": "gyro_ident.cli.estimator",
              "gyro-ident": "gyro_ident.cli.main"}[name]
    return [sys.executable, "-m", module]


def _first_message(session: zenoh.Session, key: str, cmd: list[str], env: dict[str, str],
                   log: Path) -> tuple[float, bool]:
    """Start ``cmd``; seconds until the first sample on ``key``, and whether it printed
    the compile notice."""
    got = threading.Event()
    sub = session.declare_subscriber(key, lambda _s: got.set())
    with log.open("wb") as fh:
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)
        try:
            if not got.wait(START_TIMEOUT_S):
                raise RuntimeError(f"{cmd[0]}: no message on {key} within "
                                   f"{START_TIMEOUT_S:g} s (log: {log})")
            took = time.monotonic() - t0
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            sub.undeclare()
    return took, "compiling numerical kernels" in log.read_text(errors="replace")


def _node_starts(cache: Path, tmp: Path, label: str) -> dict[str, float | bool]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    zopts = ["--connect", endpoint]
    session = _session(endpoint)
    try:
        sim_s, sim_notice = _first_message(
            session, "gyro/b1/signals",
            [*_script("gyro-sim"), "--params", "SET5", "--omega1", "6283.19", "--realtime",
             "--gyro-id", "b1", *zopts], env, tmp / f"sim-{label}.log")
        est_s, est_notice = _first_message(
            session, "gyro/estimator/*/status",
            [*_script("gyro-estimator"), "--params", "SET5", *zopts], env,
            tmp / f"estimator-{label}.log")
    finally:
        session.close()
    return {f"sim_{label}_s": round(sim_s, 2), f"sim_{label}_notice": sim_notice,
            f"estimator_{label}_s": round(est_s, 2), f"estimator_{label}_notice": est_notice}


def _demo(cache: Path, tmp: Path, label: str) -> dict[str, float | bool]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    out = tmp / f"demo-{label}"
    t0 = time.monotonic()
    done = subprocess.run([*_script("gyro-ident"), "demo", "--quick", "--plain", "--out",
                           str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    wall = time.monotonic() - t0
    if done.returncode != 0:
        raise RuntimeError(f"gyro-ident demo ({label}) exited {done.returncode}:\n"
                           + done.stdout[-2000:])
    summary = json.loads((out / "summary.json").read_text())
    return {f"demo_{label}_s": round(wall, 1),
            f"demo_{label}_startup_s": round(float(summary["startup_s"]), 1),
            f"demo_{label}_notice": "compiling numerical kernels" in done.stdout}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="simulator and estimator only (< 60 s)")
    args = parser.parse_args(argv)
    t_wall = time.monotonic()
    result: dict[str, object] = {"bench": "startup", "quick": args.quick,
                                 "cpus": os.cpu_count(),
                                 "load_average_1min": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory(prefix="gyro-startup-") as tmp_name:
        tmp = Path(tmp_name)
        nodes = tmp / "numba-nodes"
        result.update(_node_starts(nodes, tmp, "cold"))
        result.update(_node_starts(nodes, tmp, "warm"))
        if not args.quick:
            demo = tmp / "numba-demo"
            result.update(_demo(demo, tmp, "cold"))
            result.update(_demo(demo, tmp, "warm"))
    result["wall_s"] = round(time.monotonic() - t_wall, 1)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
