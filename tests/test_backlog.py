"""The byte budget of the chunks waiting for parameters (gyro_ident.nodes.backlog), pure.

A hostile publisher can send chunks of ids whose parameters query never ends; the
backlogs they fill are bounded per gyro (256 chunks, a quarter of the budget) and for all
gyros together (a quarter of ``--queue-bytes``). The counts below follow from the sizes.
"""

from __future__ import annotations

import numpy as np

from gyro_ident.estimator.pipeline import initial_state
from gyro_ident.nodes.backlog import MAX_CHUNKS, BacklogBudget
from gyro_ident.nodes.stepping import GyroBook, chunk_bytes
from gyro_ident.protocol.stream import StreamState
from gyro_ident.protocol.wire import decode_signals, encode_signals

KIB = 1024


def _chunk(gid: str, seq: int, samples: int):  # type: ignore[no-untyped-def]
    x = np.ones(samples)
    payload, att = encode_signals(gyro_id=gid, seq=seq, t0=float(seq), dt=1e-3,
                                  time_unit="tau", drive=x, sense=x, p=1.0, dtype="float64")
    return decode_signals(payload, att)


def _fill(budget: BacklogBudget, g: GyroBook, samples: int, tries: int) -> int:
    held = 0
    for seq in range(tries):
        c = _chunk(g.gyro_id, seq, samples)
        if budget.room(g, chunk_bytes(c)):
            g.hold(c, 0.0, StreamState())
            held += 1
    return held


def test_backlogs_stay_within_their_share_of_the_queue() -> None:
    books: dict[str, GyroBook] = {}
    now = [0.0]
    budget = BacklogBudget(queue_bytes=4096 * KIB, book_of=books.get,  # budget 1 MiB
                           clock=lambda: now[0], recount_s=0.5)
    assert budget.budget == 1024 * KIB
    # 64 KiB chunks (4096 float64 samples per channel): a quarter of the budget, 256 KiB,
    # is 4 of them per gyro; the budget, 16 of them over every gyro
    held = []
    for i in range(6):
        g = books.setdefault(f"g{i}", GyroBook(gyro_id=f"g{i}", state=initial_state(f"g{i}")))
        held.append(_fill(budget, g, 4096, 10))
    assert held == [4, 4, 4, 4, 0, 0]
    assert sum(b.backlog_bytes for b in books.values()) == 1024 * KIB
    # a backlog taken (its parameters came) frees its share for another gyro: at the
    # next recount, at most every 0.5 s (until then its bytes still count)
    assert len(books["g0"].take_backlog()) == 4 and books["g0"].backlog_bytes == 0
    assert _fill(budget, books["g4"], 4096, 10) == 0
    now[0] += 0.5
    assert _fill(budget, books["g4"], 4096, 10) == 4
    # a forgotten book frees its share as well
    del books["g1"]
    now[0] += 0.5
    assert _fill(budget, books["g5"], 4096, 10) == 4
    # and a gyro's own backlog is always counted as it is
    books["g5"].take_backlog()
    assert _fill(budget, books["g5"], 4096, 10) == 4


def test_small_chunks_stop_at_the_chunk_count() -> None:
    books: dict[str, GyroBook] = {}
    budget = BacklogBudget(queue_bytes=1 << 30, book_of=books.get)
    g = books.setdefault("g", GyroBook(gyro_id="g", state=initial_state("g")))
    assert _fill(budget, g, 16, MAX_CHUNKS + 10) == MAX_CHUNKS
    assert g.backlog_bytes == MAX_CHUNKS * 2 * 16 * 8


def test_chunks_dropped_with_their_stream_are_counted() -> None:
    """A new stream taking over (or the gyro parked) drops the chunks still waiting for
    parameters: each is counted as ``no_params``, none vanishes."""
    from gyro_ident.nodes.stepping import take_verdict
    from gyro_ident.protocol.stream import Verdict

    g = GyroBook(gyro_id="g", state=initial_state("g"))
    for seq in range(20):
        g.hold(_chunk("g", seq, 100), 0.0, StreamState())
    assert take_verdict(g, Verdict(True, "stream_switch", new_stream=True), StreamState())
    assert (g.backlog, g.backlog_bytes) == ([], 0)
    assert g.faults()["no_params"] == 20
    g.hold(_chunk("g", 0, 100), 0.0, StreamState())
    g.new_segment(drop_backlog=True, reset_stream=True)  # as GyroRegistry.park does
    assert g.faults()["no_params"] == 21
