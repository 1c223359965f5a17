"""The device-error fields of the published estimates: quadrature, c2, Q and how they are
known (a pilot tone, or assumed from the parameters), and the ``quadrature_ambiguous``
warning. The numbers come from :mod:`gyro_ident.estimator.device.device_id`; this module only
attaches them to the :class:`~gyro_ident.estimator.state.Estimate` records of one chunk.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Sequence
from typing import Any

from gyro_ident.errors import ParameterError
from gyro_ident.estimator.demodulation.demod import DemodBlocks
from gyro_ident.estimator.device.agc import c1_from_effort
from gyro_ident.estimator.device.assumed import HELD_STD_MAX, assumed_row
from gyro_ident.estimator.device.device_id import (
    DeviceBlock,
    RateAnchor,
    trend_values,
)
from gyro_ident.estimator.device.quadrature import (
    envelope_ratio,
    sense_sensitivity,
    sense_stiffness,
)
from gyro_ident.estimator.state import Estimate, EstimatorConfig, Segment
from gyro_ident.estimator.warning_codes import warning_of
from gyro_ident.estimator.warnings import make_warning
from gyro_ident.params import GyroParams

__all__ = ["assumed_constants", "assumed_stds", "attach_device_fields", "c1_applies", "with_c1"]

def attach_device_fields(estimates: list[Estimate], seg: Segment, blocks: DemodBlocks,
                         cfg: EstimatorConfig, known: DeviceBlock | None = None,
                         done: Sequence[DeviceBlock] = (), effort: float | None = None,
                         ) -> tuple[list[Estimate], RateAnchor | None]:
    """``estimates`` (of ``blocks``) with quadrature, c2, Q and their provenance.

    With a pilot (``seg.device``): each estimate takes the last lock-in block that ended
    before it (``known``, the last before the chunk, or one of ``done``, those of the
    chunk, so that the chunking does not matter): its smoothed σ2, c2 and its quadrature;
    before the first block the parameters' values, with ``settling`` and ``unidentified``
    warnings and a ωz std that holds the whole sense signal (:func:`_whole_signal_std`).

    Without: quadrature by (E12) per block with the estimate's σ2 and the parameters' c2
    (the dynamic filter explains the in-phase envelope by σ2 given the parameters' kq, so
    this is the quadrature it assumes). The rate then rests on the held c2 and kq: their
    assumed uncertainty (``c2_assumed_rel_std``, ``kq_assumed_rel_std``) is added to the
    published ωz std through (E16), and published as c2_std, q_factor_std. The
    ``quadrature_ambiguous`` warning is set when that part, or what an error of
    ``sigma2_assumed_std`` would move into ωz through the quadrature (the parameters'
    kq, or the block's own where it is not ``transient``), exceeds ``quadrature_tol_rel``
    × |ωz| and 3 times the std without it; judged on every estimate, the settling ones
    included (a temperature ramp is ``transient`` throughout, and is where the
    assumption fails).

    With a pilot, the std of an estimate the filter marks ``transient`` (the envelope
    moves beyond its model) also holds how far ωz has moved from the rate anchor, the
    estimate of least std published between the last two blocks' ends, with that
    estimate's std (E18): until the next block measures the device, the motion may be
    the sense mode's (σ2 and c2 moving), not the rate's. Returns the
    estimates and the segment's new rate anchor (for ``seg.device.anchor``; None without
    a pilot).

    With ``cfg.drive_locked`` and the chunk's AGC ``effort``, c1 by (E11) as well.
    """
    if not estimates:
        return estimates, None if seg.device is None else seg.device.anchor
    prm = seg.prm
    with_c1(estimates, effort, prm, cfg)
    if seg.device is not None:
        return _with_pilot_all(estimates, seg.device.anchor, known, done, prm, cfg,
                               seg.device.tone.frequency)
    return _with_assumed(estimates, blocks, prm, cfg), None


def c1_applies(cfg: EstimatorConfig, effort: float | None) -> bool:
    """Whether the estimates of a chunk with AGC ``effort`` carry c1 by (E11): a
    PLL-locked drive (``cfg.drive_locked``) and a finite effort."""
    return cfg.drive_locked and effort is not None and math.isfinite(effort)


def _with_assumed(estimates: list[Estimate], blocks: DemodBlocks, prm: GyroParams,
                  cfg: EstimatorConfig) -> list[Estimate]:
    """Without a pilot: each estimate with the quadrature it assumes, the held c2 and kq
    in its std (E16) and ``quadrature_ambiguous`` where they decide (see
    :func:`attach_device_fields`; the values: :func:`assumed_row`)."""
    tau_mid = blocks.tau_mid.tolist()
    var_a2 = blocks.var_a2.tolist()
    p, alpha2, c2 = prm.p, prm.alpha2, prm.c2
    g = (1.0 - prm.j4) * p
    s2_std, c2_std, kq_std = assumed_stds(prm, cfg)
    assumed = assumed_constants(prm, cfg)  # the same for every estimate of the chunk
    for e in estimates:  # e.a1, e.psi1, ... are its block's envelopes; var(a2) comes from it
        i = min(bisect_left(tau_mid, e.tau), len(tau_mid) - 1)
        s2 = e.sigma2_est if math.isfinite(e.sigma2_est) else prm.sigma2
        steady = not any(w.code == "transient" for w in e.warnings)
        quad, quad_std, std, bias = assumed_row(e.a1, e.psi1, e.a2, e.psi2, var_a2[i], s2,
                                                e.omega_z_std, steady, p, g, alpha2, c2,
                                                s2_std, prm.kq, c2_std, kq_std)
        values = e.__dict__  # completed in place (see _complete)
        if bias > max(cfg.quadrature_tol_rel * abs(e.omega_z), 3.0 * e.omega_z_std):
            values["warnings"] = [*e.warnings,
                                  warning_of("quadrature_ambiguous", bias, quad, cfg)]
        values["quadrature"] = quad
        values["quadrature_std"] = quad_std
        values["omega_z_std"] = std
        values.update(assumed)
    return estimates


def assumed_stds(prm: GyroParams, cfg: EstimatorConfig) -> tuple[float, float, float]:
    """The stds of σ2 (the ambiguity test's), c2 and kq that an estimate without a pilot
    assumes for the parameters' values."""
    return (cfg.sigma2_assumed_std, prm.c2 * cfg.c2_assumed_rel_std,
            abs(prm.kq) * cfg.kq_assumed_rel_std)


def assumed_constants(prm: GyroParams, cfg: EstimatorConfig) -> dict[str, Any]:
    """The device fields every estimate without a pilot shares: the parameters' c2 and Q
    with their assumed stds, ``sense_model`` ``assumed``."""
    q_nom = (1.0 + prm.sigma2) / prm.c2
    return {"c2_est": prm.c2, "c2_std": assumed_stds(prm, cfg)[1], "q_factor": q_nom,
            "q_factor_std": q_nom * cfg.c2_assumed_rel_std, "sense_model": "assumed"}


def _with_pilot_all(estimates: list[Estimate], anchor: RateAnchor | None,
                    known: DeviceBlock | None, done: Sequence[DeviceBlock],
                    prm: GyroParams, cfg: EstimatorConfig, pp: float
                    ) -> tuple[list[Estimate], RateAnchor | None]:
    """Each estimate with its last lock-in block's values (:func:`_with_pilot`) and the
    rate anchor's motion term (E18); the anchor after the last."""
    out = []
    for e in estimates:
        b = _block_before(e.tau, known, done)
        anchor = _anchored(anchor, b)
        pub = _with_pilot(e, b, prm, cfg, pp)
        own = pub.omega_z_std  # the anchor keeps it: motion is not carried on
        if (b is not None and anchor is not None
                and any(w.code == "transient" for w in e.warnings)):
            # (E18): the std holds either explanation of the envelope's motion since the
            # last block, the rate's (the filter's std) or the sense mode's (the motion
            # itself, from the anchor's ωz and its std)
            moved = math.hypot(e.omega_z - anchor.omega_z, anchor.std)
            if math.isfinite(moved) and moved > own:
                _complete(pub, omega_z_std=moved)
        out.append(pub)
        if anchor is None:
            anchor = RateAnchor(-math.inf, math.nan, math.nan, pub.tau, pub.omega_z, own)
        elif anchor.best_std <= own:  # the interval's best so far stays
            anchor = anchor._replace(last_tau=pub.tau)
        else:
            anchor = anchor._replace(last_tau=pub.tau, best_omega_z=pub.omega_z,
                                     best_std=own)
    return out, anchor


def _anchored(anchor: RateAnchor | None, b: DeviceBlock | None) -> RateAnchor | None:
    """The rate anchor for an estimate whose last lock-in block is ``b``: when a new block
    has ended since the anchor's, the anchor moves to the estimate of least std published
    between the two blocks' ends (none: an anchor without a value, NaN)."""
    if b is None or anchor is None or b.end_tau == anchor.block_end_tau:
        return anchor
    held = anchor.last_tau <= b.end_tau
    return RateAnchor(b.end_tau, anchor.best_omega_z if held else math.nan,
                      anchor.best_std if held else math.nan, -math.inf, math.nan, math.inf)


def _complete(e: Estimate, **values: Any) -> Estimate:
    """``e`` with ``values`` set. The records of this chunk were made by the pipeline a
    moment ago and nobody holds them yet, so they are completed in place rather than
    copied (``dataclasses.replace`` of the 35-field record cost 8 µs per estimate, half
    the pipeline's per-estimate budget), in their storage (:meth:`Estimate.from_values`)."""
    e.__dict__.update(values)
    return e


def with_c1(estimates: Sequence[Estimate], effort: float | None, prm: GyroParams,
            cfg: EstimatorConfig) -> None:
    """c1 of each estimate by (E11) from the chunk's AGC effort f, where it applies
    (:func:`c1_applies`), set in the records (made a moment ago; nobody holds them yet).
    At PLL lock the displacement lags the force by π/2, so relative to the force
    Bφ = −a1 and Bϑ = Bφ·Θ/Φ; the plate's loading uses the estimate's ωz and the
    parameters' kq."""
    if effort is None or not c1_applies(cfg, effort):
        return
    p = prm.p
    for e in estimates:
        if not (e.a1 > 0.0 and math.isfinite(e.psi1 - e.psi2)):
            continue
        b_theta = -e.a1 * envelope_ratio(e.a1, e.psi1, e.a2, e.psi2)  # Bφ·Θ/Φ
        try:
            c1 = c1_from_effort(effort, complex(-e.a1, 0.0), b_theta, p, e.omega_z, prm.kq,
                                prm)  # (E11)
        except ParameterError:
            continue
        e.__dict__["c1_est"] = c1


def _whole_signal_std(e: Estimate, prm: GyroParams) -> float:
    """What ωz can be while σ2 and kq are unknown: (E12) reads the sense envelope as
    R D = −kq − i (1 − j4) p ωz, and without σ2 the phase of D, which splits R D into
    quadrature and rate, is unknown, so the rate may be any part of |R D|/((1 − j4) p),
    of either sign. Twice that magnitude, with D of the estimate's σ2 and the
    parameters' c2, or twice the estimate itself where that is larger (while the
    envelope still moves R D holds its dynamics as well); :data:`HELD_STD_MAX` where
    the envelope is not finite."""
    if not (e.a1 > 0.0 and math.isfinite(e.a2 + e.psi1 - e.psi2)):
        return HELD_STD_MAX
    s2 = e.sigma2_est if math.isfinite(e.sigma2_est) else prm.sigma2
    r = envelope_ratio(e.a1, e.psi1, e.a2, e.psi2)
    d = sense_stiffness(0j, prm.p, s2, prm.c2, 0.0, 0j)
    g = abs((1.0 - prm.j4) * prm.p)
    whole = 2.0 * max(abs(r) * abs(d) / g, abs(e.omega_z)) if g > 0.0 else math.inf
    return min(whole, HELD_STD_MAX) if math.isfinite(whole) else HELD_STD_MAX


def _block_before(tau: float, known: DeviceBlock | None, done: Sequence[DeviceBlock]
                  ) -> DeviceBlock | None:
    best = known
    for b in done:
        if b.end_tau <= tau:
            best = b
    return best


def _with_pilot(e: Estimate, b: DeviceBlock | None, prm: GyroParams,
                cfg: EstimatorConfig, pp: float) -> Estimate:
    """``e`` with the pilot stage's values of block ``b`` (None: none identified yet;
    ``pp`` the pilot frequency)."""
    if b is None or b.smoothed is None:
        whole = _whole_signal_std(e, prm)
        warns = [*e.warnings, make_warning(
            "unidentified", "warning", f"pilot tone: σ2, c2 and the quadrature not "
            f"identified yet (first lock-in block pending): what separates rate from "
            f"quadrature is unknown, and the ωz std holds the whole sense signal, "
            f"{whole:.3g}", whole)]
        if not any(w.code == "settling" for w in warns):
            warns.append(make_warning(
                "settling", "warning", "pilot tone: σ2, c2 not identified yet (first "
                "lock-in block pending): no quadrature yet, c2 and Q are the parameters' values"))
        return _complete(e, warnings=warns, omega_z_std=math.hypot(e.omega_z_std, whole),
                         c2_est=prm.c2, c2_std=0.0,
                         q_factor=(1.0 + prm.sigma2) / prm.c2, q_factor_std=0.0,
                         sense_model="assumed")
    s2, s2_std, c2, c2_std, wq, wq_std = (b.smoothed if b.trends is None
                                        else trend_values(b.trends, e.tau))
    q = (1.0 + s2) / c2
    q_std = math.hypot(s2_std / c2, q * c2_std / c2)
    # the pilot the subtraction left, δZ at pp, is a sense envelope δZ e^{i(pp − p)τ}
    # at p. The quasi-static value reads it by (E12): a rate error of
    # |δZ|·|D|/((1 − j4) p a1). The dynamic filter inverts the envelope's motion as well
    # ((D1) at the beat pp − p, inside its band): the sense operator at pp, |D2(pp)|,
    # ≈ √(1 + (2(pp − p)/c2)²) × |D| (6× for a pilot 3 c2 away). That is the amplitude
    # of a beat at pp − p: its rms, amplitude/√2, is what the std takes
    freq = pp if e.method == "dynamic" else prm.p
    d_abs = abs(sense_stiffness(0j, freq, s2, c2, 0.0, 0j))
    g = abs((1.0 - prm.j4) * prm.p)
    leak = b.pilot_residual * d_abs / (g * e.a1) if e.a1 > 0 else math.inf
    leak_rms = leak / math.sqrt(2.0)
    # the σ2 and c2 the filter holds are the trends' (D11): their uncertainty, with the
    # blocks' scatter (E13), moves ωz through (E12)
    consider = 0.0
    if e.a1 > 0:
        r = envelope_ratio(e.a1, e.psi1, e.a2, e.psi2)  # Bϑ/Bφ
        d_s2, d_c2 = sense_sensitivity(r, prm.p, s2)
        consider = math.hypot(d_s2.imag * s2_std, d_c2.imag * c2_std) / g
        if not math.isfinite(consider):
            consider = 0.0
    warns = e.warnings
    if leak > cfg.dynamic.settle_std_rel * abs(e.omega_z) and not any(
            w.code == "settling" for w in warns):
        warns = [*warns, make_warning(
            "settling", "warning", f"pilot tone not yet removed from the signal: its "
            f"residual {b.pilot_residual:.3g} may move ωz by {leak:.3g}", leak)]
    # σ2 is the trend's, the device's own (the filter holds it softened by the pilot's
    # motion, (D11))
    return _complete(e, omega_z_std=math.hypot(e.omega_z_std, leak_rms, consider),
                     warnings=warns, sigma2_est=s2,
                     quadrature=wq, quadrature_std=wq_std,
                     c2_est=c2, c2_std=c2_std, q_factor=q, q_factor_std=q_std,
                     sense_model="pilot")
