"""Replay chunk source of ``bench/fleet_load.py --source replay``: cheap real-time load.

One process serves the gyros given by ``--gyro-id``. It simulates one settled SET5 signal
once (:func:`gyro_ident.sim.simulation.simulate`, 30,000 drive periods of settling, then
``--block-chunks`` chunks), shared by all its gyros, and then publishes, for each gyro,
real-time paced chunks of that block, looped: chunk ``seq`` carries the block's chunk
``seq mod K``, ``t0 = seq·chunk·dt``. The block is a whole number of drive periods (20
samples each, p = 1), so looping keeps the phase continuous; the seam is checked at
start-up (the sample after the block against the block's first one) and the source
refuses to start when it is not continuous.

What goes on the wire is what ``gyro-sim`` sends (:mod:`sim_node.node`): the same keys
(:mod:`gyro_ident.protocol.keys`), the same publisher settings (reliable, congestion
control DROP, the signals encoding), wire version 2 float32 chunks of
:func:`gyro_ident.protocol.wire.encode_signals` with a random ``stream_epoch`` per process,
``time_unit="s"``, ω1, the drive effort, and the publish-time attachment taken at the put.
Each payload is the gyro's header, patched in place (``seq`` at byte 16, ``t0`` at 24:
the wire format's fixed offsets), joined with the block chunk's pre-encoded samples; at
start-up two patched payloads are compared byte for byte with :func:`encode_signals`.
Each gyro holds its liveliness token (``alive_key``) while the process runs; nothing else
is declared (no truth, no params queryable, no status: the bench's estimators run with
``--params SET5``).

The gyros' chunk times are staggered over the chunk period: gyro j of this source,
source ``--source-index`` k of ``--sources`` S, publishes at a phase (k + j·S)/(n·S) of
the period (n gyros here), so that the sources' puts interleave instead of bursting
(``--no-stagger``: every gyro at the period's start, gyro-sim's burst). A
source that falls behind (a starved core) publishes its late chunks at once, as
``gyro-sim`` does. SIGINT/SIGTERM stop it between two puts: the tokens are undeclared,
then the publishers, and the session closed. On exit it prints one JSON line (chunks
published, late puts, the largest lag).

Usage (the bench starts it)::

    python bench/chunk_source.py --gyro-id L000 --gyro-id L002 --mode client \\
        --connect tcp/127.0.0.1:17530
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import secrets
import struct
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from gyro_ident.nodes.runtime import configure_logging, stop_on_signals
from gyro_ident.nodes.session import add_zenoh_args, open_session
from gyro_ident.protocol.keys import alive_key, signals_key
from gyro_ident.protocol.wire import encode_signals

log = logging.getLogger("chunk_source")

SPP = 20  # samples per drive period (p = 1: 20 kS/s at ω1 = 2π·1 kHz)
SETTLE_PERIODS = 30_000  # ≈ 47 relaxation times 2/c of SET5
#: ``seq`` (u64) and ``t0`` (f64) at byte 16 of every header (gyro_ident.protocol.wire).
SEQ_T0 = struct.Struct("<Qd")
SEQ_OFFSET = 16
HEADER_LEN = struct.Struct("<H")  # header_len at byte 6
#: The publish-time attachment (gyro_ident.protocol.wire): magic, Unix time.
ATTACHMENT = struct.Struct("<4sd")
ATTACHMENT_MAGIC = b"GYTA"
SIGNALS_ENCODING = zenoh.Encoding("application/octet-stream;gyro-signals-v2")


@dataclass(frozen=True)
class Block:
    """The settled signal, cut in chunks: what every gyro of the source replays."""

    drive: np.ndarray  #: float32, ``chunks·chunk`` samples
    sense: np.ndarray
    chunk: int  #: samples per chunk
    dt: float  #: s
    omega1: float  #: rad/s
    p: float  #: drive frequency ratio on the wire
    drive_effort: float | None
    bodies: tuple[bytes, ...]  #: per block chunk: its drive block then its sense block

    @property
    def chunks(self) -> int:
        return len(self.bodies)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gyro-id", action="append", required=True, metavar="ID")
    ap.add_argument("--node-name", default="load-source", help="name in the log only")
    ap.add_argument("--omega1", type=float, default=2 * math.pi * 1000.0, metavar="RAD_S")
    ap.add_argument("--chunk", type=int, default=1000, help="samples per chunk")
    ap.add_argument("--block-chunks", type=int, default=200, metavar="K",
                    help="chunks of the looped block (default 200: 10 s at 20 kS/s)")
    ap.add_argument("--engine", choices=("full", "msm"), default="full")
    ap.add_argument("--source-index", type=int, default=0, metavar="K")
    ap.add_argument("--sources", type=int, default=1, metavar="S")
    ap.add_argument("--slots", type=int, default=0, metavar="N",
                    help="put times per chunk period the gyros are spread over (default 0: "
                    "one per gyro; 1: all of them at once, gyro-sim's burst)")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    add_zenoh_args(ap)
    args = ap.parse_args(argv)
    if args.chunk % SPP or args.chunk <= 0 or args.block_chunks <= 0:
        ap.error(f"--chunk must be a positive multiple of {SPP} and --block-chunks > 0")
    if args.slots < 0 or not 0 <= args.source_index < args.sources:
        ap.error("--slots must be >= 0 and --source-index 0 .. --sources - 1")
    return args


def settled_block(chunk: int, chunks: int, omega1: float, engine: str) -> Block:
    """Simulate SET5 at ω1, settle it, keep ``chunks`` chunks; SystemExit on a bad seam."""
    from gyro_ident.params import preset
    from gyro_ident.sim.simulation import make_config, simulate

    prm = preset("SET5").replace(omega1_rad_s=omega1)
    cfg = make_config(params=prm, engine=engine, seed=0, dtype="float32",
                      samples_per_period=float(SPP))
    settle, n = SETTLE_PERIODS * SPP, chunks * chunk
    c = simulate(cfg, "load-source", settle + n + SPP)  # one period more: the seam
    drive = np.ascontiguousarray(c.drive[settle:settle + n + SPP], dtype="<f4")
    sense = np.ascontiguousarray(c.sense[settle:settle + n + SPP], dtype="<f4")
    for name, x in (("drive", drive), ("sense", sense)):
        seam = float(np.max(np.abs(x[n:] - x[:SPP])))
        step = float(np.max(np.abs(np.diff(x[:4 * SPP]))))  # a sample-to-sample change
        log.info("%s seam %.3g (sample-to-sample step %.3g)", name, seam, step)
        if not seam <= 1e-3 * step:
            raise SystemExit(f"chunk_source: the {name} block does not loop continuously "
                             f"(seam {seam:.3g}, step {step:.3g})")
    drive, sense = drive[:n], sense[:n]
    bodies = tuple(drive[k * chunk:(k + 1) * chunk].tobytes()
                   + sense[k * chunk:(k + 1) * chunk].tobytes() for k in range(chunks))
    p = prm.p if c.drive_frequency is None else float(c.drive_frequency)
    return Block(drive, sense, chunk, float(c.dt), omega1, p, c.drive_effort, bodies)


def encode(block: Block, gyro_id: str, seq: int, epoch: int) -> bytes:
    """The chunk ``seq`` of ``gyro_id`` by :func:`encode_signals` (the reference)."""
    k = (seq % block.chunks) * block.chunk
    payload, _ = encode_signals(
        gyro_id=gyro_id, seq=seq, t0=seq * block.chunk * block.dt, dt=block.dt,
        time_unit="s", drive=block.drive[k:k + block.chunk],
        sense=block.sense[k:k + block.chunk], p=block.p,
        omega1_rad_s=block.omega1, dtype="float32",
        stream_epoch=epoch, drive_effort=block.drive_effort)
    return payload


def header(block: Block, gyro_id: str, epoch: int) -> bytearray:
    """The header of ``gyro_id``'s chunks (seq and t0 patched per put), checked: two
    patched payloads equal :func:`encode_signals`'s byte for byte."""
    ref = encode(block, gyro_id, 0, epoch)
    (header_len,) = HEADER_LEN.unpack_from(ref, 6)
    head = bytearray(ref[:header_len])
    for seq in (1, block.chunks + 2):
        patched = patch(head, block, seq)
        if patched != encode(block, gyro_id, seq, epoch):
            raise SystemExit("chunk_source: patched payload differs from encode_signals")
    return head


def patch(head: bytearray, block: Block, seq: int) -> bytes:
    """The payload of chunk ``seq``: ``head`` patched with seq and t0, then the samples."""
    SEQ_T0.pack_into(head, SEQ_OFFSET, seq, seq * block.chunk * block.dt)
    return b"".join((head, block.bodies[seq % block.chunks]))


class ChunkSource:
    """The gyros' headers; on a session, their publishers and tokens, and the pacing."""

    def __init__(self, block: Block, gyro_ids: list[str], phases: list[float]) -> None:
        self.block = block
        self.gyro_ids = gyro_ids
        self.epoch = secrets.randbits(64) or 1  #: wire v2 stream epoch, as gyro-sim's
        self.heads = [header(block, g, self.epoch) for g in gyro_ids]
        self.phases = phases
        self.session: zenoh.Session | None = None
        self.pubs: list[zenoh.Publisher] = []
        self.tokens: list[zenoh.LivelinessToken] = []
        self.puts = self.late = 0
        self.max_lag_s = 0.0

    def declare(self, session: zenoh.Session) -> None:
        """The signals publishers (as gyro-sim's in real time) and liveliness tokens."""
        self.session = session
        self.pubs = [session.declare_publisher(
            signals_key(g), encoding=SIGNALS_ENCODING,
            congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE) for g in self.gyro_ids]
        self.tokens = [session.liveliness().declare_token(alive_key(g))
                       for g in self.gyro_ids]

    def run(self, stop: threading.Event) -> None:
        """Publish every gyro's chunks at real time until ``stop`` is set."""
        n, period = len(self.pubs), self.block.chunk * self.block.dt
        heads, pubs, phases, block = self.heads, self.pubs, self.phases, self.block
        pack, now, clock = ATTACHMENT.pack, time.monotonic, time.time
        start = now()
        m = 0
        while not stop.is_set():
            seq, j = divmod(m, n)
            delay = start + (seq + 1 + phases[j]) * period - now()
            if delay > 0.0:
                if stop.wait(delay):
                    break
            else:
                self.late += delay < -period  # more than a chunk period behind
                self.max_lag_s = max(self.max_lag_s, -delay)
            payload = patch(heads[j], block, seq)
            pubs[j].put(payload, attachment=pack(ATTACHMENT_MAGIC, clock()))
            m += 1
        self.puts = m

    def close(self) -> None:
        """Undeclare the tokens (the gyros are gone), then the publishers; close."""
        entities: list[zenoh.LivelinessToken | zenoh.Publisher] = [*self.tokens, *self.pubs]
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as err:
                log.warning("undeclare failed: %s", err)
        if self.session is not None:
            self.session.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.verbose)
    n, k, s = len(args.gyro_id), args.source_index, args.sources
    slots = min(n, args.slots or n)
    # gyro j in slot j mod slots; the loop puts them in the order of their phases
    by_phase = sorted(((k + (j % slots) * s) / (slots * s), j, g)
                      for j, g in enumerate(args.gyro_id))
    phases, ids = [ph for ph, _, _ in by_phase], [g for _, _, g in by_phase]
    with stop_on_signals(log, "stopping") as stop:
        t = time.perf_counter()
        block = settled_block(args.chunk, args.block_chunks, args.omega1, args.engine)
        log.info("block of %d chunks ready in %.2f s", block.chunks, time.perf_counter() - t)
        if stop.is_set():
            return 0
        source = ChunkSource(block, ids, phases)
        session = open_session(args)
        try:
            source.declare(session)
            source.run(stop)
        finally:
            source.close()
    out: dict[str, Any] = {"node": args.node_name, "gyros": n, "puts": source.puts,
                           "late_puts": source.late,
                           "max_lag_ms": round(1e3 * source.max_lag_s, 1)}
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
