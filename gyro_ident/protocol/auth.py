"""Per-gyro keys and the authentication of signed chunks (wire version 3; pure: no Zenoh).

A signed chunk (``docs/wire-format.md``, version 3) ends with a 32-byte tag,
HMAC-SHA256 (RFC 2104, FIPS 198-1) of everything before it under the gyro's key: the
header (with the key id, the stream epoch, the sequence number and the signing time),
the gyro id and the samples. HMAC rather than public-key signatures: the simulator and
the estimator of a gyro both hold its secret anyway, one pass over 8 kB costs a few µs
with the standard library's hardware SHA-256, and a tag is verified before any other
work on the chunk.

Keys live in a directory, one file per gyro id, ``<id>.key``: 64 hex digits (32 random
bytes, :func:`secrets.token_bytes`), mode 0600 (a key readable by group or others is
refused, and so is a directory writable by them). ``gyro-ident keygen --gyro g1 --out
DIR`` writes one (never over an existing file); ``gyro-sim --keys DIR`` signs with it and
``gyro-estimator --keys DIR`` verifies.

:func:`authenticate` judges one decoded chunk against an :class:`AuthPolicy`:

* ``unauthenticated``: unsigned while signing is required, no key for the gyro id, a key
  id that is not the gyro's key's, or a tag that does not verify;
* ``replayed``: a valid tag on a chunk signed before the newest chunk accepted for that
  gyro (a relay of its own signed stream, however short the delay), more than
  ``replay_window_s`` before the receiver's own clock (a recording of the stream,
  published again), or more than ``replay_window_s`` after it (a publisher's clock
  running ahead: accepted, such a chunk would refuse every correctly timed one signed
  before it). The newest signing time is the caller's state (``newest_ns`` in, the
  updated value out), kept only for gyros whose chunk verified, so it is bounded by the
  key directory. A chunk signed at the newest time again (the same chunk delivered twice)
  is left to the stream guard (its (epoch, seq) was accepted already). The publisher's
  and the receiver's clocks must agree within the window (NTP does).

Parameter replies are signed too. An estimator's ``gyro/<id>/params`` query carries a
fresh random nonce of :data:`NONCE_BYTES` as its payload; a simulator holding the gyro's
key answers with the attachment :func:`sign_params_reply`: the key id (u64,
little-endian) and HMAC-SHA256 under the gyro's key of a domain label, the gyro id, the
nonce and the reply's payload. The nonce binds the tag to one query, so a recorded
reply (of an earlier stream epoch, say) served again does not verify.
:func:`judge_params_reply` applies the policy of :func:`authenticate` to a reply.

An estimator holding a gyro's key signs what it publishes for it (``gyro/<id>/rate``,
``gyro/<id>/status``): :func:`sign_output` appends to the sample's attachment (the rate's
latency attachment, or nothing) the key id (u64), the signing time (i64 ns since 1970)
and HMAC-SHA256 under the key of a domain label, the key expression, the attachment
before the suffix, the signing time and the payload. :func:`judge_output` verifies it
for a consumer (``gyro-ident ros2 --keys``) with the freshness rule of chunks: refused as
``replayed`` when signed more than the window before the receiver's clock, or not after
the newest sample accepted on that key.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from gyro_ident.errors import UsageError
from gyro_ident.protocol.keys import validate_gyro_id

__all__ = [
    "AUTH_FAULT_KINDS",
    "KEY_BYTES",
    "NONCE_BYTES",
    "OUTPUT_SIGNATURE_BYTES",
    "TAG_BYTES",
    "AuthPolicy",
    "KeyRing",
    "SignedChunk",
    "authenticate",
    "expired",
    "fresh",
    "judge_decoded",
    "judge_output",
    "judge_params_reply",
    "key_id",
    "key_path",
    "load_keys",
    "mac",
    "params_nonce",
    "params_reply_attachment",
    "read_key",
    "screen",
    "sign_output",
    "sign_params_reply",
    "stale",
    "verify_output",
    "write_key",
    "write_keys",
]

#: Bytes of a key.
KEY_BYTES = 32
#: Bytes of the tag that ends a signed chunk (HMAC-SHA256, untruncated).
TAG_BYTES = 32
#: Refusal kinds of :func:`authenticate` (node-level: counted before any per-gyro state).
AUTH_FAULT_KINDS: tuple[str, ...] = ("unauthenticated", "replayed")
#: Bytes of the nonce a params query carries.
NONCE_BYTES = 16
_KEY_SUFFIX = ".key"
_PARAMS_LABEL = b"gyro-ident params reply\0"
_OUTPUT_LABEL = b"gyro-ident output\0"
#: Bytes :func:`sign_output` appends to an attachment: key id, signing time, tag.
OUTPUT_SIGNATURE_BYTES = 16 + TAG_BYTES


def key_id(key: bytes) -> int:
    """The 64-bit id of ``key`` carried in a signed chunk: the first 8 bytes of
    SHA-256(``b"gyro-ident key id\\0"`` + key), little-endian (never 0)."""
    digest = hashlib.sha256(b"gyro-ident key id\0" + key).digest()
    return int.from_bytes(digest[:8], "little") or 1


def mac(key: bytes, message: bytes | memoryview) -> bytes:
    """HMAC-SHA256 of ``message`` under ``key`` (the tag of a signed chunk)."""
    return hmac.digest(key, message, "sha256")


@dataclass(frozen=True)
class KeyRing:
    """The keys of a key directory, by gyro id."""

    keys: dict[str, bytes] = field(default_factory=dict)
    directory: Path | None = None

    def get(self, gyro_id: str) -> bytes | None:
        """The key of ``gyro_id``, or None."""
        return self.keys.get(gyro_id)

    def require(self, gyro_id: str) -> bytes:
        """The key of ``gyro_id``; :class:`~gyro_ident.errors.UsageError` naming the
        file and the command that writes it when there is none."""
        key = self.keys.get(gyro_id)
        if key is None:
            where = self.directory or Path("DIR")
            raise UsageError(f"no key for gyro {gyro_id!r} in {where} (write one with "
                             f"'gyro-ident keygen --gyro {gyro_id} --out {where}')")
        return key


def read_key(path: Path) -> bytes:
    """The key in ``path`` (64 hex digits, mode 0600:
    :class:`~gyro_ident.errors.UsageError` naming the file otherwise)."""
    if not path.is_file():
        raise UsageError(f"{path}: no such key file (gyro-ident keygen writes one)")
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise UsageError(f"{path}: permissions {mode:04o}, a key must be readable by its "
                         f"owner only (chmod 600 {path})")
    text = path.read_text(encoding="ascii", errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise UsageError(f"{path}: not a key ({2 * KEY_BYTES} hex digits expected)")
    return key


def load_keys(directory: Path) -> KeyRing:
    """Every ``<id>.key`` of ``directory`` (:class:`~gyro_ident.errors.UsageError` on a
    missing directory or one writable by group or others, a bad file name, content or
    permissions)."""
    if not directory.is_dir():
        raise UsageError(f"--keys {directory}: not a directory")
    mode = stat.S_IMODE(directory.stat().st_mode)
    if mode & 0o022:
        raise UsageError(f"--keys {directory}: permissions {mode:04o}, writable by group or "
                         "others, who could replace its keys (chmod go-w)")
    keys: dict[str, bytes] = {}
    for path in sorted(directory.glob(f"*{_KEY_SUFFIX}")):
        gyro_id = path.name[:-len(_KEY_SUFFIX)]
        try:
            validate_gyro_id(gyro_id)
        except ValueError as err:
            raise UsageError(f"{path}: the file name is not a gyro id ({err})") from None
        keys[gyro_id] = read_key(path)
    return KeyRing(keys, directory)


def write_keys(directory: Path, gyro_ids: Sequence[str]) -> list[Path]:
    """:func:`write_key` for each of ``gyro_ids``, all or nothing: every id is checked and
    none of their files may exist (a key is never overwritten) before the first is
    written.

    Raises
    ------
    UsageError
        Naming the first bad id, or every key file that exists already.
    """
    for gyro_id in gyro_ids:
        _checked_id(gyro_id)
    paths = [key_path(directory, g) for g in gyro_ids]
    taken = [path for path in paths if path.exists() or path.is_symlink()]
    if taken:
        raise UsageError(f"--out {directory}: {', '.join(path.name for path in taken)} "
                         "exists already (a key is never overwritten); no key written")
    return [write_key(directory, gyro_id) for gyro_id in gyro_ids]


def key_path(directory: Path, gyro_id: str) -> Path:
    """The key file of ``gyro_id`` in the key directory ``directory``: ``<id>.key``."""
    return directory / f"{gyro_id}{_KEY_SUFFIX}"


def _checked_id(gyro_id: str) -> None:
    try:
        validate_gyro_id(gyro_id)
    except ValueError as err:
        raise UsageError(f"--gyro {gyro_id!r}: {err}") from None


def write_key(directory: Path, gyro_id: str) -> Path:
    """Write a new random key for ``gyro_id`` to ``directory/<id>.key`` (mode 0600).

    Never replaces a file: an existing key is a :class:`~gyro_ident.errors.UsageError`
    (delete it first to rotate, then restart the gyro's simulator and estimators).
    """
    _checked_id(gyro_id)
    for level in (directory, *directory.parents):  # a file in the way: say which
        if level.is_dir():
            break
        if level.exists():
            what = "" if level == directory else f" ({level} is not a directory)"
            raise UsageError(f"--out {directory}: not a directory{what}; --out is the "
                             "key directory")
    try:
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as err:
        raise UsageError(f"--out {directory}: cannot create the key directory: "
                         f"{err.strerror or err}") from None
    path = key_path(directory, gyro_id)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise UsageError(f"{path} exists: a key is never overwritten (delete it to "
                         "rotate the key)") from None
    except OSError as err:
        raise UsageError(f"--out {directory}: cannot write {path}: "
                         f"{err.strerror or err}") from None
    with os.fdopen(fd, "w", encoding="ascii") as fh:
        fh.write(secrets.token_bytes(KEY_BYTES).hex() + "\n")
    return path


class SignedChunk(Protocol):
    """What :func:`authenticate` reads of a decoded chunk."""

    @property
    def gyro_id(self) -> str: ...
    @property
    def version(self) -> int: ...
    @property
    def key_id(self) -> int | None: ...
    @property
    def signed_ns(self) -> int | None: ...


@dataclass(frozen=True)
class AuthPolicy:
    """How the estimator treats chunks when keys are configured.

    Attributes
    ----------
    keys
        The gyros' keys.
    require
        Refuse unsigned chunks (``unauthenticated``); False: accept them as unsigned
        chunks were accepted without keys (``allow-unsigned``) until a gyro's signed
        ones verified (:func:`judge_decoded`), signed ones are verified.
    replay_window_s
        How far from the receiver's clock, before or after, a signed chunk's signing time
        may be (:func:`stale`; one signed before its gyro's newest is refused at any
        age).
    """

    keys: KeyRing
    require: bool = True
    replay_window_s: float = 10.0


def screen(gyro_id: str, policy: AuthPolicy, payload: bytes | memoryview | None = None,
           signing: tuple[int, int | None] | None = None) -> tuple[str | None, str, bool]:
    """The stateless part of :func:`authenticate`, judged from the raw chunk.

    The estimator's receive callback screens each chunk with it before the chunk is
    copied (``payload`` None: only whether ``gyro_id`` may be accepted at all) and
    before it is queued, so that a forgery takes neither queue room nor worker time.

    Parameters
    ----------
    gyro_id
        The gyro the chunk arrived for (its key expression's ``<id>``).
    policy
        Keys and policy.
    payload
        The chunk's payload as received; None judges the gyro id alone.
    signing
        ``(version, key id or None)`` read from the payload's header
        (:func:`gyro_ident.protocol.wire.signing_fields`); required with ``payload``.

    Returns
    -------
    tuple
        The refusal kind (``unauthenticated``) or None, one line saying why, and whether
        the tag verified (False for a chunk accepted unsigned under ``allow-unsigned``,
        and when ``payload`` is None).
    """
    key = policy.keys.get(gyro_id)
    if key is None and policy.require:
        return "unauthenticated", f"gyro {gyro_id}: no key for this gyro id", False
    if payload is None or signing is None:
        return None, "", False
    version, kid = signing
    if version < 3 or kid is None:
        if policy.require:
            return "unauthenticated", f"gyro {gyro_id}: unsigned chunk (version {version})", \
                False
        return None, "", False
    if key is None:  # allow-unsigned: a signed chunk of a gyro without a key
        return None, "", False
    if kid != key_id(key):
        return "unauthenticated", (f"gyro {gyro_id}: key id {kid:#018x} is not the "
                                   f"gyro's key's {key_id(key):#018x}"), False
    view = memoryview(payload).cast("B")
    if len(view) < TAG_BYTES or not hmac.compare_digest(
            bytes(view[-TAG_BYTES:]), mac(key, view[:-TAG_BYTES])):
        return "unauthenticated", f"gyro {gyro_id}: the tag does not verify", False
    return None, "", True


def fresh(gyro_id: str, signed_ns: int, policy: AuthPolicy, newest_ns: int | None,
          now_ns: int) -> tuple[str | None, str, int | None]:
    """The replay window of :func:`authenticate`, for a chunk whose tag verified.

    Returns
    -------
    tuple
        ``replayed`` or None, one line saying why, and the gyro's newest signing time
        after this chunk (``newest_ns`` unchanged with a refusal).
    """
    why = stale(signed_ns, newest_ns, now_ns, policy.replay_window_s, newest_too=False)
    if why:
        return "replayed", f"gyro {gyro_id}: {why}", newest_ns
    return None, "", signed_ns


def judge_decoded(gyro_id: str, signed_ns: int | None, verified: bool, policy: AuthPolicy,
                  newest_ns: int | None, now_ns: int) -> tuple[str | None, str, int | None]:
    """The stateful part of :func:`authenticate`, for a decoded chunk that :func:`screen`
    let through (``verified``: its tag verified).

    A verified chunk is judged by :func:`fresh`. An unverified one (accepted unsigned
    under ``allow-unsigned``) is refused as ``unauthenticated`` once the gyro has a
    verified chunk here (``newest_ns`` set): a gyro that signs cannot be fed unsigned
    forgeries beside its stream.

    Returns
    -------
    tuple
        The refusal kind or None, one line saying why, and the gyro's newest signing time
        after this chunk.
    """
    if not verified:
        if newest_ns is not None:
            return ("unauthenticated", f"gyro {gyro_id}: unsigned chunk of a gyro whose "
                    "chunks verified", newest_ns)
        return None, "", newest_ns
    return fresh(gyro_id, signed_ns or 0, policy, newest_ns, now_ns)


def expired(signed_ns: int, now_ns: int, window_s: float) -> bool:
    """Whether ``signed_ns`` is more than ``window_s`` before ``now_ns``: too old for any
    stream to accept (:func:`stale`), whatever its newest signing time."""
    return signed_ns < now_ns - int(window_s * 1e9)


def stale(signed_ns: int, newest_ns: int | None, now_ns: int, window_s: float,
          newest_too: bool) -> str:
    """Why a sample signed at ``signed_ns`` is refused as ``replayed``, or "".

    Refused: signed before ``newest_ns`` (the newest signing time accepted on its stream;
    with ``newest_too`` also at it), more than ``window_s`` before ``now_ns`` or more
    than ``window_s`` after it. The one freshness rule of chunks and outputs.
    """
    if newest_ns is not None and (signed_ns < newest_ns
                                  or (newest_too and signed_ns == newest_ns)):
        return (f"signed {(newest_ns - signed_ns) / 1e9:.3g} s before the newest "
                "accepted, not after it")
    if expired(signed_ns, now_ns, window_s):
        return (f"signed {(now_ns - signed_ns) / 1e9:.3g} s before now "
                f"(window {window_s:g} s)")
    if signed_ns > now_ns + int(window_s * 1e9):
        return (f"signed {(signed_ns - now_ns) / 1e9:.3g} s after now: the publisher's "
                f"clock is ahead (window {window_s:g} s)")
    return ""


def authenticate(payload: bytes | memoryview, chunk: SignedChunk, policy: AuthPolicy,
                 newest_ns: int | None, now_ns: int) -> tuple[str | None, str, int | None]:
    """Judge one decoded chunk; ``(refusal kind or None, message, newest_ns)``:
    :func:`screen`, then :func:`fresh` for a chunk whose tag verified.

    Parameters
    ----------
    payload
        The chunk's payload as received (a signed chunk's tag is its last
        :data:`TAG_BYTES`).
    chunk
        The decoded chunk.
    policy
        Keys and policy.
    newest_ns
        The newest signing time accepted for the chunk's gyro (None: none yet).
    now_ns
        The receiver's wall clock, ns since 1970.

    Returns
    -------
    tuple
        The refusal kind (one of :data:`AUTH_FAULT_KINDS`) or None to accept, one line
        saying why, and the gyro's newest signing time after this chunk: None for a chunk
        accepted without verification (unsigned, or no key, under ``allow-unsigned``);
        ``newest_ns`` unchanged with a refusal.
    """
    signed = chunk.version >= 3 and chunk.key_id is not None and chunk.signed_ns is not None
    kind, why, verified = screen(chunk.gyro_id, policy, payload,
                                 (chunk.version, chunk.key_id if signed else None))
    if kind is not None:
        return kind, why, newest_ns
    if not verified or chunk.signed_ns is None:
        return None, "", None
    return fresh(chunk.gyro_id, chunk.signed_ns, policy, newest_ns, now_ns)


def params_nonce() -> bytes:
    """A fresh nonce for one params query (:func:`secrets.token_bytes`)."""
    return secrets.token_bytes(NONCE_BYTES)


def _params_tag(key: bytes, gyro_id: str, nonce: bytes, payload: bytes) -> bytes:
    return mac(key, _PARAMS_LABEL + gyro_id.encode("ascii") + b"\0" + nonce + payload)


def sign_params_reply(key: bytes, gyro_id: str, nonce: bytes, payload: bytes) -> bytes:
    """The attachment of a signed params reply to the query with ``nonce``: key id
    (u64, little-endian) and tag."""
    return key_id(key).to_bytes(8, "little") + _params_tag(key, gyro_id, nonce, payload)


def params_reply_attachment(key: bytes | None, gyro_id: str, query_payload: bytes | None,
                            payload: bytes) -> bytes | None:
    """What a queryable holding ``key`` (None: none) attaches to its reply ``payload`` to
    a query whose payload is ``query_payload``: the signature when the query carries a
    nonce, else None (an unsigned reply)."""
    if key is None or query_payload is None or len(query_payload) != NONCE_BYTES:
        return None
    return sign_params_reply(key, gyro_id, query_payload, payload)


def judge_params_reply(policy: AuthPolicy, gyro_id: str, nonce: bytes, payload: bytes,
                       attachment: bytes | None, signs: bool = False) -> str | None:
    """Why a params reply to the query with ``nonce`` is refused, or None to accept it.

    Under ``policy.require`` a reply must verify under the gyro's key. Otherwise an
    unsigned reply (or any reply for a gyro without a key) is accepted, unless the gyro
    ``signs`` (its chunks verified here: as :func:`judge_decoded`), and a signed one must
    verify.
    """
    key = policy.keys.get(gyro_id)
    if attachment is None or len(attachment) == 0:
        if policy.require:
            return (f"gyro {gyro_id}: unsigned params reply" if key is not None else
                    f"gyro {gyro_id}: no key for this gyro id")
        if signs and key is not None:
            return f"gyro {gyro_id}: unsigned params reply for a gyro whose chunks verified"
        return None
    if key is None:
        return (f"gyro {gyro_id}: no key for this gyro id" if policy.require else None)
    if len(attachment) != 8 + TAG_BYTES:
        return f"gyro {gyro_id}: params attachment of {len(attachment)} bytes, not {8 + TAG_BYTES}"
    if int.from_bytes(attachment[:8], "little") != key_id(key):
        return f"gyro {gyro_id}: params reply signed with another key"
    if not hmac.compare_digest(attachment[8:], _params_tag(key, gyro_id, nonce, payload)):
        return f"gyro {gyro_id}: the params reply's tag does not verify"
    return None


def _output_tag(key: bytes, key_expr: str, prefix: bytes, signed_ns: int,
                payload: bytes) -> bytes:
    return mac(key, _OUTPUT_LABEL + key_expr.encode("utf-8") + b"\0" + prefix
               + signed_ns.to_bytes(8, "little", signed=True) + payload)


def sign_output(key: bytes, key_expr: str, prefix: bytes, payload: bytes,
                signed_ns: int) -> bytes:
    """The attachment of a signed output sample on ``key_expr``: ``prefix`` (the
    attachment it would carry unsigned), key id (u64 LE), ``signed_ns`` (i64 LE) and the
    tag (:data:`OUTPUT_SIGNATURE_BYTES` in all after the prefix)."""
    return (prefix + key_id(key).to_bytes(8, "little")
            + signed_ns.to_bytes(8, "little", signed=True)
            + _output_tag(key, key_expr, prefix, signed_ns, payload))


def judge_output(policy: AuthPolicy, gyro_id: str, key_expr: str, payload: bytes,
                 attachment: bytes | None, prefix_len: int, newest_ns: int | None,
                 now_ns: int) -> tuple[str | None, str, int | None]:
    """Judge one output sample of ``gyro_id`` received on ``key_expr``; ``(refusal kind
    or None, message, newest_ns)`` as :func:`authenticate`.

    ``prefix_len`` is the length of the attachment the sample carries unsigned (the
    rate's latency attachment, 0 for a status). An unsigned sample (or one of a gyro
    without a key) is refused as ``unauthenticated`` under ``policy.require``, else
    accepted unverified unless a signed sample was accepted on ``key_expr`` (``newest_ns``
    set); a signed one must verify and be fresh.
    """
    key = policy.keys.get(gyro_id)
    if key is None:
        if policy.require:
            return ("unauthenticated", f"gyro {gyro_id}: {key_expr}: no key for this gyro id",
                    newest_ns)
        return None, "", newest_ns
    signed = len(attachment or b"") == prefix_len + OUTPUT_SIGNATURE_BYTES
    if not signed and not policy.require:
        if newest_ns is not None:
            return ("unauthenticated", f"gyro {gyro_id}: {key_expr}: unsigned, after signed "
                    "samples verified on it", newest_ns)
        return None, "", newest_ns
    return verify_output(key, key_expr, payload, attachment, prefix_len, newest_ns, now_ns,
                         policy.replay_window_s, f"gyro {gyro_id}: ")


def verify_output(key: bytes, key_expr: str, payload: bytes, attachment: bytes | None,
                  prefix_len: int, newest_ns: int | None, now_ns: int,
                  replay_window_s: float, what: str = "") -> tuple[str | None, str, int | None]:
    """Verify one output sample signed by :func:`sign_output` under ``key`` (it must be
    signed); ``(refusal kind or None, message, newest_ns)``: ``unauthenticated`` for a
    sample unsigned, of another key or whose tag does not verify, ``replayed`` for one
    not after ``newest_ns`` or more than ``replay_window_s`` from ``now_ns``
    (:func:`stale`).
    ``what`` prefixes the message."""
    att = attachment or b""
    if len(att) != prefix_len + OUTPUT_SIGNATURE_BYTES:
        return "unauthenticated", f"{what}{key_expr}: unsigned", newest_ns
    prefix, sig = att[:prefix_len], att[prefix_len:]
    if int.from_bytes(sig[:8], "little") != key_id(key):
        return "unauthenticated", f"{what}{key_expr}: another key's id", newest_ns
    signed_ns = int.from_bytes(sig[8:16], "little", signed=True)
    if not hmac.compare_digest(sig[16:], _output_tag(key, key_expr, prefix, signed_ns,
                                                     payload)):
        return "unauthenticated", f"{what}{key_expr}: the tag does not verify", newest_ns
    why = stale(signed_ns, newest_ns, now_ns, replay_window_s, newest_too=True)
    if why:
        return "replayed", f"{what}{key_expr}: {why}", newest_ns
    return None, "", signed_ns
