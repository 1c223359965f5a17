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
not per chunk. Bounded: at most ``limit`` subscribers. Anyone may declare liveliness
tokens: when more gyros are wanted than ``limit``, or tokens were ignored beyond the
registry's bound (``flooded``), a flood of fake ids could otherwise crowd a real gyro out.
The subscriptions then fall back, for good, to one ``gyro/*/signals`` subscriber (the
``--fleet-subscribe all`` behaviour: every chunk arrives, the gate drops the others'),
logged once.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Hashable, Iterable
from typing import Any

import zenoh

from gyro_ident.protocol.keys import SIGNALS_PATTERN, signals_key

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
        Most per-gyro subscribers (beyond, :meth:`sync` falls back to ``gyro/*/signals``).
    """

    def __init__(self, session: zenoh.Session, callback: Callable[[zenoh.Sample], None],
                 limit: int) -> None:
        self.session = session
        self.callback = callback
        self.limit = limit
        self._subs: dict[str, Any] = {}
        self._seen: Hashable = None
        #: The ``gyro/*/signals`` subscriber once the subscriptions fell back to it.
        self.everything: Any = None

    def due(self, view: Hashable) -> bool:
        """Whether ``view`` (what :func:`wanted_gyros` depends on) changed since the last
        call: only then is a reconciliation needed."""
        if view == self._seen:
            return False
        self._seen = view
        return True

    def sync(self, wanted: set[str], flooded: bool = False) -> set[str]:
        """Subscribe to every gyro of ``wanted``, undeclare the others; returns the gyros
        no longer subscribed. More than ``limit`` of them, or ``flooded``: one
        ``gyro/*/signals`` subscriber instead, from then on (returns nothing: no gyro is
        given up)."""
        if self.everything is not None:
            return set()
        if flooded or len(wanted) > self.limit:
            return self._fall_back(len(wanted), flooded)
        gone = set(self._subs) - wanted
        for gid in gone:
            self._undeclare(gid, self._subs.pop(gid))
        for gid in sorted(wanted - set(self._subs)):
            try:
                self._subs[gid] = self.session.declare_subscriber(signals_key(gid),
                                                                  self.callback)
            except Exception as err:  # a closing session: the next sync tries again
                log.warning("subscribe to %s failed: %s", signals_key(gid), err)
                self._seen = None
        return gone

    def _fall_back(self, wanted: int, flooded: bool) -> set[str]:
        try:
            self.everything = self.session.declare_subscriber(SIGNALS_PATTERN, self.callback)
        except Exception as err:
            log.warning("subscribe to %s failed: %s", SIGNALS_PATTERN, err)
            self._seen = None
            return set()
        why = "liveliness tokens beyond the bound" if flooded else f"{wanted} gyros wanted"
        log.warning("%s: subscribed to %s from now on (a flood of fake gyro ids must not "
                    "crowd out a real one)", why, SIGNALS_PATTERN)
        for gid, sub in self._subs.items():  # after: no chunk falls between the two
            self._undeclare(gid, sub)
        self._subs = {}
        return set()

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
        if self.everything is not None:
            self._undeclare("*", self.everything)
            self.everything = None
