"""Gyroscope parameters: the paper's dimensionless set (9), physical parameters, presets.

Symbols (dimensionless, paper eq. (9) and (26))

============  ==========  =====================================================
field         paper       meaning
============  ==========  =====================================================
``sigma1``    σ1          drive detuning, p = 1 + σ1 (26)
``sigma2``    σ2          sense-mode detuning, w = 1 + σ2 (26)
``f0``        f0          drive torque amplitude M0/((Ix+Jx) ω1²)
``alpha1``    α1          gimbal cubic (soft) spring k12/((Ix+Jx) ω1²)
``alpha2``    α2          plate cubic (soft) spring k22/(Jy ω1²)
``c1``        c1          gimbal damping C1/((Ix+Jx) ω1)
``c2``        c2          plate damping C2/(Jy ω1)
``omega_z``   ωz          substrate angular rate Ωz/ω1 (the measurand)
``j1..j4``    j1..j4      inertia ratios of (9)
``kq``        kq (E1)     quadrature stiffness Kq/(Jy ω1²) of the coupling potential
                          Kq·Φ·Θ: kq φ in (11), j3 kq ϑ in (10) (docs/device-errors.md)
``omega1_rad_s`` ω1      physical time scale sqrt(k11/(Ix+Jx)) in rad/s (optional)
``a10, a20``  a10, a20    initial amplitudes (54)
``psi10, psi20`` ψ10, ψ20 initial phases (54)
============  ==========  =====================================================

Parameter files (TOML or JSON) hold the same keys. ``p`` and ``w`` may be given instead
of ``sigma1``/``sigma2`` (the non-resonant FIG3 set is written that way). A file may
start from a preset with ``base = "SET5"`` and override single keys, or give physical
parameters (``Ix``, ``k11``, ...) which are converted by (9).
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from gyro_ident.errors import ParameterError
from gyro_ident.validation import MAX_QUOTED, did_you_mean, format_validation_error, short_repr

__all__ = [
    "PRESETS",
    "GyroParams",
    "PhysicalParams",
    "PilotTone",
    "load_params",
    "params_from_mapping",
    "preset",
]

_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class GyroParams(BaseModel):
    """Dimensionless gyroscope parameters of equations (10)-(11).

    Instances are immutable; use :meth:`replace` to derive a modified set (the result is
    validated again).
    """

    model_config = _CONFIG

    sigma1: float = Field(0.0, description="drive detuning σ1, p = 1 + σ1 (26)")
    sigma2: float = Field(0.0, description="sense detuning σ2, w = 1 + σ2 (26)")
    f0: float = Field(..., description="drive torque amplitude f0 (9)")
    alpha1: float = Field(0.0, description="gimbal cubic stiffness α1 (9)")
    alpha2: float = Field(0.0, description="plate cubic stiffness α2 (9)")
    c1: float = Field(..., ge=0.0, description="gimbal damping c1 (9), must be >= 0")
    c2: float = Field(..., ge=0.0, description="plate damping c2 (9), must be >= 0")
    omega_z: float = Field(0.0, description="dimensionless angular rate ωz = Ωz/ω1 (9)")
    j1: float = Field(0.0, description="(Iz+Jz-Iy-Jy)/(Ix+Jx) (9)")
    j2: float = Field(0.0, description="(Jz-Jx)/(Ix+Jx) (9)")
    j3: float = Field(0.0, description="Jy/(Ix+Jx) (9)")
    j4: float = Field(0.0, description="(Jz-Jx)/Jy (9)")
    kq: float = Field(0.0, description="quadrature stiffness kq = Kq/(Jy ω1²) (E1)-(E2)")
    omega1_rad_s: float | None = Field(None, gt=0.0, description="time scale ω1 in rad/s")
    a10: float = Field(0.0, ge=0.0, description="initial gimbal amplitude a1(0) (54)")
    a20: float = Field(0.0, ge=0.0, description="initial plate amplitude a2(0) (54)")
    psi10: float = Field(0.0, description="initial gimbal phase ψ1(0) (54)")
    psi20: float = Field(0.0, description="initial plate phase ψ2(0) (54)")

    @model_validator(mode="before")
    @classmethod
    def _accept_p_w(cls, data: Any) -> Any:
        """Accept ``p`` and ``w`` (26) in place of ``sigma1`` and ``sigma2``."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for short, sigma in (("p", "sigma1"), ("w", "sigma2")):
            if short in data:
                if sigma in data:
                    raise ValueError(f"give either '{short}' or '{sigma}', not both")
                value = data.pop(short)
                try:
                    number = float(value)
                except (TypeError, ValueError):
                    raise ValueError(f"{short}: must be a number, got {value!r}") from None
                if not math.isfinite(number) or number <= 0.0:
                    raise ValueError(f"{short}: must be a finite positive frequency ratio")
                data[sigma] = number - 1.0
        return data

    @model_validator(mode="after")
    def _positive_frequencies(self) -> GyroParams:
        if self.p <= 0.0:
            raise ValueError(f"sigma1: p = 1 + sigma1 must be > 0 (got sigma1={self.sigma1})")
        if self.w <= 0.0:
            raise ValueError(f"sigma2: w = 1 + sigma2 must be > 0 (got sigma2={self.sigma2})")
        return self

    @property
    def p(self) -> float:
        """Drive frequency ratio p = 1 + σ1 (26)."""
        return 1.0 + self.sigma1

    @property
    def w(self) -> float:
        """Sense/drive natural frequency ratio w = 1 + σ2 (26)."""
        return 1.0 + self.sigma2

    @property
    def startup_time_constant_tau(self) -> float | None:
        """T = 2/min(c1, c2) in τ: the slower of the drive's and the sense mode's envelope
        time constants, the unit in which start-up is excluded (``report``,
        ``characterize``); None when a damping is ≤ 0 (no decay)."""
        c = min(self.c1, self.c2)
        return 2.0 / c if c > 0 else None

    def replace(self, **changes: Any) -> GyroParams:
        """Return a validated copy with ``changes`` applied.

        Raises
        ------
        ParameterError
            If the modified set is invalid.
        """
        data = self.model_dump()
        if "p" in changes:
            data.pop("sigma1")
        if "w" in changes:
            data.pop("sigma2")
        data.update(changes)
        result: GyroParams = _validate(GyroParams, data, "parameters", ("p", "w"))
        return result


class PhysicalParams(BaseModel):
    """Physical parameters of the device, converted to :class:`GyroParams` by (9).

    Inertias in kg m², stiffnesses in N m/rad (``k11``, ``k21``) and N m/rad³
    (``k12``, ``k22``), the quadrature coupling ``Kq`` in N m/rad² (potential Kq·Φ·Θ),
    damping in N m s/rad, torque ``M0`` in N m, drive frequency
    ``P`` and rate ``Omega_z`` in rad/s.
    """

    model_config = _CONFIG

    Ix: float = Field(..., gt=0.0)
    Iy: float = Field(..., gt=0.0)
    Iz: float = Field(..., gt=0.0)
    Jx: float = Field(..., gt=0.0)
    Jy: float = Field(..., gt=0.0)
    Jz: float = Field(..., gt=0.0)
    k11: float = Field(..., gt=0.0)
    k12: float = 0.0
    k21: float = Field(..., gt=0.0)
    k22: float = 0.0
    Kq: float = 0.0
    C1: float = Field(..., ge=0.0)
    C2: float = Field(..., ge=0.0)
    M0: float
    P: float = Field(..., gt=0.0)
    Omega_z: float = 0.0
    a10: float = Field(0.0, ge=0.0)
    a20: float = Field(0.0, ge=0.0)
    psi10: float = 0.0
    psi20: float = 0.0

    def to_dimensionless(self) -> GyroParams:
        """Convert by the definitions (9) and (26)."""
        m1 = self.Ix + self.Jx
        omega1 = math.sqrt(self.k11 / m1)  # (9)
        omega2 = math.sqrt(self.k21 / self.Jy)  # (9)
        return GyroParams(
            sigma1=self.P / omega1 - 1.0,  # p = P/ω1 (9), p = 1 + σ1 (26)
            sigma2=omega2 / omega1 - 1.0,  # w = ω2/ω1 (9), w = 1 + σ2 (26)
            f0=self.M0 / (m1 * omega1**2),
            alpha1=self.k12 / (m1 * omega1**2),
            alpha2=self.k22 / (self.Jy * omega1**2),
            c1=self.C1 / (m1 * omega1),
            c2=self.C2 / (self.Jy * omega1),
            omega_z=self.Omega_z / omega1,
            j1=(self.Iz + self.Jz - self.Iy - self.Jy) / m1,
            j2=(self.Jz - self.Jx) / m1,
            j3=self.Jy / m1,
            j4=(self.Jz - self.Jx) / self.Jy,
            kq=self.Kq / (self.Jy * omega1**2),  # (E1)-(E2)
            omega1_rad_s=omega1,
            a10=self.a10,
            a20=self.a20,
            psi10=self.psi10,
            psi20=self.psi20,
        )


_MU = 0.0000575531  # c1 = c2 = ωz of the FIG3/FIG4 sets

#: The paper's parameter sets (MODEL.md section 9). Unlisted j's are 0, ψ10 = ψ20 = 0.
#: Where the paper varies a value (SET3, SET4, SET6 damping) the preset holds one
#: representative value, noted beside it; sweeps live in :mod:`gyro_ident.paper`.
_PRESET_DATA: dict[str, dict[str, Any]] = {
    # Fig. 3, (24)-(25): non-resonant
    "FIG3": dict(p=0.021, w=0.8, f0=0.0043662, alpha1=2.0, alpha2=2.0, c1=_MU, c2=_MU,
                 omega_z=_MU, j3=1.0, a10=0.009, a20=0.009),
    # Fig. 4, (57)-(58): doubled resonance; τmax = 20000 is about 1.08 s
    "FIG4": dict(sigma1=0.01, sigma2=0.04167, f0=0.0043662, alpha1=1.0, alpha2=1.0,
                 c1=_MU, c2=_MU, omega_z=_MU, j1=0.04, j3=0.96, a10=0.008, a20=0.008,
                 omega1_rad_s=20000.0 / 1.08),
    # Figs. 5-6, (64)-(65); σ1 = -0.004 is the time-history point; τmax 20000 ~ 1.32 s
    "SET1": dict(sigma1=-0.004, sigma2=-0.00333, f0=0.0000011, alpha1=1.42, alpha2=2.174,
                 c1=0.000010127, c2=0.00001, omega_z=0.000131656, j1=0.0769, j3=0.923,
                 a10=0.01, a20=0.01, omega1_rad_s=20000.0 / 1.32),
    # Figs. 7-8 (Case 2, linear)
    "SET2": dict(f0=1e-7, alpha1=0.0, alpha2=0.0, c1=5e-7, c2=5e-7, omega_z=3e-6,
                 j1=0.00826, j3=0.9917),
    # Figs. 9-11 (Case 3); damping varied in the paper, 4e-5 is Fig. 9 curve (4)
    "SET3": dict(f0=4.3662e-7, alpha1=1.0, alpha2=1.0, c1=4e-5, c2=4e-5, omega_z=6e-5,
                 sigma2=0.0, j3=1.0),
    # Fig. 12 (Case 5, Duffing); c1 varied in the paper, 1e-4 is representative
    "SET4": dict(sigma2=-0.0394, f0=4e-6, alpha1=10.0, alpha2=10.0, c1=1e-4, c2=0.000114,
                 omega_z=0.0),
    # Fig. 13, identification by (88)
    "SET5": dict(sigma1=0.0, sigma2=0.0, f0=4.5e-6, alpha1=1.0, alpha2=1.0, c1=0.0005,
                 c2=0.0005, omega_z=0.0008, j3=1.0, a10=0.005, a20=0.005),
    # Fig. 14; σ2 swept and damping varied in the paper, c = 1.2e-4 is curve (3)
    "SET6": dict(sigma1=-1e-5, sigma2=0.0, f0=4.5e-6, alpha1=1.0, alpha2=1.0, c1=1.2e-4,
                 c2=1.2e-4, omega_z=0.0008, j3=1.0),
}

PRESETS: dict[str, GyroParams] = {k: GyroParams(**v) for k, v in _PRESET_DATA.items()}


def preset(name: str) -> GyroParams:
    """Return the paper's parameter set ``name`` (case-insensitive), e.g. ``"SET5"``.

    Raises
    ------
    ParameterError
        If there is no such preset (the message names the closest ones).
    """
    try:
        return PRESETS[name.upper()]
    except KeyError:
        hint = did_you_mean(name, PRESETS, list_known=False)
        known = ", ".join(PRESETS)
        raise ParameterError(f"unknown parameter set {name!r}; "
                             + (f"{hint} (known sets: {known})" if hint
                                else f"known sets: {known}")) from None


#: Keys of a parameter file besides the fields of :class:`GyroParams` (read before it).
_FILE_KEYS: tuple[str, ...] = ("base", "p", "w")


def _validate(model: type[BaseModel], data: dict[str, Any], source: str,
              also_known: tuple[str, ...] = ()) -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as err:
        text = format_validation_error(err, model=model, also_known=also_known)
        raise ParameterError(f"invalid parameters in {source}: {text}") from None


def params_from_mapping(data: dict[str, Any], source: str = "mapping") -> GyroParams:
    """Build parameters from a mapping as read from a TOML/JSON parameter file.

    ``base`` names a preset to start from; physical keys (``Ix``, ``k11``, ...) select
    :class:`PhysicalParams` and conversion by (9).

    Raises
    ------
    ParameterError
        If a key is unknown or a value is invalid; the message names the field (an
        unknown key: and the closest valid ones).
    """
    data = dict(data)
    base = data.pop("base", None)
    if "k11" in data or "Ix" in data:
        if base is not None:
            raise ParameterError(f"{source}: 'base' cannot be combined with physical parameters")
        phys: PhysicalParams = _validate(PhysicalParams, data, source)
        return phys.to_dimensionless()
    if base is not None:
        if not isinstance(base, str):
            raise ParameterError(f"{source}: base must be a preset name, got {base!r}")
        start = preset(base).model_dump()
        if "p" in data:
            start.pop("sigma1")
        if "w" in data:
            start.pop("sigma2")
        start.update(data)
        data = start
    result: GyroParams = _validate(GyroParams, data, source, _FILE_KEYS)
    return result


def load_params(spec: str | Path) -> GyroParams:
    """Load a preset by name (``"SET5"``) or a parameter file (``.toml`` or ``.json``).

    Raises
    ------
    ParameterError
        For an unknown preset, a missing/unreadable file, a syntax error, an unknown key
        or an invalid value. The message names the file and the field, and for a
        misspelt preset name or key the closest valid ones.
    """
    text = str(spec)
    if text.upper() in PRESETS:
        return PRESETS[text.upper()]
    path = Path(text)
    if not path.exists():
        known = ", ".join(PRESETS)
        # a name (no directory, no suffix) close to a preset is a misspelt preset
        hint = "" if path.suffix or len(path.parts) > 1 else did_you_mean(
            text, PRESETS, list_known=False)
        raise ParameterError(
            f"{text!r} is neither a parameter set ({known}) nor an existing file"
            + (f"; {hint}" if hint else "")
        )
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ParameterError(f"cannot read parameter file {path}: {err.strerror}") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw, object_pairs_hook=_unique_keys)
        else:
            data = tomllib.loads(raw.decode("utf-8"))
    except ValueError as err:  # JSON, TOML, UTF-8 errors and a key given twice
        raise ParameterError(f"cannot parse parameter file {path}: "
                             f"{str(err)[:MAX_QUOTED]}") from None
    except RecursionError:
        raise ParameterError(f"cannot parse parameter file {path}: nested too deeply"
                             ) from None
    if not isinstance(data, dict):
        raise ParameterError(f"parameter file {path} must hold a table of keys")
    _numbers_only(data, path)
    return params_from_mapping(data, str(path))


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object's mapping; a key given twice is a ``ValueError`` (json would keep
    the last one silently; TOML refuses it itself)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"key {short_repr(key)} given twice")
        out[key] = value
    return out


def _numbers_only(data: dict[str, Any], path: Path) -> None:
    """Refuse a parameter that is no number (a file's ``true`` or ``"1e-3"``, which
    validation would take as 1.0 and 0.001)."""
    numeric = {*GyroParams.model_fields, *PhysicalParams.model_fields, "p", "w"}
    for key, value in data.items():
        if key in numeric and value is not None and (
                isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ParameterError(f"invalid parameters in {path}: {key}: a number is "
                                 f"expected (got {short_repr(value)})")


class PilotTone(BaseModel):
    """A sense pilot tone fp sin(pp τ + ψp) on the right of (11) (E4): what the readout
    injects and the estimator knows (docs/device-errors.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    amplitude: float = Field(gt=0.0, description="fp, dimensionless torque (as f0)")
    frequency: float = Field(gt=0.0, description="pp = Pp/ω1")
    phase_rad: float = Field(default=0.0, description="ψp, rad")

    @property
    def force(self) -> complex:
        """F = −i fp e^{iψp}: fp sin(pp τ + ψp) = Re[F e^{i pp τ}]."""
        return -1j * self.amplitude * complex(math.cos(self.phase_rad),
                                              math.sin(self.phase_rad))
