"""Without a pilot tone the rate rests on the c2 and kq the estimator holds (E16): the
closed-form sensitivity against an independent root-finding of (E12), and the published
std of a drifting device (full equations, a temperature ramp that moves Q by 20 %) against
the simulator's truth, with and without the device's stated c2 spread.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import root

from gyro_ident.estimator.device.quadrature import held_parameter_sensitivity, uniform_std
from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.estimator.state import Estimate
from gyro_ident.params import GyroParams
from gyro_ident.sim.device_errors import TemperatureConfig, kq_from_quadrature_rate
from gyro_ident.sim.simulation import GyroSimulation, make_config

OMEGA1 = 1e5
DEG = math.pi / 180.0


def _device(quadrature_deg_s: float) -> GyroParams:
    prm = GyroParams(sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3,
                     c2=1e-3, omega_z=0.0, j3=1.0, omega1_rad_s=OMEGA1)
    return prm.replace(kq=kq_from_quadrature_rate(prm, quadrature_deg_s * DEG / OMEGA1))


def _steady_ratio(sigma2: float, c2: float, kq: float, wz: float, p: float, g: float,
                  alpha2: float, b_phi: float) -> complex:
    """R = Bϑ/Bφ of (E12) at steady state, |Bϑ| = |R| Bφ in the cubic's softening, by
    fixed-point iteration."""
    r = 0j
    for _ in range(200):
        d = complex((1 + sigma2) ** 2 - 0.75 * alpha2 * abs(r * b_phi) ** 2 - p * p, c2 * p)
        r = -(kq + 1j * g * wz) / d
    return r


@pytest.mark.parametrize(("quadrature_deg_s", "sigma2"), [(100.0, 3e-4), (0.0, 2e-4),
                                                          (100.0, -1e-4)])
def test_e16_against_root_finding(quadrature_deg_s: float, sigma2: float) -> None:
    """(E16) is exact at a steady state, and its derivatives match finite differences of
    the full (E12) solved for (σ2, ωz) by scipy's fsolve with a perturbed held c2 or kq."""
    prm = _device(quadrature_deg_s)
    p, alpha2, b_phi = prm.p, prm.alpha2, 0.01
    g = (1.0 - prm.j4) * p
    wz, c2, kq = 10.0 * DEG / OMEGA1, prm.c2, prm.kq
    r = _steady_ratio(sigma2, c2, kq, wz, p, g, alpha2, b_phi)
    b2 = abs(r * b_phi) ** 2

    def solve(c2_held: float, kq_held: float) -> float:
        def f(x: np.ndarray) -> list[float]:  # scaled: σ2 in 1e-4, ωz in 1e-6
            s2, w = x[0] * 1e-4, x[1] * 1e-6
            d = complex((1 + s2) ** 2 - 0.75 * alpha2 * b2 - p * p, c2_held * p)
            res = r * d + kq_held + 1j * g * w  # (E12) at steady state
            return [res.real * 1e6, res.imag * 1e6]
        sol = root(f, [sigma2 * 1e4, wz * 1e6], method="lm", tol=1e-15)
        x = sol.x
        assert max(abs(v) for v in f(x)) < 1e-10, sol.message
        return float(x[1]) * 1e-6

    assert solve(c2, kq) == pytest.approx(wz, rel=1e-9)
    # (E16) itself: ωz = (Im R kq − |R|² c2 p)/(g Re R)
    assert (r.imag * kq - abs(r) ** 2 * c2 * p) / (g * r.real) == pytest.approx(wz, rel=1e-9)
    d_c2, d_kq = held_parameter_sensitivity(r, g, p)
    h_c2 = 1e-6 * c2
    fd_c2 = (solve(c2 + h_c2, kq) - solve(c2 - h_c2, kq)) / (2 * h_c2)
    assert d_c2 == pytest.approx(fd_c2, rel=1e-4)
    h_kq = 1e-6 * max(abs(kq), 1e-6)
    fd_kq = (solve(c2, kq + h_kq) - solve(c2, kq - h_kq)) / (2 * h_kq)
    assert d_kq == pytest.approx(fd_kq, rel=1e-4)
    # the docstring's approximation ∂ωz/∂c2 ≈ (ωq² + ωz²)/(ωz c2 + ωq d/p), d = Re D:
    # a relative c2 error ε moves ε (1 + (ωq/ωz)²) ωz at mode matching
    wq, d_re = kq / g, (1 + sigma2) ** 2 - 0.75 * alpha2 * b2 - p * p
    assert d_c2 == pytest.approx((wq**2 + wz**2) / (wz * c2 + wq * d_re / p), rel=0.02)


def _ramp_run(c2_tolerance: float | None) -> tuple[list[Estimate], GyroSimulation,
                                                      list[tuple[float, float]]]:
    """The realism device (quadrature 10× a 10 °/s rate) without a pilot, Brownian and
    pick-off noise, a PLL/AGC drive and a 40 K ramp from 0.2 s to 1.2 s that moves σ2 by
    4e-4, c2 by −13 % and c1 by 8 %; estimated with the parameters' (nominal) c2."""
    prm = _device(100.0)
    k = 40.0
    temperature = TemperatureConfig(profile="ramp:0.2,0,1.2,32", sigma2_per_k=5e-4 / k,
                                    c2_per_k=(1 / 1.2 - 1) / k, c1_per_k=0.1 / k,
                                    drive_detuning_per_k=2e-4 / k)
    cfg = make_config(params=prm, engine="full", dtype="float64", samples_per_period=20,
                      omega_z=f"const:{10 * DEG}", seed=7,
                      brownian={"thermal_variance_rad2": 1e-14},
                      drive={"mode": "pll-agc", "amplitude_setpoint": 0.01},
                      temperature=temperature.model_dump(),
                      noise={"drive_noise_density": 1e-9, "sense_noise_density": 1e-9})
    sim = GyroSimulation(cfg, "g")
    extra = {} if c2_tolerance is None else {"c2_assumed_rel_std": uniform_std(c2_tolerance)}
    ecfg = EstimatorConfig(params=prm, dynamic={"thermal_variance_rad2": 1e-14}, **extra)
    st = initial_state("g")
    out: list[Estimate] = []
    c2_truth: list[tuple[float, float]] = []
    for i in range(52):  # 1.34 s at 318 kS/s
        c = sim.next_chunk(8192)
        assert c.c2_true is not None
        st, ests = step(st, Chunk(gyro_id="g", seq=i, t0=c.t0, dt=c.dt, time_unit=c.time_unit,
                                  drive=c.drive, sense=c.sense, p=c.drive_frequency), ecfg)
        out += ests
        c2_truth.append((c.t0, float(np.mean(c.c2_true))))
    return out, sim, c2_truth


def test_a_drifting_q_without_pilot_is_in_the_published_std() -> None:
    """The nominal-c2 rate is off by about twice the rate at the end of the ramp; with
    the device's stated c2 spread (gyro-sim's ParamsMessage.c2_tolerance_rel, 13 %) the
    published std holds it (none beyond 3 std; rms |error|/std below 1.5, measured 1.28),
    and every estimate says ``quadrature_ambiguous``. Without it the std is the noise's
    alone and most estimates are beyond 3 std (measured 100 %, rms 94): what the
    statement fixes; the warning is still there (a σ2 error of 1e-5 would move 2 °/s),
    through the ramp, which the filter flags ``transient`` throughout."""
    tol = TemperatureConfig(profile="ramp:0.2,0,1.2,32", c2_per_k=(1 / 1.2 - 1) / 40.0
                            ).c2_tolerance_rel(True)
    assert tol == pytest.approx(0.1333, rel=1e-3)
    rate = 10 * DEG
    for told in (False, True):
        ests, _, c2_truth = _ramp_run(tol if told else None)
        late = [e for e in ests if e.t > 0.5]
        assert len(late) > 500
        err = np.array([e.omega_z * OMEGA1 - rate for e in late])
        std = np.array([e.omega_z_std * OMEGA1 for e in late])
        z = np.abs(err) / std
        assert np.median(np.abs(err)) > 0.5 * rate  # the assumption fails on this ramp
        ambiguous = np.mean([any(w.code == "quadrature_ambiguous" for w in e.warnings)
                             for e in late])
        if told:
            assert np.mean(z > 3.0) == 0.0, np.max(z)
            assert 0.3 < math.sqrt(float(np.mean(z**2))) < 1.5
            assert ambiguous == 1.0
            e = late[-1]
            assert e.c2_std == pytest.approx(1e-3 * uniform_std(tol))
            assert e.q_factor_std is not None and e.q_factor is not None
            assert e.q_factor_std == pytest.approx(e.q_factor * uniform_std(tol))
            # the truth is within the stated spread
            assert all(abs(c2 / 1e-3 - 1) <= tol * (1 + 1e-9) for _, c2 in c2_truth)
        else:
            assert np.mean(z > 3.0) > 0.5
            assert late[-1].c2_std == 0.0
            assert ambiguous >= 0.95
