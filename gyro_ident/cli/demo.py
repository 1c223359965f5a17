"""``gyro-ident demo``: the one-command demonstration (no router, no setup).

Starts ``gyro-sim`` and ``gyro-estimator`` as subprocesses on a private loopback port,
shows the live ωz estimate against the truth, runs the scripted scenario of
:mod:`gyro_ident.offline.scenario` (constant rate, a step, a σ2 drift raising the
``sigma2_large`` warning) and ends with a phase table and ``demo.png``
(:mod:`gyro_ident.nodes.demo`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gyro_ident.errors import UsageError


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``demo``."""
    p = subparsers.add_parser(
        "demo", help="run simulator + estimator live on a scripted scenario (~35 s)",
        description="Start gyro-sim and gyro-estimator on a private loopback port, show "
        "the live rate estimate against the truth, run a constant-rate / step / σ2-drift "
        "scenario (SET5 at ω1 = 2π·1 kHz) and write demo.png, summary.json and demo.mcap.")
    p.add_argument("--out", type=Path, default=Path("demo-out"), metavar="DIR",
                   help="output directory (default: demo-out)")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--quick", action="store_true",
                       help="the same scenario in dimensionless time, 0.6× the wall time "
                            "(ω1 raised accordingly): about 20 s")
    speed.add_argument("--duration-scale", type=float, default=None, metavar="X",
                       help="multiply every time of the scenario by X (0.3..3); ω1 and the "
                            "σ2 drift rate are divided by X, so the run is the same in τ")
    p.add_argument("--plain", action="store_true",
                   help="plain progress lines even on a terminal")
    p.add_argument("--device-errors", action="store_true",
                   help="also run two gyros with quadrature, a PLL/AGC drive, Brownian noise "
                        "and a 40 K temperature ramp, one with a sense pilot tone and one "
                        "without (docs/device-errors.md): device-errors.png and a comparison")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the demo; exit status 0 on success, 1 without estimates, 130 on Ctrl-C."""
    from gyro_ident.nodes.demo import run_demo
    from gyro_ident.offline.scenario import DemoScenario

    scale = 0.6 if args.quick else (1.0 if args.duration_scale is None
                                    else args.duration_scale)
    if not 0.3 <= scale <= 3.0:
        raise UsageError(f"--duration-scale: must be within 0.3..3, got {scale}")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out: {args.out} exists and is not a directory")
    scenario = DemoScenario.model_validate({"scale": scale})
    from gyro_ident.offline.device_demo import DeviceErrorDemo

    result = run_demo(scenario, args.out, tty=False if args.plain else None,
                      device_errors=DeviceErrorDemo() if args.device_errors else None)
    return result.code
