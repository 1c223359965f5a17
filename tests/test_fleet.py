"""Properties of the fleet assignment (gyro_ident.nodes.assignment), by brute force."""

from __future__ import annotations

import hashlib

from hypothesis import given, settings
from hypothesis import strategies as st

from gyro_ident.nodes.assignment import assign, moved, owner, weight
from gyro_ident.protocol.keys import (
    estimator_alive_key,
    gyro_from_alive_key,
    gyro_from_signals_key,
    member_from_alive_key,
)

names = st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=12)
gyro_sets = st.sets(names, min_size=1, max_size=60)
member_sets = st.sets(names, min_size=1, max_size=8)


def test_weight_is_blake2b_of_member_nul_gyro() -> None:
    # independent computation of the documented hash
    h = hashlib.blake2b(b"est-1\x00g7", digest_size=8).hexdigest()
    assert weight("est-1", "g7") == int(h, 16)
    assert weight("est-1", "g7") != weight("g7", "est-1")


@settings(max_examples=300, deadline=None)
@given(gyros=gyro_sets, members=member_sets)
def test_every_gyro_exactly_one_live_owner_of_max_weight(gyros: set[str],
                                                         members: set[str]) -> None:
    a = assign(gyros, members)
    assert set(a) == gyros
    for g, m in a.items():
        assert m in members
        assert all(weight(m, g) >= weight(o, g) for o in members)


@settings(max_examples=300, deadline=None)
@given(gyros=gyro_sets, members=member_sets, data=st.data())
def test_leave_moves_only_the_leavers_gyros(gyros: set[str], members: set[str],
                                            data: st.DataObject) -> None:
    leaver = data.draw(st.sampled_from(sorted(members)))
    before = assign(gyros, members)
    after = assign(gyros, members - {leaver})
    assert moved(before, after) == {g for g, m in before.items() if m == leaver}
    if len(members) == 1:
        assert all(m is None for m in after.values())


@settings(max_examples=300, deadline=None)
@given(gyros=gyro_sets, members=member_sets, joiner=names)
def test_join_moves_gyros_only_to_the_joiner(gyros: set[str], members: set[str],
                                             joiner: str) -> None:
    before = assign(gyros, members)
    after = assign(gyros, members | {joiner})
    for g in moved(before, after):
        assert after[g] == joiner


def test_order_of_members_does_not_matter_and_empty_fleet_owns_nothing() -> None:
    gyros = [f"g{i}" for i in range(100)]
    assert assign(gyros, ["a", "b", "c"]) == assign(gyros, ["c", "a", "b", "a"])
    assert owner("g1", []) is None


def test_balance_of_100_gyros_over_two_members() -> None:
    # each member wins a gyro with probability 1/2: 100 gyros -> binomial(100, 1/2),
    # 6 sigma = 30 around 50
    a = assign([f"g{i}" for i in range(1, 101)], ["e1", "e2"])
    n1 = sum(1 for m in a.values() if m == "e1")
    assert 20 <= n1 <= 80


def test_alive_keys() -> None:
    assert estimator_alive_key("e1") == "gyro/estimator/e1/alive"
    assert member_from_alive_key("gyro/estimator/e1/alive") == "e1"
    assert member_from_alive_key("gyro/e1/alive") is None
    assert member_from_alive_key("gyro/estimator/e 1/alive") is None
    assert gyro_from_alive_key("gyro/g1/alive") == "g1"
    assert gyro_from_alive_key("gyro/estimator/e1/alive") is None
    assert gyro_from_alive_key("gyro/g1/signals") is None


def test_wildcard_keys_name_no_gyro() -> None:
    """Zenoh delivers a put or token on a key expression to every subscriber it
    intersects: ``gyro/g1/**`` reaches ``gyro/*/alive`` and ``gyro/*/signals``. Only the
    exact key names the gyro."""
    for wild in ("gyro/g1/**", "gyro/g1/*", "gyro/g1/s*", "gyro/g1/$*nals",
                 "gyro/g1/signals/**", "gyro/*/signals", "gyro/**"):
        assert gyro_from_signals_key(wild) is None, wild
        assert gyro_from_alive_key(wild.replace("signals", "alive")) is None, wild
    assert gyro_from_signals_key("gyro/g1/signals") == "g1"
    assert gyro_from_signals_key("gyro/sim/signals") is None  # a reserved id
    assert gyro_from_signals_key("gyro/g1/alive") is None
