"""Sense transfer function from a pilot tone: σ2 and c2 (so Q) online, with their std.

Symbols (dimensionless, τ = ω1 t; docs/device-errors.md)
--------------------------------------------------------
==========  ================================================================
θ           drive phase: θ_{k+1} = θ_k + p Δτ, p the chunk's drive frequency
pp, fp, ψp  pilot frequency, amplitude and phase: fp sin(pp τ + ψp) on (11) (E4)
Bφ, Bϑ      phasors at the drive: φ ≈ Re[Bφ e^{iθ}], ϑ ≈ Re[Bϑ e^{iθ}]
Z           sense phasor at the pilot: ϑ ⊃ Re[Z e^{i pp τ}]
F           pilot force phasor −i fp e^{iψp}: fp sin(pp τ + ψp) = Re[F e^{i pp τ}]
H           sense transfer function Z/F = 1/(w_eff² − pp² + i c2 pp) (E10)
w_eff²      (1 + σ2)² − (3/2) α2 |Bϑ|² − ¾ α2 |Z|²: harmonic balance of −α2 ϑ³ at pp
            (the drive-frequency motion and the pilot's own soften the sense spring)
N           samples per block (``block_samples``)
==========  ================================================================

Block fit. Within a block of N samples (blocks start at the global sample indices
k ≡ ``offset`` modulo N: a second lock-in can run half a block behind the first) both
channels are fitted by least squares to

    x ≈ x0 + (C + C' u + C2 l2) cos θ + (S + S' u + S2 l2) sin θ
           + (Cp + Cp' u) cos(pp τ) + (Sp + Sp' u) sin(pp τ)
           + M1 cos(2θ − pp τ) + N1 sin(2θ − pp τ) + M2 cos(2 pp τ − θ) + N2 sin(2 pp τ − θ),

    u = ((k − offset) mod N − (N − 1)/2)/N ∈ [−½, ½],   l2 = u² − 1/12,

the Gram matrix and right-hand sides being summed sample by sample in a compiled kernel
(a fixed order, so chunking never changes a bit). Then B = C − iS and Z = Cp − iSp are
the phasors' block means and Ḃ = (C' − iS')/T, Ż = (Cp' − iSp')/T (T = NΔτ) their rates
of change at the centre; the sense phasors Bϑ and Z are referred to the centre by their
curvature (:func:`_centre`: a response K/D(τ) to a drifting dynamic stiffness curves, and
its block mean exceeds its centre value by (ΔD/D)²/12): a phasor that drifts within the
block (a temperature ramp moving σ2 and c2, an AGC settling) is then neither smeared nor
lagging, and the envelope
equations of :mod:`gyro_ident.estimator.device.quadrature` use the rates (E12), (E10). The joint
fit rejects the large drive-frequency tone (quadrature, Coriolis) from Z exactly for pure
tones. The u-regressors are orthogonal to the constant ones over a block, so the centre
phasors keep their noise.

The last four hold the sense cubic's third-order mixing products of the two tones
(:func:`gyro_ident.estimator.device.device_id.mixing_products`, (E17)): they lie whole
multiples of |pp − p| from the tones, where a block of a few beats has its envelope
regressors' sidelobes, and their fitted amplitude is the model's, not noise.

Where :func:`with_free_oscillation` sets one (the start-up), the sense channel's pilot
phasor is fitted with two more regressors, the sense mode's free oscillation
e^{−a s} cos(w τ), e^{−a s} sin(w τ) (s the τ since the block's start, (w, a) =
(w_eff, c2/2)): a transient the block starts with decays inside it and would leak into
the pilot's bins. That fit is taken where the free oscillation stands out of the noise
(:data:`FREE_EVIDENCE_CHI2`); the other coefficients, and the pilot phasor elsewhere,
come from the fit without it.

The drive-frequency tone also carries the curvature term l2 (orthogonal to 1 and u over
the block, so its centre value and rate keep their noise): under a PLL that settles the
large quadrature tone's envelope curves within a block, and the curvature a linear model
cannot hold would leak into the pilot's bins (docs/device-errors.md, "Demodulation and
uncertainty").

Uncertainty: the fit also carries sideband regressors at ±2 and ±3
frequency bins 2π/(NΔτ) from each tone, which hold noise only. For noise that is white
near a tone with density σ², coefficient j has the variance σ² (G⁻¹)_jj (G the Gram
matrix), so the mean of a tone's eight sideband coefficients squared, each over its own
(G⁻¹)_jj, estimates σ², and σ² (G⁻¹)_jj the variance of its centre and rate
coefficients. (The factors are not round numbers: the sidebands and the envelope terms
share part of their span, and a rate coefficient has about 16×, not 1/mean(u²) = 12×, the
variance of a centre one.) This follows the local noise density at the tone, which matters: the
Brownian noise is resonant and piles up exactly there (a white-residual estimate would be
several times too small). cov(C, S) is diagonal.

Identification (E10): the sense equation at pp, with the phasor's rate of change Ż (the
envelope equation of a linear oscillator: ϑ = Re[Z e^{i pp τ}] gives
ϑ'' = Re[(Z̈ + 2i pp Ż − pp² Z) e^{i pp τ}], Z̈ neglected), is
(2i pp + c2) Ż + D2(pp) Z = F, so with Y = (F − (2i pp + c2) Ż)/Z = w_eff² − pp² + i c2 pp,

    σ2 = sqrt(Re Y + pp² + (3/2) α2 |Bϑ|² + ¾ α2 |Z|²) − 1,   c2 = Im Y / pp,
    Q = (1 + σ2)/c2,

and their std by linear propagation of cov(Z) through Y = F/Z. The gain of the pilot
actuator (fp per unit forcing) is taken as known: a single tone then fixes both unknowns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.params import PilotTone

__all__ = [
    "FREE_EVIDENCE_CHI2",
    "MIN_BEATS",
    "MIN_BEATS_ONE_SIDED",
    "PROBE_BINS",
    "BlockPhasors",
    "LockinState",
    "PilotTone",
    "SenseEstimate",
    "default_block_samples",
    "identify_sense",
    "initial_lockin_state",
    "lockin_step",
    "pilot_softening",
    "probe_bins",
    "sense_rates",
    "with_free_oscillation",
]


#: Fewest drive–pilot beats per block with the symmetric probes (:data:`PROBE_BINS`) at
#: ±2, ±3 bins of both tones: they then never coincide.
MIN_BEATS = 7.0
#: Fewest beats per block at all: shorter blocks put each tone's probes on its far side
#: (:func:`probe_bins`).
MIN_BEATS_ONE_SIDED = 2.0

#: Sideband offsets in frequency bins 2π/(N Δτ) around each tone (noise probes).
PROBE_BINS = (-3.0, -2.0, 2.0, 3.0)
_BINS = PROBE_BINS
#: Regressors: 1, cos θ, sin θ, cos pp τ, sin pp τ, the same four times u, the sidebands,
#: cos θ and sin θ times l2 (the drive tone's curvature), the two mixing lines (E17).
_NREG = 9 + 4 * len(_BINS) + 2 + 4
_SB = 9  # index of the first sideband regressor
_SHAPE = 9 + 4 * len(_BINS)  # index of the curvature regressors
_MIX = _SHAPE + 2  # the cubic's mixing products at 2θ − pp τ and 2 pp τ − θ (E17)
#: The sense mode's free oscillation: e^{−a s} cos(w τ), e^{−a s} sin(w τ) (s the τ since
#: the block's start), taken only into the fit of the sense channel's pilot phasor.
_FREE = _MIX + 4
_NFIT = _FREE + 2  # regressors accumulated: the _NREG of the fit, then the free ones

#: Variance of a u-coefficient over that of a centre one for u uniform on [−½, ½],
#: 1/mean(u²) = 12: the default of a :class:`BlockPhasors` built by hand (a fit reports
#: its own ratio).
RATE_VARIANCE_FACTOR = 12.0


@dataclass(frozen=True)
class LockinState:
    """Streaming state: next sample index ``k``, drive phase there, the partial block sums
    (``p_sum``: the drive frequency summed over the block's samples so far)."""

    k: int
    theta: float
    block_samples: int
    pilot_frequency: float
    dt_tau: float
    gram: Real = field(repr=False)
    rhs: Real = field(repr=False)
    sumsq: Real = field(repr=False)
    p_sum: float = 0.0
    drive_bins: tuple[float, ...] = PROBE_BINS
    pilot_bins: tuple[float, ...] = PROBE_BINS
    #: blocks start at the samples k ≡ offset (mod block_samples)
    offset: int = 0
    #: the sense mode's free oscillation (w, a) the block in progress fits (None: not
    #: fitted), and the one the next block takes (:func:`with_free_oscillation`)
    free: tuple[float, float] | None = None
    free_next: tuple[float, float] | None = None


@dataclass(frozen=True)
class BlockPhasors:
    """One block's fit: phasors of drive and sense at the drive and at the pilot.

    ``cov_sense`` is the 4×4 covariance of (C, S, Cp, Sp) of the sense channel (from the
    sideband noise probes), ``cov_drive`` the same for the drive channel. The ``*_rate``
    phasors are d/dτ at ``tau_mid`` (a component's variance is
    ``rate_factor[tone] / span_tau**2`` times its centre coefficient's, the ratio of
    their (G⁻¹) diagonals). ``p`` is the
    block's mean drive frequency: the one at its centre under a PLL that moves it (the
    frequency of the last chunk would put the block's drift into D's real part, which the
    quadrature turns into a rate error as a σ2 error does).
    """

    k_start: int
    n: int
    tau_mid: float
    b_phi: complex
    b_theta: complex
    z_phi: complex
    z_theta: complex
    cov_drive: Real = field(repr=False)
    cov_sense: Real = field(repr=False)
    b_phi_rate: complex = 0j
    b_theta_rate: complex = 0j
    z_phi_rate: complex = 0j
    z_theta_rate: complex = 0j
    span_tau: float = math.inf
    p: float = math.nan
    rate_factor: tuple[float, float] = (RATE_VARIANCE_FACTOR, RATE_VARIANCE_FACTOR)
    drive_bins: tuple[float, ...] = PROBE_BINS
    pilot_bins: tuple[float, ...] = PROBE_BINS

    def rate_variance(self, tone: int, channel: int) -> float:
        """Variance of each component of a phasor rate: ``tone`` 0 drive, 1 pilot;
        ``channel`` 0 drive (φ), 1 sense (ϑ)."""
        cov = self.cov_drive if channel == 0 else self.cov_sense
        return float(cov[2 * tone, 2 * tone]) * self.rate_factor[tone] / self.span_tau**2


def initial_lockin_state(block_samples: int, pilot_frequency: float, dt_tau: float,
                         k0: int = 0, theta0: float = 0.0, p: float | None = None,
                         offset: int = 0, free: tuple[float, float] | None = None
                         ) -> LockinState:
    """Empty state at global sample ``k0`` (a block boundary: k0 ≡ ``offset`` modulo the
    block length), drive phase ``theta0``.

    With the drive frequency ``p`` given, the block is checked to hold at least
    :data:`MIN_BEATS_ONE_SIDED` drive–pilot beats and the noise probes are placed for
    its length (:func:`probe_bins`: the two tones and their probes then sit on distinct
    frequencies); without it the symmetric :data:`PROBE_BINS`. ``free`` = (w, a): the
    sense mode's free oscillation, of frequency w decaying at the rate a, that the sense
    pilot phasor's fit holds (:func:`with_free_oscillation`); None: none.

    Raises
    ------
    ParameterError
        If the block is shorter than 64 samples, ``k0`` is not a block boundary, or a
        frequency or interval is not finite and positive.
    """
    if block_samples < 64:
        raise ParameterError(f"block_samples must be >= 64, got {block_samples}")
    if (k0 - offset) % block_samples:
        raise ParameterError("k0 must be a block boundary (offset + a multiple of "
                             "block_samples)")
    for name, v in (("pilot_frequency", pilot_frequency), ("dt_tau", dt_tau)):
        if not (math.isfinite(v) and v > 0.0):
            raise ParameterError(f"{name} must be finite and > 0, got {v!r}")
    bins: tuple[tuple[float, ...], tuple[float, ...]] = (PROBE_BINS, PROBE_BINS)
    if p is not None:
        beats = abs(pilot_frequency - p) * block_samples * dt_tau / (2.0 * math.pi)
        if beats < MIN_BEATS_ONE_SIDED - 1e-9:
            raise ParameterError(
                f"a block of {block_samples} samples holds {beats:.3g} drive-pilot beats; "
                f"at least {MIN_BEATS_ONE_SIDED:g} are needed (longer blocks or a pilot "
                "further from p)")
        bins = probe_bins(beats, pilot_frequency - p)
    return LockinState(k0, float(theta0), int(block_samples), float(pilot_frequency),
                       float(dt_tau), np.zeros((_NFIT, _NFIT)), np.zeros((_NFIT, 2)),
                       np.zeros(2), drive_bins=bins[0], pilot_bins=bins[1], offset=offset,
                       free=_checked_free(free), free_next=_checked_free(free))


def _checked_free(free: tuple[float, float] | None) -> tuple[float, float] | None:
    """``free`` as floats, or None where it is absent or not finite with w > 0, a ≥ 0."""
    if free is None:
        return None
    w, a = float(free[0]), float(free[1])
    return (w, a) if math.isfinite(w) and math.isfinite(a) and w > 0.0 and a >= 0.0 else None


def with_free_oscillation(state: LockinState, w: float, a: float) -> LockinState:
    """``state`` with the sense mode's free oscillation, frequency ``w`` (the effective
    w_eff of the module docstring) decaying at ``a`` = c2/2, for the blocks that start
    from now on (the block in progress keeps the one it started with).

    The sense channel's pilot phasor is then fitted with e^{−a s} cos(w τ) and
    e^{−a s} sin(w τ) beside the regressors of the module docstring (s the τ since the
    block's start): a free oscillation the block starts with (a segment's start-up,
    what a change of the sense stiffness excited before the block) decays within it
    and lies |pp − w| from the pilot, where its decay spreads it into the pilot's bins.
    Non-finite values, w ≤ 0 or a < 0 leave none fitted."""
    return replace(state, free_next=_checked_free((w, a)))


def probe_bins(beats: float, sign: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The noise probes' offsets (drive tone's, pilot's) in frequency bins of a block
    holding ``beats`` drive–pilot beats, the pilot on the ``sign`` side of the drive.

    From :data:`MIN_BEATS` beats on both tones take :data:`PROBE_BINS`, symmetric about
    each (the local density at the tone, a resonant Brownian floor included). In shorter
    blocks the two tones' ±2, ±3 bins would coincide, so each tone takes four probes on
    the side away from the other tone, at the first whole bins from 2 on that are not
    multiples of the beat count: the sense cubic's mixing products (E17) lie at whole
    multiples of |pp − p| from both tones, and a probe on one would read it as noise
    (2 beats: bins 3, 5, 7, 9).
    """
    if beats >= MIN_BEATS - 1e-9:
        return PROBE_BINS, PROBE_BINS
    s = 1.0 if sign >= 0.0 else -1.0
    step = max(round(beats), 2)
    offsets = [o for o in range(2, 4 * step + 2) if o % step][:len(PROBE_BINS)]
    return (tuple(-s * o for o in offsets), tuple(s * o for o in offsets))


@njit(cache=True, nogil=True)
def _accumulate(gram: Real, rhs: Real, sumsq: Real, phi: Real, theta_ch: Real, start: int,
                count: int, theta: float, dth: float, k: int, dt: float, pp: float,
                nblk: int, bins_d: Real, bins_p: Real, theta_out: Real, offset: int,
                free_w: float, free_a: float, n_acc: int
                ) -> float:  # pragma: no cover - compiled
    r = np.zeros(_NFIT)
    nb = bins_d.shape[0]
    keep = theta_out.shape[0] > 0
    for m in range(start, start + count):
        if keep:
            theta_out[m] = theta
        kk = k + m - start
        arg = pp * (kk * dt)
        r[0] = 1.0
        r[1] = math.cos(theta)
        r[2] = math.sin(theta)
        r[3] = math.cos(arg)
        r[4] = math.sin(arg)
        pos = (kk - offset) % nblk
        u = (pos - 0.5 * (nblk - 1)) / nblk
        r[5] = u * r[1]
        r[6] = u * r[2]
        r[7] = u * r[3]
        r[8] = u * r[4]
        frac = 2.0 * math.pi * pos / nblk
        for q in range(nb):
            r[9 + 2 * q] = math.cos(theta + bins_d[q] * frac)
            r[10 + 2 * q] = math.sin(theta + bins_d[q] * frac)
            r[9 + 2 * nb + 2 * q] = math.cos(arg + bins_p[q] * frac)
            r[10 + 2 * nb + 2 * q] = math.sin(arg + bins_p[q] * frac)
        l2 = u * u - 1.0 / 12.0
        r[_SHAPE] = l2 * r[1]
        r[_SHAPE + 1] = l2 * r[2]
        r[_MIX] = math.cos(2.0 * theta - arg)
        r[_MIX + 1] = math.sin(2.0 * theta - arg)
        r[_MIX + 2] = math.cos(2.0 * arg - theta)
        r[_MIX + 3] = math.sin(2.0 * arg - theta)
        if n_acc > _NREG:  # the sense mode's free oscillation
            decay = math.exp(-free_a * (pos * dt))
            r[_FREE] = decay * math.cos(free_w * (kk * dt))
            r[_FREE + 1] = decay * math.sin(free_w * (kk * dt))
        x0 = phi[m]
        x1 = theta_ch[m]
        for i in range(n_acc):
            for j in range(i, n_acc):  # the upper triangle (mirrored in _finish)
                gram[i, j] += r[i] * r[j]
            rhs[i, 0] += r[i] * x0
            rhs[i, 1] += r[i] * x1
        sumsq[0] += x0 * x0
        sumsq[1] += x1 * x1
        theta += dth
    return theta


def _solve(st: LockinState, n_reg: int) -> tuple[Real, Real]:
    """The least-squares solution over the first ``n_reg`` regressors and the diagonal
    of their G⁻¹."""
    upper = np.triu(st.gram[:n_reg, :n_reg])
    gram = upper + np.triu(upper, 1).T
    sol = np.linalg.solve(gram, st.rhs[:n_reg])
    g_inv = np.diag(np.linalg.inv(gram))
    return np.asarray(sol, dtype=np.float64), np.asarray(g_inv, dtype=np.float64)


#: The sense channel's pilot rows (Cp, Sp, Cp', Sp') and its pilot's noise probes.
_PILOT_ROWS = np.r_[3, 4, 7, 8, _SB + 2 * len(_BINS):_SB + 4 * len(_BINS)]


#: A fitted free oscillation whose amplitude squared exceeds this many times its
#: variance (χ² of 2 degrees of freedom: 1 in 10⁴ from noise alone) is taken as there:
#: its fit then gives the pilot phasor; below, the fit without it, which has less noise.
FREE_EVIDENCE_CHI2 = 18.4


def _free_evident(sol: Real, g_inv: Real) -> bool:
    """Whether the free oscillation's coefficients of the sense channel's fit ``sol``
    (diagonal of G⁻¹ ``g_inv``) stand out of the noise its pilot probes measure."""
    rows = np.r_[_PILOT_ROWS, _FREE, _FREE + 1]
    if not (np.all(np.isfinite(sol[rows])) and np.all(g_inv[rows] > 0.0)):
        return False  # a free oscillation the block cannot tell from its tones
    probes = slice(_SB + 2 * len(_BINS), _SB + 4 * len(_BINS))
    noise = float(np.mean(sol[probes] ** 2 / g_inv[probes]))
    signal = sum(float(sol[i] ** 2 / g_inv[i]) for i in (_FREE, _FREE + 1))
    return signal > FREE_EVIDENCE_CHI2 * noise


def _finish(st: LockinState) -> BlockPhasors:
    n = st.block_samples
    sol, g_inv = _solve(st, _NREG)
    # the sense pilot phasor from the fit that also holds the free oscillation; the
    # other coefficients from the one without it (they keep their noise)
    sol_s, g_inv_s = sol[:, 1].copy(), g_inv.copy()
    if st.free is not None:
        try:
            full, full_inv = _solve(st, _NFIT)
        except np.linalg.LinAlgError:  # singular: the free oscillation on a tone
            full, full_inv = np.zeros((_NFIT, 2)), np.full(_NFIT, -1.0)
        if _free_evident(full[:, 1], full_inv):
            sol_s[_PILOT_ROWS] = full[_PILOT_ROWS, 1]
            g_inv_s[_PILOT_ROWS] = full_inv[_PILOT_ROWS]
    sol = np.column_stack((sol[:, 0], sol_s))
    nb = len(_BINS)
    probes = (slice(_SB, _SB + 2 * nb), slice(_SB + 2 * nb, _SB + 4 * nb))
    covs: list[Real] = []
    for ch, gi in enumerate((g_inv, g_inv_s)):
        # σ² of each tone from its probes, each over its own (G⁻¹)_jj; × (G⁻¹) of the
        # tone's centre coefficients (rows 1, 2 and 3, 4)
        s2 = [float(np.mean(sol[sl, ch] ** 2 / gi[sl])) for sl in probes]
        covs.append(np.diag([s2[0] * gi[1], s2[0] * gi[2],
                             s2[1] * gi[3], s2[1] * gi[4]]).astype(np.float64))
    rate_factor = (float((g_inv[5] + g_inv[6]) / (g_inv[1] + g_inv[2])),
                   float((g_inv_s[7] + g_inv_s[8]) / (g_inv_s[3] + g_inv_s[4])))
    k_start = st.k - n
    span = n * st.dt_tau

    def phasor(row: int, ch: int, scale: float = 1.0) -> complex:
        return complex(sol[row, ch], -sol[row + 1, ch]) * scale

    b_phi, b_theta, z_theta = phasor(1, 0), phasor(1, 1), phasor(3, 1)
    db_phi, db_theta, dz_theta = phasor(5, 0), phasor(5, 1), phasor(7, 1)
    return BlockPhasors(
        k_start=k_start, n=n, tau_mid=(k_start + 0.5 * (n - 1)) * st.dt_tau,
        b_phi=b_phi, b_theta=_centre(b_theta, db_theta, b_phi, db_phi),
        z_phi=phasor(3, 0), z_theta=_centre(z_theta, dz_theta),
        cov_drive=covs[0], cov_sense=covs[1], p=st.p_sum / n,
        b_phi_rate=db_phi * (1.0 / span), b_theta_rate=db_theta * (1.0 / span),
        z_phi_rate=phasor(7, 0, 1.0 / span), z_theta_rate=dz_theta * (1.0 / span),
        span_tau=span, rate_factor=rate_factor, drive_bins=st.drive_bins,
        pilot_bins=st.pilot_bins)


#: The curvature correction is applied only while a phasor moves by less than this
#: fraction of itself over a block (the quadratic expansion of (E10), (E12) holds).
_CURVE_MAX_REL = 0.2


def _centre(c0: complex, c1: complex, carrier: complex = 1.0 + 0j,
            carrier_c1: complex = 0j) -> complex:
    """A sense phasor at the block centre from the fit's block mean ``c0`` and change
    over the block ``c1`` (the u-coefficient), by its curvature (E10), (E12).

    The sense response is f = carrier · h with h = K/D(τ) (a dynamic stiffness D that
    drifts linearly: σ2, c2 or p moving) and a carrier (the drive phasor Bφ for Bϑ, the
    pilot force, constant, for Z). Over u ∈ [−½, ½] the linear fit's constant is the
    block mean f0 + f''/24, its u-coefficient f' (u² is orthogonal to u), and
    h'' = 2 h'²/h, so f'' = carrier·2h'²/h + 2 carrier' h': subtracting f''/24 leaves
    the value at the centre (a (ΔD/D)²/12 bias otherwise, which the large quadrature
    turns into a rate error under a temperature ramp).
    """
    if c0 == 0 or carrier == 0 or abs(c1) > _CURVE_MAX_REL * abs(c0):
        return c0
    h0 = c0 / carrier
    h1 = (c1 - carrier_c1 * h0) / carrier
    f2 = carrier * 2.0 * h1 * h1 / h0 + 2.0 * carrier_c1 * h1
    return c0 - f2 / 24.0


def lockin_step(state: LockinState, drive: Real, sense: Real, p: float,
                theta_out: Real | None = None) -> tuple[LockinState, list[BlockPhasors]]:
    """Feed one chunk (drive and sense samples, drive frequency ``p``); return the new
    state and the blocks completed in it (state in, state out: chunking never changes the
    output). ``theta_out``, if given (as long as the chunk), receives the drive phase θ
    the lock-in used at each sample."""
    phi = np.ascontiguousarray(drive, dtype=np.float64)
    sense_arr = np.ascontiguousarray(sense, dtype=np.float64)
    if phi.shape != sense_arr.shape or phi.ndim != 1:
        raise ParameterError("drive and sense must be 1-d arrays of the same length")
    if not (math.isfinite(p) and p > 0.0):
        raise ParameterError(f"p must be finite and > 0, got {p!r}")
    gram, rhs, sumsq = state.gram.copy(), state.rhs.copy(), state.sumsq.copy()
    k, theta, p_sum = state.k, state.theta, state.p_sum
    free = state.free
    n_blk = state.block_samples
    done: list[BlockPhasors] = []
    pos = 0
    total = phi.shape[0]
    keep = np.empty(0) if theta_out is None else theta_out
    if keep.shape[0] not in (0, total):
        raise ParameterError("theta_out must be as long as the chunk")
    while pos < total:
        take = min(n_blk - (k - state.offset) % n_blk, total - pos)
        w, a = free if free is not None else (0.0, 0.0)
        theta = _accumulate(gram, rhs, sumsq, phi, sense_arr, pos, take, theta,
                            p * state.dt_tau, k, state.dt_tau, state.pilot_frequency, n_blk,
                            np.array(state.drive_bins), np.array(state.pilot_bins), keep,
                            state.offset, w, a, _NREG if free is None else _NFIT)
        k += take
        pos += take
        p_sum += p * take
        if (k - state.offset) % n_blk == 0:
            full = replace(state, k=k, theta=theta, gram=gram, rhs=rhs, sumsq=sumsq,
                           p_sum=p_sum, free=free)
            done.append(_finish(full))
            gram, rhs, sumsq = np.zeros_like(gram), np.zeros_like(rhs), np.zeros_like(sumsq)
            theta = math.fmod(theta, 2.0 * math.pi)
            p_sum = 0.0
            free = state.free_next  # the next block's free oscillation
    return (replace(state, k=k, theta=theta, gram=gram, rhs=rhs, sumsq=sumsq, p_sum=p_sum,
                    free=free), done)


@dataclass(frozen=True)
class SenseEstimate:
    """σ2, c2 and Q identified from one block's pilot response, with standard deviations."""

    sigma2: float
    sigma2_std: float
    c2: float
    c2_std: float
    q_factor: float
    q_factor_std: float


def pilot_softening(b_theta: complex, z_theta: complex, alpha2: float) -> float:
    """The cubic's softening of the sense spring as the pilot tone sees it:
    w² − w_eff² = (3/2) α2 |Bϑ|² + ¾ α2 |Z|² (harmonic balance of −α2 ϑ³ at pp: the
    drive-frequency motion's cross term and the pilot's own)."""
    return alpha2 * (1.5 * abs(b_theta) ** 2 + 0.75 * abs(z_theta) ** 2)


def identify_sense(block: BlockPhasors, tone: PilotTone, alpha2: float = 0.0,
                   coupling: complex = 0j) -> SenseEstimate:
    """σ2, c2, Q from the pilot phasor Z of ``block`` (E10); see the module docstring.

    ``coupling`` is G12(pp) = kq + i pp (1 − j4) ωz, the drive's forcing of the sense
    mode at the pilot frequency (current estimates): the pilot also moves the gimbal
    (through j3 kq ϑ and the Coriolis term of (10)), and that motion (the drive phasor at
    pp, ``z_phi``) forces the sense back. The sense equation at pp is then

        (2i pp + c2) Ż + D2(pp) Z = F − G12 z_phi,

    so Y = (F − G12 z_phi − (2i pp + c2) Ż)/Z (E10). Without it σ2 is biased by about
    −Re(j3 kq²/D1(pp))/2, D1 the drive mode's dynamic stiffness at pp.

    Raises
    ------
    ParameterError
        If the pilot response is zero or implies w_eff² <= 0 or c2 <= 0 (no pilot in the
        signal, or the wrong tone).
    """
    z = block.z_theta
    if z == 0:
        raise ParameterError("no pilot response in the sense signal")
    pp = tone.frequency
    f0 = tone.force - coupling * block.z_phi
    # the envelope term (2i pp + c2) Ż: c2 from the pass without it (c2 ≪ 2 pp)
    c2_0 = ((f0 - 2j * pp * block.z_theta_rate) / z).imag / pp
    f = f0 - (2j * pp + c2_0) * block.z_theta_rate
    y = f / z  # (E10): Y = w_eff² − pp² + i c2 pp
    wsq = y.real + pp * pp + pilot_softening(block.b_theta, z, alpha2)
    c2 = y.imag / pp
    if wsq <= 0.0 or c2 <= 0.0:
        raise ParameterError(f"pilot response implies w² = {wsq:.3g}, c2 = {c2:.3g}: "
                             "no usable pilot tone in the sense signal")
    w = math.sqrt(wsq)
    # dY = −(F/Z²) dZ, Z = Cp − i Sp: Jacobian of (Re Y, Im Y) in (Cp, Sp)
    g = -f / (z * z)
    jac = np.array([[g.real, g.imag], [g.imag, -g.real]])
    cov_y = jac @ block.cov_sense[2:, 2:] @ jac.T
    if math.isfinite(block.span_tau):  # the noise of Ż through −(2i pp + c2) Ż/Z
        cov_y += np.eye(2) * abs((2j * pp + c2_0) / z) ** 2 * block.rate_variance(1, 1)
    var_s2 = cov_y[0, 0] / (4.0 * wsq)  # σ2 = sqrt(Re Y + …) − 1
    var_c2 = cov_y[1, 1] / (pp * pp)
    q = w / c2
    # Q = w/c2: ∂Q/∂σ2 = 1/c2, ∂Q/∂c2 = −w/c2², cov(σ2, c2) = cov_y[0,1]/(2w pp)
    cov_sc = cov_y[0, 1] / (2.0 * w * pp)
    var_q = var_s2 / c2**2 + var_c2 * w**2 / c2**4 - 2.0 * cov_sc * w / c2**3
    return SenseEstimate(sigma2=w - 1.0, sigma2_std=math.sqrt(max(var_s2, 0.0)), c2=c2,
                         c2_std=math.sqrt(max(var_c2, 0.0)), q_factor=q,
                         q_factor_std=math.sqrt(max(var_q, 0.0)))


def sense_rates(block: BlockPhasors, tone: PilotTone, sense: SenseEstimate
                ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The block's own dσ2/dτ and dc2/dτ, each with its variance, from the pilot phasor's
    rate of change: Y = F/Z moves as Ẏ = −Y Ż/Z (E10), so dc2/dτ = Im Ẏ/pp and
    dσ2/dτ = Re Ẏ/(2(1 + σ2)) (the softening's own drift neglected). A check on the
    trends' slopes (:mod:`~gyro_ident.estimator.device.trend`), not a measurement of them."""
    z, pp = block.z_theta, tone.frequency
    nan = (math.nan, math.nan)
    if z == 0 or not math.isfinite(block.span_tau):
        return nan, nan
    y = tone.force / z
    y_dot = -y * block.z_theta_rate / z
    gain2 = abs(y / z) ** 2 * block.rate_variance(1, 1)  # each component of Ẏ
    w = 1.0 + sense.sigma2
    return ((y_dot.real / (2.0 * w), gain2 / (4.0 * w * w)),
            (y_dot.imag / pp, gain2 / (pp * pp)))


def default_block_samples(p: float, pilot_frequency: float, dt_tau: float,
                          beats: float = 8.0) -> int:
    """``beats`` periods of the drive–pilot beat 2π/|pp − p|, in samples (at least 64)."""
    delta = abs(pilot_frequency - p)
    if delta == 0.0:
        raise ParameterError("the pilot must not sit on the drive frequency")
    return max(64, math.ceil(beats * 2.0 * math.pi / (delta * dt_tau)))
