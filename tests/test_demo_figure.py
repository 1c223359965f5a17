"""The demo's figures (``demo.png``, ``device-errors.png``) drawn from synthetic traces.

No Zenoh and no simulator: the traces are built here from RateMessage/TruthMessage
objects whose truth, error, std and warnings the tests choose, so every expected value
(the error curve, the ±3 std band, the warning rows and their times) is the test's own
input, never the plotting code's output. The structure is read back through matplotlib's
objects (axes, labels, lines, collections), not from pixels.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.lines import Line2D

from gyro_ident.offline.device_demo import (
    NOMINAL_GYRO,
    PILOT_GYRO,
    DeviceErrorDemo,
    device_errors_figure,
    plot_device_errors,
)
from gyro_ident.offline.scenario import DemoScenario, Trace, demo_figure, plot_demo
from gyro_ident.protocol.messages import RateMessage, RateWarning, TruthMessage

SCALE = 0.6
#: ω1 = 2π·1000 rad/s / scale: the scenario's definition (module docstring), by hand.
W1 = 2 * math.pi * 1000.0 / SCALE
#: Truth levels Ωz = ωz ω1 (9) of the scenario's two phases, rad/s.
LEVELS = (0.0008 * W1, 0.0004 * W1)
STEP_S = 10.0 * SCALE
TRUTH_DT = 0.05  # one truth message per chunk
RATE_DT = 0.01  # one estimate per 10 ms
#: Warning windows chosen by the test: code -> (severity, start, end) in s.
WARN = {"sigma2_bias": ("warning", 3.0, 4.0), "transient": ("info", 5.9, 6.5),
        "sigma2_large": ("warning", 15.0, 99.0)}


def sigma2_true(t: float) -> float:
    return 4e-6 / SCALE * t


def truth_level(t: float) -> float:
    return LEVELS[0] if t < STEP_S else LEVELS[1]


def error_rad_s(t: float, amplitude: float) -> float:
    return amplitude * math.sin(2 * math.pi * t / 1.3)


def std_rad_s(t: float, typical: float) -> float:
    return typical * (1.0 + 0.3 * math.cos(t))


def make_trace(error_amplitude: float = 0.004, typical_std: float = 0.0025,
               warn: dict[str, tuple[str, float, float]] | None = None) -> Trace:
    """Truth on 50 ms chunks (Ωz steps at 6 s, σ2 ramps), estimates every 10 ms at
    truth + ``error_rad_s`` with std ``std_rad_s``; warnings on the ``warn`` windows."""
    warn = WARN if warn is None else warn
    duration = 32.0 * SCALE
    truths = [TruthMessage(gyro_id="g1", seq=k, t=k * TRUTH_DT, time_unit="s", dt=1e-4,
                           count=500, omega_z=truth_level(k * TRUTH_DT) / W1,
                           omega_z_mean=truth_level(k * TRUTH_DT) / W1,
                           omega_z_rad_s=truth_level(k * TRUTH_DT),
                           sigma2=sigma2_true(k * TRUTH_DT),
                           sigma2_mean=sigma2_true(k * TRUTH_DT))
              for k in range(round(duration / TRUTH_DT))]
    rates = []
    for i in range(round(duration / RATE_DT)):
        t = i * RATE_DT + 0.005  # never on a truth chunk's start
        est = truth_level(t) + error_rad_s(t, error_amplitude)
        warnings = [RateWarning(code=code, severity=sev, message=code)  # type: ignore[arg-type]
                    for code, (sev, a, b) in sorted(warn.items()) if a <= t < b]
        rates.append(RateMessage(gyro_id="g1", seq=i, t=t, omega_z=est / W1,
                                 omega_z_rad_s=est,
                                 omega_z_std=std_rad_s(t, typical_std) / W1,
                                 a1=0.01, a2=1e-4, psi1=0.0, psi2=0.0,
                                 sigma2_est=sigma2_true(t), method="dynamic",
                                 warnings=warnings))
    return Trace(rates=rates, truths=truths)


def panels(fig: Figure) -> dict[str, Axes]:
    return {ax.get_label(): ax for ax in fig.axes}


def line(ax: Axes, label: str) -> Line2D:
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(found) == 1, [ln.get_label() for ln in ax.get_lines()]
    return found[0]


def band(ax: Axes) -> PolyCollection:
    found = [c for c in ax.collections if c.get_label() == "±3 std (published)"]
    assert len(found) == 1, [c.get_label() for c in ax.collections]
    assert isinstance(found[0], PolyCollection)
    return found[0]


def band_edges(ax: Axes, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The band's upper and lower edge at times ``t`` (from its polygon's vertices)."""
    v = np.concatenate([p.vertices for p in band(ax).get_paths()])
    up, lo = v[v[:, 1] > 0], v[v[:, 1] < 0]
    up, lo = up[np.argsort(up[:, 0])], lo[np.argsort(lo[:, 0])]
    return np.interp(t, up[:, 0], up[:, 1]), np.interp(t, lo[:, 0], lo[:, 1])


def axes_fraction(ax: Axes, y: float) -> float:
    """Height of [0, y] (data) as a fraction of the panel's height, on its y scale."""
    to_axes = ax.transAxes.inverted()
    (_, y0), (_, y1) = to_axes.transform(ax.transData.transform([(0.0, 0.0), (0.0, y)]))
    return float(abs(y1 - y0))


def bar_spans(ax: Axes) -> list[tuple[float, list[tuple[float, float]]]]:
    """Per broken_barh collection of the lane: its row centre and the bars' x spans."""
    rows = []
    for coll in ax.collections:
        spans, centres = [], []
        for p in coll.get_paths():
            v = p.vertices
            spans.append((float(v[:, 0].min()), float(v[:, 0].max())))
            centres.append(float((v[:, 1].min() + v[:, 1].max()) / 2))
        rows.append((float(np.mean(centres)), spans))
    return rows


def covered(spans: list[tuple[float, float]]) -> Callable[[float], bool]:
    return lambda t: any(a <= t <= b for a, b in spans)


@pytest.fixture(scope="module")
def sc() -> DemoScenario:
    return DemoScenario.model_validate({"scale": SCALE})


@pytest.fixture(scope="module")
def trace() -> Trace:
    return make_trace()


@pytest.fixture(scope="module")
def fig(sc: DemoScenario, trace: Trace) -> Figure:
    return demo_figure(sc, trace)


def test_demo_figure_panels_units_and_common_time_axis(fig: Figure) -> None:
    p = panels(fig)
    assert list(p) == ["rate", "error", "warnings", "sigma2"]
    assert p["rate"].get_ylabel() == "Ωz [rad/s]"
    assert p["error"].get_ylabel() == "Ωz error [rad/s]"  # the same unit as the rate
    assert p["sigma2"].get_ylabel() == "σ2 [dimensionless]"
    assert p["sigma2"].get_xlabel() == "t [s]"
    for name in ("error", "warnings", "sigma2"):
        assert p["rate"].get_shared_x_axes().joined(p["rate"], p[name]), name
    assert p["rate"].get_ylim()[0] == 0.0


def test_rate_panel_is_estimate_vs_truth_only(fig: Figure, trace: Trace) -> None:
    """No warning is drawn on the rate axis: its data lines are the truth and the
    estimate, and its scale ends near the larger truth, not above it for warning strips."""
    ax = panels(fig)["rate"]
    named = sorted(ln.get_label() for ln in ax.get_lines()
                   if not str(ln.get_label()).startswith("_"))
    assert named == ["estimate", "truth"]
    assert not [c for c in ax.collections if "warn" in str(c.get_label())]
    assert ax.get_ylim()[1] <= 1.3 * LEVELS[0]
    est = line(ax, "estimate")
    assert np.allclose(est.get_ydata(), [m.omega_z_rad_s for m in trace.rates], rtol=1e-12)
    texts = {t.get_text() for t in ax.texts}
    assert texts == {"constant", "step", "drift"}


def test_error_panel_is_estimate_minus_truth_with_3_std_band(fig: Figure,
                                                            trace: Trace) -> None:
    ax = panels(fig)["error"]
    t = np.array([m.t for m in trace.rates])
    err = line(ax, "estimate − truth")
    assert np.allclose(err.get_xdata(), t, rtol=0, atol=1e-12)
    expected = np.array([error_rad_s(x, 0.004) for x in t])
    assert np.allclose(err.get_ydata(), expected, rtol=0, atol=1e-9)
    three_std = np.array([3.0 * std_rad_s(x, 0.0025) for x in t])
    upper, lower = band_edges(ax, t)
    assert np.allclose(upper, three_std, rtol=1e-9, atol=0)
    assert np.allclose(lower, -three_std, rtol=1e-9, atol=0)
    # visible: the typical band fills at least a tenth of the panel's height each side,
    # and (almost) every error is on the scale
    assert axes_fraction(ax, float(np.median(three_std))) >= 0.1
    lo, hi = ax.get_ylim()
    assert np.mean((expected >= lo) & (expected <= hi)) >= 0.95


def test_band_far_narrower_than_the_error_still_shows(sc: DemoScenario) -> None:
    """A noise-free run: std 1e-6 rad/s, error 3e-3 rad/s (a σ2 bias): linear, the band
    would be 1/1000 of the scale; it must still fill a visible part of the panel while
    the error stays on the scale."""
    fig = demo_figure(sc, make_trace(error_amplitude=3e-3, typical_std=1e-6))
    ax = panels(fig)["error"]
    t = np.array([0.5, 7.0, 14.0])
    upper, _ = band_edges(ax, t)
    assert np.allclose(upper, [3.0 * std_rad_s(x, 1e-6) for x in t], rtol=1e-9)
    assert axes_fraction(ax, 3e-6) >= 0.05
    assert ax.get_ylim()[1] >= 3e-3


def test_warnings_have_their_own_lane_one_labelled_row_per_code(fig: Figure,
                                                               trace: Trace) -> None:
    ax = panels(fig)["warnings"]
    assert "rad/s" not in ax.get_ylabel()
    codes = sorted(WARN)
    counts = {c: sum(any(w.code == c for w in m.warnings) for m in trace.rates)
              for c in codes}
    assert all(n > 0 for n in counts.values())
    labels = [tl.get_text() for tl in ax.get_yticklabels()]
    assert labels == [f"{c} ×{counts[c]}" for c in codes]
    rows = bar_spans(ax)
    assert len(rows) == len(codes)
    ticks = list(ax.get_yticks())
    for code, (centre, spans) in zip(codes, rows, strict=True):
        assert centre == pytest.approx(ticks[labels.index(f"{code} ×{counts[code]}")])
        on = covered(spans)
        _, a, b = WARN[code]
        for m in trace.rates:
            inside = a <= m.t < b
            near_edge = min(abs(m.t - a), abs(m.t - b)) < RATE_DT
            if not near_edge:
                assert on(m.t) == inside, (code, m.t)
    colours = {code: tuple(coll.get_facecolor()[0])
               for code, coll in zip(codes, ax.collections, strict=True)}
    assert colours["transient"] != colours["sigma2_large"]  # info vs warning
    assert colours["sigma2_bias"] == colours["sigma2_large"]  # both severity warning


def test_no_warnings_lane_says_so(sc: DemoScenario) -> None:
    ax = panels(demo_figure(sc, make_trace(warn={})))["warnings"]
    assert not ax.collections and not ax.get_yticklabels()
    assert "no warnings" in {t.get_text() for t in ax.texts}


def test_sigma2_panel_against_the_tolerance(fig: Figure, trace: Trace,
                                            sc: DemoScenario) -> None:
    ax = panels(fig)["sigma2"]
    true = line(ax, "σ2 true")
    assert np.allclose(true.get_ydata(), [sigma2_true(m.t) for m in trace.truths])
    est = line(ax, "σ2 estimated")
    assert np.allclose(est.get_ydata(), [sigma2_true(m.t) for m in trace.rates])
    tol = line(ax, "tolerance (sigma2_large)")
    assert np.allclose(tol.get_ydata(), sc.sigma2_tol)
    assert ax.get_ylim()[1] > sc.sigma2_tol


def test_plot_demo_writes_the_figure(sc: DemoScenario, trace: Trace, tmp_path: Path) -> None:
    png = plot_demo(sc, trace, tmp_path / "d" / "demo.png")
    img = imread(png)
    assert img.shape[0] > 900 and img.shape[1] == 1100  # 10 in wide at 110 dpi
    assert float(img[..., :3].std()) > 0.05


# ----------------------------------------------------------------- device errors

def device_traces(sc: DemoScenario, dd: DeviceErrorDemo) -> tuple[dict[str, Trace], float]:
    """g2 (pilot): error 0.2 % of the rate, std 0.4 %; g3 (nominal): error 200 %, std
    190 %, ``quadrature_ambiguous`` on every estimate; Q true rises from 1000 to 1200."""
    rate = dd.omega_z * W1  # Ωz = ωz ω1 (9), by hand
    duration = sc.duration_s
    spec = {PILOT_GYRO: (0.002, 0.004, []), NOMINAL_GYRO: (2.0, 1.9, ["quadrature_ambiguous"])}
    traces = {}
    for gid, (rel_err, rel_std, codes) in spec.items():
        truths = [TruthMessage(gyro_id=gid, seq=k, t=k * 0.1, time_unit="s", dt=1e-4,
                               count=1000, omega_z=dd.omega_z, omega_z_mean=dd.omega_z,
                               omega_z_rad_s=rate, sigma2=0.0, sigma2_mean=0.0,
                               q_factor=1000.0 + 200.0 * k * 0.1 / duration)
                  for k in range(int(duration / 0.1))]
        rates = []
        for i in range(int(duration / 0.02)):
            t = i * 0.02 + 0.01
            wobble = rel_err * (1.0 + 0.5 * math.sin(t))
            rates.append(RateMessage(
                gyro_id=gid, seq=i, t=t, omega_z=rate * (1 + wobble) / W1,
                omega_z_rad_s=rate * (1 + wobble), omega_z_std=rel_std * rate / W1,
                a1=0.01, a2=1e-5, psi1=0.0, psi2=0.0, method="dynamic",
                q_factor=1000.0, warnings=[RateWarning(code=c, severity="warning",
                                                       message=c) for c in codes]))
        traces[gid] = Trace(rates=rates, truths=truths)
    return traces, rate


def test_device_errors_figure_one_error_panel_per_gyro(sc: DemoScenario,
                                                      tmp_path: Path) -> None:
    """Each gyro's error on its own scale (the pilot's 0.2 % is not flattened by the
    nominal gyro's 200 %), with ±3 std in the same unit (% of the rate); warnings in a
    lane, one row per gyro and code; Q dimensionless."""
    dd = DeviceErrorDemo()
    traces, _ = device_traces(sc, dd)
    fig = device_errors_figure(sc, dd, traces)
    p = panels(fig)
    assert list(p) == [f"error {PILOT_GYRO}", f"error {NOMINAL_GYRO}", "warnings", "q"]
    for gid, rel_err, rel_std in ((PILOT_GYRO, 0.002, 0.004), (NOMINAL_GYRO, 2.0, 1.9)):
        ax = p[f"error {gid}"]
        assert ax.get_ylabel() == "Ωz error [% of the rate]"
        t = np.array([m.t for m in traces[gid].rates])
        err = line(ax, "estimate − truth")
        assert np.allclose(err.get_ydata(), 100 * rel_err * (1 + 0.5 * np.sin(t)),
                           rtol=1e-9)
        upper, lower = band_edges(ax, t)
        assert np.allclose(upper, 300.0 * rel_std, rtol=1e-9)
        assert np.allclose(lower, -300.0 * rel_std, rtol=1e-9)
        assert axes_fraction(ax, 300.0 * rel_std) >= 0.1
        assert axes_fraction(ax, 100 * rel_err) >= 0.02  # the error itself shows
    warn = p["warnings"]
    labels = [tl.get_text() for tl in warn.get_yticklabels()]
    n = len(traces[NOMINAL_GYRO].rates)
    assert labels == [f"{NOMINAL_GYRO}: quadrature_ambiguous ×{n}"]
    assert p["q"].get_ylabel() == "Q [dimensionless]"
    q_true = line(p["q"], "Q true")
    assert q_true.get_ydata()[-1] > 1190.0
    assert to_rgba(line(p["q"], f"{PILOT_GYRO}: Q from the pilot").get_color()) != \
        to_rgba(line(p["q"], f"{NOMINAL_GYRO}: Q assumed from the parameters").get_color())
    png = plot_device_errors(sc, dd, traces, tmp_path / "device-errors.png")
    assert imread(png).shape[1] == 1100
