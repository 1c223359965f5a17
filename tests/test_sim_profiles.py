"""ωz profiles: every spec kind and clear errors for bad specs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gyro_ident.errors import UsageError
from gyro_ident.sim.profiles import OmegaProfile


def test_const() -> None:
    p = OmegaProfile.from_spec("const:0.0008", physical=False)
    np.testing.assert_array_equal(p.values(np.array([0.0, 1e6])), [0.0008, 0.0008])
    assert p.value_unit == "1"


def test_steps_hold_from_each_time_on() -> None:
    p = OmegaProfile.from_spec("steps:0=1, 2.5=-3,10=7", physical=True)
    t = np.array([0.0, 1.0, 2.4999, 2.5, 9.99, 10.0, 1e9])
    np.testing.assert_array_equal(p.values(t), [1, 1, 1, -3, -3, 7, 7])
    assert p.value_unit == "rad/s"
    first_late = OmegaProfile.from_spec("steps:5=2,6=3", physical=True)
    assert first_late.values(np.array([0.0]))[0] == 2.0  # first value from 0


def test_ramp() -> None:
    p = OmegaProfile.from_spec("ramp:1,0,3,10", physical=True)
    np.testing.assert_allclose(p.values(np.array([0.0, 1.0, 2.0, 2.5, 3.0, 99.0])),
                               [0, 0, 5, 7.5, 10, 10])


def test_sine_frequency_in_hz() -> None:
    p = OmegaProfile.from_spec("sine:1,2,50", physical=True)
    t = np.array([0.0, 1 / 200, 1 / 100, 3 / 200])
    np.testing.assert_allclose(p.values(t), [1, 3, 1, -1], atol=1e-12)
    assert p(t).shape == (4,)


def test_csv_linear_interpolation(tmp_path: Path) -> None:
    f = tmp_path / "rate.csv"
    f.write_text("time,value\n0,0\n1,10\n3,-10\n")
    p = OmegaProfile.from_spec(f"csv:{f}", physical=True)
    np.testing.assert_allclose(p.values(np.array([-1.0, 0.5, 2.0, 5.0])), [0, 5, 0, -10])


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("0.0008", "expected KIND:ARGS"),
        ("square:1", "unknown kind 'square'"),
        ("const:abc", "the value must be a number"),
        ("const:nan", "must be finite"),
        ("steps:0=1,x=2", "a step time must be a number"),
        ("steps:0=1,1", "must be T=V"),
        ("steps:2=1,1=2", "must increase strictly"),
        ("ramp:0,1,2", "4 numbers"),
        ("ramp:3,0,1,1", "T1 > T0"),
        ("sine:1,2", "3 numbers"),
        ("sine:1,2,-1", "FREQ must be >= 0"),
        ("csv:/nonexistent/rate.csv", "cannot read"),
    ],
)
def test_bad_specs_name_the_problem(spec: str, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        OmegaProfile.from_spec(spec, physical=True)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "holds no time,value rows"),
        ("time,value\n0,1\n0,2\n", r"rate.csv:3: times must increase"),
        ("0,1\n1,zz\n", r"rate.csv:2: time and value must be numbers"),
        ("0\n", r"rate.csv:1: expected two columns"),
    ],
)
def test_bad_csv_files(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "rate.csv"
    f.write_text(text)
    with pytest.raises(UsageError, match=match):
        OmegaProfile.from_spec(f"csv:{f}", physical=True)


def test_constant_helper() -> None:
    p = OmegaProfile.constant(math.pi, physical=False)
    assert p.values(np.zeros(3)).tolist() == [math.pi] * 3
