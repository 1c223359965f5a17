"""Resonance-curve figures of the paper: Figs. 5, 7-12 and 14, and the SET3 critical damping.

Symbols
-------
==========  ================================================================
a1, a2      steady amplitudes (60)-(63) of gimbal and plate
σ1, σ2      detunings (26), the sweep variables
c1, c2      damping; f0 drive; α1, α2 cubic stiffness; ωz angular rate
c_unique    smallest c1 = c2 above which the SET3 σ1 curve is single-valued
==========  ================================================================

All branches come from :mod:`gyro_ident.model.steady_state` (every root at each sweep
value, stability from the eigenvalues of the autonomous Jacobian). Stable branches are
drawn solid, unstable ones dashed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gyro_ident.arrays import Real
from gyro_ident.model.steady_state import (
    ResonanceCurve,
    critical_damping,
    resonance_zone,
    steady_state_at,
    sweep,
)
from gyro_ident.params import GyroParams, preset

__all__ = ["CurveSpec", "figure_specs", "make_resonance_figures"]

log = logging.getLogger(__name__)


C_UNIQUE_PAPER = 3.4e-5  # §6 Case 3: "c1 = c2 = 0.000034 fulfil this criterion"


@dataclass(frozen=True)
class CurveSpec:
    """One curve of a figure: parameters, swept name and values, legend label."""

    label: str
    prm: GyroParams
    param: str
    values: Real


def _zone_values(prms: list[GyroParams], n: int, margin: float = 10.0) -> Real:
    zones = [resonance_zone(p, margin) for p in prms]
    return np.linspace(min(z[0] for z in zones), max(z[1] for z in zones), n)


def figure_specs(quick: bool = False) -> dict[str, tuple[str, list[CurveSpec]]]:
    """Figure key → (title, curves). ``quick`` uses a quarter of the sweep points."""
    k = 4 if quick else 1
    specs: dict[str, tuple[str, list[CurveSpec]]] = {}
    set1 = preset("SET1")
    s5 = np.arange(-0.0065, 0.0035 + 1e-12, 0.000015 * k)  # MODEL.md §9: from −0.0065, step 1.5e-5
    specs["fig05"] = ("Fig. 5: SET1", [CurveSpec("SET1", set1, "sigma1", s5)])

    set2 = preset("SET2")
    s7 = np.linspace(-6e-6, 6e-6, 1601 // k)
    specs["fig07"] = ("Fig. 7: SET2 (linear, σ2 = 0)", [CurveSpec("SET2", set2, "sigma1", s7)])
    s8 = np.linspace(-1.2e-5, 1.2e-5, 2001 // k)
    c8 = [CurveSpec(f"ωz = {wz:.0e}, σ2 = 0", set2.replace(omega_z=wz), "sigma1", s8)
          for wz in (3e-6, 6e-6, 9e-6)]
    c8 += [CurveSpec(f"ωz = 3e-06, σ2 = {s2:.0e}", set2.replace(sigma2=s2), "sigma1", s8)
           for s2 in (2e-6, 5e-6)]
    specs["fig08"] = ("Fig. 8: SET2, various ωz and σ2", c8)

    set3 = preset("SET3")
    p9 = [set3.replace(c1=c, c2=c) for c in (1e-5, 2e-5, 3e-5, 4e-5)]
    v9 = _zone_values(p9, 1500 // k)
    specs["fig09"] = ("Fig. 9: SET3, c1 = c2 varied",
                      [CurveSpec(f"c = {p.c1:.2g}", p, "sigma1", v9) for p in p9])
    p10 = [set3.replace(c1=4e-5, c2=4e-5, f0=f) for f in (4e-7, 6e-7, 8e-7, 9e-7)]
    v10 = _zone_values(p10, 1500 // k)
    specs["fig10"] = ("Fig. 10: SET3, c = 4e-5, f0 varied",
                      [CurveSpec(f"f0 = {p.f0:.2g}", p, "sigma1", v10) for p in p10])
    p11 = [set3.replace(c1=2.5e-6, c2=2.5e-6, alpha1=a, alpha2=a) for a in (1.0, 2.0, 2.5, 3.0)]
    v11 = _zone_values(p11, 2500 // k, margin=30.0)
    v11 = np.unique(np.concatenate([v11, np.linspace(-0.01, 0.001, 4000 // k)]))  # thin plate peaks
    specs["fig11"] = ("Fig. 11: SET3, c = 2.5e-6, α1 = α2 varied",
                      [CurveSpec(f"α = {p.alpha1:g}", p, "sigma1", v11) for p in p11])

    set4 = preset("SET4")
    p12 = [set4.replace(c1=c) for c in (5e-5, 1e-4, 2e-4, 4e-4)]
    v12 = _zone_values(p12, 2000 // k)
    specs["fig12"] = ("Fig. 12: SET4 (ωz = 0, Duffing (86))",
                      [CurveSpec(f"c1 = {p.c1:.2g}", p, "sigma1", v12) for p in p12])

    set6 = preset("SET6")
    p14 = [set6.replace(c1=c, c2=c) for c in (3e-5, 6e-5, 8e-5, 12e-5, 20e-5)]
    lo = set6.sigma1 - 2e-3
    hi = set6.sigma1 + 0.375 * set6.alpha2 * (set6.f0 / (2 * 3e-5)) ** 2 * 1.1 + 1e-3
    v14 = np.linspace(lo, hi, 1500 // k)
    specs["fig14"] = ("Fig. 14: SET6, a1, a2 versus σ2 (σ1 = −1e-5)",
                      [CurveSpec(f"c = {p.c1:.2g}", p, "sigma2", v14) for p in p14])
    return specs


def _draw(ax: Any, curve: ResonanceCurve, key: str, colour: Any, label: str) -> None:
    amp = getattr(curve, key)
    x = curve.value
    first = True
    for br in curve.branches():
        st = curve.stable[br]
        cuts = np.nonzero(st[1:] != st[:-1])[0] + 1
        for seg in np.split(np.arange(br.size), cuts):
            lo = max(int(seg[0]) - 1, 0) if seg[0] > 0 else 0
            idx = br[lo:int(seg[-1]) + 1]
            stable = bool(st[seg[0]])
            ax.plot(x[idx], amp[idx], "-" if stable else "--", color=colour, lw=1.0,
                    label=label if first and stable else None)
            if stable:
                first = False


def _summary(curve: ResonanceCurve) -> dict[str, Any]:
    st = curve.stable
    out: dict[str, Any] = {
        "n_points": int(curve.values.size),
        "max_coexisting_states": int(curve.n_states.max(initial=0)),
        "multivalued": curve.multivalued,
        "n_branches": len(curve.branches()),
    }
    for key in ("a1", "a2"):
        amp = getattr(curve, key)
        if amp.size and np.any(st):
            k = int(np.argmax(np.where(st, amp, -np.inf)))
            if amp[k] <= 0.0:
                continue
            out[f"{key}_peak"] = float(amp[k])
            out[f"{curve.param}_at_{key}_peak"] = float(curve.value[k])
    return out


def make_resonance_figures(outdir: Path, progress: bool = True, quick: bool = False
                           ) -> dict[str, Any]:
    """Write fig05, fig07-fig12, fig14 (PNG) into ``outdir``; return results.json sections.

    ``quick`` draws every curve with a quarter of the points and finds ``c_unique`` to a
    relative 1e-3 instead of 1e-4.

    The result holds, per figure, the peak amplitudes (stable branches), the sweep value
    of each peak, the number of branches and of coexisting states per curve; ``set3``
    holds ``c_unique`` (computed) and ``c_unique_paper``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    specs = figure_specs(quick)
    total = sum(len(c) for _, c in specs.values())
    bar = tqdm(total=total + 1, desc="resonance curves", disable=not progress, leave=True)
    results: dict[str, Any] = {}
    for key, (title, curves) in specs.items():
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        section: dict[str, Any] = {"curves": {}}
        x_lo, x_hi = np.inf, -np.inf
        for i, spec in enumerate(curves):
            curve = sweep(spec.prm, spec.param, spec.values)
            colour = colours[i % len(colours)]
            for ax, amp in zip(axes, ("a1", "a2"), strict=True):
                _draw(ax, curve, amp, colour, spec.label)
            section["curves"][spec.label] = _summary(curve)
            big = (curve.a1 > 0.03 * curve.a1.max(initial=0.0)) | (
                curve.a2 > 0.03 * curve.a2.max(initial=0.0))
            if np.any(big):
                x_lo = min(x_lo, float(curve.value[big].min()))
                x_hi = max(x_hi, float(curve.value[big].max()))
            bar.update()
        sym = "σ1" if curves[0].param == "sigma1" else "σ2"
        if key != "fig05" and x_hi > x_lo:  # Fig. 5 keeps the paper's σ1 range
            pad = 0.1 * (x_hi - x_lo)
            for ax in axes:
                ax.set_xlim(x_lo - pad, x_hi + pad)
        for ax, amp, name in zip(axes, ("a1", "a2"), ("gimbal", "sensing plate"), strict=True):
            ax.set_xlabel(sym)
            ax.set_ylabel(f"{amp} ({name})")
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
        axes[0].legend(fontsize=8, title="solid: stable, dashed: unstable", title_fontsize=7)
        fig.suptitle(title)
        fig.savefig(outdir / f"{key}.png", dpi=110)
        plt.close(fig)
        section["figure"] = f"{key}.png"
        results[key.replace("fig0", "fig")] = section
    c_unique = critical_damping(preset("SET3"), c_bracket=(1e-5, 1e-4),
                                rtol=1e-3 if quick else 1e-4)
    bar.update()
    bar.close()
    results["set3"] = {"c_unique": c_unique, "c_unique_paper": C_UNIQUE_PAPER,
                       "c_unique_method": "bisection on fold existence (fold_margin > 0)"}
    st = steady_state_at(preset("SET5"))[0]
    results["set5"] = {"a1_steady_state": st.a1, "a2_steady_state": st.a2,
                       "psi1_steady_state": st.psi1, "psi2_steady_state": st.psi2}
    return results
