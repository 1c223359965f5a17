"""The dynamic rate estimator: model (D1), its IMM kernel, and tracking on (10)-(11).

References: the exact linear forced response (closed form), scipy's solve_ivp (an
independent integrator of (10)-(11)), filterpy's IMMEstimator/KalmanFilter (the filter
algebra), and the truth ωz(τ) given to the simulator's compiled full engine.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter
from scipy.integrate import solve_ivp

from gyro_ident.estimator.demodulation.identify import solve_sense
from gyro_ident.estimator.filtering import dynamic as dyn
from gyro_ident.estimator.filtering import envelope as env
from gyro_ident.estimator.methods import METHODS
from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.estimator.state import Method
from gyro_ident.model.slow_flow import msm_initial_state
from gyro_ident.params import GyroParams
from gyro_ident.testing.full_signals import NON_CASE3, Signals, device, full_signals

TC = 2.0 / 5e-4  # sense time constant 2/c2 of SET5 (τ)
W0 = 8e-4


def _feed(sig: Signals, cfg: EstimatorConfig, sizes: typing.Sequence[int] | None = None,
          ) -> list:
    st = initial_state("g")
    out = []
    a = 0
    seq = 0
    rng = iter(sizes) if sizes is not None else None
    while a < sig.tau.size:
        n = next(rng) if rng is not None else 4000
        st, e = step(st, Chunk(gyro_id="g", seq=seq, t0=sig.tau[a], dt=sig.dtau,
                               time_unit="tau", drive=sig.phi[a:a + n],
                               sense=sig.theta[a:a + n]), cfg)
        out += e
        a += n
        seq += 1
    return out


def _arrays(ests: list, sig: Signals) -> tuple[np.ndarray, ...]:
    tau = np.array([e.tau for e in ests])
    w = np.array([e.omega_z for e in ests])
    sd = np.array([e.omega_z_std for e in ests])
    return tau, w, sd, sig.truth_at(tau)


def test_method_choices_have_one_owner() -> None:
    assert typing.get_args(Method) == METHODS and METHODS[0] == "dynamic"
    assert EstimatorConfig.model_fields["method"].default == METHODS[0]


@pytest.mark.parametrize("sigma2,c2,p", [(0.0, 5e-4, 1.0), (3e-4, 2e-4, 1.0 - 1e-5),
                                         (-1e-3, 6e-5, 1.0 + 2e-4)])
def test_fixed_point_is_the_exact_linear_relation(sigma2: float, c2: float, p: float) -> None:
    """(D1) at Θ(w² − p² + i c2 p) = −i g p ωz Φ: Θ' = 0 to rounding, (D5) keeps it, and the
    linear identification −P/2 of identify.py reads ωz back from that Θ."""
    wz, phi = 8e-4, 2.5e-4 * np.exp(-0.3j)
    w = 1.0 + sigma2
    theta = -1j * p * wz * phi / (w * w - p * p + 1j * c2 * p)
    x = np.array([theta.real, theta.imag, wz, 0.0, sigma2, 0.0, c2])
    consts = env.constants(p, 0.0, 0.0)
    d = env.envelope_rate(x, phi, consts)
    assert abs(complex(*d)) <= 1e-15 * abs(theta)
    xp, fmat, _ = env.transition(x, phi, consts, 31.4, np.zeros(env.N_STATE))
    assert np.max(np.abs(xp - x) / np.maximum(np.abs(x), 1e-300)) < 1e-13
    prm = device(sigma2=sigma2).replace(j1=0.0, j2=0.0, j3=1.0, j4=0.0, alpha2=0.0, c2=c2,
                                        sigma1=p - 1.0)
    got, _ = solve_sense(abs(phi), abs(theta), -np.angle(phi) + np.angle(theta), prm,
                         coriolis="linear")
    assert float(got) == pytest.approx(wz, rel=1e-12)  # (1 − j4)ωz = −c2 a2/(a1 cos Δ)
    assert np.allclose(np.diag(fmat)[2:], 1.0)


@pytest.mark.parametrize("nu", [4e-3, -1e-3, 2e-2, 4e-2])
def test_drive_beside_p_forces_with_its_own_velocity(nu: float) -> None:
    """A drive Φ = Φ0 e^{iντ} (its oscillation at p + ν) and the exact steady response
    Θ = Θf e^{iντ} of (11), Θf (w² − (p+ν)² + i c2 (p+ν)) = −i (p+ν) ωz Φ0 (closed form):
    (D1) with Φ' = iνΦ of (D14) and the Θ'' of (D17) gives Θ' = iνΘ to (ν/p)²; without
    Θ'' the first-order (D1) is off by ν/(2p) (its Θ' is iνΘ (κ + iν)/κ, κ = 2ip + c2)."""
    p, c2, sigma2, wz = 0.996, 1e-5, -3.33e-3, 1.3e-4
    phi0 = 1e-2 * np.exp(0.3j)
    w = 1.0 + sigma2
    pv = p + nu
    theta = -1j * pv * wz * phi0 / (w * w - pv * pv + 1j * c2 * pv)
    x = np.array([theta.real, theta.imag, wz, 0.0, sigma2, 0.0, c2])
    got = complex(*env.envelope_rate(x, phi0, env.constants(p, 0.0, 0.0), 1j * nu * phi0))
    exact = 1j * nu * theta
    assert abs(got - exact) <= (nu / p) ** 2 * abs(exact)
    kappa = complex(c2, 2.0 * p)
    first_order = exact * (kappa + 1j * nu) / kappa
    assert abs(first_order - exact) > 0.9 * abs(nu / (2.0 * p)) * abs(exact)


def test_envelope_jacobian_matches_central_differences() -> None:
    """J = ∂f/∂x of :func:`env.rhs_jacobian` against central differences of f, on a
    detuned nonlinear device with j4, a quadrature and a moving drive envelope (D14)."""
    consts = env.constants(0.998, 0.3, 1.5)
    phi, dphi = 2e-3 * np.exp(0.2j), 1e-5 * np.exp(1.1j)
    x = np.array([1.2e-4, -3e-4, 2e-4, 1e-9, -2.5e-3, 3e-6, 4e-5])
    n = env.N_STATE
    f, jac = np.empty(n), np.empty((n, n))
    env.rhs_jacobian(x, phi, dphi, consts, f, jac)
    fd = np.zeros((n, n))
    for k in range(n):
        h = 1e-6 * max(abs(x[k]), 1e-6)
        xp, xm = x.copy(), x.copy()
        xp[k] += h
        xm[k] -= h
        fp, fm = np.empty(n), np.empty(n)
        env.rhs(xp, phi, dphi, consts, fp)
        env.rhs(xm, phi, dphi, consts, fm)
        fd[:, k] = (fp - fm) / (2 * h)
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1e-300
    np.testing.assert_allclose(jac / scale, fd / scale, atol=1e-7)


def test_envelope_model_against_solve_ivp() -> None:
    """(D1) against solve_ivp of the sense equation (11) (with j4, α2 and a quadrature kq φ)
    forced by a prescribed drive φ = Re(Φ e^{ipτ}), through a step of ωz: the envelope of
    the integrated ϑ follows (D1) to 5e−4 of its size (the neglected Θ'' and the
    harmonics)."""
    p, c2, s2, j4, al2, kq = 1.0, 5e-4, 3e-4, 0.3, 1.0, 2e-6
    phi_c = 2.5e-4 * np.exp(-0.4j)
    tau_step, tau_end = 1500.0, 4000.0

    def wz_at(t: float) -> float:
        return W0 if t < tau_step else 1.5 * W0

    def sense(t: float, y: np.ndarray) -> list[float]:
        ph = (phi_c * np.exp(1j * p * t)).real
        dph = (1j * p * phi_c * np.exp(1j * p * t)).real
        wz = wz_at(t)
        acc = -(c2 * y[1] + ((1 + s2) ** 2 + j4 * wz * wz - j4 * dph * dph) * y[0]
                - al2 * y[0] ** 3 + kq * ph + (1 - j4) * wz * dph)
        return [y[1], acc]

    consts = env.constants(p, j4, al2)

    def envelope(t: float, y: np.ndarray) -> list[float]:
        x = np.array([y[0], y[1], wz_at(t), 0.0, s2, kq, c2])
        return list(env.envelope_rate(x, phi_c, consts))

    # both start at the fixed point of (D1) (relaxed over 8 sense time constants)
    th0 = -1j * p * (1 - j4) * W0 * phi_c / ((1 + s2) ** 2 - p * p + 1j * c2 * p)
    pre = solve_ivp(envelope, (-8 * TC, 0.0), [th0.real, th0.imag], rtol=1e-11, atol=1e-16)
    th_fix = complex(pre.y[0, -1], pre.y[1, -1])
    t_eval = np.linspace(0.0, tau_end, 40001)
    sol = solve_ivp(sense, (0.0, tau_end), [th_fix.real, (1j * p * th_fix).real],
                    method="DOP853", rtol=1e-10, atol=1e-14, t_eval=t_eval, max_step=0.5)
    env_sol = solve_ivp(envelope, (0.0, tau_end), pre.y[:, -1], rtol=1e-11, atol=1e-16,
                        t_eval=t_eval, max_step=5.0)
    theta_env = env_sol.y[0] + 1j * env_sol.y[1]
    # demodulate the integrated ϑ over single periods (least squares on cos, sin)
    per = 2 * np.pi / p
    errs = []
    for t0 in np.arange(200.0, tau_end - per, 97.0):
        m = (t_eval >= t0) & (t_eval < t0 + 4 * per)
        tt = t_eval[m]
        a = np.column_stack([np.cos(p * tt), -np.sin(p * tt)])
        coef, *_ = np.linalg.lstsq(a, sol.y[0][m], rcond=None)
        got = coef[0] + 1j * coef[1]
        ref = np.mean(theta_env[m])
        errs.append(abs(got - ref) / abs(ref))
    assert max(errs) < 5e-4  # measured 1.4e-4
    assert abs(theta_env[-1]) > 1.3 * abs(theta_env[0])  # the step really moved it


class _EnvelopeKF(KalmanFilter):  # type: ignore[misc]
    """filterpy KalmanFilter whose predict is (D5)-(D6), linearised where the context says."""

    def __init__(self, ctx: dict, j: int) -> None:
        super().__init__(dim_x=env.N_STATE, dim_z=2)
        self.ctx, self.j = ctx, j
        self.H = np.zeros((2, env.N_STATE))
        self.H[0, 0] = self.H[1, 1] = 1.0

    def predict(self, u: object = None) -> None:
        c = self.ctx
        n = env.N_STATE
        xp = np.empty(n)
        env.predict_mean(self.x, c["phim"], c["dphi"], c["consts"], c["dt"], c["phi1"], xp,
                         np.empty(n))
        g2p2 = (1 - c["consts"][1]) ** 2 * c["consts"][0] ** 2
        qc = np.zeros(n)
        qc[0] = qc[1] = (g2p2 * self.x[2] ** 2 / c["kmag2"]) * c["var_phim"] * c["dt"] + (
            c["kcfg"][2] * c["th_mag2"])
        # (D7) with adaptive q: ωb⁶ × λ of (D8) before this block (no cap without an
        # output interval)
        wb6 = c["wb"][self.j] ** 6 * max(1.0, c["lam"])
        qc[3] = min(wb6 * c["r"] * c["dt"] / c["b2"], 1.0 / c["dt"] ** 3)
        qc[4] = c["kcfg"][1]
        q = np.empty((n, n))
        env.process_noise(c["fh"], c["fmat"], qc, c["dt"], q)
        self.x = xp
        self.P = c["fmat"] @ self.P @ c["fmat"].T + q


@dataclass(frozen=True)
class _ImmCase:
    """The numba IMM kernel's run over demodulated blocks, and what it ran with."""

    cfg: dyn.DynamicConfig
    told: GyroParams  #: the device the filter is told (σ2 = 0)
    st0: dyn.DynamicState  #: the state after the first block
    rows: np.ndarray  #: the blocks (τ, Re Φ, Im Φ, Re Θ, Im Θ, var Φ, var Θ)
    consts: np.ndarray
    kcfg: np.ndarray
    wb: np.ndarray
    prior: np.ndarray
    out: np.ndarray  #: the kernel's output row per block after the first


def _imm_kernel_case() -> _ImmCase:
    """Demodulate a noisy ωz step on the full signals and run the numba IMM kernel on it."""
    prm = device()
    sig = full_signals(prm, 3000.0, lambda t: W0 + 2e-4 * (t > 1500), noise=2e-5, seed=3)
    from gyro_ident.estimator.demodulation.demod import demod_init, demod_step

    _, b = demod_step(demod_init(prm.p, sig.dtau, 0.0, 5.0), sig.phi, sig.theta)
    phi = b.a1 * np.exp(-1j * b.psi1)
    th = b.a2 * np.exp(-1j * b.psi2)
    rows = np.column_stack([b.tau_mid, phi.real, phi.imag, th.real, th.imag, b.var_a1,
                            b.var_a2])
    cfg = dyn.DynamicConfig(dwell_over_sense_tc=0.05, change_mu=0.3, change_arm_mu=0.6)
    told = prm.replace(sigma2=0.0)
    st0 = dyn.dynamic_init(cfg, told, rows[0, 0], complex(phi[0]), rows[0, 5], complex(th[0]),
                           rows[0, 6], 7e-4)
    consts, kcfg, wb = (dyn.model_constants(told), dyn.config_vector(cfg, told),
                        dyn.bandwidths(cfg, told))
    prior = dyn.model_prior(cfg)
    _, out = dyn.dynamic_run(st0, rows[1:], consts, kcfg, wb, prior)
    return _ImmCase(cfg, told, st0, rows, consts, kcfg, wb, prior, out)


def _filterpy_imm(case: _ImmCase, ctx: dict) -> tuple[IMMEstimator, list[_EnvelopeKF]]:
    """filterpy's IMMEstimator over one :class:`_EnvelopeKF` per model, from ``case.st0``.

    The transition matrix is (D9) at the spacing of the first two blocks after the first.
    """
    rows, kcfg, prior = case.rows, case.kcfg, case.prior
    m = case.wb.size
    filters = []
    for j in range(m):
        f = _EnvelopeKF(ctx, j)
        f.x, f.P = case.st0.xs[j].copy(), case.st0.ps[j].copy()
        filters.append(f)
    dt = rows[2, 0] - rows[1, 0]
    s = 1.0 - math.exp(-dt / kcfg[0])
    trans = np.tile(s * prior, (m, 1))  # (D9): Π_ij = s π_j, Π_ii = 1 − s (1 − π_i)
    np.fill_diagonal(trans, 1.0 - s * (1.0 - prior))
    return IMMEstimator(filters, case.st0.mu.copy(), trans), filters


def _set_block_context(ctx: dict, case: _ImmCase, imm: IMMEstimator,
                       filters: list[_EnvelopeKF], row: np.ndarray, prev: np.ndarray,
                       lam: float) -> None:
    """Fill ``ctx`` for the block ``row`` after ``prev`` (NIS inflation ``lam`` before it):
    step, drive envelope, noise terms, the linearisation at the mixture's mean; set each
    filter's R."""
    consts, kcfg, told = case.consts, case.kcfg, case.told
    n = env.N_STATE
    ctx["dt"] = row[0] - prev[0]
    ctx["lam"] = lam
    ctx["phim"] = 0.5 * (complex(row[1], row[2]) + complex(prev[1], prev[2]))
    ctx["dphi"] = (complex(row[1], row[2]) - complex(prev[1], prev[2])) / ctx["dt"]
    ctx["var_phim"] = 0.25 * (row[5] + prev[5])
    ctx["th_mag2"] = row[3] ** 2 + row[4] ** 2
    ctx["r"] = max(row[6], kcfg[3] ** 2 * ctx["th_mag2"], 1e-300)
    ctx["kmag2"] = told.c2**2 + 4.0 * consts[0] ** 2
    ctx["b2"] = (1 - consts[1]) ** 2 * consts[0] ** 2 * abs(ctx["phim"]) ** 2 / ctx["kmag2"]
    fmat, fh, phi1 = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    env.linearise(imm.x.copy(), ctx["phim"], ctx["dphi"], consts, ctx["dt"], fmat, fh, phi1,
                  np.empty((5, n, n)))
    ctx.update(fmat=fmat, fh=fh, phi1=phi1)
    for f in filters:
        f.R = np.eye(2) * ctx["r"]


def _change_restart(imm: IMMEstimator, filters: list[_EnvelopeKF], cfg: dyn.DynamicConfig,
                    left: int, nis_lambda: float) -> tuple[int, bool]:
    """(D10) with numpy, outside filterpy's IMM: re-arm, and restart the quiet model from
    the most probable other one when its probability drops.

    Returns the restarts left and whether one happened.
    """
    left = cfg.change_restarts if imm.mu[0] > cfg.change_arm_mu else left
    if not (left >= 1 and imm.mu[0] < cfg.change_mu and nis_lambda < cfg.change_lambda_max):
        return left, False
    w = 1 + int(np.argmax(imm.mu[1:]))
    p_new = filters[w].P.copy()
    p_new[3, :] = p_new[:, 3] = 0.0
    p_new[3, 3] = filters[0].P[3, 3]
    x_new = filters[w].x.copy()
    x_new[3] = 0.0
    filters[0].x, filters[0].P = x_new, p_new
    moved = cfg.change_share * imm.mu[w]
    imm.mu[0] += moved
    imm.mu[w] -= moved
    imm._compute_mixing_probabilities()
    imm._compute_state_estimate()
    return left - 1, True


class _SpreadMemory:
    """(D15) with numpy, outside filterpy's IMM: the running mean of the models' spread in
    ωz over 1/(2 ωb_0), from filterpy's per-model estimates and probabilities, started
    again at each restart of (D10)."""

    def __init__(self, wb0: float) -> None:
        self.wb0 = wb0
        self.mean = 0.0

    def step(self, imm: IMMEstimator, filters: list[_EnvelopeKF], dt: float,
             restarted: bool) -> float:
        """What (D15) adds to the variance after the block of length ``dt`` (its mean
        starts again at a restart of (D10))."""
        spread = sum(mu * (f.x[2] - imm.x[2]) ** 2 for mu, f in zip(imm.mu, filters,
                                                                     strict=True))
        if restarted:
            self.mean = spread
        self.mean += (1.0 - math.exp(-2.0 * self.wb0 * dt)) * (spread - self.mean)
        return max(0.0, self.mean - spread)


class _TrackingError:
    """(D13) with numpy, outside filterpy's IMM: the tracking error from the mixture's ω̇z
    and covariance, ω̈z smoothed with weight ``a``."""

    def __init__(self, a: float) -> None:
        self.a = a
        self.wdot, self.wdd = 0.0, 0.0  # the mixture's ω̇z before the first block, ω̈z

    def step(self, imm: IMMEstimator, filters: list[_EnvelopeKF], dt: float) -> float:
        """The tracking std after the block of length ``dt`` just updated in ``imm``."""
        a = self.a
        self.wdd += a * ((imm.x[3] - self.wdot) / dt - self.wdd)
        self.wdot = imm.x[3]
        # its noise: ω̇z's update K ν, (K S Kᵀ)_ω̇ω̇ from filterpy's own gains, mixed
        jump = sum(mu * (f.K @ f.S @ f.K.T)[3, 3] for mu, f in zip(imm.mu, filters,
                                                                    strict=True))
        excess = self.wdd**2 - jump * a / ((2.0 - a) * dt ** 2)
        return (4.0 / 3.0 * math.sqrt(excess) * imm.P[2, 2] / imm.P[3, 3] if excess > 0
                else 0.0)


def test_imm_kernel_matches_filterpy() -> None:
    """The numba IMM kernel equals filterpy's IMMEstimator (mixing, Joseph-form update,
    mode probabilities, the adaptive q of (D7), the tracking error of (D13), the spread's
    running mean of (D15)) step by step, to 1e−9 relative."""
    case = _imm_kernel_case()
    cfg, rows, out = case.cfg, case.rows, case.out
    ctx: dict = {"consts": case.consts, "kcfg": case.kcfg, "wb": case.wb}
    imm, filters = _filterpy_imm(case, ctx)
    prev = rows[0]
    restarts = 0
    left = 0
    tracking = _TrackingError(1.0 / cfg.nis_memory_blocks)
    memory = _SpreadMemory(float(case.wb[0]))
    track_max = 0.0  # the largest tracking std over the filter's own
    held_max = 0.0  # the largest (D15) term over the mixture's variance
    for k, row in enumerate(rows[1:]):
        lam = case.st0.prev[4] if k == 0 else out[k - 1, dyn.OUT["nis_lambda"]]
        _set_block_context(ctx, case, imm, filters, row, prev, lam)
        imm.predict()
        imm.update(row[3:5].copy())
        left, restarted = _change_restart(imm, filters, cfg, left,
                                          out[k, dyn.OUT["nis_lambda"]])
        restarts += restarted
        assert imm.x[2] == pytest.approx(out[k, dyn.OUT["omega_z"]], rel=1e-9)
        track = tracking.step(imm, filters, ctx["dt"])
        track_max = max(track_max, track / math.sqrt(imm.P[2, 2]))
        assert out[k, dyn.OUT["tracking_std"]] == pytest.approx(track, rel=1e-6, abs=1e-300)
        held = memory.step(imm, filters, ctx["dt"], restarted)
        held_max = max(held_max, held / imm.P[2, 2])
        inflation = max(1.0, out[k, dyn.OUT["nis_lambda"]])  # (D8), outside filterpy's IMM
        assert imm.P[2, 2] + held == pytest.approx(
            (out[k, dyn.OUT["var_omega_z"]] - track**2) / inflation, rel=1e-7)
        assert imm.mu[0] == pytest.approx(out[k, dyn.OUT["mu_quiet"]], rel=1e-7, abs=1e-12)
        prev = row
    assert 1 <= restarts < len(rows) // 2, restarts  # (D10) was exercised
    assert out[:, dyn.OUT["nis_lambda"]].max() > 1.5  # the adaptive q was exercised (λ > 1)
    assert track_max > 0.3  # and (D13) mattered
    assert held_max > 0.01  # and (D15) (3 % of the variance at most here)


def test_solve_ivp_step_tracked() -> None:
    """Full (10)-(11) integrated by solve_ivp (DOP853), a step of ωz (+50 %), pick-off
    noise: the default estimate is within 1 % of the new rate 0.5·(2/c2) after the step
    and stays there; its std covers the error."""
    prm = device()
    tau_step, tau_end = 2.0 * TC, 2.0 * TC + 0.75 * TC + 1500.0
    spp = 16
    dtau = 2 * np.pi / prm.p / spp
    tau = dtau * np.arange(int(tau_end / dtau))
    j1, j2, j3, j4 = (NON_CASE3[k] for k in ("j1", "j2", "j3", "j4"))

    def rhs(t: float, y: np.ndarray, wz: float) -> list[float]:
        ph, dph, th, dth = y
        ddph = -((1 + j1 * wz * wz) * ph - prm.alpha1 * ph**3 + (prm.c1 + 2 * j2 * th * dth) * dph
                 + (j2 - j3) * wz * dth - prm.f0 * math.sin(prm.p * t))  # (10)
        ddth = -((prm.w**2 + j4 * wz * wz - j4 * dph * dph) * th - prm.alpha2 * th**3
                 + prm.c2 * dth + (1 - j4) * wz * dph)  # (11)
        return [dph, ddph, dth, ddth]

    y = msm_initial_state(prm)
    parts = []
    for lo, hi, wz in ((0.0, tau_step, W0), (tau_step, tau_end, 1.5 * W0)):
        sel = tau[(tau >= lo) & (tau < hi)]
        sol = solve_ivp(rhs, (lo, hi), y, method="DOP853", rtol=1e-10, atol=1e-13,
                        t_eval=sel, args=(wz,))
        parts.append(sol.y)
        y = solve_ivp(rhs, (sel[-1], hi), sol.y[:, -1], method="DOP853", rtol=1e-10,
                      atol=1e-13, args=(wz,)).y[:, -1]
    ys = np.concatenate(parts, axis=1)
    rng = np.random.default_rng(7)
    truth = np.where(tau < tau_step, W0, 1.5 * W0)
    sig = Signals(prm=prm, dtau=dtau, tau=tau, phi=ys[0] + 2e-5 * rng.standard_normal(tau.size),
                  theta=ys[2] + 2e-5 * rng.standard_normal(tau.size), omega_z=truth,
                  sigma2=np.full(tau.size, prm.sigma2))
    ests = _feed(sig, EstimatorConfig(params=prm.replace(sigma2=0.0)))
    t, w, sd, tr = _arrays(ests, sig)
    after = t > tau_step + 0.75 * TC
    assert after.sum() > 20
    assert np.max(np.abs(w[after] / tr[after] - 1)) < 0.01
    assert np.mean(np.abs(w - tr) <= 3 * sd) >= 0.97


@pytest.fixture(scope="module")
def mixed() -> tuple[Signals, list]:
    """Start-up, constant, step, ramp, sine (10× the mechanical bandwidth) on a device
    outside Case 3, untold σ2 = 3e−4, pick-off noise 2e−5 per sample, 16 samples/period."""
    def wz(t: np.ndarray) -> np.ndarray:
        w = np.where(t < 20000, W0, 1.5 * W0)
        w = np.where((t >= 30000) & (t < 40000), 1.5 * W0 + 0.5 * W0 * (t - 30000) / 1e4, w)
        om = 10 * 2.5e-4  # 10 × c2/2
        return np.where(t >= 40000, 2 * W0 + 0.25 * W0 * np.sin(om * (t - 40000)), w)

    sig = full_signals(device(), 60000.0, wz, noise=2e-5, seed=11)
    return sig, _feed(sig, EstimatorConfig(params=device(sigma2=0.0)))


def test_startup_settling_then_constant(mixed: tuple[Signals, list]) -> None:
    sig, ests = mixed
    t, w, _sd, tr = _arrays(ests, sig)
    assert "settling" in {x.code for x in ests[0].warnings}
    assert ests[0].omega_z_std / abs(ests[0].omega_z) >= 0.05
    settled = (t > 1.5 * TC) & (t < 20000)
    assert np.sqrt(np.mean((w[settled] / tr[settled] - 1) ** 2)) < 0.01
    assert not any("settling" in {x.code for x in e.warnings}
                   for e, keep in zip(ests, settled, strict=True) if keep)
    assert np.mean([abs(e.sigma2_est - 3e-4) < 2e-5 for e, k in zip(ests, settled,
                                                                      strict=True) if k]) > 0.99


def test_step_ramp_sine_tracked(mixed: tuple[Signals, list]) -> None:
    sig, ests = mixed
    t, w, _sd, tr = _arrays(ests, sig)
    # settled to 1 % within the issue's 0.5·(2/c2) (measured 0.19 with the change detector
    # (D10), 0.60 without)
    after = (t > 20000 + 0.5 * TC) & (t < 30000)
    assert np.max(np.abs(w[after] / tr[after] - 1)) < 0.01
    ramp = (t > 31000) & (t < 40000)
    assert np.sqrt(np.mean((w[ramp] / tr[ramp] - 1) ** 2)) < 0.02
    sine = t > 41000
    amp = 0.25 * W0
    # RMS error / amplitude: measured 0.16 (the quasi-static estimate: 0.7, issue 10)
    assert np.sqrt(np.mean((w[sine] - tr[sine]) ** 2)) < 0.25 * amp
    # the quasi-static cross-checks are flagged while the envelope moves
    flagged = np.array(["transient" in {x.code for x in e.warnings} for e in ests])
    assert flagged[sine].mean() > 0.5
    assert flagged[(t > 20000) & (t < 20000 + 0.25 * TC)].mean() > 0.5


def test_transient_flag_only_while_the_envelope_moves() -> None:
    """From rest the drive's free oscillation decays at c1/2 (a10 = 0.005, twice the forced
    amplitude): the envelope moves and the quasi-static values are flagged; started on the
    steady state at a constant rate, they are not."""
    def flags(settled: bool) -> tuple[np.ndarray, np.ndarray]:
        sig = full_signals(device(), 3.0 * TC, lambda t: W0 + 0 * t, noise=2e-5, seed=4,
                           settled=settled)
        ests = _feed(sig, EstimatorConfig(params=device(sigma2=0.0)))
        return (np.array([e.tau for e in ests]),
                np.array(["transient" in {x.code for x in e.warnings} for e in ests]))

    t, f = flags(settled=False)
    assert f[t < TC].mean() > 0.9
    t, f = flags(settled=True)
    assert f.mean() < 0.02


def test_std_consistent_everywhere(mixed: tuple[Signals, list]) -> None:
    sig, ests = mixed
    t, w, sd, tr = _arrays(ests, sig)
    assert np.mean(np.abs(w - tr) <= 3 * sd) >= 0.97
    # and the std is not just inflated: the bulk of the normalised errors has a spread of
    # unit order (robust: 1.4826 × median |z|, the std for a Gaussian)
    z = (w - tr) / sd
    spread = 1.4826 * np.median(np.abs(z[t > 1.5 * TC]))
    assert 0.3 < spread < 1.5, spread


def test_sigma2_drift_and_noise_levels() -> None:
    """σ2 drifting by 4e−4 over the run, at two noise levels: consistent std."""
    for noise, seed in ((5e-6, 1), (8e-5, 2)):
        sig = full_signals(device(sigma2=1e-4), 30000.0, lambda t: W0 + 0 * t,
                           sigma2=lambda t: 1e-4 + 4e-4 * t / 30000.0, noise=noise, seed=seed)
        ests = _feed(sig, EstimatorConfig(params=device(sigma2=0.0)))
        _t, w, sd, tr = _arrays(ests, sig)
        assert np.mean(np.abs(w - tr) <= 3 * sd) >= 0.97, noise


def test_chunking_bit_identical() -> None:
    sig = full_signals(device(), 6000.0, lambda t: W0 + 3e-4 * (t > 3000), noise=2e-5, seed=5)
    cfg = EstimatorConfig(params=device(sigma2=0.0))
    def values(ests: list) -> list[tuple]:
        # everything but the chunk bookkeeping (which chunk completed the block)
        return [tuple(getattr(e, f) for f in e.__dataclass_fields__
                      if f not in ("seq", "window_start_seq")) for e in ests]

    ref = values(_feed(sig, cfg, [sig.tau.size]))
    rng = np.random.default_rng(0)
    for _ in range(3):
        sizes = list(rng.integers(1, 900, size=sig.tau.size))
        assert values(_feed(sig, cfg, sizes)) == ref


def test_bad_chunk_counted_and_settling_after_the_hole() -> None:
    sig = full_signals(device(), 8000.0, lambda t: W0 + 0 * t, noise=2e-5, seed=9)
    cfg = EstimatorConfig(params=device(sigma2=0.0))
    st = initial_state("g")
    out = []
    n = 1000
    for seq, a in enumerate(range(0, sig.tau.size, n)):
        drive = sig.phi[a:a + n].copy()
        if seq == 10:
            drive[5] = np.nan
        st, e = step(st, Chunk(gyro_id="g", seq=seq, t0=sig.tau[a], dt=sig.dtau,
                               time_unit="tau", drive=drive, sense=sig.theta[a:a + n]), cfg)
        out.append(e)
    assert st.counters.nonfinite == 1 and st.counters.resets == 1
    first_after = out[11][0]
    assert first_after.kalman_reset and "settling" in {x.code for x in first_after.warnings}


def test_noise_free_zero_rate_input_never_raises() -> None:
    """A perfect device at rest (ωz = 0, no noise): the sense envelope is ~0 and its block
    variance 0: the innovation covariance must never become singular (no exception, finite
    estimates of ωz = 0)."""
    import math as _m

    from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
    from gyro_ident.params import preset

    prm = preset("SET5")
    cfg = EstimatorConfig(params=prm)
    dtau = 2 * _m.pi / prm.p / 20
    n = 4000
    tau = np.arange(n * 5) * dtau
    phi = 0.0025 * np.cos(prm.p * tau)
    theta = np.zeros_like(phi)
    st = initial_state("g")
    got = []
    for k in range(5):
        st, est = step(st, Chunk(gyro_id="g", seq=k, t0=float(tau[k * n]), dt=dtau,
                                 time_unit="tau", drive=phi[k * n:(k + 1) * n],
                                 sense=theta[k * n:(k + 1) * n]), cfg)
        got += est
    assert got and st.counters.accepted == 5
    assert all(_m.isfinite(e.omega_z) for e in got)
    assert abs(got[-1].omega_z) < 1e-9


@pytest.mark.parametrize("bandwidths", [(0.5, 4.0, 1e300), (1e300,)])
def test_a_bandwidth_beyond_the_anti_alias_cap_starts_finite(
        bandwidths: tuple[float, ...]) -> None:
    """A fastest model asked for at 1e300 × c2/2 runs at the anti-aliasing cap: its
    prior for ω̇z is taken at the capped bandwidth as well (uncapped, its square
    overflows and every estimate is NaN), so every estimate is finite, and the last
    ones cover the constant rate within 5 of their std."""
    sig = full_signals(device(), 6000.0, lambda t: W0 + 0 * t, noise=2e-5, seed=7)
    cfg = EstimatorConfig.model_validate({"params": device(sigma2=0.0),
                                          "dynamic": {"bandwidths_over_mech": bandwidths}})
    ests = _feed(sig, cfg)
    _, w, sd, tr = _arrays(ests, sig)
    assert len(ests) > 10 and np.isfinite(w).all() and np.isfinite(sd).all()
    assert np.all(np.abs(w[-5:] - tr[-5:]) <= 5 * sd[-5:]), (w[-5:], sd[-5:])


def test_change_detector_restart_against_numpy() -> None:
    """(D10) on given model states: armed while μ_0 > arm; nothing above the threshold or
    unarmed; armed and below it the quiet model takes the most probable model's mean and
    covariance with ω̇z = 0 (its own variance, uncorrelated) and ``share`` of its
    probability, and disarms (expected values computed here with numpy)."""
    rng = np.random.default_rng(1)
    n = env.N_STATE
    xs = rng.standard_normal((3, n))
    a = rng.standard_normal((3, n, n))
    ps = np.einsum("kij,klj->kil", a, a) + np.eye(n)
    armed = np.zeros(1)
    mu = np.array([0.2, 0.3, 0.5])
    x1, p1, m1 = xs.copy(), ps.copy(), mu.copy()
    assert not dyn.restart_quiet(x1, p1, m1, 0.1, 0.5, 0.6, 1.0, armed, True)
    assert np.array_equal(x1, xs) and np.array_equal(p1, ps) and np.array_equal(m1, mu)
    assert armed[0] == 0.0
    mu = np.array([1e-4, 0.7 - 1e-4, 0.3])
    x1, p1, m1 = xs.copy(), ps.copy(), mu.copy()
    assert not dyn.restart_quiet(x1, p1, m1, 1e-3, 0.25, 0.6, 1.0, armed, True)  # not armed
    assert np.array_equal(x1, xs) and np.array_equal(m1, mu)
    assert not dyn.restart_quiet(x1, p1, np.array([0.7, 0.2, 0.1]), 1e-3, 0.25, 0.6, 1.0,
                                 armed, True)
    assert armed[0] == 1.0
    # armed but the innovations inconsistent (λ large): no restart, the count kept
    assert not dyn.restart_quiet(x1, p1, m1, 1e-3, 0.25, 0.6, 1.0, armed, False)
    assert armed[0] == 1.0 and np.array_equal(x1, xs) and np.array_equal(m1, mu)
    assert dyn.restart_quiet(x1, p1, m1, 1e-3, 0.25, 0.6, 1.0, armed, True)
    assert armed[0] == 0.0
    want_x = xs[1].copy()
    want_x[3] = 0.0
    want_p = ps[1].copy()
    want_p[3, :] = 0.0
    want_p[:, 3] = 0.0
    want_p[3, 3] = ps[0, 3, 3]
    assert np.array_equal(x1[0], want_x) and np.array_equal(p1[0], want_p)
    assert np.array_equal(x1[1:], xs[1:]) and np.array_equal(p1[1:], ps[1:])
    assert m1 == pytest.approx([1e-4 + 0.25 * mu[1], 0.75 * mu[1], 0.3], rel=1e-15)
    # the count spent: a second low μ_0 does nothing; with n_max = 2 a second one restarts
    x2, p2, m2 = x1.copy(), p1.copy(), np.array([1e-4, 0.2, 0.8 - 1e-4])
    assert not dyn.restart_quiet(x2, p2, m2, 1e-3, 1.0, 0.6, 1.0, armed, True)
    armed[0] = 0.0
    m2 = np.array([0.7, 0.2, 0.1])
    assert not dyn.restart_quiet(x2, p2, m2, 1e-3, 1.0, 0.6, 2.0, armed, True)
    assert armed[0] == 2.0
    for left in (1.0, 0.0):
        m2 = np.array([1e-4, 0.2, 0.8 - 1e-4])
        assert dyn.restart_quiet(x2, p2, m2, 1e-3, 1.0, 0.6, 2.0, armed, True)
        assert armed[0] == left
    assert not dyn.restart_quiet(x2, p2, np.array([1e-4, 0.2, 0.8 - 1e-4]), 1e-3, 1.0, 0.6,
                                 2.0, armed, True)
    # the most probable of the others is the source, whichever index it has
    armed[0] = 1.0
    x1, p1, m1 = xs.copy(), ps.copy(), np.array([1e-4, 0.2, 0.8 - 1e-4])
    assert dyn.restart_quiet(x1, p1, m1, 1e-3, 1.0, 0.6, 1.0, armed, True)
    assert np.array_equal(x1[0, :3], xs[2, :3]) and m1[2] == 0.0


def test_change_detector_config_checked() -> None:
    with pytest.raises(ValueError, match="change_mu must be below change_arm_mu"):
        dyn.DynamicConfig(change_mu=0.3, change_arm_mu=0.2)


def test_warm_up_steps_the_configured_pipeline() -> None:
    """The node's warm-up runs the real pipeline on a synthetic stream: its configuration is
    honoured (quasi-static and dynamic alike) and it returns the time it took."""
    from gyro_ident.estimator.pipeline import EstimatorConfig
    from gyro_ident.estimator.warmup import warm_up
    from gyro_ident.params import preset

    for fields in ({}, {"method": "corrected", "window_periods": 50.0, "output_decimation": 1}):
        took = warm_up(EstimatorConfig.model_validate({"params": preset("SET5"), **fields}))
        assert 0.0 < took < 600.0


def test_std_honest_on_a_quiet_device() -> None:
    """At pick-off noise 2e−7 (100× below the bench's) the models' noise-derived q (D7)
    allow ωz far less motion than a 10 × c2/2 sine has, and the rate estimate of the
    fastest model, a third-order loop, overshoots the sine by ~12 % (closed form:
    (2ωb² s + ωb³)/(s³ + 2ωb s² + 2ωb² s + ωb³) at s = iωb/4). With the adaptive q of
    (D7) and the tracking error of (D13) in the std, ≥ 97 % of all estimates (start-up,
    step, ramp, sine) are within 3 std of the truth, and ≥ 95 % of the sine's (measured
    98.7 % and 97.5 %); with both off, 26 % of the sine's are beyond 3 std."""
    def wz(t: np.ndarray) -> np.ndarray:
        w = np.where(t < 20000, W0, 1.5 * W0)
        w = np.where((t >= 30000) & (t < 40000), 1.5 * W0 + 0.5 * W0 * (t - 30000) / 1e4, w)
        return np.where(t >= 40000, 2 * W0 + 0.25 * W0 * np.sin(2.5e-3 * (t - 40000)), w)

    sig = full_signals(device(), 60000.0, wz, noise=2e-7, seed=11)
    beyond = {}
    for tag, over in (("default", {}), ("off", {"adaptive_q": False, "tracking_error": False})):
        ests = _feed(sig, EstimatorConfig(params=device(sigma2=0.0), dynamic=over))
        t, w, sd, tr = _arrays(ests, sig)
        z = np.abs(w - tr) / sd
        beyond[tag] = (float(np.mean(z > 3)), float(np.mean(z[t >= 40000] > 3)))
    assert beyond["default"][0] <= 0.03, beyond  # measured 0.013
    assert beyond["default"][1] <= 0.05, beyond  # measured 0.025
    assert beyond["off"][1] > 0.15, beyond  # measured 0.26
