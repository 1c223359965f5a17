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
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.protocol.messages import RateMessage, TruthMessage

__all__ = [
    "DemoScenario",
    "Phase",
    "PhaseStats",
    "Trace",
    "format_phase_table",
    "phase_summary",
    "plot_demo",
    "save_figure",
]

#: The warning code the drift phase is meant to raise.
SIGMA2_WARNING = "sigma2_large"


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


def plot_demo(sc: DemoScenario, trace: Trace, path: Path) -> Path:
    """Estimate vs truth with the std band, phases shaded, warning times marked;
    below, σ2 true and estimated against the tolerance."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rates = sorted(trace.rates, key=lambda m: m.t)
    w1 = sc.omega1_rad_s
    t = np.array([m.t for m in rates])
    est = np.array([m.omega_z_rad_s if m.omega_z_rad_s is not None else m.omega_z * w1
                    for m in rates])
    std = np.array([m.omega_z_std * w1 for m in rates])
    fig = Figure(figsize=(10, 7))
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1.3))
    for i, ph in enumerate(sc.phases):
        a, b = sc.t(ph.t_start_s), sc.t(ph.t_end_s)
        for axis in (ax, ax2):
            axis.axvspan(a, b, color=f"C{i}", alpha=0.06, lw=0)
        ax.text((a + b) / 2, 1.01, ph.name, ha="center", va="bottom",
                transform=ax.get_xaxis_transform())
    tr = sorted(trace.truths, key=lambda m: m.t)
    if tr:
        ax.step([m.t for m in tr], [m.omega_z_rad_s for m in tr], "k--", where="post",
                lw=1.2, label="truth")
    if t.size:
        ax.fill_between(t, est - std, est + std, color="C0", alpha=0.35, lw=0,
                        label="±std")
        ax.plot(t, est, "C0", lw=1.2, label="estimate")
        # scale to the truth: start-up transients beyond it are clipped
        tmax = max((abs(m.omega_z_rad_s or 0.0) for m in tr), default=0.0)
        hi = 1.25 * tmax if tmax > 0 else float(np.nanmax(np.abs(est)) or 1.0)
        codes = sorted({w.code for m in rates for w in m.warnings})
        for j, code in enumerate(codes):
            tw = [m.t for m in rates if any(w.code == code for w in m.warnings)]
            ax.plot(tw, np.full(len(tw), hi * (1.12 + 0.06 * j)), "|", ms=8,
                    color=f"C{3 + j}", label=f"warning {code}")
        ax.set_ylim(0.0 if tmax >= 0 else -hi, hi * (1.2 + 0.06 * len(codes)))
    ax.set_ylabel("Ωz [rad/s]")
    ax.set_title(f"gyro-ident demo: {sc.params}, ω1 = {w1:.0f} rad/s, live estimate vs truth",
                 pad=18)
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    if tr:
        ax2.plot([m.t for m in tr], [m.sigma2 for m in tr], "k--", lw=1, label="σ2 true")
    s2 = [(m.t, m.sigma2_est) for m in rates if m.sigma2_est is not None]
    if s2:
        ax2.plot(*zip(*s2, strict=True), "C1", lw=1, label="σ2 estimated")
    ax2.axhline(sc.sigma2_tol, color="C3", ls=":", label="tolerance")
    s2_top = max([sc.sigma2_tol, *(abs(m.sigma2) for m in tr)])
    ax2.set_ylim(-0.3 * s2_top, 1.3 * s2_top)
    ax2.set_ylabel("σ2")
    ax2.set_xlabel("t [s]")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.grid(alpha=0.3)
    return save_figure(fig, path)


def save_figure(fig: Any, path: Path) -> Path:
    """Lay out ``fig`` and write it to ``path`` (the demo's figures, 110 dpi)."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
