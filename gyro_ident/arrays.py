"""The array types every numerical module annotates with (one owner for the aliases)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["Complex", "Real"]

#: A float64 array: samples, envelopes, states.
Real = NDArray[np.float64]
#: A complex128 array: phasors.
Complex = NDArray[np.complex128]
