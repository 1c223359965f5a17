"""The project's small exception hierarchy.

Every error derives from :class:`GyroIdentError` and from the built-in exception that
describes it best, so callers may catch either.
"""


class GyroIdentError(Exception):
    """Base class of every error raised by gyro-ident."""


class ParameterError(GyroIdentError, ValueError):
    """A parameter set, parameter file or parameter value is invalid."""


class ConvergenceError(GyroIdentError, RuntimeError):
    """A numerical procedure (integrator, root finder) did not converge."""


class WireFormatError(GyroIdentError, ValueError):
    """A payload on the wire cannot be decoded (truncated, wrong schema, bad values)."""


class UsageError(GyroIdentError, ValueError):
    """A command-line option or input file is invalid."""
