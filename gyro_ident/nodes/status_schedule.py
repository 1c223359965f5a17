"""When the estimator node publishes a gyro's status, and what the status says.

A gyro's :class:`~gyro_ident.protocol.messages.EstimatorStatus` goes out every
``period_s``, at once when one of its fault counts changed (``GyroBook.dirty``), but
never more often than ``min_interval_s`` per gyro (a flood of faults on one gyro gives
at most ``1/min_interval_s`` statuses per second), and once at shutdown (state
``stopped``) or at a handover (``released``). The node's own
:class:`~gyro_ident.protocol.messages.EstimatorNodeStatus` (refusals that belong to no
gyro) goes out every ``period_s`` and at shutdown.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from typing import Protocol

from gyro_ident.nodes.registry import GyroRegistry
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.protocol.messages import EstimatorNodeStatus, EstimatorStatus

__all__ = ["StatusPublisher", "StatusSchedule", "gyro_state"]


def gyro_state(g: GyroBook, now: float, stale_after_s: float) -> str:
    """The state a served gyro reports at monotonic time ``now``."""
    if g.config is None:
        return "waiting_params"
    if now - g.last_chunk_s > stale_after_s:
        return "stale"
    return "running" if g.state.segment is not None else "idle"


class StatusSchedule:
    """Builds status messages and decides which are due.

    Parameters
    ----------
    node
        Node name written into every status.
    period_s
        Period of the regular statuses.
    min_interval_s
        Shortest interval between two statuses of one gyro (fault-triggered ones
        included).
    """

    def __init__(self, node: str, period_s: float, min_interval_s: float = 0.1) -> None:
        self.node = node
        self.period_s = period_s
        self.min_interval_s = min(min_interval_s, period_s)
        self.start = time.monotonic()
        self._next_any = 0.0  # no gyro is due before this (unless dirty)

    def restart(self) -> None:
        """Start the uptime clock now."""
        self.start = time.monotonic()

    def message(self, g: GyroBook, state: str) -> EstimatorStatus:
        """The status of ``g`` now, in ``state`` (:func:`gyro_state`, or an event's)."""
        c = g.state.counters
        return EstimatorStatus(
            gyro_id=g.gyro_id, node=self.node, state=state, chunks_ok=c.accepted,
            samples_ok=c.samples, estimates_published=g.published, last_seq=g.state.last_seq,
            faults=g.faults(), last_fault=g.last_fault,
            uptime_s=time.monotonic() - self.start,
        )

    def node_message(self, state: str, served: int, parked: int,
                     faults: dict[str, int]) -> EstimatorNodeStatus:
        """The node-level status now."""
        return EstimatorNodeStatus(
            node=self.node, state=state,  # type: ignore[arg-type]
            gyros_served=served, gyros_parked=parked, faults=dict(faults),
            uptime_s=time.monotonic() - self.start)

    def due(self, gyros: Iterable[GyroBook], now: float) -> list[GyroBook]:
        """The gyros whose status is due at ``now`` (periodic, or dirty and not too soon)."""
        out = []
        for g in gyros:
            if now >= g.next_status or (
                    g.dirty and now >= g.next_status - self.period_s + self.min_interval_s):
                out.append(g)
        return out

    def sent(self, g: GyroBook, now: float) -> None:
        """Record that ``g``'s status went out at ``now``."""
        g.status_sent(now + self.period_s)


class StatusSink(Protocol):
    """Where statuses go (:class:`~gyro_ident.nodes.egress.Egress`)."""

    def publish_status(self, gyro_id: str, status: EstimatorStatus) -> None:
        """Publish a gyro's status."""

    def publish_node_status(self, status: EstimatorNodeStatus) -> None:
        """Publish the node's status."""


class StatusPublisher:
    """Sends the statuses of a node's served gyros and of the node, when due.

    A served gyro's status is due by :class:`StatusSchedule`; a ``stale`` one goes out
    once and then not again until the gyro revives or is evicted. The node status
    carries the node's own refusals and the gate's.

    Parameters
    ----------
    schedule
        When statuses are due, and their content.
    sink
        Where they go.
    registry
        The served and parked gyros.
    stale_after_s
        A gyro without a chunk for this long reports ``stale``.
    refusals
        The node-level refusal counts and the gate's, by kind, at the time of a status.
    """

    def __init__(self, schedule: StatusSchedule, sink: StatusSink, registry: GyroRegistry,
                 stale_after_s: float,
                 refusals: Callable[[], Iterable[Mapping[str, int]]]) -> None:
        self.schedule = schedule
        self.sink = sink
        self.registry = registry
        self.stale_after_s = stale_after_s
        self.refusals = refusals
        self._next_node_status = 0.0

    def put(self, g: GyroBook, state: str | None = None) -> None:
        """Send ``g``'s status now (its own state unless ``state`` is given)."""
        now = time.monotonic()
        self.sink.publish_status(g.gyro_id, self.schedule.message(
            g, state or gyro_state(g, now, self.stale_after_s)))
        self.schedule.sent(g, now)

    def put_node(self, state: str) -> None:
        """Send the node status now."""
        faults: dict[str, int] = {}
        for counts in self.refusals():
            for kind, n in counts.items():
                faults[kind] = faults.get(kind, 0) + n
        self.sink.publish_node_status(self.schedule.node_message(
            state, len(self.registry.gyros), len(self.registry.parked), faults))
        self._next_node_status = time.monotonic() + self.schedule.period_s

    def due(self) -> None:
        """Send the statuses that are due or whose fault counts changed."""
        now = time.monotonic()
        for g in self.schedule.due(self.registry.gyros.values(), now):
            state = gyro_state(g, now, self.stale_after_s)
            if state == "stale":
                if g.stale_reported and not g.dirty:
                    g.status_held(now + self.schedule.period_s)
                    continue  # reported once; quiet until it revives or is evicted
                g.stale_noted()
            self.put(g, state)
        if now >= self._next_node_status:
            self.put_node("running")

    def final(self) -> None:
        """At shutdown: ``stopped`` for every gyro active or published, and the node."""
        now = time.monotonic()
        for g in self.registry.gyros.values():  # the active ones: bounded under a flood
            if now - g.last_chunk_s <= self.stale_after_s or g.published:
                self.put(g, "stopped")
        self.put_node("stopped")
