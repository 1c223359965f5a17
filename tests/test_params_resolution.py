"""How gyro-estimator builds a gyro's configuration from the simulator's ParamsMessage
(gyro_ident/nodes/params_resolution.py): the device's Brownian θ1 (E5) becomes the
dynamic filter's process noise (D12) unless the command line gives one."""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from gyro_ident.nodes.params_resolution import ParamsResolver
from gyro_ident.params import preset


def _resolver(session: zenoh.Session, fields: dict[str, object]) -> ParamsResolver:
    return ParamsResolver(session, fields, None, 1.0, 1.0, lambda _g: True)


def test_thermal_variance_of_the_simulator_reaches_the_filter(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    s = zenoh_session("--listen", loopback_endpoint)
    prm = preset("SET5")
    told = _resolver(s, {}).config(prm, thermal_variance_rad2=2e-14)
    assert told.dynamic.thermal_variance_rad2 == 2e-14
    assert _resolver(s, {}).config(prm).dynamic.thermal_variance_rad2 == 0.0
    # the command line wins, and keeps its other dynamic options
    given = _resolver(s, {"dynamic": {"thermal_variance_rad2": 5e-15,
                                      "bandwidths_over_mech": (1.0, 8.0)}})
    cfg = given.config(prm, thermal_variance_rad2=2e-14)
    assert cfg.dynamic.thermal_variance_rad2 == 5e-15
    assert cfg.dynamic.bandwidths_over_mech == (1.0, 8.0)
