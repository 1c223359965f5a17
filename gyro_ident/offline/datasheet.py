"""The datasheet of a campaign (:mod:`gyro_ident.offline.characterize`): table, JSON, figures.

``datasheet.md`` holds one table: every figure in datasheet units (°/s, °/h, °/√h,
°/h/√h, ppm, Hz, s) with its 68 % interval or bound, the dimensionless value beside it
(ωz = Ωz/ω1, time τ = ω1 t) and the test it comes from. ``datasheet.json`` holds the
same and every point measured. Figures: ``adev.png`` (Allan deviation with the fitted
N/√τ, 0.664 B and K√(τ/3) lines), ``scale_factor_residuals.png`` and ``bode.png``; every
drawn line has a legend entry.

Bounds. A figure the test does not resolve carries its sign in the value column: ≤ for an
upper bound, ≥ for a lower bound (:func:`bounded`), the note says why. A run without noise
has no Allan coefficients: ARW, bias instability and RRW read "n/a (no noise in this run)"
and the note states the level of the deterministic residue and round-off of that run.

Dimensionless conversions (ω1 in rad/s): rate Ωz/ω1; N/√ω1 (ωz·√τ); B/ω1; K/ω1^{3/2}
(ωz/√τ); time t·ω1; the bandwidth is also given in units of the mechanical bandwidth
(c2/2)·ω1/(2π).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gyro_ident.offline.allan import (
    DEG_H,
    DEG_H_SQRT_H,
    DEG_SQRT_H,
    FLICKER_FACTOR,
    NO_NOISE,
    AllanFit,
)
from gyro_ident.offline.characterize import drive_frequency_hz
from gyro_ident.params import GyroParams
from gyro_ident.sim.noise import NoiseConfig

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["bounded", "datasheet_figures", "datasheet_table", "write_datasheet"]

DEG = 180.0 / math.pi


def _g(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x:.{digits}g}"


#: Relation of a figure to its value: a measurement, an upper bound, a lower bound.
_RELATION = {"measured": "=", "upper": "≤", "lower": "≥"}


def bounded(text: str, bound: str) -> str:
    """``text`` as the value column prints it: ≤ before an upper bound, ≥ before a lower
    bound, a measurement as it is.

    Raises
    ------
    KeyError
        For a ``bound`` other than ``"measured"``, ``"upper"`` and ``"lower"``.
    """
    rel = _RELATION[bound]
    return text if rel == "=" else f"{rel} {text}"


STATIC_TEST = "static drift (Allan variance) test"


def _coef_row(name: str, c: dict[str, Any], scale: float, unit: str, dimless: float,
              dim_unit: str, noise: dict[str, Any]) -> list[str]:
    if c["bound"] == NO_NOISE:
        return [name, "n/a (no noise in this run)", unit,
                f"no noise injected: σ_A of estimate − truth ≤ "
                f"{_g(noise['adev_max'] * DEG_H, 2)} °/h at every τ (deterministic residue, "
                "float64 round-off)", "–", STATIC_TEST]
    v = c["value"]
    if c["bound"] == "measured":
        lo, hi = c["ci68"]
        interval = f"[{_g(lo * scale)}, {_g(hi * scale)}] at τ = {_g(c['tau'], 3)} s"
    else:
        interval = f"{c['bound']} bound ({c['method']})"
    return [name, bounded(_g(v * scale), c["bound"]), unit, interval,
            bounded(f"{_g(v * dimless)} {dim_unit}", c["bound"]), STATIC_TEST]


def datasheet_table(sheet: dict[str, Any]) -> list[list[str]]:
    """Rows of the datasheet table: parameter, value, unit, interval, dimensionless, test.

    Every bound carries its sign in the value (and dimensionless) column: ≤ for an upper,
    ≥ for a lower bound (:func:`bounded`); Allan coefficients of a run without noise read
    "n/a (no noise in this run)".
    """
    w1 = float(sheet["device"]["omega1_rad_s"])
    fs = sheet["full_scale"]
    sf = sheet["scale_factor"]
    st = sheet["static"]
    nz = st["noise"]
    fr = sheet["frequency_response"]
    s2 = sheet["sigma2_sensitivity"]
    on = sheet["turn_on"]
    rows: list[list[str]] = []
    fs_note = ("lower bound: no limit up to the search cap" if fs["bound"] == "lower" else
               f"next probe ×{_g(fs['resolution_factor'], 3)} limited by "
               f"{', '.join(fs['limited_by'])}")
    fs_dimless = (f"ωz = ±{_g(fs['omega_z'])}" if fs["bound"] == "measured" else
                  f"|ωz| {_RELATION[fs['bound']]} {_g(fs['omega_z'])}")
    rows.append(["Full-scale input range", bounded(f"±{_g(fs['deg_s'])}", fs["bound"]), "°/s",
                 fs_note, fs_dimless, "full-scale input range"])
    rows.append(["Scale factor", f"{sf['scale_factor']:.7f}", "(rad/s)/(rad/s)",
                 f"±{_g(sf['scale_factor_std'], 2)} (1σ, LS)",
                 f"error {_g(sf['scale_factor_error_ppm'])} ppm", "rate transfer test"])
    rows.append(["Scale-factor nonlinearity", _g(sf["nonlinearity_ppm_fs"]), "ppm of FS",
                 "largest residual of the LS line", "–", "rate transfer test"])
    rows.append(["Scale-factor asymmetry", _g(sf["asymmetry_ppm"]), "ppm",
                 "(k₊ − k₋)/k, lines on x ≥ 0 and x ≤ 0", "–", "rate transfer test"])
    rows.append(["Bias (in-run mean error, static run)", _g(st["bias_deg_h"]), "°/h",
                 f"over {_g(st['duration_s'])} s at {_g(st['input_rate_rad_s'])} rad/s input",
                 f"{_g(st['bias_rad_s'] / w1)} ωz",
                 "static drift test"])
    rows.append(_coef_row("Angle random walk", nz["arw"], DEG_SQRT_H, "°/√h",
                          1.0 / math.sqrt(w1), "ωz·√τ", nz))
    rows.append(_coef_row("Bias instability", nz["bias_instability"], DEG_H, "°/h",
                          1.0 / w1, "ωz", nz))
    rows.append(_coef_row("Rate random walk", nz["rate_random_walk"], DEG_H_SQRT_H,
                          "°/h/√h", w1**-1.5, "ωz/√τ", nz))
    step = fr.get("frequency_step_ratio")
    bw_note = {"measured": f"interpolated in dB over log f (grid step ×{_g(step, 3)})",
               "lower": "lower bound: gain above −3 dB up to the highest test frequency",
               "upper": "upper bound: below −3 dB at the lowest test frequency"}
    bw_bound = fr["bandwidth_bound"]
    rows.append(["Bandwidth (−3 dB)", bounded(_g(fr["bandwidth_3db_hz"]), bw_bound), "Hz",
                 bw_note[bw_bound],
                 f"{bounded(_g(fr['bandwidth_over_mech']), bw_bound)} × (c2/2)",
                 "frequency response test"])
    rows.append(["Group delay (low frequency)", _g(fr["group_delay_s"] * 1e3), "ms",
                 "−dφ/dω at the two lowest frequencies", f"{_g(fr['group_delay_tau'])} τ",
                 "frequency response test"])
    on_note = {"measured": f"resolution {_g(on['resolution_s'], 3)} s (output interval)",
               "upper": "upper bound: within 1 % from the first estimate on",
               "lower": "lower bound: still outside 1 % at the last estimate"}
    rows.append(["Turn-on time to 1 %", bounded(_g(on["time_s"]), on["bound"]), "s",
                 on_note[on["bound"]],
                 f"{bounded(_g(on['over_sense_tc']), on['bound'])} × (2/c2)", "turn-on time"])
    step = 1e-4  # σ2 step of the sensitivity rows
    for label, key in (("with σ2 correction", "corrected"), ("without, (88)", "uncorrected_88")):
        d = s2[key]
        rows.append([f"Bias sensitivity to σ2, {label}",
                     _g(d["bias_per_sigma2_deg_h"] * step), "°/h per 1e−4 of σ2",
                     f"max change {_g(d['max_bias_change_deg_h'])} °/h over ±{_g(s2['span'])}",
                     f"{_g(d['bias_per_sigma2_rad_s'] / w1)} ωz per unit σ2",
                     "sensitivity (σ2, temperature proxy)"])
        rows.append([f"Scale-factor sensitivity to σ2, {label}",
                     _g(d["scale_factor_per_sigma2"] * step * 1e6), "ppm per 1e−4 of σ2",
                     f"max change {_g(d['max_scale_factor_change_ppm'])} ppm over "
                     f"±{_g(s2['span'])}", f"{_g(d['scale_factor_per_sigma2'])} per unit σ2",
                     "sensitivity (σ2, temperature proxy)"])
    return rows


def _markdown(sheet: dict[str, Any]) -> str:
    dev = sheet["device"]
    ro = sheet["readout"]
    st = sheet["settings"]
    defaults = NoiseConfig().model_dump()
    noise = {k: v for k, v in sheet["noise"].items() if v != defaults.get(k)}
    if sheet["static"]["noise_sources"]:
        noise_line = ", ".join(f"{k} = {v}" for k, v in noise.items())
    else:
        noise_line = "none (no Allan coefficients: the static error is residue and round-off)"
    head = ["Parameter", "Value", "Unit", "Interval (68 %) / note", "Dimensionless", "Test"]
    lines = [
        "# Datasheet (virtual test campaign)", "",
        f"Device: ω1 = {_g(dev['omega1_rad_s'], 6)} rad/s "
        f"(drive {_g(drive_frequency_hz(GyroParams.model_validate(dev)), 6)} Hz), "
        f"c1 = {_g(dev['c1'])}, c2 = {_g(dev['c2'])}, σ2 = {_g(dev['sigma2'])}, "
        f"f0 = {_g(dev['f0'])}, α1 = {_g(dev['alpha1'])}, α2 = {_g(dev['alpha2'])}; "
        f"sampled at {_g(st['sample_rate_hz'], 6)} Hz.  ",
        f"Noise: {noise_line}.  ",
        f"Readout: method {ro['method']}, window {_g(ro['window_periods'])} drive periods, "
        f"one estimate every {_g(ro['output_interval_s'] * 1e3)} ms.  ",
        f"Start-up excluded: {sheet['static']['start_up_criterion']}.", "",
        "| " + " | ".join(head) + " |", "|" + "---|" * len(head),
    ]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |"
              for r in datasheet_table(sheet)]
    lines += ["", "Test names after IEEE Std 952 and IEEE Std 1431; procedures in "
              "docs/characterize.md. Figures: adev.png, scale_factor_residuals.png, bode.png.",
              "≤ / ≥: an upper / lower bound (the test does not resolve the figure).", ""]
    return "\n".join(lines)


def _adev_figure(sheet: dict[str, Any], fit: AllanFit | None) -> Figure:
    """``adev.png``: the Allan deviation of estimate − truth with, in a run with noise, the
    fitted N/√τ, 0.664 B and K√(τ/3) lines; ``fit`` None: the note only."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    noisy = bool(sheet["static"]["noise_sources"])
    if fit is not None:
        t = fit.taus
        ax.loglog(t, fit.adev * DEG_H, "o-", ms=3,
                  label="overlapping ADEV of estimate − truth" + (
                      "" if noisy else " (no noise in this run: residue, round-off)"))
        ax.loglog(t[fit.edf < 8], fit.adev[fit.edf < 8] * DEG_H, "o", ms=3, color="0.6",
                  label="edf < 8 (not fitted)")
        if noisy:
            n, b, k = fit.arw, fit.bias_instability, fit.rate_random_walk
            ax.loglog(t, n.value / np.sqrt(t) * DEG_H, "k--", lw=1,
                      label=f"N/√τ, N {_RELATION[n.bound]} {n.value * DEG_SQRT_H:.3g} °/√h")
            ax.axhline(FLICKER_FACTOR * b.value * DEG_H, color="C3", ls=":",
                       label=f"0.664·B, B {_RELATION[b.bound]} {b.value * DEG_H:.3g} °/h")
            ax.loglog(t, k.value * np.sqrt(t / 3.0) * DEG_H, "C2-.", lw=1,
                      label=f"K√(τ/3), K {_RELATION[k.bound]} "
                            f"{k.value * DEG_H_SQRT_H:.3g} °/h/√h")
        ax.set_ylim(fit.adev.min() * DEG_H / 3, fit.adev.max() * DEG_H * 3)
        ax.legend(loc="best", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no noise in this run: estimate − truth is constant",
                ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("averaging time τ [s]")
    ax.set_ylabel("σ_A [°/h]")
    ax.set_title("Allan deviation, static run")
    ax.grid(alpha=0.3, which="both")
    return fig


def _residuals_figure(sheet: dict[str, Any]) -> Figure:
    """``scale_factor_residuals.png``: the residual of the least-squares line at each
    rate-table point, in ppm of full scale."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    pts = sheet["scale_factor"]["points"]
    x = np.array([p["rate_rad_s"] for p in pts]) * DEG
    r = np.array([p["residual_rad_s"] for p in pts])
    fs_rad = sheet["full_scale"]["rate_rad_s"]
    k_sf = sheet["scale_factor"]["scale_factor"]
    ax.plot(x, r / (abs(k_sf) * fs_rad) * 1e6, "o-", label="residual at each rate-table point")
    ax.axhline(0, color="k", lw=0.8, label="least-squares line (zero residual)")
    ax.set_xlabel("input rate [°/s]")
    ax.set_ylabel("residual of the LS line [ppm of FS]")
    ax.set_title("Scale factor residuals (rate transfer test)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def _bode_figure(sheet: dict[str, Any]) -> Figure:
    """``bode.png``: gain and phase of the rate frequency response, with −3 dB, the
    −3 dB bandwidth (or its bound) and the mechanical bandwidth."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 6))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    fr = sheet["frequency_response"]
    f = np.array([p["f_hz"] for p in fr["points"]])
    bw, bw_bound = fr["bandwidth_3db_hz"], fr["bandwidth_bound"]
    ax1.semilogx(f, [p["gain_db"] for p in fr["points"]], "o-", label="gain (sine fit)")
    ax1.axhline(-3.0103, color="C3", ls=":", label="−3 dB")
    ax1.axvline(bw, color="C3", lw=0.8,
                label=f"−3 dB bandwidth {bounded(_g(bw), bw_bound)} Hz" + {
                    "measured": "", "lower": " (not reached: highest test frequency)",
                    "upper": " (below the lowest test frequency)"}[bw_bound])
    ax1.axvline(fr["mechanical_bandwidth_hz"], color="k", ls="--", lw=0.8,
                label="mechanical (c2/2)·ω1/2π")
    ax1.set_ylabel("gain [dB]")
    ax1.legend(loc="best", fontsize=8)
    ax1.grid(alpha=0.3, which="both")
    ax2.semilogx(f, [p["phase_deg"] for p in fr["points"]], "o-", label="phase (sine fit)")
    ax2.set_ylabel("phase [°]")
    ax2.set_xlabel("rate frequency [Hz]")
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3, which="both")
    ax1.set_title(f"Rate frequency response ({fr['estimator_method']})")
    return fig


def datasheet_figures(sheet: dict[str, Any], fit: AllanFit | None) -> dict[str, Figure]:
    """The figures by file name: ``adev.png``, ``scale_factor_residuals.png``, ``bode.png``.

    Every drawn line has a legend entry. Without noise in the run the Allan figure shows
    the residue of estimate − truth and no fitted lines (``fit`` None: a constant error,
    nothing drawn but the note).
    """
    return {"adev.png": _adev_figure(sheet, fit),
            "scale_factor_residuals.png": _residuals_figure(sheet),
            "bode.png": _bode_figure(sheet)}


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def write_datasheet(sheet: dict[str, Any], fit: AllanFit | None,
                    out: str | Path) -> list[Path]:
    """Write datasheet.md, datasheet.json and the figures into ``out``; return the paths."""
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    md = target / "datasheet.md"
    md.write_text(_markdown(sheet), encoding="utf-8")
    js = target / "datasheet.json"
    js.write_text(json.dumps(_clean(sheet), indent=2, allow_nan=False) + "\n",
                  encoding="utf-8")
    return [md, js, *(_save(fig, target / name)
                      for name, fig in datasheet_figures(sheet, fit).items())]


def _clean(x: Any) -> Any:
    """JSON-ready copy: numpy scalars as Python numbers, non-finite floats as null."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
