"""Streaming synchronous (lock-in) demodulation of drive φ and sense ϑ against cos(pτ).

Symbols
-------
==========  ================================================================
τ           dimensionless time ω1 t (9); sample n of a segment: τn = τs + n Δτ
Δτ          sampling step in τ (``dtau``); Δτ = ω1 dt for time in seconds
p           drive frequency 1 + σ1 (26); reference cos(pτ), sin(pτ)
a1, Ψ1      gimbal amplitude and lag: φ ≈ a1 cos(pτ − Ψ1) (59)
a2, Ψ2      plate amplitude and lag: ϑ ≈ a2 cos(pτ − Ψ2) (59)
N           averaging window in drive periods (``window_periods``)
M           samples per block, M = round(2πN/(pΔτ)) (``block_len``)
==========  ================================================================

Filter
------
Each coordinate x is mixed with the local reference cn = cos(pΔτ n), sn = sin(pΔτ n),
n = 0..M−1 inside a block of M consecutive samples, and summed (a boxcar of length M: a
sinc low-pass whose zeros fall on 2p, 3p, ... when the block spans an integer number of
drive periods). The 2×2 Gram matrix of (cn, sn) is inverted, so each block is the exact
least-squares fit x ≈ X cn + Y sn: a pure sinusoid at p is recovered to rounding even
when M Δτ is not an integer number of periods. With the block start τb,

    a = hypot(X, Y),  Ψ = atan2(Y, X) + p τb  (mod 2π)                      (59)

Decimation: one output per block (rate p/(2πN) in τ, i.e. one per N drive periods).
Group delay: the output is stamped at the block centre τb + (M−1)Δτ/2; it becomes
available at the block's last sample, so the delay is (M−1)Δτ/2 (half the window).

Streaming: samples that do not fill a block are carried in :class:`DemodState`; the
reference is tabulated once per (p, Δτ, M) and each block's phase comes from its
absolute index in the segment. The mixing sums run in a numba kernel with a fixed
summation order per block (BLAS would change its order with the number of rows), so
the output is bit-identical for any chunking.

Reference phase: τ comes from the sample times (τ = ω1 t, or τ directly). If the time
base has an unknown offset, Ψ1 and Ψ2 shift by the same angle: the identification uses
only a1, a2 and Ψ1 − Ψ2, which do not depend on the reference phase (the drive is the
reference). ``psi1`` is reported as measured against cos(pτ) of the sample times.

Noise: the residual sum of squares of each fit gives σ̂² = RSS/(M−2) and
var(a) ≈ var(X) = σ̂²(G⁻¹)₀₀ ≈ 2σ̂²/M, var(Ψ) ≈ 2σ̂²/(M a²) (the Cramér–Rao bound of
a sinusoid's amplitude in white noise, attained by the least-squares fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["DemodBlocks", "DemodState", "block_length", "demod_init", "demod_step"]

Real = NDArray[np.floating[Any]]
TWO_PI = 2.0 * math.pi


def block_length(p: float, dtau: float, window_periods: float) -> int:
    """Samples per block M = round(2πN/(pΔτ)), at least 4."""
    return max(4, round(TWO_PI * window_periods / (p * dtau)))


@dataclass(frozen=True)
class _Table:
    """Local reference table of one block and its inverse Gram matrix."""

    ref: Real  # (M, 2): columns cos(pΔτ n), sin(pΔτ n)
    ref_t: Real  # (2, M) contiguous transpose
    ginv: Real  # (2, 2)


def _table(p: float, dtau: float, m: int) -> _Table:
    theta = p * dtau * np.arange(m)
    ref = np.empty((m, 2))
    ref[:, 0] = np.cos(theta)
    ref[:, 1] = np.sin(theta)
    gram = ref.T @ ref
    return _Table(ref=ref, ref_t=np.ascontiguousarray(ref.T), ginv=np.linalg.inv(gram))


@dataclass(frozen=True)
class DemodState:
    """Streaming state of the demodulator for one contiguous segment.

    ``next_block`` is the index of the next block in the segment; ``pending_*`` hold
    the samples of the block being filled.
    """

    p: float
    dtau: float
    tau_start: float
    block_len: int
    next_block: int = 0
    pending_phi: Real = field(default_factory=lambda: np.empty(0))
    pending_theta: Real = field(default_factory=lambda: np.empty(0))
    table: _Table | None = None

    @property
    def n_pending(self) -> int:
        """Samples waiting for the current block to fill."""
        return int(self.pending_phi.size)


@dataclass(frozen=True)
class DemodBlocks:
    """One row per completed block (arrays of equal length)."""

    block: NDArray[np.int64]  # block index in the segment
    tau_mid: Real  # block centre τ (output time stamp)
    tau_end: Real  # τ of the block's last sample
    a1: Real
    psi1: Real
    a2: Real
    psi2: Real
    var_a1: Real
    var_a2: Real
    peak_phi: Real  # max |φ| in the block
    peak_theta: Real  # max |ϑ| in the block

    @property
    def size(self) -> int:
        """Number of blocks."""
        return int(self.a1.size)


def demod_init(p: float, dtau: float, tau_start: float, window_periods: float) -> DemodState:
    """A fresh demodulator whose sample 0 is at ``tau_start``."""
    m = block_length(p, dtau, window_periods)
    return DemodState(p=p, dtau=dtau, tau_start=tau_start, block_len=m, table=_table(p, dtau, m))


@numba.njit(cache=True, nogil=True)
def _sums(x1: Real, x2: Real, c: Real, s: Real) -> Real:  # pragma: no cover - jitted
    """Per block (row): Σx1c, Σx1s, Σx1², Σx2c, Σx2s, Σx2², max|x1|, max|x2|.

    Strict left-to-right sums in four interleaved lanes (n mod 4): the result of a row
    never depends on how many rows are processed together, so chunking cannot change it.
    """
    nb, m = x1.shape
    out = np.empty((nb, 8))
    m4 = m - m % 4
    for b in range(nb):
        acc = np.zeros((4, 6))
        pk1 = 0.0
        pk2 = 0.0
        for i0 in range(0, m4, 4):
            for k in range(4):
                i = i0 + k
                u = x1[b, i]
                v = x2[b, i]
                acc[k, 0] += u * c[i]
                acc[k, 1] += u * s[i]
                acc[k, 2] += u * u
                acc[k, 3] += v * c[i]
                acc[k, 4] += v * s[i]
                acc[k, 5] += v * v
                pk1 = max(pk1, abs(u))
                pk2 = max(pk2, abs(v))
        for i in range(m4, m):
            u = x1[b, i]
            v = x2[b, i]
            acc[0, 0] += u * c[i]
            acc[0, 1] += u * s[i]
            acc[0, 2] += u * u
            acc[0, 3] += v * c[i]
            acc[0, 4] += v * s[i]
            acc[0, 5] += v * v
            pk1 = max(pk1, abs(u))
            pk2 = max(pk2, abs(v))
        for j in range(6):
            out[b, j] = (acc[0, j] + acc[1, j]) + (acc[2, j] + acc[3, j])
        out[b, 6] = pk1
        out[b, 7] = pk2
    return out


def _fit(proj: Real, energy: Real, tab: _Table, m: int) -> tuple[Real, Real, Real]:
    """Least-squares (X, Y) and residual variance from the block sums."""
    coef = proj @ tab.ginv  # Gram inverse (symmetric)
    rss = np.maximum(energy - np.einsum("ij,ij->i", coef, proj), 0.0)
    return coef[:, 0], coef[:, 1], rss / max(m - 2, 1)


def _empty_blocks() -> DemodBlocks:
    e = np.empty(0)
    return DemodBlocks(np.empty(0, dtype=np.int64), e, e, e, e, e, e, e, e, e, e)


def _concat_blocks(parts: list[DemodBlocks]) -> DemodBlocks:
    if len(parts) == 1:
        return parts[0]
    return DemodBlocks(*(np.concatenate([getattr(b, f) for b in parts])
                         for f in DemodBlocks.__dataclass_fields__))


def _blocks(state: DemodState, tab: _Table, x1: Real, x2: Real, first: int,
            peaks: bool) -> DemodBlocks:
    """Demodulate whole blocks: rows of ``x1``, ``x2`` are blocks ``first``, ..."""
    nb, m = x1.shape
    blocks = np.arange(first, first + nb, dtype=np.int64)
    tau_b = state.tau_start + blocks * (m * state.dtau)  # block start τb
    rot = np.mod(state.p * tau_b, TWO_PI)
    gain = tab.ginv[0, 0]  # var(X) = σ̂² (G⁻¹)₀₀ ≈ 2σ̂²/M
    sums = _sums(np.ascontiguousarray(x1), np.ascontiguousarray(x2), tab.ref_t[0], tab.ref_t[1])
    out = []
    for k in (0, 3):
        cx, sy, var = _fit(sums[:, k:k + 2], sums[:, k + 2], tab, m)
        psi = np.mod(np.arctan2(sy, cx) + rot, TWO_PI)  # (59)
        out.append((np.hypot(cx, sy), psi, var * gain, sums[:, 6 + k // 3]))
    (a1, psi1, v1, pk1), (a2, psi2, v2, pk2) = out
    return DemodBlocks(
        block=blocks, tau_mid=tau_b + 0.5 * (m - 1) * state.dtau,
        tau_end=tau_b + (m - 1) * state.dtau,
        a1=a1, psi1=psi1, a2=a2, psi2=psi2, var_a1=v1, var_a2=v2, peak_phi=pk1, peak_theta=pk2,
    )


def demod_step(
    state: DemodState, phi: Real, theta: Real, peaks: bool = False
) -> tuple[DemodState, DemodBlocks]:
    """Feed contiguous samples; return the new state and every block completed.

    ``phi`` and ``theta`` must be finite and of equal length (the pipeline checks).
    ``peaks`` is accepted for the interface; max |φ|, max |ϑ| are always returned (the
    fused kernel computes them in the same pass). Whole blocks inside the chunk are
    processed in place (no copy); only the block straddling the previous chunk is
    assembled.
    """
    tab = state.table if state.table is not None else _table(state.p, state.dtau, state.block_len)
    m = state.block_len
    phi = np.asarray(phi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    parts: list[DemodBlocks] = []
    nxt = state.next_block
    start = 0
    if state.n_pending:
        need = m - state.n_pending
        if phi.size < need:
            return replace(state, pending_phi=np.concatenate((state.pending_phi, phi)),
                           pending_theta=np.concatenate((state.pending_theta, theta)),
                           table=tab), _empty_blocks()
        x1 = np.concatenate((state.pending_phi, phi[:need]))[None, :]
        x2 = np.concatenate((state.pending_theta, theta[:need]))[None, :]
        parts.append(_blocks(state, tab, x1, x2, nxt, peaks))
        nxt += 1
        start = need
    nb = (phi.size - start) // m
    stop = start + nb * m
    if nb:
        parts.append(_blocks(state, tab, phi[start:stop].reshape(nb, m),
                             theta[start:stop].reshape(nb, m), nxt, peaks))
        nxt += nb
    new_state = replace(state, next_block=nxt, pending_phi=phi[stop:].copy(),
                        pending_theta=theta[stop:].copy(), table=tab)
    return new_state, _concat_blocks(parts) if parts else _empty_blocks()
