"""Fleet assignment: which estimator serves which gyroscope (pure; no Zenoh).

Several ``gyro-estimator --fleet`` processes share the gyros. Each declares a liveliness
token ``gyro/estimator/<node>/alive`` and watches the others' (see
:mod:`gyro_ident.nodes.fleet`); every member then evaluates the same pure function of
(gyro id, live member set) below, so all members agree on the owner of each gyro without
talking to each other.

Scheme: rendezvous hashing (highest random weight, Thaler & Ravishankar 1998). For gyro
``g`` and member ``m`` the weight is the first 8 bytes of BLAKE2b(``m`` NUL ``g``) read as
an unsigned integer; the owner of ``g`` is the member with the largest weight (ties,
which need a 64-bit collision, go to the larger member name). Properties:

* every gyro has exactly one owner while at least one member is alive;
* when a member leaves, only the gyros it owned move (each to the member with its next
  highest weight); when a member joins, only the gyros it now wins move, all to it;
* the load is balanced in expectation (each member wins a gyro with probability 1/n).

Names
-----
========================  =============================================================
``member``                estimator node name (the ``<node>`` of its liveliness key)
``gyro``                  gyro id (the ``<id>`` of ``gyro/<id>/signals``)
========================  =============================================================
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping

__all__ = [
    "assign",
    "moved",
    "owner",
    "weight",
]

def weight(member: str, gyro: str) -> int:
    """Rendezvous weight of ``member`` for ``gyro``: 64-bit BLAKE2b of ``member NUL gyro``."""
    digest = hashlib.blake2b(f"{member}\x00{gyro}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(gyro: str, members: Iterable[str]) -> str | None:
    """The member serving ``gyro`` (highest weight), or None when ``members`` is empty."""
    best: tuple[int, str] | None = None
    for m in members:
        key = (weight(m, gyro), m)
        if best is None or key > best:
            best = key
    return None if best is None else best[1]


def assign(gyros: Iterable[str], members: Iterable[str]) -> dict[str, str | None]:
    """Owner of each gyro for the member set ``members``."""
    live = sorted(set(members))
    return {g: owner(g, live) for g in gyros}


def moved(before: Mapping[str, str | None], after: Mapping[str, str | None]) -> set[str]:
    """Gyros (in both mappings) whose owner differs between two assignments."""
    return {g for g in before.keys() & after.keys() if before[g] != after[g]}
