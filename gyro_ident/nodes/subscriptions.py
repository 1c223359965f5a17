"""Per-gyro signal subscriptions of an estimator that receives only what it serves.

A fleet member (``gyro-estimator --fleet``, ``--fleet-subscribe owned``, the default)
does not subscribe to ``gyro/*/signals``: it declares one subscriber on
``gyro/<id>/signals`` per gyro it serves, so that the router forwards it only those
gyros' chunks (every member receiving every chunk and dropping most of them cost the
members the Zenoh receive path of the whole fleet). The gyros are the ones
:func:`wanted_gyros` names: those with a simulator's liveliness token
(``gyro/<id>/alive``, the registry's vouchers) or with state here, that the gate serves.
A gyro without a token is served only while it has state here (a token that leaves
while its last chunks are in flight does not cut them off).

:class:`SignalSubscriptions` declares and undeclares them; the node reconciles it when
the gate's view, the tokens or the served set change (:meth:`SignalSubscriptions.due`),
not per chunk. Bounded: at most ``limit`` subscribers (the node's ``max_gyros``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Hashable, Iterable
from typing import Any

import zenoh

from gyro_ident.protocol.keys import signals_key

__all__ = ["SignalSubscriptions", "wanted_gyros"]

log = logging.getLogger("gyro_ident.nodes.estimator")


def wanted_gyros(alive: Iterable[str], served: Iterable[str],
                 serves: Callable[[str], bool]) -> set[str]:
    """The gyros whose chunks the node subscribes to: those with a liveliness token
    (``alive``) or state here (``served``) that ``serves`` gives to this node."""
    return {gid for gid in (*alive, *served) if serves(gid)}


class SignalSubscriptions:
    """The node's ``gyro/<id>/signals`` subscribers, one per wanted gyro.

    Parameters
    ----------
    session
        The node's session.
    callback
        The sample callback (the node's intake).
    limit
        Most subscribers at a time (further gyros are left out, counted in
        :attr:`refused`).
    """

    def __init__(self, session: zenoh.Session, callback: Callable[[zenoh.Sample], None],
                 limit: int) -> None:
        self.session = session
        self.callback = callback
        self.limit = limit
        self._subs: dict[str, Any] = {}
        self._seen: Hashable = None
        #: Gyros left unsubscribed because ``limit`` subscribers existed.
        self.refused = 0

    def due(self, view: Hashable) -> bool:
        """Whether ``view`` (what :func:`wanted_gyros` depends on) changed since the last
        call: only then is a reconciliation needed."""
        if view == self._seen:
            return False
        self._seen = view
        return True

    def sync(self, wanted: set[str]) -> set[str]:
        """Subscribe to every gyro of ``wanted`` (up to ``limit``), undeclare the others;
        returns the gyros no longer subscribed."""
        gone = set(self._subs) - wanted
        for gid in gone:
            self._undeclare(gid, self._subs.pop(gid))
        for gid in sorted(wanted - set(self._subs)):
            if len(self._subs) >= self.limit:
                self.refused += 1
                continue
            try:
                self._subs[gid] = self.session.declare_subscriber(signals_key(gid),
                                                                  self.callback)
            except Exception as err:  # a closing session: the next sync tries again
                log.warning("subscribe to %s failed: %s", signals_key(gid), err)
                self._seen = None
        return gone

    def gyros(self) -> set[str]:
        """The gyros subscribed to."""
        return set(self._subs)

    @staticmethod
    def _undeclare(gid: str, sub: Any) -> None:
        try:
            sub.undeclare()
        except Exception as err:
            log.warning("undeclare of %s failed: %s", signals_key(gid), err)

    def close(self) -> None:
        """Undeclare every subscriber."""
        for gid, sub in self._subs.items():
            self._undeclare(gid, sub)
        self._subs = {}
