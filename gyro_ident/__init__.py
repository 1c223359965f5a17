"""gyro-ident: angular-rate identification for nonlinear torsional MEMS gyroscopes.

The physics is that of J. Awrejcewicz, R. Starosta, G. Sypniewska-Kamińska,
"Complexity of resonances exhibited by a nonlinear micromechanical gyroscope: an
analytical study", Nonlinear Dyn 97 (2019) 1819-1836. Equation numbers in the code
are the paper's.
"""

__version__ = "0.1.0"
