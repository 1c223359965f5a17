"""Time histories of the paper: Figs. 3, 4, 6 and 13, with the accuracy measure (23).

Symbols
-------
==========  ================================================================
φ, ϑ        gimbal and plate angles; numerical solution of (10)-(11) and MSM
a1, a2      envelopes: (19), (21) for Fig. 3, the slow flow (50)-(53) otherwise
δ1, δ2      accuracy measure (23)
Ψ1, Ψ2      steady-state lags behind cos(pτ) (59), read off SET5 (Fig. 13)
τmax        span of each simulation
==========  ================================================================

Each case is computed by :func:`compute_case` (a picklable top-level function, so the
CLI can farm the cases out to a process pool) and drawn by :func:`plot_case`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.model.accuracy import (
    delta_msm_nonresonant,
    delta_msm_resonant,
    delta_numeric,
    integrate_interpolant,
)
from gyro_ident.model.demodulation import fit_harmonic
from gyro_ident.model.identification import omega_z_87, omega_z_88
from gyro_ident.model.nonresonant import nonresonant_initial_state, nonresonant_solution
from gyro_ident.model.slow_flow import integrate_slow_flow, reconstruct
from gyro_ident.params import GyroParams, preset

__all__ = ["CaseResult", "TimeCase", "compute_case", "plot_case", "time_cases"]


#: Tolerances of the numerical solutions whose interpolants δ_numeric measures.
RTOL = 1e-10


@dataclass(frozen=True)
class TimeCase:
    """One time-history figure: parameter set, span, windows."""

    key: str  # results.json key: fig3, fig4, set1, set5
    figure: str  # output file stem, e.g. "fig03"
    preset: str
    tau_max: float
    nonresonant: bool = False
    zoom: float = 150.0  # length of the zoomed window at the end (start for Fig. 3)
    identify_periods: int = 0  # SET5: periods at the end used by the harmonic fit
    points_per_period: int = 64
    rtol: float = RTOL  # of the numerical solution (atol = rtol·1e-3)


def time_cases(quick: bool = False) -> list[TimeCase]:
    """The four time-history cases; ``quick`` shortens the spans (for tests)."""
    scale = 0.1 if quick else 1.0
    return [
        # Fig. 3 shows "the beginning of the motion"; the paper gives no τmax (see docs)
        TimeCase("fig3", "fig03", "FIG3", 2000.0 * (0.5 if quick else 1.0), nonresonant=True,
                 zoom=300.0),
        TimeCase("fig4", "fig04", "FIG4", 20000.0 * scale),  # τmax = 20000 (Sect. 5)
        TimeCase("set1", "fig06", "SET1", 20000.0 * scale),  # τmax = 20000 (Fig. 6)
        TimeCase("set5", "fig13", "SET5", 6000.0 if quick else 40000.0, zoom=60.0,
                 identify_periods=60 if quick else 300, points_per_period=32),
    ]


@dataclass
class CaseResult:
    """Numbers for results.json and downsampled curves for the figure."""

    case: TimeCase
    numbers: dict[str, float] = field(default_factory=dict)
    curves: dict[str, Real] = field(default_factory=dict)


def _msm_curves(prm: GyroParams, case: TimeCase, tau: Real) -> dict[str, Real]:
    if case.nonresonant:
        m = nonresonant_solution(tau, prm)
        return {"phi_msm": m.phi, "theta_msm": m.theta, "a1": m.a1, "a2": m.a2}
    sf = integrate_slow_flow(prm, tau)
    phi, theta = reconstruct(tau, sf.b1, sf.b2, prm)
    return {"phi_msm": phi, "theta_msm": theta, "a1": sf.a1, "a2": sf.a2}


def compute_case(case: TimeCase) -> CaseResult:
    """Integrate (10)-(11), evaluate (23) on MSM and numerics, keep curves to plot."""
    prm = preset(case.preset)
    out = CaseResult(case)
    y0 = nonresonant_initial_state(prm) if case.nonresonant else None
    interp = integrate_interpolant(prm, case.tau_max, y0=y0, rtol=case.rtol,
                                  atol=case.rtol * 1e-3)
    n = out.numbers
    n.update(tau_max=case.tau_max, rtol=case.rtol, atol=case.rtol * 1e-3)
    if case.identify_periods == 0:
        if case.nonresonant:
            msm = delta_msm_nonresonant(prm, case.tau_max, case.points_per_period)
            lit = delta_msm_nonresonant(prm, case.tau_max, case.points_per_period, literal=True)
            n.update(delta1_msm_literal18=lit.delta1, delta2_msm_literal18=lit.delta2)
        else:
            msm = delta_msm_resonant(prm, case.tau_max, case.points_per_period)
        dense = delta_numeric(prm, interp, case.tau_max, "dense", case.points_per_period)
        herm = delta_numeric(prm, interp, case.tau_max, "hermite", case.points_per_period)
        n.update(delta1_msm=msm.delta1, delta2_msm=msm.delta2,
                 delta1_numeric=dense.delta1, delta2_numeric=dense.delta2,
                 delta1_numeric_hermite=herm.delta1, delta2_numeric_hermite=herm.delta2)
    else:
        _identify(prm, case, interp.evaluate, n)
    # curves: the whole span (envelope view) and the zoomed window, 16 / 48 per period
    full = np.linspace(0.0, case.tau_max, int(case.tau_max / (2 * np.pi) * 16) + 1)
    z0, z1 = (0.0, case.zoom) if case.nonresonant else (case.tau_max - case.zoom, case.tau_max)
    zoom = np.linspace(z0, z1, int(case.zoom / (2 * np.pi) * 48) + 1)
    for tag, grid in (("full", full), ("zoom", zoom)):
        phi, _, _, theta, _, _ = interp.evaluate(grid)
        out.curves[f"{tag}_tau"] = grid
        out.curves[f"{tag}_phi_num"] = phi
        out.curves[f"{tag}_theta_num"] = theta
        for k, v in _msm_curves(prm, case, grid).items():
            out.curves[f"{tag}_{k}"] = v
    return out


def _identify(prm: GyroParams, case: TimeCase, evaluate: object, n: dict[str, float]) -> None:
    """SET5: fit the last periods against cos(pτ), sin(pτ), then apply (88) and (87)."""
    span = case.identify_periods * 2.0 * np.pi / prm.p
    tau = np.linspace(case.tau_max - span, case.tau_max, case.identify_periods * 32 + 1)
    phi, _, _, theta, _, _ = evaluate(tau)  # type: ignore[operator]
    f1 = fit_harmonic(tau, phi, prm.p)
    f2 = fit_harmonic(tau, theta, prm.p)
    dpsi = f1.psi - f2.psi
    n.update(
        a1=f1.a, a2=f2.a, psi1=f1.psi, psi2=f2.psi, dpsi=float(np.mod(dpsi, 2 * np.pi)),
        omega_z_88=float(omega_z_88(f1.a, f2.a, prm.c2)),  # (88)
        omega_z_87=float(omega_z_87(f1.a, f2.a, dpsi, prm.c2, prm.sigma2)),  # (87)
        omega_z_true=prm.omega_z, fit_window_start=float(tau[0]),
        fit_rms_residual_phi=f1.rms_residual, fit_rms_residual_theta=f2.rms_residual,
    )


_TITLES = {
    "fig3": "Fig. 3: non-resonant (FIG3), (17)-(22) vs (10)-(11)",
    "fig4": "Fig. 4: doubled resonance (FIG4)",
    "set1": "Fig. 6: SET1, σ1 = −0.004",
    "set5": "Fig. 13: SET5 steady state",
}


def plot_case(result: CaseResult, outdir: Path) -> Path:
    """Draw one figure (φ and ϑ rows; full span with envelopes, zoomed window)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = result.curves
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), constrained_layout=True)
    for row, (sym, amp) in enumerate((("phi", "a1"), ("theta", "a2"))):
        label = "φ" if sym == "phi" else "ϑ"
        for col, tag in enumerate(("full", "zoom")):
            ax = axes[row, col]
            t = c[f"{tag}_tau"]
            ax.plot(t, c[f"{tag}_{sym}_num"], lw=0.5 if tag == "full" else 1.2,
                    color="tab:blue", label=f"{label} numerical (10)-(11)")
            ax.plot(t, c[f"{tag}_{sym}_msm"], lw=0.5 if tag == "full" else 1.0,
                    ls="-" if tag == "full" else "--", color="tab:orange",
                    alpha=0.6 if tag == "full" else 1.0, label=f"{label} MSM")
            ax.plot(t, c[f"{tag}_{amp}"], color="k", lw=1.2, label=f"±{amp} (slow flow)")
            ax.plot(t, -c[f"{tag}_{amp}"], color="k", lw=1.2)
            ax.set_xlabel("τ")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(_TITLES.get(result.case.key, result.case.key))
    path = outdir / f"{result.case.figure}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
