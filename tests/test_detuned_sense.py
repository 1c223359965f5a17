"""Far from mode matching the sense envelope fixes ωz/σ2 only: SET4 (σ2 = −0.0394, some
350 sense bandwidths from the drive) with a rate, the estimator told the exact device.
The dynamic filter's σ2 leaves its prior during the start-up and takes ωz along (to half
the truth); the published std holds that displacement (E19), so the estimates stay
within 3 std of the simulator's rate. Truth: the simulator's ωz (the engine is checked
against solve_ivp in tests/test_simulation.py)."""

from __future__ import annotations

import numpy as np

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import preset
from gyro_ident.sim.simulation import GyroSimulation, make_config


def test_a_detuned_sense_mode_is_published_inside_its_std() -> None:
    prm = preset("SET4")
    wz = 2e-4
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, seed=0, omega_z=f"const:{wz}",
                                     noise=dict(drive_noise_density=1e-7,
                                                sense_noise_density=1e-7)), "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    z, moved = [], []
    for _ in range(400):
        c = sim.next_chunk(1000)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense), cfg)
        for e in ests:
            if e.tau > 20_000.0:  # past one gimbal time constant 2/c1
                z.append(abs(e.omega_z - wz) / e.omega_z_std)
                moved.append(abs(e.sigma2_est - prm.sigma2))
    assert len(z) > 1000
    assert float(np.median(moved)) > 0.01  # the filter's σ2 has left its prior (std 1e-3)
    assert float(np.mean(np.asarray(z) > 3.0)) <= 0.03
