"""The published ωz std in regimes where the dynamic filter's own variance missed the
error (found by a sweep over devices; bench/honesty.py), the estimator told the exact
device, no pilot. Truth: the simulator's constant rate (the engine is checked against
solve_ivp in tests/test_simulation.py).

* Far from mode matching the envelope fixes ωz/σ2 only: SET4 (σ2 = −0.0394, some 350
  sense bandwidths from the drive). The filter's σ2 leaves its prior during the
  start-up and takes ωz along (to half the truth); the std holds that displacement
  (E19).
* A quadrature 10× the rate (SET5, kq = 0.008): the rate error is the filter's σ2 error
  through the quadrature, 2 ωq δσ2/c2; its σ2 std is right, its ωz std held a third of
  the error; the std adds the σ2 std through the quadrature (E20).
"""

from __future__ import annotations

import numpy as np

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import GyroParams, preset
from gyro_ident.sim.simulation import GyroSimulation, make_config


def _run(prm: GyroParams, wz: float, noise: float, after_tau: float
         ) -> tuple[np.ndarray, np.ndarray]:
    """|error|/std and |σ2 − told| of the estimates after ``after_tau`` (400 chunks)."""
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, seed=0, omega_z=f"const:{wz}",
                                     noise=dict(drive_noise_density=noise,
                                                sense_noise_density=noise)), "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    z, moved = [], []
    for _ in range(400):
        c = sim.next_chunk(1000)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        for e in ests:
            if e.tau > after_tau:
                z.append(abs(e.omega_z - wz) / e.omega_z_std)
                moved.append(abs(e.sigma2_est - prm.sigma2))
    return np.asarray(z), np.asarray(moved)


def test_a_detuned_sense_mode_is_published_inside_its_std() -> None:
    z, moved = _run(preset("SET4"), 2e-4, 1e-7, 20_000.0)  # past one 2/c1
    assert z.size > 1000
    assert float(np.median(moved)) > 0.01  # the filter's σ2 has left its prior (std 1e-3)
    assert float(np.mean(z > 3.0)) <= 0.03


def test_a_quadrature_ten_times_the_rate_is_published_inside_its_std() -> None:
    prm = preset("SET5").replace(kq=0.008)
    z, _ = _run(prm, prm.omega_z, 1e-6, 8_000.0)
    assert z.size > 1000
    assert float(np.mean(z > 3.0)) <= 0.03
    assert float(np.median(z)) > 0.2  # and not blown up out of use
