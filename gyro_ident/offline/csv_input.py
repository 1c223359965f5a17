"""Drive/sense samples from a CSV written by a data logger, fitted to a regular time grid.

The file has the header ``tau,phi,theta`` (dimensionless time) or ``t,phi,theta``
(seconds) and one sample per row. Loggers do not print exact times: the time column may
be rounded (``%.10e`` or 7 significant digits), quantised to a clock tick (1 µs) or
jittered by a fraction of a sample. :func:`read_signal_csv` therefore does not demand
exactly equal steps; it fits the regular grid the samples were taken on:

1. the rows are read in one vectorised pass (numpy ``loadtxt``); CRLF line ends are
   accepted, blank lines skipped, and an unterminated last line that is not a complete
   row (a logger killed mid-write) is dropped and reported;
2. the time must increase; a step above 1.5 mean steps (the mean of the steps below
   1.75 median steps) is a *gap* (a missing stretch) and starts a new segment;
3. one sample interval Δt and one start time per segment are fitted by least squares
   (t ≈ t0_s + k·Δt, k the row index within segment s) — one clock, so one Δt;
4. the largest residual |t − grid| is reported in samples; above
   :data:`MAX_RESIDUAL_SAMPLES` the sampling is genuinely irregular and the file refused.

The estimator then runs on the fitted grid, segment by segment (each segment restarts
its window, as after a gap in a live stream).
"""

from __future__ import annotations

import io
import itertools
import logging
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gyro_ident.errors import UsageError

__all__ = ["MAX_RESIDUAL_SAMPLES", "GridSegment", "SignalTable", "fit_grid", "read_signal_csv"]

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Largest accepted departure of a time stamp from the fitted grid, in samples. Jitter of
#: ±10 % of a sample and 7-significant-digit rounding (≤ 0.24 samples at 48 kS/s, t < 100 s)
#: stay below it; samples at random instants do not.
MAX_RESIDUAL_SAMPLES = 0.35
#: A time step above this many median steps is a gap between segments.
GAP_STEPS = 1.5
_HEADERS = {("tau", "phi", "theta"): "tau", ("t", "phi", "theta"): "s"}


@dataclass(frozen=True)
class GridSegment:
    """Rows ``start`` … ``start + count − 1`` sampled at t0 + k·Δt without a gap."""

    start: int
    count: int
    t0: float


@dataclass(frozen=True)
class SignalTable:
    """The samples of a CSV and the grid they were fitted to.

    Attributes
    ----------
    time_unit : {"s", "tau"}
        Unit of the time column.
    dt : float
        Fitted sample interval (time unit); ``1/dt`` is the fitted rate.
    segments : list of GridSegment
        Gap-free stretches, in row order.
    max_residual_samples : float
        Largest |t − fitted grid| over all rows, in samples.
    phi, theta : ndarray
        Drive and sense samples of every row.
    dropped_partial_line : bool
        An unterminated, incomplete last line was dropped.
    """

    time_unit: str
    dt: float
    segments: list[GridSegment]
    max_residual_samples: float
    phi: FloatArray
    theta: FloatArray
    dropped_partial_line: bool = False

    @property
    def rows(self) -> int:
        """Number of sample rows."""
        return int(self.phi.size)

    def describe(self, path: Path) -> str:
        """One line: rows, fitted rate, largest residual, segments."""
        unit = "Hz" if self.time_unit == "s" else "per unit tau"
        text = (f"{path}: {self.rows} rows, fitted rate {1.0 / self.dt:.10g} {unit} "
                f"(dt {self.dt:.10g} {self.time_unit}), largest residual "
                f"{self.max_residual_samples:.3g} samples, {len(self.segments)} segment(s)")
        if len(self.segments) > 1:
            gaps = []
            for a, b in itertools.pairwise(self.segments):
                missing = (b.t0 - a.t0) / self.dt - a.count
                gaps.append(f"{missing:.0f} samples missing before row {b.start + 1}")
            text += " (" + "; ".join(gaps[:3]) + ("; ..." if len(gaps) > 3 else "") + ")"
        if self.dropped_partial_line:
            text += "; incomplete last line dropped"
        return text


def fit_grid(t: FloatArray, where: str = "time column") -> tuple[float, list[GridSegment], float]:
    """Fit one interval Δt and per-segment start times to the increasing times ``t``.

    Returns (Δt, segments, largest residual in samples).

    Raises
    ------
    UsageError
        Fewer than two times, a time that does not increase, or sampling that departs
        from the best regular grid by more than :data:`MAX_RESIDUAL_SAMPLES`.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.size < 2:
        raise UsageError(f"{where}: need at least two samples")
    d = np.diff(t)
    bad = np.flatnonzero(~(d > 0))
    if bad.size:
        k = int(bad[0])
        raise UsageError(f"{where}: time does not increase at data row {k + 2} "
                         f"({t[k]:.10g} then {t[k + 1]:.10g})")
    # mean step of the gap-free steps: rounded times make the median one print step off
    med = float(np.median(d))
    d0 = float(np.mean(d[d < 1.75 * med]))
    cut = np.flatnonzero(d > GAP_STEPS * d0) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [t.size]])
    # joint least squares: common slope, one intercept per segment
    seg_id = np.repeat(np.arange(starts.size), stops - starts)
    k = np.arange(t.size, dtype=np.float64) - starts[seg_id]
    counts = (stops - starts).astype(np.float64)
    k_mean = np.bincount(seg_id, k) / counts
    t_mean = np.bincount(seg_id, t) / counts
    kc = k - k_mean[seg_id]
    tc = t - t_mean[seg_id]
    sxx = float(np.dot(kc, kc))
    dt = float(np.dot(kc, tc) / sxx) if sxx > 0 else d0
    if not dt > 0:
        raise UsageError(f"{where}: no increasing regular grid fits the times")
    t0 = t_mean - dt * k_mean
    resid = (t - (t0[seg_id] + dt * k)) / dt
    worst = int(np.argmax(np.abs(resid)))
    max_res = float(abs(resid[worst]))
    if max_res > MAX_RESIDUAL_SAMPLES:
        raise UsageError(
            f"{where}: irregular sampling: the times depart from the best regular grid "
            f"(rate {1.0 / dt:.8g} per time unit, dt {dt:.8g}) by up to {max_res:.3g} samples "
            f"(data row {worst + 1}); at most {MAX_RESIDUAL_SAMPLES} samples is accepted")
    segments = [GridSegment(int(a), int(b - a), float(t0[i]))
                for i, (a, b) in enumerate(zip(starts, stops, strict=True))]
    return dt, segments, max_res


def _slow_scan(path: Path, text: str, header: list[str]) -> UsageError:
    """The first bad line of ``text`` as a UsageError (error path only: pure Python)."""
    for lineno, line in enumerate(text.split("\n")[1:], start=2):
        cells = line.rstrip("\r").split(",")
        if len(cells) == 1 and not cells[0].strip():
            continue
        if len(cells) != 3:
            return UsageError(f"{path}:{lineno}: expected 3 columns, got {len(cells)}")
        for col, cell in zip(header, cells, strict=True):
            try:
                v = float(cell)
            except ValueError:
                return UsageError(f"{path}:{lineno}: column {col!r}: not a number: "
                                  f"{cell.strip()!r}")
            if not math.isfinite(v):
                return UsageError(f"{path}:{lineno}: column {col!r}: not finite: {cell.strip()}")
    return UsageError(f"{path}: cannot be read as CSV of three numeric columns")


def read_signal_csv(path: Path) -> SignalTable:
    """Read ``path`` and fit its time grid.

    Raises
    ------
    UsageError
        Unreadable or empty file, wrong header, a bad cell (naming line and column),
        fewer than two rows, or irregular sampling (see :func:`fit_grid`).
    """
    try:
        data = path.read_bytes()
    except OSError as err:
        raise UsageError(f"cannot read {path}: {err.strerror}") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if not data.strip():
        raise UsageError(f"{path}: empty file, not a CSV (expected a header 'tau,phi,theta' "
                         "or 't,phi,theta' and sample rows)")
    if b"\x00" in data[:65536]:
        raise UsageError(f"{path}: binary data, not a CSV (expected a header 'tau,phi,theta' "
                         "or 't,phi,theta'; an MCAP recording starts with its magic bytes)")
    nl = data.find(b"\n")
    first = (data if nl < 0 else data[:nl]).decode("utf-8", "replace").strip()
    header = [h.strip() for h in first.split(",")]
    unit = _HEADERS.get(tuple(header))  # type: ignore[arg-type]
    if unit is None:
        shown = first if len(first) <= 60 else first[:57] + "..."
        raise UsageError(f"{path}:1: header must be 'tau,phi,theta' or 't,phi,theta', "
                         f"got {shown!r}")
    body = b"" if nl < 0 else data[nl + 1:]
    dropped = False
    if body and not body.endswith(b"\n"):
        cut = body.rfind(b"\n") + 1
        tail = body[cut:].decode("utf-8", "replace").strip().split(",")
        try:
            complete = len(tail) == 3 and all(math.isfinite(float(c)) for c in tail)
        except ValueError:
            complete = False
        if not complete:
            body = body[:cut]
            dropped = True
    if not body.strip():  # numpy's loadtxt would warn "input contained no data"
        raise UsageError(f"{path}: no sample rows after the header"
                         + (" (only an incomplete last line)" if dropped else "")
                         + "; need at least two")
    try:
        with warnings.catch_warnings():  # rows that are all comments: counted below
            warnings.filterwarnings("ignore", "loadtxt: input contained no data",
                                    UserWarning)
            arr = np.loadtxt(io.BytesIO(body), delimiter=",", dtype=np.float64, ndmin=2,
                             encoding="utf-8")
    except ValueError:
        raise _slow_scan(path, data.decode("utf-8", "replace"), header) from None
    if arr.shape[0] and arr.shape[1] != 3:
        raise _slow_scan(path, data.decode("utf-8", "replace"), header)
    if arr.shape[0] < 2:
        rows = arr.shape[0]
        raise UsageError(f"{path}: {rows} sample row{'' if rows == 1 else 's'}"
                         + (" (and an incomplete last line)" if dropped else "")
                         + "; need at least two")
    if not np.isfinite(arr).all():
        raise _slow_scan(path, data.decode("utf-8", "replace"), header)
    t = arr[:, 0]
    dt, segments, resid = fit_grid(t, where=str(path))
    if dropped:
        log.warning("%s: incomplete last line dropped (file not terminated)", path)
    return SignalTable(time_unit=unit, dt=dt, segments=segments, max_residual_samples=resid,
                        phi=np.ascontiguousarray(arr[:, 1]),
                        theta=np.ascontiguousarray(arr[:, 2]), dropped_partial_line=dropped)
