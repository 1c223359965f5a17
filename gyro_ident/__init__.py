"""gyro-ident: angular-rate identification for nonlinear torsional MEMS gyroscopes.

The physics is that of J. Awrejcewicz, R. Starosta, G. Sypniewska-Kamińska,
"Complexity of resonances exhibited by a nonlinear micromechanical gyroscope: an
analytical study", Nonlinear Dyn 97 (2019) 1819-1836. Equation numbers in the code
are the paper's.

Importing the package points numba's kernel cache at a directory keyed by the numerical
core's sources (:func:`gyro_ident.kernel_cache.use_source_keyed_cache`).
"""

import os as _os

from gyro_ident.kernel_cache import use_source_keyed_cache as _use_source_keyed_cache

__version__ = "0.1.0"

# before any kernel is declared: numba's cache keyed by the numerical core's sources
_use_source_keyed_cache(_os.path.dirname(__file__))
