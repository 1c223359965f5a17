"""The device-error options shared by ``gyro-estimator`` and ``gyro-ident estimate``: the
sense pilot tone the readout injects (``--pilot-*``), so that σ2, c2 (Q) and the
quadrature are identified from it, and the device's Brownian θ1 (``--thermal-variance``),
process noise of the dynamic filter (D12) (docs/device-errors.md). The simulator reports
its own in ``ParamsMessage.pilot`` and ``ParamsMessage.thermal_variance_rad2`` and
recordings keep them; these options override them.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from gyro_ident.errors import UsageError

__all__ = ["add_pilot_args", "c2_assumed_field", "pilot_field", "readout_fields",
           "thermal_field"]


def add_pilot_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--pilot-amplitude``, ``--pilot-frequency`` and ``--pilot-phase``."""
    g = parser.add_argument_group("sense pilot tone (default: the simulator's or the "
                                  "recording's, else none)")
    g.add_argument("--pilot-amplitude", type=float, default=None, metavar="FP",
                   help="pilot amplitude fp of fp sin(pp τ + ψp) on (11), as f0")
    g.add_argument("--pilot-frequency", type=float, default=None, metavar="PP",
                   help="pilot frequency ratio pp = Pp/ω1 (a few c2 from p; within 10 %% "
                        "of p and not on it)")
    g.add_argument("--pilot-phase", type=float, default=0.0, metavar="RAD",
                   help="pilot phase ψp, rad, at the stream's t = 0 (default 0)")
    parser.add_argument(
        "--thermal-variance", type=float, default=None, metavar="RAD2",
        help="the device's Brownian θ1 = kB T/k11 (E5), rad²: process noise of the dynamic "
             "filter (D12), so that its std holds the thermal rate noise (default: the "
             "simulator's or the recording's, else 0)")
    parser.add_argument(
        "--c2-tolerance", type=float, default=None, metavar="REL",
        help="without a pilot tone: c2 lies within ±REL of the parameters' value over the "
             "temperature range (a datasheet's Q tempco × range); the published rate std "
             "holds its effect through (E16) (default: the simulator's or the recording's "
             "statement, else c2 exact)")


def pilot_field(args: argparse.Namespace) -> dict[str, Any] | None:
    """The ``EstimatorConfig.pilot`` mapping of the options, or None when not given.

    Raises
    ------
    UsageError
        If only one of amplitude and frequency is given, or a value is not finite and
        positive.
    """
    amp, freq = args.pilot_amplitude, args.pilot_frequency
    if amp is None and freq is None:
        return None
    if amp is None or freq is None:
        raise UsageError("--pilot-amplitude and --pilot-frequency go together")
    for name, v in (("--pilot-amplitude", amp), ("--pilot-frequency", freq)):
        if not (math.isfinite(v) and v > 0.0):
            raise UsageError(f"{name} must be finite and > 0, got {v!r}")
    if not math.isfinite(args.pilot_phase):
        raise UsageError(f"--pilot-phase must be finite, got {args.pilot_phase!r}")
    return {"tone": {"amplitude": amp, "frequency": freq, "phase_rad": args.pilot_phase}}


def thermal_field(args: argparse.Namespace) -> float | None:
    """``--thermal-variance`` checked (None when not given).

    Raises
    ------
    UsageError
        If it is not finite or negative.
    """
    v = args.thermal_variance
    if v is None:
        return None
    if not (math.isfinite(v) and v >= 0.0):
        raise UsageError(f"--thermal-variance must be finite and >= 0, got {v!r}")
    return float(v)


def c2_assumed_field(args: argparse.Namespace, recorded: float | None = None) -> float | None:
    """``EstimatorConfig.c2_assumed_rel_std`` from ``--c2-tolerance`` (else from the
    ``recorded`` ParamsMessage.c2_tolerance_rel), or None when neither states one.

    Raises
    ------
    UsageError
        If the option is not finite or outside [0, 1].
    """
    from gyro_ident.estimator.device.quadrature import uniform_std

    v = args.c2_tolerance
    if v is not None and not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise UsageError(f"--c2-tolerance must be finite and within [0, 1], got {v!r}")
    tol = recorded if v is None else float(v)
    return None if tol is None else uniform_std(tol)


def readout_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The EstimatorConfig fields both commands take from these options and
    ``--rate-bandwidths``: ``pilot``, ``c2_assumed_rel_std`` and ``dynamic``
    (bandwidths, θ1), each only where an option sets it (a simulator's statement applies
    to the rest, :func:`gyro_ident.estimator.configuration.estimator_config`).

    Raises
    ------
    UsageError
        If an option is out of range (checked in the order pilot, c2, θ1).
    """
    from gyro_ident.estimator.filtering.dynamic import with_thermal

    out: dict[str, Any] = {}
    pilot = pilot_field(args)
    if pilot is not None:
        out["pilot"] = pilot
    c2_std = c2_assumed_field(args)
    if c2_std is not None:
        out["c2_assumed_rel_std"] = c2_std
    bandwidths = (None if args.rate_bandwidths is None
                  else {"bandwidths_over_mech": args.rate_bandwidths})
    dynamic = with_thermal(bandwidths, thermal_field(args))
    if dynamic is not None:
        out["dynamic"] = dynamic
    return out
