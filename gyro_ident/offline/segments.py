"""Which part of a rate sequence an Allan analysis may use: start-up and stationarity.

An Allan deviation describes a *stationary* noise process. A recording of a gyro's rate
output may contain a start-up transient, scripted steps or ramps of the input, or
estimator transients after them; analysed as a whole, the curve then describes the
script, not the sensor. :func:`stationary_segment` finds the longest stretch without
such changes and says whether the input was stationary at all.

Method. The sequence (n values) is cut into B = clip(n/32, 8, 64) blocks of equal length
L; d_k are the differences of consecutive block means and s = 1.4826·MAD(d) their
robust spread (what noise alone gives). A *change* is a difference farther than 6 s
from the median difference (a step, or a transient settling faster than a block). The
longest run of blocks without a change is the segment (the later one on a tie). A
*trend* (a ramp) moves every block mean alike: it is flagged when the median difference
within the segment exceeds 5·1.25·s/√(B_seg − 1) (five standard errors of a median).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Segment", "stationary_segment"]

#: A block-mean difference beyond this many robust spreads from the median is a change.
CHANGE_SPREADS = 6.0
#: A median block-mean difference beyond this many standard errors is a trend.
TREND_ERRORS = 5.0


@dataclass(frozen=True)
class Segment:
    """Samples ``start`` … ``stop − 1`` of the sequence, and what was found."""

    start: int
    stop: int
    changes: tuple[int, ...]  # sample indices where a change was found
    trend_per_sample: float | None  # the ramp found in the segment, or None

    @property
    def stationary(self) -> bool:
        """No change anywhere and no trend in the segment."""
        return not self.changes and self.trend_per_sample is None


def stationary_segment(y: NDArray[np.float64]) -> Segment:
    """The longest stretch of ``y`` without a change (see the module docstring)."""
    x = np.asarray(y, dtype=float)
    n = int(x.size)
    nb = int(np.clip(n // 32, 8, 64))
    if n < 2 * nb:
        return Segment(0, n, (), None)
    length = n // nb
    means = x[:nb * length].reshape(nb, length).mean(axis=1)
    d = np.diff(means)
    med = float(np.median(d))
    spread = 1.4826 * float(np.median(np.abs(d - med)))
    if spread == 0.0:
        spread = float(np.finfo(float).tiny)
    jumps = np.flatnonzero(np.abs(d - med) > CHANGE_SPREADS * spread) + 1  # block index
    edges = [0, *jumps.tolist(), nb]
    runs = [(b - a, a, b) for a, b in itertools.pairwise(edges) if b > a]
    _, b0, b1 = max(runs, key=lambda r: (r[0], r[1]))
    start = b0 * length
    stop = n if b1 == nb else b1 * length
    trend = None
    seg_d = np.diff(means[b0:b1])
    if seg_d.size >= 2:
        m = float(np.median(seg_d))
        if abs(m) > TREND_ERRORS * 1.25 * spread / math.sqrt(seg_d.size):
            trend = m / length
    return Segment(start, stop, tuple(int(j * length) for j in jumps), trend)
