"""The estimator's records: configuration, chunk, counters, estimate and per-gyro state.

Everything :func:`gyro_ident.estimator.pipeline.step` takes and returns; all immutable
(frozen pydantic models or frozen dataclasses), so a state object can be kept, compared
and replayed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field, model_validator

from gyro_ident.estimator.demodulation.demod import DemodState
from gyro_ident.estimator.demodulation.kalman import KalmanConfig, KalmanState
from gyro_ident.estimator.device.device_id import DeviceIdState, PilotConfig
from gyro_ident.estimator.filtering.dynamic import DynamicConfig, DynamicState
from gyro_ident.estimator.methods import (
    DEFAULT_OUTPUT_DECIMATION,
    DEFAULT_WINDOW_PERIODS,
    METHODS,
)
from gyro_ident.estimator.records import make_record
from gyro_ident.estimator.warnings import EstimateWarning, WarningConfig
from gyro_ident.params import GyroParams

__all__ = [
    "MAX_PILOT_OFFSET_REL",
    "METHODS",
    "NOT_IN_MESSAGE",
    "Chunk",
    "Estimate",
    "EstimatorConfig",
    "FaultCounters",
    "GyroEstimatorState",
    "Method",
    "Segment",
    "SignalLike",
    "initial_state",
]

Method = Literal["dynamic", "corrected", "87", "88"]  # = METHODS (test)

#: The farthest a sense pilot tone may sit from the drive frequency, relative to p: it
#: probes the sense resonance a few c2 from p (beyond, its lock-in blocks shrink to a few
#: samples and its phasors are no measurement of the sense mode).
MAX_PILOT_OFFSET_REL = 0.1


class EstimatorConfig(BaseModel):
    """Everything the estimator needs for one device."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    params: GyroParams
    window_periods: float = Field(DEFAULT_WINDOW_PERIODS, ge=1.0, le=1e9,
                                  description="boxcar length N, drive periods")
    output_decimation: int = Field(DEFAULT_OUTPUT_DECIMATION, ge=1, le=10**9,
                                   description="publish every k-th block")
    method: Method = Field("dynamic", description="what is published as omega_z")
    coriolis: Literal["linear", "msm"] = Field(
        "linear", description="corrected ωz: −P/2 (exact linear) or P/(σ2−2) as in (61)")
    kalman: KalmanConfig = KalmanConfig.model_validate({})
    dynamic: DynamicConfig = DynamicConfig.model_validate({})
    warnings: WarningConfig = WarningConfig.model_validate({})
    pilot: PilotConfig | None = Field(
        None, description="the readout's sense pilot tone: σ2, c2 (Q) and quadrature "
                          "identified online (docs/device-errors.md); None: assumed")
    drive_locked: bool = Field(
        False, description="the drive is PLL-locked to the gimbal's resonance (pll-agc): the "
                           "chunks' drive_effort gives c1 by (E11)")
    sigma2_assumed_std: float = Field(
        1e-5, ge=0.0, description="without a pilot: the std of the parameters' σ2 that the "
                                  "quadrature_ambiguous test assumes")
    c2_assumed_rel_std: float = Field(
        0.0, ge=0.0, le=1.0, allow_inf_nan=False,
        description="without a pilot: the std of the parameters' c2 relative to its value "
                    "(a datasheet's Q tempco over the temperature range; gyro-sim announces "
                    "its own). The published ωz std adds its effect through (E16), and c2_std "
                    "and q_factor_std are published with it; 0: c2 taken as exact")
    kq_assumed_rel_std: float = Field(
        0.0, ge=0.0, le=1e3, allow_inf_nan=False,
        description="without a pilot: the std of the parameters' quadrature kq relative to "
                    "|kq|; the published ωz std adds its effect through (E16); 0: exact")
    quadrature_tol_rel: float = Field(
        0.01, gt=0.0, description="quadrature_ambiguous when that σ2 error moves more than "
                                  "this × |ωz| (and more than 3 std) of quadrature into ωz")
    max_chunk_samples: int = Field(50_000_000, ge=1)
    time_tolerance: float = Field(1e-3, gt=0.0, description="t0 continuity, in samples")

    @model_validator(mode="after")
    def _pilot_near_the_drive(self) -> EstimatorConfig:
        if self.pilot is not None:
            pp, p = self.pilot.tone.frequency, self.params.p
            if not 0.0 < abs(pp / p - 1.0) <= MAX_PILOT_OFFSET_REL * (1.0 + 1e-12):
                raise ValueError(
                    f"pilot frequency pp = {pp:g} with the drive at p = {p:g}: the pilot "
                    f"belongs a few c2 from p, within {MAX_PILOT_OFFSET_REL:.0%} of it "
                    "and not on it")
        return self


class Chunk(BaseModel):
    """A chunk of samples (the offline form of the wire's ``SignalChunk``)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    gyro_id: str
    seq: int
    t0: float
    dt: float
    time_unit: str
    drive: Any
    sense: Any
    p: float | None = Field(default=None, gt=0.0,
                            description="the chunk's drive frequency ratio (a PLL moves it; "
                                        "None: the parameters')")
    drive_effort: float | None = Field(default=None,
                                       description="the AGC's drive-force amplitude f")


class SignalLike(Protocol):
    """What :func:`step` reads from a chunk (``gyro_ident.protocol.wire.SignalChunk`` fits)."""

    @property
    def seq(self) -> int: ...
    @property
    def t0(self) -> float: ...
    @property
    def dt(self) -> float: ...
    @property
    def time_unit(self) -> str: ...
    @property
    def drive(self) -> Any: ...
    @property
    def sense(self) -> Any: ...


class FaultCounters(BaseModel):
    """Chunk classes (each received chunk counted once) and stream events."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    received: int = 0
    accepted: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    nonfinite: int = 0
    bad_length: int = 0
    bad_time: int = 0
    gaps: int = 0
    missing: int = 0
    time_jumps: int = 0
    rate_changes: int = 0
    restarts: int = 0
    resets: int = 0
    kalman_jumps: int = 0
    estimates: int = 0
    samples: int = 0

    def bump(self, **inc: int) -> FaultCounters:
        """A copy with the named counters increased (``model_copy(update=...)`` without
        its generic path: once or more per chunk)."""
        values = self.__dict__.copy()
        for k, v in inc.items():
            values[k] += v  # a KeyError for a name that is no counter
        new = FaultCounters.__new__(FaultCounters)
        _set = object.__setattr__
        _set(new, "__dict__", values)
        _set(new, "__pydantic_fields_set__", self.__pydantic_fields_set__ | inc.keys())
        _set(new, "__pydantic_extra__", None)
        _set(new, "__pydantic_private__", None)
        return new

    @property
    def rejected(self) -> int:
        """Chunks dropped for bad content or order."""
        return self.duplicate + self.out_of_order + self.nonfinite + self.bad_length + self.bad_time


@dataclass(frozen=True)
class Estimate:
    """One published estimate; the first fields map 1:1 to ``RateMessage``.

    A plain frozen dataclass, not a pydantic model: one is made per output block, and
    every field is computed by the estimator as a value of its declared type, so
    validation would only cost time (the wire message, ``RateMessage``, validates).
    The estimator makes its records with :meth:`from_values` (one mapping, no per-field
    ``__init__`` work); its fields live in the instance ``__dict__`` for that reason.
    """

    gyro_id: str
    seq: int
    t: float
    omega_z: float
    omega_z_rad_s: float | None
    omega_z_std: float
    a1: float
    a2: float
    psi1: float
    psi2: float
    sigma2_est: float
    method: str
    warnings: list[EstimateWarning]
    time_unit: Literal["s", "tau"]
    omega_z_88: float
    omega_z_87: float
    omega_z_corrected: float
    omega_z_raw: float
    omega_z_88_minus_corrected: float  # ω88 − ωcorrected
    domega_dsigma2: float  # d(ω88)/dσ2 of the device at the operating point
    window_start_seq: int
    n_samples: int
    kalman_reset: bool
    # not in RateMessage
    tau: float
    bias_88_rel: float  # (ω88 − ωcorrected)/|ωcorrected|
    domega_corr_dsigma2: float  # ∂ωcorrected/∂σ2 at fixed measurements
    segment_seq_first: int
    # device errors (RateMessage; estimator/device/device_id.py), set after the estimate is made
    quadrature: float | None = None
    quadrature_std: float | None = None
    c2_est: float | None = None
    c2_std: float | None = None
    q_factor: float | None = None
    q_factor_std: float | None = None
    sense_model: Literal["pilot", "assumed"] | None = None
    c1_est: float | None = None

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> Estimate:
        """The record holding ``values``: every field, each of its declared type (not
        checked: the estimator's own records; ``values`` becomes the record's storage)."""
        return make_record(cls, values)

    def rate_fields(self) -> dict[str, Any]:
        """The ``RateMessage`` fields as a JSON-ready mapping."""
        data = self.__dict__.copy()
        for name in NOT_IN_MESSAGE:
            del data[name]
        data["warnings"] = [w.as_dict() for w in self.warnings]
        return data


#: The record fields that are not ``RateMessage`` fields.
NOT_IN_MESSAGE = ("tau", "bias_88_rel", "domega_corr_dsigma2", "segment_seq_first")


@dataclass(frozen=True)
class Segment:
    """A contiguous run of accepted chunks."""

    seq_first: int
    dtau: float
    prm: GyroParams  # device with the stream's p and ω1
    demod: DemodState
    window_seq_first: int  # chunk in which the pending block started
    kalman: KalmanState | None = None
    dynamic: DynamicState | None = None
    blocks_seen: int = 0
    device: DeviceIdState | None = None  # the pilot stage (EstimatorConfig.pilot)


@dataclass(frozen=True)
class GyroEstimatorState:
    """Everything one gyro's estimator carries between chunks."""

    gyro_id: str
    last_seq: int | None = None
    next_tau: float | None = None
    dtau: float | None = None
    segment: Segment | None = None
    counters: FaultCounters = field(default_factory=FaultCounters)
    recent: Sequence[Estimate] = ()  # the estimates of the last chunk that completed any
    last_p: float | None = None  # drive frequency of the last accepted chunk
    logged: frozenset[str] = frozenset()
    # (ωz, σ2) of the last jump-risk computation, its result, blocks since
    fold_cache: tuple[tuple[float, float], tuple[bool, float], int] | None = None


    @property
    def last(self) -> Estimate | None:
        """The last estimate published (None before the first)."""
        return self.recent[-1] if self.recent else None


def initial_state(gyro_id: str) -> GyroEstimatorState:
    """The state of a gyro that no chunk has reached yet."""
    return GyroEstimatorState(gyro_id=gyro_id)
