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
computes the new owners of its gyros and takes them over. A member whose node status
(``gyro/estimator/<node>/status``, every ``--status-period``) has been silent for
``heartbeat_s`` (10 s) counts as gone too, until its next status: in some suite runs a
survivor never received a killed member's liveliness DELETE and kept it, leaving its
gyros unserved. The estimator loop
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
    ESTIMATOR_STATUS_PATTERN,
    estimator_alive_key,
    member_from_alive_key,
    node_from_status_key,
)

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
        A member with a token whose node status has been silent this long (after one
        was heard) is left out of the assignment until its next status.
    """

    def __init__(self, session: zenoh.Session, node: str, settle_s: float = 1.0,
                 grace_s: float = 0.3, heartbeat_s: float = 10.0) -> None:
        self.node = node
        self.heartbeat_s = heartbeat_s
        self._lock = threading.Lock()
        self._members: set[str] = {node}
        #: When each member's node status was last heard (monotonic s).
        self._heard: dict[str, float] = {}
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
        with self._lock:
            self._view = (frozenset(self._members), {})
            self._ready = True
        log.info("fleet: %s joined; members %s", node, sorted(self._members))
        self._closed = threading.Event()
        threading.Thread(target=self._watch_heartbeats, name="fleet-heartbeats",
                         daemon=True).start()

    def _on_status(self, sample: zenoh.Sample) -> None:
        found = node_from_status_key(str(sample.key_expr))
        if found is None or found[1] == self.node:
            return
        member = found[1]
        with self._lock:
            if member not in self._members and len(self._heard) > _CACHE_MAX:
                return  # bounded under a flood of status keys
            self._heard[member] = time.monotonic()
            if member in self._silent:
                self._silent.discard(member)
                self._publish_view()
                log.info("fleet: member %s heard again; members %s", member,
                         sorted(self._view[0]))

    def _watch_heartbeats(self) -> None:
        """Every 0.5 s: leave out the members whose status has been silent too long."""
        while not self._closed.wait(0.5):
            now = time.monotonic()
            with self._lock:
                silent = {m for m in self._members
                          if m != self.node and now - self._heard.get(m, now) > self.heartbeat_s}
                self._heard = {m: t for m, t in self._heard.items()
                               if m in self._members or now - t <= self.heartbeat_s}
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
                self._members.add(member)
            else:
                self._members.discard(member)
            if self._members != before:
                self._publish_view()
                members = sorted(self._view[0])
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
