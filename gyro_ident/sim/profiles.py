"""Angular-rate profiles ωz(t) for the simulator, parsed from a short spec string.

Specs
-----
==============================  =====================================================
``const:V``                     V for all times
``steps:T1=V1,T2=V2,...``       V_i from time T_i on (T increasing); the first value
                                also holds before T1 (so from 0)
``ramp:T0,V0,T1,V1``            V0 until T0, linear to V1 at T1, V1 after
``sine:MEAN,AMP,FREQ``          MEAN + AMP·sin(2π·FREQ·t)
``csv:PATH``                    columns time,value (a header line is allowed); linear
                                interpolation, held constant outside the table
==============================  =====================================================

Units. With ``physical=True`` (the parameters carry ``omega1_rad_s``) times are seconds,
values are rad/s and FREQ is in Hz. Otherwise times are in units of τ, values are the
dimensionless ωz = Ωz/ω1 and FREQ is in cycles per unit τ. The simulator converts rad/s to
ωz by dividing by ω1.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from gyro_ident.arrays import Real
from gyro_ident.errors import UsageError
from gyro_ident.validation import unknown_choice

__all__ = ["OmegaProfile"]

Kind = Literal["const", "steps", "ramp", "sine", "csv"]

_KINDS = ("const", "steps", "ramp", "sine", "csv")


def _number(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(
            f"omega-z profile {spec!r}: {what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"omega-z profile {spec!r}: {what} must be finite, got {text!r}")
    return value


@dataclass(frozen=True)
class OmegaProfile:
    """A piecewise-defined angular-rate profile (see the module docstring).

    Attributes
    ----------
    kind : str
        ``const``, ``steps``, ``ramp``, ``sine`` or ``csv``.
    times, levels : tuple of float
        Breakpoints and their values (steps, ramp, csv); for ``sine``,
        ``levels = (mean, amp, freq)``; for ``const``, ``levels = (value,)``.
    physical : bool
        True when times are seconds and values rad/s.
    spec : str
        The spec the profile came from.
    """

    kind: Kind
    times: tuple[float, ...]
    levels: tuple[float, ...]
    physical: bool
    spec: str

    @property
    def value_unit(self) -> str:
        """``"rad/s"`` or ``"1"`` (dimensionless ωz)."""
        return "rad/s" if self.physical else "1"

    def peak_abs(self) -> float:
        """The largest |value| the profile takes (its unit: :attr:`value_unit`)."""
        if self.kind == "sine":
            return abs(self.levels[0]) + abs(self.levels[1])
        return max(abs(v) for v in self.levels)

    @classmethod
    def constant(cls, value: float, physical: bool) -> OmegaProfile:
        """A constant profile."""
        return cls("const", (), (float(value),), physical, f"const:{value!r}")

    @classmethod
    def from_spec(cls, spec: str, physical: bool) -> OmegaProfile:
        """Parse ``spec``.

        Raises
        ------
        UsageError
            With a message naming the problem (unknown kind, bad number, non-increasing
            times, unreadable or malformed CSV).
        """
        if not isinstance(spec, str) or ":" not in spec:
            raise UsageError(
                f"omega-z profile {spec!r}: expected KIND:ARGS with KIND one of "
                f"{', '.join(_KINDS)} (e.g. 'const:0.0008' or 'steps:0=0,1.5=100')"
            )
        kind, _, body = spec.partition(":")
        kind = kind.strip().lower()
        body = body.strip()
        if kind == "const":
            return cls("const", (), (_number(body, "the value", spec),), physical, spec)
        if kind == "steps":
            return cls._steps(body, physical, spec)
        if kind == "ramp":
            parts = [x.strip() for x in body.split(",")]
            if len(parts) != 4:
                raise UsageError(f"omega-z profile {spec!r}: ramp needs T0,V0,T1,V1 "
                                 f"(4 numbers), got {len(parts)}")
            t0, v0, t1, v1 = (_number(x, n, spec) for x, n in zip(
                parts, ("T0", "V0", "T1", "V1"), strict=True))
            if not t1 > t0:
                raise UsageError(f"omega-z profile {spec!r}: ramp needs T1 > T0")
            return cls("ramp", (t0, t1), (v0, v1), physical, spec)
        if kind == "sine":
            parts = [x.strip() for x in body.split(",")]
            if len(parts) != 3:
                raise UsageError(f"omega-z profile {spec!r}: sine needs MEAN,AMP,FREQ "
                                 f"(3 numbers), got {len(parts)}")
            mean, amp, freq = (_number(x, n, spec) for x, n in zip(
                parts, ("MEAN", "AMP", "FREQ"), strict=True))
            if freq < 0.0:
                raise UsageError(f"omega-z profile {spec!r}: FREQ must be >= 0")
            return cls("sine", (), (mean, amp, freq), physical, spec)
        if kind == "csv":
            return cls._csv(body, physical, spec)
        raise UsageError(f"omega-z profile {spec!r}: " + unknown_choice("kind", kind, _KINDS))

    @classmethod
    def _steps(cls, body: str, physical: bool, spec: str) -> OmegaProfile:
        times: list[float] = []
        values: list[float] = []
        for item in (x.strip() for x in body.split(",")):
            if "=" not in item:
                raise UsageError(f"omega-z profile {spec!r}: step {item!r} must be T=V")
            t_txt, _, v_txt = item.partition("=")
            times.append(_number(t_txt.strip(), "a step time", spec))
            values.append(_number(v_txt.strip(), "a step value", spec))
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise UsageError(f"omega-z profile {spec!r}: step times must increase strictly")
        return cls("steps", tuple(times), tuple(values), physical, spec)

    @classmethod
    def _csv(cls, body: str, physical: bool, spec: str) -> OmegaProfile:
        path = Path(body)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise UsageError(f"omega-z profile {spec!r}: cannot read {path}: "
                             f"{err.strerror or err}") from None
        except UnicodeDecodeError:
            raise UsageError(f"omega-z profile {spec!r}: {path} is not a UTF-8 text file") from None
        times: list[float] = []
        values: list[float] = []
        for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
            if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                continue
            if len(row) < 2:
                raise UsageError(f"{path}:{lineno}: expected two columns time,value, got {row!r}")
            try:
                t, v = float(row[0]), float(row[1])
            except ValueError:
                if not times and lineno == 1:
                    continue  # header line
                raise UsageError(f"{path}:{lineno}: time and value must be numbers, "
                                 f"got {row[:2]!r}") from None
            if not (math.isfinite(t) and math.isfinite(v)):
                raise UsageError(f"{path}:{lineno}: time and value must be finite")
            if times and t <= times[-1]:
                raise UsageError(f"{path}:{lineno}: times must increase strictly "
                                 f"({t} after {times[-1]})")
            times.append(t)
            values.append(v)
        if not times:
            raise UsageError(f"omega-z profile {spec!r}: {path} holds no time,value rows")
        return cls("csv", tuple(times), tuple(values), physical, spec)

    def __call__(self, t: ArrayLike) -> Real:
        """Same as :meth:`values`."""
        return self.values(t)

    def values(self, t: ArrayLike) -> Real:
        """Profile values at times ``t`` (vectorised; rad/s or dimensionless, see
        :attr:`value_unit`)."""
        tt = np.asarray(t, dtype=np.float64)
        v = self.levels
        if self.kind == "const":
            return np.full(tt.shape, v[0])
        if self.kind == "steps":
            idx = np.searchsorted(np.asarray(self.times), tt, side="right") - 1
            return np.asarray(v)[np.clip(idx, 0, len(v) - 1)]
        if self.kind in ("ramp", "csv"):
            return np.asarray(np.interp(tt, np.asarray(self.times), np.asarray(v)))
        mean, amp, freq = v
        return np.asarray(mean + amp * np.sin(2.0 * math.pi * freq * tt), dtype=np.float64)
