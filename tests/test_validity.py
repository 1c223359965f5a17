"""Validity of the multiple-scales solution: the domain check against measured drift."""

from __future__ import annotations

import pytest

from gyro_ident.model.validity import LIMITS, measure_validity, msm_validity
from gyro_ident.params import preset


def test_set5_is_inside_the_domain() -> None:
    rep = msm_validity(preset("SET5"))
    assert rep.ok, rep.reasons
    assert rep.reasons == []
    assert rep.amplitude1 == pytest.approx(0.005, rel=0.01)  # a10 is the largest a1


def test_fig4_is_outside_the_domain() -> None:
    rep = msm_validity(preset("FIG4"))
    assert not rep.ok
    assert any("α·a²" in r for r in rep.reasons)
    assert rep.amplitude1 > 0.15  # the doubled resonance drives a1 to ~0.22


def test_detuning_and_damping_limits_are_reported() -> None:
    rep = msm_validity(preset("SET5").replace(sigma2=0.3, c1=0.02))
    assert not rep.ok
    assert any("detuning" in r for r in rep.reasons)
    assert any("damping" in r for r in rep.reasons)


def test_free_lightly_damped_motion_is_limited_by_accumulated_drift() -> None:
    """docs/validity.md: free SET5 (f0 = 0, c = 1e-5) drifts 8 % at a0 = 0.08 over 20000."""
    free = preset("SET5").replace(f0=0.0, c1=1e-5, c2=1e-5)
    assert msm_validity(free.replace(a10=0.02, a20=0.02)).ok
    rep = msm_validity(free.replace(a10=0.08, a20=0.08))
    assert not rep.ok
    assert any("drift" in r for r in rep.reasons)
    assert rep.nonlinearity < LIMITS.nonlinearity  # the drift rule is what catches it
    # over a short span the same motion is fine
    assert msm_validity(free.replace(a10=0.08, a20=0.08), tau_max=500.0).ok


@pytest.mark.parametrize("name", ["SET5", "FIG4"])
def test_check_agrees_with_measured_drift(name: str) -> None:
    """The cheap check and the reference integration of (10)-(11) tell the same story."""
    prm = preset(name)
    meas = measure_validity(prm, 2000.0)
    ok = msm_validity(prm).ok
    if ok:
        assert meas.worst < 0.01
        assert meas.a1_max_rel is not None and meas.a1_max_rel < 0.01
    else:
        assert meas.worst > 0.05


def test_limits_model_is_frozen() -> None:
    with pytest.raises(ValueError):
        LIMITS.model_validate({"nonlinearity": 1.0, "bogus": 2.0})
