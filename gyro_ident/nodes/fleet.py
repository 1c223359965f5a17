"""Fleet membership of one ``gyro-estimator --fleet`` process, over Zenoh liveliness.

The member declares the liveliness token ``gyro/estimator/<node>/alive``, declares a
liveliness subscriber on ``gyro/estimator/*/alive`` and then asks a liveliness get on the
same key expression (bounded by ``settle_s``) for the tokens that existed before it
joined. Until that get has ended, and a grace period after it (0.3 s: time for the
others to see the new token and release its gyros), the member owns nothing (so a starting
estimator does not claim gyros another member still serves); afterwards
:meth:`FleetMember.owns` answers with the rendezvous assignment of
:mod:`gyro_ident.nodes.assignment` over the live set (itself included).

A member that dies (SIGKILL, crash, lost link) loses its token when its session's link
to the router or peers closes (at once for a killed process on the same host; after the
Zenoh lease, 10 s by default, for a silent network partition); every survivor then
computes the new owners of its gyros and takes them over. A member whose node status
(``gyro/estimator/<node>/status``, every ``--status-period``) has been silent for
``heartbeat_s`` (10 s) counts as gone too, until its next status: in some suite runs a
survivor never received a killed member's liveliness DELETE and kept it, leaving its
gyros unserved. A token whose member has never been heard counts from the token's
arrival: a token alone (anyone may declare one) holds gyros for at most ``heartbeat_s``.

With a fleet key (``gyro-estimator --fleet --fleet-key FILE``, the same key file on every
member) each member signs its node status (:func:`gyro_ident.protocol.auth.sign_output`)
and counts another member only while that member's statuses verify under the key
(:func:`gyro_ident.protocol.auth.verify_output`, fresh within ``replay_window_s``): a
token never heard with a valid signature is not a member, and a status that does not
verify is refused (counted ``fleet_unauthenticated`` or ``fleet_replayed`` on the node
status). A keyed member starts serving ``status_wait_s`` after joining, once the other
members' signed statuses have had time to arrive. The estimator loop
(:mod:`gyro_ident.nodes.estimator`) consults the member through :class:`FleetGate` and
starts a fresh segment for a gyro it takes over.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any

import zenoh

from gyro_ident.nodes.assignment import owner as hrw_owner
from gyro_ident.nodes.estimator import EstimatorNode, NodeSettings
from gyro_ident.protocol.auth import verify_output
from gyro_ident.protocol.keys import (
    ESTIMATOR_ALIVE_PATTERN,
    ESTIMATOR_STATUS_PATTERN,
    estimator_alive_key,
    member_from_alive_key,
    node_from_status_key,
)
from gyro_ident.protocol.messages import FLEET_FAULT_KINDS

__all__ = ["FleetGate", "FleetMember", "fleet_estimator"]

log = logging.getLogger(__name__)

#: Most gyro ids whose owner is cached per membership view.
_CACHE_MAX = 1 << 16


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
    heartbeat_s
        A member with a token whose node status has been silent this long (since its
        token arrived, if none was heard) is left out of the assignment until its next
        status.
    key
        The fleet key: only members whose node statuses verify under it count.
    status_wait_s
        With ``key``: how long after joining the member waits for the others' signed
        statuses before it serves.
    replay_window_s
        With ``key``: how old a signed status may be.
    """

    def __init__(self, session: zenoh.Session, node: str, settle_s: float = 1.0,
                 grace_s: float = 0.3, heartbeat_s: float = 10.0, key: bytes | None = None,
                 status_wait_s: float = 2.5, replay_window_s: float = 10.0) -> None:
        self.node = node
        self.heartbeat_s = heartbeat_s
        self.key = key
        self.replay_window_s = replay_window_s
        #: Node statuses refused under the fleet key, by kind (``fleet_unauthenticated``).
        self.refused: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._members: set[str] = {node}
        #: When each member's node status was last heard (monotonic s).
        self._heard: dict[str, float] = {}
        #: When each member's token arrived (monotonic s).
        self._joined: dict[str, float] = {}
        #: Newest signing time accepted per member (with ``key``).
        self._newest_ns: dict[str, int] = {}
        #: Members with a token whose status has been silent for heartbeat_s.
        self._silent: set[str] = set()
        self._ready = False
        #: (live members, gyro id -> owner, "" for none): replaced whole on a change.
        self._view: tuple[frozenset[str], dict[str, str]] = (frozenset(self._members), {})
        #: Incremented on every membership change.
        self.generation = 0
        self._entities: list[Any] = []
        lv = session.liveliness()
        self._entities.append(lv.declare_token(estimator_alive_key(node)))
        # history: the tokens that exist already are declared to this subscriber too, so
        # their DELETE reaches it (without, a token declared just before the subscriber
        # was seen only by the get below and its DELETE never arrived)
        self._entities.append(lv.declare_subscriber(ESTIMATOR_ALIVE_PATTERN, self._on_token,
                                                    history=True))
        self._entities.append(session.declare_subscriber(ESTIMATOR_STATUS_PATTERN,
                                                         self._on_status))
        done = threading.Event()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                self._change(str(reply.ok.key_expr), True)

        try:
            lv.get(ESTIMATOR_ALIVE_PATTERN, zenoh.handlers.Callback(on_reply, done.set),
                   timeout=settle_s)
        except Exception as err:  # no answer is the same as an empty fleet
            log.warning("fleet: initial liveliness get failed: %s", err)
            done.set()
        done.wait(settle_s + 1.0)
        time.sleep(grace_s)
        self._serve_after = time.monotonic() + (status_wait_s if key is not None else 0.0)
        with self._lock:
            self._silent = self._silent_now(time.monotonic())
            self._publish_view()
            self._ready = True
        log.info("fleet: %s joined; members %s", node, sorted(self._members))
        self._closed = threading.Event()
        threading.Thread(target=self._watch_heartbeats, name="fleet-heartbeats",
                         daemon=True).start()

    def _on_status(self, sample: zenoh.Sample) -> None:
        key_expr = str(sample.key_expr)
        found = node_from_status_key(key_expr)
        if found is None or found[1] == self.node:
            return
        member = found[1]
        if self.key is not None and not self._verified(member, key_expr, sample):
            return
        with self._lock:
            if member not in self._members and len(self._heard) > _CACHE_MAX:
                return  # bounded under a flood of status keys
            self._heard[member] = time.monotonic()
            if member in self._silent:
                self._silent.discard(member)
                self._publish_view()
                log.info("fleet: member %s heard again; members %s", member,
                         sorted(self._view[0]))

    def _verified(self, member: str, key_expr: str, sample: zenoh.Sample) -> bool:
        """Whether ``member``'s status verifies under the fleet key (refusals counted)."""
        fleet_key = self.key
        if fleet_key is None:
            return True
        att = sample.attachment
        with self._lock:
            newest = self._newest_ns.get(member)
        kind, why, newest = verify_output(
            fleet_key, key_expr, sample.payload.to_bytes(),
            None if att is None else att.to_bytes(), 0, newest, time.time_ns(),
            self.replay_window_s, "fleet: ")
        counted = FLEET_FAULT_KINDS[kind == "replayed"] if kind is not None else ""
        with self._lock:
            if kind is not None:
                first = self.refused[counted] == 0
                self.refused[counted] += 1
            elif newest is not None and (member in self._newest_ns
                                         or len(self._newest_ns) < _CACHE_MAX):
                self._newest_ns[member] = newest
        if kind is not None and first:
            log.warning("%s (further %s are counted on the node status)", why, counted)
        return kind is None

    def _silent_now(self, now: float) -> set[str]:
        """The members with a token not heard for ``heartbeat_s`` (lock held): since their
        last status, or their token's arrival if none was heard; with a fleet key every
        member not heard with a valid signature."""
        hb = self.heartbeat_s
        if self.key is not None:
            return {m for m in self._members
                    if m != self.node and now - self._heard.get(m, -math.inf) > hb}
        return {m for m in self._members if m != self.node
                and now - self._heard.get(m, self._joined.get(m, now)) > hb}

    def _watch_heartbeats(self) -> None:
        """Every 0.5 s: leave out the members whose status has been silent too long."""
        while not self._closed.wait(0.5):
            now = time.monotonic()
            with self._lock:
                silent = self._silent_now(now)
                self._heard = {m: t for m, t in self._heard.items()
                               if m in self._members or now - t <= self.heartbeat_s}
                self._joined = {m: t for m, t in self._joined.items() if m in self._members}
                if silent == self._silent:
                    continue
                went = silent - self._silent
                self._silent = silent
                self._publish_view()
                members = sorted(self._view[0])
            if went:
                log.info("fleet: member %s silent for %.0f s: left; members %s",
                         ", ".join(sorted(went)), self.heartbeat_s, members)

    def _publish_view(self) -> None:
        """Replace the view (lock held): the members with a token, less the silent."""
        self.generation += 1
        self._view = (frozenset(self._members - self._silent), {})

    def _on_token(self, sample: zenoh.Sample) -> None:
        self._change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

    def _change(self, key: str, alive: bool) -> None:
        member = member_from_alive_key(key)
        if member is None or member == self.node:
            return
        with self._lock:
            before = set(self._members)
            if alive:
                if member not in self._members and len(self._members) > _CACHE_MAX:
                    return  # bounded under a flood of tokens
                self._members.add(member)
                self._joined.setdefault(member, time.monotonic())
                if self.key is not None and member not in self._heard:
                    self._silent.add(member)  # a member once its signed status is heard
            else:
                self._members.discard(member)
                self._joined.pop(member, None)
            if self._members != before:
                self._publish_view()
                members = sorted(self._view[0])
            else:
                return
        log.info("fleet: member %s %s; members %s", member, "joined" if alive else "left",
                 members)

    @property
    def ready(self) -> bool:
        """True once the initial liveliness get has ended (with a fleet key, and the
        others' signed statuses have had ``status_wait_s`` to arrive)."""
        return self._ready and time.monotonic() >= self._serve_after

    def members(self) -> list[str]:
        """The live members as this process sees them (sorted, itself included)."""
        return sorted(self._view[0])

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
        """Undeclare the token and the subscribers (the session's close does it as well)."""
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
    rest through the gate (see :class:`~gyro_ident.nodes.estimator.GyroGate`): it
    subscribes to the signals of the gyros the gate serves (``--fleet-subscribe owned``,
    :mod:`gyro_ident.nodes.subscriptions`), re-subscribing when :meth:`generation`
    changes; a chunk of a gyro this member does not serve (all of the others' with
    ``--fleet-subscribe all``) is dropped before decoding (counted in ``not_served``) and
    no parameters are asked for it; a gyro that moves to another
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

    def generation(self) -> int:
        """The member's membership generation (changes with the assignment)."""
        return self.member.generation

    def refusals(self) -> Mapping[str, int]:
        """The member's refused node statuses, by kind (fleet key)."""
        return dict(self.member.refused)

    def close(self) -> None:
        """Withdraw the member's token."""
        self.member.close()


def fleet_estimator(session: zenoh.Session, settings: NodeSettings,
                    settle_s: float = 1.0) -> EstimatorNode:
    """An :class:`EstimatorNode` that serves only the gyros the fleet assigns to it
    (with ``settings.fleet_key``, among the members whose signed statuses verify, fresh
    within ``--replay-window`` when ``--keys`` gives one)."""
    auth = settings.auth
    member = FleetMember(session, settings.node, settle_s, key=settings.fleet_key,
                         status_wait_s=2.0 * settings.status_period_s + 0.5,
                         **({} if auth is None else {"replay_window_s": auth.replay_window_s}))
    return EstimatorNode(session, settings, FleetGate(member))
