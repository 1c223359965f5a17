"""Every device-error option at its default reproduces the earlier simulator bit for bit.

The reference samples (``tests/data/sim_reference.npz``) were written by
``tests/data/make_sim_reference.py`` from the simulator before quadrature, Brownian noise,
the pilot tone, the PLL/AGC drive and temperature scenarios existed.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data"


def _maker():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("make_sim_reference",
                                                  DATA / "make_sim_reference.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_defaults_reproduce_the_reference_signals_bit_for_bit() -> None:
    ref = np.load(DATA / "sim_reference.npz")
    new = _maker().generate()
    assert sorted(new) == sorted(ref.files)
    for key in ref.files:
        a, b = new[key], ref[key]
        assert a.dtype == b.dtype, key
        diff = float(np.max(np.abs(a.astype(float) - b.astype(float))))
        assert np.array_equal(a, b), f"{key}: differs by up to {diff:.3g}"


def test_explicit_defaults_equal_omitted_options() -> None:
    """The new settings spelled out at their defaults change nothing, in both engines."""
    from gyro_ident.params import preset
    from gyro_ident.sim.simulation import GyroSimulation, make_config

    for engine in ("full", "msm"):
        base = dict(engine=engine, dtype="float64")
        plain = GyroSimulation(make_config(params=preset("SET5"), **base), "g1").next_chunk(1500)
        spelled = GyroSimulation(make_config(
            params=preset("SET5").replace(kq=0.0), drive=dict(mode="open-loop"), pilot=None,
            brownian=None, temperature=None, **base), "g1").next_chunk(1500)
        assert np.array_equal(plain.drive, spelled.drive)
        assert np.array_equal(plain.sense, spelled.sense)
        assert spelled.drive_frequency == preset("SET5").p
        assert spelled.drive_effort == preset("SET5").f0
