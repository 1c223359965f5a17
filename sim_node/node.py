"""The ``gyro-sim`` node: step the simulations, encode, publish over Zenoh.

One process serves one or more gyros. For each gyro ``<id>``:

==========================  ======================================================
key                         what
==========================  ======================================================
``gyro/<id>/signals``       binary signal chunks (:mod:`gyro_ident.protocol.wire`), reliable;
                            congestion control DROP in real time (a sensor's samples do
                            not wait for a consumer: a subscriber that stops reading
                            loses chunks on its own link, and nobody else is slowed),
                            BLOCK as fast as possible (never dropped, the consumers set
                            the pace)
``gyro/<id>/truth``         JSON :class:`~gyro_ident.protocol.messages.TruthMessage`, one per chunk
``gyro/<id>/params``        queryable: JSON :class:`~gyro_ident.protocol.messages.ParamsMessage`,
                            signed for a query carrying a nonce when the gyro has a key
                            (:func:`gyro_ident.protocol.auth.sign_params_reply`)
``gyro/<id>/alive``         liveliness token, held while the node runs
``gyro/sim/<node>/alive``   liveliness token of the node itself
``gyro/sim/<node>/status``  JSON :class:`~gyro_ident.protocol.messages.SimStatus`, about every
                            ``status_period_s`` and once at the end
==========================  ======================================================

Every chunk carries the node's random ``stream_epoch`` (wire v2), also announced in the
params reply, so that a restarted simulator is a new stream to the estimators. The loop
is deliberately thin: everything numerical lives in
:class:`gyro_ident.sim.simulation.GyroSimulation`; everything here is transport and pacing.
A stop request (SIGINT/SIGTERM sets ``stop``) is honoured between chunks, so the chunk in
progress is always published completely before the token is undeclared and the session
closed (a close is waited for :data:`~gyro_ident.nodes.session.CLOSE_TIMEOUT_S` at most).
A run that finishes keeps its session (and tokens) open ``linger_s`` more, so that chunks
still queued for a slow consumer arrive: Zenoh's close drains its queues only briefly. A
stop request ends the linger.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from operator import methodcaller
from typing import Any, Protocol

import numpy as np
import zenoh

from gyro_ident.errors import ConvergenceError
from gyro_ident.nodes.session import close_session
from gyro_ident.protocol.auth import params_reply_attachment
from gyro_ident.protocol.keys import (
    alive_key,
    node_alive_key,
    params_key,
    signals_key,
    sim_status_key,
    truth_key,
)
from gyro_ident.protocol.messages import ParamsMessage, SimStatus, TruthMessage, to_json_bytes
from gyro_ident.protocol.wire import NonFiniteSamplesError, encode_signals
from gyro_ident.sim.device_errors import quadrature_rate
from gyro_ident.sim.simulation import configs_of, warm_up

__all__ = ["NodeSettings", "SimNode"]

log = logging.getLogger(__name__)

_SIGNALS_ENCODING = zenoh.Encoding("application/octet-stream;gyro-signals-v2")


def _matching(publisher: zenoh.Publisher) -> bool:
    """Whether a subscriber matches ``publisher``.

    zenoh-python 1.10 returns a ``MatchingStatus`` object (always truthy) although its
    stub says ``bool``: read its ``matching`` attribute.
    """
    status: Any = publisher.matching_status
    return bool(getattr(status, "matching", status))


def _drive_frequency(chunk: Any, default: float) -> float:
    """The chunk's mean drive frequency ratio (PLL), else the nominal ``p``."""
    value = getattr(chunk, "drive_frequency", None)
    return default if value is None else float(value)


def _quadrature(message: ParamsMessage) -> tuple[float, float | None] | None:
    """(ωq, Ωq in rad/s or None) of the device (E8), None without quadrature."""
    prm = message.params
    if prm.kq == 0.0 or prm.j4 == 1.0:
        return None
    wq = quadrature_rate(prm)
    return wq, None if prm.omega1_rad_s is None else wq * prm.omega1_rad_s


def truth_message(gyro_id: str, chunk: Any, q: tuple[float, float | None] | None
                  ) -> TruthMessage:
    """The :class:`TruthMessage` of ``chunk``, device-error truth included (E1)-(E9)."""
    def mean(name: str) -> float | None:
        arr = getattr(chunk, name, None)
        return None if arr is None else float(np.mean(arr))

    wz = np.asarray(chunk.omega_z_true, dtype=np.float64)
    s2 = np.asarray(chunk.sigma2_true, dtype=np.float64)
    wz_rad = (None if chunk.omega_z_true_rad_s is None
              else np.asarray(chunk.omega_z_true_rad_s, dtype=np.float64))
    c2 = mean("c2_true")
    effort = getattr(chunk, "drive_effort", None)
    freq = getattr(chunk, "drive_frequency", None)
    return TruthMessage(
        gyro_id=gyro_id, seq=int(chunk.seq), t=float(chunk.t0), time_unit=chunk.time_unit,
        dt=float(chunk.dt), count=int(wz.shape[0]),
        omega_z=float(wz[0]), omega_z_mean=float(wz.mean()),
        omega_z_rad_s=None if wz_rad is None else float(wz_rad[0]),
        omega_z_mean_rad_s=None if wz_rad is None else float(wz_rad.mean()),
        sigma2=float(s2[0]), sigma2_mean=float(s2.mean()),
        drive_frequency=None if freq is None else float(freq),
        drive_effort=None if effort is None else float(effort),
        c1=mean("c1_true"), c2=c2,
        q_factor=None if not c2 else float(np.mean(1.0 + s2)) / c2,
        drive_detuning=mean("drive_detuning_true"), temperature_k=mean("temperature_k"),
        quadrature=None if q is None else q[0], quadrature_rad_s=None if q is None else q[1],
    )


class _Simulation(Protocol):
    def next_chunk(self, n: int) -> Any: ...


@dataclass(frozen=True)
class NodeSettings:
    """How the node publishes (everything already validated).

    Attributes
    ----------
    node
        Node name (the ``<node>`` of the status key).
    chunk
        Samples per signal chunk.
    total_samples
        Samples per gyro to publish, or None to run until stopped.
    realtime
        Pace publication at real time (needs ``dt_s``); else as fast as possible.
    dt_s
        Sample interval in seconds (None when ω1 is unknown).
    dtype
        Wire sample type.
    p, omega1_rad_s
        Drive frequency ratio and ω1 (written into every header).
    wait_subscriber_s
        Wait up to this long for a subscriber of every signals key before publishing.
    status_period_s
        Wall-clock period of status messages.
    linger_s
        After the last chunk of a finished run, keep the session open this long.
    threads
        Worker threads stepping the gyros of one chunk in parallel (the compiled
        kernels release the GIL); publication stays in gyro order.
    keys
        Per gyro id, the key its chunks are signed with (wire v3,
        :mod:`gyro_ident.protocol.auth`); a gyro without one publishes unsigned (v2).
    """

    node: str
    chunk: int
    total_samples: int | None
    realtime: bool
    dt_s: float | None
    dtype: str
    p: float
    omega1_rad_s: float | None
    wait_subscriber_s: float = 0.0
    status_period_s: float = 1.0
    linger_s: float = 1.0
    threads: int = 1
    keys: Mapping[str, bytes] = field(default_factory=dict)


def encode_chunk(gyro_id: str, chunk: Any, settings: NodeSettings, stream_epoch: int
                 ) -> tuple[bytes, bytes | None]:
    """The wire payload and attachment of one simulated chunk (signed with the gyro's key
    when ``settings.keys`` holds one), stamped with the time of now.

    Raises
    ------
    ConvergenceError
        When a sample is not finite in the wire dtype (the integration diverged), naming
        the gyro and the chunk's start time.
    """
    try:
        return encode_signals(
            gyro_id=gyro_id, seq=int(chunk.seq), t0=float(chunk.t0), dt=float(chunk.dt),
            time_unit=chunk.time_unit, drive=chunk.drive, sense=chunk.sense,
            p=_drive_frequency(chunk, settings.p), omega1_rad_s=settings.omega1_rad_s,
            dtype=settings.dtype,  # type: ignore[arg-type]
            publish_time_unix_s=time.time(), stream_epoch=stream_epoch,
            drive_effort=getattr(chunk, "drive_effort", None),
            key=settings.keys.get(gyro_id))
    except NonFiniteSamplesError:
        raise ConvergenceError(
            f"gyro {gyro_id}: the simulation diverged (non-finite samples in the chunk "
            f"from t = {float(chunk.t0):g} {chunk.time_unit}): the device, its drive or the "
            "rate is outside what the equations of motion integrate stably") from None


class SimNode:
    """Publishes the chunks of several :class:`GyroSimulation` objects on one session."""

    def __init__(
        self,
        session: zenoh.Session,
        settings: NodeSettings,
        simulations: Mapping[str, _Simulation],
        params_messages: Mapping[str, ParamsMessage],
    ) -> None:
        self.session = session
        self.settings = settings
        self.simulations = dict(simulations)
        #: Stream epoch of this run (wire v2): a restarted node is a new stream.
        self.stream_epoch = secrets.randbits(64) or 1
        self.params_json = {
            g: to_json_bytes(m.model_copy(update={"stream_epoch": self.stream_epoch}))
            for g, m in params_messages.items()}
        self.quadrature = {g: _quadrature(m) for g, m in params_messages.items()}
        self.chunks_published = 0
        self.samples_per_gyro = 0
        self.last_seq: int | None = None
        self.t_sim = 0.0
        self.time_unit = "s" if settings.omega1_rad_s is not None else "tau"
        self._declared: list[Any] = []
        self._start = time.monotonic()

    # ------------------------------------------------------------------ declarations
    def _declare(self) -> None:
        s = self.session
        block = (zenoh.CongestionControl.DROP if self.settings.realtime
                 else zenoh.CongestionControl.BLOCK)
        reliable = zenoh.Reliability.RELIABLE
        self.signal_pubs = {
            g: s.declare_publisher(signals_key(g), encoding=_SIGNALS_ENCODING,
                                   congestion_control=block, reliability=reliable)
            for g in self.simulations
        }
        self.truth_pubs = {
            g: s.declare_publisher(truth_key(g), encoding=zenoh.Encoding.APPLICATION_JSON,
                                   congestion_control=block, reliability=reliable)
            for g in self.simulations
        }
        self.status_pub = s.declare_publisher(
            sim_status_key(self.settings.node), encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=block, reliability=reliable,
        )
        queryables = [
            s.declare_queryable(params_key(g), self._params_handler(g))
            for g in self.simulations
        ]
        tokens = [s.liveliness().declare_token(node_alive_key("sim", self.settings.node))]
        tokens += [s.liveliness().declare_token(alive_key(g)) for g in self.simulations]
        # undeclared in reverse: tokens first (the gyro is gone), then the rest
        self._declared = [*self.signal_pubs.values(), *self.truth_pubs.values(),
                          self.status_pub, *queryables, *tokens]

    def _params_handler(self, gyro_id: str) -> Any:
        payload = self.params_json[gyro_id]
        key = params_key(gyro_id)
        secret = self.settings.keys.get(gyro_id)

        def reply(query: zenoh.Query) -> None:
            asked = None if query.payload is None else query.payload.to_bytes()
            try:
                query.reply(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON,
                            attachment=params_reply_attachment(secret, gyro_id, asked,
                                                               payload))
            except Exception as err:  # a reply to a vanished querier must not kill us
                log.warning("params reply for %s failed: %s", gyro_id, err)

        return reply

    def _undeclare(self) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        self._declared = []

    # ------------------------------------------------------------------ publishing
    def _wait_for_subscribers(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.settings.wait_subscriber_s
        while not stop.is_set() and time.monotonic() < deadline:
            if all(_matching(p) for p in self.signal_pubs.values()):
                return
            stop.wait(0.01)
        if not stop.is_set():
            log.warning("no subscriber on every signals key after %.1f s; publishing anyway",
                        self.settings.wait_subscriber_s)

    def _publish_chunk(self, gyro_id: str, chunk: Any) -> None:
        payload, attachment = encode_chunk(gyro_id, chunk, self.settings, self.stream_epoch)
        self.signal_pubs[gyro_id].put(payload, attachment=attachment)
        truth = truth_message(gyro_id, chunk, self.quadrature[gyro_id])
        count = truth.count
        self.truth_pubs[gyro_id].put(to_json_bytes(truth))
        self.last_seq = int(chunk.seq)
        self.time_unit = chunk.time_unit
        self.t_sim = float(chunk.t0) + float(chunk.dt) * count

    def _status(self, state: str) -> SimStatus:
        wall = time.monotonic() - self._start
        t_sim_s = self.samples_per_gyro * self.settings.dt_s if self.settings.dt_s else None
        lag = None
        if self.settings.realtime and t_sim_s is not None:
            lag = max(0.0, wall - t_sim_s)
        return SimStatus(
            node=self.settings.node, state=state,  # type: ignore[arg-type]
            gyro_ids=list(self.simulations),
            chunks_published=self.chunks_published,
            samples_published=self.samples_per_gyro * len(self.simulations),
            last_seq=self.last_seq, t_sim=self.t_sim,
            time_unit=self.time_unit,  # type: ignore[arg-type]
            wall_elapsed_s=wall, realtime=self.settings.realtime,
            realtime_factor=None if t_sim_s is None or wall <= 0 else t_sim_s / wall,
            lag_s=lag,
        )

    def _put_status(self, state: str) -> None:
        self.status_pub.put(to_json_bytes(self._status(state)))

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event) -> str:
        """Publish until ``total_samples`` are out or ``stop`` is set.

        Returns the final state, ``"finished"`` or ``"stopped"``. Declarations are
        undeclared and the session closed on every exit path.
        """
        st = self.settings
        pool = (ThreadPoolExecutor(min(st.threads, len(self.simulations)))
                if st.threads > 1 and len(self.simulations) > 1 else None)
        try:
            configs = configs_of(self.simulations.values())
            log.info("simulation kernels ready in %.2f s", warm_up(configs))
            self._declare()
            if st.wait_subscriber_s > 0:
                self._wait_for_subscribers(stop)
            self._start = time.monotonic()
            next_status = self._start
            while not stop.is_set():
                remaining = (None if st.total_samples is None
                             else st.total_samples - self.samples_per_gyro)
                if remaining is not None and remaining <= 0:
                    break
                n = st.chunk if remaining is None else min(st.chunk, remaining)
                if pool is None:
                    chunks = [sim.next_chunk(n) for sim in self.simulations.values()]
                else:
                    chunks = list(pool.map(methodcaller("next_chunk", n),
                                           self.simulations.values()))
                for gyro_id, chunk in zip(self.simulations, chunks, strict=True):
                    self._publish_chunk(gyro_id, chunk)
                    self.chunks_published += 1
                self.samples_per_gyro += n
                now = time.monotonic()
                if self.chunks_published == len(self.simulations) and st.dt_s is not None:
                    # anchor the schedule after the first chunk (JIT compilation, start-up)
                    self._start = now - n * st.dt_s
                    next_status = now
                if now >= next_status:
                    self._put_status("running")
                    next_status = now + st.status_period_s
                if st.realtime and st.dt_s is not None:
                    due = self._start + self.samples_per_gyro * st.dt_s
                    if due > now:
                        stop.wait(due - now)
            state = "stopped" if stop.is_set() else "finished"
            self._put_status(state)
            log.info("%s after %d chunks", state, self.chunks_published)
            if state == "finished":
                stop.wait(st.linger_s)  # what is still queued for a slow consumer
            return state
        finally:
            if pool is not None:
                pool.shutdown()
            close_session(self.session, before=self._undeclare)

