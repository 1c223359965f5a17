"""Wire format of signal chunks and the JSON messages (docs/wire-format.md)."""

from __future__ import annotations

import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from gyro_ident.params import preset
from gyro_ident.protocol import keys, wire
from gyro_ident.protocol.messages import (
    ALL_FAULT_KINDS,
    MESSAGES,
    EstimatorStatus,
    RateMessage,
    TruthMessage,
    schema_texts,
)
from gyro_ident.protocol.wire import decode_signals, encode_signals

ROOT = Path(__file__).resolve().parents[1]


def _encode(**kw: object) -> tuple[bytes, bytes | None]:
    args: dict[str, object] = dict(
        gyro_id="g1", seq=7, t0=1.25, dt=1e-4, time_unit="s",
        drive=np.array([0.5, -0.25, 1e-3]), sense=np.array([1e-5, 2e-5, -3e-5]),
        p=0.996, omega1_rad_s=15151.5, dtype="float64",
    )
    args.update(kw)
    return encode_signals(**args)  # type: ignore[arg-type]


def _manual_payload(gid: bytes = b"gyro-7", version: int = 2, itemsize: int = 8,
                    unit: int = 1, count: int = 2, body: bytes | None = None,
                    header_len: int | None = None, magic: bytes = b"GYSG",
                    t0: float = 3.0, dt: float = 0.5, p: float = 1.01,
                    omega1: float = math.nan, epoch: int = 0,
                    effort: float = math.nan) -> bytes:
    """A payload built from docs/wire-format.md's table, independently of encode_signals
    (version 2: 72-byte fixed header; version 1: 56 bytes, no epoch and drive effort)."""
    fixed = 72 if version == 2 else 56
    hl = header_len if header_len is not None else fixed + len(gid) + (-(fixed + len(gid)) % 8)
    head = (magic + struct.pack("<H", version) + struct.pack("<H", hl)
            + bytes([itemsize, unit]) + struct.pack("<H", len(gid)) + struct.pack("<I", count)
            + struct.pack("<Q", 42) + struct.pack("<dddd", t0, dt, p, omega1))
    if version == 2:
        head += struct.pack("<Q", epoch) + struct.pack("<d", effort)
    head += gid
    head += b"\0" * (hl - len(head))
    if body is None:
        fmt = "<" + ("d" if itemsize == 8 else "f") * (2 * count)
        body = struct.pack(fmt, *[float(k + 1) for k in range(count)],
                           *[-float(k + 1) for k in range(count)])
    return head + body


def test_manual_payload_decodes_per_documented_layout() -> None:
    c = decode_signals(_manual_payload())
    assert (c.gyro_id, c.seq, c.t0, c.dt, c.time_unit, c.p) == ("gyro-7", 42, 3.0, 0.5,
                                                               "tau", 1.01)
    assert c.omega1_rad_s is None and c.dtype == "float64" and c.count == 2
    np.testing.assert_array_equal(c.drive, [1.0, 2.0])
    np.testing.assert_array_equal(c.sense, [-1.0, -2.0])
    np.testing.assert_array_equal(c.times(), [3.0, 3.5])
    assert c.publish_time_unix_s is None
    assert c.stream_epoch is None and c.drive_effort is None and c.version == 2


def test_version_1_payloads_still_decode() -> None:
    assert _encode(version=1, dtype="float64")[0][4:6] == b"\x01\x00"
    assert encode_signals(gyro_id="gyro-7", seq=42, t0=3.0, dt=0.5, time_unit="tau",
                          drive=np.array([1.0, 2.0]), sense=np.array([-1.0, -2.0]), p=1.01,
                          dtype="float64", version=1)[0] == _manual_payload(version=1)
    with pytest.raises(ValueError, match="version 1"):
        _encode(version=1, stream_epoch=5)
    c = decode_signals(_manual_payload(version=1))
    assert (c.gyro_id, c.seq, c.t0, c.dt, c.version) == ("gyro-7", 42, 3.0, 0.5, 1)
    assert c.stream_epoch is None and c.drive_effort is None
    np.testing.assert_array_equal(c.sense, [-1.0, -2.0])


def test_epoch_and_drive_effort_per_documented_layout() -> None:
    payload = _manual_payload(epoch=2**63 + 5, effort=0.25)
    c = decode_signals(payload)
    assert c.stream_epoch == 2**63 + 5 and c.drive_effort == 0.25
    mine, _ = encode_signals(gyro_id="gyro-7", seq=42, t0=3.0, dt=0.5, time_unit="tau",
                             drive=np.array([1.0, 2.0]), sense=np.array([-1.0, -2.0]),
                             p=1.01, dtype="float64", stream_epoch=2**63 + 5,
                             drive_effort=0.25)
    assert mine == payload
    with pytest.raises(ValueError, match="stream_epoch"):
        _encode(stream_epoch=0)
    with pytest.raises(ValueError, match="drive_effort"):
        _encode(drive_effort=math.nan)


def test_count_limit_is_checked_before_the_samples() -> None:
    huge = _manual_payload(count=wire.MAX_CHUNK_SAMPLES + 1, body=b"")
    with pytest.raises(wire.SignalDecodeError) as info:
        decode_signals(huge)
    assert info.value.kind == "too_large"
    with pytest.raises(wire.SignalDecodeError) as info:
        decode_signals(_manual_payload(count=3, body=b"\0" * 48), max_count=2)
    assert info.value.kind == "too_large"
    with pytest.raises(ValueError, match="chunk length"):
        _encode(drive=np.zeros(wire.MAX_CHUNK_SAMPLES + 1),
                sense=np.zeros(wire.MAX_CHUNK_SAMPLES + 1))


def test_encode_matches_documented_layout_byte_for_byte() -> None:
    drive, sense = np.array([1.0, 2.0]), np.array([-1.0, -2.0])
    payload, attachment = encode_signals(
        gyro_id="gyro-7", seq=42, t0=3.0, dt=0.5, time_unit="tau", drive=drive, sense=sense,
        p=1.01, omega1_rad_s=None, dtype="float64")
    assert attachment is None
    assert payload == _manual_payload()
    assert len(payload) % 8 == 0  # header padded to 8 bytes, float64 body


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_round_trip(dtype: str) -> None:
    rng = np.random.default_rng(1)
    d, s = rng.normal(size=1000) * 1e-3, rng.normal(size=1000) * 1e-5
    payload, att = encode_signals(gyro_id="g_2", seq=2**40, t0=-5.0, dt=2.5e-5,
                                  time_unit="s", drive=d, sense=s, p=0.996,
                                  omega1_rad_s=15151.5, dtype=dtype,  # type: ignore[arg-type]
                                  publish_time_unix_s=1.7e9)
    c = decode_signals(payload, att, key="gyro/g_2/signals")
    assert c.dtype == dtype and c.count == 1000 and c.seq == 2**40
    assert (c.t0, c.dt, c.time_unit, c.p, c.omega1_rad_s) == (-5.0, 2.5e-5, "s", 0.996,
                                                              15151.5)
    assert c.publish_time_unix_s == 1.7e9
    np.testing.assert_array_equal(c.drive, d.astype(dtype))
    np.testing.assert_array_equal(c.sense, s.astype(dtype))
    assert len(payload) == 72 + 8 + 2 * 1000 * np.dtype(dtype).itemsize
    assert not c.drive.flags.writeable


def _replace(payload: bytes, offset: int, fmt: str, value: object) -> bytes:
    b = bytearray(payload)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


GOOD, GOOD_ATT = _encode(publish_time_unix_s=5.0)
FAULTS: list[tuple[str, bytes, bytes | None, str | None]] = [
    ("truncated", b"", None, None),
    ("truncated", GOOD[:30], None, None),
    ("truncated", GOOD[:76], None, None),                 # inside the id
    ("truncated", GOOD[:60], None, None),                 # inside the v2 header
    ("truncated", GOOD[:-1], None, None),                 # body one byte short
    ("bad_header", b"XXXX" + GOOD[4:], None, None),
    ("bad_header", b"JUNK", None, None),
    ("bad_header", _replace(GOOD, 6, "<H", 72), None, None),   # header_len inconsistent
    ("bad_header", _replace(GOOD, 9, "<B", 7), None, None),    # unknown time unit
    ("bad_header", _replace(GOOD, 32, "<d", 0.0), None, None),  # dt = 0
    ("bad_header", _replace(GOOD, 24, "<d", math.inf), None, None),  # t0 = inf
    ("bad_header", _replace(GOOD, 40, "<d", -1.0), None, None),  # p < 0
    ("bad_header", _replace(GOOD, 48, "<d", -3.0), None, None),  # omega1 < 0
    ("bad_header", _replace(GOOD, 72, "<B", ord("/")), None, None),  # id not a chunk
    ("bad_header", _replace(GOOD, 64, "<d", math.inf), None, None),  # drive_effort inf
    ("schema_version", _replace(GOOD, 4, "<H", 4), None, None),
    ("schema_version", _replace(GOOD, 4, "<H", 0), None, None),
    ("too_large", _replace(GOOD, 12, "<I", wire.MAX_CHUNK_SAMPLES + 1), None, None),
    ("dtype", _replace(GOOD, 8, "<B", 2), None, None),
    ("length_mismatch", GOOD + b"\0" * 8, None, None),
    ("length_mismatch", _replace(GOOD, 12, "<I", 0)[:80], None, None),  # empty chunk
    ("nonfinite", _replace(GOOD, 80 + 8, "<d", math.nan), None, None),
    ("nonfinite", _replace(GOOD, 80 + 3 * 8 + 16, "<d", -math.inf), None, None),
    ("key_mismatch", GOOD, None, "gyro/g2/signals"),
    ("bad_attachment", GOOD, b"abc", None),
    ("bad_attachment", GOOD, b"XXXX" + GOOD_ATT[4:], None),  # type: ignore[index]
]


@pytest.mark.parametrize(("kind", "payload", "attachment", "key"), FAULTS)
def test_every_fault_kind(kind: str, payload: bytes, attachment: bytes | None,
                          key: str | None) -> None:
    with pytest.raises(wire.SignalDecodeError) as info:
        decode_signals(payload, attachment, key=key)
    assert info.value.kind == kind
    assert isinstance(info.value, ValueError)  # WireFormatError is a ValueError
    assert str(info.value).startswith(kind + ":")


def test_fault_kinds_all_covered_and_known_to_status() -> None:
    assert {k for k, *_ in FAULTS} == set(wire.FAULT_KINDS)
    assert set(wire.FAULT_KINDS) <= set(ALL_FAULT_KINDS)


def test_good_payload_with_memoryview_and_attachment() -> None:
    c = decode_signals(memoryview(GOOD), GOOD_ATT, key="gyro/g1/signals")
    assert c.publish_time_unix_s == 5.0 and c.seq == 7


@pytest.mark.parametrize("kw", [
    dict(gyro_id="a/b"), dict(gyro_id="sim"), dict(gyro_id=""),
    dict(drive=np.zeros(2)), dict(drive=np.zeros(0), sense=np.zeros(0)),
    dict(dt=0.0), dict(dt=math.nan), dict(seq=-1), dict(p=0.0), dict(omega1_rad_s=0.0),
    dict(dtype="int16"), dict(time_unit="ms"), dict(drive=np.array([np.nan, 0.0, 0.0])),
    dict(drive=np.array([1e39, 0.0, 0.0]), dtype="float32"),  # overflows float32
])
def test_encoder_refuses_unrepresentable(kw: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        _encode(**kw)


def test_keys() -> None:
    assert keys.signals_key("g1") == "gyro/g1/signals"
    assert keys.rate_last_key("g1") == "gyro/g1/rate/last"
    assert keys.sim_status_key("n1") == "gyro/sim/n1/status"
    assert keys.gyro_id_from_key("gyro/g-1/rate/last") == "g-1"
    assert keys.gyro_id_from_key("gyro/sim/n1/status") is None
    assert keys.gyro_id_from_key("other/g1/signals") is None


# ------------------------------------------------------------------ JSON messages

def _rate(**kw: object) -> RateMessage:
    data: dict[str, object] = dict(
        gyro_id="g1", seq=3, t=0.5, omega_z=8e-4, omega_z_rad_s=12.1, omega_z_std=1e-7,
        a1=2.5e-3, a2=4e-3, psi1=1.5, psi2=-1.6, sigma2_est=1e-5, method="corrected",
        warnings=[dict(code="sigma2_bias", severity="warning", message="m", value=0.1)],
    )
    data.update(kw)
    return RateMessage.model_validate(data)


def test_rate_message_fields_of_issue_4() -> None:
    required = {"gyro_id", "seq", "t", "omega_z", "omega_z_rad_s", "omega_z_std", "a1", "a2",
                "psi1", "psi2", "sigma2_est", "method", "warnings"}
    assert required <= set(RateMessage.model_fields)
    msg = _rate()
    back = RateMessage.model_validate_json(msg.model_dump_json())
    assert back == msg and back.schema_version == 2
    assert json.loads(msg.model_dump_json())["warnings"][0]["code"] == "sigma2_bias"


def test_rate_difference_and_warning_code_have_different_names() -> None:
    """ω88 − ωcorrected (absolute) is a field of its own; ``sigma2_bias`` is only the code of
    the warning whose value is the relative bias."""
    msg = _rate(omega_z_88=4e-4, omega_z_corrected=8e-4, omega_z_88_minus_corrected=-4e-4)
    data = json.loads(msg.model_dump_json())
    assert data["omega_z_88_minus_corrected"] == -4e-4 and "sigma2_bias" not in data
    with pytest.raises(ValidationError, match="sigma2_bias"):
        _rate(sigma2_bias=-4e-4)  # a version-2 message has no such field


def test_version_1_rate_message_is_read_as_version_2() -> None:
    """A rate message of a version-1 estimator (as recorded, JSON) still loads: its
    ``sigma2_bias`` field is the difference ω88 − ωcorrected."""
    v1 = json.dumps(dict(
        schema_version=1, gyro_id="g1", seq=3, t=0.5, omega_z=8e-4, omega_z_std=1e-7,
        a1=2.5e-3, a2=4e-3, psi1=1.5, psi2=-1.6, sigma2_est=5e-4, method="dynamic",
        warnings=[dict(code="sigma2_bias", severity="warning", message="m", value=-0.55)],
        omega_z_88=3.6e-4, omega_z_corrected=8e-4, sigma2_bias=-4.4e-4))
    msg = RateMessage.model_validate_json(v1)
    assert msg.schema_version == 2 and msg.omega_z_88_minus_corrected == -4.4e-4
    assert msg.warnings[0].code == "sigma2_bias" and msg.warnings[0].value == -0.55
    assert RateMessage.model_validate_json(msg.model_dump_json()) == msg
    # version 1 never had the version-2 name
    with pytest.raises(ValidationError, match="not a version-1 field"):
        RateMessage.model_validate({**json.loads(v1), "omega_z_88_minus_corrected": 0.0})


@pytest.mark.parametrize("bad", [
    dict(omega_z=math.nan), dict(extra_field=1), dict(schema_version=3),
    dict(schema_version=0), dict(schema_version=True), dict(gyro_id="a/b"),
    dict(omega_z_std=-1.0), dict(warnings=[dict(code="x", severity="fatal", message="m")]),
])
def test_messages_reject_bad_values(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        _rate(**bad)


def test_messages_are_frozen() -> None:
    msg = _rate()
    with pytest.raises(ValidationError):
        msg.omega_z = 1.0  # type: ignore[misc]


def test_truth_and_status_round_trip() -> None:
    t = TruthMessage(gyro_id="g1", seq=0, t=0.0, time_unit="tau", dt=0.3, count=10,
                     omega_z=8e-4, omega_z_mean=8e-4, sigma2=0.0, sigma2_mean=0.0)
    assert TruthMessage.model_validate_json(t.model_dump_json()) == t
    s = EstimatorStatus(gyro_id="g1", node="est", state="locked", chunks_ok=5,
                        faults={k: 0 for k in ALL_FAULT_KINDS})
    assert EstimatorStatus.model_validate_json(s.model_dump_json()) == s


def test_params_schema_embeds_gyro_params() -> None:
    schema = json.loads(schema_texts()["params.json"])
    assert set(preset("SET1").model_dump()) <= set(schema["$defs"]["GyroParams"]["properties"])


def test_committed_schemas_equal_generated(tmp_path: Path) -> None:
    import subprocess

    subprocess.run([sys.executable, "-m", "gyro_ident.protocol.messages", "--write-schemas",
                    str(tmp_path)], check=True, capture_output=True, timeout=60)
    generated = sorted(p.name for p in tmp_path.iterdir())
    assert generated == sorted(f"{name}.json" for name in MESSAGES)
    for name in generated:
        committed = ROOT / "docs" / "schemas" / name
        assert committed.read_text() == (tmp_path / name).read_text(), (
            f"docs/schemas/{name} is stale: run python -m gyro_ident.protocol.messages "
            "--write-schemas docs/schemas")
