"""The scripted scenario of ``gyro-ident demo`` and its evaluation (pure: no Zenoh).

The device is SET5 (the paper's Case-3 set, j2 = j4 = 0) given a physical scale
ω1 = 2π·1000 rad/s / ``scale`` so that times are in seconds and rates in rad/s. The
scenario, in seconds at ``scale`` = 1 (every time is multiplied by ``scale``, ω1 and
the σ2 drift rate divided by it, so the scenario is *identical in dimensionless time τ*
for any scale; only the wall time changes):

=========  ===========  =====================================================
phase      t [s]        what happens
=========  ===========  =====================================================
constant   0 – 10       ωz = 0.0008 (Ωz = 0.0008 ω1), the gyro and the
                        estimator settle (time constant 2/c2 = 4000 τ ≈ 0.64 s)
step       10 – 20      ωz steps to 0.0004
drift      20 – 32      σ2 keeps ramping (dσ2/dτ = 6.37e-10 from t = 0: a
                        temperature ramp); it reaches 0.8e-4 at t = 20 s, the
                        estimator's tolerance 1e-4 at t = 25 s and 1.28e-4 at the end
=========  ===========  =====================================================

The simulator's σ2 drift starts at t = 0 (it is a linear ramp), so the rate is chosen
such that |σ2| stays below the estimator's ``sigma2_large`` tolerance (1e-4) through the
constant and step phases and passes it in the drift phase.

Phase statistics (:func:`phase_summary`) use the *settled* part of each phase, its last
``settled_fraction`` (default one half); the warnings are counted over the whole phase.

Symbols
-------
======  =================================================================
ω1      drive natural frequency, rad/s (9); ``omega1_rad_s``
ωz, Ωz  dimensionless rate and rate in rad/s, Ωz = ωz ω1 (9)
σ2      sense-mode detuning (26)
τ       dimensionless time ω1 t
======  =================================================================
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.protocol.messages import RateMessage, TruthMessage

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "DEMO_PANELS",
    "SEVERITY_COLOURS",
    "DemoScenario",
    "Phase",
    "PhaseStats",
    "Trace",
    "demo_figure",
    "error_panel",
    "format_phase_table",
    "phase_summary",
    "plot_demo",
    "save_figure",
    "shade_spans",
    "warning_lane",
    "warning_rows",
]

#: The warning code the drift phase is meant to raise.
SIGMA2_WARNING = "sigma2_large"

#: Labels (``Axes.get_label()``) of the panels of :func:`demo_figure`, top to bottom.
DEMO_PANELS = ("rate", "error", "warnings", "sigma2")


class Phase(BaseModel):
    """One phase of the scenario (times in seconds at scale 1)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    t_start_s: float = Field(..., ge=0.0)
    t_end_s: float = Field(..., gt=0.0)


class DemoScenario(BaseModel):
    """Device, timing and profile of the demo (see the module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    params: str = "SET5"
    scale: float = Field(1.0, gt=0.0, le=10.0, description="time scale (0.6 = quick)")
    drive_hz: float = Field(1000.0, gt=0.0, description="ω1/2π at scale 1")
    samples_per_period: int = Field(20, ge=8)
    omega_z_levels: tuple[float, float] = (0.0008, 0.0004)
    phases: tuple[Phase, ...] = (
        Phase(name="constant", t_start_s=0.0, t_end_s=10.0),
        Phase(name="step", t_start_s=10.0, t_end_s=20.0),
        Phase(name="drift", t_start_s=20.0, t_end_s=32.0),
    )
    sigma2_at_drift_start: float = Field(0.8e-4, description="σ2 at the drift phase start")
    sigma2_tol: float = Field(1e-4, gt=0.0, description="estimator's σ2 tolerance")
    settled_fraction: float = Field(0.5, gt=0.0, le=1.0)
    pickoff_noise_std: float = Field(
        2e-5, ge=0.0, description="white pick-off noise on φ and ϑ, rad (std per sample)")

    @property
    def noise_density(self) -> float:
        """The simulator's one-sided noise density giving ``pickoff_noise_std`` per sample:
        std = ρ √(fs/2), fs = samples_per_period · p ω1/2π (p = 1 + σ1 of the preset)."""
        from gyro_ident.errors import ParameterError
        from gyro_ident.params import preset

        try:
            p = preset(self.params).p
        except ParameterError:  # gyro-sim refuses the name with its own message
            p = 1.0
        fs = self.samples_per_period * p * self.omega1_rad_s / (2 * math.pi)
        return self.pickoff_noise_std / math.sqrt(fs / 2.0)

    @property
    def omega1_rad_s(self) -> float:
        """ω1 in rad/s at this scale."""
        return 2.0 * math.pi * self.drive_hz / self.scale

    def t(self, t_scale1_s: float) -> float:
        """A scale-1 time in seconds at this scale."""
        return t_scale1_s * self.scale

    @property
    def duration_s(self) -> float:
        """Simulated (= wall, real time) duration in seconds."""
        return self.t(self.phases[-1].t_end_s)

    @property
    def sigma2_drift_per_s(self) -> float:
        """dσ2/dt in 1/s (a linear ramp from σ2 = 0 at t = 0)."""
        return self.sigma2_at_drift_start / self.t(self.phases[2].t_start_s)

    def rate_rad_s(self, omega_z: float) -> float:
        """Ωz = ωz ω1 (9)."""
        return omega_z * self.omega1_rad_s

    def omega_z_spec(self) -> str:
        """The simulator's ``--omega-z`` profile (rad/s, seconds)."""
        lo, hi = self.omega_z_levels
        return (f"steps:0={self.rate_rad_s(lo)!r},"
                f"{self.t(self.phases[1].t_start_s)!r}={self.rate_rad_s(hi)!r}")

    def sim_args(self) -> list[str]:
        """``gyro-sim`` options of the scenario (without the Zenoh options)."""
        return ["--params", self.params, "--omega1", repr(self.omega1_rad_s),
                "--omega-z", self.omega_z_spec(), "--duration", repr(self.duration_s),
                "--samples-per-period", str(self.samples_per_period), "--realtime",
                "--sigma2-drift", repr(self.sigma2_drift_per_s), "--gyro-id", "g1",
                *(["--drive-noise", repr(self.noise_density), "--sense-noise",
                   repr(self.noise_density)] if self.pickoff_noise_std > 0 else [])]

    def estimator_args(self) -> list[str]:
        """``gyro-estimator`` options (without the Zenoh options)."""
        return ["--params", self.params, "--gyro-id", "g1",
                "--sigma2-tol", repr(self.sigma2_tol)]

    def phase_at(self, t_s: float) -> str:
        """Name of the phase at time ``t_s`` (this scale)."""
        for ph in self.phases:
            if t_s < self.t(ph.t_end_s):
                return ph.name
        return self.phases[-1].name


@dataclass
class Trace:
    """What the demo received: rate estimates and truth of one gyro, in arrival order."""

    rates: list[RateMessage] = field(default_factory=list)
    truths: list[TruthMessage] = field(default_factory=list)

    def truth_rad_s(self, t: np.ndarray) -> np.ndarray:
        """Truth Ωz (rad/s) at times ``t`` (chunk start values, previous-value hold)."""
        return self.truth_at(t, "omega_z_rad_s")

    def truth_at(self, t: np.ndarray, name: str) -> np.ndarray:
        """The truth messages' field ``name`` at times ``t`` (chunk start values,
        previous-value hold; NaN where a message lacks it, or without messages)."""
        tr = sorted(self.truths, key=lambda m: m.t)
        if not tr:
            return np.full(np.shape(t), np.nan)
        tt = np.array([m.t for m in tr])
        vals = [getattr(m, name) for m in tr]
        vv = np.array([v if v is not None else np.nan for v in vals], dtype=float)
        idx = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
        return vv[idx]


@dataclass(frozen=True)
class PhaseStats:
    """Statistics of one phase (rates in rad/s)."""

    name: str
    t_start_s: float
    t_end_s: float
    n_estimates: int
    n_settled: int
    truth_rad_s: float | None
    mean_estimate_rad_s: float | None
    error_pct: float | None
    std_reported_rad_s: float | None
    spread_rad_s: float | None
    sigma2_true_end: float | None
    sigma2_est_end: float | None
    warnings: dict[str, int]
    settle_1pct_s: float | None = None  # after the phase's change, until within 1 % for good

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dict(self.__dict__)


def _f(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def phase_summary(sc: DemoScenario, trace: Trace) -> list[PhaseStats]:
    """Per phase: truth, mean estimate and error over the settled part, std, warnings."""
    rates = sorted(trace.rates, key=lambda m: m.t)
    t = np.array([m.t for m in rates])
    w1 = sc.omega1_rad_s
    est = np.array([m.omega_z_rad_s if m.omega_z_rad_s is not None else m.omega_z * w1
                    for m in rates])
    std = np.array([m.omega_z_std * w1 for m in rates])
    truth = trace.truth_rad_s(t)
    out = []
    for ph in sc.phases:
        a, b = sc.t(ph.t_start_s), sc.t(ph.t_end_s)
        whole = (t >= a) & (t < b)
        settled = (t >= b - sc.settled_fraction * (b - a)) & (t < b)
        warn: Counter[str] = Counter()
        for m, inside in zip(rates, whole, strict=True):
            if inside:
                warn.update(w.code for w in m.warnings)
        truths = [m for m in trace.truths if a <= m.t < b]
        s2_true = truths[-1].sigma2 if truths else None
        s2_est = next((m.sigma2_est for m in reversed(rates) if a <= m.t < b), None)
        if settled.any():
            tru = float(np.mean(truth[settled]))
            mean = float(np.mean(est[settled]))
            err = 100.0 * (mean - tru) / abs(tru) if tru else math.nan
            stats = (_f(tru), _f(mean), _f(err), _f(np.mean(std[settled])),
                     _f(np.std(est[settled])))
        else:
            stats = (None, None, None, None, None)
        settle = None
        if whole.any() and ph is not sc.phases[0]:
            off = np.nonzero(np.abs(est[whole] - truth[whole]) > 0.01 * np.abs(truth[whole]))[0]
            settle = float(t[whole][off[-1]] - a) if off.size else 0.0
        out.append(PhaseStats(ph.name, a, b, int(whole.sum()), int(settled.sum()), *stats,
                              sigma2_true_end=s2_true, sigma2_est_end=s2_est,
                              warnings=dict(sorted(warn.items())), settle_1pct_s=settle))
    return out


def format_phase_table(stats: Sequence[PhaseStats]) -> str:
    """The summary table printed at the end of the demo."""
    def g(v: float | None, fmt: str) -> str:
        return format(v, fmt) if v is not None else "-"

    head = (f"{'phase':<9} {'t [s]':>11} {'truth':>9} {'mean est':>9} {'error':>8} "
            f"{'std':>8} {'spread':>8} {'σ2 true':>9} {'σ2 est':>9}  warnings (count)")
    lines = [head, "-" * len(head)]
    for s in stats:
        warn = ", ".join(f"{k}×{v}" for k, v in s.warnings.items()) or "none"
        span = f"{s.t_start_s:.1f}–{s.t_end_s:.1f}"
        lines.append(
            f"{s.name:<9} {span:>11} {g(s.truth_rad_s, '9.4f')} "
            f"{g(s.mean_estimate_rad_s, '9.4f')} {g(s.error_pct, '+7.3f')}% "
            f"{g(s.std_reported_rad_s, '8.1e')} {g(s.spread_rad_s, '8.1e')} "
            f"{g(s.sigma2_true_end, '9.2e')} {g(s.sigma2_est_end, '9.2e')}  {warn}")
    for s in stats:
        if s.name == "step" and s.settle_1pct_s is not None:
            lines.append(f"step followed: the estimate stays within 1 % of the truth from "
                         f"{s.settle_1pct_s:.3g} s after the change")
    lines.append("rates in rad/s; truth, mean estimate, error and spread over the last "
                 "half of each phase; std = mean reported std; σ2 at the phase end; "
                 "warnings over the whole phase")
    return "\n".join(lines)


def _rate_arrays(rates: Sequence[RateMessage], omega1_rad_s: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, Ωz = ωz ω1 (9) and its std ω1 σ(ωz), rad/s, of ``rates`` (in their order)."""
    t = np.array([m.t for m in rates], dtype=float)
    est = np.array([m.omega_z_rad_s if m.omega_z_rad_s is not None
                    else m.omega_z * omega1_rad_s for m in rates], dtype=float)
    std = np.array([m.omega_z_std * omega1_rad_s for m in rates], dtype=float)
    return t, est, std


def shade_spans(axes: Sequence[Axes], spans: Sequence[tuple[float, float]],
                names: Sequence[str], colours: Sequence[str]) -> None:
    """Shade the time spans on every axis of ``axes``; name them above the first one."""
    for (a, b), name, colour in zip(spans, names, colours, strict=True):
        for axis in axes:
            axis.axvspan(a, b, color=colour, alpha=0.07, lw=0)
        axes[0].text((a + b) / 2, 1.01, name, ha="center", va="bottom",
                     transform=axes[0].get_xaxis_transform())


def error_panel(ax: Axes, t: np.ndarray, error: np.ndarray, band: np.ndarray, unit: str,
                *, what: str = "Ωz error", colour: str = "C0",
                scale_from: np.ndarray | None = None) -> None:
    """Draw ``error`` (estimate − truth) with the band ±``band`` (3 published std) around
    zero, both in ``unit``, on a scale where the band shows.

    The scale is linear over ±L, L = 1.6 max(p95 |error|, 2 median(band)), when the
    median band is at least L/10; otherwise symmetric-logarithmic over ±L, linear within
    ±median(band) (drawn as high as 1.5 decades), so that a band much narrower than the
    error still shows, and the panel says so. Estimates beyond ±L (start-up, steps) are
    clipped, and their count is written in the panel.

    Parameters
    ----------
    ax : Axes
        The panel.
    t, error, band : ndarray
        Times, estimate − truth and 3 std (≥ 0) in ``unit``, one per estimate.
    unit : str
        Unit of ``error`` and ``band`` (the y label's).
    what : str
        The y label before the unit.
    colour : str
        Colour of the line and the band.
    scale_from : ndarray of bool, optional
        The estimates the scale is chosen from (default: all).
    """
    ax.fill_between(t, -band, band, color=colour, alpha=0.25, lw=0,
                    label="±3 std (published)")
    ax.plot(t, error, color=colour, lw=0.9, label="estimate − truth")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_ylabel(f"{what} [{unit}]")
    sel = np.isfinite(error) & np.isfinite(band)
    if scale_from is not None and (sel & scale_from).any():
        sel &= scale_from
    if not sel.any():
        return
    band_typ = float(np.median(band[sel]))
    lim = 1.6 * max(float(np.percentile(np.abs(error[sel]), 95)), 2.0 * band_typ)
    lim = lim if lim > 0 else 1.0
    if band_typ < 0.1 * lim:
        from matplotlib.ticker import FixedLocator, NullLocator

        lin = band_typ if band_typ > 0 else lim * 1e-3
        ax.set_yscale("symlog", linthresh=lin, linscale=1.5)
        decades = range(math.ceil(math.log10(2.0 * lin)), math.floor(math.log10(lim)) + 1)
        ax.yaxis.set_major_locator(FixedLocator(
            [0.0, *(s * 10.0 ** k for k in decades for s in (-1.0, 1.0))]))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.text(0.995, 0.04, f"linear within ±{lin:.2g} {unit}, logarithmic beyond",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=7.5, color="0.3")
    ax.set_ylim(-lim, lim)
    beyond = int(np.count_nonzero(np.abs(error[np.isfinite(error)]) > lim))
    if beyond:
        ax.text(0.995, 0.96, f"{beyond} of {error.size} estimates beyond ±{lim:.2g} {unit} "
                "(clipped)", transform=ax.transAxes, ha="right", va="top", fontsize=7.5,
                color="0.3")


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True in ``flags``."""
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    return list(zip(np.nonzero(edges == 1)[0].tolist(),
                    (np.nonzero(edges == -1)[0] - 1).tolist(), strict=True))


#: Colour of a warning's bars by its (highest) severity.
SEVERITY_COLOURS = {"info": "0.55", "warning": "C1", "error": "C3"}
_SEVERITY_RANK = {"info": 0, "warning": 1, "error": 2}


def warning_rows(groups: Sequence[tuple[str, Sequence[RateMessage]]]
                 ) -> list[tuple[str, str, list[tuple[float, float]]]]:
    """The rows of a warning lane: per group (a label prefix and its rate messages sorted by
    time) and warning code, the row label ``"<prefix><code> ×<count>"``, the code's highest
    severity and the time spans (start, width) of the runs of consecutive estimates
    carrying it; each estimate covers half the median estimate interval either side."""
    rows = []
    for prefix, rates in groups:
        if not rates:
            continue
        t = np.array([m.t for m in rates], dtype=float)
        half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
        half = half if half > 0 else 1e-3 * max(abs(float(t[-1])), 1.0)
        severity: dict[str, str] = {}
        for m in rates:
            for w in m.warnings:
                if _SEVERITY_RANK[w.severity] >= _SEVERITY_RANK[severity.get(w.code, "info")]:
                    severity[w.code] = w.severity
        for code in sorted(severity):
            has = np.array([any(w.code == code for w in m.warnings) for m in rates])
            spans = [(float(t[i]) - half, float(t[j] - t[i]) + 2 * half)
                     for i, j in _runs(has)]
            rows.append((f"{prefix}{code} ×{int(has.sum())}", severity[code], spans))
    return rows


def warning_lane(ax: Axes, rows: Sequence[tuple[str, str, list[tuple[float, float]]]]) -> None:
    """Draw :func:`warning_rows` as one labelled row per code (first at the top), bars
    coloured by severity; an empty lane says "no warnings"."""
    for k, (_, severity, spans) in enumerate(rows):
        ax.broken_barh(spans, (k - 0.35, 0.7), color=SEVERITY_COLOURS[severity], lw=0)
    ax.set_yticks(range(len(rows)), [label for label, _, _ in rows], fontsize=8)
    ax.set_ylim(max(len(rows), 1) - 0.5, -0.5)
    ax.tick_params(axis="y", length=0)
    ax.grid(axis="x", alpha=0.3)
    if not rows:
        ax.text(0.5, 0.5, "no warnings", transform=ax.transAxes, ha="center", va="center",
                color="0.4")
    seen = sorted({severity for _, severity, _ in rows}, key=_SEVERITY_RANK.__getitem__)
    if seen:
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color=SEVERITY_COLOURS[s], label=s) for s in seen],
                  loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7.5,
                  title="severity", title_fontsize=7.5, frameon=False)


def demo_figure(sc: DemoScenario, trace: Trace) -> Figure:
    """The demo's figure, phases shaded, on a common time axis; the panels carry the
    labels of :data:`DEMO_PANELS` (``Axes.get_label()``), top to bottom:

    * ``rate``: the estimate Ωz against the truth, rad/s;
    * ``error``: estimate − truth with the ±3 published std band around zero, rad/s
      (:func:`error_panel`);
    * ``warnings``: one row per warning code of the estimates (:func:`warning_lane`);
    * ``sigma2``: σ2 true and estimated against the estimator's tolerance.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rates = sorted(trace.rates, key=lambda m: m.t)
    tr = sorted(trace.truths, key=lambda m: m.t)
    w1 = sc.omega1_rad_s
    t, est, std = _rate_arrays(rates, w1)
    rows = warning_rows([("", rates)])
    lane = max(0.7, 0.25 * len(rows))
    fig = Figure(figsize=(10, 8.2 + lane))
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(2.6, 2.2, lane, 1.4))
    for axis, name in zip(axes, DEMO_PANELS, strict=True):
        axis.set_label(name)
    ax, ax_err, ax_warn, ax_s2 = axes
    shade_spans(axes, [(sc.t(ph.t_start_s), sc.t(ph.t_end_s)) for ph in sc.phases],
                [ph.name for ph in sc.phases], [f"C{i}" for i in range(len(sc.phases))])

    truth_t = [m.t for m in tr]
    truth_v = [m.omega_z_rad_s if m.omega_z_rad_s is not None else m.omega_z * w1 for m in tr]
    if tr:
        ax.step(truth_t, truth_v, "k--", where="post", lw=1.2, label="truth")
    if t.size:
        ax.plot(t, est, "C0", lw=1.2, label="estimate")
    # scaled to the truth: start-up transients beyond it are clipped
    top = max((abs(v) for v in truth_v), default=0.0)
    top = top if top > 0 else float(np.nanmax(np.abs(est), initial=0.0)) or 1.0
    ax.set_ylim(0.0 if min(truth_v, default=0.0) >= 0 else -1.2 * top, 1.2 * top)
    ax.set_ylabel("Ωz [rad/s]")
    ax.set_title(f"gyro-ident demo: {sc.params}, ω1 = {w1:.0f} rad/s, live estimate vs truth",
                 pad=18)
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)

    if t.size:
        error_panel(ax_err, t, est - trace.truth_rad_s(t), 3.0 * std, "rad/s")
        ax_err.legend(loc="lower left", fontsize=8, ncol=2)
    else:
        ax_err.set_ylabel("Ωz error [rad/s]")
    ax_err.grid(alpha=0.3)

    warning_lane(ax_warn, rows)

    if tr:
        ax_s2.plot(truth_t, [m.sigma2 for m in tr], "k--", lw=1, label="σ2 true")
    s2 = [(m.t, m.sigma2_est) for m in rates if m.sigma2_est is not None]
    if s2:
        ax_s2.plot(*zip(*s2, strict=True), "C1", lw=1, label="σ2 estimated")
    ax_s2.axhline(sc.sigma2_tol, color="C3", ls=":", label="tolerance (sigma2_large)")
    s2_top = max([sc.sigma2_tol, *(abs(m.sigma2) for m in tr)])
    ax_s2.set_ylim(-0.3 * s2_top, 1.3 * s2_top)
    ax_s2.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    ax_s2.set_ylabel("σ2 [dimensionless]")
    ax_s2.set_xlabel("t [s]")
    ax_s2.legend(loc="upper left", fontsize=8)
    ax_s2.grid(alpha=0.3)
    return fig


def plot_demo(sc: DemoScenario, trace: Trace, path: Path) -> Path:
    """Write :func:`demo_figure` to ``path`` (PNG)."""
    return save_figure(demo_figure(sc, trace), path)


def save_figure(fig: Any, path: Path) -> Path:
    """Lay out ``fig`` and write it to ``path`` (the demo's figures, 110 dpi)."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
