"""What a consumer verifies of the samples gyro-ident signs (pure: no Zenoh).

With a gyro's key, ``gyro-sim`` signs the gyro's signal chunks and ``gyro-estimator``
signs its rate and status samples and ``rate/last`` replies
(:mod:`gyro_ident.protocol.auth`). A consumer that
holds the keys (``gyro-ident ros2 --keys``, ``gyro-ident sub --keys``) judges each sample
by its key expression with :class:`SampleVerifier`:

=========================  ==========================================================
key                        judged by
=========================  ==========================================================
``gyro/<id>/rates``,       :func:`~gyro_ident.protocol.auth.judge_output`, after the
``gyro/<id>/rate``         rate's latency attachment
                           (:data:`~gyro_ident.protocol.rates.RATE_ATTACHMENT`)
``gyro/<id>/status``,      :func:`~gyro_ident.protocol.auth.judge_output`, nothing
``gyro/<id>/rate/last``    before it (``rate/last``: a query reply)
``gyro/<id>/signals``      :func:`~gyro_ident.protocol.auth.authenticate` of the
                           decoded chunk
``gyro/<id>/truth``,       published unsigned (the simulator's truth, the params
``gyro/<id>/params``,      reply, whose tag binds the querier's nonce, a liveliness
``gyro/<id>/alive``        token): not judged (None)
any other ``gyro/<id>/…``  no gyro-ident node publishes there (e.g. a forger's
                           ``gyro/<id>/rates/x`` or wildcard ``gyro/<id>/**``, which a
                           subscription on ``gyro/*/rates/**`` or ``gyro/**`` receives):
                           ``unauthenticated`` for a gyro of the key directory or under
                           ``require``, else not judged
``gyro/estimator/<node>/`` with a fleet key (``node_key``):
``status``                 :func:`~gyro_ident.protocol.auth.verify_output` under it (the
                           fleet members sign their node status with it); without one
                           not judged
anything else              not signed by any gyro-ident node: not judged (None)
=========================  ==========================================================

The newest signing time accepted is kept per key expression, only for samples that
verified, so the state is bounded by five entries per key in the key directory (and one
per fleet member).
"""

from __future__ import annotations

from gyro_ident.protocol.auth import AuthPolicy, authenticate, judge_output, verify_output
from gyro_ident.protocol.keys import (
    alive_key,
    gyro_id_from_key,
    node_from_status_key,
    params_key,
    rate_last_key,
    rate_output_gyro,
    signals_key,
    status_key,
    truth_key,
)
from gyro_ident.protocol.rates import RATE_ATTACHMENT
from gyro_ident.protocol.wire import SignalDecodeError, decode_signals

__all__ = ["SampleVerifier", "signed_prefix_len"]


def signed_prefix_len(key: str) -> int | None:
    """The bytes of attachment an output sample on ``key`` carries before its signature
    (the rate's latency attachment, nothing for a status); None for a key whose samples
    gyro-estimator does not sign."""
    gid = gyro_id_from_key(key)
    if gid is None:
        return None
    if rate_output_gyro(key) is not None:
        return RATE_ATTACHMENT.size
    if key in (status_key(gid), rate_last_key(gid)):
        return 0
    return None


class SampleVerifier:
    """Judges samples against a policy, keeping each key's newest signing time.

    Parameters
    ----------
    policy
        The keys and the policy (``require``, ``replay_window_s``).
    node_key
        The fleet key, to verify the estimators' node statuses with (None: not judged).
    """

    def __init__(self, policy: AuthPolicy, node_key: bytes | None = None) -> None:
        self.policy = policy
        self.node_key = node_key
        self._newest_ns: dict[str, int] = {}

    def judge(self, key: str, payload: bytes, attachment: bytes | None,
              now_ns: int) -> tuple[str | None, str]:
        """``(refusal kind or None, one line saying why)`` for one sample received on
        ``key`` at ``now_ns`` (Unix ns). None for a sample that verified, one accepted
        unsigned under ``allow-unsigned``, and one of a key that is never signed (see
        the module's table)."""
        gid = gyro_id_from_key(key)
        if gid is None:
            return self._node_status(key, payload, attachment, now_ns)
        prefix = signed_prefix_len(key)
        if prefix is not None:
            kind, why, newest = judge_output(self.policy, gid, key, payload, attachment,
                                             prefix, self._newest_ns.get(key), now_ns)
        elif key == signals_key(gid):
            try:
                chunk = decode_signals(payload, attachment, key=key)
            except SignalDecodeError as err:  # cannot verify: refused only if required
                return ("unauthenticated", f"{key}: {err}") if self.policy.require else \
                    (None, "")
            kind, why, newest = authenticate(payload, chunk, self.policy,
                                             self._newest_ns.get(key), now_ns)
        else:
            return self._unsigned_key(gid, key)
        if kind is None and newest is not None and self.policy.keys.get(gid) is not None:
            self._newest_ns[key] = newest
        return kind, why

    def _unsigned_key(self, gid: str, key: str) -> tuple[str | None, str]:
        """The verdict on a sample of gyro ``gid`` on a key that carries no output
        signature (see the module's table)."""
        if key in (truth_key(gid), params_key(gid), alive_key(gid)):
            return None, ""
        if self.policy.require or self.policy.keys.get(gid) is not None:
            return "unauthenticated", (f"gyro {gid}: {key}: not a key expression "
                                       "gyro-ident publishes on")
        return None, ""

    def _node_status(self, key: str, payload: bytes, attachment: bytes | None,
                     now_ns: int) -> tuple[str | None, str]:
        """The verdict on a sample that is no gyro's: an estimator's node status is
        verified under ``node_key`` when there is one (see the module's table)."""
        node = node_from_status_key(key)
        if self.node_key is None or node is None or node[0] != "estimator":
            return None, ""
        kind, why, newest = verify_output(self.node_key, key, payload, attachment, 0,
                                          self._newest_ns.get(key), now_ns,
                                          self.policy.replay_window_s, f"node {node[1]}: ")
        if kind is None and newest is not None:
            self._newest_ns[key] = newest
        return kind, why
