"""The estimator's rate batches (``gyro/<id>/rates``): the producer
:func:`gyro_ident.protocol.rates.rate_batch`, the reader :func:`rates_of`, the
:class:`RateBatch` model, and a real ``gyro-estimator`` on loopback.

Reference values: each estimate's :class:`RateMessage` by :func:`rate_message` (the
pydantic-validated conversion of one estimate, independent of the batch's serialiser),
and, for the node, the chunks the test itself published (their seqs and publish times)
and the estimates of the same chunks stepped in this process.
"""

from __future__ import annotations

import json
import math
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from pydantic import ValidationError

from gyro_ident.estimator.pipeline import EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams
from gyro_ident.protocol.keys import (
    RATE_OUTPUT_PATTERNS,
    RATES_PATTERN,
    rate_key,
    rate_output_gyro,
    rates_key,
)
from gyro_ident.protocol.messages import MAX_BATCH_RATES, RateBatch, RateMessage
from gyro_ident.protocol.rates import (
    decode_rate_attachment,
    rate_batch,
    rate_message,
    rates_of,
)
from gyro_ident.protocol.wire import decode_signals, encode_signals
from gyro_ident.sim.simulation import SimConfig, simulate
from tests.router_process import (
    free_port,
    gyro_node_command,
    session_when_listening,
    stop_process,
    wait_for,
)

GYRO = "rb"
CHUNK = 1000  # samples per chunk: 50 drive periods at 20 samples per period
N_CHUNKS = 12
#: The estimator's defaults (the dynamic method: five estimates per 1000-sample chunk)
#: and the quasi-static one (one estimate per 50-period window), as the node runs them.
CONFIGS: tuple[dict[str, Any], ...] = (
    {}, {"method": "corrected", "window_periods": 50.0, "output_decimation": 1})


def encoded_chunks(prm: GyroParams, gyro: str = GYRO, n: int = N_CHUNKS,
                   publish_time: float | None = 1.0) -> list[tuple[bytes, bytes | None]]:
    """``n`` float64 chunks of ``prm`` from the equations of motion (10)-(11), encoded
    for the wire, each with its publish time (``publish_time`` + seq)."""
    cfg = SimConfig(params=prm, engine="full", samples_per_period=20.0, dtype="float64")
    c = simulate(cfg, gyro, n * CHUNK)
    return [encode_signals(gyro_id=gyro, seq=k, t0=k * CHUNK * c.dt, dt=c.dt,
                           time_unit="tau", drive=c.drive[k * CHUNK:(k + 1) * CHUNK],
                           sense=c.sense[k * CHUNK:(k + 1) * CHUNK], p=prm.p,
                           dtype="float64",
                           publish_time_unix_s=None if publish_time is None
                           else publish_time + k)
            for k in range(n)]


def estimates_per_chunk(prm: GyroParams, chunks: list[tuple[bytes, bytes | None]],
                        config: dict[str, Any]) -> list[list[Any]]:
    """The estimates each chunk completes, stepped in this process."""
    cfg = EstimatorConfig.model_validate({**config, "params": prm,
                                          "warnings": {"fold_check": "index"}})
    st = initial_state(GYRO)
    out = []
    for payload, att in chunks:
        st, estimates = step(st, decode_signals(payload, att), cfg)
        out.append(list(estimates))
    return out


@pytest.fixture(scope="module")
def real_fields(settled_set5: GyroParams) -> dict[str, Any]:
    """The message fields of one real estimate of settled SET5 (every field present)."""
    chunks = encoded_chunks(settled_set5, n=2)
    return dict(estimates_per_chunk(settled_set5, chunks, {})[-1][-1].rate_fields())


# --------------------------------------------------------------------------- producer

@pytest.mark.parametrize("config", CONFIGS, ids=["dynamic", "corrected"])
def test_batch_round_trip_gives_each_estimates_rate_message(
        settled_set5: GyroParams, config: dict[str, Any]) -> None:
    """Per chunk, one batch whose rows read back (:func:`rates_of`) as exactly the
    :func:`rate_message` of each estimate, in order, and whose ``rows`` are those
    messages' JSON; nothing nulled, nothing left out."""
    per_chunk = estimates_per_chunk(settled_set5, encoded_chunks(settled_set5), config)
    assert sum(map(len, per_chunk)) >= N_CHUNKS  # a window per chunk at least
    for k, estimates in enumerate(per_chunk):
        if not estimates:
            continue
        want = [rate_message(e).message for e in estimates]
        assert None not in want
        conv = rate_batch(GYRO, estimates)
        assert conv.errors == () and conv.nulled == (), k
        assert len(conv.payloads) == 1 and len(conv.rows) == len(estimates), k
        assert rates_of(rates_key(GYRO), conv.payloads[0]) == want, k
        assert [RateMessage.model_validate_json(r) for r in conv.rows] == want, k
        doc = json.loads(conv.payloads[0])
        assert (doc["schema_version"], doc["gyro_id"], len(doc["rates"])) == (
            1, GYRO, len(want))
        assert {r.seq for r in rates_of(rates_key(GYRO), conv.payloads[0])} == {k}
    if not config:  # the dynamic filter flags its start: the rows carry warnings too
        first = next(e for e in per_chunk if e)
        assert any(w.code == "settling" for w in rates_of(
            rates_key(GYRO), rate_batch(GYRO, first).payloads[0])[0].warnings)


def test_nonfinite_values_are_nulled_or_the_estimate_left_out(
        real_fields: dict[str, Any]) -> None:
    """A non-finite optional value goes out as null (its row named in ``nulled``); a
    non-finite required ``omega_z``, a negative std and another gyro's row are left out
    with an error each; the other rows go out, in order."""
    f = real_fields
    rows = [{**f, "seq": 10},
            {**f, "seq": 11, "omega_z_88": math.nan, "quadrature_std": math.inf},
            {**f, "seq": 12, "omega_z": math.nan},
            {**f, "seq": 13, "omega_z_std": -1e-7},
            {**f, "seq": 14, "gyro_id": "other"},
            {**f, "seq": 15}]
    conv = rate_batch(f["gyro_id"], rows)
    assert [(seq, set(names)) for seq, names in conv.nulled] == [
        (11, {"omega_z_88", "quadrature_std"})]
    assert [seq for seq, _ in conv.errors] == [12, 13, 14]
    why = dict(conv.errors)
    assert "omega_z" in why[12] and "not finite" in why[12]
    assert "omega_z_std" in why[13] and "other" in why[14]
    got = rates_of(rates_key(f["gyro_id"]), conv.payloads[0])
    assert [m.seq for m in got] == [10, 11, 15]
    assert got[1].omega_z_88 is None and got[1].quadrature_std is None
    assert got[1].omega_z == f["omega_z"] and got[0].omega_z_88 == f["omega_z_88"]
    assert json.loads(conv.payloads[0])["rates"][1]["omega_z_88"] is None
    nothing = rate_batch(f["gyro_id"], [{**f, "omega_z": math.inf}])
    assert nothing.payloads == () and nothing.rows == () and len(nothing.errors) == 1


def test_a_long_run_is_split_into_batches_of_at_most_max(real_fields: dict[str, Any]) -> None:
    n = 2 * MAX_BATCH_RATES + 7
    rows = [{**real_fields, "seq": i, "t": float(i)} for i in range(n)]
    conv = rate_batch(real_fields["gyro_id"], rows)
    assert conv.errors == () and len(conv.rows) == n
    batches = [rates_of(rates_key(real_fields["gyro_id"]), p) for p in conv.payloads]
    assert [len(b) for b in batches] == [MAX_BATCH_RATES, MAX_BATCH_RATES, 7]
    assert [m.seq for b in batches for m in b] == list(range(n))
    assert [m for b in batches for m in b] == [rate_message(r).message for r in rows]


# --------------------------------------------------------------------------- readers

def test_rate_batch_and_rates_of_refuse_what_is_not_one_gyros_batch(
        real_fields: dict[str, Any]) -> None:
    row = rate_message(real_fields).message
    assert row is not None and row.gyro_id == GYRO
    other = row.model_copy(update={"gyro_id": "g2"})
    with pytest.raises(ValidationError, match="a row of gyro 'g2'"):
        RateBatch(gyro_id=GYRO, rates=[row, other])
    with pytest.raises(ValidationError, match="at least 1"):
        RateBatch(gyro_id=GYRO, rates=[])
    with pytest.raises(ValidationError, match="at most"):
        RateBatch(gyro_id=GYRO, rates=[row] * (MAX_BATCH_RATES + 1))
    batch = RateBatch(gyro_id=GYRO, rates=[row, row]).model_dump_json().encode()
    alone = row.model_dump_json().encode()
    assert rates_of(rates_key(GYRO), batch) == [row, row]
    assert rates_of(rate_key(GYRO), alone) == [row]
    for key, payload, why in [
            (rates_key("g2"), batch, "a batch of gyro 'rb'"),  # not the key's gyro
            (rate_key("g2"), alone, "a rate message of gyro 'rb'"),
            (rates_key(GYRO), alone, "validation error"),  # one message on the batch key
            (rate_key(GYRO), batch, "validation error"),  # a batch on the per-estimate key
            (rates_key(GYRO), b"{not json", "validation error"),
            (f"gyro/{GYRO}/status", batch, "not a rate output key"),
            (f"gyro/{GYRO}/rate/last", alone, "not a rate output key")]:
        with pytest.raises(ValueError, match=why):
            rates_of(key, payload)


def test_rate_output_keys() -> None:
    assert rates_key("g1") == "gyro/g1/rates" and rate_key("g1") == "gyro/g1/rate"
    assert rate_output_gyro("gyro/g1/rates") == rate_output_gyro("gyro/g1/rate") == "g1"
    for key in ("gyro/g1/rate/last", "gyro/g1/status", "gyro/*/rates", "gyro/g1/ratesx",
                "other/g1/rates", "gyro/g1/signals"):
        assert rate_output_gyro(key) is None, key
    assert RATES_PATTERN == "gyro/*/rates"
    assert set(RATE_OUTPUT_PATTERNS) == {"gyro/*/rates", "gyro/*/rate"}
    for pattern, key in zip(RATE_OUTPUT_PATTERNS, ("gyro/g1/rates", "gyro/g1/rate"),
                            strict=True):
        assert zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))


# --------------------------------------------------------------------------- the node

@dataclass
class Outputs:
    """What a subscriber heard of gyro :data:`GYRO`: per sample, the chunk publish time
    of its attachment and its rate messages."""

    batches: list[tuple[float, list[RateMessage]]] = field(default_factory=list)
    singles: list[tuple[float, RateMessage]] = field(default_factory=list)
    published: int = 0  # estimates_published of the gyro's last status
    errors: list[str] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, s: zenoh.Sample) -> None:
        key = str(s.key_expr)
        att = None if s.attachment is None else s.attachment.to_bytes()
        try:
            if key == f"gyro/{GYRO}/status":
                with self.lock:
                    self.published = json.loads(s.payload.to_bytes())["estimates_published"]
                return
            times = decode_rate_attachment(att)
            assert times is not None, f"{key}: no latency attachment"
            rows = rates_of(key, s.payload.to_bytes())
            with self.lock:
                if key == rates_key(GYRO):
                    self.batches.append((times[0], rows))
                else:
                    self.singles.append((times[0], rows[0]))
        except Exception as err:  # asserted empty
            with self.lock:
                self.errors.append(f"{key}: {err!r}")

    def counts(self) -> tuple[int, int, int]:
        with self.lock:
            return (sum(len(r) for _, r in self.batches), len(self.singles), self.published)


@pytest.fixture(scope="module")
def node_outputs(settled_set5: GyroParams, settled_set5_file: Path
                 ) -> Iterator[tuple[Outputs, list[tuple[bytes, bytes | None]], list[Any]]]:
    """A real ``gyro-estimator --per-estimate-rate`` fed :data:`N_CHUNKS` chunks by this
    process; what it published of them, the chunks, and the reference estimates."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    est = subprocess.Popen(
        [*gyro_node_command("gyro-estimator"), "--listen", ep, "--params",
         str(settled_set5_file), "--gyro-id", GYRO, "--fold-check", "index",
         "--status-period", "0.3", "--node-name", "est-rb", "--per-estimate-rate"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = None
    try:
        session = session_when_listening(ep, est)
        out = Outputs()
        subs = [session.declare_subscriber(f"gyro/{GYRO}/{leaf}", out.on_sample)
                for leaf in ("rates", "rate", "status")]
        # publish times from now: the chunks are fresh to the node
        chunks = encoded_chunks(settled_set5, publish_time=time.time())
        reference = estimates_per_chunk(settled_set5, chunks, {})
        total = sum(map(len, reference))
        pub = session.declare_publisher(f"gyro/{GYRO}/signals",
                                        reliability=zenoh.Reliability.RELIABLE,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_for(lambda: pub.matching_status.matching, 30.0), "no subscriber"
        for payload, att in chunks:
            pub.put(payload, attachment=att)
        assert wait_for(lambda: out.counts() == (total, total, total), 60.0), (
            out.counts(), total, out.errors)
        yield out, chunks, reference
        pub.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        stop_process(est, 10)
        if session is not None:
            session.close()


def test_node_publishes_one_batch_per_chunk_with_estimates(node_outputs: Any) -> None:
    """One ``gyro/rb/rates`` sample per chunk that completed estimates: its rows are
    that chunk's estimates (each :func:`rate_message` of the same chunk stepped here),
    its attachment carries that chunk's publish time; the status counts estimates."""
    out, chunks, reference = node_outputs
    assert out.errors == []
    with_estimates = [k for k, e in enumerate(reference) if e]
    assert len(with_estimates) >= N_CHUNKS - 1
    assert len(out.batches) == len(with_estimates)
    publish_times = [decode_signals(p, a).publish_time_unix_s for p, a in chunks]
    for (t_chunk, rows), k in zip(sorted(out.batches, key=lambda b: b[1][0].seq),
                                  with_estimates, strict=True):
        assert {r.seq for r in rows} == {k}
        assert t_chunk == publish_times[k]
        assert rows == [rate_message(e).message for e in reference[k]], k


def test_per_estimate_rate_repeats_every_row_alone(node_outputs: Any) -> None:
    """With ``--per-estimate-rate`` every row of every batch is also one
    ``gyro/rb/rate`` sample, equal to it and with its batch's chunk time."""
    out, _, _ = node_outputs
    batched = sorted(((t, r) for t, rows in out.batches for r in rows),
                     key=lambda x: (x[1].seq, x[1].t))
    singles = sorted(out.singles, key=lambda x: (x[1].seq, x[1].t))
    assert singles == batched
