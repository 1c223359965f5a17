"""The validity table of ``docs/validity.md``: every parameter set and an amplitude scan.

Each row integrates (10)-(11) and the MSM solution over τmax (default 20000) with
:func:`gyro_ident.model.validity.measure_validity`; rows run in a process pool.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

from tqdm import tqdm

from gyro_ident.model.validity import measure_validity, msm_validity
from gyro_ident.params import GyroParams, preset

__all__ = ["ValidityCase", "format_markdown", "run_table", "validity_cases"]


@dataclass(frozen=True)
class ValidityCase:
    """One row: a label, the parameters, whether (17)-(22) applies."""

    label: str
    prm: GyroParams
    nonresonant: bool = False
    scan: bool = False


#: SET5 drive scaling factors of the forced amplitude scan.
F0_SCALES = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0)
#: Initial amplitudes of the free, lightly damped scan (SET5 with f0 = 0, c = 1e-5).
FREE_AMPLITUDES = (0.005, 0.01, 0.02, 0.04, 0.08)


def validity_cases(quick: bool = False) -> list[ValidityCase]:
    """All parameter sets (SET6 with two dampings and two σ2) and the SET5 f0 scan."""
    s6 = preset("SET6")
    cases = [
        ValidityCase("FIG3 (17)-(22)", preset("FIG3"), nonresonant=True),
        ValidityCase("FIG4", preset("FIG4")),
        ValidityCase("SET1", preset("SET1")),
        ValidityCase("SET2", preset("SET2")),
        ValidityCase("SET3 c=4e-5", preset("SET3")),
        ValidityCase("SET4 c1=1e-4", preset("SET4")),
        ValidityCase("SET5", preset("SET5")),
    ]
    sixes = [(1.2e-4, 0.0), (1.2e-4, 0.002), (3e-5, 0.0), (3e-5, 0.002)]
    for c, s2 in sixes[:2] if quick else sixes:
        cases.append(ValidityCase(f"SET6 c={c:g} σ2={s2:g}", s6.replace(c1=c, c2=c, sigma2=s2)))
    s5 = preset("SET5")
    for k in (F0_SCALES[1], F0_SCALES[-1]) if quick else F0_SCALES[1:]:
        cases.append(ValidityCase(f"SET5 f0×{k:g}", s5.replace(f0=s5.f0 * k), scan=True))
    if not quick:  # detuning, damping and rate scans of SET5
        for s1, s2 in ((0.0, 0.02), (0.0, 0.05), (0.05, 0.05), (0.1, 0.1)):
            cases.append(ValidityCase(f"SET5 σ1={s1:g} σ2={s2:g}",
                                      s5.replace(sigma1=s1, sigma2=s2), scan=True))
        for c in (2e-3, 1e-2):
            cases.append(ValidityCase(f"SET5 c={c:g}", s5.replace(c1=c, c2=c), scan=True))
        for wz in (4e-3, 1.6e-2):
            cases.append(ValidityCase(f"SET5 ωz={wz:g}", s5.replace(omega_z=wz), scan=True))
    free = s5.replace(f0=0.0, c1=1e-5, c2=1e-5)
    for a0 in (FREE_AMPLITUDES[-1],) if quick else FREE_AMPLITUDES:
        cases.append(ValidityCase(f"free a0={a0:g} c=1e-5", free.replace(a10=a0, a20=a0),
                                  scan=True))
    return cases


def _row(case: ValidityCase, tau_max: float) -> dict[str, Any]:
    meas = measure_validity(case.prm, tau_max, nonresonant=case.nonresonant)
    row: dict[str, Any] = {"label": case.label, "scan": case.scan}
    row.update(asdict(meas))
    if case.nonresonant:
        row.update(check_ok=None, check_reasons=["non-resonant: (17)-(22), not (55)-(56)"])
    else:
        rep = msm_validity(case.prm, tau_max)
        row.update(check_ok=rep.ok, check_reasons=rep.reasons)
    row["within_1pct"] = meas.worst <= 0.01
    return row


def run_table(quick: bool = False, jobs: int = 2, progress: bool = True) -> list[dict[str, Any]]:
    """Compute every row (τmax = 20000, or 2000 with ``quick``)."""
    tau_max = 2000.0 if quick else 20000.0
    cases = validity_cases(quick)
    bar = tqdm(total=len(cases), desc="validity", disable=not progress)
    if jobs <= 1:
        rows = []
        for c in cases:
            rows.append(_row(c, tau_max))
            bar.update()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futs = [pool.submit(_row, c, tau_max) for c in cases]
            for f in futs:
                f.add_done_callback(lambda _f: bar.update())
            rows = [f.result() for f in futs]
    bar.close()
    return rows


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.3g}%"


def format_markdown(rows: list[dict[str, Any]]) -> str:
    """The table as Markdown (the docs/validity.md table)."""
    head = ("| case | τmax | max a1 | max a2 | α·a² | φ max | φ final | ϑ max | ϑ final "
            "| a1 err max | a2 err max | a1 err final | a2 err final | ≤1% | msm_validity |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        check = "–" if r["check_ok"] is None else ("ok" if r["check_ok"] else "NOT ok")
        lines.append(
            f"| {r['label']} | {r['tau_max']:g} | {r['a1_max']:.3g} | {r['a2_max']:.3g} "
            f"| {r['alpha_a2']:.2g} | {_pct(r['phi_max_rel'])} | {_pct(r['phi_final_rel'])} "
            f"| {_pct(r['theta_max_rel'])} | {_pct(r['theta_final_rel'])} "
            f"| {_pct(r['a1_max_rel'])} | {_pct(r['a2_max_rel'])} "
            f"| {_pct(r['a1_final_rel'])} | {_pct(r['a2_final_rel'])} "
            f"| {'yes' if r['within_1pct'] else 'no'} | {check} |"
        )
    return "\n".join(lines)
