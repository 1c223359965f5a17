"""The estimator node's gyro lifecycle without Zenoh (gyro_ident/nodes/registry.py):
admission within ``max_gyros``, displacement of uncorroborated ids, early models kept
for a first chunk or dropped with their token, take-over of a parked gyro, expiry."""

from __future__ import annotations

import ast
import dataclasses
from dataclasses import replace
from pathlib import Path

from gyro_ident.estimator.pipeline import EstimatorConfig
from gyro_ident.nodes.registry import GyroRegistry
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.params import preset

CONFIG = EstimatorConfig(params=preset("SET5"))


def _registry(max_gyros: int = 2, keyed: tuple[str, ...] = (),
              configured: bool = True) -> GyroRegistry:
    return GyroRegistry(max_gyros, 60.0, lambda: CONFIG if configured else None, set(keyed))


def test_first_chunks_are_admitted_up_to_the_limit_then_refused() -> None:
    reg = _registry()
    a = reg.admit("a", 0.0, 1.0)
    assert a.book is not None and a.book.config is CONFIG and a.book.last_chunk_s == 1.0
    assert reg.admit("b", 0.0, 2.0).book is not None
    assert reg.full()
    refused = reg.admit("c", 0.0, 3.0)
    assert refused.book is None and refused.evicted is None
    assert set(reg.gyros) == {"a", "b"}


def test_a_corroborated_newcomer_displaces_the_quietest_uncorroborated_gyro() -> None:
    reg = _registry(keyed=("k",))
    reg.admit("a", 0.0, 5.0)
    reg.admit("b", 0.0, 1.0)  # b sent least recently
    reg.alive("t", True, 0.0)  # t has a liveliness token
    ad = reg.admit("t", 0.0, 6.0)
    assert ad.book is not None and ad.evicted is not None and ad.evicted.gyro_id == "b"
    ad = reg.admit("k", 0.0, 7.0)  # verified under a key: corroborated as well
    assert ad.evicted is not None and ad.evicted.gyro_id == "a"
    assert set(reg.gyros) == {"t", "k"}
    reg.alive("u", True, 0.0)
    assert reg.admit("u", 0.0, 8.0).book is None  # every served gyro is corroborated


def test_an_early_model_is_kept_for_the_first_chunk() -> None:
    reg = _registry(configured=False)
    g = reg.early_book("a", 1.0)
    assert g is not None and g.config is None and "params_conflict" in g.logged
    g.config = CONFIG
    reg.configured_early(g)
    assert g.logged == set() and g.log_budget is reg.log_budget
    ad = reg.admit("a", 10.0, 2.0)
    assert ad.book is g and g.config is CONFIG and not ad.early_model_dropped
    assert "a" not in reg.early


def test_an_early_model_goes_with_a_token_that_left_before_the_chunk_was_sent() -> None:
    reg = _registry(configured=False)
    for gid in ("gone", "late"):
        g = reg.early_book(gid, 1.0)
        assert g is not None
        g.config = CONFIG
        reg.alive(gid, False, 100.0)
    ad = reg.admit("gone", 101.0, 2.0)  # sent after the token went away: someone new
    assert ad.early_model_dropped and ad.book is not None and ad.book.config is None
    ad = reg.admit("late", 99.0, 2.0)  # sent before: the simulator that answered
    assert not ad.early_model_dropped and ad.book is not None and ad.book.config is CONFIG


def test_early_books_share_the_limit_with_the_served_ones() -> None:
    reg = _registry(configured=False)
    reg.admit("a", 0.0, 1.0)
    assert reg.early_book("b", 1.0) is not None
    assert reg.early_book("c", 1.0) is None
    assert not reg.room_ahead("c") and not reg.room_ahead("a")


def test_a_parked_gyro_is_taken_over_with_a_fresh_segment_and_its_counters() -> None:
    reg = _registry()
    ad = reg.admit("a", 0.0, 1.0)
    assert ad.book is not None
    ad.book.state = replace(ad.book.state, last_seq=41,
                            counters=ad.book.state.counters.bump(restarts=1))
    ad.book.backlog.append((None, 0.0))  # type: ignore[arg-type]
    reg.park("a")
    assert "a" in reg.parked and "a" not in reg.gyros and reg.parked["a"].backlog == []
    back = reg.admit("a", 0.0, 2.0)
    assert back.taken_over and back.book is ad.book
    assert back.book.state.last_seq != 41 and back.book.state.counters.restarts == 1
    reg.park("never-served")  # parked ahead of any chunk: a fresh entry
    assert reg.parked["never-served"].config is CONFIG


def test_parked_gyros_are_bounded() -> None:
    reg = _registry(max_gyros=2)
    for gid in ("a", "b", "c"):
        reg.park(gid)
    assert list(reg.parked) == ["b", "c"]


def test_liveliness_decides_what_to_ask() -> None:
    reg = _registry(max_gyros=1)
    assert reg.alive("a", True, 0.0) == "request"  # ahead of its first chunk
    assert "a" in reg.vouchers
    reg.admit("a", 0.0, 1.0)
    reg.gyros["a"].owner_epoch = 7
    assert reg.alive("a", True, 0.0) == "refresh"  # a new owner, maybe
    assert reg.alive("b", True, 0.0) is None  # no slot
    assert reg.alive("a", False, 0.0) is None
    assert reg.gyros["a"].owner_epoch is None and "a" not in reg.vouchers


def test_quiet_gyros_expire() -> None:
    reg = _registry(max_gyros=3, configured=False)
    reg.admit("old", 0.0, 0.0)
    reg.admit("new", 0.0, 50.0)
    assert reg.early_book("early", 0.0) is not None
    gone = reg.expire(61.0)
    assert gone.early == ("early",)
    assert [(g.gyro_id, quiet) for g, quiet in gone.served] == [("old", 61.0)]
    assert set(reg.gyros) == {"new"} and not reg.early


def _book_writes(source: str, fields: set[str]) -> list[str]:
    """``x.<field> = …`` (or ``+=``, or an append) of a GyroBook field on anything but
    ``self``: a write of a book from outside its class."""
    found = []
    for node in ast.walk(ast.parse(source)):
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = [t for tgt in node.targets
                       for t in (tgt.elts if isinstance(tgt, ast.Tuple) else [tgt])]
        elif isinstance(node, ast.AugAssign):
            targets = [node.target]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr in ("append", "clear", "pop", "update")):
            targets = [node.func.value]
        for t in targets:
            if (isinstance(t, ast.Attribute) and t.attr in fields
                    and not (isinstance(t.value, ast.Name) and t.value.id == "self")):
                found.append(f"{node.lineno}: {ast.unparse(t)}")
    return found


def test_a_book_is_written_by_its_own_methods_only() -> None:
    """Each GyroBook field has one owner: nodes/stepping.py, where GyroBook lives."""
    fields = {f.name for f in dataclasses.fields(GyroBook)}
    nodes = Path(__file__).resolve().parents[1] / "gyro_ident" / "nodes"
    offenders = {p.name: w for p in sorted(nodes.glob("*.py")) if p.name != "stepping.py"
                 and (w := _book_writes(p.read_text(encoding="utf-8"), fields))}
    assert offenders == {}
    assert _book_writes("g.dirty = True\nself.config = 1\nb.backlog.append(x)\n",
                        fields) == ["1: g.dirty", "3: b.backlog"]
