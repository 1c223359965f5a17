#!/usr/bin/env python3
"""Regenerate the replay-test recordings in ``tests/data/recordings/`` deterministically.

    python tests/data/make_recordings.py            # (re)write every recording
    python tests/data/make_recordings.py --check    # regenerate in memory, compare bytes
    python tests/data/make_recordings.py --only set5_faults

How the files are made
----------------------
Not by recording a live ``gyro-sim`` through Zenoh: a live recording carries wall-clock
receive times, Zenoh source timestamps and publish-time attachments, so it is never the
same twice. Instead the script runs the simulator's own in-process
:class:`gyro_ident.sim.simulation.GyroSimulation` (``full`` engine: the equations of motion
(10)-(11)), encodes every chunk with :func:`gyro_ident.protocol.wire.encode_signals` exactly as the
``gyro-sim`` node does, builds the ``gyro/<id>/truth`` :class:`~gyro_ident.protocol.messages.
TruthMessage` of each chunk the same way, and writes them with the project's recording
writer (:class:`gyro_ident.offline.recording.RecordingWriter`, zstd chunks) in the layout that
``gyro-ident record`` produces and ``gyro-ident replay`` republishes. A ``params
gyro/<id>/params`` metadata record holds the :class:`~gyro_ident.protocol.messages.ParamsMessage`
the replay serves on the queryable, as the simulator would.

Timestamps are synthetic and deterministic: chunk i of a recording has
``log_time = publish_time = 2026-01-01T00:00:00Z + i × 5 ms`` (a nominal 100 kHz sample
clock, 500 samples per chunk), its truth message 1 µs later; the signal attachment is the
publish-time attachment of the wire format carrying that same synthetic time; there is no
Zenoh source timestamp. With the same seeds, library versions and CPU the output is
bit-for-bit identical (``--check`` verifies it); the numba kernels may contract
multiply-adds differently on another CPU, which changes the last bits of the samples but
none of the expected values (their tolerances are far wider).

Every recording starts the ``full`` engine ON the slow-flow steady state of its device
(the fixed point of (59) polished by Newton, reconstructed with exact derivatives by
(55)-(56), as ``bench/accuracy.py`` does), so no long settling is recorded. SET5,
20 samples per drive period (Δτ = 2π/20), float32 on the wire, 500 samples per chunk:
one 50-period demodulation window is exactly 1000 samples = 2 chunks.

The expected values beside each file (``<name>.expected.json``) are written by this
script from the simulator's truth and from theory (see ``tests/data/README.md``), never
from the estimator.
"""

from __future__ import annotations

import argparse
import cmath
import hashlib
import io
import itertools
import json
import math
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from gyro_ident.model.identification import omega_z_87  # noqa: E402
from gyro_ident.model.slow_flow import integrate_slow_flow, reconstruct  # noqa: E402
from gyro_ident.offline.recording import RawSample, RecordingWriter, params_metadata  # noqa: E402
from gyro_ident.params import GyroParams, preset  # noqa: E402
from gyro_ident.protocol.keys import params_key, signals_key, truth_key  # noqa: E402
from gyro_ident.protocol.messages import ParamsMessage, TruthMessage, to_json_bytes  # noqa: E402
from gyro_ident.protocol.wire import encode_signals  # noqa: E402
from gyro_ident.sim.engine_full import FullState  # noqa: E402
from gyro_ident.sim.noise import NoiseConfig  # noqa: E402
from gyro_ident.sim.simulation import GyroSimulation, SimConfig, SimState  # noqa: E402
from gyro_ident.testing.signals import steady_amplitudes  # noqa: E402

OUT_DIR = Path(__file__).resolve().parent / "recordings"
GYRO = "g1"
SPP = 20.0  # samples per drive period
CHUNK = 500  # samples per chunk
WINDOW_PERIODS = 50.0  # the estimator's default demodulation window
DTAU = 2.0 * math.pi / SPP  # SET5: p = 1
WINDOW = round(WINDOW_PERIODS * SPP)  # 1000 samples per block
BASE_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
CHUNK_NS = 5_000_000  # 500 samples at a nominal 100 kHz
SIGNALS_ENCODING = "application/octet-stream;gyro-signals-v1"  # as gyro-sim publishes
JSON_ENCODING = "application/json"
W0, W1 = 0.0008, 0.0004  # SET5's ωz and the value after the step
TAU_STEP = 3000.0
SIGMA_NOISE = 2e-5  # white pick-off noise, std per sample (rad), both channels
SIGMA2_DETUNED = 5e-4  # 5x the estimator's default warning tolerance sigma2_tol = 1e-4
SEED_NOISY = 20261214


@dataclass
class Spec:
    """One recording: device, profile, noise, length, and its faults."""

    name: str
    description: str
    params: GyroParams  # the simulated device
    served: GyroParams  # the device model served on gyro/<id>/params
    n_chunks: int
    profile: str | None = None
    noise_std: float = 0.0
    seed: int = 0
    faults: dict[int, str] = field(default_factory=dict)  # seq -> fault
    expected: Callable[[Spec, list[Any]], dict[str, Any]] | None = None


def settled_sim(spec: Spec) -> GyroSimulation:
    """The full engine started on the slow-flow steady state of ``spec.params``."""
    prm = spec.params
    fs = 1.0 / DTAU  # sample rate in 1/τ; white_noise std = ρ √(fs/2)
    density = spec.noise_std / math.sqrt(fs / 2.0)
    noise = NoiseConfig(drive_noise_density=density, sense_noise_density=density)
    cfg = SimConfig(params=prm, engine="full", samples_per_period=SPP, omega_z=spec.profile,
                    noise=noise, seed=spec.seed, dtype="float32")
    sim = GyroSimulation(cfg, GYRO)
    a1c, a2c = steady_amplitudes(prm)
    phi, dphi, _, th, dth, _ = reconstruct(np.zeros(1), np.array([a1c]), np.array([a2c]),
                                           prm, derivatives=True)
    s = sim.state
    sim.state = SimState(s.seq, s.k, FullState(0, np.array([phi[0], dphi[0], th[0], dth[0]])),
                         s.noise, s.rng_states)
    return sim


def params_message(spec: Spec, sim: GyroSimulation) -> ParamsMessage:
    cfg = sim.config
    return ParamsMessage(
        gyro_id=GYRO, params=spec.served, p=spec.served.p, omega1_rad_s=None, engine="full",
        time_unit="tau", dt=cfg.dt, samples_per_period=SPP, chunk=CHUNK, dtype="float32",
        seed=spec.seed, omega_z_profile=spec.profile or f"const:{spec.params.omega_z}",
        noise={k: v for k, v in cfg.noise.model_dump().items() if v},
        realtime=False, node="make_recordings")


def corrupt(payload: bytes, fault: str) -> bytes:
    """The payload of a faulty chunk (``truncated``, ``bad_magic`` or ``nan``)."""
    header_len = struct.unpack_from("<H", payload, 6)[0]
    if fault == "truncated":  # cut inside the sense block
        return payload[: header_len + 3 * CHUNK * 4 // 2]
    if fault == "bad_magic":
        return b"XXXX" + payload[4:]
    if fault == "nan":  # drive sample 100 -> float32 quiet NaN
        pos = header_len + 100 * 4
        return payload[:pos] + struct.pack("<f", math.nan) + payload[pos + 4:]
    raise ValueError(fault)


def build(spec: Spec) -> tuple[bytes, dict[str, Any]]:
    """(MCAP bytes, expected-values document) of one recording."""
    sim = settled_sim(spec)
    buf = io.BytesIO()
    writer = RecordingWriter(buf, compression="zstd")
    writer.start({
        "software": "gyro-ident",
        "generator": "tests/data/make_recordings.py",
        "recording": spec.name,
        "description": spec.description,
        "key_expr": "gyro/**",
        "timestamps": "synthetic: log_time = 2026-01-01T00:00:00Z + chunk index x 5 ms; "
                      "truth +1 us; no Zenoh source timestamps",
        "seed": str(spec.seed),
    })
    pm = params_message(spec, sim)
    writer.add_metadata(f"params {params_key(GYRO)}",
                        params_metadata(params_key(GYRO), JSON_ENCODING, to_json_bytes(pm)))
    truths: list[TruthMessage] = []
    for i in range(spec.n_chunks):
        ch = sim.next_chunk(CHUNK)
        t_ns = BASE_NS + i * CHUNK_NS
        payload, att = encode_signals(
            gyro_id=GYRO, seq=ch.seq, t0=ch.t0, dt=ch.dt, time_unit="tau", drive=ch.drive,
            sense=ch.sense, p=spec.params.p, dtype="float32", publish_time_unix_s=t_ns / 1e9,
            version=1)  # the committed recordings are wire version 1 (still read)
        fault = spec.faults.get(ch.seq)
        sig = RawSample(key=signals_key(GYRO), payload=payload, encoding=SIGNALS_ENCODING,
                        attachment=att, congestion_block=True)
        if fault in ("truncated", "bad_magic", "nan"):
            sig = RawSample(key=sig.key, payload=corrupt(payload, fault),
                            encoding=sig.encoding, attachment=att, congestion_block=True)
        if fault != "missing":
            writer.write(sig, t_ns)
        if fault == "duplicate":
            writer.write(sig, t_ns + 500)
        wz, s2 = np.asarray(ch.omega_z_true), np.asarray(ch.sigma2_true)
        truth = TruthMessage(
            gyro_id=GYRO, seq=ch.seq, t=ch.t0, time_unit="tau", dt=ch.dt, count=ch.n,
            omega_z=float(wz[0]), omega_z_mean=float(wz.mean()), sigma2=float(s2[0]),
            sigma2_mean=float(s2.mean()))
        truths.append(truth)
        writer.write(RawSample(key=truth_key(GYRO), payload=to_json_bytes(truth),
                               encoding=JSON_ENCODING, congestion_block=True), t_ns + 1000)
    writer.finish()
    data = buf.getvalue()
    assert spec.expected is not None
    doc = {
        "recording": f"{spec.name}.mcap",
        "sha256": hashlib.sha256(data).hexdigest(),
        "gyro_id": GYRO,
        "description": spec.description,
        "generator": {
            "script": "tests/data/make_recordings.py",
            "engine": "full (equations (10)-(11)), started on the slow-flow steady state",
            "device": spec.params.model_dump(),
            "served_params": spec.served.model_dump(),
            "omega_z_profile": spec.profile or f"const:{spec.params.omega_z}",
            "noise_std_per_sample": spec.noise_std,
            "seed": spec.seed,
            "samples_per_period": SPP, "dtau": DTAU, "samples_per_chunk": CHUNK,
            "chunks": spec.n_chunks, "dtype": "float32",
            "window_samples": WINDOW,
        },
        "checks": spec.expected(spec, truths),
    }
    return data, doc


# --------------------------------------------------------------------------- expected

def _truth_summary(truths: list[Any]) -> dict[str, Any]:
    wz = sorted({t.omega_z for t in truths})
    s2 = sorted({t.sigma2 for t in truths})
    return {"omega_z_values": wz, "sigma2_values": s2,
            "derivation": "distinct omega_z and sigma2 of the recorded gyro/g1/truth "
                          "messages (the simulator's own truth stream)"}


def _estimates_count(segment_chunks: list[int]) -> int:
    """Blocks completed: each contiguous segment restarts its window at its first sample."""
    return sum(n * CHUNK // WINDOW for n in segment_chunks)


def _common(truths: list[Any], n_chunks: int) -> dict[str, Any]:
    return {
        "truth": _truth_summary(truths),
        "estimates_published": {
            "value": _estimates_count([n_chunks]),
            "derivation": f"{n_chunks} contiguous chunks x {CHUNK} samples / {WINDOW} "
                          "samples per 50-period block (M = round(2*pi*50/(p*dtau)))"},
        "offline_vs_node": {
            "rel_tol": 1e-9,
            "derivation": "same samples, same pipeline; chunking does not change the result "
                          "(fixed summation order), but the CSV time column is rebuilt by "
                          "gyro-ident estimate as (t[-1]-t[0])/(n-1), which may differ from "
                          "the wire's dt in the last bits: 1e-9 allows for that, nothing "
                          "else"},
    }


def expected_const(spec: Spec, truths: list[Any]) -> dict[str, Any]:
    out = _common(truths, spec.n_chunks)
    out["omega_z"] = [{
        "tau_from": 0.0, "value": W0, "rel_tol": 1e-3,
        "derivation": "truth 0.0008 (truth stream); tolerance 0.1 %: issue 4's SET5 target "
                      "for the method on a noise-free settled signal (the residual is the "
                      "O(eps^2) mismatch between the slow-flow steady state and (10)-(11), "
                      "decaying at rate c/2, and the O(eps^2) terms of (61)/(63))"}]
    out["sigma2_est"] = {"value": 0.0, "abs_tol": 1e-5,
                         "derivation": "truth sigma2 = 0; tolerance 10 % of the warning "
                                       "threshold 1e-4 (O(eps^2) terms of (63): "
                                       "K wz^2/8 = 8e-8, 3/8 alpha2 a2^2 = 6e-6 are "
                                       "modelled; what is left is far smaller)"}
    out["warnings_absent"] = {"codes": ["sigma2_large", "sigma2_bias", "drive_collapsed"],
                              "derivation": "|sigma2| = 0 < 1e-4; (88) differs from the "
                                            "corrected rate by < 0.1 % < bias_tol 1 %; "
                                            "a1 ~ 2.5e-3 >> 1e-7"}
    out["status_faults_zero"] = True
    return out


def _crlb_rel(prm: GyroParams, sigma: float) -> tuple[float, float, float]:
    """(a1, a2, relative CRLB std of one block's ωz) at the steady state of ``prm``."""
    a1c, a2c = steady_amplitudes(prm)
    a1, a2 = abs(a1c), abs(a2c)
    rel = math.sqrt(2.0 * sigma**2 / WINDOW * (1.0 / a1**2 + 1.0 / a2**2))
    return a1, a2, rel


def slow_flow_step_reading(prm: GyroParams, span_tau: float) -> tuple[Any, Any]:
    """(τ after the step, quasi-static ωz reading) of the slow flow (50)-(53) for the step.

    Independent of the estimator: the modulation equations integrated by
    :func:`gyro_ident.model.slow_flow.integrate_slow_flow` from the W0 steady state with
    ωz = W1, read through (87) (σ2 = 0) on their own amplitudes and phases.
    """
    a1c, a2c = steady_amplitudes(prm)
    start = prm.replace(omega_z=W1, a10=abs(a1c), psi10=cmath.phase(a1c), a20=abs(a2c),
                        psi20=cmath.phase(a2c))
    tau = np.arange(0.0, span_tau + 25.0, 25.0)
    sol = integrate_slow_flow(start, tau)
    return tau, omega_z_87(sol.a1, sol.a2, sol.psi1 - sol.psi2, prm.c2, 0.0)


def expected_step(spec: Spec, truths: list[Any]) -> dict[str, Any]:
    out = _common(truths, spec.n_chunks)
    prm = spec.params
    a1_0, a2_0, crlb0 = _crlb_rel(prm, spec.noise_std)
    a1_1, a2_1, crlb1 = _crlb_rel(prm.replace(omega_z=W1), spec.noise_std)
    window_tau = WINDOW * DTAU
    tau, reading = slow_flow_step_reading(prm, spec.n_chunks * CHUNK * DTAU - TAU_STEP)
    eps = 2.5e-3  # settled: the slow-flow reading stays within 0.25 % of W1
    off = np.nonzero(np.abs(reading / W1 - 1.0) > eps)[0]
    t_settle = float(tau[off[-1] + 1])
    settle = t_settle + 2.0 * window_tau  # + one averaging window + one filter update
    crlb_doc = ("Cramer-Rao bound of a sinusoid's amplitude in white noise sigma per sample "
                f"over M = {WINDOW} samples: var(a) >= 2 sigma^2/M; through wz = c2 a2/a1: "
                "std(wz)/wz >= sqrt(2 sigma^2/M (1/a1^2 + 1/a2^2)), a1, a2 at the steady "
                "state (59) of the device (gyro_ident.testing.signals.steady_amplitudes)")
    out["noise"] = {"sigma_per_sample": spec.noise_std,
                    "crlb_rel_before": crlb0, "crlb_rel_after": crlb1,
                    "a_before": [a1_0, a2_0], "a_after": [a1_1, a2_1], "derivation": crlb_doc}
    i_min = int(np.argmin(reading))
    out["omega_z"] = [
        {"tau_from": 2.0 * window_tau, "tau_to": TAU_STEP - 0.5 * window_tau, "value": W0,
         "rel_tol": 5.0 * crlb0 + 1e-3,
         "derivation": "truth 0.0008 before the step; 5 x the per-block CRLB std (the Kalman "
                       "output averages blocks, so its spread is at most a block's) + the "
                       "0.1 % noise-free method error; the first two blocks are left out "
                       "while the filter initialises, and the span ends half a window before "
                       "the step (estimates are stamped at their window's centre: a window "
                       "reaching past the step measures a mixture of both rates)"},
        {"tau_from": TAU_STEP + settle, "value": W1,
         "rel_tol": 5.0 * crlb1 + 1e-3 + eps,
         "derivation": f"truth 0.0004 from tau = {TAU_STEP:g}. The device does not follow "
                       "at once: the slow flow (50)-(53) integrated from the W0 steady state "
                       "with wz = W1 and read through (87) undershoots (to "
                       f"{reading[i_min]:.4g} at {tau[i_min]:g} tau after the step; c1 = c2 "
                       "gives a double root, t e^{-c t/2} terms) and settles within "
                       f"{100 * eps:g} % of W1 after {t_settle:g} tau. Settling time = that + "
                       f"two 50-period windows ({2 * window_tau:.0f} tau: the averaging "
                       "window and one filter update). Tolerance = 5 x CRLB std + 0.1 % "
                       f"method error + the {100 * eps:g} % left of the transient"},
    ]
    out["step"] = {
        "tau_step": TAU_STEP, "settling_tau": settle, "before": W0, "after": W1,
        "undershoot_min": float(reading[i_min]),
        "undershoot_tau_after_step": float(tau[i_min]),
        "undershoot_abs_tol": (5.0 * crlb1 + 1e-3) * W1,
        "derivation": "the minimum of the unfiltered block estimates (omega_z_raw) after the "
                      "step must match the slow-flow reading's minimum within (5 x CRLB std + "
                      "0.1 % method error) of W1. The Kalman output is not held to it: its "
                      "constant-velocity extrapolation and the 3-block jump hold-out "
                      "(gyro_ident/estimator/demodulation/kalman.py) lag and overshoot a "
                      "transient this "
                      "fast by design; only the settled spans above apply to it"}
    out["status_faults_zero"] = True
    return out


def expected_detuned(spec: Spec, truths: list[Any]) -> dict[str, Any]:
    out = _common(truths, spec.n_chunks)
    prm = spec.params
    s2, c2 = prm.sigma2, prm.c2
    a2 = abs(steady_amplitudes(prm)[1])
    # linear sense oscillator forced by the Coriolis term: a2/a1 = wz p / |w^2 - p^2 + i c2 p|
    w2 = (1.0 + s2) ** 2 - 0.75 * prm.alpha2 * a2**2  # softening -α2ϑ³ of (11)
    ratio = c2 / abs(complex(w2 - prm.p**2, c2 * prm.p))
    out["omega_z"] = [{
        "tau_from": 0.0, "value": prm.omega_z, "rel_tol": 1e-3,
        "derivation": "truth 0.0008; the corrected estimate ((61) with the linear Coriolis "
                      "factor, sigma2 from (63)) is unbiased by sigma2; 0.1 % as for SET5"}]
    out["sigma2_est"] = {
        "value": s2, "abs_tol": 1e-5,
        "derivation": f"truth sigma2 = {s2:g} (truth stream); tolerance 2 % of it: the (63) "
                      "estimate of (w^2-1)/2 differs from sigma2 by sigma2^2/2 = 1.3e-7 and "
                      "by the unmodelled O(eps^2) terms"}
    out["omega_z_88_ratio"] = {
        "value": ratio, "abs_tol": 0.005,
        "derivation": "omega_z_88/omega_z = c2 a2/(a1 wz) = c2 p/|w_eff^2 - p^2 + i c2 p| of "
                      "the linear sense oscillator (11) forced by -(1-j4) wz phi' (exact for "
                      "(11) without the cubic term), with w_eff^2 = (1+sigma2)^2 - 3/4 alpha2 "
                      "a2^2 (the softening -alpha2 theta^3 of (11) at the amplitude a2 of the "
                      "steady state (59); it moves the ratio by +0.003); tolerance 0.005, the "
                      "order of the next terms (the a2^2 correction squared relative to the "
                      "detuning, harmonics); a (88) unaffected by the detuning (ratio 1) or "
                      "the correction with the wrong sign (ratio 0.444) would fail"}
    out["warnings_present"] = {
        "codes": ["sigma2_large", "sigma2_bias"], "from_tau": 0.0,
        "derivation": f"|sigma2| = {s2:g} > sigma2_tol 1e-4; (88) is off by "
                      f"{100 * (1 - ratio):.0f} % > bias_tol 1 %: both on every estimate"}
    out["status_faults_zero"] = True
    return out


def expected_faults(spec: Spec, truths: list[Any]) -> dict[str, Any]:
    holes = sorted(s for s, f in spec.faults.items() if f != "duplicate")
    bounds = [-1, *holes, spec.n_chunks]
    segments = [(a + 1, b - 1) for a, b in itertools.pairwise(bounds)]
    seg_len = [b - a + 1 for a, b in segments]
    n_est = _estimates_count(seg_len)
    out = _common(truths, spec.n_chunks)
    out["estimates_published"] = {
        "value": n_est,
        "derivation": f"segments {segments} (every hole restarts the window at the next "
                      f"chunk): sum of floor(len x {CHUNK}/{WINDOW}) = {n_est}"}
    out["omega_z"] = [{"tau_from": 0.0, "value": W0, "rel_tol": 1e-3,
                       "derivation": "truth 0.0008; 0.1 % as for set5_const (noise-free)"}]
    kinds = {"missing": "gap", "duplicate": "duplicate", "truncated": "truncated",
             "bad_magic": "bad_header", "nan": "nonfinite"}
    n_undecodable = sum(1 for f in spec.faults.values() if f in ("truncated", "bad_magic",
                                                                  "nan"))
    n_missing = sum(1 for f in spec.faults.values() if f == "missing")
    faults = {kinds[f]: 0 for f in spec.faults.values()}
    for f in spec.faults.values():
        faults[kinds[f]] += 1
    faults["gap"] = n_missing + n_undecodable
    faults["missing"] = n_missing + n_undecodable
    faults["out_of_order"] = 0
    faults["rate_change"] = 0
    faults["time_jumps"] = 0
    faults["schema_version"] = 0
    faults["length_mismatch"] = 0
    faults["key_mismatch"] = 0
    faults["bad_attachment"] = 0
    faults["dtype"] = 0
    faults["no_params"] = 0
    faults["params_unavailable"] = 0
    out["faults"] = {
        "injected": {str(k): v for k, v in sorted(spec.faults.items())},
        "status_faults": faults,
        "chunks_ok": spec.n_chunks - len(holes),
        "samples_ok": (spec.n_chunks - len(holes)) * CHUNK,
        "last_seq": spec.n_chunks - 1,
        "holes": holes,
        "segments": segments,
        "derivation": "exactly as injected: 1 chunk left out (gap), 1 chunk written twice "
                      "(duplicate), 1 payload cut inside its sense block (truncated), 1 with "
                      "magic XXXX (bad_header), 1 with a NaN drive sample (nonfinite). The "
                      "node cannot decode the last three, so each also leaves a hole in seq "
                      "that the pipeline counts as a gap of one missing chunk "
                      f"(gyro_ident/nodes/estimator.py docstring): gap = missing = "
                      f"{n_missing} + {n_undecodable}. The duplicate is not a hole. "
                      "chunks_ok = chunks decoded and accepted (duplicate excluded)",
    }
    return out


def specs() -> list[Spec]:
    set5 = preset("SET5")
    detuned = set5.replace(sigma2=SIGMA2_DETUNED)
    return [
        Spec("set5_const", "SET5 noise-free, constant wz = 0.0008, started on the steady "
             "state", set5, set5, n_chunks=40, expected=expected_const),
        Spec("set5_step_noisy", f"SET5, white pick-off noise (std {SIGMA_NOISE:g} per sample "
             f"on both channels), wz step 0.0008 -> 0.0004 at tau = {TAU_STEP:g}", set5, set5,
             n_chunks=168, profile=f"steps:0={W0},{TAU_STEP:g}={W1}", noise_std=SIGMA_NOISE,
             seed=SEED_NOISY, expected=expected_step),
        Spec("set5_sigma2_detuned", f"SET5 with sigma2 = {SIGMA2_DETUNED:g} (the device); the "
             "served device model is the nominal SET5 (sigma2 = 0), noise-free",
             detuned, set5, n_chunks=40, expected=expected_detuned),
        Spec("set5_faults", "SET5 noise-free with faults: seq 10 missing, seq 18 twice, seq 26 "
             "truncated, seq 34 bad magic, seq 42 NaN sample", set5, set5, n_chunks=60,
             faults={10: "missing", 18: "duplicate", 26: "truncated", 34: "bad_magic",
                     42: "nan"}, expected=expected_faults),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="regenerate in memory and compare with the committed files")
    ap.add_argument("--only", action="append", default=None, metavar="NAME")
    ap.add_argument("--out", type=Path, default=OUT_DIR)
    args = ap.parse_args(argv)
    bad = 0
    for spec in specs():
        if args.only and spec.name not in args.only:
            continue
        data, doc = build(spec)
        mcap, exp = args.out / f"{spec.name}.mcap", args.out / f"{spec.name}.expected.json"
        text = json.dumps(doc, indent=2) + "\n"
        if args.check:
            same = mcap.is_file() and mcap.read_bytes() == data
            same_exp = exp.is_file() and exp.read_text() == text
            print(f"{spec.name}: mcap {'identical' if same else 'DIFFERS'}, expected.json "
                  f"{'identical' if same_exp else 'DIFFERS'}")
            bad += (not same) + (not same_exp)
            continue
        args.out.mkdir(parents=True, exist_ok=True)
        mcap.write_bytes(data)
        exp.write_text(text)
        print(f"{mcap}: {len(data)} bytes, sha256 {doc['sha256'][:16]}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
