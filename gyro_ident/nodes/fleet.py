"""Fleet membership of one ``gyro-estimator --fleet`` process, over Zenoh liveliness.

The member declares the liveliness token ``gyro/estimator/<node>/alive``, declares a
liveliness subscriber on ``gyro/estimator/*/alive`` and then asks a liveliness get on the
same key expression (bounded by ``settle_s``) for the tokens that existed before it
joined. Until that get has ended, and a grace period after it (0.3 s: time for the
others to see the new token and release its gyros), the member owns nothing (so a starting
estimator does not claim gyros another member still serves); afterwards
:meth:`FleetMember.owns` answers with the rendezvous assignment of
:mod:`gyro_ident.offline.assignment` over the live set (itself included).

A member that dies (SIGKILL, crash, lost link) loses its token when its session's link
to the router or peers closes (at once for a killed process on the same host; after the
Zenoh lease, 10 s by default, for a silent network partition); every survivor then
computes the new owners of its gyros and takes them over. The subscriber's PUT and
DELETE samples are the fast path; every ``reconcile_s`` (2 s) the member asks the
liveliness get again and reconciles its view with the tokens that answer
(:func:`reconciled`), so that a DELETE the subscriber never received (seen once in the
suite under load: a killed member's gyros were never taken over) costs one period, not
the gyros. The estimator loop
(:mod:`gyro_ident.nodes.estimator`) consults the member through :class:`FleetGate` and
starts a fresh segment for a gyro it takes over.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import zenoh

from gyro_ident.nodes.estimator import EstimatorNode, NodeSettings
from gyro_ident.offline.assignment import owner as hrw_owner
from gyro_ident.protocol.keys import (
    ESTIMATOR_ALIVE_PATTERN,
    estimator_alive_key,
    member_from_alive_key,
)

__all__ = ["FleetGate", "FleetMember", "fleet_estimator", "reconciled"]

log = logging.getLogger(__name__)

#: Most gyro ids whose owner is cached per membership view.
_CACHE_MAX = 1 << 16
#: How long the last sample of a member that left is remembered, s.
_SAMPLE_MEMORY_S = 60.0


def reconciled(members: set[str], node: str, answered: set[str],
               last_sample: dict[str, tuple[bool, float]], get_started_s: float) -> set[str]:
    """The live members after a liveliness get (pure).

    Parameters
    ----------
    members
        The members as the subscriber's samples left them (``node`` included).
    node
        This member.
    answered
        The members whose token answered the get.
    last_sample
        Per member, its last subscriber sample: (PUT, arrival on the caller's monotonic
        clock).
    get_started_s
        When the get was sent.

    Returns
    -------
    set of str
        ``members`` without those that did not answer although no sample of theirs came
        after the get was sent (a token alive when the get started answers it), with
        those that answered unless a DELETE of theirs came after it; ``node`` always in.
    """
    def after_start(m: str) -> tuple[bool, float] | None:
        got = last_sample.get(m)
        return got if got is not None and got[1] >= get_started_s else None

    stale = {m for m in members - answered if m != node and after_start(m) is None}
    new = {m for m in answered - members if (after_start(m) or (True, 0.0))[0]}
    return (members - stale) | new | {node}


class FleetMember:
    """This process's view of the estimator fleet (thread-safe).

    Parameters
    ----------
    session
        Open Zenoh session of the estimator.
    node
        This member's name (unique in the fleet): its token is
        ``gyro/estimator/<node>/alive``.
    settle_s
        Bound of the initial liveliness get.
    grace_s
        Wait after the get before serving, so that the members that served this
        member's gyros until now have seen its token and released them (the handover
        is a short pause in the estimates rather than a double).
    reconcile_s
        Period of the liveliness get that reconciles the view (:func:`reconciled`).
    """

    def __init__(self, session: zenoh.Session, node: str, settle_s: float = 1.0,
                 grace_s: float = 0.3, reconcile_s: float = 2.0) -> None:
        self.node = node
        self.settle_s = settle_s
        self._lock = threading.Lock()
        self._members: set[str] = {node}
        self._last_sample: dict[str, tuple[bool, float]] = {}
        self._ready = False
        #: (live members, gyro id -> owner, "" for none): replaced whole on a change.
        self._view: tuple[frozenset[str], dict[str, str]] = (frozenset(self._members), {})
        #: Incremented on every membership change.
        self.generation = 0
        self._entities: list[Any] = []
        self._liveliness = session.liveliness()
        self._entities.append(self._liveliness.declare_token(estimator_alive_key(node)))
        self._entities.append(self._liveliness.declare_subscriber(ESTIMATOR_ALIVE_PATTERN,
                                                                  self._on_token))
        for member in self._ask() or ():
            self._change(estimator_alive_key(member), True)
        time.sleep(grace_s)
        with self._lock:
            self._view = (frozenset(self._members), {})
            self._ready = True
        log.info("fleet: %s joined; members %s", node, sorted(self._members))
        self._closed = threading.Event()
        self._reconciler = threading.Thread(target=self._reconcile_every, args=(reconcile_s,),
                                            name="fleet-reconcile", daemon=True)
        self._reconciler.start()

    def _ask(self) -> set[str] | None:
        """The members whose token answers a liveliness get (None: the get failed)."""
        answered: set[str] = set()
        done = threading.Event()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                member = member_from_alive_key(str(reply.ok.key_expr))
                if member is not None:
                    answered.add(member)

        try:
            self._liveliness.get(ESTIMATOR_ALIVE_PATTERN,
                                 zenoh.handlers.Callback(on_reply, done.set),
                                 timeout=self.settle_s)
        except Exception as err:  # no answer is the same as an empty fleet
            log.warning("fleet: liveliness get failed: %s", err)
            return None
        if not done.wait(self.settle_s + 1.0):
            return None
        return answered

    def _reconcile_every(self, period_s: float) -> None:
        """Every ``period_s``: the view reconciled with a liveliness get."""
        while not self._closed.wait(period_s):
            started = time.monotonic()
            answered = self._ask()
            if answered is None or self._closed.is_set():
                continue
            with self._lock:
                before = set(self._members)
                after = reconciled(before, self.node, answered, self._last_sample, started)
                # bounded: a member's last sample is kept while it is live or recent
                self._last_sample = {m: v for m, v in self._last_sample.items()
                                     if m in after or v[1] >= started - _SAMPLE_MEMORY_S}
                if after == before:
                    continue
                self._members = after
                self.generation += 1
                self._view = (frozenset(after), {})
            log.info("fleet: reconciled with the liveliness get: %s left, %s joined; "
                     "members %s", sorted(before - after) or "none",
                     sorted(after - before) or "none", sorted(after))

    def _on_token(self, sample: zenoh.Sample) -> None:
        self._change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _change(self, key: str, alive: bool) -> None:
        member = member_from_alive_key(key)
        if member is None or member == self.node:
            return
        with self._lock:
            before = set(self._members)
            self._last_sample[member] = (alive, time.monotonic())
            if alive:
                self._members.add(member)
            else:
                self._members.discard(member)
            if self._members != before:
                self.generation += 1
                self._view = (frozenset(self._members), {})
                members = sorted(self._members)
            else:
                return
        log.info("fleet: member %s %s; members %s", member, "joined" if alive else "left",
                 members)

    @property
    def ready(self) -> bool:
        """True once the initial liveliness get has ended."""
        return self._ready

    def members(self) -> list[str]:
        """The live members as this process sees them (sorted, itself included)."""
        with self._lock:
            return sorted(self._members)

    def owner(self, gyro_id: str) -> str | None:
        """The member that serves ``gyro_id`` in this process's view.

        Read without the lock (the callback and the worker ask for every chunk): a change
        of the membership replaces ``_view`` (members and their owner cache) by a new
        pair in one assignment, so a reader sees the old or the new view, never a mix.
        """
        members, cache = self._view
        found = cache.get(gyro_id)
        if found is None:
            found = hrw_owner(gyro_id, members) or ""
            if len(cache) < _CACHE_MAX:  # bounded under a flood of ids
                cache[gyro_id] = found
        return found or None

    def owns(self, gyro_id: str) -> bool:
        """True when this process serves ``gyro_id`` (False until the initial get ended)."""
        return self._ready and self.owner(gyro_id) == self.node

    def close(self) -> None:
        """Stop reconciling; undeclare the token and the subscriber (the session's close
        does it as well)."""
        self._closed.set()
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("fleet: undeclare failed: %s", err)
        self._entities = []
        time.sleep(0.01)


class FleetGate:
    """The :class:`~gyro_ident.nodes.estimator.GyroGate` of a fleet member.

    Ready once the member's initial liveliness get has ended; serves the gyros the
    rendezvous assignment over the live members gives this member. The node does the
    rest through the gate (see :class:`~gyro_ident.nodes.estimator.GyroGate`): a chunk of
    a gyro this member does not serve is dropped before decoding (counted in
    ``not_served``) and no parameters are asked for it; a gyro that moves to another
    member is released (a last status ``released``, ``rate/last`` withdrawn); a gyro
    taken over starts a fresh segment, so no estimate spans the handover, and counts
    ``takeover`` on its status.
    """

    def __init__(self, member: FleetMember) -> None:
        self.member = member

    def ready(self) -> bool:
        """True once the fleet is known."""
        return self.member.ready

    def serves(self, gyro_id: str) -> bool:
        """True when the assignment gives ``gyro_id`` to this member."""
        return self.member.owns(gyro_id)

    def describe(self, gyro_id: str) -> str:
        """The owner of ``gyro_id`` and the live members."""
        return f"owner {self.member.owner(gyro_id)}, members {self.member.members()}"

    def close(self) -> None:
        """Withdraw the member's token."""
        self.member.close()


def fleet_estimator(session: zenoh.Session, settings: NodeSettings,
                    settle_s: float = 1.0) -> EstimatorNode:
    """An :class:`EstimatorNode` that serves only the gyros the fleet assigns to it."""
    return EstimatorNode(session, settings, FleetGate(FleetMember(session, settings.node,
                                                                  settle_s)))
