"""A rogue ``gyro/g1/params`` queryable with a liveliness token, answering c2 doubled
before the real simulator starts (real ``gyro-estimator`` and ``gyro-sim`` processes on
loopback): if the rogue leaves, the gyro is estimated with the simulator's parameters;
if it stays, its answer and the simulator's conflict and the gyro waits
(``params_conflict``) and publishes nothing. Leaving, no settled estimate 3 s after the
simulator started uses the rogue's model; staying, none after the conflict was found.
Without keys the estimates of the first answers may. With ``--keys`` (the last test) the
rogue's answers do not verify: they are ignored, and no estimate uses them.

Reference: SET5's ωz, which the simulator's constant profile holds (|error| ≤ 1e-3 once
settled); the rogue's c2 × 2 biases the rate by ≈ ×2.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from typing import Any

import pytest
import zenoh

from gyro_ident.params import preset
from gyro_ident.protocol.rates import rates_of
from tests.router_process import (
    ROOT,
    close_all,
    free_port,
    gyro_node_command,
    holds,
    session_for,
    stop_process,
    wait_for,
)

OMEGA1 = 6283.19
pytestmark = pytest.mark.timeout(180)


def _rogue_reply(epoch: int | None) -> bytes:
    bad = preset("SET5").replace(c2=2 * preset("SET5").c2)
    return json.dumps({
        "schema_version": 1, "gyro_id": "g1", "params": bad.model_dump(), "p": bad.p,
        "omega1_rad_s": OMEGA1, "engine": "full", "time_unit": "s",
        "dt": 2 * math.pi / (20 * OMEGA1), "samples_per_period": 20.0, "chunk": 256,
        "dtype": "float32", "omega_z_profile": "const", "realtime": True, "node": "rogue",
        "stream_epoch": epoch}).encode()


def _rows(sample: zenoh.Sample) -> list[tuple[float, float, bool]]:
    """(receive time, ωz, settling) of each estimate of one ``gyro/g1/rates`` batch."""
    now = time.monotonic()
    return [(now, m.omega_z, any(w.code == "settling" for w in m.warnings))
            for m in rates_of(str(sample.key_expr), sample.payload.to_bytes())]


@pytest.mark.parametrize(("epoch", "leaves"), [(424242, True), (None, True), (None, False)],
                         ids=["epoch-leaves", "no-epoch-leaves", "no-epoch-stays"])
def test_a_rogue_answer_before_the_simulator_is_not_used(epoch: int | None,
                                                          leaves: bool) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = session_for("--listen", ep)
    reply = _rogue_reply(epoch)
    token = session.liveliness().declare_token("gyro/g1/alive")
    asked: list[float] = []

    def answer(q: zenoh.Query) -> None:
        asked.append(time.monotonic())
        q.reply("gyro/g1/params", reply)

    queryable = session.declare_queryable("gyro/g1/params", answer)
    rates: list[tuple[float, float, bool]] = []  # (receive time, ωz, settling)
    status: dict[str, Any] = {}
    subs = [session.declare_subscriber("gyro/g1/rates", lambda s: rates.extend(_rows(s))),
            session.declare_subscriber("gyro/g1/status", lambda s: status.update(
                json.loads(s.payload.to_bytes())))]
    est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--connect", ep,
                            "--status-period", "0.5"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sim = None
    try:
        # the estimator asks on the rogue's token, before any simulator. A query that went
        # out before the rogue's queryable was known to it found nobody: the token is
        # declared again (a new token asks again) until the rogue was asked
        def asked_on_token() -> bool:
            nonlocal token
            if not asked:
                token.undeclare()
                token = session.liveliness().declare_token("gyro/g1/alive")
            return bool(asked)
        assert wait_for(asked_on_token, 60, 2.0), "no params query"
        if leaves:
            token.undeclare()
            queryable.undeclare()
        sim = subprocess.Popen([*gyro_node_command("gyro-sim"), "--connect", ep,
                                "--params", "SET5", "--omega1", str(OMEGA1), "--fs", "20x",
                                "--duration", "60s", "--gyro-id", "g1"], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t_sim = t_conflict = time.monotonic()
        truth = preset("SET5").omega_z
        if leaves:
            assert wait_for(lambda: len(rates) >= 500, 60), (len(rates), status)
            settled = [w for _, w, _ in rates[-200:]]
            assert all(abs(w / truth - 1) < 1e-3 for w in settled), settled[:5]
        else:
            assert wait_for(lambda: status.get("faults", {}).get("params_conflict", 0) > 0,
                            60), status
            t_conflict = time.monotonic()
            # and it stays refused: no estimate from then on (none would be unbiased),
            # beyond those already on their way
            assert holds(lambda: not [t for t, _, _ in rates if t > t_conflict + 0.5], 3.0)
        # nothing with the rogue's model (≈ ×2) once the simulator runs, beyond the
        # window of the first answers (the start-up's own transient is flagged settling);
        # staying, only estimates before the conflict was found may have used it
        late = [w for t, w, settling in rates if t > t_sim + 3.0 and not settling
                and (leaves or t > t_conflict)]
        assert not any(abs(w / truth - 1) > 0.1 for w in late), late[:5]
    finally:
        close_all(session, subs, [sim, est])


def test_with_keys_only_the_simulators_signed_answer_counts(tmp_path: Any) -> None:
    """With ``--keys`` a rogue queryable answers every query for g1's params twice: c2 × 2
    unsigned, and a signed reply of an earlier run of g1's simulator (captured with the
    rogue's own nonce). Neither biases g1 nor blocks it: each answer the estimator got is
    counted ``params_unauthenticated``, none makes a ``params_conflict``, and no estimate
    past the start-up transient is off the truth by the rogue's ≈ × 2."""
    from gyro_ident.protocol.auth import NONCE_BYTES, params_nonce
    from gyro_ident.protocol.auth import write_key as keygen

    keys = tmp_path / "keys"
    keygen(keys, "g1")
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = session_for("--listen", ep)
    sim_argv = [*gyro_node_command("gyro-sim"), "--connect", ep, "--params", "SET5",
                "--omega1", str(OMEGA1), "--fs", "20x", "--duration", "60s", "--gyro-id",
                "g1", "--keys", str(keys)]
    earlier = subprocess.Popen(sim_argv, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    ours: set[bytes] = set()  # the nonces of the test's own queries
    captured: list[tuple[bytes, bytes]] = []
    entities: list[Any] = []
    sim = est = None
    try:
        def capture() -> bool:
            nonce = params_nonce()
            ours.add(nonce)
            for r in session.get("gyro/g1/params", payload=nonce, timeout=5):
                ok = r.ok
                if ok is not None and ok.attachment is not None:
                    captured[:] = [(ok.payload.to_bytes(), ok.attachment.to_bytes())]
            return bool(captured)
        assert wait_for(capture, 60), "the simulator never answered signed"
        stop_process(earlier, 30)
        reply = _rogue_reply(None)
        answered = [0]  # the estimator's queries the rogue answered

        def answer(q: zenoh.Query) -> None:
            nonce = b"" if q.payload is None else q.payload.to_bytes()
            if len(nonce) == NONCE_BYTES and nonce not in ours:
                answered[0] += 1
            q.reply("gyro/g1/params", reply)
            q.reply("gyro/g1/params", captured[0][0], attachment=captured[0][1])

        rates: list[tuple[float, float, bool]] = []
        status: dict[str, Any] = {}
        up: list[bool] = []
        entities += [
            session.declare_queryable("gyro/g1/params", answer),
            session.declare_subscriber("gyro/g1/rates", lambda s: rates.extend(_rows(s))),
            session.declare_subscriber("gyro/g1/status", lambda s: status.update(
                json.loads(s.payload.to_bytes()))),
            session.declare_subscriber("gyro/estimator/est-keys/status",
                                       lambda s: up.append(True))]
        est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--connect", ep,
                                "--keys", str(keys), "--status-period", "0.5",
                                "--node-name", "est-keys"], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert wait_for(lambda: bool(up), 60), "the estimator never came up"
        # a new run of the simulator: a new stream epoch, asked for its params
        sim = subprocess.Popen(sim_argv, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        truth = preset("SET5").omega_z
        assert wait_for(lambda: len(rates) >= 500, 60), (len(rates), status)
        assert answered[0] >= 1, "the rogue was never asked"
        assert wait_for(lambda: status.get("faults", {}).get(
            "params_unauthenticated", 0) == 2 * answered[0], 60), (answered, status)
        assert status["faults"].get("params_conflict", 0) == 0, status
        assert all(abs(w / truth - 1) < 1e-3 for _, w, _ in rates[-200:])
        assert not any(abs(w / truth - 1) > 0.1 for _, w, settling in rates
                       if not settling), rates[:5]
    finally:
        close_all(session, entities, [earlier, sim, est])
