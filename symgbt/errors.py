"""Exceptions raised by symgbt.

Every exception subclasses a built-in (``ValueError``, ``TypeError`` or ``RuntimeError``) so
that callers can catch it without importing symgbt, every message names the offending
argument, what was expected and what was given, and :attr:`SymgbtError.parameter` names the
argument itself (``"start"``, ``"obstacles[1]"``, ``"p_safe"``), so that a reader of a problem
file can point at the key without parsing the message.
"""

__all__ = [
    "SymgbtError",
    "ArgumentError",
    "ArgumentTypeError",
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
    "ResultFileError",
    "KernelCompileError",
    "SolverError",
    "MissingExtraError",
]


class SymgbtError(Exception):
    """Base class of all symgbt errors.

    Parameters
    ----------
    message : str
        What was expected and what was given.
    parameter : str, optional
        The argument the error is about (``None`` when it is about no single one).
    """

    def __init__(self, message, parameter=None):
        super().__init__(message)
        self.parameter = parameter


class ArgumentError(SymgbtError, ValueError):
    """An argument has a value outside its documented range or set of choices."""


class ArgumentTypeError(SymgbtError, TypeError):
    """An argument has the wrong type."""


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
    """A problem file is malformed; the message and :attr:`parameter` name the key."""


class ResultFileError(SymgbtError, ValueError):
    """A saved result is unreadable or malformed; the message names the file and the key."""


class KernelCompileError(SymgbtError, RuntimeError):
    """The C compiler failed on the generated interval kernel.

    Parameters
    ----------
    message : str
        One line: the command and the compiler's first error.
    details : str, optional
        The compiler's whole error output.
    """

    def __init__(self, message, details=""):
        super().__init__(message)
        self.details = details


class SolverError(SymgbtError, RuntimeError):
    """A convex solver did not reach an optimal solution of a subproblem that has one."""


class MissingExtraError(SymgbtError, ImportError):
    """An optional part of symgbt needs a package that is not installed; the message names
    the extra to install (``pip install "symgbt[ompl]"``)."""
