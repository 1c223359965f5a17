"""The estimator configuration of one gyro: the options, the device model, and what its
simulator or recording states about the device (pure).

Precedence, field by field: what the options set wins; where they say nothing, the
statement applies (a :class:`~gyro_ident.protocol.messages.ParamsMessage`'s pilot tone,
drive electronics, Brownian θ1 (E5) and c2 spread); the rest are the
:class:`~gyro_ident.estimator.pipeline.EstimatorConfig` defaults. ``gyro-estimator``
(per gyro, from its parameters reply) and ``gyro-ident estimate`` (per recorded gyro)
both build their configurations here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gyro_ident.estimator.device.quadrature import uniform_std
from gyro_ident.estimator.filtering.dynamic import with_thermal
from gyro_ident.estimator.pipeline import EstimatorConfig
from gyro_ident.params import GyroParams, PilotTone

__all__ = ["DeviceStatement", "estimator_config"]


@dataclass(frozen=True)
class DeviceStatement:
    """What a simulator (or a recording of it) states about a device beside its model.

    Attributes
    ----------
    pilot
        The sense pilot tone it injects, if any.
    drive_locked
        Its drive runs PLL/AGC (``ParamsMessage.drive_mode == "pll-agc"``).
    thermal_variance_rad2
        The Brownian θ1 of its device (E5), if stated.
    c2_tolerance_rel
        The half-width of its c2 spread (relative), if stated.
    """

    pilot: PilotTone | None = None
    drive_locked: bool = False
    thermal_variance_rad2: float | None = None
    c2_tolerance_rel: float | None = None


def estimator_config(options: Mapping[str, Any], prm: GyroParams,
                     stated: DeviceStatement | None = None) -> EstimatorConfig:
    """The configuration of a gyro of model ``prm``.

    Parameters
    ----------
    options
        :class:`~gyro_ident.estimator.pipeline.EstimatorConfig` fields the user set
        (without ``params``).
    prm
        The device model.
    stated
        What the device's simulator states (None: nothing).

    Returns
    -------
    EstimatorConfig
        ``options`` with ``params``, and the statement where the options say nothing: the
        c2 spread as the assumed c2 std (a uniform spread's std), the pilot tone, a locked
        drive, θ1 as the dynamic filter's process noise (D12).

    Raises
    ------
    pydantic.ValidationError
        If the fields do not make a valid configuration.
    """
    s = stated or DeviceStatement()
    fields = {**options, "params": prm}
    if s.c2_tolerance_rel is not None and "c2_assumed_rel_std" not in fields:
        fields["c2_assumed_rel_std"] = uniform_std(s.c2_tolerance_rel)
    if s.pilot is not None and fields.get("pilot") is None:
        fields["pilot"] = {"tone": s.pilot}
    if s.drive_locked:
        fields["drive_locked"] = True
    dynamic = with_thermal(fields.get("dynamic"), s.thermal_variance_rad2)
    if dynamic is not None:
        fields["dynamic"] = dynamic
    return EstimatorConfig.model_validate(fields)
