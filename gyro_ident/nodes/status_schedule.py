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
from collections.abc import Iterable

from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.protocol.messages import EstimatorNodeStatus, EstimatorStatus

__all__ = ["StatusSchedule"]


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

    def message(self, g: GyroBook, state: str | None = None) -> EstimatorStatus:
        """The status of ``g`` now (state derived from the book unless given)."""
        c = g.state.counters
        if state is None:
            state = ("waiting_params" if g.config is None else
                     "running" if g.state.segment is not None else "idle")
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
        g.dirty = False
        g.next_status = now + self.period_s
