"""A quadrature 10× the rate without a pilot tone, the estimator told the exact device
(SET5 with kq = 0.008): the rate error is the filter's σ2 error moved through the
quadrature, 2 ωq δσ2/c2. The filter's σ2 std is right, but its ωz std held a third of
that error; the published std adds the σ2 std through the quadrature (E20). Truth: the
simulator's constant rate."""

from __future__ import annotations

import numpy as np

from gyro_ident.estimator.pipeline import Chunk, EstimatorConfig, initial_state, step
from gyro_ident.params import preset
from gyro_ident.sim.simulation import GyroSimulation, make_config


def test_a_quadrature_ten_times_the_rate_is_published_inside_its_std() -> None:
    prm = preset("SET5").replace(kq=0.008)
    wz = prm.omega_z
    sim = GyroSimulation(make_config(params=prm, engine="full", dtype="float64",
                                     samples_per_period=20, seed=0, omega_z=f"const:{wz}",
                                     noise=dict(drive_noise_density=1e-6,
                                                sense_noise_density=1e-6)), "g")
    cfg = EstimatorConfig(params=prm)
    st = initial_state("g")
    z = []
    for _ in range(400):
        c = sim.next_chunk(1000)
        st, ests = step(st, Chunk(gyro_id="g", seq=c.seq, t0=c.t0, dt=c.dt,
                                  time_unit=c.time_unit, drive=c.drive, sense=c.sense),
                        cfg)
        z += [abs(e.omega_z - wz) / e.omega_z_std for e in ests if e.tau > 8_000.0]
    assert len(z) > 1000
    assert float(np.mean(np.asarray(z) > 3.0)) <= 0.03
    assert float(np.median(z)) > 0.2  # and not blown up out of use
