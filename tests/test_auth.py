"""Signed chunks (wire v3, gyro_ident.protocol.auth): keys, tags, policy, replay window,
and real nodes on loopback under a forging attacker.

The tag is checked against the standard library's HMAC-SHA256 computed here over the
bytes the wire format says it covers (an independent computation of the reference), and
the v3 header fields are read with ``struct`` at the documented offsets.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import statistics
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from gyro_ident.errors import UsageError
from gyro_ident.protocol.auth import (
    TAG_BYTES,
    AuthPolicy,
    KeyRing,
    authenticate,
    judge_decoded,
    judge_output,
    judge_params_reply,
    key_id,
    load_keys,
    params_nonce,
    read_key,
    screen,
    sign_output,
    sign_params_reply,
    write_key,
)
from gyro_ident.protocol.rates import rates_of
from gyro_ident.protocol.verifier import SampleVerifier, signed_prefix_len
from gyro_ident.protocol.wire import (
    decode_signals,
    encode_signals,
    resign_signals,
    signing_fields,
)
from tests.router_process import (
    free_port,
    gyro_ident_command,
    gyro_node_command,
    session_when_listening,
    stop_process,
    wait_for,
)

X = np.sin(0.3 * np.arange(1000))
NOW = time.time_ns()


def _chunk(key: bytes | None, seq: int = 5, signed_ns: int | None = None,
           gyro_id: str = "g1") -> bytes:
    payload, _ = encode_signals(gyro_id=gyro_id, seq=seq, t0=0.0, dt=1e-3, time_unit="s",
                                drive=X, sense=X, p=1.0, omega1_rad_s=6283.0, stream_epoch=7,
                                key=key, signed_ns=signed_ns)
    return payload


@pytest.fixture
def ring(tmp_path: Path) -> KeyRing:
    write_key(tmp_path / "keys", "g1")
    return load_keys(tmp_path / "keys")


def test_tag_is_hmac_sha256_of_everything_before_it(ring: KeyRing) -> None:
    key = ring.require("g1")
    payload = _chunk(key, signed_ns=1_700_000_000_123_456_789)
    assert payload[-TAG_BYTES:] == hmac.new(key, payload[:-TAG_BYTES], hashlib.sha256).digest()
    assert struct.unpack_from("<H", payload, 4) == (3,)  # schema_version
    kid, signed = struct.unpack_from("<Qq", payload, 72)  # docs/wire-format.md offsets
    assert kid == int.from_bytes(hashlib.sha256(b"gyro-ident key id\0" + key).digest()[:8],
                                 "little")
    assert signed == 1_700_000_000_123_456_789
    chunk = decode_signals(payload)
    assert (chunk.version, chunk.key_id, chunk.signed_ns) == (3, kid, signed)
    assert np.array_equal(chunk.drive, X.astype(np.float32))


def test_every_flipped_byte_is_refused(ring: KeyRing) -> None:
    payload = _chunk(ring.require("g1"), signed_ns=NOW)  # judged at NOW
    policy = AuthPolicy(ring)
    assert authenticate(payload, decode_signals(payload), policy, None, NOW)[0] is None
    for pos in (8, 16, 24, 60, 72, 80, 90, len(payload) // 2, len(payload) - 1):
        bad = bytearray(payload)
        bad[pos] ^= 0x01
        try:
            chunk = decode_signals(bytes(bad))
        except Exception:
            continue  # the decoder refuses it already (a header field out of range)
        kind, why, _ = authenticate(bytes(bad), chunk, policy, None, NOW)
        assert kind == "unauthenticated", (pos, why)


def test_policy_unsigned_other_key_and_unknown_gyro(ring: KeyRing, tmp_path: Path) -> None:
    unsigned = _chunk(None)
    require, allow = AuthPolicy(ring), AuthPolicy(ring, require=False)
    assert authenticate(unsigned, decode_signals(unsigned), require, None, NOW)[0] == \
        "unauthenticated"
    assert authenticate(unsigned, decode_signals(unsigned), allow, None, NOW)[::2] == \
        (None, None)  # accepted, not verified: no signing time kept
    write_key(tmp_path / "other", "g1")
    forged = _chunk(load_keys(tmp_path / "other").require("g1"))
    kind, why, _ = authenticate(forged, decode_signals(forged), allow, None, NOW)
    assert kind == "unauthenticated" and "key id" in why  # signed, but not with g1's key
    stranger = _chunk(ring.require("g1"), gyro_id="g9")
    assert authenticate(stranger, decode_signals(stranger), require, None, NOW)[0] == \
        "unauthenticated"


def test_screen_judges_the_raw_chunk_as_authenticate_does(ring: KeyRing,
                                                          tmp_path: Path) -> None:
    """What the estimator's callback judges before it queues a chunk: the header's
    version and key id read by offset (docs/wire-format.md, checked with struct), the
    id alone before the payload is copied, and the same refusals as authenticate's on
    every flipped byte, another key, an unsigned chunk and a truncated one."""
    key = ring.require("g1")
    require, allow = AuthPolicy(ring), AuthPolicy(ring, require=False)
    payload = _chunk(key)
    fields = signing_fields(payload)
    assert fields == (3, struct.unpack_from("<Q", payload, 72)[0])
    assert screen("g1", require, payload, fields) == (None, "", True)
    assert screen("g1", require) == (None, "", False)  # the id alone: may go on
    assert screen("g9", require)[0] == "unauthenticated"  # no key: before any copy
    assert screen("g9", allow)[0] is None
    unsigned = _chunk(None)
    assert signing_fields(unsigned) == (2, None)
    assert screen("g1", require, unsigned, signing_fields(unsigned))[0] == "unauthenticated"
    assert screen("g1", allow, unsigned, signing_fields(unsigned)) == (None, "", False)
    write_key(tmp_path / "other", "g1")
    forged = _chunk(load_keys(tmp_path / "other").require("g1"))
    assert screen("g1", allow, forged, signing_fields(forged))[0] == "unauthenticated"
    copied_id = forged[:72] + payload[72:80] + forged[80:]  # the real key id, another key
    assert "tag" in screen("g1", require, copied_id, signing_fields(copied_id))[1]
    for pos in (8, 16, 24, 60, 72, 80, 90, len(payload) // 2, len(payload) - 1):
        bad = bytearray(payload)
        bad[pos] ^= 0x01
        assert screen("g1", require, bytes(bad), signing_fields(bytes(bad)))[0] == \
            "unauthenticated", pos
    for short in (payload[:3], b"XXXX" + payload[4:], payload[:80]):
        assert screen("g1", require, short, signing_fields(short))[0] == "unauthenticated"


def test_replay_window(ring: KeyRing) -> None:
    """Refused: signed before the newest accepted chunk (any delay), more than the window
    before the receiver's clock (a recording published again to a fresh estimator) or
    more than the window after it (a clock running ahead)."""
    key = ring.require("g1")
    policy = AuthPolicy(ring, replay_window_s=10.0)
    t = 1_000_000_000_000
    newest = None
    for dt_s in (0.0, 3.0, 5.0, 5.0):  # the same signing time again: the guard's duplicate
        p = _chunk(key, signed_ns=t + int(dt_s * 1e9))
        kind, _, newest = authenticate(p, decode_signals(p), policy, newest, t)
        assert kind is None, dt_s
    assert newest == t + 5_000_000_000
    for dt_s in (4.999, 0.0, -9.0):  # before the newest, however little
        late = _chunk(key, signed_ns=t + int(dt_s * 1e9))
        kind, why, kept = authenticate(late, decode_signals(late), policy, newest, t)
        assert (kind, kept) == ("replayed", newest), dt_s
        assert "before the newest" in why
    ahead = _chunk(key, signed_ns=t + int(10.1e9))  # 10.1 s after the receiver's clock
    kind, why, _ = authenticate(ahead, decode_signals(ahead), policy, None, t)
    assert kind == "replayed" and "clock is ahead" in why
    within = _chunk(key, signed_ns=t + int(9.9e9))
    assert authenticate(within, decode_signals(within), policy, None, t)[0] is None
    recorded = _chunk(key, signed_ns=t - int(11e9))  # 11 s before the receiver's clock
    assert authenticate(recorded, decode_signals(recorded), policy, None, t)[0] == "replayed"
    assert authenticate(recorded, decode_signals(recorded), policy, None,
                        t - int(5e9))[0] is None  # 6 s: within the window


def test_a_relay_of_the_own_stream_never_takes_over(ring: KeyRing) -> None:
    """An attacker re-sends the gyro's real signed chunks 2 s late, through a 1 s stall
    of the real stream and after an estimator restart (the relay's chunk first): the
    stream guard alone lets the relay take over (3 chunks of the same epoch during the
    stall); the signing time refuses every relayed chunk once a real one is accepted."""
    from gyro_ident.protocol.stream import StreamState, guard

    key = ring.require("g1")
    policy = AuthPolicy(ring, replay_window_s=10.0)
    t0_ns, period_s, lag = 10**18, 0.05, 40  # 20 chunks/s, relayed 40 chunks late

    def real(k: int) -> bytes:
        payload, _ = encode_signals(gyro_id="g1", seq=k, t0=k * 1.0, dt=1e-3,
                                    time_unit="s", drive=X, sense=X, p=1.0,
                                    omega1_rad_s=6283.0, stream_epoch=7, key=key,
                                    signed_ns=t0_ns + int(k * period_s * 1e9))
        return payload

    def run(check_signing_time: bool, restart_at: int | None) -> tuple[int, int]:
        stream, newest, relayed_in, real_in = StreamState(), None, 0, 0
        for k in range(200):
            now_s = k * period_s
            now_ns = t0_ns + int(now_s * 1e9)
            if restart_at is not None and k == restart_at:
                stream, newest = StreamState(), None
            arrivals = [("relay", k - lag)] if k >= lag else []
            if not 100 <= k < 120:  # the real stream stalls for 1 s
                arrivals.append(("real", k))
            if restart_at is not None and k == restart_at:
                arrivals.reverse()  # the relay's chunk arrives first
            for who, seq in arrivals:
                payload = real(seq)
                chunk = decode_signals(payload)
                if check_signing_time:
                    kind, _, fresh_ns = authenticate(payload, chunk, policy, newest, now_ns)
                    if kind is not None:
                        continue
                stream_next, verdict = guard(stream, chunk, now_s)
                if verdict.accept:
                    stream = stream_next
                    if check_signing_time:
                        newest = fresh_ns
                    relayed_in += who == "relay"
                    real_in += who == "real"
                else:
                    stream = stream_next  # only the candidate moved
        return relayed_in, real_in

    assert run(False, None)[0] > 0  # the guard alone: the relay gets in
    for restart in (None, 150):
        relayed_in, real_in = run(True, restart)
        assert relayed_in <= (1 if restart else 0), restart  # only the restart's first
        assert real_in >= 180 - (1 if restart else 0), restart


def test_allow_unsigned_refuses_unsigned_chunks_of_a_gyro_that_signs(ring: KeyRing) -> None:
    """Under ``allow-unsigned`` an unsigned chunk passes for a gyro that has not signed
    here, and is refused once one of its chunks verified."""
    lax = AuthPolicy(ring, require=False)
    assert judge_decoded("g1", None, False, lax, None, NOW) == (None, "", None)
    kind, why, newest = judge_decoded("g1", NOW, True, lax, None, NOW)
    assert (kind, newest) == (None, NOW)
    kind, why, kept = judge_decoded("g1", None, False, lax, newest, NOW)
    assert (kind, kept) == ("unauthenticated", NOW) and "verified" in why


def test_params_reply_tag_is_hmac_of_label_id_nonce_and_payload(ring: KeyRing) -> None:
    """The attachment is the documented layout (docs/wire-format.md), computed here with
    hashlib/hmac directly: key id u64 LE, HMAC-SHA256(label ‖ id ‖ NUL ‖ nonce ‖ payload)."""
    key, nonce, payload = ring.require("g1"), bytes(range(16)), b'{"gyro_id": "g1"}'
    want_id = int.from_bytes(hashlib.sha256(b"gyro-ident key id\0" + key).digest()[:8],
                             "little")
    want_tag = hmac.new(key, b"gyro-ident params reply\0g1\0" + nonce + payload,
                        "sha256").digest()
    att = sign_params_reply(key, "g1", nonce, payload)
    assert att == struct.pack("<Q", want_id) + want_tag
    strict = AuthPolicy(ring)
    assert judge_params_reply(strict, "g1", nonce, payload, att) is None


def test_params_replies_that_do_not_verify_are_refused(ring: KeyRing, tmp_path: Path) -> None:
    key, nonce, payload = ring.require("g1"), params_nonce(), b'{"gyro_id": "g1"}'
    att = sign_params_reply(key, "g1", nonce, payload)
    strict, lax = AuthPolicy(ring), AuthPolicy(ring, require=False)
    write_key(tmp_path / "other", "g1")
    other = load_keys(tmp_path / "other").require("g1")
    refused = {
        "unsigned": (nonce, payload, None),
        "another nonce (a relayed reply)": (params_nonce(), payload, att),
        "another payload": (nonce, payload + b" ", att),
        "another key": (nonce, payload, sign_params_reply(other, "g1", nonce, payload)),
        "truncated": (nonce, payload, att[:-1]),
        "a flipped tag bit": (nonce, payload, att[:-1] + bytes([att[-1] ^ 1])),
    }
    for what, (n, body, a) in refused.items():
        assert judge_params_reply(strict, "g1", n, body, a) is not None, what
    # another gyro's reply signed with g1's key does not verify for g2, which has no key
    assert judge_params_reply(strict, "g2", nonce, payload, att) is not None
    # --allow-unsigned: unsigned replies pass, a signed one must still verify
    assert judge_params_reply(lax, "g1", nonce, payload, None) is None
    assert judge_params_reply(lax, "g2", nonce, payload, None) is None
    assert judge_params_reply(lax, "g1", params_nonce(), payload, att) is not None
    # ... except for a gyro whose chunks verified: a rogue's unsigned model is refused
    assert "chunks verified" in (judge_params_reply(lax, "g1", nonce, payload, None,
                                                    signs=True) or "")
    assert judge_params_reply(lax, "g1", nonce, payload, att, signs=True) is None


def test_a_resigned_chunk_verifies_now_and_keeps_every_field(ring: KeyRing) -> None:
    """``replay --keys``: an unsigned chunk, or one signed an hour ago (``replayed``),
    signed anew verifies, and decodes to the same header fields and samples."""
    key = ring.require("g1")
    policy = AuthPolicy(ring)
    for old in (_chunk(None), _chunk(key, signed_ns=NOW - 3_600_000_000_000)):
        assert authenticate(old, decode_signals(old), policy, None, NOW)[0] is not None
        new = resign_signals(decode_signals(old), key, NOW)
        a, b = decode_signals(old), decode_signals(new)
        assert authenticate(new, b, policy, None, NOW)[0] is None
        assert (b.version, b.signed_ns, b.key_id) == (3, NOW, key_id(key))
        for name in ("gyro_id", "seq", "t0", "dt", "time_unit", "p", "omega1_rad_s",
                     "stream_epoch", "dtype"):
            assert getattr(a, name) == getattr(b, name), name
        np.testing.assert_array_equal(a.drive, b.drive)
        np.testing.assert_array_equal(a.sense, b.sense)


def test_output_signature_layout_against_hmac(ring: KeyRing) -> None:
    """prefix ‖ key id u64 ‖ signed_ns i64 ‖ HMAC-SHA256(label ‖ key ‖ NUL ‖ prefix ‖
    signed_ns ‖ payload), computed here with hmac directly (docs/wire-format.md)."""
    key, prefix, body = ring.require("g1"), b"GYRL" + bytes(16), b'{"omega_z": 1}'
    att = sign_output(key, "gyro/g1/rates", prefix, body, NOW)
    want = hmac.new(key, b"gyro-ident output\0gyro/g1/rates\0" + prefix
                    + struct.pack("<q", NOW) + body, "sha256").digest()
    assert att == prefix + struct.pack("<Qq", key_id(key), NOW) + want
    assert judge_output(AuthPolicy(ring), "g1", "gyro/g1/rates", body, att, len(prefix),
                        None, NOW) == (None, "", NOW)
    # the key expression is signed: the batch's signature is no per-estimate rate's
    assert judge_output(AuthPolicy(ring), "g1", "gyro/g1/rate", body, att, len(prefix),
                        None, NOW)[0] == "unauthenticated"


def test_outputs_that_do_not_verify_or_are_old_are_refused(ring: KeyRing,
                                                           tmp_path: Path) -> None:
    key, body = ring.require("g1"), b'{"omega_z": 1}'
    strict, lax = AuthPolicy(ring), AuthPolicy(ring, require=False)
    write_key(tmp_path / "other", "g1")
    other = load_keys(tmp_path / "other").require("g1")
    good = sign_output(key, "gyro/g1/status", b"", body, NOW)
    bad = {
        "unsigned": (body, None, None),
        "another key": (body, sign_output(other, "gyro/g1/status", b"", body, NOW), None),
        "another payload": (body + b" ", good, None),
        "another key expression": (body, sign_output(key, "gyro/g1/rate", b"", body, NOW),
                                   None),
        "a flipped tag bit": (body, good[:-1] + bytes([good[-1] ^ 1]), None),
    }
    for what, (b, a, newest) in bad.items():
        assert judge_output(strict, "g1", "gyro/g1/status", b, a, 0, newest, NOW)[0] == \
            "unauthenticated", what
    old = sign_output(key, "gyro/g1/status", b"", body, NOW - 11_000_000_000)
    assert judge_output(strict, "g1", "gyro/g1/status", body, old, 0, None, NOW)[0] == \
        "replayed"
    # the same sample again (a replay within the window) is not after the newest
    assert judge_output(strict, "g1", "gyro/g1/status", body, good, 0, NOW, NOW)[0] == \
        "replayed"
    assert judge_output(strict, "g2", "gyro/g2/status", body, None, 0, None, NOW)[0] == \
        "unauthenticated"  # no key
    assert judge_output(lax, "g1", "gyro/g1/status", body, None, 0, None, NOW)[0] is None
    # ... until a signed sample verified on the key: then an unsigned one is a forgery
    assert judge_output(lax, "g1", "gyro/g1/status", body, None, 0, NOW, NOW)[0] == \
        "unauthenticated"
    assert judge_output(lax, "g1", "gyro/g1/status", body + b" ", good, 0, None,
                        NOW)[0] == "unauthenticated"


def test_keys_are_0600_and_never_overwritten(tmp_path: Path) -> None:
    path = write_key(tmp_path / "k", "g1")
    assert path.stat().st_mode & 0o777 == 0o600
    with pytest.raises(UsageError, match="never overwritten"):
        write_key(tmp_path / "k", "g1")
    os.chmod(path, 0o644)
    with pytest.raises(UsageError, match="chmod 600"):
        load_keys(tmp_path / "k")
    os.chmod(path, 0o600)
    path.write_text("not hex\n")
    with pytest.raises(UsageError, match="not a key"):
        load_keys(tmp_path / "k")
    write_key(tmp_path / "k2", "g1")
    assert stat.S_IMODE((tmp_path / "k2").stat().st_mode) == 0o700
    for mode in (0o777, 0o720, 0o702):  # others could swap a key for theirs
        os.chmod(tmp_path / "k2", mode)
        with pytest.raises(UsageError, match="writable by group or others"):
            load_keys(tmp_path / "k2")
    os.chmod(tmp_path / "k2", 0o755)
    assert load_keys(tmp_path / "k2").keys
    assert key_id(b"\0" * 32) != key_id(b"\1" + b"\0" * 31)


def test_keygen_and_node_options_fail_in_one_line(tmp_path: Path) -> None:
    keygen = subprocess.run([*gyro_node_command("gyro-ident"), "keygen", "--gyro", "g1",
                             "--out", str(tmp_path / "k")], capture_output=True, text=True,
                            timeout=60)
    assert keygen.returncode == 0 and keygen.stdout.strip() == str(tmp_path / "k" / "g1.key")
    again = subprocess.run([*gyro_node_command("gyro-ident"), "keygen", "--gyro", "g2",
                            "--gyro", "g1", "--out", str(tmp_path / "k")],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "g1.key exists" in again.stderr, again.stderr
    assert not (tmp_path / "k" / "g2.key").exists()  # all or nothing
    for script, args, msg in [
        ("gyro-estimator", ["--keys", str(tmp_path / "k"), "--gyro-id", "g2"], "no key for gyro"),
        ("gyro-estimator", ["--keys", str(tmp_path / "none")], "not a directory"),
        ("gyro-estimator", ["--allow-unsigned"], "needs --keys"),
        ("gyro-estimator", ["--fleet-key", str(tmp_path / "k" / "g1.key")], "needs --fleet"),
        ("gyro-estimator", ["--fleet", "--fleet-key", str(tmp_path / "k" / "nope.key")],
         "no such key file"),
        ("gyro-sim", ["--keys", str(tmp_path / "k"), "--gyro-id", "g2", "--duration", "1"],
         "no key for gyro"),
    ]:
        res = subprocess.run([*gyro_node_command(script), *args], capture_output=True,
                             text=True, timeout=60)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1 and msg in lines[0], (script, res.stderr)


def test_sample_verifier_judges_each_key_by_its_signature(ring: KeyRing) -> None:
    """A consumer's verifier: a rate's signature after its 20-byte latency attachment
    (struct "<4sdd"), a status's with nothing before it, a signal chunk's tag; the same
    sample twice is a replay; keys gyro-ident never signs are not judged."""
    key = ring.require("g1")
    v = SampleVerifier(AuthPolicy(ring))
    latency = struct.pack("<4sdd", b"GYRL", 1.0, 2.0)
    assert signed_prefix_len("gyro/g1/rates") == signed_prefix_len("gyro/g1/rate") \
        == len(latency) == 20
    body = b'{"omega_z": 0.0008}'
    batch_att = sign_output(key, "gyro/g1/rates", latency, body, NOW)
    assert v.judge("gyro/g1/rates", body, batch_att, NOW) == (None, "")
    assert v.judge("gyro/g1/rates", body, batch_att, NOW)[0] == "replayed"  # not newer
    assert v.judge("gyro/g1/rate", body, batch_att, NOW)[0] == "unauthenticated"
    rate_att = sign_output(key, "gyro/g1/rate", latency, body, NOW)
    assert v.judge("gyro/g1/rate", body, rate_att, NOW) == (None, "")
    assert v.judge("gyro/g1/rate", body, rate_att, NOW)[0] == "replayed"  # not newer
    status_att = sign_output(key, "gyro/g1/status", b"", body, NOW)
    assert v.judge("gyro/g1/status", body, status_att, NOW)[0] is None
    assert v.judge("gyro/g1/rate", body, latency, NOW)[0] == "unauthenticated"  # unsigned
    assert v.judge("gyro/g1/rate", b'{"omega_z": 1}',
                   sign_output(key, "gyro/g1/rate", latency, body, NOW + 1),
                   NOW)[0] == "unauthenticated"  # the payload changed
    assert v.judge("gyro/g1/status", body, sign_output(key, "gyro/g1/rate", b"", body,
                                                       NOW + 2), NOW)[0] == "unauthenticated"
    chunk = _chunk(key, signed_ns=NOW)  # judged at NOW
    assert v.judge("gyro/g1/signals", chunk, None, NOW)[0] is None
    assert v.judge("gyro/g1/signals", _chunk(None), None, NOW)[0] == "unauthenticated"
    assert v.judge("gyro/g1/signals", b"GYSG", None, NOW)[0] == "unauthenticated"
    for never_signed in ("gyro/g1/truth", "gyro/g1/params", "gyro/g1/alive",
                         "gyro/estimator/e1/status", "other/key"):
        assert v.judge(never_signed, body, None, NOW) == (None, "")
    # keys no node publishes on, which gyro/*/rates/** or gyro/** subscriptions receive:
    # a forger's copy there is never taken for the gyro's output (signed or not)
    for odd in ("gyro/g1/rates/x", "gyro/g1/rates/**", "gyro/g1/**", "gyro/g1/rate/x/y",
                "gyro/g2/rates/x"):
        assert v.judge(odd, body, None, NOW)[0] == "unauthenticated", odd
        assert v.judge(odd, body, batch_att, NOW)[0] == "unauthenticated", odd
    allow = SampleVerifier(AuthPolicy(ring, require=False))
    assert allow.judge("gyro/g1/rates/x", body, latency, NOW)[0] == "unauthenticated"
    # node statuses: judged under the fleet key when the verifier holds one
    fleet = ring.require("g1")[::-1]
    node_key = "gyro/estimator/e1/status"
    fleet_v = SampleVerifier(AuthPolicy(ring), node_key=fleet)
    assert fleet_v.judge(node_key, body, None, NOW)[0] == "unauthenticated"
    assert fleet_v.judge(node_key, body, sign_output(key, node_key, b"", body, NOW),
                         NOW)[0] == "unauthenticated"  # a gyro's key is not the fleet's
    good = sign_output(fleet, node_key, b"", body, NOW)
    assert fleet_v.judge(node_key, body, good, NOW) == (None, "")
    assert fleet_v.judge(node_key, body, good, NOW)[0] == "replayed"
    assert fleet_v.judge("gyro/sim/s1/status", body, None, NOW) == (None, "")
    assert allow.judge("gyro/g2/rates/x", body, latency, NOW) == (None, "")  # no key
    assert allow.judge("gyro/g1/rate", body, latency, NOW)[0] is None
    assert allow.judge("gyro/g1/rates", body, latency, NOW)[0] is None
    assert allow.judge("gyro/g1/signals", b"GYSG", None, NOW)[0] is None


# ------------------------------------------------------------------ real nodes, attacked

@pytest.fixture(scope="module")
def signed_nodes(tmp_path_factory: pytest.TempPathFactory, settled_set5_file: Path):
    """gyro-estimator and gyro-sim with the keys of g1, and an attacker's session."""
    tmp = tmp_path_factory.mktemp("auth")
    write_key(tmp / "keys", "g1")
    ep = f"tcp/127.0.0.1:{free_port()}"
    est = subprocess.Popen([*gyro_node_command("gyro-estimator"), "--listen", ep,
                            "--keys", str(tmp / "keys"), "--gyro-id", "g1", "--params",
                            str(settled_set5_file), "--status-period", "0.3",
                            "--node-name", "est-auth"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    sim = None
    try:
        session = session_when_listening(ep, est)
        sim = subprocess.Popen([*gyro_node_command("gyro-sim"), "--connect", ep, "--keys",
                                str(tmp / "keys"), "--params", str(settled_set5_file),
                                "--gyro-id", "g1", "--omega1", "6283.185307179586",
                                "--realtime", "--duration", "120s", "--chunk", "256",
                                "--node-name", "sim-auth"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        yield session, est, sim, tmp / "keys", ep
    finally:
        for proc in (sim, est):
            if proc is not None:
                stop_process(proc, 10)
        if session is not None:
            session.close()


def test_forgeries_are_refused_before_they_touch_the_stream(signed_nodes) -> None:
    """The attack that moved the median to twice the truth without signing: after every
    real chunk N a forged N + 1 continuing its t0 with the sense doubled (unsigned, and
    signed with another key), then two forged chunks seq + 1000 (the lock). Every
    forgery is counted as unauthenticated on the node status, and g1's estimates stay
    within 1e-3 of the truth throughout (SET5 settled: ωz = 0.0008)."""
    session, est, sim, _, _ = signed_nodes
    rates: list[float] = []
    node: dict[str, object] = {}
    lock = threading.Lock()
    other = os.urandom(32)
    sent = [0]

    def on_rates(s: zenoh.Sample) -> None:
        rows = rates_of(str(s.key_expr), s.payload.to_bytes())
        with lock:
            rates.extend(r.omega_z for r in rows)

    def on_node(s: zenoh.Sample) -> None:
        with lock:
            node.update(json.loads(s.payload.to_bytes()))

    def forge(s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        try:
            c = decode_signals(data)
        except Exception:
            return
        if c.version != 3 or c.key_id == key_id(other) or sent[0] >= 400:
            return  # our own forgeries come back (not forged again); a bounded attack
        sent[0] += 1
        for key, seq in ((None, c.seq + 1), (other, c.seq + 1), (None, c.seq + 1000)):
            payload, _ = encode_signals(
                gyro_id="g1", seq=seq, t0=c.t0 + (seq - c.seq) * c.count * c.dt, dt=c.dt,
                time_unit=c.time_unit, drive=c.drive, sense=2 * np.asarray(c.sense),
                p=c.p, omega1_rad_s=c.omega1_rad_s, stream_epoch=c.stream_epoch, key=key)
            # BLOCK: the attacker makes sure every forgery arrives (a DROP put may be lost
            # on a loaded machine, and a forgery that never arrived is nothing to count)
            session.put("gyro/g1/signals", payload,
                        congestion_control=zenoh.CongestionControl.BLOCK)

    gyro: dict[str, object] = {}  # g1's last status: its faults explain a failure

    def on_gyro(s: zenoh.Sample) -> None:
        with lock:
            gyro.update(json.loads(s.payload.to_bytes()))

    subs = [session.declare_subscriber("gyro/g1/rates", on_rates),
            session.declare_subscriber("gyro/estimator/est-auth/status", on_node),
            session.declare_subscriber("gyro/g1/status", on_gyro)]
    assert wait_for(lambda: len(rates) >= 50, 120), (est.poll(), sim.poll())
    with lock:
        before = len(rates)
    subs.append(session.declare_subscriber("gyro/g1/signals", forge))

    def counted() -> bool:
        with lock:
            faults = node.get("faults", {})
            return (sent[0] >= 400 and isinstance(faults, dict)
                    and faults.get("unauthenticated", 0) >= 3 * 400)
    assert wait_for(counted, 120), (sent[0], node.get("faults"))
    assert wait_for(lambda: len(rates) >= before + 200, 120), (len(rates), gyro)
    for sub in subs:
        sub.undeclare()
    with lock:
        attacked = rates[before:]
    assert statistics.median(attacked) == pytest.approx(0.0008, rel=1e-4), gyro.get("faults")
    assert all(abs(w / 0.0008 - 1) <= 1e-3 for w in attacked), (
        min(attacked), max(attacked), gyro.get("faults"))


def test_sub_with_keys_prints_only_verified_rates(signed_nodes) -> None:
    """``gyro-ident sub --keys`` (its default key expression, gyro/*/rates) beside a
    forger putting unsigned rate batches at twice the truth on gyro/g1/rates: every forged
    sample is printed as refused (kind unauthenticated) and summed up on stderr; every
    rate printed as a value is g1's estimator's (within 1e-3 of SET5's ωz = 0.0008).
    Without --keys the forged values would be printed as rates."""
    session, _, _, keys, ep = signed_nodes
    row = {"schema_version": 2, "gyro_id": "g1", "seq": 1, "t": 0.01, "time_unit": "s",
           "omega_z": 0.0016, "omega_z_std": 1e-6, "a1": 1.0, "a2": 0.1, "psi1": 0.0,
           "psi2": 0.0, "method": "dynamic"}
    forged = json.dumps({"schema_version": 1, "gyro_id": "g1",
                         "rates": [row, {**row, "seq": 2, "t": 0.02}]}).encode()
    out_file = keys.parent / "sub.jsonl"
    with out_file.open("w") as out_f:
        sub = subprocess.Popen([*gyro_ident_command(), "sub", "--keys",
                                str(keys), "--count", "300", "--timeout", "120", "--connect",
                                ep], stdout=out_f, stderr=subprocess.PIPE, text=True)
        try:
            assert wait_for(lambda: (session.put("gyro/g1/rates", forged),
                                     sub.poll() is not None)[1], 180, 0.05), "sub did not end"
            _, err = sub.communicate(timeout=30)
        finally:
            stop_process(sub, 10)
    out = out_file.read_text()
    lines = [json.loads(line) for line in out.splitlines()]
    refused = [m for m in lines if m.get("kind") == "unauthenticated"]
    values = [m["omega_z"] for m in lines if "omega_z" in m]
    assert refused and values, (len(refused), len(values), err)
    assert all(abs(w / 0.0008 - 1) <= 1e-3 for w in values), (min(values), max(values))
    assert f"refused {len(refused)} sample(s)" in err, err


def test_rate_last_replies_are_signed_and_sub_refuses_a_forged_one(signed_nodes) -> None:
    """A keyed estimator signs its ``gyro/g1/rate/last`` replies: the attachment is
    key id ‖ signed_ns ‖ HMAC-SHA256 of the label, the reply's key expression and the
    payload (checked here with hmac directly, docs/wire-format.md). A forger's queryable
    answering the same key unsigned is refused by ``gyro-ident sub --query --keys``,
    which still prints the estimator's reply."""
    session, _, _, keys, ep = signed_nodes
    key = read_key(keys / "g1.key")

    def reply() -> zenoh.Sample | None:
        for r in session.get("gyro/g1/rate/last", timeout=5.0):
            if r.ok is not None:
                return r.ok
        return None

    assert wait_for(lambda: reply() is not None, 120), "no rate/last reply"
    got = reply()
    assert got is not None and got.attachment is not None
    payload, att = got.payload.to_bytes(), got.attachment.to_bytes()
    kid, signed_ns = struct.unpack("<Qq", att[:16])
    want = hmac.new(key, b"gyro-ident output\0gyro/g1/rate/last\0" + struct.pack("<q", signed_ns)
                    + payload, "sha256").digest()
    assert kid == key_id(key) and att[16:] == want
    assert abs(json.loads(payload)["omega_z"] / 0.0008 - 1) <= 1e-3
    forged = json.dumps({"schema_version": 2, "gyro_id": "g1", "seq": 1, "t": 0.01,
                         "omega_z": 0.0016, "omega_z_std": 1e-6, "a1": 1.0, "a2": 0.1,
                         "psi1": 0.0, "psi2": 0.0, "method": "dynamic"}).encode()
    rogue = session.declare_queryable("gyro/g1/rate/last",
                                      lambda q: q.reply("gyro/g1/rate/last", forged))
    seen: list[dict[str, object]] = []

    def query() -> bool:
        """One ``sub --query``; True once a forged reply was among those it judged (the
        query consolidates the replies of one key: either may be the one shown)."""
        out = subprocess.run([*gyro_ident_command(), "sub", "gyro/g1/rate/last", "--query",
                              "--keys", str(keys), "--timeout", "5", "--connect", ep],
                             capture_output=True, text=True, timeout=120)
        seen.extend(json.loads(line) for line in out.stdout.splitlines())
        return any(m.get("kind") == "unauthenticated" for m in seen)
    try:
        assert wait_for(query, 120, 0.1), seen
    finally:
        rogue.undeclare()
    values = [m["omega_z"] for m in seen if "omega_z" in m]
    assert all(abs(float(w) / 0.0008 - 1) <= 1e-3 for w in values), seen  # type: ignore
    assert {m.get("kind") for m in seen if "omega_z" not in m} == {"unauthenticated"}, seen


def test_sub_with_the_fleet_key_refuses_forged_node_statuses(signed_nodes) -> None:
    """``gyro-ident sub 'gyro/estimator/*/status' --fleet-key F`` beside a forger putting
    unsigned node statuses that show no refusal: each forged one (and the stand-alone
    estimator's, which no fleet key signs) is printed as refused; a status signed under
    F is printed as it is. Without --fleet-key every one of them is printed as a status."""
    session, _, _, keys, ep = signed_nodes
    fleet_file = write_key(keys.parent / "fleet_keys", "fleet")
    fleet = read_key(fleet_file)
    key = "gyro/estimator/e9/status"
    forged = json.dumps({"node": "e9", "faults": {}, "forged": True}).encode()
    signed = json.dumps({"node": "e9", "faults": {"unauthenticated": 100}}).encode()
    out_file = keys.parent / "sub_node.jsonl"
    with out_file.open("w") as out_f:
        sub = subprocess.Popen([*gyro_ident_command(), "sub", "gyro/estimator/*/status",
                                "--fleet-key", str(fleet_file), "--count", "40",
                                "--timeout", "120", "--connect", ep],
                               stdout=out_f, stderr=subprocess.PIPE, text=True)
        try:
            def put_both() -> bool:
                session.put(key, forged)
                session.put(key, signed, attachment=sign_output(fleet, key, b"", signed,
                                                                time.time_ns()))
                return sub.poll() is not None
            assert wait_for(put_both, 180, 0.05), "sub did not end"
            _, err = sub.communicate(timeout=30)
        finally:
            stop_process(sub, 10)
    lines = [json.loads(line) for line in out_file.read_text().splitlines()]
    refused = [m for m in lines if m.get("kind") == "unauthenticated"]
    shown = [m for m in lines if "kind" not in m]
    assert refused and shown, (lines[:5], err)
    assert all(m == json.loads(signed) for m in shown), shown[:3]
    assert f"refused {len(refused) + sum(m.get('kind') == 'replayed' for m in lines)}" \
        in err, err
