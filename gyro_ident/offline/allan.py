"""Overlapping Allan deviation of a rate sequence and the IEEE 952 noise coefficients.

One module for every Allan analysis of the project (``gyro-ident report`` and
``gyro-ident characterize``): :func:`allan_fit` computes the overlapping Allan deviation
(allantools ``oadev``, frequency data) and reads off angle random walk, bias instability
and rate random walk, each on the slope that belongs to it, each with a confidence
interval; :func:`noise_json` expresses them in rad/s and in datasheet units.

Symbols
-------
==========  ==================================================================
Δt          sample interval of the rate sequence (s, or τ-unit)
τ           averaging time (cluster length m·Δt)
σ_A(τ)      overlapping Allan deviation
N           angle random walk: σ_A = N/√τ on the −1/2 slope (IEEE 952, white rate)
B           bias instability: the flicker floor σ_A = B·√(2 ln 2/π) ≈ 0.664 B (flat)
K           rate random walk: σ_A = K·√(τ/3) on the +1/2 slope
edf         equivalent degrees of freedom of σ_A(τ) (Greenhall's algorithm)
==========  ==================================================================

Regions. The local log–log slope s(τ) = d ln σ_A / d ln τ is taken between τ/2 and 2τ
(interpolated on the τ grid of cluster sizes m = 1 … n/4, log-spaced). Only *reliable*
points (edf ≥ 8, i.e. ±1σ within about ±25 %) are fitted; the others are shown. N is
fitted on the *white region*: the τ at or below the curve's minimum whose slope is
within ±0.1 of −1/2; ln N = mean over the region of (ln σ_A + ½ ln τ), weighted by each
point's edf. K is fitted the same way on the τ *above* the minimum with slope within
±0.1 of +1/2 and m ≥ 8 (ln K = ln σ_A − ½ ln τ + ½ ln 3). B is the minimum of σ_A
divided by 0.664.

Bounds. When a region is missing the coefficient is not resolved by the data and the
value given is an upper bound read at one end of the curve (``bound = "upper"``): N from
the shortest τ (σ_A(τ_min)·√τ_min, e.g. a filtered output whose white region lies below
the shortest τ computed), K from the longest τ, and B whenever the minimum is not inside
the reliable τ range: at the longest τ (the curve still falls: white noise only, the
floor lies beyond the run) or at the shortest τ (the curve rises from the start: a walk
or drift, the floor lies below the shortest τ computed). Both ends bound B from above:
independent noises add in variance, σ_A²(τ) = N²/τ + (0.664 B)² + K²τ/3 + …, so every
point of the curve is at least 0.664 B and no Allan curve gives B a lower bound. An
upper bound is never presented as a measurement: its interval is [0, value].

Confidence intervals (68.3 %, i.e. ±1σ). σ_A(τ) has a chi-square distribution with edf
degrees of freedom (Greenhall's edf for the noise type of the region: white FM α = 0
for N, flicker FM α = −1 for B, random-walk FM α = −2 for K; d = 2, overlapping). The
interval of a coefficient is that of its best-determined point (largest edf) in its
region: the overlapping estimates of neighbouring τ are strongly correlated, so the fit
over the region is not credited with more information than that point carries.

Units. Rates in rad/s (time in s) convert to datasheet units by :data:`DEG_H`
(rad/s → °/h), N by :data:`DEG_SQRT_H` (rad/√s → °/√h) and K by :data:`DEG_H_SQRT_H`
(rad/s/√s → °/h/√h). Dimensionless sequences (time in τ) are reported without them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gyro_ident.errors import GyroIdentError

__all__ = [
    "DEG_H",
    "DEG_H_SQRT_H",
    "DEG_SQRT_H",
    "FLICKER_FACTOR",
    "NO_NOISE",
    "AllanError",
    "AllanFit",
    "Coefficient",
    "allan_fit",
    "no_noise_json",
    "noise_json",
]

FloatArray = NDArray[np.float64]

#: IEEE 952: the flicker floor of the Allan deviation is √(2 ln 2/π) B ≈ 0.664 B.
FLICKER_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
#: Local log–log slopes within this distance of ∓1/2 belong to the white / random-walk region.
SLOPE_TOL = 0.1
_HALF_BASE = math.log(2.0)
#: Points with fewer equivalent degrees of freedom (±1σ ≈ ±25 %) are shown, not fitted.
MIN_EDF = 8.0
#: Shortest cluster size fitted for K (discretisation bias of σ_A below 0.4 %).
MIN_WALK_M = 8
#: rad/s → °/h.
DEG_H = 180.0 / math.pi * 3600.0
#: rad/√s (rad/s·√s) → °/√h.
DEG_SQRT_H = 180.0 / math.pi * 60.0
#: rad/s/√s → °/h/√h.
DEG_H_SQRT_H = 180.0 / math.pi * 3600.0 * 60.0
#: Confidence level of the intervals (±1σ of a normal).
CONFIDENCE = 0.6826894921370859


class AllanError(GyroIdentError, ValueError):
    """The sequence cannot be analysed (too short, constant, bad interval)."""


@dataclass(frozen=True)
class Coefficient:
    """One noise coefficient read off the Allan deviation.

    Attributes
    ----------
    value : float
        N, B or K in the sequence's rate unit (per √time for N, per √time·... see module).
    low, high : float
        68.3 % confidence interval; ``[0, value]`` for an upper bound.
    tau : float
        Averaging time of the point that carries it (best-determined point of the region).
    bound : {"measured", "upper"}
        Whether the data resolve the coefficient or only bound it.
    method : str
        How it was read (region fit, floor, end of the curve).
    """

    value: float
    low: float
    high: float
    tau: float
    bound: Literal["measured", "upper"]
    method: str


@dataclass(frozen=True)
class AllanFit:
    """Overlapping Allan deviation and the three coefficients."""

    taus: FloatArray
    adev: FloatArray
    n_terms: FloatArray
    slopes: FloatArray
    edf: FloatArray
    arw: Coefficient
    bias_instability: Coefficient
    rate_random_walk: Coefficient
    dt: float
    n_samples: int


def _slopes(lt: FloatArray, la: FloatArray) -> FloatArray:
    """Local slope d ln σ_A / d ln τ over a factor-4 baseline (τ/2 … 2τ, clipped to the
    curve): point-to-point slopes of overlapping estimates are too noisy to tell regions."""
    lo = np.clip(lt - _HALF_BASE, lt[0], lt[-1])
    hi = np.clip(lt + _HALF_BASE, lt[0], lt[-1])
    return np.asarray((np.interp(hi, lt, la) - np.interp(lo, lt, la)) / (hi - lo), float)


def _edf(alpha: int, m: int, n: int) -> float:
    """Greenhall's edf of the overlapping ADEV at cluster size ``m`` of ``n`` samples."""
    import allantools

    return float(allantools.edf_greenhall(alpha=alpha, d=2, m=m, N=n, overlapping=True))


def _tau_grid(n: int, points: int = 60) -> FloatArray:
    """Cluster sizes m from 1 to n/4, log-spaced (integers, unique)."""
    top = max(n // 4, 1)
    return np.unique(np.round(np.logspace(0, math.log10(top), points)).astype(float))


def _oadev(x: FloatArray, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """τ, σ_A and the number of terms of the overlapping ADEV of ``x`` on the cluster
    grid of :func:`_tau_grid`, at the points whose σ_A is finite and positive only.

    Raises
    ------
    AllanError
        Fewer than 3 such points (a (nearly) constant sequence).
    """
    import allantools

    m = _tau_grid(int(x.size))
    taus, adev, _err, ns = allantools.oadev(x, rate=1.0 / dt, data_type="freq", taus=m * dt)
    taus = np.asarray(taus, dtype=float)
    adev = np.asarray(adev, dtype=float)
    ns = np.asarray(ns, dtype=float)
    keep = np.isfinite(adev) & (adev > 0)
    taus, adev, ns = taus[keep], adev[keep], ns[keep]
    if taus.size < 3:
        raise AllanError("Allan deviation: the rate sequence is (nearly) constant")
    return taus, adev, ns


@dataclass(frozen=True)
class _Curve:
    """The Allan curve the coefficients are read from: τ, σ_A, their logarithms, the edf
    of every point, the sample interval and the number of samples."""

    taus: FloatArray
    adev: FloatArray
    lt: FloatArray
    la: FloatArray
    edfs: FloatArray
    dt: float
    n: int

    def interval(self, value: float, alpha: int, i: int) -> tuple[float, float]:
        """68.3 % interval of ``value`` carried by point ``i``, Greenhall's edf for the
        noise type ``alpha`` there."""
        import allantools

        e = _edf(alpha, round(float(self.taus[i]) / self.dt), self.n)
        lo, hi = allantools.confidence_interval(1.0, e, ci=CONFIDENCE)
        return value * float(lo), value * float(hi)


def _arw(c: _Curve, white: NDArray[np.bool_]) -> Coefficient:
    """N: fit of the ``white`` region (τ ≤ τ at the minimum), else an upper bound from
    the shortest τ."""
    if white.any():
        value = float(np.exp(np.average(c.la[white] + 0.5 * c.lt[white],
                                        weights=c.edfs[white])))
        best = int(np.flatnonzero(white)[0])  # shortest τ: most terms, most edf
        lo, hi = c.interval(value, 0, best)
        return Coefficient(value, lo, hi, float(c.taus[best]), "measured",
                           "fit of the -1/2 slope region")
    value = float(c.adev[0] * math.sqrt(c.taus[0]))
    return Coefficient(value, 0.0, value, float(c.taus[0]), "upper",
                       "no -1/2 slope region: sigma_A(tau_min)*sqrt(tau_min)")


def _bias_instability(c: _Curve, i_min: int, first: int, last: int) -> Coefficient:
    """B: the floor σ_A at ``i_min`` / 0.664, a measurement only when ``i_min`` lies inside
    the reliable points ``first`` … ``last``, else an upper bound."""
    b = float(c.adev[i_min]) / FLICKER_FACTOR
    if i_min == last:
        return Coefficient(b, 0.0, b, float(c.taus[i_min]), "upper",
                           "no floor reached: sigma_A still falls at the longest tau")
    if i_min == first:
        return Coefficient(b, 0.0, b, float(c.taus[i_min]), "upper",
                           "no floor reached: sigma_A rises from the shortest tau")
    lo, hi = c.interval(b, -1, i_min)
    return Coefficient(b, lo, hi, float(c.taus[i_min]), "measured",
                       "minimum of sigma_A / 0.664")


def _rate_random_walk(c: _Curve, walk: NDArray[np.bool_], last: int) -> Coefficient:
    """K: fit of the ``walk`` region (above the minimum), else an upper bound from the
    longest reliable τ (point ``last``)."""
    if walk.any():
        value = float(np.exp(np.average(c.la[walk] - 0.5 * c.lt[walk] + 0.5 * math.log(3.0),
                                        weights=c.edfs[walk])))
        best = int(np.flatnonzero(walk)[0])
        lo, hi = c.interval(value, -2, best)
        return Coefficient(value, lo, hi, float(c.taus[best]), "measured",
                           "fit of the +1/2 slope region")
    value = float(c.adev[last] * math.sqrt(3.0 / c.taus[last]))
    return Coefficient(value, 0.0, value, float(c.taus[last]), "upper",
                       "no +1/2 slope region: sigma_A(tau_max)*sqrt(3/tau_max)")


def allan_fit(rate: FloatArray, dt: float) -> AllanFit:
    """Overlapping ADEV of ``rate`` (sampled every ``dt``) and N, B, K with intervals.

    Parameters
    ----------
    rate : ndarray
        Uniformly spaced rate samples (rad/s, or dimensionless).
    dt : float
        Sample interval (s, or τ-unit).

    Raises
    ------
    AllanError
        Fewer than 16 samples, a non-finite sample, ``dt`` not positive, or a constant
        sequence.
    """
    x = np.asarray(rate, dtype=float)
    n = int(x.size)
    if n < 16 or not (math.isfinite(dt) and dt > 0):
        raise AllanError(f"Allan deviation needs at least 16 samples at a positive interval "
                         f"(got {n} samples at dt = {dt:g})")
    if not np.isfinite(x).all():
        raise AllanError("Allan deviation: the rate sequence contains NaN or Inf")
    taus, adev, ns = _oadev(x, dt)
    lt, la = np.log(taus), np.log(adev)
    slopes = _slopes(lt, la)
    # Greenhall edf of every point, for the noise type its local slope indicates
    alphas = np.clip(np.rint(-2.0 * slopes - 1.0), -2, 0).astype(int)
    edfs = np.array([_edf(int(a), round(float(t) / dt), n) for a, t in zip(alphas, taus,
                                                                       strict=True)])
    reliable = edfs >= MIN_EDF
    if not reliable.any():
        raise AllanError(f"Allan deviation: {n} samples are too few for any reliable point")
    i_min = int(np.argmin(np.where(reliable, adev, np.inf)))
    idx = np.arange(taus.size)
    white = (np.abs(slopes + 0.5) <= SLOPE_TOL) & (idx <= i_min) & reliable
    # the random-walk formula holds for τ ≫ Δt (at m = 1 the discrete σ_A is 22 % above it)
    walk = ((np.abs(slopes - 0.5) <= SLOPE_TOL) & (idx > i_min) & reliable
            & (taus >= MIN_WALK_M * dt * (1 - 1e-9)))
    first, last = int(idx[reliable][0]), int(idx[reliable][-1])
    c = _Curve(taus, adev, lt, la, edfs, dt, n)
    return AllanFit(taus=taus, adev=adev, n_terms=ns, slopes=slopes, edf=edfs,
                    arw=_arw(c, white), bias_instability=_bias_instability(c, i_min, first, last),
                    rate_random_walk=_rate_random_walk(c, walk, last), dt=float(dt),
                    n_samples=n)


def _coef_json(c: Coefficient, unit: str, scale: float | None, ds_unit: str) -> dict[str, Any]:
    out: dict[str, Any] = {"value": c.value, "ci68": [c.low, c.high], "unit": unit,
                           "tau": c.tau, "bound": c.bound, "method": c.method}
    if scale is not None:
        out["datasheet"] = {"value": c.value * scale, "ci68": [c.low * scale, c.high * scale],
                            "unit": ds_unit}
    return out


#: (key, unit, datasheet scale, datasheet unit) of the three coefficients, rad/s and s.
_PHYSICAL = (("arw", "rad/sqrt(s)", DEG_SQRT_H, "deg/sqrt(h)"),
             ("bias_instability", "rad/s", DEG_H, "deg/h"),
             ("rate_random_walk", "rad/s/sqrt(s)", DEG_H_SQRT_H, "deg/h/sqrt(h)"))
#: The same, dimensionless (ωz, time in τ).
_DIMENSIONLESS = (("arw", "omega_z*sqrt(tau)"), ("bias_instability", "omega_z"),
                  ("rate_random_walk", "omega_z/sqrt(tau)"))


def noise_json(fit: AllanFit, physical: bool) -> dict[str, Any]:
    """JSON-ready coefficients; in rad/s and °/h, °/√h, °/h/√h when ``physical``."""
    coefs = {"arw": fit.arw, "bias_instability": fit.bias_instability,
             "rate_random_walk": fit.rate_random_walk}
    out: dict[str, Any]
    if physical:
        out = {k: _coef_json(coefs[k], u, s, du) for k, u, s, du in _PHYSICAL}
    else:
        out = {k: _coef_json(coefs[k], u, None, "") for k, u in _DIMENSIONLESS}
    out.update(samples=fit.n_samples, dt=fit.dt, time_unit="s" if physical else "tau")
    return out


#: ``bound`` of every coefficient of :func:`no_noise_json`.
NO_NOISE = "no_noise"


def no_noise_json(physical: bool, samples: int, dt: float, adev_max: float) -> dict[str, Any]:
    """:func:`noise_json` of a sequence that carries no noise (a noise-free simulation).

    Its Allan deviation is deterministic residue and float64 round-off, not noise: no
    coefficient is given (value None, ``bound`` :data:`NO_NOISE`); ``adev_max`` (the
    rate unit) states the largest σ_A of the residue (0 for a constant sequence).
    """
    def coef(unit: str, ds_unit: str | None) -> dict[str, Any]:
        out: dict[str, Any] = {"value": None, "ci68": None, "unit": unit, "tau": None,
                               "bound": NO_NOISE, "method": "no noise in this run"}
        if ds_unit is not None:
            out["datasheet"] = {"value": None, "ci68": None, "unit": ds_unit}
        return out

    out: dict[str, Any]
    if physical:
        out = {k: coef(u, du) for k, u, _, du in _PHYSICAL}
    else:
        out = {k: coef(u, None) for k, u in _DIMENSIONLESS}
    out.update(samples=samples, dt=dt, time_unit="s" if physical else "tau",
               adev_max=adev_max)
    return out
