"""Which gyro gives up its slot when ``max_gyros`` are served and a corroborated one
arrives (pure: no Zenoh).

A gyro is *corroborated* when something besides its chunks vouches for it: a
simulator's liveliness token ``gyro/<id>/alive`` is present (in the secured deployment
only simulator identities may declare one), or its chunks verified under ``--keys``.
Anyone can publish chunks for any id, so uncorroborated ids must never hold a slot that
a corroborated gyro needs. When every slot is taken, a corroborated newcomer displaces
the uncorroborated gyro that sent a chunk least recently. An uncorroborated newcomer is
refused (``gyro_limit``), and so is anyone when every served gyro is corroborated.

:class:`Vouchers` keeps the set of ids with a token, bounded: tokens beyond its bound are
not remembered, so a flood of forged tokens cannot grow the node's memory.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping

__all__ = ["Vouchers", "displaced"]


def displaced(last_chunk_s: Mapping[str, float], corroborated: Iterable[str]) -> str | None:
    """The served gyro to evict for a corroborated newcomer, or None.

    Parameters
    ----------
    last_chunk_s
        Served gyro id -> monotonic time of its last chunk.
    corroborated
        Ids that are corroborated (the module's definition).

    Returns
    -------
    str or None
        The uncorroborated gyro with the oldest last chunk; None when every served gyro
        is corroborated.
    """
    vouched = set(corroborated)
    candidates = [(t, g) for g, t in last_chunk_s.items() if g not in vouched]
    return min(candidates)[1] if candidates else None


class Vouchers:
    """Gyro ids whose liveliness token is present, at most ``limit`` of them.

    A token that arrives while ``limit`` are held is counted in ``ignored`` and waits
    (at most ``limit`` of them, the oldest dropped first): Zenoh announces a token once,
    so when a held one goes away the oldest waiting one takes its place (forged tokens
    that filled the set would otherwise keep a real gyro's token out after they left).
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._ids: set[str] = set()
        self._waiting: dict[str, None] = {}  # insertion order: the oldest first
        self.ignored = 0
        #: Incremented whenever the set changes.
        self.version = 0

    def update(self, gyro_id: str, alive: bool) -> None:
        """A token of ``gyro_id`` appeared (``alive``) or went away."""
        if not alive:
            self._waiting.pop(gyro_id, None)
            if gyro_id in self._ids:
                self._ids.discard(gyro_id)
                self.version += 1
                self._promote()
        elif gyro_id in self._ids:
            return
        elif len(self._ids) < self.limit:
            self._ids.add(gyro_id)
            self.version += 1
        else:
            self.ignored += 1
            if gyro_id not in self._waiting:
                if len(self._waiting) >= self.limit:
                    del self._waiting[next(iter(self._waiting))]
                self._waiting[gyro_id] = None

    def _promote(self) -> None:
        """The oldest waiting tokens into the room freed."""
        while self._waiting and len(self._ids) < self.limit:
            gyro_id = next(iter(self._waiting))
            del self._waiting[gyro_id]
            self._ids.add(gyro_id)
            self.version += 1

    def __contains__(self, gyro_id: object) -> bool:
        return gyro_id in self._ids

    def __len__(self) -> int:
        return len(self._ids)

    def __iter__(self) -> Iterator[str]:
        return iter(self._ids)
