"""Physical checks of device parameters before the estimator trusts them (pure).

Validation of :class:`~gyro_ident.params.GyroParams` accepts every value the equations
(10)-(11) can be integrated with; identification needs more. The rate is read from the
sense response through the damping, (87)-(88): with c2 = 0 every formula degenerates
(ωz = 0 with a vanishing std was published for such a file), with c1 = 0 or f0 = 0
there is no steady drive amplitude a1 to normalise by. :func:`physical_problems` lists
what makes a parameter set unusable for estimation; the estimator refuses such sets
from a file (``--params``, exit 2) and from a params reply (``params_unavailable``).
"""

from __future__ import annotations

import math

from gyro_ident.params import GyroParams

__all__ = ["check_physical", "physical_problems"]


def physical_problems(prm: GyroParams) -> list[str]:
    """Every reason ``prm`` cannot be used to identify ωz (empty: usable)."""
    out = []
    for name in ("c1", "c2", "f0", "sigma1", "sigma2", "alpha1", "alpha2", "j1", "j2",
                 "j3", "j4", "omega_z"):
        value = getattr(prm, name)
        if not math.isfinite(value):
            out.append(f"{name} = {value} is not finite")
    if not 0 < prm.c1 < 1:
        out.append(f"gimbal damping c1 = {prm.c1} must be in (0, 1): a resonator, Q = 1/c1 "
                   "> 1 (the slow flow averages over many periods)")
    if not 0 < prm.c2 < 1:
        out.append(f"plate damping c2 = {prm.c2} must be in (0, 1) (the rate is read "
                   "through it, (87)-(88); Q = 1/c2 > 1)")
    if prm.f0 == 0:
        out.append("drive torque f0 = 0: no drive amplitude to identify from")
    if not prm.p > 0:
        out.append(f"drive frequency ratio p = {prm.p} must be > 0")
    return out


def check_physical(prm: GyroParams) -> GyroParams:
    """Return ``prm`` if it is usable for estimation, else raise ``ValueError``."""
    problems = physical_problems(prm)
    if problems:
        raise ValueError("; ".join(problems))
    return prm
