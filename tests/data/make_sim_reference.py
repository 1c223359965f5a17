"""Write ``tests/data/sim_reference.npz``: simulator output with every new option at its default.

The file pins the signals of the simulator as it was before the device-error terms of
docs/device-errors.md (quadrature, Brownian noise, pilot tone, PLL/AGC drive, temperature
scenarios) were added; ``tests/test_sim_defaults.py`` checks that the defaults still give
these samples bit for bit. Regenerate only on a deliberate change of the default signals::

    .venv/bin/python tests/data/make_sim_reference.py
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gyro_ident.params import preset
from gyro_ident.sim.simulation import GyroSimulation, make_config

#: name -> SimConfig keyword arguments; each simulated for N samples in chunks of 700.
CASES: dict[str, dict[str, Any]] = {
    "set5_full": dict(params=preset("SET5"), engine="full", dtype="float64"),
    "set5_msm": dict(params=preset("SET5"), engine="msm", dtype="float64"),
    "set1_full_noise": dict(
        params=preset("SET1"), engine="full", dtype="float64", fs_hz=60000.0,
        noise=dict(drive_noise_density=1e-7, sense_noise_density=2e-7,
                   bias_instability=1e-3, rate_random_walk=1e-3, sigma2_drift_per_s=1e-4)),
    "set1_msm_profile": dict(
        params=preset("SET1"), engine="msm", dtype="float32", fs_hz=60000.0,
        omega_z="steps:0=1.0,0.02=2.0"),
}
N = 3000
CHUNK = 700


def generate() -> dict[str, np.ndarray]:
    """The arrays written to the file (``<case>_drive``, ``<case>_sense``)."""
    out: dict[str, np.ndarray] = {}
    for name, kw in CASES.items():
        sim = GyroSimulation(make_config(**kw), "g1")
        parts = []
        done = 0
        while done < N:
            parts.append(sim.next_chunk(min(CHUNK, N - done)))
            done += parts[-1].n
        out[f"{name}_drive"] = np.concatenate([c.drive for c in parts])
        out[f"{name}_sense"] = np.concatenate([c.sense for c in parts])
    return out


if __name__ == "__main__":
    target = Path(__file__).with_name("sim_reference.npz")
    np.savez_compressed(target, **generate())
    print(target)
