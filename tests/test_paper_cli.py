"""``gyro-ident paper``: a real subprocess, results.json, figures; SET5 identification."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gyro_ident.paper.results import REQUIRED_KEYS
from gyro_ident.paper.time_figures import CaseResult, compute_case, time_cases

FIGURES = ["fig03", "fig04", "fig06", "fig13"]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyro_ident.cli.main", *args],
                          capture_output=True, text=True, timeout=300, check=False)


@pytest.fixture(scope="session")
def paper_quick(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("paper") / "out"
    return out, _cli("paper", str(out), "--quick", "--no-progress")


def test_paper_quick_writes_results_and_figures(paper_quick) -> None:
    out, proc = paper_quick
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    for section, keys in REQUIRED_KEYS.items():
        for key in keys:
            value = results[section][key]
            assert isinstance(value, (int, float)) and not isinstance(value, bool), (section, key)
    assert results["fig3"]["delta2_msm_paper"] == 3.371118e-9  # (24) beside ours
    for stem in FIGURES:
        png = out / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", stem


def test_bad_outdir_is_a_clear_error(tmp_path: Path) -> None:
    target = tmp_path / "afile"
    target.write_text("not a directory")
    proc = _cli("paper", str(target), "--quick", "--no-progress")
    assert proc.returncode == 2
    assert "not a directory" in proc.stderr and str(target) in proc.stderr


def test_bad_jobs_is_a_clear_error(tmp_path: Path) -> None:
    proc = _cli("paper", str(tmp_path / "o"), "--jobs", "0")
    assert proc.returncode == 2
    assert "--jobs" in proc.stderr


@pytest.fixture(scope="session")
def set5_case() -> CaseResult:
    case = next(c for c in time_cases(quick=False) if c.key == "set5")
    return compute_case(case)  # τ = 40000, fit over the last 300 periods


def test_set5_identification_by_88(set5_case: CaseResult) -> None:
    """ωz by (88) within 0.5 % of the true 0.0008 (the paper reads 0.0008032, 0.4 %)."""
    n = set5_case.numbers
    assert n["omega_z_true"] == 0.0008
    assert n["omega_z_88"] == pytest.approx(0.0008, rel=0.005)
    assert n["omega_z_87"] == pytest.approx(0.0008, rel=0.005)


def test_set5_amplitudes_show_the_misprint(set5_case: CaseResult) -> None:
    """a1 ≈ 0.0025, not the printed 0.000249; a2 ≈ 0.004 as printed; Ψ1 − Ψ2 ≈ π (88)."""
    n = set5_case.numbers
    assert 0.00249 <= n["a1"] <= 0.00253
    assert n["a2"] == pytest.approx(0.004, rel=0.02)
    assert n["dpsi"] == pytest.approx(3.14159, abs=0.05)
    # the paper's own (88) with its a2 and ωz needs a1 = a2 c2 / ωz ≈ 0.00249
    assert 0.004 * 0.0005 / 0.0008032 == pytest.approx(n["a1"], rel=0.02)
