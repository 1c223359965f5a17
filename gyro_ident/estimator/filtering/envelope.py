"""Envelope dynamics of the sense coordinate, driven by the measured drive envelope.

Symbols
-------
==========  ================================================================
Φ, Θ        complex envelopes: φ ≈ Re(Φ e^{ipτ}), ϑ ≈ Re(Θ e^{ipτ}); Φ = a1 e^{−iΨ1},
            Θ = a2 e^{−iΨ2} in the demodulator's convention (59)
p           drive frequency 1 + σ1 (26); w = 1 + σ2 (26)
V           ipΦ + Φ', the envelope of the drive velocity: φ̇ = Re(V e^{ipτ}) (D14)
κ           2ip + c2, the envelope's inertia (D1)
kq          quadrature stiffness: a sense force kq·φ in phase with the drive
            displacement (0 unless a device model gives it)
g           1 − j4, Coriolis gain of (11)
x           filter state [Re Θ, Im Θ, ωz, ω̇z, σ2, kq, c2] (indices below)
==========  ================================================================

Equations
---------
Writing (11) with a quadrature term, ϑ̈ + c2ϑ̇ + (w² + j4ωz² − j4φ̇²)ϑ − α2ϑ³ + kqφ
= −g ωz φ̇, for ϑ = Re(Θ e^{ipτ}), φ = Re(Φ e^{ipτ}) and keeping the fundamental of every
product (ϑ³ → ¾|Θ|²ϑ, φ̇²ϑ → (2|V|²Θ + V²Θ̄)/4), the envelope obeys, without dropping
any term of first order in d/dτ,

    κ Θ' = −[(w² + j4ωz² − ¾α2|Θ|² − p² + i c2 p) Θ
             − j4 (2|V|²Θ + V²Θ̄)/4 + kq Φ + g ωz V]                             (D1)
    V = ipΦ + Φ'                                                               (D14)

Θ'' is kept at its first order, along the first-order motion Θ' = −N/κ (N the bracket
above) and V' = ipΦ':

    κ Θ' = −(N − N'/κ),  N' = ∂N/∂ReΘ Re(−N/κ) + ∂N/∂ImΘ Im(−N/κ) + ∂N/∂V ipΦ'    (D17)

Relative to κΘ' it is |Θ'/Θ|/(2p); but where the drive envelope moves faster than the
sense bandwidth the rate's term is that much smaller than κΘ', and without (D17) a drive
still swinging after its start-up biased the rate by ν/(2p) of its offset ν. At a fixed
point N' = 0. The part through ωz' = ω̇z (a rate error ω̇z/(2p) in quadrature with the
rate) is left out: on a noise-free input it made ω̇z observable from the phase of Θ alone.
(D14) keeps the drive envelope's own motion in φ̇: a drive that
still oscillates at its natural frequency beside p has φ̇ ≠ ipΦ by that fractional
offset, and so would the Coriolis force be (SET1 starts with a free drive oscillation 70
times its forced one, 0.4 % away from p: a 0.3 % rate bias for the whole run without Φ').
With V = ipΦ the products are those of a drive at p alone, p²(2|Φ|²Θ − Φ²Θ̄)/4 and
i g p ωz Φ. At a fixed point (Θ' = 0, Φ' = 0) with α2 = j4 = kq = 0, (D1) is exactly
the linear forced response Θ(w² − p² + i c2 p) = −i g p ωz Φ of
:mod:`gyro_ident.estimator.demodulation.identify`, whose imaginary part gives
(1 − j4) ωz = −c2 a2/(a1 cos Δ): no (σ2 − 2) factor, whatever σ2 is. For small
detunings, κ ≈ 2i and (D1) becomes Θ' ≈ −(c2/2 − i(σ2 − σ1))Θ − (g/2)ωz Φ, i.e. the
slow flow (51), (53) with the exact Coriolis factor.

The rate model is an integrated random walk, ωz' = ω̇z, ω̇z' = white noise (D2);
σ2' = white noise of small density (drift, D3); kq' = c2' = 0 (D4), held at known values
unless the configuration makes them states with a prior variance.

Discretisation (local linearisation): with J = ∂f/∂x at the current estimate and the
drive envelope held at the mean of the two blocks' values over the step T (Φ' at their
difference over T),

    x⁺ = x + T φ1(JT) f(x),   F = exp(JT),   φ1(z) = (e^z − 1)/z                (D5)

(Taylor series to the fifth power; JT is small or nilpotent; J is nonzero only in the
rows of Θ' and at ∂ωz'/∂ω̇z, so F, exp(JT/2) and φ1(JT) differ from the identity only in
the rows of Θ and ωz, :data:`N_MOVED`, and only those rows are formed). A fixed point of
(D1) (f = 0) is a fixed point of (D5) exactly, so the steady state of the filter is the exact
linear relation above, independent of the step. Process noise: Simpson's rule on
∫ F(s) Qc F(s)ᵀ ds over the step (D6).
"""

from __future__ import annotations

import numba
import numpy as np

from gyro_ident.arrays import Real

__all__ = ["I_C2", "I_KQ", "I_OMEGA", "I_OMEGA_DOT", "I_SIGMA2", "N_MOVED", "N_STATE",
           "linearise", "predict_mean", "process_noise", "rhs", "rhs_jacobian", "transition"]


N_STATE = 7
I_OMEGA = 2
I_OMEGA_DOT = 3
I_SIGMA2 = 4
I_KQ = 5
I_C2 = 6
#: Rows of F = exp(JT), exp(JT/2) and φ1(JT) that may differ from the identity's (0 to
#: N_MOVED − 1): J = ∂f/∂x is nonzero only in rows 0 and 1 (Θ' of (D1)) and at
#: (I_OMEGA, I_OMEGA_DOT) (ωz' = ω̇z, (D2)), so every power J^k is zero below row
#: I_OMEGA, and from k = 2 on below row 1 (row I_OMEGA of J² is row I_OMEGA_DOT of J).
N_MOVED = 3

#: Constants vector layout: p, j4, α2 (see :func:`constants`).
C_P, C_J4, C_ALPHA2 = 0, 1, 2


def constants(p: float, j4: float, alpha2: float) -> Real:
    """The model constants vector ``[p, j4, α2]``."""
    return np.array([p, j4, alpha2], dtype=np.float64)


@numba.njit(cache=True, nogil=True)
def _n_terms(x: Real, phi: complex, dphi: complex, c: Real
             ) -> tuple[complex, complex, complex, complex, complex, complex, complex, complex]:
    """N of (D1) with the Θ'' of (D17) (κΘ' = −N), κ and the partial derivatives of N."""
    p, j4, al2 = c[0], c[1], c[2]
    th = complex(x[0], x[1])
    wz, s2, kq, c2 = x[I_OMEGA], x[I_SIGMA2], x[I_KQ], x[I_C2]
    g = 1.0 - j4
    w = 1.0 + s2
    aa = complex(w * w + j4 * wz * wz - 0.75 * al2 * (th.real**2 + th.imag**2) - p * p, c2 * p)
    vel = 1j * p * phi + dphi  # (D14)
    v2 = vel * vel
    vmag2 = vel.real**2 + vel.imag**2
    drive = kq * phi + g * wz * vel
    big_n = aa * th - j4 * (2.0 * vmag2 * th + v2 * th.conjugate()) / 4.0 + drive  # (D1)
    kappa = complex(c2, 2.0 * p)
    dn_re = aa - 1.5 * al2 * th.real * th - j4 * (2.0 * vmag2 + v2) / 4.0
    dn_im = aa * 1j - 1.5 * al2 * th.imag * th - j4 * 1j * (2.0 * vmag2 - v2) / 4.0
    dn_wz = 2.0 * j4 * wz * th + g * vel
    dn_s2 = 2.0 * w * th
    dn_c2 = 1j * p * th
    # (D17): Θ'' = −N'/κ along the first-order motion Θ' = −N/κ and V' = ipΦ' (that of
    # ωz' = ω̇z, a rate error ω̇z/(2p) in quadrature with it, is left out)
    d1 = -big_n / kappa
    vdot = 1j * p * dphi
    vv = (vel.conjugate() * vdot).real
    dn_v = (kq * dphi + g * wz * vdot
            - j4 * (4.0 * vv * th + 2.0 * vel * vdot * th.conjugate()) / 4.0)
    dv_re = -j4 * (4.0 * vv + 2.0 * vel * vdot) / 4.0  # ∂(N along V')/∂ReΘ, ∂/∂ImΘ
    dv_im = -j4 * 1j * (4.0 * vv - 2.0 * vel * vdot) / 4.0
    big_dn = _along(dn_re, dn_im, d1) + dn_v
    n2 = big_n - big_dn / kappa  # (D17)
    # the partial derivatives of N − N'/κ: through Θ' = −N/κ (∂Θ'/∂x_k = −∂N/∂x_k/κ),
    # the coefficient (w² + j4ωz² − p² + i c2 p) of Θ and V' (the second derivatives
    # of the α2 and j4 terms, relative size α2|Θ|², j4|V|², are left out)
    inv = 1.0 / kappa
    return (n2, kappa,
            dn_re - (_along(dn_re, dn_im, -dn_re * inv) + dv_re) * inv,
            dn_im - (_along(dn_re, dn_im, -dn_im * inv) + dv_im) * inv,
            dn_wz - (_along(dn_re, dn_im, -dn_wz * inv) + 2.0 * j4 * wz * d1
                     + g * vdot) * inv,
            dn_s2 - (_along(dn_re, dn_im, -dn_s2 * inv) + 2.0 * w * d1) * inv,
            phi - (_along(dn_re, dn_im, -phi * inv) + dphi) * inv,
            dn_c2 - (_along(dn_re, dn_im, -dn_c2 * inv + big_n * inv * inv)
                     + 1j * p * d1) * inv + big_dn * inv * inv)


@numba.njit(cache=True, nogil=True)
def _along(dn_re: complex, dn_im: complex, d: complex) -> complex:
    """The change of N along a change ``d`` of Θ: ∂N/∂ReΘ Re d + ∂N/∂ImΘ Im d."""
    return dn_re * d.real + dn_im * d.imag


@numba.njit(cache=True, nogil=True)
def rhs(x: Real, phi: complex, dphi: complex, c: Real, out: Real
        ) -> None:  # pragma: no cover - jitted
    """f(x): (D1)-(D4), (D17) into ``out``; ``phi``, ``dphi``: the drive envelope Φ and Φ'."""
    big_n, kappa = _n_terms(x, phi, dphi, c)[:2]
    d = -big_n / kappa  # (D1)
    out[:] = 0.0
    out[0] = d.real
    out[1] = d.imag
    out[I_OMEGA] = x[I_OMEGA_DOT]  # (D2)


@numba.njit(cache=True, nogil=True)
def rhs_jacobian(x: Real, phi: complex, dphi: complex, c: Real, f: Real, jac: Real
                 ) -> None:  # pragma: no cover - jitted
    """f(x) into ``f`` and J = ∂f/∂x into ``jac``."""
    big_n, kappa, dn_re, dn_im, dn_wz, dn_s2, dn_kq, dn_c2 = _n_terms(x, phi, dphi, c)
    d = -big_n / kappa
    f[:] = 0.0
    f[0] = d.real
    f[1] = d.imag
    f[I_OMEGA] = x[I_OMEGA_DOT]
    jac[:, :] = 0.0
    inv = -1.0 / kappa
    cols = (dn_re * inv, dn_im * inv, dn_wz * inv, dn_s2 * inv, dn_kq * inv,
            dn_c2 * inv + big_n / (kappa * kappa))
    idx = (0, 1, I_OMEGA, I_SIGMA2, I_KQ, I_C2)
    for k in range(6):
        jac[0, idx[k]] = cols[k].real
        jac[1, idx[k]] = cols[k].imag
    jac[I_OMEGA, I_OMEGA_DOT] = 1.0


@numba.njit(cache=True, nogil=True)
def _expm_phi(jt: Real, fmat: Real, phi1: Real, term: Real, tmp: Real) -> None:  # pragma: no cover
    """F = exp(JT) and φ1(JT) by their Taylor series to the fifth power, J of
    :func:`rhs_jacobian` (only its first :data:`N_MOVED` rows are read).

    The rows of F and φ1 from :data:`N_MOVED` on are the identity's, and the powers
    (JT)^k, k ≥ 2, are zero outside rows 0 and 1 (Θ): each is formed there only, from
    rows 0 to N_MOVED − 1 of JT (the full series' sums without their zero products).
    ``term`` and ``tmp`` are scratch of at least 2 rows.
    """
    n = N_STATE
    for i in range(n):
        for j in range(n):
            e = 1.0 if i == j else 0.0
            v = jt[i, j] if i < N_MOVED else 0.0  # (JT)^1
            fmat[i, j] = e + v
            phi1[i, j] = e + v / 2.0
    for i in range(2):
        for j in range(n):
            term[i, j] = jt[i, j]
    fact = 1.0
    for k in range(2, 6):
        for i in range(2):
            for j in range(n):
                s = 0.0
                for m in range(N_MOVED):
                    s += term[i, m] * jt[m, j]
                tmp[i, j] = s
        fact *= k
        for i in range(2):
            for j in range(n):
                v = tmp[i, j]
                term[i, j] = v
                fmat[i, j] += v / fact
                phi1[i, j] += v / (fact * (k + 1))


@numba.njit(cache=True, nogil=True)
def linearise(
    x: Real, phi: complex, dphi: complex, c: Real, dt: float, fmat: Real, fh: Real, phi1: Real,
    work: Real,
) -> None:  # pragma: no cover - jitted
    """F = exp(JT), exp(JT/2) and φ1(JT) at the state ``x`` (J = ∂f/∂x of (D1)-(D4)).

    All three differ from the identity only in rows 0 to ``N_MOVED`` − 1 (see
    :data:`N_MOVED`); they are written in full. ``work`` is scratch space of shape
    (5, n, n).
    """
    n = N_STATE
    jac = work[0]
    ph = work[1]
    term = work[2]
    tmp = work[3]
    f = work[4, 0]
    rhs_jacobian(x, phi, dphi, c, f, jac)
    for i in range(N_MOVED):  # the rows below are zero
        for j in range(n):
            jac[i, j] *= 0.5 * dt
    _expm_phi(jac, fh, ph, term, tmp)  # exp(JT/2), φ1(JT/2)
    # F = exp(JT/2)²; φ1(JT) = φ1(JT/2)(I + exp(JT/2))/2: row m ≥ N_MOVED of exp(JT/2)
    # is e_m, so it adds one term, at m = k
    for i in range(N_MOVED):
        for k in range(n):
            acc = 0.0
            ph_acc = 0.5 * ph[i, k]
            for m in range(N_MOVED):
                acc += fh[i, m] * fh[m, k]
                ph_acc += 0.5 * ph[i, m] * fh[m, k]
            if k >= N_MOVED:
                acc += fh[i, k]
                ph_acc += 0.5 * ph[i, k]
            fmat[i, k] = acc
            phi1[i, k] = ph_acc
    for i in range(N_MOVED, n):
        for k in range(n):
            e = 1.0 if i == k else 0.0
            fmat[i, k] = e
            phi1[i, k] = e


@numba.njit(cache=True, nogil=True)
def predict_mean(
    x: Real, phi: complex, dphi: complex, c: Real, dt: float, phi1: Real, x_out: Real, f: Real,
) -> None:  # pragma: no cover - jitted
    """(D5): x⁺ = x + T φ1(JT) f(x); ``f`` is scratch of length n.

    f of (D1)-(D4) is zero beyond its first :data:`N_MOVED` components: only those
    columns of φ1 enter.
    """
    n = N_STATE
    rhs(x, phi, dphi, c, f)
    for i in range(n):
        s = 0.0
        for k in range(N_MOVED):
            s += phi1[i, k] * f[k]
        x_out[i] = x[i] + dt * s


@numba.njit(cache=True, nogil=True)
def process_noise(
    fh: Real, fmat: Real, qc_diag: Real, dt: float, qmat: Real,
) -> None:  # pragma: no cover - jitted
    """(D6) Simpson: Q = T/6 (Qc + 4 Fh Qc Fhᵀ + F Qc Fᵀ), Qc diagonal, Fh = exp(JT/2).

    ``fh`` and ``fmat`` as :func:`linearise` gives them: their rows from :data:`N_MOVED`
    on are the identity's, so there the sums over Qc reduce to one term (Q_ij =
    T/6 (4 Fh_ij + F_ij) q_j for i < N_MOVED ≤ j, T q_i δ_ij for i, j ≥ N_MOVED).
    """
    n = N_STATE
    for i in range(n):
        for j in range(i, n):
            q = qc_diag[j]
            if j < N_MOVED:  # (D6) in full
                v = qc_diag[i] if i == j else 0.0
                for k in range(n):
                    q = qc_diag[k]
                    if q != 0.0:
                        v += q * (4.0 * fh[i, k] * fh[j, k] + fmat[i, k] * fmat[j, k])
            elif q == 0.0:
                v = 0.0
            elif i < N_MOVED:
                v = q * (4.0 * fh[i, j] + fmat[i, j])  # (D6)
            else:
                v = q + q * 5.0 if i == j else 0.0  # (D6)
            v *= dt / 6.0
            qmat[i, j] = v
            qmat[j, i] = v


def transition(
    x: Real, phi: complex, c: Real, dt: float, qc_diag: Real, dphi: complex = 0j,
) -> tuple[Real, Real, Real]:
    """(D5), (D6) at ``x``: predicted mean, F and Q (one call; the filter kernel uses the
    parts)."""
    n = N_STATE
    x = np.asarray(x, dtype=np.float64)
    fmat, fh, phi1 = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    linearise(x, complex(phi), complex(dphi), c, float(dt), fmat, fh, phi1, np.empty((5, n, n)))
    x_out = np.empty(n)
    predict_mean(x, complex(phi), complex(dphi), c, float(dt), phi1, x_out, np.empty(n))
    qmat = np.empty((n, n))
    process_noise(fh, fmat, np.asarray(qc_diag, dtype=np.float64), float(dt), qmat)
    return x_out, fmat, qmat


def envelope_rate(x: Real, phi: complex, c: Real, dphi: complex = 0j) -> tuple[float, float]:
    """Θ' of (D1) at state ``x``, drive envelope Φ = ``phi``, Φ' = ``dphi`` (for tests and
    documentation)."""
    out = np.empty(N_STATE)
    rhs(np.asarray(x, dtype=np.float64), complex(phi), complex(dphi), c, out)
    return float(out[0]), float(out[1])

