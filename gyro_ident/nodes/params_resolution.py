"""Where the estimator node gets each gyro's device parameters, and whom it trusts.

With ``--params`` every gyro uses the given model. Otherwise the node asks the
simulator's queryable ``gyro/<id>/params``: at most one bounded query per gyro in flight,
none once the gyro has a model, none before ``retry_s`` after a failed one. Every reply
of a query is collected (worker thread, through :attr:`ParamsResolver.events`) and
judged when the query ends:

* replies that disagree (two sources answering for one gyro) are all refused:
  ``params_conflict``, retried after ``retry_s``;
* a model that fails the physical checks (:func:`gyro_ident.protocol.params_check.
  physical_problems`: damping > 0, f0 ≠ 0, …) or the estimator options is refused:
  ``params_unavailable``;
* otherwise the model is applied, and its ``stream_epoch`` becomes the gyro's *owner
  epoch*: the stream guard then refuses chunks of any other epoch
  (``conflicting_sources``).

When the gyro's liveliness token ``gyro/<id>/alive`` goes away the owner epoch is
forgotten. The model of a served gyro stays (a simulator that published faster than the
worker steps is gone before its last chunks are); a model that came before any chunk is
dropped with the token (a rogue that answered and left leaves nothing behind). When a
token comes (a new or restarted simulator) the parameters are asked again
(:meth:`ParamsResolver.refresh`). A liveliness subscriber hears a key's first token
only, and a query may reach a new simulator before its queryable is known, so its chunks
ask again too: a gyro's first chunk, a new stream, and a stream refused against the
owner epoch (:meth:`ParamsResolver.recheck`, at most once per ``retry_s``). A model
answered by a rogue that answered first, before the simulator started, is then replaced
by the simulator's answer if the rogue left, or refused with it as ``params_conflict``
if both still answer (:meth:`ParamsResolver.distrust`: the gyro waits for parameters
rather than being estimated with a contested model). Without keys, the estimates between
the rogue's answer and that query are made with its model. With ``--keys``
(:class:`~gyro_ident.protocol.auth.AuthPolicy`) each query carries a fresh nonce and a
reply counts only if it verifies under the gyro's key
(:func:`~gyro_ident.protocol.auth.judge_params_reply`); any other is counted
``params_unauthenticated`` and takes part neither in the model nor in a conflict, so a
rogue replier can neither bias a gyro nor block it. Chunks that arrive before a model is
known wait in a bounded backlog (chunks and bytes: :mod:`gyro_ident.nodes.backlog`), dropped
and counted as ``no_params`` when the query fails.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh
from pydantic import ValidationError

from gyro_ident.estimator.configuration import DeviceStatement, estimator_config
from gyro_ident.estimator.pipeline import EstimatorConfig
from gyro_ident.nodes.stepping import GyroBook
from gyro_ident.params import GyroParams, PilotTone
from gyro_ident.protocol.auth import AuthPolicy, judge_params_reply, params_nonce
from gyro_ident.protocol.keys import params_key
from gyro_ident.protocol.messages import ParamsMessage
from gyro_ident.protocol.params_check import check_physical

__all__ = ["ParamsEvent", "ParamsResolver"]

log = logging.getLogger("gyro_ident.nodes.estimator")


@dataclass(frozen=True)
class ParamsEvent:
    """A params reply (``message`` or ``error``) or the end of a query (``done``)."""

    gyro_id: str
    message: ParamsMessage | None = None
    error: str | None = None
    done: bool = False
    replier: str | None = None
    #: Why the reply was refused unread (its signature, under ``--keys``).
    refused: str | None = None


class ParamsResolver:
    """Asks for, checks and applies the device parameters of each gyro.

    Parameters
    ----------
    session
        The node's Zenoh session (used only for the queries).
    config
        Estimator options without ``params``.
    fixed
        The ``--params`` model of every gyro, or None to ask the simulators.
    timeout_s, retry_s
        Bound of one query; wait after a failed one.
    may_ask
        Whether a query for this gyro may start now (the node's gate).
    """

    def __init__(self, session: zenoh.Session, config: Mapping[str, Any],
                 fixed: GyroParams | None, timeout_s: float, retry_s: float,
                 may_ask: Callable[[str], bool], auth: AuthPolicy | None = None,
                 signs: Callable[[str], bool] = lambda gyro_id: False) -> None:
        self.session = session
        self.auth = auth
        #: whether a gyro's chunks verified here (its unsigned replies are then refused)
        self.signs = signs
        self.config_fields = dict(config)
        self.fixed = fixed
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        self.may_ask = may_ask
        self.events: queue.SimpleQueue[ParamsEvent] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._configured: set[str] = set()
        self._in_flight: set[str] = set()
        self._retry_at: dict[str, float] = {}
        self._replies: dict[str, list[ParamsEvent]] = {}  # worker thread only
        self._refused: dict[str, str] = {}  # worker thread only: a refusal per open query
        self._rechecked_at: dict[str, float] = {}  # worker thread only

    def config(self, prm: GyroParams, pilot: PilotTone | None = None,
               drive_locked: bool = False, thermal_variance_rad2: float | None = None,
               c2_tolerance_rel: float | None = None) -> EstimatorConfig:
        """The estimator configuration of a device (raises ``ValueError`` if unusable);
        with the simulator's ``pilot`` tone and Brownian θ1 unless the options give them,
        its drive electronics, and the spread of its c2 (the assumed std of the c2 a
        pilot-less estimate holds) unless the options state one."""
        check_physical(prm)
        return estimator_config(self.config_fields, prm, DeviceStatement(
            pilot, drive_locked, thermal_variance_rad2, c2_tolerance_rel))

    def initial_config(self) -> EstimatorConfig | None:
        """The configuration of a new gyro: from ``--params``, else None (ask)."""
        return None if self.fixed is None else self.config(self.fixed)

    def pending(self, gyro_id: str) -> bool:
        """Whether a query for ``gyro_id`` is in flight."""
        with self._lock:
            return gyro_id in self._in_flight

    def forget(self, gyro_id: str) -> None:
        """Drop what is known about ``gyro_id`` (evicted: a later chunk asks again)."""
        with self._lock:
            self._configured.discard(gyro_id)
            self._retry_at.pop(gyro_id, None)
        self._replies.pop(gyro_id, None)
        self._refused.pop(gyro_id, None)
        self._rechecked_at.pop(gyro_id, None)

    def recheck(self, gyro_id: str) -> None:
        """Ask again, at most once per ``retry_s`` (worker thread): a new stream began, or
        a stream was refused against the owner epoch. A second queryable answering
        differently then shows up as ``params_conflict`` (liveliness tells a key's first
        token only, so a real simulator arriving beside a rogue one is seen here)."""
        now = time.monotonic()
        if now < self._rechecked_at.get(gyro_id, -math.inf) + self.retry_s:
            return
        self._rechecked_at[gyro_id] = now
        self.refresh(gyro_id)

    def refresh(self, gyro_id: str) -> None:
        """Ask again now (the gyro's liveliness token came back: maybe a new owner)."""
        with self._lock:
            self._configured.discard(gyro_id)
            self._retry_at.pop(gyro_id, None)
        self.request(gyro_id)

    def request(self, gid: str) -> None:
        """Start an asynchronous, bounded query of ``gyro/<id>/params`` (any thread)."""
        if self.fixed is not None or not self.may_ask(gid):
            return
        now = time.monotonic()
        with self._lock:
            if gid in self._configured or gid in self._in_flight:
                return
            if now < self._retry_at.get(gid, 0.0):
                return
            self._in_flight.add(gid)
        auth = self.auth
        nonce = b"" if auth is None else params_nonce()

        def on_reply(reply: zenoh.Reply) -> None:
            replier = None if reply.replier_id is None else str(reply.replier_id)
            ok = reply.ok
            if ok is None:
                err = reply.err
                text = "error reply" if err is None else err.payload.to_string()
                self.events.put(ParamsEvent(gid, error=f"error reply: {text}",
                                            replier=replier))
                return
            payload = ok.payload.to_bytes()
            if auth is not None:  # verified before it is parsed
                att = None if ok.attachment is None else ok.attachment.to_bytes()
                why = judge_params_reply(auth, gid, nonce, payload, att, self.signs(gid))
                if why is not None:
                    self.events.put(ParamsEvent(gid, refused=why, replier=replier))
                    return
            try:
                msg = ParamsMessage.model_validate_json(payload)
            except (ValidationError, ValueError) as e:
                self.events.put(ParamsEvent(gid, error=f"bad reply: {e}", replier=replier))
                return
            self.events.put(ParamsEvent(gid, message=msg, replier=replier))

        def on_done() -> None:
            with self._lock:
                self._in_flight.discard(gid)
            self.events.put(ParamsEvent(gid, done=True))

        try:
            # every queryable must answer (the default target asks only the best match,
            # and consolidation would merge same-key replies): a second source shows up
            self.session.get(params_key(gid), zenoh.handlers.Callback(on_reply, on_done),
                             payload=nonce or None, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE,
                             timeout=self.timeout_s)
        except Exception as err:  # a failed query must not kill the node
            self.events.put(ParamsEvent(gid, error=f"params query failed: {err}"))
            on_done()

    def distrust(self, g: GyroBook) -> None:
        """Drop the model ``g`` learnt from a queryable and its owner epoch (its source is
        gone or contradicted): the gyro's chunks wait for the next answer, a segment in
        progress ends. A ``--params`` model is kept (no queryable gave it)."""
        g.lose_owner()
        if self.fixed is not None or g.config is None:
            return
        g.configure(None, None)
        g.new_segment()
        with self._lock:
            self._configured.discard(g.gyro_id)

    def _failed(self, g: GyroBook, kind: str, reason: str) -> None:
        with self._lock:
            self._retry_at[g.gyro_id] = time.monotonic() + self.retry_s
        g.fault(kind, reason)
        backlog = g.take_backlog()
        if backlog:
            g.fault("no_params", f"{len(backlog)} chunk(s) dropped: no device "
                    "parameters", len(backlog))

    def apply(self, ev: ParamsEvent, g: GyroBook) -> bool:
        """Apply one event to ``g`` (worker thread); True when ``g`` just got its model.

        Replies are collected until the query's end; then they are judged (see the
        module docstring). The caller replays ``g.backlog`` on True.
        """
        if ev.refused is not None:  # counted, and it takes no reply slot
            g.fault("params_unauthenticated", f"{ev.refused} (from {ev.replier})")
            self._refused[g.gyro_id] = ev.refused
            return False
        if not ev.done:
            # bounded: more repliers than this is a conflict anyway; models and errors
            # separately (an error reply is not signed: errors must not crowd out a model)
            replies = self._replies.setdefault(g.gyro_id, [])
            if sum((r.message is None) == (ev.message is None) for r in replies) < 16:
                replies.append(ev)
            return False
        replies = self._replies.pop(g.gyro_id, [])
        refused = self._refused.pop(g.gyro_id, None)
        messages = [r for r in replies if r.message is not None]
        errors = [r.error for r in replies if r.error is not None]
        if refused is not None:
            errors.append(refused)
        key = params_key(g.gyro_id)
        if not messages:
            if g.config is None:
                reason = errors[0] if errors else (f"no reply from {key} within "
                                                   f"{self.timeout_s:g} s")
                self._failed(g, "params_unavailable", reason)
            return False
        distinct = {m.message.model_dump_json(exclude={"node"}) for m in messages
                    if m.message is not None}
        if len(distinct) > 1:
            repliers = sorted({str(m.replier) for m in messages})
            self._failed(g, "params_conflict", f"{len(messages)} different replies on {key} "
                         f"(from {', '.join(repliers)}): all refused")
            self.distrust(g)  # the model held may be one of them: refused as well
            return False
        msg = messages[0].message
        assert msg is not None
        try:
            config = self.config(msg.params, msg.pilot, msg.drive_mode == "pll-agc",
                                 msg.thermal_variance_rad2, msg.c2_tolerance_rel)
        except (ValidationError, ValueError) as err:
            self._failed(g, "params_unavailable", f"parameters from {key} unusable: {err}")
            return False
        first = g.config is None
        g.configure(config, msg.stream_epoch)
        with self._lock:
            self._configured.add(g.gyro_id)
        log.info("gyro %s: device parameters from %s (replier %s, stream epoch %s)",
                 g.gyro_id, key, messages[0].replier,
                 "none" if msg.stream_epoch is None else f"{msg.stream_epoch:#x}")
        return first
