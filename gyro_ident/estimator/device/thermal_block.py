"""What Brownian noise puts into one lock-in block's drive-frequency sense phasor (pure).

Symbols (dimensionless, τ = ω1 t; docs/device-errors.md)
--------------------------------------------------------
==========  ================================================================
Θ           sense envelope at the drive frequency (Bϑ of a block is its block mean)
q           density of the white noise on Θ' per component, c2 θ1/(j3 p²) (D12)
s           the envelope's pole a − iν: a = c2/2, ν = Re D/(2p) the sense detuning
            from the drive (D the sense stiffness of (E12))
T           the block's span; u = (τ − τ_mid)/T ∈ [−½, ½]
Δk          a noise probe's offset from the tone, k 2π/T (k = ±2, ±3)
==========  ================================================================

Driven by the thermal torque, Θ is a complex Ornstein–Uhlenbeck process,
Θ' = −s Θ + w, with the per-component autocovariance (E15)

    C(τ) = (q/(2a)) e^{−a|τ|} cos(ν τ)                                              (E15)

(⟨ϑ²⟩ = q/(2a) = θ1/(j3 p²), equipartition). Its spectrum is a Lorentzian of half-width
a about the tone: with c2 = 1e−3 and blocks of 8 drive–pilot beats 3 c2 away, aT ≈ 8,
so the peak is about 1.3 frequency bins wide and the lock-in's noise probes 2–3 bins away see a
quarter of the density at the tone. Their estimate alone made the blocks' quadrature
std about 2× too small on a device whose sense noise is mostly Brownian.

:func:`thermal_block_variances` integrates (E15) over the block (a Riemann sum on a
grid of ``m`` points): the variance of the block mean (the centre phasor), of the
u-coefficient (the phasor's change over the block, the fit's rate × T) and the mean of
the probes' (what the probe estimate already holds of it, to be replaced by the first
two).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["thermal_block_variances"]


def thermal_block_variances(q: float, a: float, nu: float, span_tau: float,
                            probe_bins: tuple[float, ...], m: int | None = None
                            ) -> tuple[float, float, float]:
    """(centre, u-coefficient, mean probe) variance per component of (E15) over a block.

    Parameters
    ----------
    q
        White-noise density on Θ' per component (D12).
    a, nu
        The envelope pole a − iν (a > 0).
    span_tau
        The block's span T.
    probe_bins
        The noise probes' offsets in frequency bins 2π/T.
    m
        Grid points of the Riemann sum (default: 16 per decay time aT and per probe
        beat, 64 to 512).

    Returns
    -------
    tuple of float
        Zeros when ``q``, ``a`` or ``span_tau`` is not positive and finite.
    """
    if not (q > 0.0 and a > 0.0 and span_tau > 0.0 and math.isfinite(q * a * span_tau)):
        return 0.0, 0.0, 0.0
    if m is None:
        beats = max((abs(k) for k in probe_bins), default=0.0) + abs(nu) * span_tau / math.pi
        m = min(512, max(64, math.ceil(16.0 * max(a * span_tau, beats))))
    u = (np.arange(m) + 0.5) / m - 0.5
    tau = (u[:, None] - u[None, :]) * span_tau
    decay = (q / (2.0 * a)) * np.exp(-a * np.abs(tau))
    cov = decay * np.cos(nu * tau)  # (E15)
    centre = float(cov.mean())
    w = u / float(np.mean(u * u)) / m  # least-squares weights of the u-coefficient
    rate_u = float(w @ cov @ w)
    probes = [float(np.mean(decay * np.cos((nu - 2.0 * math.pi * k / span_tau) * tau)))
              for k in probe_bins]
    return centre, rate_u, float(np.mean(probes))
