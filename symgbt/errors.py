"""Exceptions raised by symgbt.

Every exception subclasses a built-in (``ValueError`` or ``TypeError``) so that callers
can catch it without importing symgbt, and every message names the offending argument,
what was expected and what was given.
"""

__all__ = [
    "SymgbtError",
    "DimensionError",
    "NonFiniteError",
    "CovarianceError",
    "ProbabilityError",
    "ControllabilityError",
    "ObservabilityError",
    "PolytopeError",
    "InfeasibleStartError",
    "InvalidGoalError",
    "InfeasibleControlError",
    "ProblemFileError",
]


class SymgbtError(Exception):
    """Base class of all symgbt errors."""


class DimensionError(SymgbtError, ValueError):
    """An array has the wrong number of dimensions or the wrong shape."""


class NonFiniteError(SymgbtError, ValueError):
    """An array holds NaN or infinite entries."""


class CovarianceError(SymgbtError, ValueError):
    """A matrix that must be a covariance (symmetric, semi-definite) is not."""


class ProbabilityError(SymgbtError, ValueError):
    """A probability or risk lies outside the open interval (0, 1)."""


class ControllabilityError(SymgbtError, ValueError):
    """The pair (A, B) is not controllable."""


class ObservabilityError(SymgbtError, ValueError):
    """The pair (A, C) is not observable."""


class PolytopeError(SymgbtError, ValueError):
    """A polytope is empty, unbounded or malformed."""


class InfeasibleStartError(SymgbtError, ValueError):
    """The start belief already violates a chance constraint."""


class InvalidGoalError(SymgbtError, ValueError):
    """The goal region is outside the workspace, inside an obstacle, or too small."""


class InfeasibleControlError(SymgbtError, ValueError):
    """The feedback gain's own spread leaves no nominal control inside the control bounds."""


class ProblemFileError(SymgbtError, ValueError):
    """A problem file is malformed; the message names the key."""
