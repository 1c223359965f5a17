"""Online identification of the device errors in the estimator pipeline: a pilot tone's
lock-in (σ2, c2, Q), quadrature separated by phase, and the pilot removed from the signals.

Symbols (dimensionless; docs/device-errors.md)
----------------------------------------------
==========  ================================================================
pp, F       pilot frequency and force phasor (:class:`gyro_ident.params.PilotTone`)
Z, zφ       sense and drive phasors at the pilot: ϑ ⊃ Re[Z e^{i pp τ}]
Bφ, Bϑ      drive and sense phasors at the drive frequency (block envelopes Φ, Θ)
D           sense dynamic stiffness at p of (E12), D2 the same at pp (E10)
ωq          equivalent quadrature rate kq/((1 − j4) p) (E8)
==========  ================================================================

This is the streaming shell of the pure identifiers of :mod:`~gyro_ident.estimator.pilot`
and :mod:`~gyro_ident.estimator.quadrature`, state in, state out:

* **with a pilot tone** (``EstimatorConfig.pilot``) :func:`device_step` runs the lock-in
  over every accepted chunk; each completed lock-in block (8 drive–pilot beats) gives
  σ2, c2, Q by (E10) and ωz, ωq by (E12) with their std. Before the rate demodulator
  sees the samples the pilot's response is subtracted from both channels, predicted from
  the last block's phasors and their rates (Z + Ż(τ − τ_mid)), or before the first block
  from the nominal transfer function Z = F/D2(pp) (E10) — the pilot sits a few c2 from
  p, inside the dynamic estimator's rate band, where it would read as a rate oscillation.
  The estimates carry the identified quadrature, c2 and Q (c2, Q smoothed over
  ``horizon_blocks``); at the end of every lock-in block the pipeline hands σ2, c2 and
  kq (:func:`injections`) to the dynamic filter (:func:`inject_sense`, (D11)). The
  chunk is worked through in pieces ending at block boundaries, so nothing depends on
  the chunking;
* **without a pilot** :func:`quadrature_of_block` separates ωq from the block envelopes
  by (E12) with the estimate's σ2 and the parameters' c2, and reports whether that
  assumption, at ``sigma2_assumed_std``, is what separates rate from quadrature
  (``quadrature_ambiguous``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.errors import ParameterError
from gyro_ident.estimator import envelope as env
from gyro_ident.estimator.dynamic import DynamicState
from gyro_ident.estimator.pilot import (
    MIN_BEATS,
    LockinState,
    PilotTone,
    SenseEstimate,
    default_block_samples,
    initial_lockin_state,
    lockin_step,
)
from gyro_ident.estimator.quadrature import RateSeparation, identify_block
from gyro_ident.params import GyroParams

__all__ = [
    "BlockQuadrature",
    "DeviceBlock",
    "DeviceIdState",
    "Injection",
    "PilotConfig",
    "SenseValues",
    "device_init",
    "device_step",
    "inject_sense",
    "injections",
    "quadrature_of_block",
]

Real = NDArray[np.float64]
Complex = NDArray[np.complexfloating[Any, Any]]


class PilotConfig(BaseModel):
    """The readout's sense pilot tone and how the estimator uses it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    tone: PilotTone
    beats: float = Field(8.0, ge=MIN_BEATS, description="drive–pilot beats per lock-in block")
    adopt_rel: float = Field(
        1e-3, gt=0.0, description="a block's pilot phasor is used for the subtraction only "
                                  "when its std is below this × |Z| (else the prediction "
                                  "before it stays: a start-up block)")
    horizon_blocks: int = Field(
        4, ge=1, le=1000, description="σ2, c2 published as inverse-variance weighted means "
                                      "with this many blocks' memory")


@dataclass(frozen=True)
class DeviceBlock:
    """What one lock-in block identified (dimensionless; τ of the block centre)."""

    tau: float
    sense: SenseEstimate  # σ2, c2, Q by (E10)
    rate: RateSeparation  # ωz, ωq by (E12)
    end_tau: float = math.nan  # τ of the first sample after the block
    #: σ2, std, c2, std smoothed over the blocks up to this one (:func:`_smooth`)
    smoothed: tuple[float, float, float, float] | None = None
    #: |Z − Z predicted| at the block centre: the pilot the subtraction left in the sense
    #: signal during this block (what the rate demodulator saw of it)
    pilot_residual: float = 0.0


#: σ2, std, c2, std, ωq, std: what the dynamic filter takes from the stage (D11).
SenseValues = tuple[float, float, float, float, float, float]
#: (τ at which the filter takes them, the values).
Injection = tuple[float, SenseValues]

#: A pilot prediction line: (Z, Ż, zφ, żφ) at τ_ref (segment τ).
Line = tuple[complex, complex, complex, complex, float]


@dataclass(frozen=True)
class DeviceIdState:
    """Lock-in state, the pilot prediction used for the subtraction (the value subtracted
    when the last block ended, held, blended into the last block's line over one block
    from ``blend_start``), the smoothed σ2, c2 (mean, variance of the mean), the last block
    and the number of blocks identified."""

    lockin: LockinState
    tone: PilotTone  # phase referred to the segment's first sample
    tau0: float  # τ of the segment's first sample
    old: Line
    new: Line
    blend_start: float
    smooth: tuple[float, float, float, float, int]  # Σwσ2, Σw, Σwc2, Σw, count (_smooth)
    last: DeviceBlock | None = None
    prev: DeviceBlock | None = None  # the block before ``last``
    n_blocks: int = 0


def _stiffness_pp(prm: GyroParams, pp: float, sigma2: float, c2: float) -> complex:
    return complex((1.0 + sigma2) ** 2 - pp * pp, c2 * pp)  # D2(pp) of (E10), linear


def device_init(cfg: PilotConfig, prm: GyroParams, dtau: float, tau0: float) -> DeviceIdState:
    """The stage at a segment's first sample (τ = ``tau0`` in the simulator's τ).

    Raises
    ------
    ParameterError
        If the pilot sits on the drive frequency or a block would be too short.
    """
    pp = cfg.tone.frequency
    n = default_block_samples(prm.p, pp, dtau, cfg.beats)
    lock = initial_lockin_state(n, pp, dtau, p=prm.p)
    # the lock-in's pilot phase is pp·(k Δτ) from the segment start: fp sin(pp τ + ψp)
    # = fp sin(pp k Δτ + ψp + pp τ0)
    tone = cfg.tone.model_copy(update={"phase_rad": math.fmod(
        cfg.tone.phase_rad + pp * tau0, 2.0 * math.pi)})
    z0 = tone.force / _stiffness_pp(prm, pp, prm.sigma2, prm.c2)  # (E10), nominal
    line: Line = (z0, 0j, 0j, 0j, 0.0)
    return DeviceIdState(lockin=lock, tone=tone, tau0=tau0, old=line, new=line,
                         blend_start=-math.inf, smooth=(0.0, 0.0, 0.0, 0.0, 0))


def _line(line: Line, tau: Real) -> tuple[Complex, Complex]:
    z, zr, zp, zpr, ref = line
    d = tau - ref
    return z + zr * d, zp + zpr * d


def _prediction(old: Line, new: Line, blend_start: float, span: float, tau: Real
                ) -> tuple[Complex, Complex]:
    """The pilot's sense and drive phasors predicted at ``tau``: the ``old`` line blended
    into the ``new`` one over ``span`` from ``blend_start``, so continuous in τ (a step in
    the subtracted tone would be a step in the rate demodulator's input)."""
    zs_new, zp_new = _line(new, tau)
    w = np.clip((tau - blend_start) / span, 0.0, 1.0)
    if not np.any(w < 1.0):
        return zs_new, zp_new
    zs_old, zp_old = _line(old, tau)
    return zs_old + w * (zs_new - zs_old), zp_old + w * (zp_new - zp_old)


def _smooth(s: tuple[float, float, float, float, int], b: DeviceBlock, horizon: int
            ) -> tuple[float, float, float, float, int]:
    """Inverse-variance weighted means of σ2 and c2 with exponential forgetting
    (1 − 1/``horizon`` per block): a block whose fit carries a transient (the start-up)
    has a large std and little weight. State: Σw·σ2, Σw (σ2), Σw·c2, Σw (c2), count."""
    keep = 1.0 - 1.0 / horizon if s[4] else 0.0
    e = b.sense
    w_s = 1.0 / max(e.sigma2_std, 1e-300) ** 2
    w_c = 1.0 / max(e.c2_std, 1e-300) ** 2
    return (keep * s[0] + w_s * e.sigma2, keep * s[1] + w_s,
            keep * s[2] + w_c * e.c2, keep * s[3] + w_c, s[4] + 1)


def device_step(st: DeviceIdState, cfg: PilotConfig, prm: GyroParams, drive: Real,
                sense: Real, p: float | None = None
                ) -> tuple[DeviceIdState, Real, Real, list[DeviceBlock]]:
    """One accepted chunk: (new state, drive and sense without the pilot, blocks done).

    ``p`` is the chunk's drive frequency (default ``prm.p``): under a PLL it moves from
    chunk to chunk, and the lock-in's drive phase and each block's mean p follow it. The
    chunk is worked through in pieces that end at the
    lock-in's block boundaries, so a block's prediction takes over at its end whatever
    the chunking (the output does not depend on it). Non-identifiable blocks (no pilot in
    the signal) are skipped; the subtraction then keeps its last prediction.
    """
    lock = st.lockin
    dtau = lock.dt_tau
    pp = st.tone.frequency
    n_blk = lock.block_samples
    p_chunk = prm.p if p is None else p
    span = n_blk * dtau
    sense_clean = np.empty_like(sense, dtype=np.float64)
    drive_clean = np.empty_like(drive, dtype=np.float64)
    blocks: list[DeviceBlock] = []
    smooth, old, new, blend = st.smooth, st.old, st.new, st.blend_start
    last, prev, n_blocks = st.last, st.prev, st.n_blocks
    pos = 0
    while pos < drive.size:
        take = min(n_blk - lock.k % n_blk, drive.size - pos)
        piece = slice(pos, pos + take)
        tau = np.arange(lock.k, lock.k + take, dtype=np.float64) * dtau  # segment τ
        carrier = np.exp(1j * pp * tau)
        zs, zp = _prediction(old, new, blend, span, tau)
        sense_clean[piece] = sense[piece] - (zs * carrier).real
        drive_clean[piece] = drive[piece] - (zp * carrier).real
        lock, done = lockin_step(lock, drive[piece], sense[piece], p_chunk)
        pos += take
        for b in done:
            try:
                sense_id, sep = identify_block(b, st.tone, b.p, prm)
            except ParameterError:
                continue
            predicted, _ = _prediction(old, new, blend, span, np.array([b.tau_mid]))
            db = DeviceBlock(tau=st.tau0 + b.tau_mid, sense=sense_id, rate=sep,
                             end_tau=st.tau0 + (b.k_start + b.n) * dtau,
                             pilot_residual=abs(b.z_theta - complex(predicted[0])))
            smooth = _smooth(smooth, db, cfg.horizon_blocks)
            db = replace(db, smoothed=_smoothed(smooth))
            blocks.append(db)
            prev, last = last, db
            n_blocks += 1
            if math.sqrt(float(b.cov_sense[2, 2])) > cfg.adopt_rel * abs(b.z_theta):
                continue  # a block with a transient in it (start-up): its line would mislead
            end = (b.k_start + b.n) * dtau  # the block's end: the new line takes over here
            # blend from what was subtracted at this instant, held (the old line's slope
            # is not extrapolated)
            zs_end, zp_end = _prediction(old, new, blend, span, np.array([end]))
            old = (complex(zs_end[0]), 0j, complex(zp_end[0]), 0j, end)
            new = (b.z_theta, b.z_theta_rate, b.z_phi, b.z_phi_rate, b.tau_mid)
            blend = end
    return (DeviceIdState(lockin=lock, tone=st.tone, tau0=st.tau0, old=old, new=new,
                          blend_start=blend, smooth=smooth, last=last, prev=prev,
                          n_blocks=n_blocks), drive_clean, sense_clean, blocks)


def _sense_values(last: DeviceBlock, prev: DeviceBlock | None, tau: float
                  ) -> SenseValues:
    x, r = last.sense, last.rate
    if prev is None or last.tau <= prev.tau:
        return x.sigma2, x.sigma2_std, x.c2, x.c2_std, r.quadrature, r.quadrature_std
    f = (tau - last.tau) / (last.tau - prev.tau)
    y, q = prev.sense, prev.rate
    return (x.sigma2 + f * (x.sigma2 - y.sigma2), x.sigma2_std, x.c2 + f * (x.c2 - y.c2),
            x.c2_std, r.quadrature + f * (r.quadrature - q.quadrature), r.quadrature_std)


def injections(st_before: DeviceIdState, blocks: list[DeviceBlock]
               ) -> list[Injection]:
    """For each block just identified: (τ of its end, the σ2, std, c2, std, ωq, std that
    the dynamic filter takes there by (D11)): the block's values extrapolated along it
    and the block before to the middle of the next block (held until the next one)."""
    out = []
    prev = st_before.last
    for b in blocks:
        half = b.end_tau - b.tau  # half a block
        out.append((b.end_tau, _sense_values(b, prev, b.end_tau + half)))
        prev = b
    return out


def inject_sense(dyn: DynamicState, sigma2: float, sigma2_std: float, c2: float,
                 c2_std: float, kq: float, kq_std: float) -> DynamicState:
    """The pilot stage's σ2, c2 and kq replace those of every model of the dynamic filter
    (D11).

    Their values become the stage's, their variances its variances, and their
    covariances with the other states are cleared: the pilot, not the envelope's
    in-phase part, then decides σ2 and kq (what separates rate from quadrature) and c2
    (the scale factor); the filter keeps following ωz at its bandwidth.
    """
    xs, ps = dyn.xs.copy(), dyn.ps.copy()
    for i, value, std in ((env.I_SIGMA2, sigma2, sigma2_std), (env.I_C2, c2, c2_std),
                          (env.I_KQ, kq, kq_std)):
        xs[:, i] = value
        ps[:, i, :] = 0.0
        ps[:, :, i] = 0.0
        ps[:, i, i] = std * std
    return DynamicState(xs=xs, ps=ps, mu=dyn.mu, prev=dyn.prev, n_blocks=dyn.n_blocks)


def _smoothed(s: tuple[float, float, float, float, int]
              ) -> tuple[float, float, float, float] | None:
    """(σ2, std, c2, std) of the weighted means, or None before the first block (the std
    of a weighted mean of blocks with independent noise; the forgetting keeps it near
    that of ``horizon_blocks`` blocks)."""
    if s[4] == 0 or s[1] <= 0.0 or s[3] <= 0.0:
        return None
    return s[0] / s[1], 1.0 / math.sqrt(s[1]), s[2] / s[3], 1.0 / math.sqrt(s[3])


@dataclass(frozen=True)
class BlockQuadrature:
    """ωq of one block by (E12) with an assumed σ2, c2, its std, and the ambiguity test."""

    quadrature: float
    quadrature_std: float
    ambiguous: bool
    bias: float  # rate error from sigma2_std through (E12)


def quadrature_of_block(a1: float, psi1: float, a2: float, psi2: float, var_a2: float,
                        p: float, g: float, alpha2: float, sigma2: float, c2: float,
                        sigma2_std: float, tolerance: float) -> BlockQuadrature:
    """(E12) for one block's envelopes (Φ = a1 e^{−iΨ1}, Θ = a2 e^{−iΨ2}), in plain
    Python (a few estimates per chunk: cheaper than arrays); ``p`` the drive frequency,
    ``g`` = (1 − j4) p, ``alpha2`` the sense cubic.

    ``tolerance`` (dimensionless rate) is what a σ2 error of ``sigma2_std`` may move into
    the rate before the block is ``ambiguous``.
    """
    if a1 == 0.0 or g == 0.0 or not math.isfinite(a1 + a2 + psi1 + psi2):
        return BlockQuadrature(math.nan, math.nan, False, 0.0)
    dpsi = psi1 - psi2
    rho = a2 / a1
    r = complex(rho * math.cos(dpsi), rho * math.sin(dpsi))  # Bϑ/Bφ
    w = 1.0 + sigma2
    d = complex(w * w - 0.75 * alpha2 * a2 * a2 - p * p, c2 * p)
    rd = r * d  # (E12): R D = −kq − i p (1 − j4) ωz
    d_s2_re = 2.0 * w * r.real
    var_q = (d_s2_re * sigma2_std) ** 2 + (abs(d) / a1) ** 2 * max(var_a2, 0.0)
    # the part of ∂ωz/∂σ2 that comes from the quadrature: R = −(kq + i g ωz)/D, so
    # δωz = −Im(R 2(1+σ2) δσ2)/g holds −2(1+σ2) δσ2 Im(−kq/D)/g (the rest is the rate's
    # own σ2 sensitivity, which the sigma2 warnings report)
    bias = abs(2.0 * w * (-rd.real / d).imag / g) * sigma2_std if d else 0.0
    return BlockQuadrature(-rd.real / g, math.sqrt(var_q) / abs(g), bias > tolerance, bias)
