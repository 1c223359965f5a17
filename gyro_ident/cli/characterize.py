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
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from gyro_ident.errors import UsageError
from gyro_ident.estimator.methods import DEFAULT_WINDOW_PERIODS, METHODS
from gyro_ident.params import load_params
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
                   help="ω1 in rad/s (default: the parameters' omega1_rad_s; required when "
                        "they have none, e.g. 6283.19 for SET5 at a 1 kHz drive)")
    p.add_argument("--readout-params", default=None, metavar="NAME|FILE",
                   help="what the readout believes about the device (default: --params; "
                        "takes the device's ω1 if it has none)")
    rate = p.add_mutually_exclusive_group()
    rate.add_argument("--samples-per-period", type=float, default=None, metavar="N",
                      help="samples per drive period (default 20)")
    rate.add_argument("--fs", type=float, default=None, metavar="HZ", help="sample rate, Hz")
    noise = p.add_argument_group("noise (as gyro-sim; all off by default)")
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
                     help="demodulation block in drive periods (default "
                          f"{DEFAULT_WINDOW_PERIODS:g}, the estimator's)")
    camp = p.add_argument_group("campaign")
    camp.add_argument("--static-duration", type=float, default=None, metavar="S",
                      help="static (Allan) run, seconds (default 1800; --quick "
                           f"{QUICK['static_s']:g})")
    camp.add_argument("--static-rate", type=float, default=None, metavar="RAD_S",
                      help="input rate of the static run (default 0, as IEEE 952)")
    camp.add_argument("--sigma2-span", type=float, default=None, metavar="DS2",
                      help="σ2 half-range of the sensitivity test (default c2/5)")
    camp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    camp.add_argument("--workers", type=int, default=None, metavar="N",
                      help="worker processes (default: min(2, CPUs))")
    camp.add_argument("--quick", action="store_true",
                      help=f"short campaign (tests, a first look): {QUICK['static_s']:g} s "
                           f"static run, start-up exclusion {QUICK['settle_tc']:g} time "
                           "constants, fewer points")
    p.add_argument("--out", type=Path, default=Path("characterize-out"), metavar="DIR",
                   help="output directory (default characterize-out)")
    p.set_defaults(func=run)


def _finite(name: str, v: float | None) -> None:
    if v is not None and not math.isfinite(v):
        raise UsageError(f"--{name.replace('_', '-')}: must be finite, got {v}")


def build_config(args: argparse.Namespace) -> Any:
    """The :class:`~gyro_ident.offline.characterize.CampaignConfig` of the options."""
    from gyro_ident.offline.characterize import (
        CampaignConfig,
        drive_frequency_hz,
        missing_omega1_message,
    )

    for name in ("omega1", "fs", "samples_per_period", "static_duration", "sigma2_span",
                 "static_rate",
                 "window_periods", *NOISE):
        _finite(name, getattr(args, name, None))
    prm = load_params(args.params)
    if args.omega1 is not None:
        prm = prm.replace(omega1_rad_s=args.omega1)
    if prm.omega1_rad_s is None:
        raise UsageError(f"--params {args.params}: {missing_omega1_message(prm)}")
    readout = None
    if args.readout_params is not None:
        readout = load_params(args.readout_params)
        if readout.omega1_rad_s is None:
            readout = readout.replace(omega1_rad_s=prm.omega1_rad_s)
    if args.method is not None and args.method not in METHODS:
        raise UsageError("--method: " + unknown_choice("method", args.method, METHODS))
    fields: dict[str, Any] = dict(QUICK) if args.quick else {}
    fields.update(params=prm, readout_params=readout, method=args.method,
                  window_periods=args.window_periods, seed=args.seed,
                  noise={f: getattr(args, o) for o, f in NOISE.items()
                         if getattr(args, o) is not None})
    if args.fs is not None:
        if not args.fs > 0:
            raise UsageError(f"--fs: must be positive, got {args.fs}")
        fields["samples_per_period"] = args.fs / drive_frequency_hz(prm)
    elif args.samples_per_period is not None:
        fields["samples_per_period"] = args.samples_per_period
    if args.static_duration is not None:
        fields["static_s"] = args.static_duration
    if args.static_rate is not None:
        fields["static_rate"] = args.static_rate
    if args.sigma2_span is not None:
        fields["sigma2_span"] = args.sigma2_span
    try:
        cfg = CampaignConfig.model_validate(fields)
        cfg.estimator()
    except ValidationError as err:
        raise UsageError("invalid settings: " + format_validation_error(err, "option")) from None
    return cfg


def run(args: argparse.Namespace) -> int:
    """Run the campaign and write the datasheet."""
    cfg = build_config(args)
    workers = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    if workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {workers}")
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
    paths = write_datasheet(sheet, arrays["allan"], args.out)
    for row in datasheet_table(sheet):
        print(f"{row[0]:<48} {row[1]:>14} {row[2]}")
    print(f"wrote {', '.join(p.name for p in paths)} to {args.out}")
    return 0
