"""The device-error part of ``gyro-ident demo --device-errors`` (pure: no Zenoh).

Two more simulated gyroscopes run beside the demo's SET5 gyro, on the device of
``bench/realism.py`` (docs/device-errors.md) at the demo's ω1: mode-matched, Q ≈ 1000,
a PLL/AGC drive, quadrature 10× the rate, Brownian and pick-off noise, and a temperature
ramp of 40 K that moves σ2 by 5e−4, raises Q by 20 % and c1 by 10 % and detunes the drive
mode by 2e−4. ``g2`` carries a sense pilot tone at p + 3 c2, ``g3`` does not; the
estimator learns both devices from their simulators' ParamsMessage (the tone and θ1
included), so ``g2`` is estimated with the pilot stage and ``g3`` with the nominal
parameters. :func:`device_summary` compares them over the ramp against the truth;
:func:`plot_device_errors` draws the rate error of each, with its published ±3 std, on
a scale of its own, their warnings, and the published Q of both against the truth.

Symbols
-------
======  =================================================================
ω1      drive natural frequency, rad/s (9)
ωz, Ωz  dimensionless rate and rate in rad/s, Ωz = ωz ω1 (9)
ωq      equivalent quadrature rate (E8)
Q       sense quality factor (1 + σ2)/c2
======  =================================================================
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from gyro_ident.estimator.device.device_id import PilotConfig
from gyro_ident.offline.scenario import (
    DemoScenario,
    Trace,
    error_panel,
    save_figure,
    shade_spans,
    warning_lane,
    warning_rows,
)
from gyro_ident.params import GyroParams

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["DEVICE_PANELS", "NOMINAL_GYRO", "PILOT_GYRO", "DeviceErrorDemo", "device_errors_figure",
           "device_summary", "format_device_summary", "plot_device_errors"]

#: The gyro with the pilot tone and the one without.
PILOT_GYRO, NOMINAL_GYRO = "g2", "g3"

#: Labels (``Axes.get_label()``) of the panels of :func:`device_errors_figure`, top to bottom.
DEVICE_PANELS = (f"error {PILOT_GYRO}", f"error {NOMINAL_GYRO}", "warnings", "q")


class DeviceErrorDemo(BaseModel):
    """The device-error gyros of the demo (times as fractions of the scenario)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    omega_z: float = Field(default=1.745e-5, gt=0.0, description="dimensionless ωz (10 °/s at "
                           "ω1 = 1e5 rad/s)")
    quadrature_over_rate: float = Field(default=10.0, ge=0.0)
    ramp_k: float = Field(default=40.0, gt=0.0)
    ramp_start: float = Field(default=0.15, ge=0.0, lt=1.0)
    ramp_end: float = Field(default=0.9, gt=0.0, le=1.0)
    pilot_amplitude: float = Field(default=2e-6, gt=0.0)
    thermal_variance_rad2: float = Field(default=1e-14, gt=0.0)
    noise_density: float = Field(default=1e-9, ge=0.0, description="pick-off noise, rad/√Hz")
    agc_setpoint: float = Field(default=0.01, gt=0.0)
    settle_blocks: float = Field(default=2.0, ge=0.0, description="lock-in blocks after the ramp "
                                 "starts that the summary leaves out")

    def params(self, sc: DemoScenario) -> GyroParams:
        """The device at the demo's ω1."""
        return GyroParams.model_validate(dict(
            sigma1=0.0, sigma2=0.0, f0=1e-5, alpha1=0.5, alpha2=0.5, c1=1e-3, c2=1e-3,
            omega_z=0.0, j3=1.0, omega1_rad_s=sc.omega1_rad_s))

    def write_params(self, sc: DemoScenario, path: Path) -> Path:
        """The device as a JSON file for ``gyro-sim --params``."""
        path.write_text(json.dumps(self.params(sc).model_dump(mode="json")), encoding="utf-8")
        return path

    def rate_rad_s(self, sc: DemoScenario) -> float:
        """Ωz of both gyros."""
        return self.omega_z * sc.omega1_rad_s

    def ramp_s(self, sc: DemoScenario) -> tuple[float, float]:
        """Start and end of the temperature ramp, s."""
        return self.ramp_start * sc.duration_s, self.ramp_end * sc.duration_s

    def block_s(self, sc: DemoScenario) -> float:
        """One lock-in block: the pilot stage's default beats of 2π/(3 c2 ω1)."""
        beats = float(PilotConfig.model_fields["beats"].default)
        return beats * 2.0 * math.pi / (3.0 * self.params(sc).c2 * sc.omega1_rad_s)

    def sim_args(self, sc: DemoScenario, gyro_id: str, params_file: Path, pilot: bool,
                 seed: int) -> list[str]:
        """``gyro-sim`` options of one device-error gyro (without the Zenoh options)."""
        a, b = self.ramp_s(sc)
        k = self.ramp_k
        args = ["--params", str(params_file), "--gyro-id", gyro_id,
                "--omega-z", f"const:{self.rate_rad_s(sc)!r}",
                "--duration", repr(sc.duration_s),
                "--samples-per-period", str(sc.samples_per_period), "--realtime",
                "--seed", str(seed),
                "--quadrature-rate", repr(self.quadrature_over_rate * self.rate_rad_s(sc)),
                "--thermal-variance", repr(self.thermal_variance_rad2),
                "--drive", "pll-agc", "--agc-setpoint", repr(self.agc_setpoint),
                "--temperature-profile", f"ramp:{a!r},0,{b!r},{k!r}",
                "--dsigma2-dT", repr(5e-4 / k), "--dc2-dT", repr((1.0 / 1.2 - 1.0) / k),
                "--dc1-dT", repr(0.1 / k), "--ddrive-dT", repr(2e-4 / k)]
        if self.noise_density > 0:
            args += ["--drive-noise", repr(self.noise_density),
                     "--sense-noise", repr(self.noise_density)]
        if pilot:
            args += ["--pilot-amplitude", repr(self.pilot_amplitude)]
        return args


def _series(trace: Trace, w1: float) -> dict[str, np.ndarray]:
    rates = sorted(trace.rates, key=lambda m: m.t)
    t = np.array([m.t for m in rates])
    est = np.array([m.omega_z_rad_s if m.omega_z_rad_s is not None else m.omega_z * w1
                    for m in rates])
    std = np.array([m.omega_z_std * w1 for m in rates])
    q = np.array([m.q_factor if m.q_factor is not None else np.nan for m in rates])
    return {"t": t, "est": est, "std": std, "truth": trace.truth_rad_s(t), "q": q,
            "q_true": trace.truth_at(t, "q_factor")}


def device_summary(sc: DemoScenario, dd: DeviceErrorDemo, traces: dict[str, Trace]
                   ) -> dict[str, Any]:
    """Per device-error gyro, over the ramp after ``settle_blocks`` lock-in blocks:
    estimates, median |relative error|, the fraction beyond 3 published std (and over
    the whole run: the stream's start and the ramp's end included), the median |Q error|
    (the published q_factor against the truth) and the fraction of estimates carrying
    each warning code."""
    a, b = dd.ramp_s(sc)
    t_from = a + dd.settle_blocks * dd.block_s(sc)
    out: dict[str, Any] = {"ramp_s": [a, b], "from_s": t_from,
                           "rate_rad_s": dd.rate_rad_s(sc),
                           "quadrature_rad_s": dd.quadrature_over_rate * dd.rate_rad_s(sc)}
    for gid, label in ((PILOT_GYRO, "pilot"), (NOMINAL_GYRO, "nominal")):
        trace = traces.get(gid, Trace())
        s = _series(trace, sc.omega1_rad_s)
        m = (s["t"] >= t_from) & (s["t"] <= b) if s["t"].size else np.zeros(0, bool)
        row: dict[str, Any] = {"gyro_id": gid, "estimates": int(m.sum())}
        if m.any():
            in_ramp = [r for r in trace.rates if t_from <= r.t <= b]
            codes = Counter(w.code for r in in_ramp for w in {w.code: w for w in r.warnings}
                            .values())
            row["warnings"] = {k: v / len(in_ramp) for k, v in sorted(codes.items())}
            err = (s["est"][m] - s["truth"][m]) / np.abs(s["truth"][m])
            z_all = np.abs(s["est"] - s["truth"]) / np.maximum(s["std"], 1e-300)
            z = z_all[m]
            whole = z_all[np.isfinite(z_all)]
            q_err = np.abs(s["q"][m] / s["q_true"][m] - 1.0)
            row.update(median_rel_err=float(np.median(np.abs(err))),
                       beyond_3_std=float(np.mean(z > 3.0)),
                       beyond_3_std_whole_run=float(np.mean(whole > 3.0)),
                       median_q_rel_err=(float(np.nanmedian(q_err))
                                         if np.isfinite(q_err).any() else None))
        out[label] = row
    return out


def format_device_summary(summary: dict[str, Any]) -> str:
    """Two lines: the pilot gyro and the nominal one over the ramp."""
    lines = [f"temperature ramp {summary['ramp_s'][0]:.1f}–{summary['ramp_s'][1]:.1f} s "
             f"(Q +20 %, σ2 +5e−4), rate {summary['rate_rad_s']:.4f} rad/s, quadrature "
             f"{summary['quadrature_rad_s']:.3f} rad/s; from {summary['from_s']:.1f} s:"]
    for label in ("pilot", "nominal"):
        r = summary[label]
        if "median_rel_err" not in r:
            lines.append(f"  {r['gyro_id']} ({label}): no estimates in the ramp")
            continue
        q = r["median_q_rel_err"]
        how = "with pilot tone" if label == "pilot" else "nominal parameters"
        warns = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["warnings"].items()) or "none"
        lines.append(f"  {r['gyro_id']} ({how}): "
                     f"median |error| {100 * r['median_rel_err']:.2f} %, beyond 3 std "
                     f"{100 * r['beyond_3_std']:.1f} % (whole run "
                     f"{100 * r['beyond_3_std_whole_run']:.1f} %), median |Q error| "
                     + (f"{100 * q:.2f} %" if q is not None else "-")
                     + f"; warnings: {warns}")
    return "\n".join(lines)


def device_errors_figure(sc: DemoScenario, dd: DeviceErrorDemo, traces: dict[str, Trace]
                         ) -> Figure:
    """The device-error gyros' figure, the temperature ramp shaded; the panels carry the
    labels of :data:`DEVICE_PANELS` (``Axes.get_label()``), top to bottom:

    * ``error g2``, ``error g3``: the rate error of each gyro, estimate − truth in % of the
      true rate, with its ±3 published std band around zero in the same unit, each on its
      own scale (:func:`~gyro_ident.offline.scenario.error_panel`, chosen over the window
      :func:`device_summary` compares);
    * ``warnings``: one row per gyro and warning code
      (:func:`~gyro_ident.offline.scenario.warning_lane`);
    * ``q``: the published Q of both gyros against the truth.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    gyros = ((PILOT_GYRO, "with pilot tone", "C1"), (NOMINAL_GYRO, "nominal parameters", "C0"))
    rates = {gid: sorted(traces.get(gid, Trace()).rates, key=lambda m: m.t)
             for gid, _, _ in gyros}
    rows = warning_rows([(f"{gid}: ", rates[gid]) for gid, _, _ in gyros])
    lane = max(0.7, 0.25 * len(rows))
    fig = Figure(figsize=(10, 8.0 + lane))
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True, height_ratios=(2.0, 2.0, lane, 1.5))
    for axis, name in zip(axes, DEVICE_PANELS, strict=True):
        axis.set_label(name)
    a, b = dd.ramp_s(sc)
    t_from = a + dd.settle_blocks * dd.block_s(sc)
    shade_spans(axes, [(a, b)], ["temperature ramp (40 K)"], ["C3"])
    ax_q = axes[3]
    q_true_drawn = False
    for axis, (gid, label, colour) in zip(axes[:2], gyros, strict=True):
        s = _series(traces.get(gid, Trace()), sc.omega1_rad_s)
        axis.text(0.005, 0.96, f"{gid}: {label}", transform=axis.transAxes, ha="left",
                  va="top", fontsize=9, bbox=dict(facecolor="white", alpha=0.8, lw=0))
        if not s["t"].size:
            axis.set_ylabel("Ωz error [% of the rate]")
            axis.text(0.5, 0.5, "no estimates", transform=axis.transAxes, ha="center",
                      va="center", color="0.4")
            continue
        rel = 100.0 * (s["est"] - s["truth"]) / np.abs(s["truth"])
        band = 300.0 * s["std"] / np.abs(s["truth"])
        error_panel(axis, s["t"], rel, band, "% of the rate", colour=colour,
                    scale_from=(s["t"] >= t_from) & (s["t"] <= b))
        axis.axvline(t_from, color="0.3", ls=":", lw=1, label="compared from")
        axis.legend(loc="lower left", fontsize=8, ncol=3)
        axis.grid(alpha=0.3)
        if not q_true_drawn:
            ax_q.plot(s["t"], s["q_true"], "k--", lw=1, label="Q true")
            q_true_drawn = True
        how = "from the pilot" if gid == PILOT_GYRO else "assumed from the parameters"
        ax_q.plot(s["t"], s["q"], colour, lw=1, label=f"{gid}: Q {how}")
    axes[0].set_title("gyro-ident demo: quadrature, PLL/AGC, Brownian noise and a "
                      "temperature ramp", pad=18)
    warning_lane(axes[2], rows)
    ax_q.set_ylabel("Q [dimensionless]")
    ax_q.set_xlabel("t [s]")
    if ax_q.get_lines():
        ax_q.legend(loc="upper left", fontsize=8)
    ax_q.grid(alpha=0.3)
    return fig


def plot_device_errors(sc: DemoScenario, dd: DeviceErrorDemo, traces: dict[str, Trace],
                       path: Path) -> Path:
    """Write :func:`device_errors_figure` to ``path`` (PNG)."""
    return save_figure(device_errors_figure(sc, dd, traces), path)
