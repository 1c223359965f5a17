"""The slow-flow coefficients k1, m, K1, K2 of (50)-(53): one definition, every user agrees.

The reference is the paper's printed expressions, typed here independently of the code:
k1 = (j2−j3)(2+σ2)ωz/4 (50), m = −(j4−1)(σ2−2)ωz/4 (51), K1 = (4j1+(j2−j3)(j4−1))ωz²/8
(52), K2 = (j3−j2+(4+j2−j3)j4)ωz²/8 (53).
"""

from __future__ import annotations

import numpy as np
import pytest

from gyro_ident.model import special_cases, steady_solve
from gyro_ident.model.coefficients import coefficients_kernel, slow_flow_coefficients
from gyro_ident.model.slow_flow import slow_flow_complex
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.engine_msm import _coefficients, slow_params_vector, slow_rhs_rotating

DEVICE = GyroParams(sigma1=1e-4, sigma2=-3e-3, f0=1e-6, alpha1=0.7, alpha2=1.3, c1=2e-5,
                    c2=3e-5, omega_z=4e-4, j1=0.08, j2=0.03, j3=0.91, j4=0.05)


def _printed(j1: float, j2: float, j3: float, j4: float, s2: float, wz: float
             ) -> tuple[float, float, float, float]:
    return ((j2 - j3) * (2 + s2) * wz / 4, -(j4 - 1) * (s2 - 2) * wz / 4,
            (4 * j1 + (j2 - j3) * (j4 - 1)) * wz**2 / 8,
            (j3 - j2 + (4 + j2 - j3) * j4) * wz**2 / 8)


@pytest.mark.parametrize("prm", [DEVICE, preset("SET1"), preset("FIG4"), preset("SET5")])
def test_function_equals_the_printed_expressions(prm: GyroParams) -> None:
    got = slow_flow_coefficients(prm)
    want = _printed(prm.j1, prm.j2, prm.j3, prm.j4, prm.sigma2, prm.omega_z)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0.0)


def test_arrays_broadcast_like_scalars() -> None:
    s2 = np.linspace(-0.01, 0.01, 5)
    wz = np.linspace(1e-4, 1e-3, 5)
    arr = slow_flow_coefficients(DEVICE, omega_z=wz, sigma2=s2)
    for i in range(5):
        one = slow_flow_coefficients(DEVICE, omega_z=float(wz[i]), sigma2=float(s2[i]))
        for a, b in zip(arr, one, strict=True):
            assert float(np.asarray(a)[i]) == pytest.approx(float(b), rel=1e-15)


def test_compiled_copy_in_the_msm_engine_agrees() -> None:
    args = (DEVICE.j1, DEVICE.j2, DEVICE.j3, DEVICE.j4, DEVICE.sigma2, DEVICE.omega_z)
    np.testing.assert_allclose(_coefficients(*args), coefficients_kernel(*args), rtol=1e-15)


def test_slow_flow_linear_part_uses_the_coefficients() -> None:
    """∂Ḃ2/∂B1 = m and ∂Ḃ1/∂B2 = −k1, K1, K2 as the linear self-terms (at zero amplitude)."""
    prm = DEVICE.replace(alpha1=0.0, alpha2=0.0, f0=0.0)
    k1, m, kk1, kk2 = _printed(prm.j1, prm.j2, prm.j3, prm.j4, prm.sigma2, prm.omega_z)
    eps = 1e-9
    d1, d2 = slow_flow_complex(0.0, np.array([0j]), np.array([eps + 0j]), prm)
    assert complex(d1[0]) / eps == pytest.approx(-k1, rel=1e-6)
    d1, d2 = slow_flow_complex(0.0, np.array([eps + 0j]), np.array([0j]), prm)
    assert complex(d2[0]) / eps == pytest.approx(m, rel=1e-6)
    assert complex(d1[0]) / eps == pytest.approx(-0.5 * prm.c1 + 1j * kk1, rel=1e-6)
    # and in the compiled rotating-frame flow of the msm engine
    vec = slow_params_vector(prm)
    e1, e2 = slow_rhs_rotating(0j, eps + 0j, prm.omega_z, prm.sigma2, vec)
    assert e1 / eps == pytest.approx(-k1, rel=1e-6)
    assert e2 / eps == pytest.approx(-0.5 * prm.c2 + 1j * (prm.sigma2 + kk2 - prm.sigma1),
                                     rel=1e-6)


def test_steady_state_solvers_agree() -> None:
    prm = preset("SET1")  # j2 = j4 = 0: the reduced solver's case
    s1 = np.array([-0.004, 0.001])
    s2 = np.array([-0.003, 0.002])
    k1, m, kk1, kk2, _, _ = steady_solve.reduced_coefficients(prm, s1, s2)
    for i in range(2):
        want = _printed(prm.j1, prm.j2, prm.j3, prm.j4, float(s2[i]), prm.omega_z)
        np.testing.assert_allclose([k1[i], m[i], kk1[i], kk2[i]], want, rtol=1e-14)


def test_case2_solve_uses_the_same_coefficients() -> None:
    """Case 2's linear 2×2 system is the slow flow's with the shared coefficients."""
    prm = preset("SET2")
    a1c, a2c = special_cases.case2_solve(prm)
    k1, m, kk1, kk2 = _printed(prm.j1, prm.j2, prm.j3, prm.j4, prm.sigma2, prm.omega_z)
    r1 = (-0.5 * prm.c1 + 1j * (kk1 - prm.sigma1)) * a1c - k1 * a2c - prm.f0 / 2
    r2 = m * a1c + (-0.5 * prm.c2 + 1j * (prm.sigma2 + kk2 - prm.sigma1)) * a2c
    assert abs(r1) < 1e-12 * prm.f0 and abs(r2) < 1e-12 * prm.f0


def test_loaded_gimbal_rate_is_the_slowest_eigenvalue_of_the_linear_slow_flow() -> None:
    """With a well-damped plate (c2 ≫ coupling), −μ1 ≈ the gimbal-like eigenvalue's real
    part of the linear autonomous slow flow (α = 0, f0 = 0)."""
    from gyro_ident.model.coefficients import loaded_gimbal_rate
    from gyro_ident.model.slow_flow import autonomous_jacobian

    prm = GyroParams(sigma1=0.0, sigma2=1e-4, f0=0.0, alpha1=0.0, alpha2=0.0, c1=1e-4,
                     c2=2e-3, omega_z=1e-4, j3=1.0)
    eig = np.linalg.eigvals(autonomous_jacobian(0j, 0j, prm))
    slow = max(eig.real)
    # first order in the coupling: the next term is ~ |k1 m|/(c2/2)² = 2.5e-3 relative here
    assert -slow == pytest.approx(loaded_gimbal_rate(prm), rel=5e-3)


def test_estimator_users_agree() -> None:
    """identify's K of (53) and the fold index's ν and μ1 come from the same coefficients."""
    import math

    from gyro_ident.estimator import warnings
    from gyro_ident.estimator.demodulation import identify

    prm = DEVICE
    k1, m, _, kk2 = _printed(prm.j1, prm.j2, prm.j3, prm.j4, prm.sigma2, prm.omega_z)
    assert identify._k(prm) * prm.omega_z**2 / 8 == pytest.approx(kk2, rel=1e-14)
    # the fold index recomputed from the printed coefficients (module docstring's formula)
    nu = prm.sigma2 - prm.sigma1 + kk2
    mu1 = 0.5 * prm.c1 + (k1 * m / complex(0.5 * prm.c2, -nu)).real
    mu1_res = 0.5 * prm.c1 + k1 * m / (0.5 * prm.c2)

    def cusp(k: float, force: float, mu: float) -> float:
        return abs(k) * force**2 / (8 * mu**3 / (3 * math.sqrt(3)))

    want = max(cusp(0.375 * prm.alpha1, 0.5 * prm.f0, mu1),
               cusp(0.375 * prm.alpha2, abs(m) * 0.5 * abs(prm.f0) / mu1_res, 0.5 * prm.c2))
    assert warnings.fold_index(prm, prm.omega_z, prm.sigma2) == pytest.approx(want, rel=1e-12)
