"""Parameters: presets (MODEL.md section 9), conversion (9), validation messages."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, ValidationError

from gyro_ident.errors import ParameterError
from gyro_ident.params import (
    PRESETS,
    GyroParams,
    PhysicalParams,
    load_params,
    params_from_mapping,
    preset,
)
from gyro_ident.validation import (
    did_you_mean,
    format_validation_error,
    model_keys,
    unknown_choice,
)


def test_presets_hold_the_papers_values() -> None:
    # MODEL.md section 9 / paper SET5 (Fig. 13) and FIG3 (p, w given directly)
    s5 = preset("set5")
    assert (s5.f0, s5.c1, s5.c2, s5.omega_z, s5.j3) == (4.5e-6, 5e-4, 5e-4, 8e-4, 1.0)
    fig3 = PRESETS["FIG3"]
    assert fig3.p == pytest.approx(0.021, abs=1e-15)
    assert fig3.w == pytest.approx(0.8, abs=1e-15)
    s1 = PRESETS["SET1"]
    assert s1.sigma2 == -0.00333 and s1.j1 == 0.0769 and s1.j3 == 0.923
    # τmax = 20000 corresponds to about 1.32 s (paper, SET1)
    assert 20000.0 / s1.omega1_rad_s == pytest.approx(1.32)
    assert set(PRESETS) == {"FIG3", "FIG4", "SET1", "SET2", "SET3", "SET4", "SET5", "SET6"}


def test_physical_conversion_follows_eq_9() -> None:
    # Ix+Jx = 2, k11 = 8 -> ω1 = 2; Jy = 0.5, k21 = 2.42 -> ω2 = 2.2 -> w = 1.1
    phys = PhysicalParams(Ix=1.5, Iy=0.7, Iz=1.2, Jx=0.5, Jy=0.5, Jz=0.9, k11=8.0, k12=0.4,
                          k21=2.42, k22=0.1, C1=0.004, C2=0.001, M0=0.08, P=2.1, Omega_z=0.02)
    d = phys.to_dimensionless()
    assert d.omega1_rad_s == pytest.approx(2.0)
    assert d.p == pytest.approx(2.1 / 2.0)
    assert d.w == pytest.approx(1.1)
    assert d.c1 == pytest.approx(0.004 / (2.0 * 2.0))
    assert d.c2 == pytest.approx(0.001 / (0.5 * 2.0))
    assert d.alpha1 == pytest.approx(0.4 / (2.0 * 4.0))
    assert d.alpha2 == pytest.approx(0.1 / (0.5 * 4.0))
    assert d.f0 == pytest.approx(0.08 / (2.0 * 4.0))
    assert d.omega_z == pytest.approx(0.01)
    assert d.j1 == pytest.approx((1.2 + 0.9 - 0.7 - 0.5) / 2.0)
    assert d.j2 == pytest.approx((0.9 - 0.5) / 2.0)
    assert d.j3 == pytest.approx(0.5 / 2.0)
    assert d.j4 == pytest.approx((0.9 - 0.5) / 0.5)


@pytest.mark.parametrize(
    ("change", "field"),
    [({"c1": -1e-5}, "c1"), ({"c2": math.nan}, "c2"), ({"f0": math.inf}, "f0"),
     ({"bogus": 1.0}, "bogus"), ({"sigma1": -2.0}, "sigma1"), ({"a10": -0.1}, "a10")],
)
def test_bad_values_name_the_field(change: dict[str, float], field: str) -> None:
    with pytest.raises(ParameterError, match=field):
        PRESETS["SET5"].replace(**change)


def test_non_positive_inertia_is_rejected_by_name(tmp_path) -> None:
    f = tmp_path / "dev.toml"
    f.write_text("Ix = 0.0\nIy = 1\nIz = 1\nJx = 1\nJy = 1\nJz = 1\nk11 = 1\nk21 = 1\n"
                 "C1 = 0\nC2 = 0\nM0 = 1\nP = 1\n")
    with pytest.raises(ParameterError, match=r"Ix: .*greater than 0"):
        load_params(f)


def test_files_and_base(tmp_path) -> None:
    toml = tmp_path / "mine.toml"
    toml.write_text('base = "SET5"\nsigma2 = 0.0003\n')
    p = load_params(str(toml))
    assert p.sigma2 == 0.0003 and p.c2 == 5e-4
    js = tmp_path / "mine.json"
    js.write_text(json.dumps({"p": 0.5, "w": 0.8, "f0": 1e-3, "c1": 0.0, "c2": 0.0}))
    q = load_params(js)
    assert q.sigma1 == pytest.approx(-0.5) and q.sigma2 == pytest.approx(-0.2)
    bad = tmp_path / "bad.toml"
    bad.write_text("c1 = = 3")
    with pytest.raises(ParameterError, match="cannot parse"):
        load_params(bad)
    with pytest.raises(ParameterError, match="neither a parameter set"):
        load_params(tmp_path / "missing.toml")
    with pytest.raises(ParameterError, match="both"):
        params_from_mapping({"p": 1.0, "sigma1": 0.0, "f0": 0, "c1": 0, "c2": 0}, "x")


def test_params_are_frozen() -> None:
    with pytest.raises(Exception, match="frozen"):
        PRESETS["SET5"].c1 = 1.0  # type: ignore[misc]


def test_did_you_mean_names_the_closest_names() -> None:
    keys = list(GyroParams.model_fields)
    # one transposition from sigma2 (difflib ratio 5/6), sigma1 one step further (2/3)
    assert did_you_mean("sigam2", keys) == "did you mean 'sigma2'?"
    # equally close to both: both, best first in difflib's order
    assert did_you_mean("sigma3", keys) in ("did you mean 'sigma2' or 'sigma1'?",
                                            "did you mean 'sigma1' or 'sigma2'?")
    assert did_you_mean("F0", keys) == "did you mean 'f0'?"  # case-insensitive
    assert did_you_mean("SET55", PRESETS) == "did you mean 'SET5'?"
    # nothing close: the known names, or nothing
    assert did_you_mean("zzzz", ["a1", "b2"]) == "known: a1, b2"
    assert did_you_mean("zzzz", ["a1", "b2"], list_known=False) == ""
    assert did_you_mean("x", []) == ""
    assert unknown_choice("kind", "rmap", ["const", "ramp", "sine"]) == (
        "unknown kind 'rmap', did you mean 'ramp'? (one of const, ramp, sine)")
    assert unknown_choice("kind", "zz", ["const", "ramp"]) == (
        "unknown kind 'zz' (one of const, ramp)")


def test_unknown_keys_and_presets_name_the_closest(tmp_path) -> None:
    with pytest.raises(ParameterError, match=r"sigam2: unknown key .*did you mean 'sigma2'\?"):
        params_from_mapping({"base": "SET5", "sigam2": 1e-4}, "f.toml")
    # p, w and base are keys of a parameter file too
    with pytest.raises(ParameterError, match=r"bse: unknown key .*did you mean 'base'\?"):
        params_from_mapping({"bse": "SET5"}, "f.toml")
    with pytest.raises(ParameterError, match=r"KQ: unknown key .*did you mean 'Kq'\?"):
        params_from_mapping({"Ix": 1, "Iy": 1, "Iz": 1, "Jx": 1, "Jy": 1, "Jz": 1, "k11": 1,
                             "k21": 1, "C1": 0, "C2": 0, "M0": 1, "P": 1, "KQ": 0.1}, "f")
    with pytest.raises(ParameterError, match=r"unknown parameter set 'SET55'; did you mean "
                                             r"'SET5'\?"):
        preset("SET55")
    with pytest.raises(ParameterError, match=r"nor an existing file; did you mean 'SET5'\?"):
        load_params("SET55")
    # a path is not a misspelt preset
    with pytest.raises(ParameterError, match=r"nor an existing file$"):
        load_params(tmp_path / "SET5.toml")
    with pytest.raises(ParameterError, match=r"did you mean 'sigma2'\?"):
        preset("SET5").replace(sigam2=1e-4)


class _Inner(BaseModel):
    model_config = ConfigDict(extra="forbid")
    bandwidth: float = 1.0


class _Outer(BaseModel):
    model_config = ConfigDict(extra="forbid")
    inner: _Inner | None = None
    items: list[_Inner] = []
    rate: float = 0.0


def test_keys_of_nested_models_are_suggested_where_the_key_is() -> None:
    assert model_keys(_Outer) == ["inner", "items", "rate"]
    assert model_keys(_Outer, ("inner",)) == ["bandwidth"]
    assert model_keys(_Outer, ("items", 0)) == ["bandwidth"]
    assert model_keys(_Outer, ("rate",)) == []
    with pytest.raises(ValidationError) as err:
        _Outer.model_validate({"rat": 1.0, "inner": {"bandwith": 2.0},
                               "items": [{"bandwidht": 3.0}]})
    text = format_validation_error(err.value, model=_Outer)
    assert "rat: unknown key (got 1.0), did you mean 'rate'?" in text
    assert "inner.bandwith: unknown key (got 2.0), did you mean 'bandwidth'?" in text
    assert "items.0.bandwidht: unknown key (got 3.0), did you mean 'bandwidth'?" in text
    assert format_validation_error(err.value).count("did you mean") == 0  # no model: no hint


@pytest.mark.parametrize("name, text, words", [
    ("nested.json", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("nested.toml", "a = " + "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("bool.json", '{"base": "SET5", "sigma2": true}', "sigma2: a number is expected (got True)"),
    ("str.json", '{"base": "SET5", "j1": "1e-3"}', "j1: a number is expected (got '1e-3')"),
    ("str.toml", 'base = "SET5"\nc2 = "5e-4"', "c2: a number is expected"),
    ("dup.json", '{"base": "SET5", "base": "SET1"}', "key 'base' given twice"),
    ("big.json", '{"base": "SET5", "x": "' + "a" * 1_000_000 + '"}', "x: unknown key"),
])
def test_a_bad_parameter_file_is_one_short_line(tmp_path: Path, name: str, text: str,
                                                words: str) -> None:
    """Nesting that would exhaust the parser's recursion, a bool or a string where a
    number belongs (pydantic would take ``true`` as 1.0), a key given twice (json keeps
    the last), a megabyte value: each one ParameterError of at most a few hundred
    characters naming what is wrong."""
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ParameterError) as info:
        load_params(path)
    message = str(info.value)
    assert words in message and len(message) < 400 and "\n" not in message, message[:500]


def test_numbers_and_nulls_in_a_file_still_load(tmp_path: Path) -> None:
    path = tmp_path / "ok.json"
    path.write_text('{"base": "SET5", "alpha1": 2, "c2": 5e-4, "omega1_rad_s": null}')
    prm = load_params(path)
    assert (prm.alpha1, prm.c2, prm.omega1_rad_s) == (2.0, 5e-4, None)
