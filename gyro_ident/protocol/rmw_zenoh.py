"""rmw_zenoh's wire contract, as far as a ROS 2 publisher needs it (pure: no Zenoh).

Target: ROS 2 **Jazzy** with ``rmw_zenoh_cpp`` 0.2 (zenoh 1.x), the layout also used by
Kilted and Rolling (ros2/rmw_zenoh ``docs/design.md``; ``rmw_zenoh_cpp/src/detail/
liveliness_utils.cpp``, ``qos.cpp``, ``attachment_helpers.cpp``). Every key and byte
layout of it is built here and nowhere else.

=================  ===================================================================
what               layout
=================  ===================================================================
topic key          ``<domain>/<topic without its leading '/'>/<dds type>/<type hash>``
dds type           ``<pkg>::msg::dds_::<Name>_``, from ``<pkg>/msg/<Name>``
type hash          ``RIHS01_<64 hex>`` (REP 2011), rosbags' ``hash_rihs01``
node token         ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<node>``
publisher token    ``@ros2_lv/<domain>/<zid>/<nid>/<id>/MP/<enclave>/<ns>/<node>/<topic>/
                   <dds type>/<type hash>/<qos>``; every ``/`` inside a part is ``%``,
                   an empty part (the root namespace ``/``) is ``%``
qos                ``<rel>:<dur>:<hist>,<depth>:<dl s>,<dl ns>:<ls s>,<ls ns>:<lv>,<lv s>,
                   <lv ns>``, each field empty where it equals rmw_zenoh's default
                   (reliable, transient local, keep last 42, infinite durations,
                   automatic liveliness)
attachment         ``<qqB16s``: int64 sequence number (1, 2, ... per publisher), int64
                   source timestamp (ns, Unix), GID length (16), GID
=================  ===================================================================

The GID is 16 bytes that name the publisher for as long as it lives: rmw_zenoh takes an
XXH3-128 of the publisher's token; here it is the first 16 bytes of the token's SHA-256
(:func:`publisher_gid`). Subscribers use it as an opaque identity only.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from typing import Literal

__all__ = [
    "ADMIN_SPACE",
    "ATTACHMENT",
    "DEFAULT_QOS",
    "DIAGNOSTICS_QOS",
    "DISTRO",
    "GID_SIZE",
    "SENSOR_DATA_QOS",
    "Qos",
    "dds_type_name",
    "decode_attachment",
    "encode_attachment",
    "mangle",
    "node_token",
    "publisher_gid",
    "publisher_token",
    "topic_key",
]

#: The ROS 2 distribution whose rmw_zenoh layout and message definitions are targeted.
DISTRO = "jazzy"
#: Admin space of rmw_zenoh's liveliness tokens.
ADMIN_SPACE = "@ros2_lv"
#: Size of an rmw GID (RMW_GID_STORAGE_SIZE).
GID_SIZE = 16
#: The publication attachment: sequence number, source timestamp ns, GID length, GID.
ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")
#: rmw_zenoh's infinite duration (RMW_DURATION_INFINITE) as (s, ns).
_INFINITE = (9223372036, 854775807)


@dataclass(frozen=True)
class Qos:
    """A ROS 2 QoS profile, in rmw's numeric enumerations.

    Attributes
    ----------
    reliability
        1 reliable, 2 best effort.
    durability
        1 transient local, 2 volatile.
    history
        1 keep last, 2 keep all.
    depth
        Queue depth of keep last.
    """

    reliability: Literal[1, 2]
    durability: Literal[1, 2]
    history: Literal[1, 2]
    depth: int

    def token(self) -> str:
        """The rmw_zenoh QoS part of a liveliness token (fields equal to
        :data:`DEFAULT_QOS` empty; durations and liveliness are the defaults)."""
        d = DEFAULT_QOS

        def field(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (f"{field(self.reliability, d.reliability)}:"
                f"{field(self.durability, d.durability)}:"
                f"{field(self.history, d.history)},{field(self.depth, d.depth)}:"
                ",:,:,,")

    @property
    def best_effort(self) -> bool:
        """Whether samples may be dropped (Zenoh best effort, congestion control DROP)."""
        return self.reliability == 2


#: rmw_zenoh's defaults, against which a token's QoS is written (qos.cpp).
DEFAULT_QOS = Qos(reliability=1, durability=1, history=1, depth=42)
#: ROS's sensor-data profile (rmw_qos_profile_sensor_data): best effort, volatile, last 5.
SENSOR_DATA_QOS = Qos(reliability=2, durability=2, history=1, depth=5)
#: ``/diagnostics`` as diagnostic_updater offers it: reliable, volatile, keep last 1.
DIAGNOSTICS_QOS = Qos(reliability=1, durability=2, history=1, depth=1)


def dds_type_name(ros_type: str) -> str:
    """``sensor_msgs/msg/Imu`` -> ``sensor_msgs::msg::dds_::Imu_``."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def mangle(part: str) -> str:
    """A name as one token part: ``/`` -> ``%``; the empty name and ``/`` are ``%``."""
    return part.replace("/", "%") if part not in ("", "/") else "%"


def topic_key(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The Zenoh key of a topic's data: ``<domain>/<topic>/<dds type>/<type hash>``."""
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type_name(ros_type)}/{type_hash}"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "/") -> str:
    """The liveliness token that makes a node visible to ``ros2 node list``."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}")


def publisher_token(domain_id: int, zid: str, node_id: int, entity_id: int, namespace: str,
                    node: str, topic: str, ros_type: str, type_hash: str, qos: Qos,
                    enclave: str = "/") -> str:
    """The liveliness token that makes a publisher visible to ``ros2 topic list``."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/MP/{mangle(enclave)}/"
            f"{mangle(namespace)}/{mangle(node)}/{mangle(topic)}/{dds_type_name(ros_type)}/"
            f"{type_hash}/{qos.token()}")


def publisher_gid(token: str) -> bytes:
    """The publisher's 16-byte GID: the first bytes of its token's SHA-256."""
    return hashlib.sha256(token.encode("utf-8")).digest()[:GID_SIZE]


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The attachment of one publication (33 bytes)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"GID of {len(gid)} bytes: rmw_zenoh's are {GID_SIZE}")
    return ATTACHMENT.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid)


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an attachment; ``ValueError`` if it
    is not one."""
    if len(data) != ATTACHMENT.size:
        raise ValueError(f"attachment of {len(data)} bytes, not {ATTACHMENT.size}")
    seq, stamp, size, gid = ATTACHMENT.unpack(data)
    if size != GID_SIZE:
        raise ValueError(f"GID length {size}, not {GID_SIZE}")
    return seq, stamp, gid
