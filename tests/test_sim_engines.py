"""Simulator engines: chunking, accuracy against the reference integrator, msm vs full."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from gyro_ident.errors import UsageError
from gyro_ident.model.reference import integrate_full
from gyro_ident.model.slow_flow import integrate_slow_flow, reconstruct, slow_flow_complex
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.engine_msm import slow_params_vector, slow_rhs_rotating
from gyro_ident.sim.engines import FullEngine, MsmEngine, make_engine
from gyro_ident.sim.simulation import (
    GyroSimulation,
    MultiGyroSimulation,
    SimConfig,
    make_config,
    simulate,
)

SPP = 20  # samples per drive period


def _dt(prm: GyroParams) -> float:
    return 2.0 * math.pi / prm.p / SPP


def _rel(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(a - ref).max() / np.abs(ref).max())


@pytest.fixture(scope="session")
def reference() -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """DOP853 rtol=1e-12 reference of (10)-(11) over τ ≈ 1000 (independent integrator)."""
    out = {}
    for name in ("SET1", "SET5"):
        prm = preset(name)
        tau = np.arange(int(1000.0 / _dt(prm))) * _dt(prm)
        sol = integrate_full(prm, tau)
        out[name] = (tau, sol.phi, sol.theta)
    return out


@pytest.mark.parametrize("name", ["SET1", "SET5"])
def test_full_engine_matches_reference(name: str, reference: dict) -> None:
    prm = preset(name)
    tau, phi_ref, theta_ref = reference[name]
    eng = FullEngine(prm, _dt(prm))
    n = tau.size
    _, phi, theta = eng.run(eng.initial_state(), n, np.full(n, prm.omega_z),
                            np.full(n, prm.sigma2))
    assert _rel(phi, phi_ref) < 1e-7
    assert _rel(theta, theta_ref) < 1e-7


def _varying_inputs(prm: GyroParams, n: int) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(n)
    jitter = 1e-6 * np.random.default_rng(1).standard_normal(n)
    wz = prm.omega_z * (1.0 + 0.5 * np.sin(2e-3 * k)) + jitter
    s2 = prm.sigma2 + 1e-7 * k
    return wz, s2


@pytest.mark.parametrize("kind", ["full", "msm"])
@pytest.mark.parametrize("sizes", [[1, 2, 3, 500, 1013, 4000], [4519], [999, 1, 1, 3518]])
def test_chunked_equals_unchunked(kind: str, sizes: list[int]) -> None:
    prm = preset("SET1")
    n = sum(sizes)
    wz, s2 = _varying_inputs(prm, n)
    eng = make_engine(kind, prm, _dt(prm))  # type: ignore[arg-type]
    _, phi_all, theta_all = eng.run(eng.initial_state(), n, wz, s2)
    state = eng.initial_state()
    parts_phi, parts_theta = [], []
    start = 0
    for size in sizes:
        state, p, t = eng.run(state, size, wz[start:start + size], s2[start:start + size])
        parts_phi.append(p)
        parts_theta.append(t)
        start += size
    assert state.k == n
    np.testing.assert_array_equal(np.concatenate(parts_phi), phi_all)
    np.testing.assert_array_equal(np.concatenate(parts_theta), theta_all)


@pytest.mark.parametrize("engine", ["full", "msm"])
@pytest.mark.parametrize(("field", "value"), [("omega_z", 0.0016), ("sigma2", 0.002)])
def test_engines_follow_a_step_in_omega_z_or_sigma2(engine: str, field: str,
                                                    value: float) -> None:
    """A step of ωz or σ2 inside a run equals restarting the reference at the step.

    The step is at sample n1 = 1000 (a multiple of the msm slow step here).
    """
    prm = preset("SET5")
    dt = _dt(prm)
    n1, n2 = 1000, 1000
    inputs = {"omega_z": np.full(n1 + n2, prm.omega_z), "sigma2": np.full(n1 + n2, prm.sigma2)}
    inputs[field][n1:] = value
    eng = make_engine(engine, prm, dt, msm_step_tau=100 * dt)  # type: ignore[arg-type]
    _, phi, theta = eng.run(eng.initial_state(), n1 + n2, inputs["omega_z"], inputs["sigma2"])
    ref1 = integrate_full(prm, np.arange(n1 + 1) * dt)
    y1 = [ref1.phi[-1], ref1.dphi[-1], ref1.theta[-1], ref1.dtheta[-1]]
    ref2 = _integrate_from(prm.replace(**{field: value}), n1 * dt, y1, np.arange(n2) * dt)
    tol = 1e-7 if engine == "full" else 2e-3  # msm: its asymptotic error (SET5, ~2e-4)
    assert _rel(phi[n1:], ref2[0]) < tol
    assert _rel(theta[n1:], ref2[1]) < tol
    if engine == "full":  # and not close to the run without the step
        eng0 = FullEngine(prm, dt)
        _, _, theta0 = eng0.run(eng0.initial_state(), n1 + n2, np.full(n1 + n2, prm.omega_z),
                                   np.full(n1 + n2, prm.sigma2))
        assert _rel(theta0[n1:], ref2[1]) > 0.05  # the step matters (0.14, 0.53)


def _integrate_from(
    prm: GyroParams, tau0: float, y0: list[float], rel_tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    from scipy.integrate import solve_ivp

    from gyro_ident.model.equations import rhs

    sol = solve_ivp(rhs, (tau0, tau0 + rel_tau[-1]), y0, method="DOP853", t_eval=tau0 + rel_tau,
                    rtol=1e-12, atol=1e-15, args=(prm,))
    return np.asarray(sol.y[0]), np.asarray(sol.y[2])


def test_msm_matches_full_inside_validity_domain() -> None:
    prm = preset("SET5")
    dt = _dt(prm)
    n = int(20000.0 / dt)
    full = FullEngine(prm, dt)
    msm = MsmEngine(prm, dt)
    assert msm.validity_ok
    args = (n, np.full(n, prm.omega_z), np.full(n, prm.sigma2))
    _, phi_f, theta_f = full.run(full.initial_state(), *args)
    _, phi_m, theta_m = msm.run(msm.initial_state(), *args)
    assert _rel(phi_m, phi_f) < 1e-3
    assert _rel(theta_m, theta_f) < 1e-3


@pytest.mark.parametrize("name", ["SET1", "SET5"])
def test_msm_matches_slow_flow_envelopes(name: str) -> None:
    """Same (50)-(56) as integrate_slow_flow + reconstruct (DOP853), up to RK4/Hermite error."""
    prm = preset(name)
    dt = _dt(prm)
    n = int(5000.0 / dt)
    tau = np.arange(n) * dt
    sf = integrate_slow_flow(prm, tau)
    phi_ref, theta_ref = reconstruct(tau, sf.b1, sf.b2, prm)
    msm = MsmEngine(prm, dt)
    _, phi, theta = msm.run(msm.initial_state(), n, np.full(n, prm.omega_z),
                            np.full(n, prm.sigma2))
    assert _rel(phi, phi_ref) < 1e-5
    assert _rel(theta, theta_ref) < 1e-5


def test_compiled_slow_flow_equals_slow_flow_complex() -> None:
    rng = np.random.default_rng(7)
    base = preset("SET1").replace(j2=0.03, j4=0.2, j1=0.05)
    for _ in range(50):
        wz, s2 = rng.uniform(-3e-3, 3e-3, 2)
        prm = base.replace(omega_z=wz, sigma2=s2, sigma1=rng.uniform(-0.01, 0.01))
        a1, a2 = rng.uniform(-0.02, 0.02, 2) + 1j * rng.uniform(-0.02, 0.02, 2)
        d1, d2 = slow_rhs_rotating(a1, a2, wz, s2, slow_params_vector(prm))
        e1, e2 = slow_flow_complex(0.0, a1, a2, prm)
        # rotating frame A = B e^{-iσ1τ} (59): Ȧ = F − iσ1A
        assert d1 == pytest.approx(complex(e1) - 1j * prm.sigma1 * a1, rel=1e-13, abs=1e-18)
        assert d2 == pytest.approx(complex(e2) - 1j * prm.sigma1 * a2, rel=1e-13, abs=1e-18)


def test_msm_warns_outside_validity_domain(caplog: pytest.LogCaptureFixture) -> None:
    prm = preset("FIG4")
    with caplog.at_level(logging.WARNING):
        eng = MsmEngine(prm, _dt(prm))
    assert not eng.validity_ok
    assert eng.validity_reasons
    assert any("validity" in r.message for r in caplog.records)
    ok = MsmEngine(preset("SET5"), _dt(preset("SET5")))
    assert ok.validity_ok
    n = 1000
    ok.run(ok.initial_state(), n, np.full(n, 0.05), np.zeros(n))  # ωz far too large
    assert not ok.validity_ok
    assert "omega_z" in ok.validity_reasons[-1]


def test_simulation_physical_units_and_resume() -> None:
    prm = preset("SET1")
    assert prm.omega1_rad_s is not None
    cfg = SimConfig(params=prm, fs_hz=48000.0, omega_z="steps:0=2.0,0.01=-1.0")
    sim = GyroSimulation(cfg, "g1")
    c0 = sim.next_chunk(400)
    c1 = sim.next_chunk(600)
    assert (c0.seq, c1.seq) == (0, 1)
    assert c0.time_unit == "s"
    assert c0.dt == pytest.approx(1 / 48000.0, rel=1e-15)
    assert c1.t0 == pytest.approx(400 / 48000.0, rel=1e-15)
    assert c0.drive.dtype == np.float32
    assert c1.omega_z_true_rad_s is not None
    assert c1.omega_z_true_rad_s[0] == pytest.approx(2.0)  # t = 8.3 ms < 10 ms
    assert c1.omega_z_true_rad_s[-1] == pytest.approx(-1.0)  # t = 20.8 ms
    np.testing.assert_allclose(c1.omega_z_true * prm.omega1_rad_s, c1.omega_z_true_rad_s)
    # the sampled motion is the engine's (same inputs, no noise)
    eng = FullEngine(prm, prm.omega1_rad_s / 48000.0)
    wz = np.r_[c0.omega_z_true, c1.omega_z_true]
    _, phi, _ = eng.run(eng.initial_state(), 1000, wz, np.full(1000, prm.sigma2))
    np.testing.assert_array_equal(np.r_[c0.drive, c1.drive], phi.astype(np.float32))
    # resume from a snapshot
    snap = sim.state
    a = sim.next_chunk(300)
    sim.state = snap
    b = sim.next_chunk(300)
    assert a.seq == b.seq == 2
    np.testing.assert_array_equal(a.drive, b.drive)


def test_simulation_dimensionless_and_bad_settings() -> None:
    cfg = SimConfig(params=preset("SET5"), samples_per_period=25, dtype="float64")
    out = simulate(cfg, "x", 1000, chunk=333)
    assert out.time_unit == "tau"
    assert out.dt == pytest.approx(2 * math.pi / 25)
    assert out.omega_z_true_rad_s is None
    assert out.drive.dtype == np.float64
    np.testing.assert_array_equal(out.omega_z_true, 0.0008)
    with pytest.raises(UsageError, match=r"fs_hz needs params\.omega1_rad_s"):
        make_config(params=preset("SET5"), fs_hz=1000.0)
    with pytest.raises(UsageError, match="not both"):
        make_config(params=preset("SET1"), fs_hz=1000.0, samples_per_period=20)
    with pytest.raises(UsageError, match="unknown kind"):
        make_config(params=preset("SET1"), omega_z="square:1")


def test_multi_gyro_equals_single() -> None:
    cfg = SimConfig(params=preset("SET1"), fs_hz=48000.0)
    ids = ["a", "b", "c"]
    multi = MultiGyroSimulation(cfg, ids, threads=2)
    try:
        chunks = multi.next_chunks(700) + multi.next_chunks(300)
    finally:
        multi.close()
    for i, gid in enumerate(ids):
        single = simulate(cfg, gid, 1000)
        np.testing.assert_array_equal(np.r_[chunks[i].sense, chunks[i + 3].sense], single.sense)
