"""Every key expression of gyro-ident: builders and parsers (pure; no Zenoh).

One owner per key layout: nodes, tools and tests build and parse keys only here.

==================================  ====================================================
key                                 what
==================================  ====================================================
``gyro/<id>/signals``               binary signal chunks (:mod:`gyro_ident.protocol.wire`)
``gyro/<id>/truth``                 simulator ground truth (``TruthMessage``)
``gyro/<id>/params``                queryable: the device parameters (``ParamsMessage``)
``gyro/<id>/alive``                 liveliness token of the simulator serving the gyro
``gyro/<id>/rates``                 estimator output: a chunk's estimates (``RateBatch``)
``gyro/<id>/rate``                  estimator output per estimate (``RateMessage``), only
                                    with ``gyro-estimator --per-estimate-rate``
``gyro/<id>/rate/last``             queryable: the latest ``RateMessage``
``gyro/<id>/status``                estimator health per gyro (``EstimatorStatus``)
``gyro/sim/<node>/status``          simulator node health (``SimStatus``)
``gyro/sim/<node>/alive``           liveliness token of a simulator node
``gyro/estimator/<node>/status``    estimator node health (``EstimatorNodeStatus``)
``gyro/estimator/<node>/alive``     liveliness token of a fleet estimator
``gyro/recorder/<node>/alive``      liveliness token of a recorder
==================================  ====================================================
"""

from __future__ import annotations

import re

__all__ = [
    "ESTIMATOR_ALIVE_PATTERN",
    "ESTIMATOR_STATUS_PATTERN",
    "EVERYTHING",
    "GYRO_ALIVE_PATTERN",
    "GYRO_ID_RE",
    "KEY_ROOT",
    "NODE_ALIVE_PATTERN",
    "NODE_ROLES",
    "PARAMS_PATTERN",
    "RATES_PATTERN",
    "RATE_LAST_PATTERN",
    "RATE_OUTPUT_PATTERNS",
    "RATE_PATTERN",
    "RESERVED_IDS",
    "SIGNALS_PATTERN",
    "STATUS_PATTERN",
    "alive_key",
    "estimator_alive_key",
    "gyro_from_alive_key",
    "gyro_from_signals_key",
    "gyro_id_from_key",
    "member_from_alive_key",
    "node_alive_key",
    "node_from_alive_key",
    "node_from_status_key",
    "node_status_key",
    "params_key",
    "rate_key",
    "rate_last_key",
    "rate_output_gyro",
    "rates_key",
    "signals_key",
    "sim_status_key",
    "status_key",
    "truth_key",
    "validate_gyro_id",
]

#: Gyro ids are single key-expression chunks: letters, digits, ``_`` and ``-``.
GYRO_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}\Z")
#: Roles of the node-level keys ``gyro/<role>/<node>/...``.
NODE_ROLES: tuple[str, ...] = ("sim", "estimator", "recorder")
#: Ids that would collide with the project's own key expressions (the node roles).
RESERVED_IDS = frozenset(NODE_ROLES)


# --------------------------------------------------------------------------- keys

def validate_gyro_id(gyro_id: str) -> str:
    """Return ``gyro_id`` if it is a valid gyro id, else raise ``ValueError``."""
    if not isinstance(gyro_id, str) or not GYRO_ID_RE.match(gyro_id):
        raise ValueError(
            f"gyro id {gyro_id!r}: use 1-64 letters, digits, '_' or '-' (it is one "
            "key-expression chunk)"
        )
    if gyro_id in RESERVED_IDS:
        raise ValueError(f"gyro id {gyro_id!r} is reserved")
    return gyro_id


def signals_key(gyro_id: str) -> str:
    """``gyro/<id>/signals``: binary signal chunks."""
    return f"gyro/{gyro_id}/signals"


def truth_key(gyro_id: str) -> str:
    """``gyro/<id>/truth``: simulator ground truth (JSON :class:`TruthMessage`)."""
    return f"gyro/{gyro_id}/truth"


def params_key(gyro_id: str) -> str:
    """``gyro/<id>/params``: queryable answering a JSON :class:`ParamsMessage`."""
    return f"gyro/{gyro_id}/params"


def alive_key(gyro_id: str) -> str:
    """``gyro/<id>/alive``: liveliness token of the simulator serving this gyro."""
    return f"gyro/{gyro_id}/alive"


def rate_key(gyro_id: str) -> str:
    """``gyro/<id>/rate``: estimator output per estimate (JSON :class:`RateMessage`,
    published with ``gyro-estimator --per-estimate-rate``)."""
    return f"gyro/{gyro_id}/rate"


def rates_key(gyro_id: str) -> str:
    """``gyro/<id>/rates``: estimator output, the estimates of one chunk (JSON
    :class:`RateBatch`)."""
    return f"gyro/{gyro_id}/rates"


def rate_output_gyro(key: str) -> str | None:
    """The gyro of a rate output key, ``gyro/<id>/rates`` or ``gyro/<id>/rate``; None for
    any other key."""
    gid = gyro_id_from_key(key)
    if gid is None or key not in (rates_key(gid), rate_key(gid)):
        return None
    return gid


def rate_last_key(gyro_id: str) -> str:
    """``gyro/<id>/rate/last``: queryable answering the latest :class:`RateMessage`."""
    return f"gyro/{gyro_id}/rate/last"


def status_key(gyro_id: str) -> str:
    """``gyro/<id>/status``: estimator health for one gyro (JSON :class:`EstimatorStatus`)."""
    return f"gyro/{gyro_id}/status"


def _role(role: str) -> str:
    if role not in NODE_ROLES:
        raise ValueError(f"node role {role!r}: expected one of {', '.join(NODE_ROLES)}")
    return role


def node_status_key(role: str, node: str) -> str:
    """``gyro/<role>/<node>/status``: node-level health (the node name is a key chunk)."""
    return f"gyro/{_role(role)}/{validate_gyro_id(node)}/status"


def node_alive_key(role: str, node: str) -> str:
    """``gyro/<role>/<node>/alive``: liveliness token of a node of ``role``."""
    return f"gyro/{_role(role)}/{validate_gyro_id(node)}/alive"


def _node_of(key: str, leaf: str) -> tuple[str, str] | None:
    """``(role, node)`` of ``gyro/<role>/<node>/<leaf>``, or None for any other key."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != "gyro" or parts[1] not in NODE_ROLES or (
            parts[3] != leaf):
        return None
    try:
        return parts[1], validate_gyro_id(parts[2])
    except ValueError:
        return None


def node_from_alive_key(key: str) -> tuple[str, str] | None:
    """``(role, node)`` of ``gyro/<role>/<node>/alive``, or None for any other key."""
    return _node_of(key, "alive")


def node_from_status_key(key: str) -> tuple[str, str] | None:
    """``(role, node)`` of ``gyro/<role>/<node>/status``, or None for any other key."""
    return _node_of(key, "status")


def sim_status_key(node: str) -> str:
    """``gyro/sim/<node>/status``: simulator node health (JSON :class:`SimStatus`)."""
    return node_status_key("sim", node)


def gyro_id_from_key(key: str) -> str | None:
    """The ``<id>`` of a ``gyro/<id>/...`` key, or None if the key is not of that form."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != "gyro" or parts[1] in RESERVED_IDS:
        return None
    return parts[1] if GYRO_ID_RE.match(parts[1]) else None


#: Liveliness key expression of every fleet estimator.
ESTIMATOR_ALIVE_PATTERN = "gyro/estimator/*/alive"
#: Node status key expression of every estimator.
ESTIMATOR_STATUS_PATTERN = "gyro/estimator/*/status"
#: Liveliness key expression of every node token (``gyro/<role>/<node>/alive``).
NODE_ALIVE_PATTERN = "gyro/*/*/alive"
#: Liveliness key expression of every simulated gyro (``gyro/<id>/alive``).
GYRO_ALIVE_PATTERN = "gyro/*/alive"
#: Every gyro's rate batches (``gyro/<id>/rates``), the estimator's output.
RATES_PATTERN = "gyro/*/rates"
#: Every gyro's per-estimate rate messages (``gyro/<id>/rate``, ``--per-estimate-rate``).
RATE_PATTERN = "gyro/*/rate"
#: What a rate consumer subscribes to: the batches and the per-estimate messages.
RATE_OUTPUT_PATTERNS: tuple[str, ...] = (RATES_PATTERN, RATE_PATTERN)
#: Every gyro's estimator status (``gyro/<id>/status``).
STATUS_PATTERN = "gyro/*/status"
#: Every gyro's signal chunks (``gyro/<id>/signals``).
SIGNALS_PATTERN = "gyro/*/signals"
#: Every gyro's parameters queryable (``gyro/<id>/params``).
PARAMS_PATTERN = "gyro/*/params"
#: Every gyro's latest-rate queryable (``gyro/<id>/rate/last``).
RATE_LAST_PATTERN = "gyro/*/rate/last"
#: Everything gyro-ident publishes, declares or answers.
EVERYTHING = "gyro/**"
#: The first chunk of every gyro-ident key.
KEY_ROOT = "gyro/"


def estimator_alive_key(member: str) -> str:
    """``gyro/estimator/<member>/alive`` (the member name must be a valid key chunk)."""
    return node_alive_key("estimator", member)


def member_from_alive_key(key: str) -> str | None:
    """The member of ``gyro/estimator/<member>/alive``, or None for any other key."""
    found = node_from_alive_key(key)
    return found[1] if found is not None and found[0] == "estimator" else None


def _gyro_of(key: str, leaf: str) -> str | None:
    """The ``<id>`` of exactly ``gyro/<id>/<leaf>`` (a valid, unreserved id), else None:
    a key expression with wildcards or more chunks (``gyro/g1/**``, ``gyro/g1/s*``),
    which Zenoh delivers to a subscriber it intersects, names no gyro."""
    parts = str(key).split("/")
    if len(parts) != 3 or parts[0] != "gyro" or parts[2] != leaf:
        return None
    try:
        return validate_gyro_id(parts[1])
    except ValueError:
        return None


def gyro_from_alive_key(key: str) -> str | None:
    """The gyro of a simulator's ``gyro/<id>/alive``, or None for any other key."""
    return _gyro_of(key, "alive")


def gyro_from_signals_key(key: str) -> str | None:
    """The gyro of ``gyro/<id>/signals`` exactly, or None for any other key."""
    return _gyro_of(key, "signals")
