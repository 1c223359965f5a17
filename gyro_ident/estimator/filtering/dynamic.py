"""Dynamic rate estimator: an interacting-multiple-model extended Kalman filter on (D1).

Symbols
-------
==========  ================================================================
x, P        state [Re Θ, Im Θ, ωz, ω̇z, σ2, kq, c2] and covariance
            (:mod:`gyro_ident.estimator.filtering.envelope`)
y, R        measured block sense envelope Θ (2 real) and its variance per
            component (the demodulator's residual variance, floored)
Φ           measured block drive envelope, the input of (D1)
T           τ between two blocks
b           |∂Θ'/∂ωz| = g p |Φ|/|κ| ≈ (1 − j4) a1/2, the rate's gain into Θ'
ωb          rate bandwidth of one model (rad per unit τ); c2/2 is the mechanical one
q           spectral density of the white ω̈z of a model, q = ωb⁶ R T/b² (D7)
μ           model probabilities; Π the Markov switching matrix per step
λ           innovation consistency of the mixture (D8)
μ_c, s_c    change detector (D10): restart threshold of μ_0 and probability share
ω̈z          the mixture's ω̇z differenced block to block, smoothed (D13)
s, s̄        the models' spread in ωz, Σ μ_j (ωz_j − ωz)², and its running mean (D15)
ε           the drive input's noise over its power, E|n|²/E|Φ|² (D16)
Δ²Φ         second difference of three blocks' drive envelopes (D18)
==========  ================================================================

Why an IMM of extended Kalman filters
-------------------------------------
(D1) is bilinear in the state (σ2·Θ, ωz·Φ), smooth and only mildly nonlinear, so the
EKF's first-order linearisation at the estimate is accurate to the noise level (a UKF
would spend 15 sigma points per model for no gain). A single fixed process noise
cannot be quiet in a constant-rate segment *and* follow a moving rate at tens of times
the mechanical bandwidth; an IMM runs several copies of the same EKF that differ only in
the rate bandwidth ωb (default 0.5, 4 and 40 × c2/2), mixes them by their likelihoods
and publishes the mixture mean and covariance (which includes the spread between the
models, so the std widens by itself while the models disagree, e.g. right after a step).

Tuning in physical terms (D7): for the chain ωz → Θ' with measurement noise density
R T on Θ, a white ω̈z of density q gives a steady-state filter whose rate bandwidth is
ωb = (q b²/(R T))^{1/6} (a third-order Butterworth loop); so q follows from the chosen
ωb and the noise the demodulator measures, block by block. That makes the assumed
motion of ωz scale with the pick-off noise, which it does not: on a quiet device a
sine well inside the fastest model's band moved more than its q allowed. With
``adaptive_q`` each q is scaled by max(1, λ) of (D8) (each ωb by λ^{1/6}, up to the
anti-alias cap): the filter widens where its innovations say the rate moves faster
than assumed. Even so the loop's rate estimate H = (2ωb² s + ωb³)/(s³ + 2ωb s² +
2ωb² s + ωb³) overshoots a sine, by +12 % at ωb/4 (its error 1 − H = −s²(s + 2ωb)/(…)
is ≈ −2 ω̈z/ωb² well inside the band), and the innovations reveal only part of that:
with ``tracking_error`` the published variance adds (2 ω̈z/ωb²)² (D13), ω̈z from the
mixture's ω̇z block to block, smoothed over ``nis_memory_blocks`` (of its square the
noise part, from ω̇z's updates (K S Kᵀ)_ω̇ω̇, taken off), and ωb² =
(3/2) P_ω̇ω̇/P_ωω (the steady-state covariance of the third-order loop:
P_ωω = 3 ωb³ r, P_ω̇ω̇ = 2 ωb⁵ r in units of its measurement noise).

The mixture's covariance holds the models' spread Σ μ_j (x_j − x)² at the block's
probabilities; when the quiet model regains them after the rate moved, the spread
collapses while the error the quiet model took is corrected only at its bandwidth ωb_0.
With ``spread_memory`` the published variance keeps the spread's running mean over
1/(2 ωb_0) where that is the larger (D15).

The drive envelope is an input measured with noise; a rate fitted to a noisy input is
attenuated by 1 − ε, ε = E|n|²/E|Φ|² over (D8)'s memory (errors in variables), which the
innovations do not show. With ``drive_noise_bias`` the published variance adds
(ε/(1 − ε) (|ωz| + 2 std))² (D16): nothing seen at a usable drive SNR, the whole rate
once the drive sinks into the noise. With ``interpolation_error`` it adds
(|ωz| |Δ²Φ|/(8|Φ|))² (D18), the drive envelope's departure from the line between two
blocks that (D5) holds it on (Δ²Φ its second difference, less its noise): a large rate
couples the two modes into a pair whose beat turns the envelope within a block spacing.

After a step the mixing alone returns to the quiet model slowly (while μ_0 is small its
prior is re-mixed from the agile models every block): the change detector (D10)
(:func:`restart_quiet`) restarts the quiet model from the winning model's mean and
covariance, with ω̇z = 0, when it loses decisively while the winner explains the
innovations (λ small), and hands it half the winner's probability.

The algebra is filterpy's ``IMMEstimator`` with its ``KalmanFilter`` update (Joseph
form), plus (D8), (D10), (D13), (D15), (D16) and (D18); it runs here as one numba kernel
per chunk (a test checks it against filterpy step by step), because the Python objects
cost ~1 ms per block.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gyro_ident.arrays import Real
from gyro_ident.estimator.filtering import envelope as env
from gyro_ident.estimator.methods import DEFAULT_RATE_BANDWIDTHS
from gyro_ident.params import GyroParams

__all__ = ["OUT", "DynamicConfig", "DynamicState", "bandwidth_cap", "dynamic_init",
           "dynamic_run", "restart_quiet", "thermal_noise_per_c2", "with_thermal"]



class DynamicConfig(BaseModel):
    """Tuning of the dynamic estimator, in units of the mechanical bandwidth c2/2."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    bandwidths_over_mech: tuple[float, ...] = Field(
        DEFAULT_RATE_BANDWIDTHS, min_length=1, max_length=6,
        description="rate bandwidth ωb of each IMM model, in units of c2/2 (D7)")
    model_prior: tuple[float, ...] | None = Field(
        None, min_length=1, max_length=6,
        description="stationary probability π of each model (D9): where the mixture "
                    "returns when the data do not tell the models apart; default 0.97 for "
                    "the quietest, the other 0.03 falling by 5× per model "
                    "((0.97, 0.025, 0.005) for three)")
    dwell_over_sense_tc: float = Field(
        8.0, gt=0.0, description="time scale of the switching (D9), in units of 2/c2")
    sigma2_std0: float = Field(1e-3, ge=0.0, description="prior std of σ2 around the "
                                                         "parameters' value")
    sigma2_drift: float = Field(1e-5, ge=0.0, description="σ2 random walk: std per 2/c2")
    quadrature_std0: float = Field(0.0, ge=0.0, description="prior std of kq (0: held)")
    damping_std0_rel: float = Field(0.0, ge=0.0, description="prior std of c2 / c2 (0: held)")
    model_noise_rel: float = Field(
        1e-5, ge=0.0, description="process noise on Θ, relative to |Θ|, per √(2/c2): "
                                  "what (D1) omits on the full equations")
    thermal_variance_rad2: float = Field(
        0.0, ge=0.0, le=1.0, allow_inf_nan=False,
        description="θ1 of (E5) (kB T/k11, rad²): the device's Brownian force noise "
                    "enters (D1) as process noise c2 θ1/(j3 p²) on each component of Θ "
                    "(D12); 0: none. gyro-sim reports its own (ParamsMessage)")
    r_floor_rel: float = Field(1e-6, ge=0.0, description="R ≥ (r_floor_rel·|Θ|)²")
    omega_std0_rel: float = Field(1.0, gt=0.0, description="prior std of ωz / |first value|")
    omega_std0: float = Field(
        3e-3, ge=0.0, description="prior std of ωz at least this (dimensionless, × ω1 in "
        "rad/s): the rate the paper's averaging holds to 1 % (docs/validity.md); a cold "
        "start's first block, its sense still at rest, reads no rate")
    nis_memory_blocks: float = Field(
        5.0, ge=1.0, description="memory of the innovation consistency λ (D8), blocks")
    settle_std_rel: float = Field(
        0.05, gt=0.0, description="'settling' while std(ωz) exceeds this × |ωz|")
    transient_ratio: float = Field(
        0.01, gt=0.0, description="'transient' when |Θ'| > this × (c2/2)|Θ| and significant")
    change_mu: float = Field(
        0.05, ge=0.0, lt=0.5,
        description="change detector (D10): when the quiet model's probability falls below "
                    "this, it restarts from the most probable model's mean and covariance "
                    "(0: off)")
    change_arm_mu: float = Field(
        0.2, gt=0.0, lt=1.0,
        description="(D10) is armed while the quiet model's probability exceeds this")
    change_restarts: int = Field(
        3, ge=1, le=100, description="(D10): restarts allowed per departure from a "
                                     "constant rate (re-armed when the quiet model wins)")
    change_lambda_max: float = Field(
        3.0, gt=0.0, description="(D10) restarts only while λ of (D8) is below this (the "
                                 "winning model explains the innovations)")
    change_share: float = Field(
        0.65, ge=0.0, le=1.0,
        description="(D10): the fraction of the winning model's probability handed to the "
                    "restarted quiet model")
    adaptive_q: bool = Field(
        True, description="(D7): scale each model's q by max(1, λ) of (D8), its bandwidth "
                          "by λ^(1/6) up to the anti-alias cap: where the rate moves faster "
                          "than the models' noise-derived q says (a sine near a model's "
                          "bandwidth, a noise-free device) the filter widens and its std "
                          "with it")
    spread_memory: bool = Field(
        True, description="(D15): the published variance keeps the running mean of the "
                          "models' spread in ωz over 1/(2 ωb) of the quiet model, where it "
                          "exceeds the spread at the block's probabilities (a model that "
                          "regains its probability after a motion corrects the error it "
                          "took at its own bandwidth)")
    drive_noise_bias: bool = Field(
        True, description="(D16): add to the published variance the attenuation a rate "
                          "fitted to the noisy drive envelope takes (errors in variables): "
                          "ε/(1 − ε) (|ωz| + 2 std), ε = E|n|²/E|Φ|² of the drive input over "
                          "(D8)'s memory (a drive near the noise floor reads a rate too small)")
    interpolation_error: bool = Field(
        True, description="(D18): add to the published variance |ωz| |Δ²Φ|/(8|Φ|), the "
                          "drive envelope's departure from the line (D5) holds it to between "
                          "two blocks (Δ²Φ its second difference over (D8)'s memory, less "
                          "its noise, or its coherent product with its value three steps "
                          "back): an envelope that turns within a block spacing, as the two "
                          "modes of a large rate beat")
    tracking_error: bool = Field(
        True, description="(D13): add the rate estimate's own tracking error, 2 ω̈z/ωb² "
                          "of a third-order loop, to its published variance (a sine near "
                          "the fastest model's bandwidth is overshot by it)")

    @field_validator("bandwidths_over_mech")
    @classmethod
    def _positive(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(b) and b > 0 for b in v):
            raise ValueError("every bandwidth must be finite and > 0")
        return tuple(sorted(v))

    @field_validator("model_prior")
    @classmethod
    def _weights(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and not all(math.isfinite(b) and b > 0 for b in v):
            raise ValueError("every prior weight must be finite and > 0")
        return v

    @model_validator(mode="after")
    def _same_length(self) -> DynamicConfig:
        if self.model_prior is not None and len(self.model_prior) != len(
                self.bandwidths_over_mech):
            raise ValueError("model_prior needs one weight per bandwidth "
                             f"({len(self.bandwidths_over_mech)})")
        if self.change_mu >= self.change_arm_mu:
            raise ValueError("change_mu must be below change_arm_mu")
        return self


def with_thermal(fields: Mapping[str, Any] | None, thermal_variance_rad2: float | None
                 ) -> dict[str, Any] | None:
    """The ``EstimatorConfig.dynamic`` fields with the device's Brownian θ1 (E5) (the
    simulator's or the recording's) unless they give one already; unchanged for None."""
    if thermal_variance_rad2 is None:
        return None if fields is None else dict(fields)
    out = dict(fields or {})
    out.setdefault("thermal_variance_rad2", float(thermal_variance_rad2))
    return out


#: Output columns of :func:`dynamic_run` (one row per block).
OUT = {name: i for i, name in enumerate((
    "omega_z", "var_omega_z", "sigma2", "var_sigma2", "omega_z_dot", "transient_ratio",
    "transient_nis", "nis_lambda", "kq", "c2", "mu_quiet", "theta_re", "theta_im",
    "omega_z_ddot", "tracking_std"))}
_N_OUT = len(OUT)

#: Configuration vector layout passed to the kernel.
(_K_DWELL, K_S2DRIFT, _K_MODEL, _K_RFLOOR, _K_C2REF, _K_NISMEM, _K_CHMU, _K_CHSHARE, _K_CHARM,
 _K_CHN, _K_CHLAM, _K_THERMAL, K_CONSIDER, _K_ADAPT, K_WBMAX, _K_TRACK, _K_SPREAD,
 _K_EIV, _K_INTERP) = range(19)

#: (D16) holds the attenuation 1 − ε of a noisy drive input up to ε = this (a drive in
#: the noise: the published std is then 99 × the rate estimate and its own std).
EIV_EPS_MAX = 0.99


@dataclass(frozen=True)
class DynamicState:
    """IMM state after the last block: per-model means and covariances, probabilities,
    and the last block's time and drive envelope."""

    xs: Real  # (M, 7)
    ps: Real  # (M, 7, 7)
    mu: Real  # (M,)
    prev: Real  # [τ, Re Φ, Im Φ, var Φ per component] of the last block, λ of (D8),
    #             the change detector's arming (D10), the mixture's ω̇z after the last
    #             block and its smoothed rate of change ω̈z (D13), the running mean of
    #             the models' spread in ωz (D15), the running means of the drive
    #             input's noise E|n|² and of its |Φ|² (D16); for (D18) Φ two blocks
    #             back, the count of second differences (−2 → 3), the running means of
    #             |Δ²Φ|² and of its noise 12 var Φ, the last three Δ²Φ and the running
    #             means of Re Δ²Φ_k Δ²Φ̄_{k−3} and |Δ²Φ_k||Δ²Φ_{k−3}|
    n_blocks: int = 1
    #: d/dτ of σ2, kq, c2 between pilot injections (D11): the kernel moves them on
    drift: Real = field(default_factory=lambda: np.zeros(3))


def model_constants(prm: GyroParams) -> Real:
    """Constants of (D1) for the device."""
    return np.asarray(env.constants(prm.p, prm.j4, prm.alpha2), dtype=np.float64)


def thermal_noise_per_c2(thermal_variance_rad2: float, prm: GyroParams) -> float:
    """The Brownian process noise of (D12) on each component of Θ, per unit c2:
    θ1/(j3 p²), capped at 1 rad² (⟨ϑ²⟩; a hostile j3 → 0 must not overflow the filter)."""
    if not (prm.j3 > 0.0 and prm.p > 0.0):
        return 0.0
    return min(thermal_variance_rad2 / (prm.j3 * prm.p * prm.p), 1.0)  # (D12)


def config_vector(cfg: DynamicConfig, prm: GyroParams) -> Real:
    """The kernel's tuning vector (see ``_K_*``)."""
    tc = 2.0 / prm.c2 if prm.c2 > 0 else 1e12
    thermal = thermal_noise_per_c2(cfg.thermal_variance_rad2, prm)  # × the filter's c2
    return np.array([cfg.dwell_over_sense_tc * tc, cfg.sigma2_drift**2 / tc,
                     cfg.model_noise_rel**2 / tc, cfg.r_floor_rel, prm.c2,
                     1.0 / cfg.nis_memory_blocks, cfg.change_mu, cfg.change_share,
                     cfg.change_arm_mu, float(cfg.change_restarts),
                     cfg.change_lambda_max, thermal, 0.0, float(cfg.adaptive_q), math.inf,
                     float(cfg.tracking_error), float(cfg.spread_memory),
                     float(cfg.drive_noise_bias), float(cfg.interpolation_error)],
                    dtype=np.float64)


def model_prior(cfg: DynamicConfig) -> Real:
    """Stationary model probabilities π of (D9), normalised."""
    m = len(cfg.bandwidths_over_mech)
    if cfg.model_prior is not None:
        w: Real = np.array(cfg.model_prior, dtype=np.float64)
    elif m == 1:
        w = np.ones(1)
    else:
        rest = 0.2 ** np.arange(m - 1)
        w = np.concatenate(([0.97], 0.03 * rest / rest.sum()))
    out: Real = w / w.sum()
    return out


#: A model's rate bandwidth is capped at this fraction of the output's Nyquist frequency.
ANTI_ALIAS_FRACTION = 0.5


def bandwidths(cfg: DynamicConfig, prm: GyroParams, output_interval_tau: float | None = None,
               ) -> Real:
    """ωb of each model in rad per unit τ.

    With ``output_interval_tau`` (τ between two published estimates) every ωb is capped at
    ``ANTI_ALIAS_FRACTION`` × π/``output_interval_tau``: the published samples of a wider
    filter would alias rate and pick-off noise above the output's Nyquist frequency into
    the band (a 200 Hz white rate input read out every 40 ms had 1.9× its Allan deviation).
    """
    wb: Real = np.array(cfg.bandwidths_over_mech, dtype=np.float64) * (0.5 * prm.c2)
    return np.minimum(wb, bandwidth_cap(output_interval_tau))


def bandwidth_cap(output_interval_tau: float | None) -> float:
    """The largest rate bandwidth, rad per unit τ, that published samples
    ``output_interval_tau`` apart carry without aliasing: ``ANTI_ALIAS_FRACTION`` × their
    Nyquist frequency (inf without an interval). The adaptive q of (D7) stays below it."""
    if output_interval_tau is None or not output_interval_tau > 0:
        return math.inf
    return ANTI_ALIAS_FRACTION * math.pi / output_interval_tau


def dynamic_init(
    cfg: DynamicConfig, prm: GyroParams, tau: float, phi: complex, var_phi: float,
    theta: complex, var_theta: float, omega_z0: float,
    output_interval_tau: float | None = None,
) -> DynamicState:
    """A filter started at the first block of a segment (the prior of ω̇z from the
    fastest model's bandwidth, capped as the run caps it: :func:`bandwidths` with
    ``output_interval_tau``)."""
    n = env.N_STATE
    m = len(cfg.bandwidths_over_mech)
    x = np.zeros(n)
    x[0], x[1] = theta.real, theta.imag
    wz0 = omega_z0 if math.isfinite(omega_z0) else 0.0
    x[env.I_OMEGA] = wz0
    x[env.I_SIGMA2] = prm.sigma2
    x[env.I_KQ] = prm.kq  # the device's quadrature stiffness, if the parameters give it
    x[env.I_C2] = prm.c2
    s_wz = max(cfg.omega_std0_rel * abs(wz0), cfg.omega_std0, 1e-12)
    wb = float(bandwidths(cfg, prm, output_interval_tau)[-1])
    p0 = np.zeros((n, n))
    # products, not ** 2: a float power raises on overflow, a product gives inf (a
    # forged chunk of huge values then poisons the segment instead of raising)
    floor = cfg.r_floor_rel * abs(theta)
    r = max(var_theta, floor * floor, 1e-18 * abs(phi) * abs(phi), 1e-150)
    p0[0, 0] = p0[1, 1] = r
    p0[env.I_OMEGA, env.I_OMEGA] = s_wz * s_wz
    p0[env.I_OMEGA_DOT, env.I_OMEGA_DOT] = (s_wz * wb) * (s_wz * wb)
    p0[env.I_SIGMA2, env.I_SIGMA2] = cfg.sigma2_std0**2
    p0[env.I_KQ, env.I_KQ] = cfg.quadrature_std0**2
    p0[env.I_C2, env.I_C2] = (cfg.damping_std0_rel * prm.c2) ** 2
    return DynamicState(
        xs=np.repeat(x[None, :], m, axis=0), ps=np.repeat(p0[None, :, :], m, axis=0),
        mu=np.full(m, 1.0 / m),
        prev=np.array([tau, phi.real, phi.imag, var_phi, 1.0, 0.0, 0.0, 0.0, 0.0, var_phi,
                       phi.real * phi.real + phi.imag * phi.imag, phi.real, phi.imag, -2.0,
                       0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


def dynamic_run(
    st: DynamicState, blocks: Real, consts: Real, kcfg: Real, wb: Real, prior: Real,
) -> tuple[DynamicState, Real]:
    """Run the IMM over ``blocks`` (rows: τ, Re Φ, Im Φ, Re Θ, Im Θ, var Φ, var Θ).

    Returns the new state and one output row per block (columns :data:`OUT`).
    The state passed in is not modified.
    """
    xs, ps, mu, prev = st.xs.copy(), st.ps.copy(), st.mu.copy(), st.prev.copy()
    out = np.empty((blocks.shape[0], _N_OUT))
    drift = np.ascontiguousarray(st.drift, dtype=np.float64)
    _imm_kernel(xs, ps, mu, prev, np.ascontiguousarray(blocks), consts, kcfg, wb, prior,
                drift, out)
    return DynamicState(xs=xs, ps=ps, mu=mu, prev=prev,
                        n_blocks=st.n_blocks + blocks.shape[0], drift=st.drift), out


@numba.njit(cache=True, nogil=True)
def _mean(xs: Real, w: Real, x: Real) -> None:  # pragma: no cover - jitted
    """Mixture mean Σ w_i x_i."""
    m = xs.shape[0]
    n = env.N_STATE
    x[:] = 0.0
    for i in range(m):
        for a in range(n):
            x[a] += w[i] * xs[i, a]


@numba.njit(cache=True, nogil=True)
def _combine(xs: Real, ps: Real, w: Real, x: Real, p: Real, dev: Real) -> None:  # pragma: no cover
    """Mixture mean and covariance Σ w_i (P_i + (x_i − x)(x_i − x)ᵀ).

    The P_i are symmetric: the upper triangle is summed and mirrored. ``dev`` is scratch
    of the shape of ``xs`` (it receives x_i − x).
    """
    m = xs.shape[0]
    n = env.N_STATE
    _mean(xs, w, x)
    for i in range(m):
        for a in range(n):
            dev[i, a] = xs[i, a] - x[a]
    p[:, :] = 0.0
    for i in range(m):
        wi = w[i]
        for a in range(n):
            da = dev[i, a]
            for b in range(a, n):
                p[a, b] += wi * (ps[i, a, b] + da * dev[i, b])
    for a in range(n):
        for b in range(a + 1, n):
            p[b, a] = p[a, b]


@numba.njit(cache=True, nogil=True)
def _predict_cov(fmat: Real, p: Real, qmat: Real, tmp: Real, out: Real) -> None:  # pragma: no cover
    """P⁻ = F P Fᵀ + Q into ``out``, F of :func:`env.linearise`.

    F is the identity's beyond its first ``env.N_MOVED`` rows: only those rows of F P are
    formed (into ``tmp``), and P⁻ differs from P + Q only in their rows and columns.
    """
    n = env.N_STATE
    nm = env.N_MOVED
    for a in range(nm):
        for b in range(n):
            v = 0.0
            for c in range(n):
                v += fmat[a, c] * p[c, b]
            tmp[a, b] = v
    for a in range(n):
        for b in range(a, n):
            if b < nm:
                v = qmat[a, b]
                for c in range(n):
                    v += tmp[a, c] * fmat[b, c]
            elif a < nm:
                v = qmat[a, b] + tmp[a, b]
            else:
                v = qmat[a, b] + p[a, b]
            out[a, b] = v
            out[b, a] = v


@numba.njit(cache=True, nogil=True)
def restart_quiet(xs: Real, ps: Real, mu: Real, threshold: float, share: float, arm: float,
                  n_max: float, armed: Real, consistent: bool) -> bool:  # pragma: no cover - jitted
    """Change detector (D10) on the model probabilities ``mu`` (after the update).

    While the quiet model 0 wins (μ_0 > ``arm``) the detector is armed with ``n_max``
    restarts (``armed[0]``, the count left). If one is left, μ_0 < ``threshold`` and the
    innovations are ``consistent`` (λ of (D8) small: the winner explains the data), it is
    spent and model 0 restarts from the most probable model w:
    x_0 = x_w and P_0 = P_w, except that ω̇z = 0 with the quiet model's own variance and no
    correlation (the hypothesis of a new constant-rate segment); it takes
    ``share`` of w's probability (μ_0 += share μ_w, μ_w −= share μ_w). Returns whether it
    restarted.
    """
    m = mu.shape[0]
    if mu[0] > arm:
        armed[0] = n_max
    if m < 2 or armed[0] < 1.0 or not mu[0] < threshold or not consistent:
        return False
    armed[0] -= 1.0
    w = 1
    for j in range(2, m):
        if mu[j] > mu[w]:
            w = j
    hold = ps[0, env.I_OMEGA_DOT, env.I_OMEGA_DOT]
    xs[0, :] = xs[w, :]
    ps[0, :, :] = ps[w, :, :]
    xs[0, env.I_OMEGA_DOT] = 0.0
    ps[0, env.I_OMEGA_DOT, :] = 0.0
    ps[0, :, env.I_OMEGA_DOT] = 0.0
    ps[0, env.I_OMEGA_DOT, env.I_OMEGA_DOT] = hold
    moved = share * mu[w]
    mu[0] += moved
    mu[w] -= moved
    return True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _drive_noise_bias(prev: Real, phim: complex, var_phim: float, alpha: float, wz: float,
                      var_pub: float, on: bool) -> float:  # pragma: no cover - jitted
    """(D16): the variance to add for the attenuation of a rate fitted to the noisy drive
    input Φm (E|n|² = 2 var Φm): 1 − ε, ε = E|n|²/E|Φm|² over (D8)'s memory ``alpha``
    (errors in variables). The truth is then up to (|ωz| + 2 std)/(1 − ε). Moves the
    running means prev[9], prev[10] on; 0 unless ``on``."""
    prev[9] += alpha * (2.0 * var_phim - prev[9])
    prev[10] += alpha * (phim.real * phim.real + phim.imag * phim.imag - prev[10])
    if not on:
        return 0.0
    eps = prev[9] / prev[10] if prev[10] > 0.0 else EIV_EPS_MAX
    eps = min(eps, EIV_EPS_MAX) if math.isfinite(eps) else EIV_EPS_MAX
    bias = eps / (1.0 - eps) * (abs(wz) + 2.0 * math.sqrt(max(var_pub, 0.0)))
    return bias * bias


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _interpolation_error(prev: Real, phi: complex, var_phi: float, alpha: float, wz: float,
                         on: bool) -> float:  # pragma: no cover - jitted
    """(D18): the variance to add for the drive envelope's departure from the line (D5)
    holds it on between two blocks, |ωz| |Δ²Φ|/(8|Φ|) (a curve's midpoint is off its
    chord by |Δ²Φ|/8): an envelope that turns within a block spacing, as the two modes a
    large rate couples beat.

    Of |Δ²Φ|², smoothed over (D8)'s memory ``alpha``, the noise's 12 var Φ and 3 std of
    its estimate are taken off; var Φ also holds the envelope's variation within a block,
    so the product of Δ²Φ with its value three steps back (no block in common: white noise
    has no part in it) counts too where it is coherent, at least half the product of their
    magnitudes. Moves prev[11] to prev[23] on (``DynamicState.prev``), before prev[1], prev[2]
    take this block's Φ; 0 unless ``on``."""
    d2 = phi - 2.0 * complex(prev[1], prev[2]) + complex(prev[11], prev[12])
    prev[11] = prev[1]
    prev[12] = prev[2]
    if prev[13] >= 0.0:
        prev[14] += alpha * (d2.real * d2.real + d2.imag * d2.imag - prev[14])
        prev[15] += alpha * (12.0 * var_phi - prev[15])
        if prev[13] >= 3.0:
            back = complex(prev[20], prev[21])
            ac = 0.25 * alpha
            prev[22] += ac * ((d2 * back.conjugate()).real - prev[22])
            prev[23] += ac * (abs(d2) * abs(back) - prev[23])
        prev[13] = min(prev[13] + 1.0, 3.0)
    else:  # the segment's first two steps: no second difference yet
        prev[13] += 1.0
    prev[20], prev[21] = prev[18], prev[19]
    prev[18], prev[19] = prev[16], prev[17]
    prev[16], prev[17] = d2.real, d2.imag
    if not on or prev[10] <= 0.0:
        return 0.0
    curv = prev[14] - prev[15] * (1.0 + 3.0 * math.sqrt(2.0 * alpha / (2.0 - alpha)))
    if prev[23] > 0.0 and prev[22] >= 0.5 * prev[23]:
        curv = max(curv, prev[22])
    if curv <= 0.0:
        return 0.0
    sag = abs(wz) * math.sqrt(curv / prev[10]) / 8.0
    return sag * sag


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _imm_kernel(
    xs: Real, ps: Real, mu: Real, prev: Real, blocks: Real, consts: Real, kcfg: Real,
    wb: Real, prior: Real, drift: Real, out: Real,
) -> None:  # pragma: no cover - jitted
    m = xs.shape[0]
    n = env.N_STATE
    consider = kcfg[K_CONSIDER] != 0.0
    p_drive = consts[0]
    j4 = consts[1]
    g = 1.0 - j4
    x0 = np.empty((m, n))
    dev = np.empty((m, n))
    p0 = np.empty((m, n, n))
    xm = np.empty(n)
    pm = np.empty((n, n))
    fmat = np.empty((n, n))
    qmat = np.empty((n, n))
    qc = np.zeros(n)
    tmp = np.empty((n, n))
    work = np.empty((5, n, n))
    fh = np.empty((n, n))
    phi1 = np.empty((n, n))
    xp = np.empty(n)
    pp = np.empty((n, n))
    gain = np.empty((n, 2))
    pri = np.empty((m, 5))  # per model: prior Θ (2) and its covariance (3)
    loglik = np.empty(m)
    jump = np.empty(m)  # per model: variance of ω̇z's update K ν, (K S Kᵀ)_ω̇ω̇ (D13)
    wmix = np.empty(m)
    cbar = np.empty(m)
    f = np.empty(n)
    jac = np.empty((n, n))
    for k in range(blocks.shape[0]):
        tau = blocks[k, 0]
        phi = complex(blocks[k, 1], blocks[k, 2])
        y0 = blocks[k, 3]
        y1 = blocks[k, 4]
        var_phi = blocks[k, 5]
        dt = tau - prev[0]
        if dt <= 0.0:
            dt = 1e-9
        phim = 0.5 * (phi + complex(prev[1], prev[2]))
        # Φ' over the step (D14); none across a step of no length (the first block)
        dphi = (phi - complex(prev[1], prev[2])) / dt if dt > 1e-9 else 0j
        var_phim = 0.25 * (var_phi + prev[3])
        th_mag2 = y0 * y0 + y1 * y1
        # floors: relative to |Θ|; relative to the drive |Φ| (the sense envelope is never
        # known better than 1e-9 of the drive's: below it the update works at the rounding
        # of its covariance, and a noise-free Θ = 0 turned P negative), so that
        # a noise-free, zero-rate input (Θ = 0) keeps S regular and the NIS of (D8) finite;
        # absolute 1e-150 (its square stays a normal double)
        r = max(blocks[k, 6], kcfg[_K_RFLOOR] ** 2 * th_mag2,
                1e-18 * (phi.real * phi.real + phi.imag * phi.imag), 1e-150)
        # --- IMM mixing (D9): Π_ij = s π_j (i ≠ j), Π_ii = 1 − s (1 − π_i)
        s = 1.0 - math.exp(-dt / kcfg[_K_DWELL]) if m > 1 else 0.0
        for j in range(m):
            c = 0.0
            for i in range(m):
                pij = (1.0 - s * (1.0 - prior[i])) if i == j else s * prior[j]
                c += pij * mu[i]
            cbar[j] = c
        for j in range(m):
            for i in range(m):
                pij = (1.0 - s * (1.0 - prior[i])) if i == j else s * prior[j]
                wmix[i] = pij * mu[i] / cbar[j] if cbar[j] > 0.0 else 1.0 / m
            _combine(xs, ps, wmix, x0[j], p0[j], dev)
        # --- one linearisation per block, at the combined estimate of the last block
        _mean(xs, mu, xm)
        env.linearise(xm, phim, dphi, consts, dt, fmat, fh, phi1, work)
        c2 = xm[env.I_C2] if xm[env.I_C2] > 0.0 else kcfg[_K_C2REF]
        kmag2 = c2 * c2 + 4.0 * p_drive * p_drive
        b2 = g * g * p_drive * p_drive * (phim.real**2 + phim.imag**2) / kmag2
        # --- per model: predict (D5)-(D6), update with the block's Θ
        for j in range(m):
            xj = x0[j]
            env.predict_mean(xj, phim, dphi, consts, dt, phi1, xp, f)
            xp[env.I_SIGMA2] += drift[0] * dt  # (D11): the pilot's drift rates
            xp[env.I_KQ] += drift[1] * dt
            xp[env.I_C2] += drift[2] * dt
            wz = xj[env.I_OMEGA]
            q_theta = (g * g * p_drive * p_drive * wz * wz / kmag2) * var_phim * dt + (
                kcfg[_K_MODEL] * th_mag2) + c2 * kcfg[_K_THERMAL]  # (D12)
            qc[0] = q_theta
            qc[1] = q_theta
            wb6 = wb[j] ** 6
            if kcfg[_K_ADAPT] != 0.0 and prev[4] > 1.0:  # adaptive: ωb⁶ × λ, up to the cap
                wb6 = max(min(wb6 * prev[4], kcfg[K_WBMAX] ** 6), wb6)
            q = wb6 * r * dt / max(b2, 1e-300)  # (D7)
            qc[env.I_OMEGA_DOT] = min(q, 1.0 / dt**3)
            qc[env.I_SIGMA2] = kcfg[K_S2DRIFT]
            env.process_noise(fh, fmat, qc, dt, qmat)
            _predict_cov(fmat, p0[j], qmat, tmp, pp)  # P⁻ = F P Fᵀ + Q
            # update with H = [I2 0]: S = P⁻₂₂ + R, K = P⁻Hᵀ S⁻¹
            pri[j, 0] = xp[0]
            pri[j, 1] = xp[1]
            pri[j, 2] = pp[0, 0]
            pri[j, 3] = pp[0, 1]
            pri[j, 4] = pp[1, 1]
            v0 = y0 - xp[0]
            v1 = y1 - xp[1]
            s00 = pp[0, 0] + r
            s11 = pp[1, 1] + r
            s01 = pp[0, 1]
            # floored: a noise-free Θ = 0 leaves S at the rounding level of a PSD matrix
            det = max(s00 * s11 - s01 * s01, r * r, 1e-12 * s00 * s11)
            i00 = s11 / det
            i11 = s00 / det
            i01 = -s01 / det
            nis = v0 * (i00 * v0 + i01 * v1) + v1 * (i01 * v0 + i11 * v1)
            loglik[j] = -0.5 * nis - 0.5 * math.log(det)
            for a in range(n):
                k0 = pp[a, 0] * i00 + pp[a, 1] * i01
                k1 = pp[a, 0] * i01 + pp[a, 1] * i11
                if consider and a >= env.I_SIGMA2:  # (D11): σ2, kq, c2 are not updated
                    k0 = 0.0
                    k1 = 0.0
                xs[j, a] = xp[a] + k0 * v0 + k1 * v1
                gain[a, 0] = k0
                gain[a, 1] = k1
            kd0 = gain[env.I_OMEGA_DOT, 0]
            kd1 = gain[env.I_OMEGA_DOT, 1]
            jump[j] = kd0 * (s00 * kd0 + s01 * kd1) + kd1 * (s01 * kd0 + s11 * kd1)
            # Joseph form (I − KH)P⁻(I − KH)ᵀ + K R Kᵀ
            #   = P⁻ − K H P⁻ − P⁻Hᵀ Kᵀ + K (H P⁻ Hᵀ + R) Kᵀ
            for a in range(n):
                ka0 = gain[a, 0]
                ka1 = gain[a, 1]
                for b in range(a, n):
                    kb0 = gain[b, 0]
                    kb1 = gain[b, 1]
                    v = (pp[a, b] - ka0 * pp[0, b] - ka1 * pp[1, b]
                         - pp[a, 0] * kb0 - pp[a, 1] * kb1
                         + ka0 * (s00 * kb0 + s01 * kb1) + ka1 * (s01 * kb0 + s11 * kb1))
                    ps[j, a, b] = v
                    ps[j, b, a] = v
        # --- innovation of the mixture prior (weights cbar): covariance matching (D8)
        e0 = 0.0
        e1 = 0.0
        for j in range(m):
            e0 += cbar[j] * pri[j, 0]
            e1 += cbar[j] * pri[j, 1]
        a00 = r
        a01 = 0.0
        a11 = r
        for j in range(m):
            d0 = pri[j, 0] - e0
            d1 = pri[j, 1] - e1
            a00 += cbar[j] * (pri[j, 2] + d0 * d0)
            a01 += cbar[j] * (pri[j, 3] + d0 * d1)
            a11 += cbar[j] * (pri[j, 4] + d1 * d1)
        n0 = y0 - e0
        n1 = y1 - e1
        adet = a00 * a11 - a01 * a01
        nis_mix = ((n0 * n0 * a11 - 2.0 * n0 * n1 * a01 + n1 * n1 * a00) / adet
                   if adet > 0.0 else 0.0)  # a singular prior (noise-free, Θ = 0)
        alpha = kcfg[_K_NISMEM]
        prev[4] = (1.0 - alpha) * prev[4] + alpha * 0.5 * nis_mix
        # --- model probabilities
        lmax = -1e308
        for j in range(m):
            if loglik[j] > lmax:
                lmax = loglik[j]
        tot = 0.0
        for j in range(m):
            mu[j] = cbar[j] * math.exp(loglik[j] - lmax)
            tot += mu[j]
        for j in range(m):
            mu[j] = mu[j] / tot if tot > 0.0 else 1.0 / m
            mu[j] = max(mu[j], 1e-12)
        restarted = restart_quiet(xs, ps, mu, kcfg[_K_CHMU], kcfg[_K_CHSHARE],
                                  kcfg[_K_CHARM], kcfg[_K_CHN], prev[5:6],
                                  prev[4] < kcfg[_K_CHLAM])  # (D10)
        _combine(xs, ps, mu, xm, pm, dev)
        # --- outputs; transient test on Θ' of (D1) at the combined estimate
        env.rhs_jacobian(xm, phi, dphi, consts, f, jac)
        d0, d1 = f[0], f[1]
        c00 = 0.0
        c01 = 0.0
        c11 = 0.0
        for a in range(n):
            for b in range(n):
                c00 += jac[0, a] * pm[a, b] * jac[0, b]
                c01 += jac[0, a] * pm[a, b] * jac[1, b]
                c11 += jac[1, a] * pm[a, b] * jac[1, b]
        # the block's drive envelope enters Θ' of (D1) directly: its noise too
        wzm = xm[env.I_OMEGA]
        c2m = xm[env.I_C2] if xm[env.I_C2] > 0.0 else kcfg[_K_C2REF]
        vphi = g * g * p_drive * p_drive * wzm * wzm / (c2m * c2m + 4.0 * p_drive * p_drive)
        c00 += vphi * var_phi
        c11 += vphi * var_phi
        cdet = c00 * c11 - c01 * c01
        tnis = (d0 * d0 * c11 - 2.0 * d0 * d1 * c01 + d1 * d1 * c00) / cdet if cdet > 0 else 0.0
        th = math.sqrt(xm[0] ** 2 + xm[1] ** 2)
        # (D13): the tracking error of the rate estimate, 2 ω̈z/ωb² for a third-order
        # loop, with ωb² = (3/2) P_ω̇ω̇/P_ωω of its steady state and ω̈z the mixture's ω̇z
        # differenced block to block, smoothed over the memory of (D8). Of its square
        # the part the noise explains is taken off: ω̇z moves by its update K ν each
        # block, of variance (K S Kᵀ)_ω̇ω̇ (white innovations), so the smoothed difference
        # carries α/(2 − α) (K S Kᵀ)_ω̇ω̇/T² of noise variance
        wdot = xm[env.I_OMEGA_DOT]
        prev[7] += alpha * ((wdot - prev[6]) / dt - prev[7])
        prev[6] = wdot
        noise = 0.0
        for j in range(m):
            noise += mu[j] * jump[j]
        excess = prev[7] * prev[7] - noise * alpha / ((2.0 - alpha) * dt * dt)
        p_ww = pm[env.I_OMEGA, env.I_OMEGA]
        p_dd = pm[env.I_OMEGA_DOT, env.I_OMEGA_DOT]
        track = 0.0
        if p_dd > 0.0 and excess > 0.0:
            track = (4.0 / 3.0) * math.sqrt(excess) * p_ww / p_dd  # (D13)
        if kcfg[_K_TRACK] == 0.0 or not math.isfinite(track):
            track = 0.0
        out[k, 0] = xm[env.I_OMEGA]
        # (D15): the models' spread in ωz, Σ μ_j (x_j − x)², is in P_ωω at this block's
        # probabilities; a model that regains them carries its error from the blocks it
        # lost and corrects it at its own bandwidth, so the published variance keeps the
        # spread's running mean over 1/(2 ωb_0) where that is the larger. A restart of
        # (D10) gives the quiet model the winner's mean and covariance: nothing inherited
        spread = 0.0
        for j in range(m):
            dj = xs[j, env.I_OMEGA] - xm[env.I_OMEGA]
            spread += mu[j] * dj * dj
        if restarted:
            prev[8] = spread
        prev[8] += (1.0 - math.exp(-2.0 * wb[0] * dt)) * (spread - prev[8])
        held = prev[8] - spread if kcfg[_K_SPREAD] != 0.0 and prev[8] > spread else 0.0
        var_pub = (p_ww + held) * max(1.0, prev[4]) + track * track
        var_pub += _drive_noise_bias(prev, phim, var_phim, alpha, xm[env.I_OMEGA], var_pub,
                                     kcfg[_K_EIV] != 0.0)  # (D16)
        var_pub += _interpolation_error(prev, phi, var_phi, alpha, xm[env.I_OMEGA],
                                        kcfg[_K_INTERP] != 0.0)  # (D18)
        out[k, 1] = var_pub
        out[k, 2] = xm[env.I_SIGMA2]
        out[k, 3] = pm[env.I_SIGMA2, env.I_SIGMA2]
        out[k, 4] = xm[env.I_OMEGA_DOT]
        out[k, 5] = math.sqrt(d0 * d0 + d1 * d1) / (0.5 * c2m * th) if th > 0 else 0.0
        out[k, 6] = tnis
        out[k, 7] = prev[4]
        out[k, 8] = xm[env.I_KQ]
        out[k, 9] = xm[env.I_C2]
        out[k, 10] = mu[0]
        out[k, 11] = xm[0]
        out[k, 12] = xm[1]
        out[k, 13] = prev[7]
        out[k, 14] = track
        prev[0] = tau
        prev[1] = phi.real
        prev[2] = phi.imag
        prev[3] = var_phi

