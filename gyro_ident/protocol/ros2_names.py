"""Gyro ids as ROS 2 names, and the ROS 2 topics of a gyro (pure: no Zenoh).

A gyro id (1-64 of ``[A-Za-z0-9_-]``) is a valid ROS 2 name token when it starts with a
letter, holds only letters, digits and single underscores and does not end with one;
such an id is its own ROS name, unless it has the form of a mapped name below. Any other
id maps to

    ``g_`` + its runs of letters and digits joined by ``_`` + ``_`` + 16 hex digits

where the hex digits are the start of the id's SHA-256 (``1`` -> ``g_1_6b86b273ff34fce1``,
``imu-left`` -> ``g_imu_left_…``): a valid token, always the same for one id. An id of
the mapped form is mapped too, so that no id can take another's mapped name by being
named like it; two ids then collide only if their hashes' first 64 bits do (a second
preimage: out of an attacker's reach), and the bridge refuses the second of such a pair.

Topics: ``<namespace>/<ros name>/imu`` (``sensor_msgs/msg/Imu``) per gyro, and
``/diagnostics`` (``diagnostic_msgs/msg/DiagnosticArray``) for all of them.
"""

from __future__ import annotations

import hashlib
import re

__all__ = [
    "DIAGNOSTICS_TOPIC",
    "ROS_NAME_RE",
    "frame_id",
    "imu_topic",
    "ros_name",
    "validate_frame_template",
    "validate_namespace",
    "validate_ros_name",
]

#: A ROS 2 name token that also keeps the ROS naming guide's rules (no ``__``, no
#: trailing ``_``): what a gyro id must be to keep its own name.
ROS_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*\Z")
#: The longest ROS name token we make (rmw's topic limit leaves room for the rest).
MAX_TOKEN = 96
#: Hex digits of the SHA-256 in a mapped name.
DIGEST_HEX = 16
#: The form of a mapped name (:func:`ros_name`): an id of this form is mapped as well.
_MAPPED_RE = re.compile(rf"^g(_[A-Za-z0-9]+)*_[0-9a-f]{{{DIGEST_HEX}}}\Z")
#: Topic of the diagnostics (the ROS convention: one aggregated topic).
DIAGNOSTICS_TOPIC = "/diagnostics"


def ros_name(gyro_id: str) -> str:
    """The ROS 2 name token of ``gyro_id`` (the module's rule)."""
    if ROS_NAME_RE.match(gyro_id) and not _MAPPED_RE.match(gyro_id):
        return gyro_id
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", gyro_id) if p]
    digest = hashlib.sha256(gyro_id.encode("utf-8")).hexdigest()[:DIGEST_HEX]
    return "_".join(["g", *parts, digest])


def validate_ros_name(token: str, what: str) -> str:
    """``token`` if it is one valid ROS 2 name token, else ``ValueError`` naming ``what``."""
    if not ROS_NAME_RE.match(token) or len(token) > MAX_TOKEN:
        raise ValueError(f"{what} {token!r}: a ROS 2 name is a letter, then letters, digits "
                         f"and single underscores, at most {MAX_TOKEN} characters")
    return token


def validate_namespace(namespace: str) -> str:
    """``namespace`` if it is an absolute ROS 2 namespace (``/`` or ``/a/b``), else
    ``ValueError``."""
    if namespace == "/":
        return namespace
    if not namespace.startswith("/") or namespace.endswith("/"):
        raise ValueError(f"namespace {namespace!r}: an absolute ROS 2 namespace starts with "
                         "'/' and does not end with one (e.g. /gyro)")
    for token in namespace[1:].split("/"):
        validate_ros_name(token, f"namespace {namespace!r}: part")
    return namespace


def validate_frame_template(template: str) -> str:
    """``template`` if it is a ``header.frame_id`` template (printable text in which only
    ``{id}`` is replaced), else ``ValueError``."""
    rest = template.replace("{id}", "")
    if "{" in rest or "}" in rest or not template.isprintable() or len(template) > 256:
        raise ValueError(f"frame-id {template!r}: printable text (at most 256 characters) "
                         "in which only {id} is replaced")
    return template


def frame_id(template: str, gyro_id: str) -> str:
    """The ``header.frame_id`` of ``gyro_id`` under ``template``."""
    return template.replace("{id}", gyro_id)


def imu_topic(namespace: str, gyro_id: str) -> str:
    """``<namespace>/<ros name>/imu``: the gyro's ``sensor_msgs/msg/Imu`` topic."""
    prefix = "" if namespace == "/" else namespace
    return f"{prefix}/{ros_name(gyro_id)}/imu"
