"""The estimator's user-facing choices, importable without the numerical kernels.

The commands (``gyro-estimator``, ``gyro-ident estimate``) build their ``--method`` and
default options from here, so the choices and defaults have one owner.
"""

from __future__ import annotations

import argparse

__all__ = ["DEFAULT_OUTPUT_DECIMATION", "DEFAULT_RATE_BANDWIDTHS", "DEFAULT_WINDOW_PERIODS",
           "METHODS", "RATE_BANDWIDTHS_HELP", "bandwidths_arg", "parse_bandwidths"]

#: What can be published as ``omega_z``, the default first: ``dynamic`` is the IMM filter
#: on the envelope dynamics (:mod:`gyro_ident.estimator.filtering.dynamic`); the others are the
#: quasi-static block formulas (61)+(63), (87), (88) through the Kalman filter of
#: :mod:`gyro_ident.estimator.demodulation.kalman`.
METHODS: tuple[str, ...] = ("dynamic", "corrected", "87", "88")

#: Demodulation block, drive periods (short: the dynamic filter inverts the sense
#: dynamics, it needs the envelope's motion, not its average).
DEFAULT_WINDOW_PERIODS = 5.0

#: Publish every k-th block: one estimate per 10 drive periods by default.
DEFAULT_OUTPUT_DECIMATION = 2

#: Rate bandwidths of the IMM models, in units of the mechanical bandwidth c2/2.
DEFAULT_RATE_BANDWIDTHS: tuple[float, ...] = (0.5, 4.0, 40.0)


def parse_bandwidths(text: str) -> tuple[float, ...]:
    """``"0.5,4,40"`` → (0.5, 4.0, 40.0); raises ValueError naming the bad item."""
    out = []
    for item in text.split(","):
        try:
            v = float(item)
        except ValueError:
            raise ValueError(f"not a number: {item!r}") from None
        if not (v > 0 and v < float("inf")):
            raise ValueError(f"bandwidth must be finite and > 0, got {item!r}")
        out.append(v)
    if not 1 <= len(out) <= 6:
        raise ValueError(f"give 1 to 6 bandwidths, got {len(out)}")
    return tuple(out)


def bandwidths_arg(text: str) -> tuple[float, ...]:
    """:func:`parse_bandwidths` as an argparse ``type`` (a bad list exits 2 with the reason)."""
    try:
        return parse_bandwidths(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


#: ``--rate-bandwidths`` help text of the commands.
RATE_BANDWIDTHS_HELP = ("rate bandwidths of the dynamic filter's models in units of the "
                        "mechanical bandwidth c2/2 (default "
                        f"{','.join(f'{b:g}' for b in DEFAULT_RATE_BANDWIDTHS)})")
