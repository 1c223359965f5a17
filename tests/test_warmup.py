"""The warm-ups compile every kernel a node reaches: nothing compiles on a real chunk.

A node that compiled a numba kernel on the first chunk of a new kind of stream held
its worker (every gyro) for seconds on a fresh install; on the estimator node the
other gyros' parameter queries went unanswered meanwhile. Each check runs in a fresh
interpreter (no kernel compiled in memory, whatever ran before in this process; the
on-disk cache only makes it faster) and lists the numba specialisations that exist
after the warm-up and after real streams: the second list must add nothing.

Streams: built by the simulator's own command-line path (``sim_node.cli.build_plan``:
its parameters reply and its simulations), encoded as ``gyro-sim`` publishes them and
decoded as the estimator node receives them; the estimator's configuration is the
one the node's parameters resolver builds from that reply. A stream with a gap, a
publisher restart and a float64 gyro (the test publisher of tests/test_estimator_node.py)
is among them. Counting specialisations (``Dispatcher.overloads``), not compile events,
catches a kernel loaded from the on-disk cache as well.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Kernels of the fresh interpreter: ``module.qualname@id[types]`` of every specialisation.
_SNAPSHOT = '''
import gc, json, sys
from numba.core.dispatcher import Dispatcher

def compiled():
    out = set()
    for d in gc.get_objects():
        if isinstance(d, Dispatcher):
            # the id tells apart the closures built per variant (gyro_ident.sim.engine_full)
            name = f"{d.py_func.__module__}.{d.py_func.__qualname__}@{id(d):x}"
            out.update(name + str(list(map(str, sig))) for sig in d.overloads)
    return out
'''

_ESTIMATOR = _SNAPSHOT + '''
import time
from typing import Any, cast
from gyro_ident.cli.estimator import _estimator_fields, build_parser as estimator_parser
from gyro_ident.estimator.pipeline import initial_state, step
from gyro_ident.estimator.warmup import warm_up
from gyro_ident.nodes.params_resolution import ParamsResolver
from gyro_ident.params import GyroParams, preset
from gyro_ident.protocol.wire import decode_signals, encode_signals
from sim_node.cli import build_parser as sim_parser, build_plan

est_args, sims, tmp = json.loads(sys.argv[1])
fields = _estimator_fields(estimator_parser().parse_args(est_args))
resolver = ParamsResolver(cast(Any, None), fields, None, 1.0, 1.0, lambda gid: False)
warm_up(resolver.config(preset("SET5")))  # as EstimatorNode._warm_up without --params
streams = []
for gid, (device, extra, n_chunks, chunk, dtype, faults) in sims.items():
    path = f"{tmp}/{gid}.json"
    with open(path, "w") as f:
        f.write(GyroParams.model_validate(device).model_dump_json())
    plan = build_plan(sim_parser().parse_args(
        ["--params", path, "--gyro-id", gid, "--fs", "20x", "--chunk", str(chunk),
         "--dtype", dtype, "--as-fast-as-possible", *extra]))
    msg = plan.params_messages[gid]
    cfg = resolver.config(msg.params, msg.pilot, msg.drive_mode == "pll-agc",
                          msg.thermal_variance_rad2)
    sim = plan.simulations[gid]
    chunks = [sim.next_chunk(chunk) for _ in range(n_chunks)]
    order = list(range(n_chunks))
    if faults:  # a gap (seq 3 missing), then the publisher restarts (seq 0 again)
        order = [0, 1, 2, *range(4, n_chunks), 0, 1]
    wire = [encode_signals(
        gyro_id=gid, seq=c.seq, t0=c.t0, dt=c.dt, time_unit=c.time_unit, drive=c.drive,
        sense=c.sense, p=c.drive_frequency or msg.p, dtype=dtype,
        publish_time_unix_s=time.time(), drive_effort=c.drive_effort)
        for c in (chunks[k] for k in order)]
    streams.append((gid, msg, cfg, wire))
before = compiled()  # the simulations' own kernels are compiled by now
for gid, msg, cfg, wire in streams:
    st, blocks = initial_state(gid), 0
    for payload, att in wire:
        st, _ = step(st, decode_signals(payload, att, key=f"gyro/{gid}/signals"), cfg)
        if st.segment is not None and st.segment.device is not None:
            blocks = max(blocks, st.segment.device.n_blocks)
    assert st.counters.accepted == len(wire), (gid, st.counters)
    assert msg.pilot is None or blocks >= 2, (gid, "lock-in blocks", blocks)
print(json.dumps(sorted(compiled() - before)))
'''

_SIMULATOR = _SNAPSHOT + '''
from sim_node.cli import build_parser as sim_parser, build_plan
from gyro_ident.sim.simulation import warm_up

argvs = json.loads(sys.argv[1])
plans = [build_plan(sim_parser().parse_args(a)) for a in argvs]
sims = [s for p in plans for s in p.simulations.values()]
warm_up([s.config for s in sims])  # as gyro-sim does before it declares itself
before = compiled()
for s in sims:
    for _ in range(12):
        s.next_chunk(1024)
print(json.dumps(sorted(compiled() - before)))
'''

#: SET5 on its slow-flow fixed point is what tests/test_estimator_node.py simulates;
#: the kernels depend on types, so the preset itself serves.
_SET5 = {"sigma1": 0.0, "sigma2": 0.0, "f0": 5e-3, "alpha1": 0.5, "alpha2": 0.5,
         "c1": 5e-4, "c2": 5e-4, "omega_z": 8e-4}
#: A weakly coupled device with Q = 100: its pilot's lock-in blocks (8 beats of
#: 3 c2) are 5300 samples long, so a short stream completes two.
_PILOT_DEVICE = {"sigma1": 0.0, "sigma2": 0.0, "f0": 1e-4, "alpha1": 0.5, "alpha2": 0.5,
                 "c1": 1e-2, "c2": 1e-2, "omega_z": 2e-5, "j3": 1.0}
_DEVICE_ERRORS = ("--pilot-amplitude", "2e-5", "--drive", "pll-agc", "--kq", "1e-5",
                  "--thermal-variance", "1e-14", "--temperature-profile",
                  "ramp:0,0,20000,5", "--dsigma2-dT", "1e-5", "--dc2-dT", "1e-3")


def _run(code: str, arg: object, tmp: Path) -> list[str]:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code), json.dumps(arg)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize(("method", "window"), [("corrected", 50), ("dynamic", 50),
                                                ("dynamic", 120)])
def test_estimator_warm_up_covers_every_stream_the_node_meets(method: str, window: int,
                                                              tmp_path: Path) -> None:
    """After the node's warm-up (SET5, no pilot: what it knows before any gyro answers),
    float32 and float64 streams from the wire, one with a pilot tone, PLL drive (per-chunk
    ``p`` and effort), quadrature, Brownian noise and a temperature ramp, one with a gap
    and a restart, compile nothing; also with a window longer than the warm-up's own
    (capped at 50 periods: the kernels depend on types, not on the window's length)."""
    est_args = ["--method", method, "--window-periods", str(window), "--every", "1",
                "--fold-check", "index"]
    blocks = window // 50  # the SET5 streams complete blocks of the window
    sims = {
        # name: (device, gyro-sim options, chunks, chunk size, dtype, gap + restart)
        "plain": (_SET5, ["--engine", "full"], 8 * blocks, 1024, "float32", False),
        "bad": (_SET5, ["--engine", "full"], 10 * blocks, 1000, "float64", True),
        "errors": (_PILOT_DEVICE, ["--engine", "full", *_DEVICE_ERRORS], 14, 1024,
                   "float32", False),
        "errors64": (_PILOT_DEVICE, ["--engine", "msm", *_DEVICE_ERRORS], 18, 1024,
                     "float64", True),
    }
    new = _run(_ESTIMATOR, [est_args, sims, str(tmp_path)], tmp_path)
    assert new == [], "compiled on real chunks after the warm-up:\n" + "\n".join(new)


def test_simulator_warm_up_covers_its_configurations(tmp_path: Path) -> None:
    """gyro-sim's warm-up (two short chunks of each configuration) leaves nothing to
    compile for the chunks that follow: both engines, open loop and PLL/AGC across
    its control blocks, pilot tone, quadrature, Brownian noise, temperature drift,
    pick-off noise, float32 and float64."""
    dev = tmp_path / "dev.json"
    dev.write_text(json.dumps(_PILOT_DEVICE))
    set5 = tmp_path / "set5.json"
    set5.write_text(json.dumps(_SET5))
    base = ["--fs", "20x", "--as-fast-as-possible"]
    argvs = [
        ["--params", str(set5), "--engine", "full", "--drive-noise", "1e-8",
         "--sense-noise", "1e-8", *base],
        ["--params", str(set5), "--engine", "full", "--drive", "pll-agc", "--dtype",
         "float64", *base],
        ["--params", str(dev), "--engine", "full", *_DEVICE_ERRORS, *base],
        ["--params", str(dev), "--engine", "msm", *_DEVICE_ERRORS, *base],
        ["--params", str(set5), "--engine", "msm", "--omega-z", "steps:0=8e-4,1000=4e-4",
         *base],
    ]
    new = _run(_SIMULATOR, argvs, tmp_path)
    assert new == [], "compiled after the warm-up:\n" + "\n".join(new)
