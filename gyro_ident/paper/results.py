"""Assemble ``results.json`` of ``gyro-ident paper``: our numbers beside the paper's.

Paper values (MODEL.md §7-8): δ of (24), (25), (57), (58), (64), (65); SET5 readings of
§7 (a1 ≈ 0.000249 — a misprint for ≈ 0.00249, see docs/paper-reproduction.md —,
a2 ≈ 0.004, ωz ≈ 0.0008032).

The time-history cases run in a process pool while the resonance figures
(:mod:`gyro_ident.paper.resonance_figures`, another module) run in this process;
``quick`` is passed on to it when its ``make_resonance_figures`` accepts that keyword.
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import multiprocessing
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

from tqdm import tqdm

from gyro_ident.errors import GyroIdentError
from gyro_ident.paper.time_figures import CaseResult, compute_case, plot_case, time_cases

__all__ = ["PAPER_VALUES", "REQUIRED_KEYS", "run_paper"]

log = logging.getLogger(__name__)

#: The numbers printed in the paper, by results.json section.
PAPER_VALUES: dict[str, dict[str, float]] = {
    "fig3": {"delta1_msm_paper": 6.414247e-7, "delta2_msm_paper": 3.371118e-9,  # (24)
             "delta1_numeric_paper": 2.562360e-7, "delta2_numeric_paper": 6.434821e-8},  # (25)
    "fig4": {"delta1_msm_paper": 1.400831e-7, "delta2_msm_paper": 8.920221e-9,  # (57)
             "delta1_numeric_paper": 2.562360e-7, "delta2_numeric_paper": 6.434821e-8},  # (58)
    "set1": {"delta1_msm_paper": 1.456467e-9, "delta2_msm_paper": 2.940916e-9,  # (64)
             "delta1_numeric_paper": 2.289364e-7, "delta2_numeric_paper": 2.316752e-7},  # (65)
    "set5": {"a1_paper": 0.000249, "a2_paper": 0.004, "omega_z_paper": 0.0008032},  # §7
}

_DELTAS = ("delta1_msm", "delta2_msm", "delta1_numeric", "delta2_numeric")
#: Keys results.json must hold (the contract of ``gyro-ident paper``).
REQUIRED_KEYS: dict[str, tuple[str, ...]] = {
    "fig3": _DELTAS,
    "fig4": _DELTAS,
    "set1": _DELTAS,
    "set5": ("a1", "a2", "psi1", "psi2", "omega_z_88", "omega_z_87", "omega_z_true"),
    "set3": ("c_unique",),
}


class MissingComponentError(GyroIdentError):
    """A part of the reproduction (e.g. the resonance figures module) is missing."""


def _resonance_maker() -> Callable[..., dict[str, Any]]:
    try:
        mod = importlib.import_module("gyro_ident.paper.resonance_figures")
    except ModuleNotFoundError as err:
        if err.name != "gyro_ident.paper.resonance_figures":
            raise
        raise MissingComponentError(
            "gyro_ident.paper.resonance_figures is missing: cannot draw Figs. 5, 7-12, 14"
        ) from None
    maker = getattr(mod, "make_resonance_figures", None)
    if maker is None:
        raise MissingComponentError(
            "gyro_ident.paper.resonance_figures has no make_resonance_figures(outdir, progress)"
        )
    result: Callable[..., dict[str, Any]] = maker
    return result


def _merge(into: dict[str, Any], extra: dict[str, Any]) -> None:
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            into[key].update(value)
        else:
            into[key] = value


def _check(results: dict[str, Any]) -> None:
    missing = [f"{sec}.{k}" for sec, keys in REQUIRED_KEYS.items() for k in keys
               if not isinstance(results.get(sec), dict) or k not in results[sec]]
    if missing:
        raise MissingComponentError("results.json would lack " + ", ".join(missing))


def run_paper(outdir: Path, quick: bool = False, progress: bool = True, jobs: int = 2) -> Path:
    """Write the figures and ``results.json`` into ``outdir``; return the JSON path.

    Raises
    ------
    MissingComponentError
        If the resonance-figure module is absent or a required result is missing.
    """
    maker = _resonance_maker()  # fail before the long runs
    takes_quick = "quick" in inspect.signature(maker).parameters

    def make_resonance(out: Path, prog: bool) -> dict[str, Any]:
        return maker(out, prog, quick=quick) if takes_quick else maker(out, prog)

    cases = time_cases(quick)
    bar = tqdm(total=len(cases), desc="time histories", disable=not progress, leave=True)
    done: list[CaseResult] = []
    resonance: dict[str, Any] = {}
    if jobs <= 1:
        for case in cases:
            done.append(compute_case(case))
            bar.update()
        resonance = make_resonance(outdir, progress)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=max(1, jobs - 1), mp_context=ctx) as pool:
            futures: list[Future[CaseResult]] = []
            for case in cases:
                fut = pool.submit(compute_case, case)
                fut.add_done_callback(lambda _f: bar.update())
                futures.append(fut)
            resonance = make_resonance(outdir, progress)  # runs beside the pool
            done = [f.result() for f in futures]
    bar.close()
    results: dict[str, Any] = {}
    for res in done:
        section: dict[str, Any] = dict(res.numbers)
        section.update(PAPER_VALUES.get(res.case.key, {}))
        section["figure"] = f"{res.case.figure}.png"
        results[res.case.key] = section
        plot_case(res, outdir)
    _merge(results, resonance or {})
    results["quick"] = quick
    _check(results)
    path = outdir / "results.json"
    path.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    log.info("wrote %s", path)
    return path
