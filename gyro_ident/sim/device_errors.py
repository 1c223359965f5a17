"""Settings of the device-error terms (docs/device-errors.md): pilot tone, Brownian force
noise, temperature scenarios, and the quadrature conversion.

Symbols and units
-----------------
==================  ==============================================================
kq                  quadrature stiffness Kq/(Jy ω1²) (E3), dimensionless (``params.kq``)
Ωq                  equivalent quadrature rate kq ω1/((1 − j4) p) (E8), rad/s
fp, pp, ψp          pilot tone fp sin(pp τ + ψp) on (11) (E4): fp dimensionless torque
                    (scaled like f0), pp = Pp/ω1, ψp rad
θ1                  dimensionless temperature kB T/k11 (E5), rad² (equipartition ⟨φ²⟩)
D1, D2              Brownian densities θ1 c1 and θ1 c2/j3 (E5)
ΔT                  temperature offset from ``reference_k``, K, along a profile
σ2(T), c1(T), …     σ2 + ∂σ2/∂T ΔT, c1 (1 + κ1 ΔT), c2 (1 + κ2 ΔT), ε1 = ∂ε1/∂T ΔT (E9)
==================  ==============================================================
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from gyro_ident.arrays import Real
from gyro_ident.errors import ParameterError
from gyro_ident.params import GyroParams, PilotTone
from gyro_ident.sim.profiles import OmegaProfile

__all__ = [
    "BOLTZMANN_J_K",
    "BrownianConfig",
    "PilotConfig",
    "TemperatureConfig",
    "TemperatureSamples",
    "kq_from_quadrature_rate",
    "quadrature_rate",
]


#: Boltzmann constant kB in J/K (exact, SI 2019).
BOLTZMANN_J_K = 1.380649e-23

_FROZEN = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def quadrature_rate(prm: GyroParams, kq: float | None = None) -> float:
    """Equivalent quadrature rate ωq = kq/((1 − j4) p) (E8), dimensionless (× ω1: rad/s).

    The rate whose Coriolis forcing (1 − j4) ωz φ̇ of (11) has the amplitude of the
    quadrature forcing kq φ (E2) at the drive frequency p.
    """
    k = prm.kq if kq is None else kq
    return k / ((1.0 - prm.j4) * prm.p)  # (E8)


def kq_from_quadrature_rate(prm: GyroParams, omega_q: float) -> float:
    """kq = (1 − j4) p ωq (E8), for a dimensionless equivalent rate ωq = Ωq/ω1."""
    if prm.j4 == 1.0:
        raise ParameterError("j4 = 1: no Coriolis coupling, a quadrature rate is undefined")
    return (1.0 - prm.j4) * prm.p * omega_q  # (E8)


class PilotConfig(PilotTone):
    """A known sense forcing fp sin(pp τ + ψp) on the right of (11) (E4): the fields of
    :class:`gyro_ident.params.PilotTone`, which the estimator is told."""

    def as_tuple(self) -> tuple[float, float, float]:
        """(fp, pp, ψp) as the engines take it."""
        return (self.amplitude, self.frequency, self.phase_rad)


class BrownianConfig(BaseModel):
    """Thermomechanical force noise on (10) and (11) by fluctuation–dissipation (E5).

    Give the drive stiffness ``k11_n_m_rad`` (θ1 = kB T/k11) or the equipartition variance
    ``thermal_variance_rad2`` = θ1 at ``temperature_k`` directly.
    """

    model_config = _FROZEN

    temperature_k: float = Field(default=300.0, gt=0.0, description="absolute temperature, K")
    k11_n_m_rad: float | None = Field(default=None, gt=0.0,
                                      description="drive stiffness k11, N m/rad")
    thermal_variance_rad2: float | None = Field(
        default=None, gt=0.0, description="θ1 = kB T/k11 at temperature_k, rad²")

    @model_validator(mode="after")
    def _one_scale(self) -> BrownianConfig:
        if (self.k11_n_m_rad is None) == (self.thermal_variance_rad2 is None):
            raise ValueError("give exactly one of k11_n_m_rad and thermal_variance_rad2")
        return self

    def theta1(self, temperature_k: float | Real) -> float | Real:
        """θ1 = kB T/k11 (E5) at absolute temperature(s) ``temperature_k``."""
        if self.k11_n_m_rad is not None:
            return BOLTZMANN_J_K * temperature_k / self.k11_n_m_rad  # (E5)
        assert self.thermal_variance_rad2 is not None
        return self.thermal_variance_rad2 * temperature_k / self.temperature_k

    def densities(self, prm: GyroParams, temperature_k: Real, c1: Real, c2: Real) -> Real:
        """(n, 2) densities D1 = θ1 c1, D2 = θ1 c2/j3 (E5)."""
        if prm.j3 <= 0.0:
            raise ParameterError("Brownian noise needs j3 = Jy/(Ix+Jx) > 0")
        th = np.asarray(self.theta1(temperature_k), dtype=np.float64)
        return np.ascontiguousarray(np.stack([th * c1, th * c2 / prm.j3], axis=1))  # (E5)


class TemperatureConfig(BaseModel):
    """A temperature scenario: ΔT(t) along a profile and the device's coefficients (E9).

    ``profile`` uses the ωz profile syntax (``const``, ``steps``, ``ramp``, ``sine``,
    ``csv``; times in s when ω1 is known, else τ) with values in K.
    """

    model_config = _FROZEN

    profile: str = Field(description="ΔT(t) in K, e.g. 'ramp:0,0,2,40'")
    reference_k: float = Field(default=300.0, gt=0.0,
                               description="absolute temperature at ΔT = 0, K")
    sigma2_per_k: float = Field(default=0.0, description="∂σ2/∂T, 1/K")
    c1_per_k: float = Field(default=0.0, description="relative change of c1 per K, 1/K")
    c2_per_k: float = Field(default=0.0, description="relative change of c2 per K, 1/K")
    drive_detuning_per_k: float = Field(default=0.0,
                                        description="∂ε1/∂T of the drive mode, 1/K")

    def parsed(self, physical: bool) -> OmegaProfile:
        """The ΔT profile (raises UsageError on a bad spec)."""
        return OmegaProfile.from_spec(self.profile, physical)

    def span_k(self, physical: bool) -> tuple[float, float]:
        """The lowest and highest ΔT of the profile, K (exact for every kind)."""
        prof = self.parsed(physical)
        lv = prof.levels
        return ((lv[0] - abs(lv[1]), lv[0] + abs(lv[1])) if prof.kind == "sine"
                else (min(lv), max(lv)))

    def c2_tolerance_rel(self, physical: bool) -> float:
        """Largest |c2/c2_nominal − 1| over the profile (what a datasheet's Q tempco ×
        temperature range states; ``ParamsMessage.c2_tolerance_rel``)."""
        return abs(self.c2_per_k) * max(abs(t) for t in self.span_k(physical))

    def check_range(self, prm: GyroParams, physical: bool) -> None:
        """Refuse a scenario that drives c1 or c2 below 0 or w = 1 + σ2 to <= 0 anywhere.

        Raises
        ------
        ValueError
            Naming the quantity (the profile's extremes are exact for every kind).
        """
        for dt_k in self.span_k(physical):
            if prm.c1 * (1.0 + self.c1_per_k * dt_k) < 0.0:
                raise ValueError(f"temperature: c1 < 0 at ΔT = {dt_k:g} K")
            if prm.c2 * (1.0 + self.c2_per_k * dt_k) < 0.0:
                raise ValueError(f"temperature: c2 < 0 at ΔT = {dt_k:g} K")
            if 1.0 + prm.sigma2 + self.sigma2_per_k * dt_k <= 0.0:
                raise ValueError(f"temperature: w = 1 + σ2 <= 0 at ΔT = {dt_k:g} K")


class TemperatureSamples:
    """σ2, c1, c2, ε1 and the absolute temperature per sample for a scenario (E9)."""

    def __init__(self, config: TemperatureConfig | None, prm: GyroParams, physical: bool
                 ) -> None:
        self.config = config
        self.prm = prm
        self.profile = None if config is None else config.parsed(physical)
        self._constant: tuple[int, tuple[Real, Real, Real, Real]] | None = None

    def _constants(self, n: int) -> tuple[Real, Real, Real, Real]:
        """c1, c2, ε1 = 0 and T = NaN for ``n`` samples without a scenario (read-only,
        kept for the last ``n``: chunks mostly have one size)."""
        if self._constant is None or self._constant[0] != n:
            arrays = (np.full(n, self.prm.c1), np.full(n, self.prm.c2), np.zeros(n),
                      np.full(n, math.nan))
            for arr in arrays:
                arr.setflags(write=False)
            self._constant = (n, arrays)
        return self._constant[1]

    @property
    def active(self) -> bool:
        """Whether a scenario is set."""
        return self.config is not None

    def at(self, t: Real, sigma2_base: Real) -> tuple[Real, Real, Real, Real, Real]:
        """(σ2, c1, c2, ε1, T in K) at times ``t`` (σ2 on top of ``sigma2_base``)."""
        prm, cfg = self.prm, self.config
        n = t.shape[0]
        if cfg is None or self.profile is None:
            return (sigma2_base, *self._constants(n))
        dt_k = self.profile.values(t)
        s2 = sigma2_base + cfg.sigma2_per_k * dt_k  # (E9)
        c1 = prm.c1 * (1.0 + cfg.c1_per_k * dt_k)  # (E9)
        c2 = prm.c2 * (1.0 + cfg.c2_per_k * dt_k)  # (E9)
        eps1 = cfg.drive_detuning_per_k * dt_k  # (E9)
        # on the minima (1 + x rounds monotonically; a NaN compares false as in np.any)
        if n and (c1.min() < 0.0 or c2.min() < 0.0 or 1.0 + s2.min() <= 0.0):
            raise ParameterError("temperature scenario drives c1, c2 below 0 or w = 1 + σ2 "
                                 "to <= 0: check the coefficients and the profile")
        return s2, c1, c2, eps1, cfg.reference_k + dt_k
