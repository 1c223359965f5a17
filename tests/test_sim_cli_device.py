"""gyro-sim's device-error options (docs/device-errors.md): plan building and refusals."""

from __future__ import annotations

import math

import pytest

from gyro_ident.params import preset
from gyro_ident.sim.device_errors import quadrature_rate
from sim_node import cli
from sim_node.node import truth_message


def _plan(*argv: str) -> cli.Plan:
    return cli.build_plan(cli.build_parser().parse_args(["--listen", "tcp/127.0.0.1:0", *argv]))


def test_options_reach_the_simulation_settings() -> None:
    plan = _plan("--params", "SET1", "--fs", "20x", "--quadrature-rate", "1.745",
                 "--k11", "2e-6", "--temperature", "320", "--pilot-amplitude", "2e-7",
                 "--pilot-frequency", "1.003", "--drive", "pll-agc", "--agc-setpoint", "0.01",
                 "--temperature-profile", "ramp:0,0,1,10", "--dc2-dT=-4e-3",
                 "--ddrive-dT", "1e-6")
    sim = plan.simulations["g1"]
    cfg = sim.config
    prm = cfg.params
    assert quadrature_rate(prm) * prm.omega1_rad_s == pytest.approx(1.745, rel=1e-12)  # (E8)
    assert cfg.brownian is not None and cfg.brownian.k11_n_m_rad == 2e-6
    assert cfg.brownian.temperature_k == 320.0
    # the estimator is told θ1 = kB T/k11 (E5) (its process noise (D12))
    msg = plan.params_messages["g1"]
    assert msg.thermal_variance_rad2 == pytest.approx(1.380649e-23 * 320.0 / 2e-6, rel=1e-12)
    assert _plan("--params", "SET1").params_messages["g1"].thermal_variance_rad2 is None
    assert cfg.pilot is not None and cfg.pilot.frequency == 1.003
    assert cfg.drive.mode == "pll-agc" and cfg.drive.amplitude_setpoint == 0.01
    assert cfg.temperature is not None and cfg.temperature.c2_per_k == -4e-3
    # c2's spread over the profile, as a datasheet's tempco × range: 4e-3/K × 10 K
    assert msg.c2_tolerance_rel == pytest.approx(0.04, rel=1e-12)
    assert _plan("--params", "SET1").params_messages["g1"].c2_tolerance_rel is None
    sine = _plan("--params", "SET1", "--temperature-profile", "sine:5,3,1", "--dc2-dT",
                 "1e-3").params_messages["g1"]
    assert sine.c2_tolerance_rel == pytest.approx(8e-3, rel=1e-12)  # |ΔT| up to 5 + 3 K
    chunk = sim.next_chunk(500)
    q = (quadrature_rate(prm), quadrature_rate(prm) * prm.omega1_rad_s)
    truth = truth_message("g1", chunk, q)
    assert truth.quadrature_rad_s == pytest.approx(1.745, rel=1e-12)
    assert truth.c2 is not None and truth.q_factor is not None and truth.temperature_k
    assert truth.drive_frequency == chunk.drive_frequency
    assert truth.drive_effort == chunk.drive_effort


def test_pilot_frequency_in_hz_and_default() -> None:
    prm = preset("SET1")
    plan = _plan("--params", "SET1", "--pilot-amplitude", "1e-7", "--pilot-frequency", "2500Hz")
    pilot = plan.simulations["g1"].config.pilot
    assert pilot is not None
    assert pilot.frequency == pytest.approx(2 * math.pi * 2500 / prm.omega1_rad_s, rel=1e-14)
    plan = _plan("--params", "SET5", "--pilot-amplitude", "1e-7")
    pilot = plan.simulations["g1"].config.pilot
    assert pilot is not None
    assert pilot.frequency == pytest.approx(preset("SET5").p + 3 * preset("SET5").c2)


@pytest.mark.parametrize(("argv", "message"), [
    (["--kq", "nan"], "--kq: must be finite"),
    (["--pilot-frequency", "1.01"], "need --pilot-amplitude"),
    (["--pilot-amplitude", "1e-7", "--pilot-frequency", "2500Hz"], "needs omega1_rad_s"),
    (["--temperature", "300"], "needs --thermal-variance or --k11"),
    (["--agc-setpoint", "0.01"], "need --drive pll-agc"),
    (["--dc2-dT", "0.01"], "need --temperature-profile"),
    (["--temperature-profile", "ramp:1,2"], "ramp needs"),
    (["--pilot-amplitude", "-1"], "pilot"),
    (["--engine", "msm", "--pilot-amplitude", "1e-7", "--pilot-frequency", "1.5"],
     "within 0.05"),
    (["--thermal-variance", "1e-12", "--params", "SET4"], "j3"),
    (["--temperature-profile", "sine:0,50,1", "--dc2-dT", "0.03"], "c2 < 0"),
    (["--omega-z", "const:100"], "|ωz| reaches 100, not below 1"),
    (["--omega-z", "sine:0,1,0.01"], "|ωz| reaches 1, not below 1"),
    (["--omega1", "6283.19", "--omega-z", "const:1e6"], "not below the drive's ω1"),
    (["--duration", "1e308tau"], "more than"),
    (["--samples-per-period", "2"], "2 samples per drive period: must be above 2"),
    (["--fs", "1x"], "1 samples per drive period: must be above 2"),
])
def test_bad_device_options_exit_2_with_one_line(argv: list[str], message: str,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(["--listen", "tcp/127.0.0.1:0", "--duration", "100tau", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err
    assert err.count("\n") == 1


def test_a_diverged_chunk_is_not_published() -> None:
    """A chunk with a non-finite sample in the wire dtype (NaN, inf, or a float64 beyond
    float32's range) stops the node with a ConvergenceError naming the gyro and the
    chunk's time (gyro-sim exits 1 with that line), instead of the wire encoder's
    ValueError traceback."""
    from types import SimpleNamespace

    import numpy as np

    from gyro_ident.errors import ConvergenceError
    from gyro_ident.protocol.wire import decode_signals
    from sim_node.node import NodeSettings, encode_chunk

    settings = NodeSettings(node="s", chunk=4, total_samples=None, realtime=False,
                            dt_s=None, dtype="float32", p=1.0, omega1_rad_s=None)

    def chunk(sense: np.ndarray) -> SimpleNamespace:
        return SimpleNamespace(seq=0, t0=2.0, dt=0.5, time_unit="tau", drive=np.zeros(4),
                               sense=sense)

    payload, _ = encode_chunk("g1", chunk(np.ones(4)), settings, 7)
    assert decode_signals(payload).sense.tolist() == [1.0] * 4
    for bad in (np.array([0.0, np.nan, 0.0, 0.0]), np.array([0.0, 0.0, np.inf, 0.0]),
                np.array([0.0, 1e300, 0.0, 0.0])):
        with pytest.raises(ConvergenceError, match=r"gyro g1: the simulation diverged.*t = 2 tau"):
            encode_chunk("g1", chunk(bad), settings, 7)
