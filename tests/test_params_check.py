"""Physical checks of device parameters (gyro_ident.protocol.params_check)."""

from __future__ import annotations

import pytest

from gyro_ident.params import preset
from gyro_ident.protocol.params_check import check_physical, physical_problems


def test_the_paper_sets_are_usable() -> None:
    for name in ("SET1", "SET2", "SET3", "SET4", "SET5", "SET6"):
        assert physical_problems(preset(name)) == []


@pytest.mark.parametrize(("change", "word"), [
    ({"c2": 0.0}, "c2"), ({"c1": 0.0}, "c1"), ({"f0": 0.0}, "f0"),
    ({"c2": 1e308}, "c2"), ({"c1": 1.0}, "c1"),
])
def test_unusable_sets_are_refused_with_the_reason(change: dict[str, float], word: str) -> None:
    prm = preset("SET5").replace(**change)
    with pytest.raises(ValueError, match=word):
        check_physical(prm)
