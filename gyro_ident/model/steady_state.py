"""Steady states (60)-(63), resonance curves and folds: the combined namespace.

The implementation lives in three modules; this one re-exports their public names so
that ``from gyro_ident.model.steady_state import …`` keeps working:

:mod:`gyro_ident.model.steady_solve`
    residuals (60)-(63), :class:`SteadyState`, the solvers (:func:`steady_states`,
    :func:`steady_state_at`);
:mod:`gyro_ident.model.resonance`
    :class:`ResonanceCurve`, :func:`sweep`, :func:`resonance_curve`,
    :func:`resonance_curve_sigma2`;
:mod:`gyro_ident.model.folds`
    :class:`FoldInfo`, :func:`is_multivalued`, :func:`fold_margin`,
    :func:`resonance_zone`, :func:`critical_damping`.
"""

from __future__ import annotations

from gyro_ident.model.folds import (
    FoldInfo,
    critical_damping,
    fold_margin,
    is_multivalued,
    resonance_zone,
)
from gyro_ident.model.resonance import (
    ResonanceCurve,
    resonance_curve,
    resonance_curve_sigma2,
    sweep,
)
from gyro_ident.model.steady_solve import (
    SteadyState,
    solve_general,
    steady_state_at,
    steady_state_residual,
    steady_states,
)

#: Former private name of :func:`gyro_ident.model.steady_solve.solve_general`.
_solve_general = solve_general

__all__ = [
    "FoldInfo",
    "ResonanceCurve",
    "SteadyState",
    "critical_damping",
    "fold_margin",
    "is_multivalued",
    "resonance_curve",
    "resonance_curve_sigma2",
    "resonance_zone",
    "solve_general",
    "steady_state_at",
    "steady_state_residual",
    "steady_states",
    "sweep",
]
