"""A gyro-ident recording as a rosbag2 bag (MCAP storage) that ROS 2 tools read.

Every ``gyro/<id>/rates`` (in a recording without batches: ``gyro/<id>/rate``) and
``gyro/<id>/status`` sample of the recording goes, in
receive order, through the same decisions as the live bridge
(:class:`~gyro_ident.protocol.ros2_bridge.BridgeCore`): the same Imu per rate message,
the same stamps, names and refusals, and a ``/diagnostics`` array per second of the
recording's receive time. The bag is written by rosbags' rosbag2 writer (metadata.yaml
version 9 beside one MCAP file: profile ``ros2``, schema encoding ``ros2msg``, message
encoding ``cdr``, each channel with its ``offered_qos_profiles``); each message's log
time is the receive time of the sample it came from.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos as BagQos
from rosbags.interfaces import (
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer

from gyro_ident.errors import UsageError
from gyro_ident.offline.recording import iter_recorded_samples, scan_recording
from gyro_ident.protocol.keys import gyro_id_from_key, rate_key, rates_key, status_key
from gyro_ident.protocol.rmw_zenoh import Qos
from gyro_ident.protocol.ros2_bridge import BridgeConfig, BridgeCore, Publication
from gyro_ident.protocol.ros2_messages import typestore

__all__ = ["ExportSummary", "bag_qos", "export_ros2"]

#: rmw's infinite duration, as ``ros2 bag`` writes it for default durations.
_INFINITE = QosTime(sec=9223372036, nsec=854775807)


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_ros2` wrote: messages per topic and the bridge's counts."""

    path: Path
    messages: dict[str, int]
    counts: dict[str, int]


def bag_qos(qos: Qos) -> BagQos:
    """Our QoS profile as rosbags' (for ``offered_qos_profiles``)."""
    return BagQos(history=QosHistory(qos.history), depth=qos.depth,
                  reliability=QosReliability(qos.reliability),
                  durability=QosDurability(qos.durability), deadline=_INFINITE,
                  lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
                  liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


def _counted(raw_counts: Mapping[str, int], key_of: Callable[[str], str]) -> int:
    """Samples of ``raw_counts`` on keys ``key_of(<id>)``."""
    return sum(n for key, n in raw_counts.items()
               if (g := gyro_id_from_key(key)) is not None and key == key_of(g))


def export_ros2(recording: Path, out: Path, *, namespace: str = "/gyro",
                frame_id: str = "{id}", diagnostics_period_s: float = 1.0,
                allow_truncated: bool = False) -> ExportSummary:
    """Write the bag directory ``out`` from ``recording`` (the module's contract); with
    ``allow_truncated`` from the complete chunks of a recording cut short (a killed
    recorder), a warning logged.

    Raises
    ------
    UsageError
        ``out`` exists (it is never overwritten).
    RecordingError
        The recording is missing or damaged.
    """
    if out.exists():
        raise UsageError(f"{out}: exists; give a new directory (a bag is never overwritten)")
    # RecordingError before anything is written
    scan = scan_recording(recording, allow_truncated=allow_truncated)
    batched = _counted(scan.raw_counts, rates_key)
    if not batched and not _counted(scan.raw_counts, rate_key):
        raise UsageError(f"{recording}: holds no gyro/<id>/rates or gyro/<id>/rate samples "
                         "(record the estimator's output, e.g. gyro-ident record --key "
                         "'gyro/**')")
    # the batches when the recording has them (a --per-estimate-rate node sends both)
    rate_of = rates_key if batched else rate_key
    core = BridgeCore(BridgeConfig(domain_id=0, zid="0", namespace=namespace,
                                   frame_id=frame_id, ttl_s=float("inf")))
    written: Counter[str] = Counter()
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections: dict[str, Any] = {}

        def write(pub: Publication, ns: int) -> None:
            conn = connections.get(pub.topic.name)
            if conn is None:
                conn = connections[pub.topic.name] = writer.add_connection(
                    pub.topic.name, pub.topic.ros_type, typestore=typestore(),
                    offered_qos_profiles=[bag_qos(pub.topic.qos)])
            writer.write(conn, ns, pub.payload)
            written[pub.topic.name] += 1

        next_diag: int | None = None
        period_ns = round(diagnostics_period_s * 1e9)
        for rec in iter_recorded_samples(recording, allow_truncated=allow_truncated):
            ns, sample = rec.log_time_ns, rec.sample
            gyro_id = gyro_id_from_key(sample.key)
            if gyro_id is None:
                continue
            if sample.key == rate_of(gyro_id):
                for pub in core.on_rates(sample.key, sample.payload, sample.attachment,
                                         ns / 1e9):
                    write(pub, ns)
            elif sample.key == status_key(gyro_id):
                core.on_status(sample.key, sample.payload, ns / 1e9)
            else:
                continue
            if core.links:
                if next_diag is None:
                    next_diag = ns + period_ns
                while ns >= next_diag:
                    write(core.diagnostics(next_diag / 1e9), next_diag)
                    next_diag += period_ns
    return ExportSummary(out, dict(written), dict(core.counts))

