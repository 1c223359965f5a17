"""The ROS 2 bridge's decisions, without Zenoh: what each received sample becomes.

:class:`BridgeCore` takes the samples of ``gyro/<id>/rates`` (or ``gyro/<id>/rate``) and
``gyro/<id>/status`` and returns what to publish on rmw_zenoh
(:mod:`gyro_ident.protocol.rmw_zenoh`): per gyro a :class:`GyroLink` (its
``/…/<name>/imu`` topic key, publisher token, GID, sequence numbers, stamp offset and
ω1), and one ``/diagnostics`` array on request.
``gyro-ident ros2`` (:mod:`gyro_ident.nodes.ros2_bridge`) declares and publishes what it
is told.

Every sample that does not become a message is counted in :attr:`BridgeCore.counts`
(published in the bridge's own ``DiagnosticStatus``):

===================  ==================================================================
count                refused
===================  ==================================================================
``bad_key``          the key is not ``gyro/<id>/rates``, ``gyro/<id>/rate`` or
                     ``gyro/<id>/status``
``invalid``          the payload is not a valid ``RateBatch`` / ``RateMessage`` /
                     ``EstimatorStatus``, or its ``gyro_id`` is not the key's
``no_rad_s``         an estimate without ``omega_z_rad_s`` (ω1 unknown to the estimator)
``no_omega1``        ωz = 0 exactly and no earlier ω1 of the gyro
``name_collision``   another gyro id already holds this id's ROS name
``gyro_limit``       ``max_gyros`` gyros are linked already
``unauthenticated``  with ``auth``: not signed with the gyro's key, or a tag that does
                     not verify (:class:`gyro_ident.protocol.verifier.SampleVerifier`)
``replayed``         with ``auth``: signed too long ago, or not after the key's newest
===================  ==================================================================

State is bounded: at most ``max_gyros`` links, each dropped (:meth:`BridgeCore.expire`)
when the gyro sent nothing for ``ttl_s``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from pydantic import ValidationError

from gyro_ident.protocol.auth import AuthPolicy
from gyro_ident.protocol.keys import gyro_id_from_key, rate_output_gyro, status_key
from gyro_ident.protocol.messages import EstimatorStatus, RateMessage
from gyro_ident.protocol.rates import decode_rate_attachment, rates_of
from gyro_ident.protocol.rmw_zenoh import (
    DIAGNOSTICS_QOS,
    SENSOR_DATA_QOS,
    Qos,
    encode_attachment,
    node_token,
    publisher_gid,
    publisher_token,
    topic_key,
)
from gyro_ident.protocol.ros2_messages import (
    DIAGNOSTIC_ARRAY,
    IMU,
    bridge_status,
    diagnostics_cdr,
    gyro_status,
    imu_message,
    stamp_ns,
    type_hash,
)
from gyro_ident.protocol.ros2_names import DIAGNOSTICS_TOPIC, frame_id, imu_topic, ros_name
from gyro_ident.protocol.verifier import SampleVerifier

__all__ = ["BridgeConfig", "BridgeCore", "GyroLink", "Publication", "Topic"]


@dataclass(frozen=True)
class BridgeConfig:
    """What the bridge is: its ROS identity and bounds.

    Attributes
    ----------
    domain_id
        ROS domain (``ROS_DOMAIN_ID``).
    zid
        The Zenoh session id, as rmw_zenoh writes it in tokens.
    node
        The ROS node name.
    namespace
        The ROS namespace of the node and of the gyros' topics.
    frame_id
        ``header.frame_id`` template; ``{id}`` is the gyro id.
    max_gyros
        Bound on the gyros linked at once.
    ttl_s
        A gyro silent this long is unlinked.
    stale_s
        A gyro without an estimate this long is STALE in the diagnostics.
    auth
        The gyros' keys: only rate and status samples signed by their estimator count
        (None: every well-formed sample does).
    """

    domain_id: int
    zid: str
    node: str = "gyro_ident_ros2"
    namespace: str = "/gyro"
    frame_id: str = "{id}"
    max_gyros: int = 1024
    ttl_s: float = 60.0
    stale_s: float = 2.0
    auth: AuthPolicy | None = None


@dataclass(frozen=True)
class Topic:
    """One rmw_zenoh publisher: its ROS type and QoS, data key, liveliness token, GID."""

    name: str
    ros_type: str
    qos: Qos
    key: str
    token: str
    gid: bytes


@dataclass
class GyroLink:
    """One gyro's ROS side: its Imu topic and what its stamps and std need."""

    gyro_id: str
    topic: Topic
    seq: int = 0
    offset_ns: int | None = None
    omega1_rad_s: float | None = None
    last_rate: RateMessage | None = None
    last_rate_s: float | None = None
    last_status: EstimatorStatus | None = None
    last_seen_s: float = 0.0


@dataclass(frozen=True)
class Publication:
    """One message to put: on ``topic`` (declared first when ``new``)."""

    topic: Topic
    payload: bytes
    attachment: bytes
    new: bool = False


@dataclass
class BridgeCore:
    """The bridge's state and decisions (the module's contract)."""

    config: BridgeConfig
    links: dict[str, GyroLink] = field(default_factory=dict)
    counts: Counter[str] = field(default_factory=Counter)
    _names: dict[str, str] = field(default_factory=dict)
    _entity_ids: int = 0
    _diag_seq: int = 0
    _verifier: SampleVerifier | None = None
    diagnostics_topic: Topic | None = None

    def __post_init__(self) -> None:
        if self.config.auth is not None:
            self._verifier = SampleVerifier(self.config.auth)
        self.diagnostics_topic = self._topic(DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY,
                                             DIAGNOSTICS_QOS)

    @property
    def node_token(self) -> str:
        """The node's liveliness token (``ros2 node list``)."""
        c = self.config
        return node_token(c.domain_id, c.zid, 0, c.namespace, c.node)

    def _topic(self, name: str, ros_type: str, qos: Qos) -> Topic:
        c = self.config
        self._entity_ids += 1
        thash = type_hash(ros_type)
        token = publisher_token(c.domain_id, c.zid, 0, self._entity_ids, c.namespace, c.node,
                                name, ros_type, thash, qos)
        return Topic(name, ros_type, qos, topic_key(c.domain_id, name, ros_type, thash), token,
                     publisher_gid(token))

    def _link(self, gyro_id: str) -> tuple[GyroLink | None, bool]:
        link = self.links.get(gyro_id)
        if link is not None:
            return link, False
        name = ros_name(gyro_id)
        holder = self._names.get(name)
        if holder is not None:
            self.counts["name_collision"] += 1
            return None, False
        if len(self.links) >= self.config.max_gyros:
            self.counts["gyro_limit"] += 1
            return None, False
        link = GyroLink(gyro_id, self._topic(imu_topic(self.config.namespace, gyro_id), IMU,
                                             SENSOR_DATA_QOS))
        self.links[gyro_id] = link
        self._names[name] = gyro_id
        return link, True

    def _verified(self, key: str, payload: bytes, attachment: bytes | None,
                  now_s: float) -> bool:
        """Whether the sample passes ``auth`` (always without it); a refusal is counted."""
        if self._verifier is None:
            return True
        kind, _ = self._verifier.judge(key, payload, attachment, round(now_s * 1e9))
        if kind is not None:
            self.counts[kind] += 1
            return False
        return True

    def _status(self, key: str, payload: bytes, attachment: bytes | None,
                now_s: float) -> EstimatorStatus | None:
        gyro_id = gyro_id_from_key(key)
        if gyro_id is None or key != status_key(gyro_id):
            self.counts["bad_key"] += 1
            return None
        if not self._verified(key, payload, attachment, now_s):  # before it is parsed
            return None
        try:
            msg = EstimatorStatus.model_validate_json(payload)
        except (ValidationError, ValueError):
            self.counts["invalid"] += 1
            return None
        if msg.gyro_id != gyro_id:
            self.counts["invalid"] += 1
            return None
        return msg

    def on_rates(self, key: str, payload: bytes, attachment: bytes | None,
                 now_s: float) -> list[Publication]:
        """A ``gyro/<id>/rates`` (or ``gyro/<id>/rate``) sample received at Unix time
        ``now_s``: the Imu message of each of its estimates that can be published (the
        others counted)."""
        self.counts["received"] += 1
        if rate_output_gyro(key) is None:
            self.counts["bad_key"] += 1
            return []
        if not self._verified(key, payload, attachment, now_s):  # before it is parsed
            return []
        try:
            rates = rates_of(key, payload)
        except ValueError:
            self.counts["invalid"] += 1
            return []
        times = decode_rate_attachment(attachment)
        out = [self._imu(rate, None if times is None else times[0], now_s) for rate in rates]
        return [p for p in out if p is not None]

    def _imu(self, rate: RateMessage, chunk_sent_s: float | None,
             now_s: float) -> Publication | None:
        """The Imu of one estimate, or None (counted)."""
        if rate.omega_z_rad_s is None:
            self.counts["no_rad_s"] += 1
            return None
        link, new = self._link(rate.gyro_id)
        if link is None:
            return None
        t = rate.t if rate.time_unit == "s" and math.isfinite(rate.t) else None
        if t is None:  # no device clock in seconds: stamped by the receive time
            stamp, offset = round(now_s * 1e9), link.offset_ns
        else:
            stamp, offset = stamp_ns(link.offset_ns, t, chunk_sent_s, now_s)
        c = self.config
        out = imu_message(rate, frame_id(c.frame_id, rate.gyro_id), stamp, link.omega1_rad_s)
        link.last_rate, link.last_rate_s, link.last_seen_s = rate, now_s, now_s
        if out.cdr is None:
            self.counts[out.reason or "invalid"] += 1
            return None
        link.offset_ns, link.omega1_rad_s = offset, out.omega1_rad_s
        link.seq += 1
        self.counts["published"] += 1
        return Publication(link.topic, out.cdr,
                           encode_attachment(link.seq, round(now_s * 1e9), link.topic.gid), new)

    def on_status(self, key: str, payload: bytes, now_s: float,
                  attachment: bytes | None = None) -> None:
        """A ``gyro/<id>/status`` sample: kept for the gyro's diagnostics."""
        status = self._status(key, payload, attachment, now_s)
        link = self.links.get(status.gyro_id) if status is not None else None
        if link is not None:
            link.last_status, link.last_seen_s = status, now_s

    def diagnostics(self, now_s: float) -> Publication:
        """The ``/diagnostics`` array: every linked gyro, then the bridge itself."""
        assert self.diagnostics_topic is not None
        statuses = [gyro_status(g, link.last_rate, link.last_status,
                                link.last_rate_s is None
                                or now_s - link.last_rate_s > self.config.stale_s,
                                link.omega1_rad_s)
                    for g, link in sorted(self.links.items())]
        self.counts["diagnostics"] += 1
        statuses.append(bridge_status(self.config.node, dict(self.counts)))
        stamp = round(now_s * 1e9)
        self._diag_seq += 1
        new = self._diag_seq == 1
        return Publication(self.diagnostics_topic, diagnostics_cdr(statuses, stamp),
                           encode_attachment(self._diag_seq, stamp, self.diagnostics_topic.gid),
                           new)

    def expire(self, now_s: float) -> list[GyroLink]:
        """Unlink every gyro silent for ``ttl_s``; returns them (to undeclare)."""
        gone = [link for link in self.links.values()
                if now_s - link.last_seen_s > self.config.ttl_s]
        for link in gone:
            del self.links[link.gyro_id]
            self._names.pop(ros_name(link.gyro_id), None)
        return gone
