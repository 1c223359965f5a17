"""``gyro-sim``: simulate gyroscopes and publish their signals over Zenoh.

Everything is validated (options, parameters, profile, noise, engine construction)
before the Zenoh session is opened: bad input gives a message on stderr, exit status 2,
and nothing is published. SIGINT/SIGTERM stop the node cleanly (exit 0): the chunk in
progress is published, the liveliness tokens are undeclared and the session is closed.

Examples
--------
Realtime SET1 at 20 samples per drive period, noise on both channels::

    gyro-sim --params SET1 --fs 20x --sense-noise 1e-7 --drive-noise 1e-7

Two gyros, a ωz step, as fast as possible for τ = 20000::

    gyro-sim --params SET5 --count 2 --omega-z "steps:0=0.0008,10000=0.0004" \\
        --duration 20000tau --as-fast-as-possible
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gyro_ident.errors import GyroIdentError, UsageError
from gyro_ident.nodes.runtime import (
    announce_compiling,
    configure_logging,
    exit_now,
    lenient_streams,
    stop_on_signals,
)
from gyro_ident.nodes.session import add_zenoh_args, open_session, validate_zenoh_args
from gyro_ident.params import GyroParams, PilotTone, load_params
from gyro_ident.protocol.keys import validate_gyro_id
from gyro_ident.protocol.messages import ParamsMessage
from gyro_ident.protocol.wire import MAX_CHUNK_SAMPLES

if TYPE_CHECKING:
    from gyro_ident.sim.simulation import SimConfig

__all__ = ["build_parser", "build_plan", "main", "warm_up_plans"]

log = logging.getLogger("sim_node")

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_DURATION_RE = re.compile(rf"^\s*({_NUMBER})\s*(s|tau|τ)?\s*$")
_FS_RE = re.compile(rf"^\s*({_NUMBER})\s*(x|hz|khz|mhz)?\s*$", re.IGNORECASE)

#: Noise options -> NoiseConfig field.
NOISE_OPTIONS: dict[str, str] = {
    "drive_noise": "drive_noise_density",
    "sense_noise": "sense_noise_density",
    "bias_instability": "bias_instability",
    "rate_random_walk": "rate_random_walk",
    "adc_bits": "adc_bits",
    "adc_full_scale": "adc_full_scale",
}


def build_parser() -> argparse.ArgumentParser:
    """The ``gyro-sim`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="gyro-sim",
        description="Simulate nonlinear MEMS gyroscopes (equations (10)-(11) or the slow "
                    "flow (50)-(56)) and publish drive/sense signals over Zenoh.",
    )
    sim = parser.add_argument_group("simulation")
    sim.add_argument("--params", default="SET5", metavar="NAME|FILE",
                     help="parameter preset (FIG3, FIG4, SET1..SET6) or TOML/JSON file "
                          "(default: SET5)")
    sim.add_argument("--omega1", type=float, default=None, metavar="RAD_S",
                     help="set ω1 (rad/s) on the parameters: physical units (s)")
    ids = sim.add_mutually_exclusive_group()
    ids.add_argument("--gyro-id", action="append", default=None, metavar="ID",
                     help="gyro id (repeatable; default g1)")
    ids.add_argument("--count", type=int, default=None, metavar="N",
                     help="simulate N gyros with ids g1..gN")
    sim.add_argument("--omega-z", default=None, metavar="SPEC",
                     help="ωz profile: const, steps, ramp, sine or csv (see docs/README-sim.md);"
                          " default: constant at the parameters' omega_z")
    sim.add_argument("--duration", default=None, metavar="T",
                     help="simulated duration: '2s', '20000tau', or a number (s when ω1 "
                          "is known, else τ); default: until stopped")
    rate = sim.add_mutually_exclusive_group()
    rate.add_argument("--fs", default=None, metavar="HZ|Nx",
                      help="sample rate in Hz (needs ω1), or 'Nx' samples per drive period")
    rate.add_argument("--samples-per-period", type=float, default=None, metavar="N",
                      help="samples per drive period 2π/p (default 20)")
    sim.add_argument("--chunk", type=int, default=1024, metavar="N",
                     help="samples per signal message (default 1024)")
    pace = sim.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_const", const=True,
                      default=None, help="pace at real time (default when ω1 is known)")
    pace.add_argument("--as-fast-as-possible", dest="realtime", action="store_const",
                      const=False, help="publish as fast as possible (default without ω1)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--engine", choices=("full", "msm"), default="full",
                     help="full: equations (10)-(11); msm: slow flow (50)-(56)")
    sim.add_argument("--dtype", choices=("float32", "float64"), default="float32",
                     help="sample type on the wire (default float32)")
    noise = parser.add_argument_group("noise (all off by default)")
    noise.add_argument("--drive-noise", type=float, default=None, metavar="D",
                       help="white pick-off noise density on φ, rad/√Hz (or per √τ)")
    noise.add_argument("--sense-noise", type=float, default=None, metavar="D",
                       help="white pick-off noise density on ϑ")
    noise.add_argument("--bias-instability", type=float, default=None, metavar="B",
                       help="bias instability of ωz (IEEE 952)")
    noise.add_argument("--rate-random-walk", type=float, default=None, metavar="K",
                       help="rate random walk of ωz (IEEE 952)")
    noise.add_argument("--adc-bits", type=int, default=None, metavar="BITS",
                       help="ADC quantization bits")
    noise.add_argument("--adc-full-scale", type=float, default=None, metavar="X",
                       help="ADC full scale (rad)")
    noise.add_argument("--sigma2-drift", type=float, default=None, metavar="RATE",
                       help="drift of σ2 per second (or per τ): a temperature ramp")
    add_device_error_args(parser)
    _add_node_args(parser)
    add_zenoh_args(parser)
    return parser


def _add_node_args(parser: argparse.ArgumentParser) -> None:
    """The ``node`` option group of ``gyro-sim``."""
    node = parser.add_argument_group("node")
    node.add_argument("--node-name", default=None, metavar="NAME",
                      help="node name in gyro/sim/<NAME>/status (default sim-<pid>)")
    node.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                      help="wait up to S seconds for a subscriber of every signals key "
                           "before publishing (default 0)")
    node.add_argument("--threads", type=int, default=1, metavar="N",
                      help="threads stepping several gyros in parallel (default 1)")
    node.add_argument("--status-period", type=float, default=1.0, metavar="S",
                      help="seconds between status messages (default 1)")
    node.add_argument("--linger", type=float, default=1.0, metavar="S",
                      help="after the last chunk of a finished run, keep the session open "
                           "S seconds so that chunks still queued for a slow consumer "
                           "arrive; Ctrl-C ends it early (default 1)")
    node.add_argument("--keys", type=Path, default=None, metavar="DIR",
                      help="sign every gyro's chunks with its key DIR/<id>.key (wire v3; "
                           "gyro-ident keygen writes them); every gyro needs one")
    node.add_argument("--warm-up", action="store_true",
                      help="compile the numerical kernels this configuration uses into "
                           "numba's cache, print one JSON line {\"compiled\": N, "
                           "\"seconds\": S} and exit 0 (no session, nothing published)")
    node.add_argument("-v", "--verbose", action="count", default=0, help="more logging")


def add_device_error_args(parser: argparse.ArgumentParser) -> None:
    """Options of the device-error terms of docs/device-errors.md (all off by default)."""
    dev = parser.add_argument_group("device errors (docs/device-errors.md; all off by default)")
    quad = dev.add_mutually_exclusive_group()
    quad.add_argument("--kq", type=float, default=None, metavar="KQ",
                      help="quadrature stiffness kq = Kq/(Jy ω1²) (E3), dimensionless")
    quad.add_argument("--quadrature-rate", type=float, default=None, metavar="RATE",
                      help="quadrature as an equivalent rate (E8): rad/s when ω1 is known, "
                           "else dimensionless")
    brown = dev.add_mutually_exclusive_group()
    brown.add_argument("--thermal-variance", type=float, default=None, metavar="RAD2",
                       help="Brownian force noise (E5): θ1 = kB·T/k11 in rad² at --temperature")
    brown.add_argument("--k11", type=float, default=None, metavar="N_M_RAD",
                       help="Brownian force noise (E5) from the drive stiffness k11, N m/rad")
    dev.add_argument("--temperature", type=float, default=None, metavar="K",
                     help="absolute temperature of the Brownian noise, K (default 300)")
    dev.add_argument("--pilot-amplitude", type=float, default=None, metavar="FP",
                     help="sense pilot tone fp sin(pp τ + ψp) on (11) (E4), fp as f0")
    dev.add_argument("--pilot-frequency", default=None, metavar="PP|HZ",
                     help="pilot frequency: ratio pp = Pp/ω1, or e.g. '2950Hz' (needs ω1); "
                          "default p + 3·c2")
    dev.add_argument("--pilot-phase", type=float, default=None, metavar="RAD",
                     help="pilot phase ψp, rad (default 0)")
    dev.add_argument("--drive", choices=("open-loop", "pll-agc"), default=None,
                     help="drive electronics (E7): open-loop (the paper, default) or pll-agc")
    dev.add_argument("--agc-setpoint", type=float, default=None, metavar="A1",
                     help="pll-agc: drive amplitude set point a1, rad (default f0/(2μ1))")
    dev.add_argument("--control-periods", type=int, default=None, metavar="N",
                     help="pll-agc: drive periods per control update (default ≈ 0.05/μ1)")
    dev.add_argument("--temperature-profile", default=None, metavar="SPEC",
                     help="temperature offset ΔT(t) in K (E9), profile syntax of --omega-z, "
                          "e.g. 'ramp:0,0,2,40'")
    for opt, what in (("--dsigma2-dT", "∂σ2/∂T, 1/K"), ("--dc1-dT", "relative ∂c1/∂T, 1/K"),
                      ("--dc2-dT", "relative ∂c2/∂T, 1/K"),
                      ("--ddrive-dT", "∂ε1/∂T of the drive resonance, 1/K")):
        dev.add_argument(opt, type=float, default=None, metavar="X",
                         help=f"temperature coefficient {what} (with --temperature-profile)")


def _pilot_frequency(text: str, params: GyroParams) -> float:
    m = _FS_RE.match(text)
    if not m:
        raise UsageError(f"--pilot-frequency: {text!r} is not a ratio or a frequency in Hz")
    value = float(m.group(1))
    unit = (m.group(2) or "").lower()
    if not math.isfinite(value) or value <= 0.0 or unit == "x":
        raise UsageError(f"--pilot-frequency: must be a ratio > 0 or e.g. '2950Hz', got {text!r}")
    if not unit:
        return value
    if params.omega1_rad_s is None:
        raise UsageError("--pilot-frequency in Hz needs omega1_rad_s (give --omega1); "
                         "or give the ratio pp = Pp/ω1")
    hz = value * {"hz": 1.0, "khz": 1e3, "mhz": 1e6}[unit]
    return 2.0 * math.pi * hz / params.omega1_rad_s


def _check_temperature_profile(spec: str, params: GyroParams) -> None:
    """Parse ``--temperature-profile`` (the ``--omega-z`` syntax) so that a bad one is
    reported under its own option, not as an ωz profile."""
    from gyro_ident.sim.profiles import OmegaProfile

    try:
        OmegaProfile.from_spec(spec, params.omega1_rad_s is not None)
    except UsageError as err:
        reason = str(err).removeprefix(f"omega-z profile {spec!r}: ")
        raise UsageError(f"--temperature-profile {spec!r}: {reason}") from None


def device_error_settings(args: argparse.Namespace, params: GyroParams
                          ) -> tuple[GyroParams, dict[str, Any]]:
    """Parameters with the quadrature applied, and the SimConfig keyword arguments of the
    device-error options (validated later by the SimConfig model)."""
    from gyro_ident.sim.device_errors import kq_from_quadrature_rate

    def finite(name: str, value: float | None) -> float | None:
        if value is not None and not math.isfinite(value):
            raise UsageError(f"--{name}: must be a finite number, got {value}")
        return value

    kw: dict[str, Any] = {}
    if finite("kq", args.kq) is not None:
        params = params.replace(kq=args.kq)
    if finite("quadrature-rate", args.quadrature_rate) is not None:
        w1 = params.omega1_rad_s
        rate = args.quadrature_rate / w1 if w1 is not None else args.quadrature_rate
        params = params.replace(kq=kq_from_quadrature_rate(params, rate))
    if args.thermal_variance is not None or args.k11 is not None:
        brown: dict[str, Any] = {}
        if args.thermal_variance is not None:
            brown["thermal_variance_rad2"] = finite("thermal-variance", args.thermal_variance)
        else:
            brown["k11_n_m_rad"] = finite("k11", args.k11)
        if args.temperature is not None:
            brown["temperature_k"] = finite("temperature", args.temperature)
        kw["brownian"] = brown
    elif args.temperature is not None:
        raise UsageError("--temperature needs --thermal-variance or --k11 (Brownian noise)")
    if args.pilot_amplitude is not None:
        freq = (params.p + 3.0 * params.c2 if args.pilot_frequency is None
                else _pilot_frequency(args.pilot_frequency, params))
        kw["pilot"] = dict(amplitude=finite("pilot-amplitude", args.pilot_amplitude),
                           frequency=freq, phase_rad=finite("pilot-phase", args.pilot_phase)
                           or 0.0)
    elif args.pilot_frequency is not None or args.pilot_phase is not None:
        raise UsageError("--pilot-frequency/--pilot-phase need --pilot-amplitude")
    drive: dict[str, Any] = {}
    if args.drive is not None:
        drive["mode"] = args.drive
    if args.agc_setpoint is not None:
        drive["amplitude_setpoint"] = finite("agc-setpoint", args.agc_setpoint)
    if args.control_periods is not None:
        drive["control_periods"] = args.control_periods
    if drive:
        if drive.get("mode", "open-loop") == "open-loop":
            raise UsageError("--agc-setpoint/--control-periods need --drive pll-agc")
        kw["drive"] = drive
    coeffs = {"sigma2_per_k": args.dsigma2_dT, "c1_per_k": args.dc1_dT,
              "c2_per_k": args.dc2_dT, "drive_detuning_per_k": args.ddrive_dT}
    if args.temperature_profile is not None:
        _check_temperature_profile(args.temperature_profile, params)
        kw["temperature"] = dict(profile=args.temperature_profile,
                                 **{k: v for k, v in coeffs.items() if v is not None})
    elif any(v is not None for v in coeffs.values()):
        raise UsageError("temperature coefficients need --temperature-profile")
    return params, kw


@dataclass(frozen=True)
class Plan:
    """Everything the node needs, built and validated before any Zenoh call."""

    settings: Any  # NodeSettings (import deferred to keep --help fast)
    simulations: dict[str, Any]
    params_messages: dict[str, ParamsMessage]


def parse_duration(text: str, omega1_rad_s: float | None) -> tuple[float, str]:
    """``'2s'``, ``'20000tau'`` or a bare number -> (value, ``'s'`` | ``'tau'``)."""
    m = _DURATION_RE.match(text)
    if not m:
        raise UsageError(f"--duration: {text!r} is not a duration ('2s', '20000tau', '1.5')")
    value = float(m.group(1))
    unit = {"s": "s", "tau": "tau", "τ": "tau"}.get(m.group(2) or "",
                                                     "s" if omega1_rad_s else "tau")
    if not math.isfinite(value) or value <= 0.0:
        raise UsageError(f"--duration: must be > 0, got {text!r}")
    if unit == "s" and omega1_rad_s is None:
        raise UsageError("--duration: seconds need omega1_rad_s (give --omega1 or a "
                         "parameter set with it); use e.g. '20000tau'")
    return value, unit


def parse_fs(text: str) -> tuple[float | None, float | None]:
    """``--fs``: ``'48000'``/``'48kHz'`` -> (fs_hz, None); ``'20x'`` -> (None, 20)."""
    m = _FS_RE.match(text)
    if not m:
        raise UsageError(f"--fs: {text!r} is not a rate ('48000', '48kHz' or '20x')")
    value = float(m.group(1))
    if not math.isfinite(value) or value <= 0.0:
        raise UsageError(f"--fs: must be > 0, got {text!r}")
    suffix = (m.group(2) or "hz").lower()
    if suffix == "x":
        return None, value
    return value * {"hz": 1.0, "khz": 1e3, "mhz": 1e6}[suffix], None


def _gyro_ids(args: argparse.Namespace) -> list[str]:
    if args.count is not None:
        if not 1 <= args.count <= 10000:
            raise UsageError(f"--count: must be 1..10000, got {args.count}")
        ids = [f"g{k}" for k in range(1, args.count + 1)]
    else:
        ids = args.gyro_id or ["g1"]
    for gid in ids:
        try:
            validate_gyro_id(gid)
        except ValueError as err:
            raise UsageError(f"--gyro-id: {err}") from None
    if len(set(ids)) != len(ids):
        raise UsageError("--gyro-id: ids must be distinct")
    return ids


def _noise_kwargs(args: argparse.Namespace, physical: bool) -> dict[str, Any]:
    kw = {field: getattr(args, opt) for opt, field in NOISE_OPTIONS.items()
          if getattr(args, opt) is not None}
    if args.sigma2_drift is not None:
        kw["sigma2_drift_per_s" if physical else "sigma2_drift_per_tau"] = args.sigma2_drift
    return kw


def _c2_tolerance(config: SimConfig) -> float | None:
    """What the ParamsMessage states of c2's spread: over the temperature profile, or None
    (constant c2)."""
    temp = config.temperature
    if temp is None or temp.c2_per_k == 0.0:
        return None
    return min(temp.c2_tolerance_rel(config.physical), 1.0)


@dataclass(frozen=True)
class _Options:
    """The options of one run that pass the cheap checks (no numerical module loaded)."""

    ids: list[str]
    node_name: str
    params: GyroParams
    omega1: float | None
    device_kwargs: dict[str, Any]
    fs_hz: float | None
    spp: float | None
    realtime: bool
    duration: tuple[float, str] | None


def _node_name(args: argparse.Namespace) -> str:
    """``--node-name``, or ``sim-<pid>``; raises UsageError when not a valid id."""
    node_name = args.node_name or f"sim-{os.getpid()}"
    try:
        validate_gyro_id(node_name)
    except ValueError:
        raise UsageError(f"--node-name: {node_name!r}: use letters, digits, '_' or '-'") from None
    return node_name


def _check_node_limits(args: argparse.Namespace) -> None:
    """Raise UsageError unless ``--chunk``, ``--status-period``, ``--wait-subscriber``,
    ``--linger`` and ``--threads`` are in range."""
    if not 1 <= args.chunk <= MAX_CHUNK_SAMPLES:  # the estimator's decoder limit too
        raise UsageError(f"--chunk: must be 1..{MAX_CHUNK_SAMPLES}, got {args.chunk}")
    if not args.status_period > 0 or not args.wait_subscriber >= 0:
        raise UsageError("--status-period must be > 0 and --wait-subscriber >= 0")
    if not 0 <= args.linger < math.inf:
        raise UsageError(f"--linger must be a finite number >= 0, got {args.linger}")
    if not 1 <= args.threads <= 256:
        raise UsageError(f"--threads: must be 1..256, got {args.threads}")


def _sample_rate(args: argparse.Namespace, omega1: float | None
                 ) -> tuple[float | None, float | None]:
    """(fs_hz, samples per period) of ``--fs``/``--samples-per-period``, exactly one of
    them set (default 20 samples per period); raises UsageError when invalid."""
    fs_hz, spp = (None, args.samples_per_period) if args.fs is None else parse_fs(args.fs)
    if fs_hz is None and spp is None:
        spp = 20.0
    if spp is not None and not (math.isfinite(spp) and spp > 0):
        raise UsageError(f"--samples-per-period: must be > 0, got {spp}")
    if fs_hz is not None and omega1 is None:
        raise UsageError("--fs in Hz needs omega1_rad_s (give --omega1 or a parameter set "
                         "with it); use samples per period, e.g. --fs 20x")
    return fs_hz, spp


def _checked_options(args: argparse.Namespace) -> _Options:
    """Run every check that needs no numerical module, in order; raises GyroIdentError
    on the first invalid option, parameter file or setting."""
    validate_zenoh_args(args)
    for name, value in sorted(vars(args).items()):  # every numeric option, NaN/inf first
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--{name.replace('_', '-')}: must be finite, got {value}")
    if args.seed < 0:
        raise UsageError(f"--seed: must be a non-negative integer, got {args.seed}")
    ids = _gyro_ids(args)
    node_name = _node_name(args)
    params: GyroParams = load_params(args.params)
    if args.omega1 is not None:
        if not (math.isfinite(args.omega1) and args.omega1 > 0):
            raise UsageError(f"--omega1: must be > 0, got {args.omega1}")
        params = params.replace(omega1_rad_s=args.omega1)
    omega1 = params.omega1_rad_s
    params, device_kwargs = device_error_settings(args, params)
    _check_node_limits(args)
    fs_hz, spp = _sample_rate(args, omega1)
    realtime = args.realtime if args.realtime is not None else omega1 is not None
    if realtime and omega1 is None:
        raise UsageError("--realtime needs omega1_rad_s (give --omega1 or a parameter set "
                         "with it), or use --as-fast-as-possible")
    duration = None if args.duration is None else parse_duration(args.duration, omega1)
    return _Options(ids=ids, node_name=node_name, params=params, omega1=omega1,
                    device_kwargs=device_kwargs, fs_hz=fs_hz, spp=spp, realtime=realtime,
                    duration=duration)


#: The most samples ``--duration`` may ask for (2**53: exact in a float's seq and time).
MAX_SAMPLES = 2**53


def _total_samples(duration: tuple[float, str] | None, config: SimConfig) -> int | None:
    """Samples of ``--duration`` at the config's step (at least 1), None without it.

    Raises
    ------
    UsageError
        If that is more than :data:`MAX_SAMPLES` (omit ``--duration`` to run until
        stopped).
    """
    if duration is None:
        return None
    value, unit = duration
    n = value / (config.dt if unit == config.time_unit else config.dt_tau)
    if not n <= MAX_SAMPLES:
        raise UsageError(f"--duration: {value:g} {unit} is {n:.3g} samples, more than "
                         f"{MAX_SAMPLES:.3g}; omit --duration to run until stopped")
    return max(1, math.ceil(n - 1e-9))


def _params_messages(args: argparse.Namespace, opts: _Options, config: SimConfig
                     ) -> dict[str, ParamsMessage]:
    """The ParamsMessage of every gyro of ``opts.ids``."""
    params, omega1 = opts.params, opts.omega1
    p = params.p
    dt_s = config.dt if config.physical else None
    noise_dump = config.noise.model_dump(mode="json")
    return {
        gid: ParamsMessage(
            gyro_id=gid, params=params, p=p, omega1_rad_s=omega1, engine=args.engine,
            time_unit=config.time_unit, dt=config.dt,
            fs_hz=None if dt_s is None else 1.0 / dt_s,
            samples_per_period=config.drive_period_samples, chunk=args.chunk,
            dtype=args.dtype, seed=args.seed,
            omega_z_profile=config.profile().spec,
            noise={k: v for k, v in noise_dump.items() if isinstance(v, int | float) or v is None},
            realtime=opts.realtime, node=opts.node_name,
            pilot=None if config.pilot is None else PilotTone.model_validate(
                config.pilot.model_dump()),
            drive_mode=config.drive.mode,
            thermal_variance_rad2=None if config.brownian is None else float(
                config.brownian.theta1(config.brownian.temperature_k)),
            c2_tolerance_rel=_c2_tolerance(config),
        )
        for gid in opts.ids
    }


def build_plan(args: argparse.Namespace) -> Plan:
    """Validate every option and build the simulations (no Zenoh involved).

    Raises
    ------
    GyroIdentError
        On any invalid option, parameter file or setting.
    """
    opts = _checked_options(args)
    # the numerical modules (numba) load only once the cheap checks have passed
    from gyro_ident.sim.simulation import GyroSimulation, make_config
    from sim_node.node import NodeSettings

    params, omega1 = opts.params, opts.omega1
    config_kwargs: dict[str, Any] = dict(
        params=params, engine=args.engine, seed=args.seed, dtype=args.dtype,
        omega_z=args.omega_z,
    )
    if opts.fs_hz is not None:
        config_kwargs["fs_hz"] = opts.fs_hz
    else:
        config_kwargs["samples_per_period"] = opts.spp
    config = make_config(**config_kwargs, **opts.device_kwargs,
                         noise=_noise_kwargs(args, omega1 is not None))
    try:
        simulations = {gid: GyroSimulation(config, gid) for gid in opts.ids}
    except (ValueError, TypeError) as err:
        if isinstance(err, GyroIdentError):
            raise
        raise UsageError(str(err)) from None
    total = _total_samples(opts.duration, config)
    messages = _params_messages(args, opts, config)
    settings = NodeSettings(
        node=opts.node_name, chunk=args.chunk, total_samples=total, realtime=opts.realtime,
        dt_s=config.dt if config.physical else None, dtype=args.dtype, p=params.p,
        omega1_rad_s=omega1, wait_subscriber_s=args.wait_subscriber,
        status_period_s=args.status_period, linger_s=args.linger,
        threads=args.threads, keys=_keys(args.keys, list(simulations)),
    )
    return Plan(settings=settings, simulations=simulations, params_messages=messages)


def _keys(directory: Path | None, gyro_ids: list[str]) -> dict[str, bytes]:
    """The signing key of every gyro from ``--keys`` (none without it)."""
    if directory is None:
        return {}
    from gyro_ident.protocol.auth import load_keys

    ring = load_keys(directory)
    return {gid: ring.require(gid) for gid in gyro_ids}


def warm_up_plans(plans: Sequence[Plan]) -> dict[str, float]:
    """Step the node's own warm-up for every simulation of ``plans`` (compiling what is
    not cached); returns ``{"compiled": N, "seconds": S}``."""
    import time

    from gyro_ident.kernel_cache import uncached_kernels
    from gyro_ident.sim.simulation import configs_of, warm_up, warm_up_kernels

    t0 = time.perf_counter()
    configs = [c for plan in plans for c in configs_of(plan.simulations.values())]
    kernels = warm_up_kernels(c.engine for c in configs)
    missing = len(uncached_kernels(kernels))
    announce_compiling("gyro-sim", kernels)
    warm_up(configs)
    return {"compiled": missing, "seconds": time.perf_counter() - t0}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``gyro-sim``; returns the exit status."""
    lenient_streams()
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        plan = build_plan(args)
    except GyroIdentError as err:
        print(f"gyro-sim: error: {err}", file=sys.stderr)
        return 2
    if args.warm_up:  # ``--warm-up``: what it compiled, one JSON line on stdout
        import json

        print(json.dumps(warm_up_plans([plan])), flush=True)
        return 0
    from sim_node.node import SimNode

    with stop_on_signals(log, "stopping after the current chunk") as stop:
        try:
            session = open_session(args)
        except GyroIdentError as err:
            print(f"gyro-sim: error: {err}", file=sys.stderr)
            return 1
        from gyro_ident.sim.simulation import configs_of, warm_up_kernels

        announce_compiling("gyro-sim", warm_up_kernels(
            c.engine for c in configs_of(plan.simulations.values())))
        node = SimNode(session, plan.settings, plan.simulations, plan.params_messages)
        try:
            node.run(stop)
        except GyroIdentError as err:  # e.g. a diverged integration: nothing published
            print(f"gyro-sim: error: {err}", file=sys.stderr)
            return 1
    return 0


def console_main() -> None:
    """The ``gyro-sim`` console script: :func:`main`, then an immediate exit
    (:func:`gyro_ident.nodes.runtime.exit_now`)."""
    exit_now(main())


if __name__ == "__main__":
    console_main()
