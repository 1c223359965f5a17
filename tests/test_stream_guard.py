"""The stream guard (gyro_ident.protocol.stream): forged, replayed and restarted streams."""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import given, settings
from hypothesis import strategies as st

from gyro_ident.protocol.stream import GuardConfig, StreamState, Verdict, guard

N, DT = 1000, 0.01  # samples per chunk, sample interval (s): a chunk lasts 10 s of t0


@dataclass(frozen=True)
class H:
    seq: int
    t0: float
    stream_epoch: int | None = 7
    dt: float = DT
    time_unit: str = "s"
    count: int = N


def real(seq: int, epoch: int | None = 7) -> H:
    return H(seq, seq * N * DT, epoch)


def feed(chunks: list[tuple[H, float]], owner: int | None = None,
         state: StreamState | None = None) -> tuple[StreamState, list[Verdict]]:
    st = state or StreamState()
    out = []
    for h, now in chunks:
        st, v = guard(st, h, now, owner, GuardConfig())
        out.append(v)
    return st, out


def test_a_contiguous_stream_is_accepted() -> None:
    st, vs = feed([(real(k), 0.1 * k) for k in range(5)])
    assert all(v.accept and v.kind is None for v in vs)
    assert st.current is not None and st.current.next_seq == 5


def test_a_plausible_gap_is_accepted_an_implausible_jump_is_not() -> None:
    st, _ = feed([(real(0), 0.0), (real(1), 0.1)])
    _, (gap,) = feed([(real(5), 0.2)], state=st)
    assert gap.accept  # 3 chunks missing, t0 moved by 4 chunks: the time base allows it
    forged = H(2**63, real(2).t0)  # the seq of the attack, t0 of the next real chunk
    st2, (v,) = feed([(forged, 0.2)], state=st)
    assert not v.accept and v.kind == "implausible_seq"
    assert st2.current == st.current  # refused: the stream state did not move
    _, vs = feed([(real(k), 0.2 + 0.1 * k) for k in range(2, 6)], state=st2)
    assert all(v.accept for v in vs)  # the real stream goes on undisturbed


def test_replayed_chunks_with_shifted_seq_are_not_believed() -> None:
    st, _ = feed([(real(k), 0.1 * k) for k in range(3)])
    shifted = H(3 + 1000, real(3).t0)  # seq + 1000, time base of the real chunk
    _, (v,) = feed([(shifted, 0.35)], state=st)
    assert not v.accept and v.kind == "implausible_seq"


def test_interleaved_second_source_is_conflicting_never_mixed() -> None:
    st, _ = feed([(real(0), 0.0)])
    kinds = []
    for k in range(1, 10):
        st, (v,) = feed([(real(k), 0.1 * k)], state=st)
        assert v.accept
        st, (f,) = feed([(H(k, real(k).t0, stream_epoch=99), 0.1 * k + 0.01)], state=st)
        assert not f.accept
        kinds.append(f.kind)
    assert set(kinds) == {"conflicting_sources"}


def test_restarted_publisher_with_new_epoch_is_a_new_stream_after_silence() -> None:
    st, _ = feed([(real(k), 0.1 * k) for k in range(5)])
    st, (v,) = feed([(real(0, epoch=8), 0.4 + 2.0)], state=st)  # 2 s later, epoch 8, seq 0
    assert v.accept and v.new_stream and v.kind == "stream_switch"
    st, (v2,) = feed([(real(1, epoch=8), 2.5)], state=st)
    assert v2.accept and not v2.new_stream


def test_version1_replay_after_silence_needs_corroboration() -> None:
    st, _ = feed([(real(k, None), 0.1 * (k - 200)) for k in range(200, 205)])
    vs = []
    for k in range(3):  # the recording from seq 0, 5 s after the stream stopped
        st, v = guard(st, real(k, None), 5.0 + 0.1 * k)
        vs.append(v)
    assert [v.accept for v in vs] == [False, False, True]
    assert vs[0].kind == "out_of_order" and vs[2].new_stream
    st, v = guard(st, real(3, None), 5.3)
    assert v.accept and not v.new_stream


def test_owner_epoch_wins_at_once_and_others_are_refused() -> None:
    st, _ = feed([(real(0, epoch=99), 0.0)])  # a forger got in first
    st, (v,) = feed([(real(0, epoch=7), 0.01)], owner=7, state=st)
    assert v.accept and v.new_stream
    st, (f,) = feed([(real(1, epoch=99), 0.02)], owner=7, state=st)
    assert not f.accept and f.kind == "conflicting_sources"
    _, (ok,) = feed([(real(1, epoch=7), 0.03)], owner=7, state=st)
    assert ok.accept


def test_duplicates_and_out_of_order_are_classified() -> None:
    st, _ = feed([(real(k), 0.1 * k) for k in range(4)])
    _, (d,) = feed([(real(3), 0.5)], state=st)
    _, (o,) = feed([(real(1), 0.5)], state=st)
    assert (d.kind, o.kind) == ("duplicate", "out_of_order")


def test_a_copied_owner_epoch_gets_no_shortcut() -> None:
    st, _ = feed([(real(k), 0.1 * k) for k in range(3)], owner=7)
    forged = H(2**63, real(3).t0)  # epoch 7 copied from the real chunks
    st, (v,) = feed([(forged, 0.35)], owner=7, state=st)
    assert not v.accept and v.kind == "implausible_seq"
    _, (ok,) = feed([(real(3), 0.4)], owner=7, state=st)
    assert ok.accept and not ok.new_stream



PERIOD_S = 0.0128  # a real chunk's arrival interval (256 samples at 20 kS/s)
RECOVERY_S = 2.0  # the real stream owns the gyro again this long after the last forgery


def refused_after_recovery(forged: list[tuple[H, float]], n_real: int,
                           owner: int | None = None, epoch: int | None = 7) -> list[int]:
    """Seqs of real chunks refused more than RECOVERY_S after the last forged chunk, the
    real stream (seq k at k·PERIOD_S) and ``forged`` (chunk, arrival) interleaved."""
    events = [(real(k, epoch), PERIOD_S * k, True) for k in range(n_real)]
    events += [(h, now, False) for h, now in forged]
    events.sort(key=lambda e: e[1])
    state = StreamState()
    last_forged = max((now for _, now in forged), default=0.0)
    refused = []
    for h, now, is_real in events:
        state, v = guard(state, h, now, owner, GuardConfig())
        if is_real and now > last_forged + RECOVERY_S and not v.accept:
            refused.append(h.seq)
    return refused


def test_two_forged_chunks_do_not_silence_the_gyro() -> None:
    """The attack that locked main: seq + 1000 with a plausible t0 (accepted as a gap),
    its successor 0.3 s later, the real stream throughout. Once the forgery stops, the
    real chunks take over after ``silence_s`` and are accepted from then on."""
    t = PERIOD_S * 10 + 0.001
    forged = [(H(1010, real(1010).t0), t), (H(1011, real(1011).t0), t + 0.3)]
    n_real = 400  # 5.1 s of the real stream
    assert refused_after_recovery(forged, n_real) == []
    assert refused_after_recovery(forged, n_real, owner=7) == []


def _interleave(forged: list[tuple[H, float]], n_real: int
                ) -> list[tuple[H, float, bool, Verdict]]:
    """(chunk, arrival, real?, verdict) of the real stream (seq k at k·PERIOD_S) with
    ``forged`` interleaved."""
    events = sorted([(real(k), PERIOD_S * k, True) for k in range(n_real)]
                    + [(h, now, False) for h, now in forged], key=lambda e: e[1])
    state, out = StreamState(), []
    for h, now, is_real in events:
        state, v = guard(state, h, now, None, GuardConfig())
        out.append((h, now, is_real, v))
    return out


def test_a_forged_jump_is_refuted_by_the_next_real_chunk() -> None:
    """The two-chunk lock again, from the real stream's side: the real chunk after each
    forged jump continues the chain before it, so the guard reverts (the caller restores
    its pipeline state) and counts the jump; no real chunk is refused, none restarts."""
    t = PERIOD_S * 10 + 0.001
    forged = [(H(1010, real(1010).t0), t), (H(1011, real(1011).t0), t + 0.3)]
    out = _interleave(forged, 100)
    real_verdicts = [(h.seq, v) for h, _, is_real, v in out if is_real]
    assert all(v.accept for _, v in real_verdicts)
    assert not any(v.new_stream for _, v in real_verdicts)  # the pipeline goes on
    reverts = [(seq, v.kind) for seq, v in real_verdicts if v.revert]
    # the first real chunk after each forged one (the second is a jump from seq 34 now)
    assert reverts == [(11, "conflicting_sources"), (34, "conflicting_sources")]
    fake = [v for h, _, is_real, v in out if not is_real]
    assert all(v.accept and v.snapshot for v in fake)  # believed, the state before kept


def test_a_real_gap_is_kept_and_its_pre_gap_chain_expires() -> None:
    """Chunks 5–9 lost: the jump is believed with a snapshot, the stream goes on from it,
    and ``silence_s`` after the last chunk before the gap nothing can refute it."""
    st, _ = feed([(real(k), PERIOD_S * k) for k in range(5)])
    st, (v,) = feed([(real(10), PERIOD_S * 10)], state=st)
    assert v.accept and v.snapshot and not v.revert
    assert st.pre_gap is not None and st.pre_gap.next_seq == 5
    late = GuardConfig().silence_s + PERIOD_S * 4 + 0.01
    st, vs = feed([(real(k), PERIOD_S * k) for k in range(11, 15)] + [(real(15), late)],
                  state=st)
    assert all(v.accept and not v.snapshot and not v.revert for v in vs)
    assert st.pre_gap is None
    _, (old,) = feed([(real(5), late + 0.01)], state=st)  # a lost chunk, copied later
    assert not old.accept and not old.revert and old.kind == "out_of_order"


def test_a_small_jump_is_not_refuted() -> None:
    """Seq 5 arriving after seq 6 (a jump of one chunk, under ``refute_jump``): refused
    as ``out_of_order``, the stream goes on from 6; a forged jump that small costs the
    real stream at most that many chunks."""
    st, _ = feed([(real(k), PERIOD_S * k) for k in range(5)])
    st, (v6,) = feed([(real(6), PERIOD_S * 6)], state=st)
    assert v6.accept and not v6.snapshot and st.pre_gap is None
    st, (v5,) = feed([(real(5), PERIOD_S * 6 + 0.001)], state=st)
    assert not v5.accept and v5.kind == "out_of_order"
    _, (v7,) = feed([(real(7), PERIOD_S * 7)], state=st)
    assert v7.accept and not v7.revert


def test_a_forged_continuation_of_a_real_gap_is_overtaken_at_once() -> None:
    """The attacker waits for a real loss (chunks 5–9) and sends chunk 5 after it: the
    guard reverts to the forgery, but the next real chunk is a plausible jump from it and
    is accepted: no real chunk is refused."""
    t_fake = PERIOD_S * 10 + 0.001
    events = sorted([(real(k), PERIOD_S * k, True) for k in range(40) if not 5 <= k < 10]
                    + [(H(5, real(5).t0), t_fake, False)], key=lambda e: e[1])
    state, out = StreamState(), []
    for h, now, is_real in events:
        state, v = guard(state, h, now, None, GuardConfig())
        out.append((is_real, v))
    assert next(v for is_real, v in out if not is_real).revert
    assert all(v.accept and not v.new_stream for is_real, v in out if is_real)


_EPOCHS = st.sampled_from([7, 8, None, 2**64 - 1])


@st.composite
def forgeries(draw: st.DrawFn) -> list[tuple[H, float]]:
    """Runs of forged chunks over the first 2 s, each run a chain of its own (consecutive
    seqs, continuing t0): a first seq near or far from the real one, a t0 on the real
    time base (plausible) or anywhere, any epoch, chunk length and sample interval, the
    chunks of a run 0 to 0.5 s apart."""
    out = []
    for _ in range(draw(st.integers(1, 8))):
        now = draw(st.floats(0.0, 2.0))
        k = int(now / PERIOD_S)
        seq = draw(st.one_of(st.integers(max(k - 3, 0), k + 3), st.integers(0, 2**62),
                             st.integers(k, k + 5000)))
        t0 = draw(st.one_of(st.just(seq * N * DT), st.floats(-1e9, 1e9)))
        epoch, dt = draw(_EPOCHS), draw(st.sampled_from([DT, DT / 2, 1.0]))
        count = draw(st.integers(1, 2 * N))
        for i in range(draw(st.integers(1, 5))):
            out.append((H(seq + i, t0 + i * count * dt, epoch, dt, "s", count), now))
            now = min(now + draw(st.floats(0.0, 0.5)), 2.0)
    return out


@given(forged=forgeries(), owner=st.sampled_from([None, 7]),
       epoch=st.sampled_from([7, None]))
@settings(max_examples=300, deadline=None)
def test_no_forgery_holds_the_gyro_once_it_stops(forged: list[tuple[H, float]],
                                                  owner: int | None,
                                                  epoch: int | None) -> None:
    """Random interleavings of a real stream (v2 epoch 7, or v1) and forged chunks, then
    the real stream alone: every real chunk from RECOVERY_S after the last forgery on is
    accepted (the owner's epoch known or not)."""
    if epoch is None and owner is not None:
        owner = None  # a v1 stream has no owner epoch
    assert refused_after_recovery(forged, 400, owner, epoch) == []
