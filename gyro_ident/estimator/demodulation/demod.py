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
the output is bit-identical for any chunking. The fit of every block of a chunk (the 2×2
solve, residual, amplitude and phase, its time stamps) runs in the same compiled pass
(:func:`_fit_kernel`); only arctan2 is numpy's (its SIMD form, which a compiled loop
would not reproduce bit for bit). The 2×2 solve (X, Y) = (ΣxC, ΣxS) G⁻¹ takes one fused
multiply-add per coefficient, as OpenBLAS's matrix product does on x86-64, so that
(X, Y) equal numpy's ``sums @ G⁻¹`` there to the last bit.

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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from gyro_ident.arrays import Real
from gyro_ident.estimator.records import make_record

__all__ = ["DemodBlocks", "DemodState", "as_samples", "block_length", "demod_init",
           "demod_step"]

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
    return _Table(ref=ref, ref_t=np.ascontiguousarray(ref.T),
                  ginv=np.asarray(np.linalg.inv(gram), dtype=np.float64))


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
                u = np.float64(x1[b, i])  # float32 samples too: the sums in float64
                v = np.float64(x2[b, i])
                acc[k, 0] += u * c[i]
                acc[k, 1] += u * s[i]
                acc[k, 2] += u * u
                acc[k, 3] += v * c[i]
                acc[k, 4] += v * s[i]
                acc[k, 5] += v * v
                pk1 = max(pk1, abs(u))
                pk2 = max(pk2, abs(v))
        for i in range(m4, m):
            u = np.float64(x1[b, i])
            v = np.float64(x2[b, i])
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


def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:  # pragma: no cover
    """a·b + c rounded once (LLVM's fma; a compiled helper of :func:`_fit_kernel`)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        dbl = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [dbl],
                                              ir.FunctionType(dbl, [dbl, dbl, dbl]))
        return builder.call(fn, args)

    return sig, codegen


_fma = cast(Callable[[float, float, float], float], intrinsic(_fma_intrinsic))


#: Rows of the work array of :func:`_blocks`, one column per block: the
#: :class:`DemodBlocks` columns, then scratch (p τb mod 2π, X and Y of φ and ϑ).
(_W_TAU_MID, _W_TAU_END, _W_A1, _W_A2, _W_PSI1, _W_PSI2, _W_VAR1, _W_VAR2, _W_PK1, _W_PK2,
 _W_ROT, _W_X, _W_Y) = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 13)
_W_ROWS = 15


@numba.njit(cache=True, nogil=True)
def _fit_kernel(x1: Real, x2: Real, c: Real, s: Real, ginv: Real, block0: int,
                tau_start: float, block_tau: float, half: float, end: float, p: float,
                col0: int, w: Real) -> None:  # pragma: no cover - jitted
    """Blocks (rows of ``x1``, ``x2``) ``block0``, ... into columns ``col0``, ... of ``w``:
    the least-squares fit x ≈ X c + Y s of each coordinate, a = hypot(X, Y), var(a), the
    peaks, the block's time stamps (τb + ``half``, τb + ``end``) and p τb mod 2π (59)."""
    nb, m = x1.shape
    sums = _sums(x1, x2, c, s)
    dof = max(m - 2, 1)
    gain = ginv[0, 0]  # var(X) = σ̂² (G⁻¹)₀₀ ≈ 2σ̂²/M
    for b in range(nb):
        j = col0 + b
        tau_b = tau_start + float(block0 + b) * block_tau  # block start τb
        w[_W_TAU_MID, j] = tau_b + half
        w[_W_TAU_END, j] = tau_b + end
        w[_W_ROT, j] = (p * tau_b) % TWO_PI
        for ch in range(2):
            k = 3 * ch
            p0 = sums[b, k]
            p1 = sums[b, k + 1]
            x = _fma(p1, ginv[1, 0], p0 * ginv[0, 0])  # (X, Y) = (Σxc, Σxs) G⁻¹
            y = _fma(p1, ginv[1, 1], p0 * ginv[0, 1])
            rss = sums[b, k + 2] - (x * p0 + y * p1)  # residual sum of squares
            if rss < 0.0:
                rss = 0.0
            w[_W_X + ch, j] = x
            w[_W_Y + ch, j] = y
            w[_W_A1 + ch, j] = math.hypot(x, y)  # (59)
            w[_W_VAR1 + ch, j] = rss / dof * gain
            w[_W_PK1 + ch, j] = sums[b, 6 + ch]


@numba.njit(cache=True, nogil=True)
def _wrap_phases(angle: Real, w: Real) -> None:  # pragma: no cover - jitted
    """Ψ = atan2(Y, X) + p τb (mod 2π) (59) of both coordinates, into ``w``."""
    for ch in range(2):
        for j in range(angle.shape[1]):
            w[_W_PSI1 + ch, j] = (angle[ch, j] + w[_W_ROT, j]) % TWO_PI  # (59)


def _empty_blocks() -> DemodBlocks:
    e = np.empty(0)
    return DemodBlocks(np.empty(0, dtype=np.int64), e, e, e, e, e, e, e, e, e, e)


def _blocks(state: DemodState, tab: _Table, rows: list[tuple[Real, Real]], first: int,
            ) -> DemodBlocks:
    """Demodulate whole blocks: the rows of each (``x1``, ``x2``) pair of ``rows`` are
    consecutive blocks, the first of them block ``first``."""
    m = state.block_len
    nb = sum(x1.shape[0] for x1, _ in rows)
    w = np.empty((_W_ROWS, nb))
    col = 0
    half, end = 0.5 * (m - 1) * state.dtau, (m - 1) * state.dtau
    for x1, x2 in rows:
        _fit_kernel(np.ascontiguousarray(x1), np.ascontiguousarray(x2), tab.ref_t[0],
                    tab.ref_t[1], tab.ginv, first + col, state.tau_start, m * state.dtau,
                    half, end, state.p, col, w)
        col += x1.shape[0]
    _wrap_phases(np.arctan2(w[_W_Y:_W_Y + 2], w[_W_X:_W_X + 2]), w)
    return make_record(DemodBlocks, {
        "block": np.arange(first, first + nb, dtype=np.int64), "tau_mid": w[_W_TAU_MID],
        "tau_end": w[_W_TAU_END], "a1": w[_W_A1], "psi1": w[_W_PSI1], "a2": w[_W_A2],
        "psi2": w[_W_PSI2], "var_a1": w[_W_VAR1], "var_a2": w[_W_VAR2],
        "peak_phi": w[_W_PK1], "peak_theta": w[_W_PK2]})


#: Sample arrays the kernels take as they are (float32 is summed in float64).
_NATIVE_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def as_samples(x: Any) -> Real:
    """``x`` as the kernels' samples: a native float32 or float64 array as it is (the
    sums are float64 from either, exactly the same), anything else converted to float64
    (``np.asarray``'s errors pass through)."""
    if isinstance(x, np.ndarray) and x.dtype in _NATIVE_FLOATS:
        return x
    return np.asarray(x, dtype=float)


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
    phi, theta = as_samples(phi), as_samples(theta)
    rows: list[tuple[Real, Real]] = []
    start = 0
    if state.n_pending:
        need = m - state.n_pending
        if phi.size < need:
            return replace(state, pending_phi=np.concatenate((state.pending_phi, phi)),
                           pending_theta=np.concatenate((state.pending_theta, theta)),
                           table=tab), _empty_blocks()
        rows.append((np.concatenate((state.pending_phi, phi[:need]))[None, :],
                     np.concatenate((state.pending_theta, theta[:need]))[None, :]))
        start = need
    nb = (phi.size - start) // m
    stop = start + nb * m
    if nb:
        rows.append((phi[start:stop].reshape(nb, m), theta[start:stop].reshape(nb, m)))
    if not rows:
        return replace(state, pending_phi=phi[stop:].copy(),
                       pending_theta=theta[stop:].copy(), table=tab), _empty_blocks()
    blocks = _blocks(state, tab, rows, state.next_block)
    new_state = make_record(DemodState, {
        "p": state.p, "dtau": state.dtau, "tau_start": state.tau_start, "block_len": m,
        "next_block": state.next_block + blocks.size, "pending_phi": phi[stop:].copy(),
        "pending_theta": theta[stop:].copy(), "table": tab})
    return new_state, blocks
