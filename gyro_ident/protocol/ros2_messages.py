"""Our rate and status messages as ROS 2 messages, CDR-serialised by rosbags (pure).

``sensor_msgs/msg/Imu`` from a :class:`~gyro_ident.protocol.messages.RateMessage`:

==================================  =====================================================
field                               value
==================================  =====================================================
``header.stamp``                    the estimate's time, Unix (:func:`stamp_ns`)
``header.frame_id``                 configurable; the gyro id by default
``angular_velocity.z``              ``omega_z_rad_s`` (rad/s)
``angular_velocity_covariance[8]``  (``omega_z_std`` ω1)², (rad/s)², ω1 = Ωz/ωz (9)
``angular_velocity.x``, ``.y``      0, not measured: variance :data:`UNMEASURED_VARIANCE`
                                    on the diagonal, so that a filter fusing the whole
                                    vector gives them no weight
``orientation``                     identity, ``orientation_covariance[0] = -1``
``linear_acceleration``             0, ``linear_acceleration_covariance[0] = -1``
==================================  =====================================================

(-1 in element 0 is sensor_msgs/Imu's "no estimate of this element", REP 145.) A rate
message without ``omega_z_rad_s`` (ω1 unknown), or whose ω1 cannot be told (ωz = 0 and
no earlier ω1 of the gyro), has no Imu (:func:`imu_message` returns the reason).

``diagnostic_msgs/msg/DiagnosticArray``: one ``DiagnosticStatus`` per gyro
(:func:`gyro_status`): level from the latest estimate's warnings (info OK, warning WARN,
error ERROR) and STALE when no estimate came within the stale time; its warnings as
key/values (code -> message), with the rate, its std and the estimator's counters.

Time stamps (:func:`stamp_ns`): an estimate's ``t`` is the device's time in seconds. It is
mapped to Unix time by an offset per gyro, measured at its first estimate as the
wall-clock publish time of the chunk that completed it (the rate sample's latency
attachment) minus its ``t``, so that stamps advance exactly as the device's clock.
The offset is measured again when the mapping is more than :data:`REANCHOR_S` off (a
restarted or paused stream). Without the attachment the receive time takes its place.

Serialisation is rosbags' (``serialize_cdr``: little-endian CDR with its 4-byte
encapsulation header), with the typestore of :data:`~gyro_ident.protocol.rmw_zenoh.DISTRO`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from gyro_ident.protocol.messages import EstimatorStatus, RateMessage
from gyro_ident.protocol.rates import omega1_of

__all__ = [
    "DIAGNOSTIC_ARRAY",
    "IMU",
    "REANCHOR_S",
    "UNMEASURED_VARIANCE",
    "ImuOut",
    "bridge_status",
    "diagnostics_cdr",
    "gyro_status",
    "imu_message",
    "message_definition",
    "stamp_ns",
    "type_hash",
    "typestore",
]

IMU = "sensor_msgs/msg/Imu"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
#: Variance of the axes a single-axis gyro does not measure, (rad/s)².
UNMEASURED_VARIANCE = 1e6
#: A stamp mapping this far (s) from the wall clock is measured again.
REANCHOR_S = 1.0
#: DiagnosticStatus levels by our warning severities.
_LEVELS = {"info": 0, "warning": 1, "error": 2}
STALE = 3
#: A covariance that says "no estimate of this element" (element 0 = -1), read-only.
_NOT_PROVIDED = np.array([-1.0] + [0.0] * 8)
_NOT_PROVIDED.flags.writeable = False


@functools.cache
def typestore() -> Typestore:
    """rosbags' typestore of the targeted distribution (built once)."""
    return get_typestore(Stores.ROS2_JAZZY)


def type_hash(ros_type: str) -> str:
    """``RIHS01_<hex>`` of ``ros_type`` in the targeted distribution."""
    return str(typestore().hash_rihs01(ros_type))


def message_definition(ros_type: str) -> str:
    """The ``ros2msg`` definition of ``ros_type`` with its dependencies."""
    return str(typestore().generate_msgdef(ros_type, ros_version=2)[0])


def stamp_ns(offset_ns: int | None, t_s: float, chunk_publish_s: float | None,
             receive_s: float) -> tuple[int, int]:
    """The Unix stamp (ns) of an estimate at device time ``t_s``, and the offset to keep.

    Parameters
    ----------
    offset_ns
        The gyro's offset (Unix − device time, integer ns: stamps keep the device's
        spacing to the ns) so far; None before its first estimate.
    t_s
        The estimate's device time, s.
    chunk_publish_s
        Wall-clock publish time of the chunk that completed it (Unix s), or None.
    receive_s
        When the estimate was received (Unix s): the reference without a publish time.

    Returns
    -------
    tuple
        (stamp in ns since the Unix epoch, the offset for the next estimate).
    """
    wall_ns = round((chunk_publish_s if chunk_publish_s is not None else receive_s) * 1e9)
    t_ns = round(t_s * 1e9)
    if offset_ns is None or abs(offset_ns + t_ns - wall_ns) > REANCHOR_S * 1e9:
        offset_ns = wall_ns - t_ns
    return max(0, offset_ns + t_ns), offset_ns


def _time(ns: int) -> Any:
    return typestore().types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                            nanosec=ns % 1_000_000_000)


def _header(ns: int, frame_id: str) -> Any:
    return typestore().types["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame_id)


@dataclass(frozen=True)
class ImuOut:
    """An Imu built from one rate message.

    Attributes
    ----------
    cdr
        The serialised message, or None when there is none (``reason`` says why).
    omega1_rad_s
        ω1 used for the std, to remember for the gyro's next estimate.
    reason
        Why there is no message (``no_rad_s``: ω1 unknown to the estimator;
        ``no_omega1``: ωz = 0 and no earlier ω1).
    """

    cdr: bytes | None
    omega1_rad_s: float | None
    reason: str | None = None


def imu_message(rate: RateMessage, frame_id: str, stamp: int,
                omega1_rad_s: float | None = None) -> ImuOut:
    """The ``sensor_msgs/msg/Imu`` of ``rate`` (the module's table), stamped ``stamp`` ns.

    ``omega1_rad_s`` is the gyro's last known ω1, used when this message's ωz is 0.
    """
    if rate.omega_z_rad_s is None:
        return ImuOut(None, omega1_rad_s, "no_rad_s")
    w1 = omega1_of({"omega_z_rad_s": rate.omega_z_rad_s, "omega_z": rate.omega_z})
    w1 = w1 if w1 is not None else omega1_rad_s
    if w1 is None:
        return ImuOut(None, None, "no_omega1")
    types = typestore().types
    vector = types["geometry_msgs/msg/Vector3"]
    u = UNMEASURED_VARIANCE
    rate_cov = np.array([u, 0.0, 0.0, 0.0, u, 0.0, 0.0, 0.0, (rate.omega_z_std * w1) ** 2])
    msg = types[IMU](
        header=_header(stamp, frame_id),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=_NOT_PROVIDED,
        angular_velocity=vector(x=0.0, y=0.0, z=float(rate.omega_z_rad_s)),
        angular_velocity_covariance=rate_cov,
        linear_acceleration=vector(x=0.0, y=0.0, z=0.0),
        linear_acceleration_covariance=_NOT_PROVIDED,
    )
    return ImuOut(bytes(typestore().serialize_cdr(msg, IMU)), w1)


def _num(value: float | None) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.9g}"


def gyro_status(gyro_id: str, rate: RateMessage | None, status: EstimatorStatus | None,
                stale: bool, omega1_rad_s: float | None = None) -> Any:
    """The ``diagnostic_msgs/msg/DiagnosticStatus`` of one gyro (the module's rules)."""
    types = typestore().types
    kv = types["diagnostic_msgs/msg/KeyValue"]
    values: list[Any] = []
    level, summary = 0, "ok"
    if rate is not None:
        worst = max(rate.warnings, key=lambda w: _LEVELS[w.severity], default=None)
        if worst is not None and _LEVELS[worst.severity] > 0:
            level, summary = _LEVELS[worst.severity], worst.message
        std_rad_s = rate.omega_z_std * omega1_rad_s if omega1_rad_s else None
        values += [kv(key="omega_z_rad_s", value=_num(rate.omega_z_rad_s)),
                   kv(key="omega_z_std_rad_s", value=_num(std_rad_s)),
                   kv(key="method", value=rate.method), kv(key="seq", value=str(rate.seq))]
        values += [kv(key=w.code, value=w.message) for w in rate.warnings]
    else:
        summary = "no estimate yet"
    if status is not None:
        values += [kv(key="state", value=status.state),
                   kv(key="estimates_published", value=str(status.estimates_published)),
                   kv(key="estimator_node", value=status.node)]
        values += [kv(key=f"fault.{k}", value=str(n)) for k, n in sorted(status.faults.items())]
    if stale:
        level, summary = STALE, "no estimate within the stale time"
    return types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=level, name=f"gyro_ident: {gyro_id}", message=summary, hardware_id=gyro_id,
        values=values)


def bridge_status(node: str, counts: dict[str, int]) -> Any:
    """The bridge's own ``DiagnosticStatus``: its counters as key/values, WARN while it
    has refused anything (every count but ``published``, ``diagnostics`` and
    ``received``)."""
    types = typestore().types
    refused = {k: n for k, n in counts.items()
               if k not in ("published", "diagnostics", "received") and n}
    summary = ("refused " + ", ".join(f"{k} {n}" for k, n in sorted(refused.items()))
               if refused else "ok")
    return types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=1 if refused else 0, name=f"gyro_ident: ros2 bridge {node}", message=summary,
        hardware_id=node,
        values=[types["diagnostic_msgs/msg/KeyValue"](key=k, value=str(n))
                for k, n in sorted(counts.items())])


def diagnostics_cdr(statuses: Sequence[Any], stamp: int, frame_id: str = "") -> bytes:
    """A serialised ``DiagnosticArray`` of ``statuses`` stamped ``stamp`` ns."""
    msg = typestore().types[DIAGNOSTIC_ARRAY](header=_header(stamp, frame_id),
                                              status=list(statuses))
    return bytes(typestore().serialize_cdr(msg, DIAGNOSTIC_ARRAY))
