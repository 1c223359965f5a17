"""ROS 2 output without Zenoh: rmw_zenoh keys, tokens, QoS and attachments; the Imu and
DiagnosticArray bytes; gyro ids as ROS names; the bridge's decisions; the rosbag2 export.

References: the Jazzy type hashes are the values public rmw_zenoh-compatible code pins
for ROS 2 Jazzy (and rosbags' ``hash_rihs01`` computes); CDR bytes are read back by
rosbags' deserialiser and, for the header, by ``struct`` from the CDR layout; the QoS
strings follow rmw_zenoh's ``qos_to_keyexpr`` by hand; the bag is read by rosbags'
AnyReader and its MCAP file by the ``mcap`` library.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from gyro_ident.errors import UsageError
from gyro_ident.offline.recording import RawSample, RecordingWriter
from gyro_ident.offline.ros2_export import export_ros2
from gyro_ident.protocol.keys import GYRO_ID_RE
from gyro_ident.protocol.messages import EstimatorStatus, RateBatch, RateMessage
from gyro_ident.protocol.rates import encode_rate_attachment
from gyro_ident.protocol.rmw_zenoh import (
    DIAGNOSTICS_QOS,
    SENSOR_DATA_QOS,
    decode_attachment,
    encode_attachment,
    node_token,
    publisher_gid,
    publisher_token,
    topic_key,
)
from gyro_ident.protocol.ros2_bridge import BridgeConfig, BridgeCore, Publication
from gyro_ident.protocol.ros2_messages import (
    DIAGNOSTIC_ARRAY,
    IMU,
    REANCHOR_S,
    UNMEASURED_VARIANCE,
    diagnostics_cdr,
    gyro_status,
    imu_message,
    stamp_ns,
    type_hash,
)
from gyro_ident.protocol.ros2_names import ROS_NAME_RE, imu_topic, ros_name

#: ROS 2 Jazzy's RIHS01 hashes (REP 2011) of the two message types.
JAZZY_IMU = "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
JAZZY_DIAGNOSTIC_ARRAY = "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
JAZZY = get_typestore(Stores.ROS2_JAZZY)
OMEGA1 = 6283.19


def rate(gyro_id: str = "g1", seq: int = 1, t: float = 0.01, wz: float = 1e-3,
         std: float = 2e-6, **extra: object) -> RateMessage:
    fields: dict[str, object] = dict(
        gyro_id=gyro_id, seq=seq, t=t, omega_z=wz, omega_z_rad_s=wz * OMEGA1,
        omega_z_std=std, a1=1.0, a2=0.1, psi1=0.0, psi2=0.0, method="dynamic")
    fields.update(extra)
    return RateMessage.model_validate(fields)


def test_type_hashes_are_jazzys() -> None:
    assert type_hash(IMU) == JAZZY_IMU == JAZZY.hash_rihs01(IMU)
    assert type_hash(DIAGNOSTIC_ARRAY) == JAZZY_DIAGNOSTIC_ARRAY


def test_topic_key_and_tokens() -> None:
    assert topic_key(0, "/gyro/g1/imu", IMU, JAZZY_IMU) == (
        "0/gyro/g1/imu/sensor_msgs::msg::dds_::Imu_/" + JAZZY_IMU)
    assert node_token(3, "zid", 0, "/gyro", "bridge") == "@ros2_lv/3/zid/0/0/NN/%/%gyro/bridge"
    assert node_token(0, "z", 0, "/", "n") == "@ros2_lv/0/z/0/0/NN/%/%/n"
    token = publisher_token(0, "zid", 0, 7, "/gyro", "bridge", "/gyro/g1/imu", IMU, JAZZY_IMU,
                            SENSOR_DATA_QOS)
    assert token == ("@ros2_lv/0/zid/0/7/MP/%/%gyro/bridge/%gyro%g1%imu/"
                     f"sensor_msgs::msg::dds_::Imu_/{JAZZY_IMU}/2:2:,5:,:,:,,")
    assert publisher_gid(token) == hashlib.sha256(token.encode()).digest()[:16]


def test_qos_tokens_against_rmw_zenoh_defaults() -> None:
    """qos_to_keyexpr writes a field only where it differs from reliable, transient
    local, keep last 42; durations and liveliness at their defaults are empty."""
    assert SENSOR_DATA_QOS.token() == "2:2:,5:,:,:,,"
    assert DIAGNOSTICS_QOS.token() == ":2:,1:,:,:,,"
    assert SENSOR_DATA_QOS.best_effort and not DIAGNOSTICS_QOS.best_effort


def test_attachment_layout() -> None:
    gid = bytes(range(16))
    data = encode_attachment(5, 1_700_000_000_123_456_789, gid)
    assert len(data) == 33
    assert struct.unpack("<q", data[:8])[0] == 5
    assert struct.unpack("<q", data[8:16])[0] == 1_700_000_000_123_456_789
    assert data[16] == 16 and data[17:] == gid
    assert decode_attachment(data) == (5, 1_700_000_000_123_456_789, gid)
    for bad in (data[:-1], data + b"\0", data[:16] + b"\x0f" + data[17:]):
        with pytest.raises(ValueError):
            decode_attachment(bad)
    with pytest.raises(ValueError):
        encode_attachment(1, 1, b"short")


def test_imu_fields_and_bytes() -> None:
    msg = rate(wz=1e-3, std=2e-6)
    stamp = 1_700_000_123_250_000_000
    out = imu_message(msg, "g1_link", stamp)
    assert out.cdr is not None and out.reason is None
    assert out.omega1_rad_s == pytest.approx(OMEGA1, rel=1e-12)
    # CDR little-endian encapsulation, then builtin_interfaces/Time and the frame id
    assert out.cdr[:4] == b"\x00\x01\x00\x00"
    sec, nanosec, n = struct.unpack_from("<iIi", out.cdr, 4)
    assert (sec, nanosec) == (1_700_000_123, 250_000_000)
    assert out.cdr[16:16 + n] == b"g1_link\0"
    imu = JAZZY.deserialize_cdr(out.cdr, IMU)
    assert imu.angular_velocity.z == pytest.approx(1e-3 * OMEGA1, rel=1e-15)
    assert (imu.angular_velocity.x, imu.angular_velocity.y) == (0.0, 0.0)
    cov = imu.angular_velocity_covariance
    assert cov[8] == pytest.approx((2e-6 * OMEGA1) ** 2, rel=1e-12)
    assert cov[0] == cov[4] == UNMEASURED_VARIANCE
    assert [cov[i] for i in (1, 2, 3, 5, 6, 7)] == [0.0] * 6
    assert imu.orientation_covariance[0] == -1.0
    assert imu.linear_acceleration_covariance[0] == -1.0
    assert imu.orientation.w == 1.0


def test_imu_refusals_and_omega1_memory() -> None:
    assert imu_message(rate(omega_z_rad_s=None), "g1", 0).reason == "no_rad_s"
    zero = rate(wz=0.0)
    assert imu_message(zero, "g1", 0).reason == "no_omega1"
    later = imu_message(zero, "g1", 0, omega1_rad_s=OMEGA1)
    assert later.cdr is not None
    imu = JAZZY.deserialize_cdr(later.cdr, IMU)
    assert imu.angular_velocity_covariance[8] == pytest.approx((2e-6 * OMEGA1) ** 2)


def test_stamps_follow_the_device_clock_and_reanchor() -> None:
    publish_ns = 1_800_000_000_000_000_000
    publish = publish_ns / 1e9
    ns, offset = stamp_ns(None, 0.01, publish, publish + 0.3)
    assert ns == publish_ns and offset == publish_ns - 10_000_000
    later, same = stamp_ns(offset, 0.02, publish + 0.5, publish + 0.6)  # jittery arrival
    assert same == offset and later - ns == 10_000_000
    restarted, new = stamp_ns(offset, 0.01, publish + 60.0, publish + 60.0)
    assert new != offset and restarted == publish_ns + 60_000_000_000
    within, kept = stamp_ns(offset, 0.03 + REANCHOR_S * 0.9, None, publish + 0.03)
    assert kept == offset  # no attachment: the receive time, still within the bound
    assert within == offset + round((0.03 + REANCHOR_S * 0.9) * 1e9)


def test_diagnostic_levels() -> None:
    warned = rate(warnings=[{"code": "sigma2_bias", "severity": "warning", "message": "bias"},
                            {"code": "note", "severity": "info", "message": "fyi"}])
    status = EstimatorStatus(gyro_id="g1", node="e1", state="running", chunks_ok=3,
                             estimates_published=9, faults={"gap": 2})
    cdr = diagnostics_cdr([gyro_status("g1", warned, status, False, OMEGA1),
                           gyro_status("g2", rate("g2"), None, False, OMEGA1),
                           gyro_status("g3", rate("g3", warnings=[
                               {"code": "saturated", "severity": "error", "message": "x"}]),
                               None, False),
                           gyro_status("g4", rate("g4"), None, True)], 5)
    array = JAZZY.deserialize_cdr(cdr, DIAGNOSTIC_ARRAY)
    assert [s.level for s in array.status] == [1, 0, 2, 3]
    first = {kv.key: kv.value for kv in array.status[0].values}
    assert first["sigma2_bias"] == "bias" and first["fault.gap"] == "2"
    assert float(first["omega_z_std_rad_s"]) == pytest.approx(2e-6 * OMEGA1)
    assert array.status[0].hardware_id == "g1"


def test_ros_names() -> None:
    assert ros_name("g1") == "g1" and ros_name("imu_left2") == "imu_left2"
    digest = hashlib.sha256(b"1").hexdigest()[:16]
    assert ros_name("1") == f"g_1_{digest}"
    digest = hashlib.sha256(b"imu-left").hexdigest()[:16]
    assert ros_name("imu-left") == f"g_imu_left_{digest}"
    for odd in ("a__b", "a_", "_a", "-", "A-B", "9lives", "g1\n"):
        assert ros_name(odd) != odd and ROS_NAME_RE.match(ros_name(odd))
    assert imu_topic("/gyro", "g1") == "/gyro/g1/imu" and imu_topic("/", "g1") == "/g1/imu"


def test_a_trailing_newline_makes_no_gyro_id() -> None:
    """``$`` matches before a final newline; ids, keys and ROS names must not."""
    from gyro_ident.protocol.keys import gyro_id_from_key, validate_gyro_id

    with pytest.raises(ValueError, match="gyro id"):
        validate_gyro_id("g1\n")
    assert gyro_id_from_key("gyro/g1\n/signals") is None
    assert gyro_id_from_key("gyro/g1/signals") == "g1"
    assert ROS_NAME_RE.match("g1\n") is None


@settings(max_examples=300, deadline=None)
@given(st.lists(st.from_regex(GYRO_ID_RE, fullmatch=True), min_size=2, max_size=20,
                unique=True))
def test_ros_names_are_valid_and_distinct(ids: list[str]) -> None:
    names = [ros_name(i) for i in ids]
    assert all(ROS_NAME_RE.match(n) for n in names)
    assert len(set(names)) == len(names)


def core(**kw: object) -> BridgeCore:
    return BridgeCore(BridgeConfig(domain_id=0, zid="zid", **kw))  # type: ignore[arg-type]


def payload(msg: RateMessage) -> bytes:
    """One rate message alone, as on ``gyro/<id>/rate``."""
    return msg.model_dump_json().encode()


def batch(*msgs: RateMessage, gyro_id: str | None = None) -> bytes:
    """A ``gyro/<id>/rates`` batch of ``msgs`` (of the first row's gyro by default)."""
    return RateBatch(gyro_id=gyro_id or msgs[0].gyro_id, rates=list(msgs)).model_dump_json(
        ).encode()


def _stamp_ns(pub: Publication) -> int:
    stamp = JAZZY.deserialize_cdr(pub.payload, IMU).header.stamp
    return int(stamp.sec) * 10**9 + int(stamp.nanosec)


def test_bridge_publishes_and_counts_every_refusal() -> None:
    c = core(max_gyros=2)
    now = 1_800_000_000.0
    att = encode_rate_attachment(now, now + 0.001)
    first, second = c.on_rates("gyro/g1/rates", batch(rate(), rate(seq=2, t=0.02)), att,
                               now + 0.002)  # a batch: one Imu per row, in order
    assert first.new and first.topic.name == "/gyro/g1/imu" and not second.new
    assert [decode_attachment(p.attachment)[0] for p in (first, second)] == [1, 2]
    assert JAZZY.deserialize_cdr(second.payload, IMU).header.frame_id == "g1"
    assert _stamp_ns(second) - _stamp_ns(first) == 10_000_000  # device times 0.01, 0.02
    [alone] = c.on_rates("gyro/g1/rate", payload(rate(seq=3, t=0.03)), att, now + 0.01)
    assert decode_attachment(alone.attachment)[0] == 3  # a per-estimate message
    assert _stamp_ns(alone) - _stamp_ns(first) == 20_000_000
    assert c.on_rates("gyro/g1/status", batch(rate()), None, 0) == []
    assert c.on_rates("gyro/g1/rates", b"{not json", None, 0) == []
    assert c.on_rates("gyro/g2/rates", batch(rate()), None, 0) == []  # id not the key's
    assert c.on_rates("gyro/g1/rates", payload(rate()), None, 0) == []  # not a batch
    assert c.on_rates("gyro/g1/rate", batch(rate()), None, 0) == []  # not one message
    [kept] = c.on_rates("gyro/g1/rates", batch(rate(seq=4, t=0.04, omega_z_rad_s=None),
                                               rate(seq=5, t=0.05)), att, now + 0.02)
    assert decode_attachment(kept.attachment)[0] == 4  # the row without rad/s left out
    assert c.on_rates("gyro/z0/rates", batch(rate("z0", wz=0.0)), None, 0) == []
    assert c.on_rates("gyro/g3/rates", batch(rate("g3")), None, 0) == []  # limit of 2
    assert dict(c.counts) == {"received": 10, "published": 4, "bad_key": 1, "invalid": 4,
                              "no_rad_s": 1, "no_omega1": 1, "gyro_limit": 1}


def test_bridge_with_keys_publishes_only_what_the_estimator_signed(tmp_path: Path) -> None:
    """A forged batch on gyro/g1/rates (unsigned, signed with another key, or signed for
    another key expression), a signed one replayed, and a status without a signature never
    reach ROS; the signed ones do, every row."""
    from gyro_ident.protocol.auth import AuthPolicy, load_keys, sign_output, write_key

    write_key(tmp_path / "k", "g1")
    write_key(tmp_path / "other", "g1")
    ring = load_keys(tmp_path / "k")
    key, other = ring.require("g1"), load_keys(tmp_path / "other").require("g1")
    c = core(auth=AuthPolicy(ring))
    now = 1_800_000_000.0
    lat = encode_rate_attachment(now, now + 0.001)
    body = batch(rate(), rate(seq=2, t=0.02))

    def signed(k: bytes, b: bytes, at: float, key_expr: str = "gyro/g1/rates") -> bytes:
        return sign_output(k, key_expr, lat, b, round(at * 1e9))

    good = signed(key, body, now)
    assert len(c.on_rates("gyro/g1/rates", body, good, now + 0.002)) == 2
    forged = batch(rate(seq=3, t=0.03, wz=2e-3))
    assert c.on_rates("gyro/g1/rates", forged, lat, now + 0.01) == []
    assert c.on_rates("gyro/g1/rates", forged, signed(other, forged, now + 0.01),
                      now + 0.01) == []
    assert c.on_rates("gyro/g1/rates", forged, signed(key, forged, now + 0.01,
                                                      "gyro/g1/rate"), now + 0.01) == []
    assert c.on_rates("gyro/g1/rates", body, good, now + 0.02) == []  # replayed
    c.on_status("gyro/g1/status", EstimatorStatus(
        gyro_id="g1", node="rogue", state="running", chunks_ok=1, last_seq=0,
        estimates_published=1).model_dump_json().encode(), now + 0.03)
    assert c.links["g1"].last_status is None
    nxt = batch(rate(seq=3, t=0.03))
    assert len(c.on_rates("gyro/g1/rates", nxt, signed(key, nxt, now + 0.04),
                          now + 0.04)) == 1
    alone = payload(rate(seq=4, t=0.04))
    assert len(c.on_rates("gyro/g1/rate", alone, signed(key, alone, now + 0.05,
                                                        "gyro/g1/rate"), now + 0.05)) == 1
    assert (c.counts["published"], c.counts["unauthenticated"], c.counts["replayed"]) == \
        (4, 4, 1)


def test_an_id_named_like_a_mapped_name_is_mapped_itself() -> None:
    """A gyro id of the mapped form cannot take the mapped id's topic (it was a valid
    ROS name, so it kept it, and squatted it: the keyed gyro's rates were refused as
    ``name_collision`` while the squatter published)."""
    squat = ros_name("g-1")
    assert ROS_NAME_RE.match(squat)
    digest = hashlib.sha256(squat.encode()).hexdigest()[:16]
    assert ros_name(squat) == f"g_g_g_1_{squat.rsplit('_', 1)[1]}_{digest}" != squat
    c = core()
    assert len(c.on_rates(f"gyro/{squat}/rates", batch(rate(squat)), None, 100.0)) == 1
    assert len(c.on_rates("gyro/g-1/rates", batch(rate("g-1")), None, 100.0)) == 1
    assert c.counts["name_collision"] == 0
    assert ros_name("g_1_6b86b273") == "g_1_6b86b273"  # not of the mapped form: kept


def test_bridge_name_collision_and_expiry() -> None:
    c = core(ttl_s=10.0)
    assert len(c.on_rates("gyro/g1/rates", batch(rate("g1")), None, 100.0)) == 1
    # two ids of one name (equal 64-bit hash prefixes: none is known) meet this rule
    c._names[ros_name("g-2")] = "g1"
    assert c.on_rates("gyro/g-2/rates", batch(rate("g-2")), None, 100.0) == []
    assert c.counts["name_collision"] == 1 and list(c.links) == ["g1"]
    gone = c.expire(111.0)
    assert [g.gyro_id for g in gone] == ["g1"] and not c.links
    assert c._names.get("g1") is None
    assert len(c.on_rates("gyro/g1/rates", batch(rate("g1")), None, 112.0)) == 1


def test_bridge_diagnostics_list_gyros_then_itself() -> None:
    c = core()
    c.on_rates("gyro/g1/rates", batch(rate(), rate(seq=2, t=0.02)), None, 50.0)
    c.on_status("gyro/g1/status", EstimatorStatus(
        gyro_id="g1", node="e1", state="running", chunks_ok=1).model_dump_json().encode(), 50.0)
    array = JAZZY.deserialize_cdr(c.diagnostics(60.0).payload, DIAGNOSTIC_ARRAY)
    assert [s.name for s in array.status] == ["gyro_ident: g1",
                                              "gyro_ident: ros2 bridge gyro_ident_ros2"]
    assert array.status[0].level == 3  # 10 s without an estimate: stale
    counts = {kv.key: kv.value for kv in array.status[1].values}
    assert counts["published"] == "2"


#: Estimates per ``gyro/<id>/rates`` batch in the recordings built here.
BATCH_ROWS = 8


def _rate_samples(rates: list[RateMessage], batched: bool, single: bool
                  ) -> list[tuple[int, RawSample]]:
    """The samples an estimator sends for ``rates``, each with the index of its first
    estimate: runs of at most :data:`BATCH_ROWS` consecutive estimates of one gyro as
    ``gyro/<id>/rates`` batches when ``batched``, each estimate alone on
    ``gyro/<id>/rate`` (after its batch) when ``single``."""
    runs: list[list[tuple[int, RateMessage]]] = []
    for i, m in enumerate(rates):
        if runs and len(runs[-1]) < BATCH_ROWS and runs[-1][0][1].gyro_id == m.gyro_id:
            runs[-1].append((i, m))
        else:
            runs.append([(i, m)])
    out = []
    for run in runs:
        gid = run[0][1].gyro_id
        if batched:
            out.append((run[0][0], RawSample(key=f"gyro/{gid}/rates",
                                             payload=batch(*(m for _, m in run)),
                                             encoding="application/json")))
        if single:
            out += [(i, RawSample(key=f"gyro/{gid}/rate", payload=payload(m),
                                  encoding="application/json")) for i, m in run]
    return out


def write_recording(path: Path, rates: list[RateMessage], extra: list[RawSample], *,
                    batched: bool = True, single: bool = False) -> None:
    """A recording of the samples of ``rates`` (:func:`_rate_samples`; one estimate every
    10 ms from a fixed time, a sample received at its first estimate's time with its
    latency attachment) plus ``extra``, 10 ms apart after the last estimate."""
    with path.open("wb") as fh:
        w = RecordingWriter(fh)
        w.start({"test": "ros2"})
        t0 = 1_800_000_000_000_000_000
        for i, sample in _rate_samples(rates, batched, single):
            ns = t0 + i * 10_000_000
            att = encode_rate_attachment(ns / 1e9 - 0.001, ns / 1e9)
            w.write(dataclasses.replace(sample, attachment=att), ns)
        for j, sample in enumerate(extra):
            w.write(sample, t0 + (len(rates) + j) * 10_000_000)
        w.finish()


def test_export_ros2_bag(tmp_path: Path) -> None:
    rates = [rate("g1", seq=i, t=0.01 * (i + 1), wz=1e-3 * (1 + i / 300)) for i in range(300)]
    rates += [rate("imu-left", seq=i, t=0.01 * (i + 1)) for i in range(50)]
    rates.append(rate("g1", seq=999, omega_z_rad_s=None))
    status = EstimatorStatus(gyro_id="g1", node="e1", state="running", chunks_ok=1)
    write_recording(tmp_path / "rec.mcap", rates, [RawSample(
        key="gyro/g1/status", payload=status.model_dump_json().encode(),
        encoding="application/json")])
    summary = export_ros2(tmp_path / "rec.mcap", tmp_path / "bag")
    left = imu_topic("/gyro", "imu-left")
    assert summary.messages["/gyro/g1/imu"] == 300 and summary.messages[left] == 50
    assert summary.counts["no_rad_s"] == 1
    with AnyReader([tmp_path / "bag"], default_typestore=JAZZY) as reader:
        topics = {c.topic: c for c in reader.connections}
        assert topics["/gyro/g1/imu"].msgtype == IMU
        assert topics["/diagnostics"].msgtype == DIAGNOSTIC_ARRAY
        assert topics["/gyro/g1/imu"].ext.offered_qos_profiles[0].depth == 5
        seen: list[float] = []
        n = 0
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            n += 1
            if conn.topic == "/gyro/g1/imu":
                seen.append(msg.angular_velocity.z)
    assert n == sum(summary.messages.values())
    assert seen == pytest.approx([m.omega_z_rad_s for m in rates[:300]], rel=1e-15)
    mcap_file = next((tmp_path / "bag").glob("*.mcap"))
    with mcap_file.open("rb") as fh:
        mcap = make_reader(fh)
        header = mcap.get_header()
        summary_rec = mcap.get_summary()
        assert summary_rec is not None
        assert header.profile == "ros2"
        assert {s.encoding for s in summary_rec.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary_rec.channels.values()} == {"cdr"}
        for channel in summary_rec.channels.values():
            assert "offered_qos_profiles" in channel.metadata
    assert "cdr" in (summary.path / "metadata.yaml").read_text()


def test_export_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    write_recording(tmp_path / "rec.mcap", [rate()], [])
    (tmp_path / "bag").mkdir()
    with pytest.raises(UsageError, match="exists"):
        export_ros2(tmp_path / "rec.mcap", tmp_path / "bag")
    assert not any((tmp_path / "bag").iterdir())
    write_recording(tmp_path / "signals.mcap", [], [RawSample(
        key="gyro/g1/truth", payload=b"{}", encoding="application/json")])
    with pytest.raises(UsageError, match="no gyro/<id>/rates or gyro/<id>/rate samples"):
        export_ros2(tmp_path / "signals.mcap", tmp_path / "bag2")
    assert not (tmp_path / "bag2").exists()


def _imu_z(bag: Path, topic: str) -> list[float]:
    with AnyReader([bag], default_typestore=JAZZY) as reader:
        return [reader.deserialize(raw, conn.msgtype).angular_velocity.z
                for conn, _, raw in reader.messages() if conn.topic == topic]


def test_export_reads_per_estimate_recordings(tmp_path: Path) -> None:
    """A recording of an older estimator (each estimate alone on gyro/<id>/rate, no
    batches) exports every estimate; one of a ``--per-estimate-rate`` node (each estimate
    in a batch and alone) exports each once, from the batches. Reference: the ωz·ω1 of
    the rate messages written."""
    rates = [rate("g1", seq=i, t=0.01 * (i + 1), wz=1e-3 * (1 + i / 100)) for i in range(100)]
    want = [m.omega_z_rad_s for m in rates]
    for name, batched, single in (("old", False, True), ("both", True, True)):
        write_recording(tmp_path / f"{name}.mcap", rates, [], batched=batched, single=single)
        summary = export_ros2(tmp_path / f"{name}.mcap", tmp_path / f"{name}-bag")
        assert summary.messages["/gyro/g1/imu"] == 100, name
        assert _imu_z(tmp_path / f"{name}-bag", "/gyro/g1/imu") == pytest.approx(
            want, rel=1e-15), name


def test_export_of_a_cut_recording_needs_allow_truncated(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A recording cut short (a killed recorder) is refused with the option that reads
    it named; with ``allow_truncated`` its complete chunks are exported, the damage
    warned of once though the file is read twice (its scan, then its samples)."""
    from gyro_ident.offline.recording import RecordingError

    rates = [rate("g1", seq=i, t=0.01 * (i + 1)) for i in range(20_000)]
    write_recording(tmp_path / "rec.mcap", rates, [])
    data = (tmp_path / "rec.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) * 2 // 3])
    with pytest.raises(RecordingError, match="--allow-truncated"):
        export_ros2(tmp_path / "cut.mcap", tmp_path / "bag")
    assert not (tmp_path / "bag").exists()
    with caplog.at_level(logging.WARNING, logger="gyro_ident.offline.recording"):
        summary = export_ros2(tmp_path / "cut.mcap", tmp_path / "bag", allow_truncated=True)
    assert sum("incomplete or corrupt" in r.getMessage() for r in caplog.records) == 1
    assert 0 < summary.messages["/gyro/g1/imu"] < len(rates)
    assert _imu_z(tmp_path / "bag", "/gyro/g1/imu") == pytest.approx(
        [m.omega_z_rad_s for m in rates[:summary.messages["/gyro/g1/imu"]]], rel=1e-15)
