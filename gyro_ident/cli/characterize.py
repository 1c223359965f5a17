"""``gyro-ident characterize``: the datasheet of a simulated gyroscope and its readout.

A virtual test campaign in the spirit of IEEE Std 952 / IEEE Std 1431 (full-scale
input range, rate transfer test, static drift / Allan variance test, frequency
response, σ2 sensitivity as a temperature proxy, turn-on time) on the simulated device,
read out by the estimator in-process (no Zenoh). The campaign lives in
:mod:`gyro_ident.offline.characterize`; this module parses options, shows a progress
bar (on stderr, only on a terminal) and writes ``datasheet.md``, ``datasheet.json`` and
the figures into ``--out``.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import ValidationError

from gyro_ident.errors import UsageError
from gyro_ident.estimator.methods import DEFAULT_WINDOW_PERIODS, METHODS
from gyro_ident.params import load_params
from gyro_ident.protocol.params_check import check_physical
from gyro_ident.validation import format_validation_error, unknown_choice

__all__ = ["add_parser", "run"]

#: --quick: campaign settings small enough for tests. Its ``settle_tc`` (start-up
#: exclusion) replaces the campaign default ``offline.characterize.SETTLE_TC``.
QUICK: dict[str, Any] = dict(static_s=60.0, settle_tc=12.0, measure_tc=6.0,
                             rate_fractions=(0.25, 0.5, 1.0), frequencies=5,
                             sigma2_steps=(-1.0, 0.0, 1.0), bisections=2)
#: noise option -> NoiseConfig field
NOISE: dict[str, str] = {
    "drive_noise": "drive_noise_density", "sense_noise": "sense_noise_density",
    "bias_instability": "bias_instability", "rate_random_walk": "rate_random_walk",
    "angle_random_walk": "angle_random_walk", "adc_bits": "adc_bits",
    "adc_full_scale": "adc_full_scale",
}


def add_parser(subparsers: Any) -> None:
    """Register ``characterize``."""
    p = subparsers.add_parser(
        "characterize", help="datasheet of a simulated gyroscope (virtual IEEE-style tests)",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--params", default="SET5", metavar="NAME|FILE",
                   help="the device: preset or parameter file (default SET5)")
    p.add_argument("--omega1", type=float, default=None, metavar="RAD_S",
                   help="ω1 in rad/s, 2π·1 Hz to 2π·10 MHz (default: the parameters' "
                        "omega1_rad_s; required when they have none, e.g. 6283.19 for SET5 "
                        "at a 1 kHz drive)")
    p.add_argument("--readout-params", default=None, metavar="NAME|FILE",
                   help="what the readout believes about the device (default: --params; "
                        "takes the device's ω1 if it has none)")
    rate = p.add_mutually_exclusive_group()
    rate.add_argument("--samples-per-period", type=float, default=None, metavar="N",
                      help="samples per drive period, above 2 (default 20); with the run "
                           "lengths at most 1e9 samples in the whole campaign")
    rate.add_argument("--fs", type=float, default=None, metavar="HZ",
                      help="sample rate, Hz: above 2 samples per drive period, at most 1e9 "
                           "samples in the whole campaign")
    noise = p.add_argument_group(
        "noise (as gyro-sim; all off by default; each ≥ 0; drive and sense noise at most "
        "1 rad per sample, D·√(fs/2) ≤ 1; B, N·√fs and K·√(static run) at most ω1)")
    noise.add_argument("--drive-noise", metavar="D", type=float,
                       help="white φ noise, rad/√Hz (one-sided)")
    noise.add_argument("--sense-noise", metavar="D", type=float,
                       help="white ϑ noise, rad/√Hz (one-sided)")
    noise.add_argument("--bias-instability", metavar="B", type=float,
                       help="B on Ωz, rad/s (IEEE 952)")
    noise.add_argument("--rate-random-walk", metavar="K", type=float,
                       help="K on Ωz, rad/s/√s")
    noise.add_argument("--angle-random-walk", metavar="N", type=float,
                       help="N on Ωz, rad/√s (white rate)")
    noise.add_argument("--adc-bits", metavar="BITS", type=int,
                       help="ADC bits")
    noise.add_argument("--adc-full-scale", metavar="X", type=float,
                       help="ADC full scale, rad")
    est = p.add_argument_group("readout")
    est.add_argument("--method", default=None, metavar="|".join(METHODS),
                     help=f"estimator method (default {METHODS[0]})")
    est.add_argument("--window-periods", type=float, default=DEFAULT_WINDOW_PERIODS,
                     help="demodulation block in drive periods, at least 1 and short enough "
                          "for 10 estimates per rate point (default "
                          f"{DEFAULT_WINDOW_PERIODS:g}, the estimator's)")
    camp = p.add_argument_group("campaign")
    camp.add_argument("--static-duration", type=float, default=None, metavar="S",
                      help="static (Allan) run, seconds (default 1800; --quick "
                           f"{QUICK['static_s']:g}): from 100 to 2e6 estimates (at the "
                           "default 10 ms output interval 1 s to 20,000 s)")
    camp.add_argument("--static-rate", type=float, default=None, metavar="RAD_S",
                      help="input rate of the static run (default 0, as IEEE 952), within "
                           "±ω1 (ωz ≤ 1, the full-scale search's cap: far beyond it the "
                           "simulation diverges)")
    camp.add_argument("--sigma2-span", type=float, default=None, metavar="DS2",
                      help="σ2 half-range of the sensitivity test (default c2/5), above 0 "
                           "and at most 0.05 (the detuning docs/validity.md covers)")
    camp.add_argument("--seed", type=int, default=0,
                      help="random seed, 0 to 2^64 − 1 (default 0)")
    camp.add_argument("--workers", type=int, default=None, metavar="N",
                      help="worker processes, at least 1 (default: min(2, CPUs)); more than "
                           "the CPUs available are capped at their number (said on stderr)")
    camp.add_argument("--quick", action="store_true",
                      help=f"short campaign (tests, a first look): {QUICK['static_s']:g} s "
                           f"static run, start-up exclusion {QUICK['settle_tc']:g} time "
                           "constants, fewer points")
    p.add_argument("--out", type=Path, default=Path("characterize-out"), metavar="DIR",
                   help="output directory (default characterize-out), created when missing; "
                        "checked before the campaign: not a file, creatable and writable")
    p.set_defaults(func=run)


#: --seed: what numpy's SeedSequence takes, within 64 bits.
SEED_MAX = 2**64 - 1
#: --sigma2-span: at most the detuning the validity scans cover (docs/validity.md).
SIGMA2_SPAN_MAX = 0.05
#: --drive-noise, --sense-noise: at most this standard deviation per sample, rad (the
#: signals are angles of order 0.01-0.1; the estimator refuses samples beyond 1e6).
MAX_NOISE_PER_SAMPLE = 1.0


def _opt(name: str) -> str:
    return "--" + name.replace("_", "-")


def _finite(name: str, v: float | None) -> None:
    if v is not None and not math.isfinite(v):
        raise UsageError(f"{_opt(name)}: must be finite, got {v}")


def _omega1_in_range(what: str, w1: float) -> None:
    from gyro_ident.offline.characterize import OMEGA1_RANGE

    lo, hi = OMEGA1_RANGE
    if not lo <= w1 <= hi:
        raise UsageError(f"{what}: must be within [{lo:.6g}, {hi:.6g}] rad/s (ω1/2π from "
                         f"1 Hz to 10 MHz, a physical vibratory gyroscope), got {w1:g}")


def _check_ranges(args: argparse.Namespace) -> None:
    """Bounds of the options that need no device (before any parameter is loaded)."""
    if not 0 <= args.seed <= SEED_MAX:
        raise UsageError(f"--seed: must be an integer from 0 to 2^64 - 1, got {args.seed}")
    if args.omega1 is not None:
        _omega1_in_range("--omega1", args.omega1)
    if args.fs is not None and not args.fs > 0:
        raise UsageError(f"--fs: must be positive, got {args.fs}")
    if args.samples_per_period is not None and not args.samples_per_period > 2:
        raise UsageError("--samples-per-period: must be above 2 (the Nyquist rate of the "
                         f"drive), got {args.samples_per_period:g}")
    if not args.window_periods >= 1:
        raise UsageError("--window-periods: must be at least 1 drive period, got "
                         f"{args.window_periods:g}")
    if args.static_duration is not None and not args.static_duration > 0:
        raise UsageError(f"--static-duration: must be positive, got {args.static_duration:g}")
    if args.sigma2_span is not None and not 0 < args.sigma2_span <= SIGMA2_SPAN_MAX:
        raise UsageError(f"--sigma2-span: must be above 0 and at most {SIGMA2_SPAN_MAX:g} "
                         f"(the detuning docs/validity.md covers), got {args.sigma2_span:g}")


def _check_size(args: argparse.Namespace, cfg: Any) -> None:
    """Bounds that depend on the device: run lengths, sample counts, rates, noise."""
    from gyro_ident.offline.characterize import (
        MAX_CAMPAIGN_SAMPLES,
        MAX_RUN_ESTIMATES,
        MIN_SPAN_ESTIMATES,
        MIN_STATIC_ESTIMATES,
        drive_frequency_hz,
        planned_samples,
        shortest_analysed_s,
    )

    w1 = cfg.omega1
    f_drive = drive_frequency_hz(cfg.params)
    fs = cfg.samples_per_period * f_drive
    rate_opt = "--fs" if args.fs is not None else "--samples-per-period"
    wz_max = cfg.fs_search_max
    if not abs(cfg.static_rate) <= wz_max * w1:
        raise UsageError(f"--static-rate: must be within ±{wz_max * w1:.6g} rad/s (ωz ≤ "
                         f"{wz_max:g}, the full-scale search's cap; beyond it the simulation "
                         f"diverges), got {cfg.static_rate:g}")
    n = planned_samples(cfg)
    if not n <= MAX_CAMPAIGN_SAMPLES:
        raise UsageError(
            f"{rate_opt}, --static-duration: the campaign would simulate {n:.3g} samples "
            f"({fs:.6g} samples/s, static run {cfg.static_s:g} s), more than the cap "
            f"{MAX_CAMPAIGN_SAMPLES:.0e} (about 17 min of CPU): sample slower or shorten "
            "the static run")
    dt = cfg.output_interval_s()
    static = cfg.static_s / dt
    if not MIN_STATIC_ESTIMATES <= static <= MAX_RUN_ESTIMATES:
        raise UsageError(
            f"--static-duration: {cfg.static_s:g} s gives {static:.3g} estimates (one per "
            f"{dt:.3g} s at --window-periods {cfg.window_periods:g}), must give "
            f"{MIN_STATIC_ESTIMATES} to {MAX_RUN_ESTIMATES:.0e}: "
            f"{MIN_STATIC_ESTIMATES * dt:.4g} s to {MAX_RUN_ESTIMATES * dt:.4g} s here")
    span = shortest_analysed_s(cfg)
    if not span / dt >= MIN_SPAN_ESTIMATES:
        raise UsageError(
            f"--window-periods: {cfg.window_periods:g} gives one estimate per {dt:.3g} s, "
            f"fewer than {MIN_SPAN_ESTIMATES} in the shortest rate point ({span:.3g} s): "
            f"at most {cfg.window_periods * span / dt / MIN_SPAN_ESTIMATES:.3g}")
    per_sample = math.sqrt(fs / 2.0)
    for name in ("drive_noise", "sense_noise"):
        v = getattr(args, name)
        if v is not None and not v * per_sample <= MAX_NOISE_PER_SAMPLE:
            raise UsageError(
                f"{_opt(name)}: {v:g} rad/√Hz is {v * per_sample:.3g} rad per sample at "
                f"{fs:.6g} Hz, more than {MAX_NOISE_PER_SAMPLE:g} rad: at most "
                f"{MAX_NOISE_PER_SAMPLE / per_sample:.3g}")
    run_s = cfg.settle_s + cfg.static_s
    for name, scale, what in (("bias_instability", 1.0, "B"),
                              ("angle_random_walk", math.sqrt(fs), "N·√fs"),
                              ("rate_random_walk", math.sqrt(run_s), "K·√(static run)")):
        v = getattr(args, name)
        if v is not None and not v * scale <= wz_max * w1:
            raise UsageError(
                f"{_opt(name)}: {what} = {v * scale:.3g} rad/s, more than ω1 = {w1:.6g} "
                f"rad/s (ωz ≤ {wz_max:g}, beyond which the simulation diverges): at most "
                f"{wz_max * w1 / scale:.3g}")


def build_config(args: argparse.Namespace) -> Any:
    """The :class:`~gyro_ident.offline.characterize.CampaignConfig` of the options, every
    option's range checked (a :class:`~gyro_ident.errors.UsageError` naming the option)
    before anything runs."""
    from gyro_ident.offline.characterize import (
        CampaignConfig,
        drive_frequency_hz,
        missing_omega1_message,
    )

    for name in ("omega1", "fs", "samples_per_period", "static_duration", "sigma2_span",
                 "static_rate",
                 "window_periods", *NOISE):
        _finite(name, getattr(args, name, None))
    _check_ranges(args)
    prm = load_params(args.params)
    if args.omega1 is not None:
        prm = prm.replace(omega1_rad_s=args.omega1)
    if prm.omega1_rad_s is None:
        raise UsageError(f"--params {args.params}: {missing_omega1_message(prm)}")
    _omega1_in_range(f"--params {args.params}: omega1_rad_s", prm.omega1_rad_s)
    readout = None
    if args.readout_params is not None:
        readout = load_params(args.readout_params)
        if readout.omega1_rad_s is None:
            readout = readout.replace(omega1_rad_s=prm.omega1_rad_s)
        if readout.omega1_rad_s is not None:
            _omega1_in_range(f"--readout-params {args.readout_params}: omega1_rad_s",
                             readout.omega1_rad_s)
        try:
            check_physical(readout)  # what the readout estimates with, as estimate's
        except ValueError as err:
            raise UsageError(f"--readout-params {args.readout_params}: not usable for "
                             f"estimation: {err}") from None
    if args.method is not None and args.method not in METHODS:
        raise UsageError("--method: " + unknown_choice("method", args.method, METHODS))
    fields: dict[str, Any] = dict(QUICK) if args.quick else {}
    fields.update(params=prm, readout_params=readout, method=args.method,
                  window_periods=args.window_periods, seed=args.seed,
                  noise={f: getattr(args, o) for o, f in NOISE.items()
                         if getattr(args, o) is not None})
    if args.fs is not None:
        fields["samples_per_period"] = args.fs / drive_frequency_hz(prm)
    elif args.samples_per_period is not None:
        fields["samples_per_period"] = args.samples_per_period
    if args.static_duration is not None:
        fields["static_s"] = args.static_duration
    if args.static_rate is not None:
        fields["static_rate"] = args.static_rate
    if args.sigma2_span is not None:
        fields["sigma2_span"] = args.sigma2_span
    if args.fs is not None and not fields["samples_per_period"] > 2:
        raise UsageError(f"--fs: must be above 2 samples per drive period "
                         f"({2 * drive_frequency_hz(prm):.6g} Hz for this device), "
                         f"got {args.fs:g}")
    try:
        cfg = CampaignConfig.model_validate(fields)
        cfg.estimator()
    except ValidationError as err:
        raise UsageError("invalid settings: " + format_validation_error(err, "option")) from None
    _check_size(args, cfg)
    return cfg


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def check_output_dir(out: Path) -> None:
    """Refuse ``--out`` before the campaign when it could not take the datasheet: an
    existing non-directory, or a missing directory whose nearest existing ancestor is
    not a writable directory. Nothing is created here."""
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a directory")
        if not os.access(out, os.W_OK | os.X_OK):
            raise UsageError(f"--out {out}: directory is not writable")
        return
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"--out {out}: cannot be created ({parent} is not a directory)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out}: cannot be created ({parent} is not writable)")


#: The signals that stop a campaign (its pool first), and how long the way out may take.
_STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
_EXIT_GRACE_S = 20.0


@contextmanager
def _sigterm_exits() -> Iterator[None]:
    """While the campaign runs, SIGTERM and SIGINT raise SystemExit(128 + signal) in the
    main thread, so that the worker pool is stopped on the way out (SIGTERM's default
    would end this process at once and leave the workers running). Should the way out
    not end the process within :data:`_EXIT_GRACE_S` (the exception lands in code that
    holds it up), a watchdog ends it; the workers get SIGTERM with it (their parent-death
    signal)."""

    def handler(signum: int, frame: FrameType | None) -> None:
        for sig in _STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)  # one stop is enough
        name = signal.Signals(signum).name
        # os.write: a print could re-enter a write to stderr that the signal interrupted
        os.write(2, f"gyro-ident characterize: stopped by {name}\n".encode())
        watchdog = threading.Timer(_EXIT_GRACE_S, os._exit, (128 + signum,))
        watchdog.daemon = True
        watchdog.start()
        raise SystemExit(128 + signum)

    try:
        previous = {sig: signal.signal(sig, handler) for sig in _STOP_SIGNALS}
    except ValueError:  # not the main thread: leave the signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run(args: argparse.Namespace) -> int:
    """Run the campaign and write the datasheet."""
    cfg = build_config(args)
    cpus = available_cpus()
    workers = args.workers if args.workers is not None else min(2, cpus)
    if workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {workers}")
    if workers > cpus:
        print(f"gyro-ident characterize: --workers {workers}: capped at {cpus}, the CPUs "
              "available", file=sys.stderr)
        workers = cpus
    check_output_dir(args.out)
    with _sigterm_exits():
        return _campaign(args, cfg, workers)


def _campaign(args: argparse.Namespace, cfg: Any, workers: int) -> int:
    from tqdm import tqdm

    from gyro_ident.estimator.warmup import warm_up_kernels
    from gyro_ident.nodes.runtime import announce_compiling
    from gyro_ident.offline.characterize import characterize
    from gyro_ident.offline.datasheet import datasheet_table, write_datasheet
    from gyro_ident.sim.simulation import warm_up_kernels as sim_kernels

    announce_compiling("gyro-ident characterize", [*warm_up_kernels(), *sim_kernels(["full"])])

    bar = tqdm(total=1, desc="characterize", unit="run", file=sys.stderr,
               disable=not sys.stderr.isatty())

    def progress(name: str) -> None:
        if name.startswith("fs"):
            bar.total += 1
        bar.set_postfix_str(name, refresh=False)
        bar.update(1)

    def stage(name: str, runs: int) -> None:
        bar.total += runs
        bar.set_description(name)

    try:
        sheet, arrays = characterize(cfg, workers=workers, progress=progress, on_stage=stage)
    finally:
        bar.close()
    try:
        paths = write_datasheet(sheet, arrays["allan"], args.out)
    except OSError as err:  # beyond what check_output_dir can see (e.g. under /proc)
        raise UsageError(f"--out {args.out}: {err.strerror or err}") from None
    for row in datasheet_table(sheet):
        print(f"{row[0]:<48} {row[1]:>14} {row[2]}")
    print(f"wrote {', '.join(p.name for p in paths)} to {args.out}")
    return 0
