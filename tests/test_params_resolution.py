"""How gyro-estimator builds a gyro's configuration from the simulator's ParamsMessage
(gyro_ident/nodes/params_resolution.py): the device's Brownian θ1 (E5) becomes the
dynamic filter's process noise (D12), and its stated c2 spread the std of the c2 a
pilot-less estimate holds (E16), unless the command line gives them."""

from __future__ import annotations

import math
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


def test_c2_tolerance_of_the_simulator_becomes_the_assumed_std(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    s = zenoh_session("--listen", loopback_endpoint)
    prm = preset("SET5")
    told = _resolver(s, {}).config(prm, c2_tolerance_rel=0.12)
    assert told.c2_assumed_rel_std == 0.12 / math.sqrt(3.0)  # uniform within ±0.12
    assert _resolver(s, {}).config(prm).c2_assumed_rel_std == 0.0
    given = _resolver(s, {"c2_assumed_rel_std": 0.01}).config(prm, c2_tolerance_rel=0.12)
    assert given.c2_assumed_rel_std == 0.01  # the command line wins


def test_the_command_lines_defaults_leave_the_simulators_statements(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    """gyro-estimator without device options hands the resolver only what was set, so a
    simulator's θ1 and c2 spread reach the filter (a full dump of the defaults, θ1 = 0 and
    c2 exact, had silently overridden them); given options still win."""
    from gyro_ident.cli.estimator import build_parser, build_settings

    s = zenoh_session("--listen", loopback_endpoint)
    prm = preset("SET5")
    plain = build_settings(build_parser().parse_args(["--listen", "tcp/127.0.0.1:0"]))
    cfg = _resolver(s, plain.config).config(prm, thermal_variance_rad2=2e-14,
                                            c2_tolerance_rel=0.06)
    assert cfg.dynamic.thermal_variance_rad2 == 2e-14
    assert cfg.c2_assumed_rel_std == 0.06 / math.sqrt(3.0)
    given = build_settings(build_parser().parse_args([
        "--listen", "tcp/127.0.0.1:0", "--thermal-variance", "5e-15", "--c2-tolerance", "0"]))
    cfg = _resolver(s, given.config).config(prm, thermal_variance_rad2=2e-14,
                                            c2_tolerance_rel=0.06)
    assert cfg.dynamic.thermal_variance_rad2 == 5e-15
    assert cfg.c2_assumed_rel_std == 0.0


def test_error_replies_do_not_crowd_out_the_simulators_model(
        zenoh_session: Callable[..., zenoh.Session], loopback_endpoint: str) -> None:
    """An error reply is not signed: 20 of them from a rogue queryable before the
    simulator's model must not take the reply slots (16), so the model is applied."""
    from gyro_ident.estimator.state import initial_state
    from gyro_ident.nodes.params_resolution import ParamsEvent
    from gyro_ident.nodes.stepping import GyroBook
    from gyro_ident.protocol.messages import ParamsMessage

    s = zenoh_session("--listen", loopback_endpoint)
    res = _resolver(s, {})
    g = GyroBook(gyro_id="g1", state=initial_state("g1"))
    prm = preset("SET5")
    msg = ParamsMessage(gyro_id="g1", params=prm, p=prm.p, engine="full", time_unit="tau",
                        dt=0.314, samples_per_period=20.0, chunk=1000, dtype="float64",
                        omega_z_profile=f"const:{prm.omega_z}", realtime=False, node="sim")
    for k in range(20):
        assert not res.apply(ParamsEvent("g1", error="rogue", replier=f"r{k}"), g)
    assert not res.apply(ParamsEvent("g1", message=msg, replier="sim"), g)
    assert res.apply(ParamsEvent("g1", done=True), g)
    assert g.config is not None
