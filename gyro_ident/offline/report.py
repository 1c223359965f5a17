"""Offline report of a recording: estimate vs truth, error histogram, Allan deviation.

Pure (no Zenoh): reads an MCAP recording through :mod:`gyro_ident.offline.recording`,
collects per gyro the rate messages (the rows of ``gyro/<id>/rates``, or of
``gyro/<id>/rate`` in a recording without batches,
:class:`~gyro_ident.protocol.messages.RateMessage`) and the simulator's truth
(``gyro/<id>/truth``, :class:`~gyro_ident.protocol.messages.TruthMessage`), and
computes the figures a gyro engineer expects (``gyro-ident report``).

Symbols
-------
==============  ==============================================================
t               time of an estimate / of a truth chunk's first sample (s, or τ)
ω̂z, σ̂          published estimate ``omega_z`` (or ``omega_z_rad_s``) and its std
ωz              truth, linearly interpolated at the estimate times
e = ω̂z − ωz     estimation error
Δt              output interval of the estimates (median of the time differences)
σ_A(τ)          overlapping Allan deviation (allantools ``oadev``, frequency data)
N (ARW)         angle random walk: σ_A on the −1/2 slope line at τ = 1 (s, or τ-unit)
B               bias instability: min over τ of σ_A(τ), divided by 0.664 (IEEE 952)
==============  ==============================================================

Allan analysis (:mod:`gyro_ident.offline.allan`, one module for ``report`` and
``characterize``). The sequence analysed is the *error* e = ω̂z − ωz when the truth is
recorded (the sensor's noise, whatever the input did), else the estimate itself. From it
are removed, in this order:

1. the start-up, by the device's own time, never by where the recording happens to
   begin (:func:`startup_end`): with the simulator's truth recorded, whose ``t`` is the
   time since the simulation started, the estimates at t < ``STARTUP_TC`` = 20 time
   constants 2/min(c1, c2) of the recorded device parameters (``params`` metadata): the
   transient of drive and sense has decayed to e^(−20) of its initial size by then, and
   a recording begun later than that loses nothing; without truth (or without the
   parameters) the estimates the estimator itself flags ``settling`` at the beginning of
   the series, up to the first one without the flag. ``--skip`` removes more;
2. everything outside the user's ``--segment t0:t1``, or else outside the longest
   stationary stretch found by :func:`gyro_ident.offline.segments.stationary_segment`
   (steps, transients settling after them; also a visible start-up transient that no
   rule above removed).

A note says when the input was not stationary (changes found, a trend left). Units: rates
in rad/s and °/h, N in rad/√s and °/√h, K in rad/s/√s and °/h/√h when ω1 is known;
otherwise the dimensionless ωz with time in τ.

Lost estimates. Estimates normally arrive every Δt; a time difference d > 1.5 Δt counts
round(d/Δt) − 1 estimates as lost (a stream gap makes the estimator restart its window,
so the lost estimates show as holes in time; the rate ``seq`` counts signal chunks, not
estimates).
"""

from __future__ import annotations

import json
import logging
import math
import os
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from gyro_ident.errors import GyroIdentError
from gyro_ident.offline.allan import (
    DEG_H,
    DEG_SQRT_H,
    FLICKER_FACTOR,
    MIN_EDF,
    AllanError,
    AllanFit,
    allan_fit,
    noise_json,
)
from gyro_ident.offline.recording import KIND_PUT, iter_recorded_samples
from gyro_ident.offline.segments import stationary_segment
from gyro_ident.params import GyroParams
from gyro_ident.protocol.messages import RateMessage, TruthMessage
from gyro_ident.protocol.rates import rates_of
from gyro_ident.validation import did_you_mean

__all__ = [
    "AllanSelection",
    "GyroReport",
    "GyroSeries",
    "ReportError",
    "StartUp",
    "analyse",
    "format_summary",
    "load_series",
    "skip_start",
    "startup_end",
    "write_figures",
    "write_report",
]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Start-up excluded when the device parameters are recorded: this many 2/min(c1, c2).
STARTUP_TC = 20.0


class ReportError(GyroIdentError, ValueError):
    """The recording cannot be reported on (no rate messages, unknown gyro, ...)."""


@dataclass
class GyroSeries:
    """Rate and truth messages of one gyro, in file order, as arrays.

    Attributes
    ----------
    gyro_id : str
        The gyro.
    physical : bool
        Rates in rad/s (every rate message had ``omega_z_rad_s``), else dimensionless.
    time_unit : str
        ``"s"`` or ``"tau"``.
    t, omega, omega_std : ndarray
        Estimate times, estimates and their std (unit of ``physical``).
    warnings : Counter
        Rate-message warnings by code (every occurrence).
    warning_t : dict
        Code -> times of the estimates carrying it.
    truth_t, truth_omega : ndarray
        Truth chunk start times and the truth at those times (same unit as the rates).
    truth_end : float or None
        End of the last truth chunk.
    bad_messages : int
        Rate/truth payloads that did not validate.
    """

    gyro_id: str
    physical: bool
    time_unit: str
    t: FloatArray
    omega: FloatArray
    omega_std: FloatArray
    warnings: Counter[str] = field(default_factory=Counter)
    warning_t: dict[str, list[float]] = field(default_factory=dict)
    truth_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    truth_omega: FloatArray = field(default_factory=lambda: np.zeros(0))
    truth_end: float | None = None
    bad_messages: int = 0

    @property
    def rate_unit(self) -> str:
        """Unit label of the rates."""
        return "rad/s" if self.physical else "ωz (dimensionless)"

    def truth_at(self, t: FloatArray) -> FloatArray:
        """Truth linearly interpolated at ``t`` (NaN outside the recorded truth span)."""
        if self.truth_t.size == 0:
            return np.full(np.shape(t), np.nan)
        out = np.interp(t, self.truth_t, self.truth_omega)
        end = self.truth_end if self.truth_end is not None else float(self.truth_t[-1])
        return np.where((t >= self.truth_t[0]) & (t <= end), out, np.nan)


@dataclass
class _Collect:
    batched: list[RateMessage] = field(default_factory=list)  # from gyro/<id>/rates
    single: list[RateMessage] = field(default_factory=list)  # from gyro/<id>/rate
    truths: list[TruthMessage] = field(default_factory=list)
    bad: int = 0

    @property
    def rates(self) -> list[RateMessage]:
        """The gyro's estimates: its batches' rows, or, in a recording without batches,
        its per-estimate messages (a node with ``--per-estimate-rate`` sends both)."""
        return self.batched or self.single


def _split_key(key: str) -> tuple[str, str] | None:
    parts = key.split("/")
    if len(parts) == 3 and parts[0] == "gyro" and parts[2] in ("rates", "rate", "truth"):
        return parts[1], parts[2]
    return None


def load_series(path: str | Path, *, allow_truncated: bool = False) -> dict[str, GyroSeries]:
    """Per gyro, the rate and truth series of a recording.

    Raises
    ------
    RecordingError
        Missing, non-MCAP, corrupt or (unless allowed) truncated file.
    ReportError
        No rate message in the recording.
    """
    found: dict[str, _Collect] = {}
    for rec in iter_recorded_samples(path, allow_truncated=allow_truncated):
        s = rec.sample
        where = _split_key(s.key)
        if where is None or s.kind != KIND_PUT:
            continue
        gid, what = where
        col = found.setdefault(gid, _Collect())
        try:
            if what == "rates":
                col.batched.extend(rates_of(s.key, s.payload))
            elif what == "rate":
                col.single.extend(rates_of(s.key, s.payload))
            else:
                col.truths.append(TruthMessage.model_validate_json(s.payload))
        except (ValidationError, ValueError):
            col.bad += 1
    out = {gid: _series(gid, col) for gid, col in sorted(found.items()) if col.rates}
    if not out:
        raise ReportError(f"{path}: no rate messages (gyro/<id>/rates or gyro/<id>/rate) in "
                          "the recording")
    return out


def _series(gid: str, col: _Collect) -> GyroSeries:
    rates = sorted(col.rates, key=lambda m: m.t)
    physical = all(m.omega_z_rad_s is not None for m in rates)
    unit = rates[0].time_unit
    if physical:
        omega = np.array([m.omega_z_rad_s for m in rates], dtype=float)
        pairs = [(m.omega_z_rad_s, m.omega_z) for m in rates]
        pairs += [(m.omega_z_rad_s, m.omega_z) for m in col.truths]
        scale = np.array([a / b if a is not None and b else math.nan for a, b in pairs]
                         + [math.nan], dtype=float)  # ω1 = Ωz/ωz (9)
        w1 = float(np.nanmedian(scale)) if np.isfinite(scale).any() else math.nan
        std = np.array([m.omega_z_std for m in rates], dtype=float) * abs(w1)
    else:
        omega = np.array([m.omega_z for m in rates], dtype=float)
        std = np.array([m.omega_z_std for m in rates], dtype=float)
    warn: Counter[str] = Counter()
    warn_t: dict[str, list[float]] = {}
    for m in rates:
        for w in m.warnings:
            warn[w.code] += 1
            warn_t.setdefault(w.code, []).append(m.t)
    truths = sorted((m for m in col.truths if m.time_unit == unit), key=lambda m: m.t)
    if physical:
        truths = [m for m in truths if m.omega_z_rad_s is not None]
        tv = [float(m.omega_z_rad_s) for m in truths if m.omega_z_rad_s is not None]
    else:
        tv = [m.omega_z for m in truths]
    truth_end = truths[-1].t + truths[-1].count * truths[-1].dt if truths else None
    return GyroSeries(
        gyro_id=gid, physical=physical, time_unit=unit,
        t=np.array([m.t for m in rates], dtype=float), omega=omega, omega_std=std,
        warnings=warn, warning_t=warn_t,
        truth_t=np.array([m.t for m in truths], dtype=float),
        truth_omega=np.array(tv, dtype=float), truth_end=truth_end, bad_messages=col.bad)


#: :attr:`StartUp.rule` values.
STARTUP_DEVICE_TIME = "device_time"
STARTUP_SETTLING_FLAG = "settling_flag"


@dataclass(frozen=True)
class StartUp:
    """The start-up transient the Allan analysis of one gyro leaves out, and why.

    Attributes
    ----------
    rule : str
        :data:`STARTUP_DEVICE_TIME` (the simulator's truth: time since the simulation
        started) or :data:`STARTUP_SETTLING_FLAG` (the estimator's ``settling`` warning).
    until : float or None
        Estimates at t < ``until`` are excluded (time unit of the series); None: none.
    excluded : int
        Estimates of the recording that this excludes.
    criterion : str
        The rule and its numbers, in words.
    """

    rule: str
    until: float | None
    excluded: int
    criterion: str

    def summary(self) -> dict[str, Any]:
        """JSON-ready (``excluded_until`` null when nothing, or everything, is excluded:
        ``excluded_estimates`` tells which)."""
        until = self.until if self.until is None or math.isfinite(self.until) else None
        return {"rule": self.rule, "excluded_until": until,
                "excluded_estimates": self.excluded, "criterion": self.criterion}


@dataclass(frozen=True)
class AllanSelection:
    """What the Allan analysis of one gyro used, and why."""

    source: str  # "error" (estimate − truth) or "estimate"
    t_start: float
    t_stop: float
    segment_from: str  # "whole", "auto" or "user"
    stationary: bool
    note: str | None

    def summary(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"source": self.source, "segment": [self.t_start, self.t_stop],
                "segment_from": self.segment_from, "stationary": self.stationary,
                "note": self.note}


@dataclass
class GyroReport:
    """Everything ``summary.json`` says about one gyro (plus arrays for the figures)."""

    series: GyroSeries
    error: FloatArray
    dt: float
    lost_estimates: int
    allan: AllanFit | None
    startup: StartUp
    allan_note: str | None = None
    selection: AllanSelection | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary."""
        s = self.series
        e = self.error[np.isfinite(self.error)]
        a = self.allan
        unit = "rad/s" if s.physical else "dimensionless"
        tu = s.time_unit
        return {
            "gyro_id": s.gyro_id,
            "count": int(s.t.size),
            "compared": int(e.size),
            "truth_count": int(s.truth_t.size),
            "rate_unit": unit,
            "time_unit": tu,
            "t_first": float(s.t[0]),
            "t_last": float(s.t[-1]),
            "output_interval": self.dt,
            "rms_error": _num(np.sqrt(np.mean(e**2))) if e.size else None,
            "mean_error": _num(np.mean(e)) if e.size else None,
            "max_abs_error": _num(np.max(np.abs(e))) if e.size else None,
            "mean_std": _num(np.mean(s.omega_std)),
            "arw": _num(a.arw.value) if a else None,
            "arw_unit": (f"{unit}*sqrt({tu})" if a else None),
            "arw_method": a.arw.method if a else None,
            "arw_deg_sqrt_h": _num(a.arw.value * DEG_SQRT_H) if a and s.physical else None,
            "bias_instability": _num(a.bias_instability.value) if a else None,
            "bias_instability_unit": unit if a else None,
            "bias_instability_deg_h": (_num(a.bias_instability.value * DEG_H)
                                       if a and s.physical else None),
            "bias_instability_tau": _num(a.bias_instability.tau) if a else None,
            "bias_instability_at_largest_tau": (
                a.bias_instability.bound == "upper"
                and a.bias_instability.tau >= float(a.taus[a.edf >= MIN_EDF][-1])
                if a else None),
            "startup": self.startup.summary(),
            "allan": self._allan_summary(),
            "allan_note": self.allan_note,
            "warnings": dict(sorted(s.warnings.items())),
            "lost_estimates": self.lost_estimates,
            "bad_messages": s.bad_messages,
        }


    def _allan_summary(self) -> dict[str, Any] | None:
        sel = self.selection
        if sel is None:
            return None
        out = sel.summary()
        if sel.source == "error":  # the error over the analysed stretch: settled accuracy
            t = self.series.t
            e = self.error[(t >= sel.t_start) & (t <= sel.t_stop)]
            e = e[np.isfinite(e)]
            out.update(error_rms=_num(np.sqrt(np.mean(e**2))), error_mean=_num(np.mean(e)),
                       error_max_abs=_num(np.max(np.abs(e))))
        if self.allan is not None:
            out.update(noise_json(self.allan, self.series.physical))
        return out


def _num(x: Any) -> float | None:
    v = float(x)
    return v if math.isfinite(v) else None


def startup_time_constant(params: GyroParams, time_unit: str) -> float | None:
    """2/min(c1, c2) in the time unit ``"s"`` or ``"tau"``; None when it is not defined
    (a damping ≤ 0, or seconds without ω1)."""
    tc = params.startup_time_constant_tau
    if tc is None or time_unit == "tau":
        return tc
    w1 = params.omega1_rad_s
    return None if w1 is None else tc / w1


def startup_end(series: GyroSeries, params: GyroParams | None) -> StartUp:
    """The start-up of ``series`` by the device's own time, not by the recording's.

    With the simulator's truth recorded, its ``t`` is the time since the simulation
    started (t = 0 at the start): the start-up is t < ``STARTUP_TC`` time constants
    2/min(c1, c2) of the recorded device parameters, however late the recording began.
    Otherwise (no truth, or no usable parameters) the estimator says it: the start-up
    is the run of estimates carrying the ``settling`` warning at the beginning of the
    series, up to the first estimate without it.
    """
    unit = series.time_unit
    t = series.t
    tc = None if params is None else startup_time_constant(params, unit)
    why_not = ("" if series.truth_t.size and tc is not None else
               "no simulator truth recorded" if not series.truth_t.size else
               "simulator truth recorded but no device parameters to give its time "
               "constant" if params is None else
               "simulator truth recorded but the device parameters give no time constant")
    if not why_not:
        assert tc is not None
        until = STARTUP_TC * tc
        excluded = int(np.count_nonzero(t < until))
        return StartUp(STARTUP_DEVICE_TIME, until, excluded, (
            f"device time of the simulator truth (t = 0 at the simulation start): "
            f"t < {STARTUP_TC:g} time constants 2/min(c1, c2) = {until:.4g} {unit}; the "
            f"recorded estimates begin at t = {t[0]:.6g} {unit}: {excluded} of {t.size} "
            "excluded"))
    settling = np.isin(t, series.warning_t.get("settling", []))
    first_settled = int(np.argmin(settling)) if not settling.all() else t.size
    if first_settled == 0:
        return StartUp(STARTUP_SETTLING_FLAG, None, 0, (
            f"{why_not}: the estimator's settling flag; the first estimate does not "
            "carry it: none excluded"))
    until = float(t[first_settled]) if first_settled < t.size else math.inf
    return StartUp(STARTUP_SETTLING_FLAG, until, first_settled, (
        f"{why_not}: the estimator's settling flag; the first {first_settled} of {t.size} "
        "estimates carry it: excluded" + (f" (t < {until:.6g} {unit})"
                                          if first_settled < t.size else "")))


def _select(series: GyroSeries, err: FloatArray, start: StartUp,
            segment: tuple[float, float] | None) -> tuple[FloatArray, AllanSelection]:
    """The sequence the Allan analysis uses (see the module docstring)."""
    has_truth = bool(np.isfinite(err).any())
    y = err if has_truth else series.omega
    t = series.t
    ok = np.isfinite(y)
    if start.until is not None:
        ok &= t >= start.until
    if segment is not None:
        ok &= (t >= segment[0]) & (t <= segment[1])
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            raise ReportError(f"gyro {series.gyro_id}: --segment {segment[0]:g}:{segment[1]:g}"
                              f" holds no estimate after the start-up")
        sel = y[idx]
        seg = stationary_segment(sel)
        note = None if seg.stationary else (
            "the --segment given is not stationary (" + _why(seg, t[idx], series) + ")")
        return sel, AllanSelection("error" if has_truth else "estimate", float(t[idx[0]]),
                                   float(t[idx[-1]]), "user", seg.stationary, note)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        raise ReportError(f"gyro {series.gyro_id}: no estimate after the start-up "
                          f"({start.criterion})")
    seg = stationary_segment(y[idx])
    part = idx[seg.start:seg.stop]
    note = None
    if not seg.stationary:
        note = ("input not stationary (" + _why(seg, t[idx], series) + "); Allan analysis "
                f"on the longest stationary stretch t = {t[part[0]]:.6g} … {t[part[-1]]:.6g} "
                f"{series.time_unit}")
    return y[part], AllanSelection("error" if has_truth else "estimate",
                                   float(t[part[0]]), float(t[part[-1]]),
                                   "whole" if part.size == idx.size else "auto",
                                   seg.stationary, note)


def _why(seg: Any, t: FloatArray, series: GyroSeries) -> str:
    parts = []
    if seg.changes:
        at = ", ".join(f"{t[i]:.4g}" for i in seg.changes[:5])
        parts.append(f"{len(seg.changes)} change(s) at t ≈ {at} {series.time_unit}")
    if seg.trend_per_sample is not None:
        parts.append("a trend in the stretch analysed")
    return "; ".join(parts)


def analyse(series: GyroSeries, params: GyroParams | None = None,
            segment: tuple[float, float] | None = None) -> GyroReport:
    """Errors against the truth, lost estimates and the Allan analysis of one gyro."""
    err = series.omega - series.truth_at(series.t)
    d = np.diff(series.t)
    d = d[d > 0]
    dt = float(np.median(d)) if d.size else math.nan
    lost = 0
    if d.size:
        big = d[d > 1.5 * dt]
        lost = int(np.sum(np.round(big / dt) - 1))
    result: AllanFit | None = None
    note: str | None = None
    sel: AllanSelection | None = None
    start = startup_end(series, params)
    try:
        y, sel = _select(series, err, start, segment)
        note = sel.note
        result = allan_fit(y, dt)
        if lost:
            note = ((note + "; ") if note else "") + (
                f"{lost} lost estimates: the sequence was treated as uniform")
    except (AllanError, ReportError) as e:
        if segment is not None and isinstance(e, ReportError):
            raise
        note = str(e)
    return GyroReport(series=series, error=err, dt=dt, lost_estimates=lost, allan=result,
                      startup=start, allan_note=note, selection=sel)


def write_figures(rep: GyroReport, out: Path) -> list[Path]:
    """``estimate_vs_truth_<id>.png``, ``error_hist_<id>.png``, ``allan_<id>.png``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    s = rep.series
    gid = s.gyro_id
    tl = "t [s]" if s.time_unit == "s" else "τ"
    paths = []

    fig = Figure(figsize=(9, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.fill_between(s.t, s.omega - s.omega_std, s.omega + s.omega_std, color="C0",
                    alpha=0.3, lw=0, label="±std")
    ax.plot(s.t, s.omega, "C0", lw=1, label="estimate")
    if s.truth_t.size:
        tt = np.append(s.truth_t, s.truth_end) if s.truth_end is not None else s.truth_t
        tv = np.append(s.truth_omega, s.truth_omega[-1]) if s.truth_end is not None \
            else s.truth_omega
        ax.plot(tt, tv, "k--", lw=1, label="truth")
    ax.set_xlabel(tl)
    ax.set_ylabel(f"ωz [{s.rate_unit}]")
    if rep.selection is not None:
        ax.axvspan(rep.selection.t_start, rep.selection.t_stop, color="C2", alpha=0.08,
                   label="Allan segment")
    ax.set_title(f"gyro {gid}: estimate vs truth")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / f"estimate_vs_truth_{gid}.png"))

    fig = Figure(figsize=(7, 4.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    e = rep.error[np.isfinite(rep.error)]
    if e.size:
        ax.hist(e, bins=min(60, max(10, int(math.sqrt(e.size)))), color="C1")
        ax.axvline(float(np.mean(e)), color="k", ls="--", label=f"mean {np.mean(e):.3g}")
        ax.legend(loc="best")
    else:
        ax.text(0.5, 0.5, "no truth in the recording", ha="center", transform=ax.transAxes)
    ax.set_xlabel(f"estimate − truth [{s.rate_unit}]")
    ax.set_ylabel("count")
    ax.set_title(f"gyro {gid}: error histogram ({e.size} estimates)")
    paths.append(_save(fig, out / f"error_hist_{gid}.png"))

    fig = Figure(figsize=(7, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    a = rep.allan
    if a is not None:
        lab = "estimate − truth" if rep.selection and rep.selection.source == "error" \
            else "estimate"
        ax.loglog(a.taus, a.adev, "o-", ms=3, label=f"overlapping ADEV of {lab}")
        ax.loglog(a.taus, a.arw.value / np.sqrt(a.taus), "k--", lw=1,
                  label=f"N/√τ, N = {a.arw.value:.3g}" + (" (bound)" if a.arw.bound ==
                                                          "upper" else ""))
        ax.axhline(FLICKER_FACTOR * a.bias_instability.value, color="C3", ls=":",
                   label=f"0.664·B, B = {a.bias_instability.value:.3g}"
                   + (" (bound)" if a.bias_instability.bound == "upper" else ""))
        k = a.rate_random_walk
        ax.loglog(a.taus, k.value * np.sqrt(a.taus / 3.0), "C2-.", lw=1,
                  label=f"K√(τ/3), K = {k.value:.3g}" + (" (bound)" if k.bound == "upper"
                                                         else ""))
        ax.set_ylim(a.adev.min() / 3, a.adev.max() * 3)
        ax.legend(loc="best", fontsize=8)
    else:
        ax.text(0.5, 0.5, rep.allan_note or "no Allan deviation", ha="center",
                transform=ax.transAxes)
    ax.set_xlabel(f"averaging time [{s.time_unit}]")
    ax.set_ylabel(f"σ_A [{s.rate_unit}]")
    ax.set_title(f"gyro {gid}: Allan deviation")
    ax.grid(alpha=0.3, which="both")
    paths.append(_save(fig, out / f"allan_{gid}.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    with warnings.catch_warnings():
        # a figure whose labels leave no room (many warning lanes) keeps matplotlib's
        # default layout: not a problem for the user, so not printed on every run
        warnings.filterwarnings("ignore", "Tight layout not applied", UserWarning)
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def skip_start(series: GyroSeries, skip: float) -> GyroSeries:
    """``series`` without the estimates before ``t_first + skip`` (a start-up transient)."""
    if skip <= 0:
        return series
    keep = series.t >= series.t[0] + skip
    if not keep.any():
        raise ReportError(f"gyro {series.gyro_id}: --skip {skip:g} leaves no estimate "
                          f"(recorded span {series.t[-1] - series.t[0]:g} {series.time_unit})")
    kept = {k: [t for t in v if t >= series.t[0] + skip] for k, v in series.warning_t.items()}
    return GyroSeries(
        gyro_id=series.gyro_id, physical=series.physical, time_unit=series.time_unit,
        t=series.t[keep], omega=series.omega[keep], omega_std=series.omega_std[keep],
        warnings=Counter({k: len(v) for k, v in kept.items() if v}),
        warning_t={k: v for k, v in kept.items() if v}, truth_t=series.truth_t,
        truth_omega=series.truth_omega, truth_end=series.truth_end,
        bad_messages=series.bad_messages)


def write_report(path: str | Path, out: str | Path, *, gyros: Iterable[str] | None = None,
                 allow_truncated: bool = False, skip: float = 0.0,
                 segment: tuple[float, float] | None = None) -> dict[str, Any]:
    """Read ``path``, write the PNGs and ``summary.json`` into ``out``; return the summary.

    ``skip`` drops the estimates of the first ``skip`` time units of each gyro (from its
    first estimate) before any statistic: a start-up transient. ``segment`` (t0, t1)
    restricts the Allan analysis to that stretch.

    ``out`` and its missing parents are created first, before the recording is read (and
    removed again, while empty, when the report fails).

    Raises
    ------
    RecordingError, ReportError
        Bad file, no rate messages, a requested gyro without rate messages, or an ``out``
        that is not (or cannot be made) a writable directory.
    """
    created = make_out_dir(Path(out))  # before the work: a bad --out is one line
    try:
        return _write_report(path, Path(out), gyros=gyros, allow_truncated=allow_truncated,
                             skip=skip, segment=segment)
    except BaseException:
        remove_dirs(created)  # a failed report leaves no empty output directory behind
        raise


def make_out_dir(out: Path) -> list[Path]:
    """Create the output directory ``out`` and its missing parents; return those created
    (outermost first).

    Raises
    ------
    ReportError
        One line naming ``--out`` and the fault: a file where a directory is needed,
        a directory that cannot be created (read-only, no permission, ...).
    """
    missing: list[Path] = []
    for level in (out, *out.parents):
        if level.is_dir():
            break
        if level.exists() or level.is_symlink():
            what = "" if level == out else f" ({level} is not a directory)"
            raise ReportError(f"--out {out}: not a directory{what}")
        missing.append(level)
    created: list[Path] = []
    for level in reversed(missing):
        try:
            level.mkdir(mode=0o777)
        except FileExistsError:
            if not level.is_dir():
                remove_dirs(created)
                raise ReportError(f"--out {out}: {level} is not a directory") from None
        except OSError as err:
            remove_dirs(created)
            raise ReportError(f"--out {out}: cannot create the directory {level}: "
                              f"{err.strerror or err}") from None
        else:
            created.append(level)
    if not os.access(out, os.W_OK | os.X_OK):
        remove_dirs(created)
        raise ReportError(f"--out {out}: the directory is not writable")
    return created


def remove_dirs(dirs: list[Path]) -> None:
    """Remove the directories :func:`make_out_dir` created, innermost first, each only
    while it is empty."""
    for level in reversed(dirs):
        try:
            level.rmdir()
        except OSError:
            return


def _write_report(path: str | Path, target: Path, *, gyros: Iterable[str] | None,
                  allow_truncated: bool, skip: float,
                  segment: tuple[float, float] | None) -> dict[str, Any]:
    """:func:`write_report` into the existing directory ``target``."""
    series = load_series(path, allow_truncated=allow_truncated)
    wanted = list(gyros) if gyros else list(series)
    missing = [g for g in wanted if g not in series]
    if missing:
        hint = did_you_mean(missing[0], series, list_known=False)
        raise ReportError(f"{path}: no rate messages for gyro(s) {', '.join(missing)} "
                          f"(recorded: {', '.join(series)})" + (f"; {hint}" if hint else ""))
    per_gyro: dict[str, Any] = {}
    files: list[str] = []
    from gyro_ident.offline.mcap_signals import recorded_params

    params = recorded_params(path, allow_truncated=allow_truncated)
    for gid in wanted:
        rep = analyse(skip_start(series[gid], skip), params.get(gid), segment)
        per_gyro[gid] = rep.summary()
        files += [p.name for p in write_figures(rep, target)]
    summary: dict[str, Any] = {"recording": str(path), "skip": skip,
                               "segment": list(segment) if segment else None,
                               "gyros": per_gyro,
                               "files": files}
    (target / "summary.json").write_text(json.dumps(summary, indent=2) + "\n",
                                         encoding="utf-8")
    return summary


def table_units(physical: bool, time_unit: str) -> dict[str, str]:
    """Unit labels of :func:`format_summary`'s columns for one rate and time unit."""
    rate = "rad/s" if physical else "ωz"
    tu = "τ" if time_unit == "tau" else time_unit
    return {"rate": rate, "arw": "rad/√s" if physical and tu == "s" else f"{rate}·√{tu}",
            "arw_ds": "°/√h", "bias_ds": "°/h"}


def format_summary(summary: Mapping[str, Any]) -> str:
    """A short human-readable table of :func:`write_report`'s summary, each column header
    naming its unit (rates in the recording's unit; ARW also in °/√h and bias instability
    in °/h when ω1 is known; "≤" marks an upper bound; one table per rate and time unit),
    followed by each gyro's start-up rule and Allan note."""
    groups: dict[tuple[bool, str], list[tuple[str, Mapping[str, Any]]]] = {}
    for gid, s in summary["gyros"].items():
        key = (s["rate_unit"] == "rad/s", str(s["time_unit"]))
        groups.setdefault(key, []).append((gid, s))
    blocks = [_table(table_units(*key), rows) for key, rows in groups.items()]
    notes = []
    for gid, s in summary["gyros"].items():
        start = s.get("startup")
        if start:
            notes.append(f"{gid}: start-up ({start['rule']}): {start['criterion']}")
        if s.get("allan_note"):
            notes.append(f"{gid}: {s['allan_note']}")
    return "\n\n".join(blocks) + ("\n" + "\n".join(notes) if notes else "")


def _table(units: Mapping[str, str], rows: list[tuple[str, Mapping[str, Any]]]) -> str:
    """One block of :func:`format_summary`: two header lines (name, [unit]) and a row per
    gyro."""
    def num(v: Any, bound: bool = False) -> str:
        if not isinstance(v, float):
            return "-"
        return ("≤" if bound else "") + format(v, ".3g")

    names = ["gyro", "count", "rms err", "mean err", "ARW", "ARW", "bias inst", "bias inst",
             "lost", "warnings"]
    unit_row = ["", "[estimates]", f"[{units['rate']}]", f"[{units['rate']}]",
                f"[{units['arw']}]", f"[{units['arw_ds']}]", f"[{units['rate']}]",
                f"[{units['bias_ds']}]", "[estimates]", "[estimates per code]"]
    body = []
    for gid, s in rows:
        a = s.get("allan") or {}
        arw_b = (a.get("arw") or {}).get("bound") == "upper"
        bi_b = (a.get("bias_instability") or {}).get("bound") == "upper"
        warn = ", ".join(f"{k}×{v}" for k, v in s["warnings"].items()) or "-"
        body.append([gid, str(s["count"]), num(s["rms_error"]), num(s["mean_error"]),
                     num(s["arw"], arw_b), num(s.get("arw_deg_sqrt_h"), arw_b),
                     num(s["bias_instability"], bi_b),
                     num(s.get("bias_instability_deg_h"), bi_b),
                     str(s["lost_estimates"]), warn])
    table = [names, unit_row, *body]
    widths = [max(len(r[i]) for r in table) for i in range(len(names))]

    def line(cells: list[str]) -> str:
        first, *mid, last = cells
        return "  ".join([first.ljust(widths[0]),
                          *(c.rjust(w) for c, w in zip(mid, widths[1:-1], strict=True)),
                          last]).rstrip()

    return "\n".join(line(r) for r in table)
