"""The environment holds exactly the versions of ``requirements.lock``.

``python3 dev.py test`` installs from the lock; this checks the result independently of
dev.py: each pin whose marker applies here against the installed distribution's metadata,
and each pin against the ranges pyproject.toml declares.
"""

from __future__ import annotations

import importlib.metadata as md
import re
import tomllib
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def _pins() -> list[tuple[str, str, str | None]]:
    pins = []
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        m = PIN.match(line)
        if m:
            pins.append((canonicalize_name(m[1]), m[2], m[3]))
    return pins


def test_lock_pins_every_distribution_with_hashes() -> None:
    text = (ROOT / "requirements.lock").read_text()
    blocks = [b for b in re.split(r"\n(?=[A-Za-z0-9])", text) if "==" in b.split("\n")[0]]
    assert len(blocks) == len(_pins()) > 20
    for block in blocks:
        assert "--hash=sha256:" in block, block.split("\n")[0]


def test_installed_versions_equal_the_lock() -> None:
    wrong = []
    applied = 0
    for name, version, marker in _pins():
        if marker and not Marker(marker).evaluate():
            continue
        applied += 1
        try:
            got = md.version(name)
        except md.PackageNotFoundError:
            got = "not installed"
        if got != version:
            wrong.append(f"{name}: locked {version}, installed {got}")
    assert applied > 20
    assert not wrong, "; ".join(wrong)


@pytest.mark.parametrize("group", ["dependencies", "dev"])
def test_pyproject_ranges_admit_the_locked_versions(group: str) -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = (project["dependencies"] if group == "dependencies"
                else project["optional-dependencies"][group])
    locked = {}
    for name, version, marker in _pins():
        if not marker or Marker(marker).evaluate():
            locked[name] = version
    for spec in declared:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in locked, f"{req.name} is declared but not locked"
        assert req.specifier.contains(locked[name], prereleases=True), (
            f"{req.name} {locked[name]} is outside pyproject's {req.specifier}")
