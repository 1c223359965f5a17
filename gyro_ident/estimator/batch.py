"""The estimates of one chunk as columns: :class:`EstimateBatch`.

The dynamic readout without a pilot (the default) publishes its estimates as one row per
estimate of float columns (:data:`FLOAT_COLUMNS`, the :class:`~gyro_ident.estimator.state.
Estimate` fields of that name), warning bits with their values and details
(:mod:`gyro_ident.estimator.warning_codes`), and the fields every row of the chunk
shares. Nothing is made per estimate until it is read: the batch is a sequence of
:class:`Estimate` records, each made (once) when indexed or iterated, and
:meth:`EstimateBatch.rate_fields_rows` gives the rate messages' field mappings straight
from the columns.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np

from gyro_ident.estimator.state import NOT_IN_MESSAGE, Estimate, EstimatorConfig
from gyro_ident.estimator.warning_codes import warnings_of

__all__ = ["FLOAT_COLUMNS", "EstimateBatch"]  # and the column indices C_*

#: The float fields of an :class:`Estimate` a batch holds as columns (then ``method_none``:
#: 1.0 where the estimate's method is ``none``), in the record's order.
FLOAT_COLUMNS = ("t", "omega_z", "omega_z_rad_s", "omega_z_std", "a1", "a2", "psi1", "psi2",
                 "sigma2_est", "omega_z_88", "omega_z_87", "omega_z_corrected", "omega_z_raw",
                 "omega_z_88_minus_corrected", "domega_dsigma2", "tau", "bias_88_rel",
                 "domega_corr_dsigma2", "quadrature", "quadrature_std", "c2_est", "c2_std",
                 "q_factor", "q_factor_std", "method_none")
(C_T, C_WZ, C_RAD, C_STD, C_A1, C_A2, C_PSI1, C_PSI2, C_S2, C_W88, C_W87, C_WC, C_RAW, C_DIFF,
 C_D88, C_TAU, C_BREL, C_DWC, C_Q, C_QSTD, C_C2, C_C2STD, C_QF, C_QFSTD,
 C_NONE) = range(len(FLOAT_COLUMNS))  # the columns' indices, for compiled writers
_RECORD_FIELDS = tuple(Estimate.__dataclass_fields__)
_MESSAGE_FIELDS = tuple(n for n in _RECORD_FIELDS if n not in NOT_IN_MESSAGE)


@dataclass(frozen=True, eq=False)
class EstimateBatch(Sequence[Estimate]):
    """The estimates one chunk of one gyro completed, as columns (oldest first).

    Attributes
    ----------
    gyro_id, seq, time_unit, n_samples, segment_seq_first
        Shared by every row: the gyro, the chunk's seq, the time unit of ``t``, the
        samples per block and the segment's first chunk.
    first_window_start_seq, first_kalman_reset
        ``window_start_seq`` and ``kalman_reset`` of the first row (every later row's
        window starts in this chunk, and only a segment's first block resets).
    has_rad_s
        Whether ``omega_z_rad_s`` is published (ω1 known); else it is None in every row.
    finite
        Whether every row's ωz and its std are finite.
    device_fields
        Whether the rows hold the device fields without a pilot (``sense_model``
        ``assumed``); else those fields are None, for the caller to complete.
    values
        ``(n, len(FLOAT_COLUMNS))`` float columns.
    mask, warn_values, warn_details
        The warning bits of each row and, per code, its value and detail.
    cfg
        The configuration that made it (the warnings' messages quote its tolerances).
    """

    gyro_id: str
    seq: int
    time_unit: str
    n_samples: int
    segment_seq_first: int
    first_window_start_seq: int
    first_kalman_reset: bool
    has_rad_s: bool
    device_fields: bool
    finite: bool
    values: np.ndarray
    mask: np.ndarray
    warn_values: np.ndarray
    warn_details: np.ndarray
    cfg: EstimatorConfig
    _records: list[Estimate | None] = field(default_factory=list, repr=False)

    def __len__(self) -> int:
        return int(self.values.shape[0])

    @overload
    def __getitem__(self, i: int) -> Estimate: ...
    @overload
    def __getitem__(self, i: slice) -> list[Estimate]: ...

    def __getitem__(self, i: int | slice) -> Estimate | list[Estimate]:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        k = i + n if i < 0 else i
        if not 0 <= k < n:
            raise IndexError(f"estimate {i} of {n}")
        if not self._records:
            self._records.extend([None] * n)
        rec = self._records[k]
        if rec is None:
            rec = self._records[k] = self._record(k)
        return rec

    def __iter__(self) -> Iterator[Estimate]:
        return (self[k] for k in range(len(self)))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Sequence) and not isinstance(other, (str, bytes)):
            return list(self) == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def _parts(self, k: int, f: list[Any], mask: int, message: bool) -> list[Any]:
        """Row ``k``'s fields in the record's order (without those not in the message when
        ``message``), from its columns ``f`` and warning bits ``mask``."""
        if not self.has_rad_s:
            f[C_RAD] = None
        warns: list[Any] = warnings_of(mask, self.warn_values[k].tolist(),
                                       self.warn_details[k].tolist(), self.cfg) if mask else []
        if message and warns:
            warns = [w.as_dict() for w in warns]
        first = k == 0
        row = [self.gyro_id, self.seq, *f[C_T:C_W88], "none" if f[C_NONE] else "dynamic",
               warns, self.time_unit, *f[C_W88:C_TAU],
               self.first_window_start_seq if first else self.seq, self.n_samples,
               self.first_kalman_reset if first else False]
        if not message:
            row += [*f[C_TAU:C_Q], self.segment_seq_first]
        if self.device_fields:
            row += [*f[C_Q:C_NONE], "assumed", None]
        else:
            row += [None] * (C_NONE - C_Q + 2)
        return row

    def _record(self, k: int) -> Estimate:
        row = self._parts(k, self.values[k].tolist(), int(self.mask[k]), False)
        return Estimate.from_values(dict(zip(_RECORD_FIELDS, row, strict=True)))

    def rate_fields_rows(self) -> list[dict[str, Any]]:
        """Each row's ``RateMessage`` fields as a JSON-ready mapping (what
        :meth:`Estimate.rate_fields` of its record gives), without making the records."""
        masks = self.mask.tolist()
        return [dict(zip(_MESSAGE_FIELDS, self._parts(k, f, masks[k], True), strict=True))
                for k, f in enumerate(self.values.tolist())]
