"""Fleet assignment: which estimator serves which gyroscope (pure; no Zenoh).

Several ``gyro-estimator --fleet`` processes share the gyros. Each declares a liveliness
token ``gyro/estimator/<node>/alive`` and watches the others' (see
:mod:`gyro_ident.fleet_node`); every member then evaluates the same pure function of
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

from gyro_ident.wire import validate_gyro_id

__all__ = [
    "ESTIMATOR_ALIVE_PATTERN",
    "GYRO_ALIVE_PATTERN",
    "assign",
    "estimator_alive_key",
    "gyro_from_alive_key",
    "member_from_alive_key",
    "moved",
    "owner",
    "weight",
]

#: Liveliness key expression of every fleet estimator.
ESTIMATOR_ALIVE_PATTERN = "gyro/estimator/*/alive"
#: Liveliness key expression of every simulated gyro (``gyro/<id>/alive``).
GYRO_ALIVE_PATTERN = "gyro/*/alive"


def estimator_alive_key(member: str) -> str:
    """``gyro/estimator/<member>/alive`` (the member name must be a valid key chunk)."""
    validate_gyro_id(member)
    return f"gyro/estimator/{member}/alive"


def member_from_alive_key(key: str) -> str | None:
    """The member of ``gyro/estimator/<member>/alive``, or None for any other key."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "gyro" or parts[1] != "estimator" or parts[3] != "alive":
        return None
    try:
        return validate_gyro_id(parts[2])
    except ValueError:
        return None


def gyro_from_alive_key(key: str) -> str | None:
    """The gyro of a simulator's ``gyro/<id>/alive``, or None for any other key."""
    parts = key.split("/")
    if len(parts) != 3 or parts[0] != "gyro" or parts[2] != "alive":
        return None
    try:
        return validate_gyro_id(parts[1])
    except ValueError:
        return None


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
