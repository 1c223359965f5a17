"""JSON messages exchanged by gyro-ident nodes (pydantic v2; pure: no Zenoh).

Every message is frozen, forbids unknown fields, rejects NaN/Inf, and carries
``schema_version`` (:data:`MESSAGE_SCHEMA_VERSION`; :class:`RateMessage`:
:data:`RATE_SCHEMA_VERSION`; :class:`RateBatch`: :data:`RATE_BATCH_SCHEMA_VERSION`). Serialise with
``msg.model_dump_json()`` (bytes: :func:`to_json_bytes`), parse with
``Model.model_validate_json(data)``. Topics (see :mod:`gyro_ident.protocol.wire` for the keys):

=====================  ===========================  =======================================
message                key                          publisher
=====================  ===========================  =======================================
:class:`TruthMessage`  ``gyro/<id>/truth``          gyro-sim, one per signal chunk
:class:`ParamsMessage` ``gyro/<id>/params`` (query) gyro-sim queryable reply
:class:`SimStatus`     ``gyro/sim/<node>/status``   gyro-sim, about once a second and at end
:class:`RateBatch`     ``gyro/<id>/rates``          gyro-estimator, one per chunk with estimates
:class:`RateMessage`   ``gyro/<id>/rate``           gyro-estimator ``--per-estimate-rate`` (and
                                                    the ``rate/last`` query); a batch's rows
:class:`EstimatorStatus` ``gyro/<id>/status``       gyro-estimator
:class:`EstimatorNodeStatus` ``gyro/estimator/<node>/status`` gyro-estimator
=====================  ===========================  =======================================

The JSON schemas in ``docs/schemas/`` are generated from these models:
``python -m gyro_ident.protocol.messages --write-schemas docs/schemas``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from gyro_ident.params import GyroParams, PilotTone
from gyro_ident.protocol.auth import AUTH_FAULT_KINDS
from gyro_ident.protocol.keys import validate_gyro_id
from gyro_ident.protocol.wire import FAULT_KINDS

__all__ = [
    "ALL_FAULT_KINDS",
    "FLEET_FAULT_KINDS",
    "MAX_BATCH_RATES",
    "MESSAGES",
    "MESSAGE_SCHEMA_VERSION",
    "NODE_FAULT_KINDS",
    "NODE_LEVEL_FAULT_KINDS",
    "RATE_BATCH_SCHEMA_VERSION",
    "RATE_SCHEMA_VERSION",
    "STREAM_FAULT_KINDS",
    "EstimatorNodeStatus",
    "EstimatorStatus",
    "ParamsMessage",
    "RateBatch",
    "RateMessage",
    "RateWarning",
    "SimStatus",
    "TruthMessage",
    "schema_texts",
    "to_json_bytes",
    "write_schemas",
]

#: Version of every JSON message below but :class:`RateMessage` and :class:`RateBatch`;
#: bump on an incompatible change.
MESSAGE_SCHEMA_VERSION = 1
#: Version of :class:`RateMessage`. Version 2 carries ω88 − ωcorrected as
#: ``omega_z_88_minus_corrected``; a version-1 message (the same value under the name
#: ``sigma2_bias``, the code of a warning whose value is a ratio) is still read, as
#: version 2.
RATE_SCHEMA_VERSION = 2
#: Version of :class:`RateBatch` (its rows are :class:`RateMessage` of
#: :data:`RATE_SCHEMA_VERSION`).
RATE_BATCH_SCHEMA_VERSION = 1
#: Most estimates one :class:`RateBatch` carries (a producer splits a longer run).
MAX_BATCH_RATES = 1024

#: Stream-level faults and events the estimator's per-gyro state machine counts
#: (:class:`gyro_ident.estimator.pipeline.FaultCounters` without ``received``,
#: ``accepted``, ``estimates``, ``samples``; ``gap`` and ``rate_change`` repeat
#: ``gaps`` and ``rate_changes``). Every status carries all of them, zeros included.
STREAM_FAULT_KINDS: tuple[str, ...] = (
    "duplicate", "out_of_order", "nonfinite", "bad_length", "bad_time", "gaps", "missing",
    "time_jumps", "rate_changes", "restarts", "resets", "kalman_jumps", "gap", "rate_change",
)

#: Faults the estimator node counts per gyro (present once they happened): see
#: ``docs/wire-format.md`` for the meaning of each.
NODE_FAULT_KINDS: tuple[str, ...] = (
    "overflow", "params_unavailable", "params_conflict", "params_unauthenticated",
    "no_params", "internal_error",
    "encode_error", "nonfinite_output", "publish_error", "takeover", "implausible_seq",
    "conflicting_sources",
)

#: The node statuses of other fleet members a keyed fleet member refuses
#: (:mod:`gyro_ident.nodes.fleet`): not verifying under the fleet key, or replayed.
FLEET_FAULT_KINDS: tuple[str, ...] = ("fleet_unauthenticated", "fleet_replayed")

#: Refusals the estimator node counts for no particular gyro, on its node status
#: (:class:`EstimatorNodeStatus` on ``gyro/estimator/<node>/status``).
NODE_LEVEL_FAULT_KINDS: tuple[str, ...] = (
    "bad_key", "overflow", "not_served", "gyro_limit", "evicted", *AUTH_FAULT_KINDS,
    "unsigned_accepted", *FLEET_FAULT_KINDS, "internal_error", *FAULT_KINDS)

#: Every fault kind an EstimatorStatus may count (decode kinds, stream kinds, node kinds).
ALL_FAULT_KINDS: tuple[str, ...] = tuple(dict.fromkeys(
    FAULT_KINDS + STREAM_FAULT_KINDS + NODE_FAULT_KINDS))

GyroId = Annotated[str, AfterValidator(validate_gyro_id),
                   Field(description="gyro id: 1-64 letters, digits, '_' or '-'")]
TimeUnit = Literal["s", "tau"]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class _Message(_Frozen):
    schema_version: Literal[1] = Field(
        default=1, description="message schema version (MESSAGE_SCHEMA_VERSION)"
    )


class TruthMessage(_Message):
    """Simulator ground truth for one signal chunk (same ``seq``), on ``gyro/<id>/truth``."""

    gyro_id: GyroId
    seq: int = Field(..., ge=0, description="sequence number of the signal chunk")
    t: float = Field(..., description="time of the chunk's first sample (time_unit)")
    time_unit: TimeUnit
    dt: float = Field(..., gt=0.0, description="sample interval (time_unit)")
    count: int = Field(..., ge=1, description="samples in the chunk")
    omega_z: float = Field(..., description="true ωz = Ωz/ω1 at the first sample")
    omega_z_mean: float = Field(..., description="true ωz averaged over the chunk")
    omega_z_rad_s: float | None = Field(
        default=None, description="true Ωz at the first sample, rad/s"
    )
    omega_z_mean_rad_s: float | None = Field(default=None, description="chunk mean of Ωz, rad/s")
    sigma2: float = Field(..., description="sense detuning σ2 in force at the first sample")
    sigma2_mean: float = Field(..., description="σ2 averaged over the chunk")
    drive_frequency: float | None = Field(
        default=None, description="drive frequency ratio p in force, chunk mean (the wire's p)")
    drive_effort: float | None = Field(
        default=None, description="drive amplitude f, chunk mean: the AGC effort (f0 open loop)")
    c1: float | None = Field(default=None, description="gimbal damping c1 in force, chunk mean")
    c2: float | None = Field(default=None, description="plate damping c2 in force, chunk mean")
    q_factor: float | None = Field(default=None, description="sense quality factor w/c2")
    drive_detuning: float | None = Field(
        default=None, description="drive-mode detuning ε1 (E1) in force, chunk mean")
    temperature_k: float | None = Field(default=None, description="temperature, K, chunk mean")
    quadrature: float | None = Field(
        default=None, description="equivalent quadrature rate kq/((1−j4)p) (E8), dimensionless")
    quadrature_rad_s: float | None = Field(
        default=None, description="equivalent quadrature rate (E8), rad/s")


class ParamsMessage(_Message):
    """Reply of the queryable ``gyro/<id>/params``: the device and the simulation settings."""

    gyro_id: GyroId
    params: GyroParams = Field(..., description="dimensionless parameters (9) of the device")
    p: float = Field(..., gt=0.0, description="drive frequency ratio p = 1 + σ1 (26)")
    omega1_rad_s: float | None = Field(default=None, gt=0.0, description="ω1 in rad/s if known")
    engine: Literal["full", "msm"]
    time_unit: TimeUnit
    dt: float = Field(..., gt=0.0, description="sample interval (time_unit)")
    fs_hz: float | None = Field(
        default=None, gt=0.0, description="sample rate in Hz if ω1 is known"
    )
    samples_per_period: float = Field(..., gt=0.0, description="samples per drive period 2π/p")
    chunk: int = Field(..., ge=1, description="samples per signal chunk")
    dtype: Literal["float32", "float64"]
    seed: int | None = None
    omega_z_profile: str = Field(..., description="ωz profile specification")
    noise: dict[str, float | int | None] = Field(
        default_factory=dict, description="noise settings of the simulator"
    )
    realtime: bool = Field(..., description="paced at real time (else as fast as possible)")
    node: str = Field(..., description="name of the simulator node")
    stream_epoch: int | None = Field(
        default=None, ge=1, lt=1 << 64,
        description="stream_epoch of the signal chunks this publisher sends (wire v2)")
    pilot: PilotTone | None = Field(
        default=None, description="the sense pilot tone fp sin(pp τ + ψp) on (11) (E4), "
                                  "τ from the stream's t = 0; None: no pilot")
    drive_mode: Literal["open-loop", "pll-agc"] | None = Field(
        default=None, description="the drive electronics (E7): with pll-agc the chunks' "
                                  "drive_effort is the AGC's force at PLL lock, so the "
                                  "estimator follows c1 by (E11)")
    thermal_variance_rad2: float | None = Field(
        default=None, ge=0.0, le=1.0, allow_inf_nan=False,
        description="θ1 = kB T/k11 of the simulated Brownian force noise (E5), rad², at "
                    "its reference temperature: the dynamic estimator takes it as process "
                    "noise on the sense envelope (D12); None: no Brownian noise")
    c2_tolerance_rel: float | None = Field(
        default=None, ge=0.0, le=1.0, allow_inf_nan=False,
        description="largest |c2/c2_nominal − 1| over the device's temperature range (a "
                    "datasheet's Q tempco × range; gyro-sim: over its temperature "
                    "profile): an estimator without a pilot tone takes it as a uniform "
                    "±range of the c2 it holds, std range/√3 (E16); None: c2 constant")

    def device(self) -> GyroParams:
        """The device, with the message's ω1."""
        prm = self.params
        if self.omega1_rad_s is not None and prm.omega1_rad_s != self.omega1_rad_s:
            prm = prm.replace(omega1_rad_s=self.omega1_rad_s)
        return prm


class SimStatus(_Message):
    """Simulator node health, on ``gyro/sim/<node>/status``."""

    node: str
    state: Literal["running", "finished", "stopped"]
    gyro_ids: list[GyroId]
    chunks_published: int = Field(..., ge=0, description="signal chunks, all gyros")
    samples_published: int = Field(..., ge=0, description="samples per channel, all gyros")
    last_seq: int | None = Field(
        default=None, ge=0, description="sequence number of the last chunk"
    )
    t_sim: float = Field(..., description="simulated time reached (time_unit)")
    time_unit: TimeUnit
    wall_elapsed_s: float = Field(..., ge=0.0)
    realtime: bool
    realtime_factor: float | None = Field(
        None, ge=0.0, description="simulated seconds per wall second (None without ω1)"
    )
    lag_s: float | None = Field(default=None, description="realtime mode: how far behind schedule")


class RateWarning(BaseModel):
    """One warning attached to a rate estimate."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    code: str = Field(..., description="machine-readable code, e.g. 'sigma2_bias'")
    severity: Literal["info", "warning", "error"]
    message: str
    value: float | None = Field(
        default=None,
        description="the value that triggered the warning, as its code defines it "
                    "(docs/estimator.md); sigma2_bias: the relative (88) bias "
                    "(omega_z_88 − ωz)/|ωz|, a ratio (−0.55: (88) reads 55 % low), not the "
                    "absolute difference omega_z_88_minus_corrected")


#: The version-1 name of ``RateMessage.omega_z_88_minus_corrected``.
_V1_DIFFERENCE = "sigma2_bias"


class RateMessage(_Frozen):
    """Angular-rate estimate, on ``gyro/<id>/rate``."""

    schema_version: Literal[2] = Field(
        default=2, description="rate message schema version (RATE_SCHEMA_VERSION); a "
                               "version-1 message is read as version 2")
    gyro_id: GyroId
    seq: int = Field(..., ge=0, description="seq of the last signal chunk in the estimate")
    t: float = Field(..., description="time of the estimate (s, or τ when ω1 is unknown)")
    time_unit: TimeUnit = "s"
    omega_z: float = Field(..., description="published ωz (dimensionless)")
    omega_z_rad_s: float | None = Field(
        default=None, description="published Ωz, rad/s, if ω1 known"
    )
    omega_z_std: float = Field(..., ge=0.0, description="standard deviation of omega_z")
    a1: float = Field(..., description="drive amplitude a1")
    a2: float = Field(..., description="sense amplitude a2")
    psi1: float = Field(..., description="drive phase lag Ψ1 (59), rad")
    psi2: float = Field(..., description="sense phase lag Ψ2 (59), rad")
    sigma2_est: float | None = Field(default=None, description="estimated sense detuning σ2")
    method: str = Field(..., description="what produced omega_z, e.g. '88', '87', "
                                         "'corrected', 'kalman'")
    warnings: list[RateWarning] = Field(default_factory=list)
    omega_z_88: float | None = Field(default=None, description="ωz by (88)")
    omega_z_87: float | None = Field(default=None, description="ωz by (87)")
    omega_z_corrected: float | None = Field(default=None, description="ωz corrected for σ2")
    omega_z_raw: float | None = Field(
        default=None, description="unfiltered ωz before the Kalman filter"
    )
    omega_z_88_minus_corrected: float | None = Field(
        default=None, description="omega_z_88 − omega_z_corrected, dimensionless as both (× ω1 "
                                  "for rad/s): how far σ2 biases (88); the warning "
                                  "sigma2_bias carries the relative bias")
    domega_dsigma2: float | None = Field(default=None, description="∂ωz/∂σ2 at the operating point")
    window_start_seq: int | None = Field(
        default=None, ge=0, description="first chunk in the window"
    )
    n_samples: int | None = Field(default=None, ge=0, description="samples behind this estimate")
    kalman_reset: bool | None = Field(default=None, description="filter re-initialised here")
    quadrature: float | None = Field(
        default=None, description="quadrature separated by phase (E12): the equivalent rate "
                                  "kq/((1−j4)p) (E8), dimensionless (× ω1 for rad/s)")
    quadrature_std: float | None = Field(default=None, ge=0.0,
                                         description="standard deviation of quadrature")
    c2_est: float | None = Field(default=None, description="sense damping c2 in use: from the "
                                 "pilot tone (E10), or the parameters' (sense_model)")
    c2_std: float | None = Field(default=None, ge=0.0, description="standard deviation of c2_est")
    q_factor: float | None = Field(default=None, description="sense quality factor (1+σ2)/c2")
    q_factor_std: float | None = Field(default=None, ge=0.0,
                                       description="standard deviation of q_factor")
    c1_est: float | None = Field(
        default=None, description="gimbal damping c1 from the AGC effort at PLL lock (E11); "
                                  "null without a PLL/AGC drive")
    sense_model: Literal["pilot", "assumed"] | None = Field(
        default=None, description="how σ2, c2 (and so quadrature vs rate) are known: "
                                  "identified from a pilot tone, or assumed from the parameters")
    age_s: float | None = Field(
        default=None, ge=0.0,
        description="only in gyro/<id>/rate/last replies: seconds since it was published")

    @model_validator(mode="before")
    @classmethod
    def _read_version_1(cls, data: Any) -> Any:
        """A version-1 message as version 2: its ``sigma2_bias`` is
        ``omega_z_88_minus_corrected``."""
        if not isinstance(data, dict):
            return data
        version = data.get("schema_version")
        if type(version) is not int or version != 1:
            return data
        data = dict(data)
        if "omega_z_88_minus_corrected" in data:
            raise ValueError("omega_z_88_minus_corrected: not a version-1 field (version 1 "
                             f"names it {_V1_DIFFERENCE})")
        if _V1_DIFFERENCE in data:
            data["omega_z_88_minus_corrected"] = data.pop(_V1_DIFFERENCE)
        data["schema_version"] = RATE_SCHEMA_VERSION
        return data


class RateBatch(_Frozen):
    """The estimates of one gyro that one signal chunk completed, oldest first, on
    ``gyro/<id>/rates``.

    Each row is a :class:`RateMessage` (a row without ``schema_version`` is of
    :data:`RATE_SCHEMA_VERSION`), of the batch's gyro.
    """

    schema_version: Literal[1] = Field(
        default=1, description="rate batch schema version (RATE_BATCH_SCHEMA_VERSION)")
    gyro_id: GyroId
    rates: list[RateMessage] = Field(
        ..., min_length=1, max_length=MAX_BATCH_RATES,
        description="the estimates, oldest first (RateMessage rows of the batch's gyro)")

    @model_validator(mode="after")
    def _one_gyro(self) -> RateBatch:
        for row in self.rates:
            if row.gyro_id != self.gyro_id:
                raise ValueError(f"rates: a row of gyro {row.gyro_id!r} in the batch of "
                                 f"{self.gyro_id!r}")
        return self


class EstimatorStatus(_Message):
    """Estimator health for one gyro, on ``gyro/<id>/status``."""

    gyro_id: GyroId
    node: str
    state: str = Field(..., description="state of the per-gyro state machine")
    chunks_ok: int = Field(..., ge=0)
    samples_ok: int = Field(default=0, ge=0)
    estimates_published: int = Field(default=0, ge=0)
    last_seq: int | None = Field(default=None, ge=0)
    faults: dict[str, int] = Field(
        default_factory=dict,
        description="count per fault kind (ALL_FAULT_KINDS, listed in x-fault-kinds): "
                    "decode kinds, stream kinds (always present) and node kinds",
        json_schema_extra={"x-fault-kinds": list(ALL_FAULT_KINDS)},
    )
    last_fault: str | None = Field(default=None, description="message of the most recent fault")
    uptime_s: float = Field(default=0.0, ge=0.0)


class EstimatorNodeStatus(_Message):
    """Estimator node health, on ``gyro/estimator/<node>/status`` (every status period)."""

    node: str
    state: Literal["running", "stopped"]
    gyros_served: int = Field(..., ge=0, description="gyros with per-gyro state")
    gyros_parked: int = Field(default=0, ge=0, description="gyros released to another node")
    faults: dict[str, int] = Field(
        default_factory=dict,
        description="refusals for no particular gyro (NODE_LEVEL_FAULT_KINDS, listed in "
                    "x-fault-kinds)",
        json_schema_extra={"x-fault-kinds": list(NODE_LEVEL_FAULT_KINDS)},
    )
    uptime_s: float = Field(default=0.0, ge=0.0)


#: Schema file name (without .json) -> model.
MESSAGES: dict[str, type[BaseModel]] = {
    "truth": TruthMessage,
    "params": ParamsMessage,
    "sim_status": SimStatus,
    "rate": RateMessage,
    "rate_batch": RateBatch,
    "estimator_status": EstimatorStatus,
    "estimator_node_status": EstimatorNodeStatus,
}



def to_json_bytes(message: BaseModel) -> bytes:
    """Compact UTF-8 JSON of ``message``."""
    return message.model_dump_json().encode("utf-8")


def schema_texts() -> dict[str, str]:
    """File name -> JSON schema text of every message (as written by :func:`write_schemas`)."""
    out: dict[str, str] = {}
    for name, model in MESSAGES.items():
        schema: dict[str, Any] = model.model_json_schema(mode="serialization")
        schema["$id"] = f"gyro-ident/{name}.json"
        out[f"{name}.json"] = json.dumps(schema, indent=2, sort_keys=True,
                                         ensure_ascii=False) + "\n"
    return out


def write_schemas(directory: str | Path) -> list[Path]:
    """Write one JSON schema file per message into ``directory``; returns the paths."""
    target = Path(directory)
    target.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in schema_texts().items():
        path = target / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gyro_ident.protocol.messages --write-schemas DIR``."""
    parser = argparse.ArgumentParser(prog="python -m gyro_ident.protocol.messages")
    parser.add_argument("--write-schemas", metavar="DIR", required=True,
                        help="directory to write the JSON schemas into")
    args = parser.parse_args(argv)
    for path in write_schemas(args.write_schemas):
        sys.stdout.write(f"{path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
