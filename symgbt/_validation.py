"""Input checking shared by every public constructor.

The helpers convert user input to float arrays and raise the errors of
:mod:`symgbt.errors` with messages of the form "<name> must be <expectation>; got <what>." and
``parameter=<name>``.
"""

from __future__ import annotations

import numbers

import numpy as np

from .errors import (
    ArgumentError,
    ArgumentTypeError,
    CovarianceError,
    DimensionError,
    NonFiniteError,
    ProbabilityError,
)

# Relative tolerance of the symmetry and semi-definiteness checks.
_SYM_TOL = 1e-9
_PSD_TOL = 1e-10


def as_array(name, value, ndim=None, shape=None):
    """Return ``value`` as a finite float array, checking its dimensions and shape.

    ``shape`` may hold ``None`` for a free axis.
    """
    if value is None:
        raise ArgumentTypeError(f"{name} must be an array; got None.", name)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(
            f"{name} must be a numeric array; got {type(value).__name__} ({exc}).", name
        ) from None
    if ndim is None and shape is not None:
        ndim = len(shape)
    if ndim is not None and arr.ndim != ndim:
        want = f"shape {_fmt_shape(shape)}" if shape is not None else f"{ndim} dimensions"
        raise DimensionError(
            f"{name} must be a {ndim}-D array with {want}; got shape {arr.shape}.", name
        )
    if shape is not None:
        for have, want in zip(arr.shape, shape):
            if want is not None and have != want:
                raise DimensionError(
                    f"{name} must have shape {_fmt_shape(shape)}; got shape {arr.shape}.", name
                )
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        what = "NaN" if np.isnan(arr[bad]) else "inf"
        where = f" at index {bad}" if bad else ""
        raise NonFiniteError(f"{name} must be finite; got {what}{where}.", name)
    return arr


def as_vector(name, value, size=None):
    """Return a finite 1-D float array; scalars are promoted when ``size`` is 1."""
    if np.isscalar(value) and size == 1:
        value = [value]
    return as_array(name, value, shape=(size,))


def as_matrix(name, value, rows=None, cols=None):
    """Return a finite 2-D float array of shape ``(rows, cols)``."""
    return as_array(name, value, shape=(rows, cols))


def as_covariance(name, value, n=None, definite=False):
    """Return a symmetric positive semi-definite (or definite) ``(n, n)`` matrix."""
    kind = "positive definite" if definite else "positive semi-definite"
    try:
        arr = np.array(value, dtype=float) if value is not None else None
    except (TypeError, ValueError):
        raise ArgumentTypeError(
            f"{name} must be a numeric matrix; got {type(value).__name__}.", name
        ) from None
    if arr is None or arr.ndim != 2 or arr.shape[0] != arr.shape[1] or (
        n is not None and arr.shape != (n, n)
    ):
        want = f"({n}, {n})" if n is not None else "(n, n)"
        got = "None" if arr is None else f"shape {arr.shape}"
        raise DimensionError(
            f"{name} must be symmetric {kind} with shape {want}; got {got}.", name
        )
    arr = as_array(name, arr, ndim=2)
    scale = max(1.0, float(np.max(np.abs(arr)))) if arr.size else 1.0
    asym = float(np.max(np.abs(arr - arr.T))) if arr.size else 0.0
    if asym > _SYM_TOL * scale:
        raise CovarianceError(
            f"{name} must be symmetric; got a matrix with max |{name} - {name}^T| = {asym:.3g}.",
            name,
        )
    arr = 0.5 * (arr + arr.T)
    lo = float(np.linalg.eigvalsh(arr)[0]) if arr.size else 0.0
    if definite and lo <= _PSD_TOL * scale:
        raise CovarianceError(
            f"{name} must be symmetric positive definite; got smallest eigenvalue {lo:.3g}.",
            name,
        )
    if not definite and lo < -_PSD_TOL * scale:
        raise CovarianceError(
            f"{name} must be symmetric positive semi-definite; got smallest eigenvalue "
            f"{lo:.3g}.", name,
        )
    return arr


def as_probability(name, value):
    """Return ``value`` as a float in the open interval (0, 1)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a real number in (0, 1); got {value!r}.", name)
    value = float(value)
    if not (0.0 < value < 1.0):
        raise ProbabilityError(
            f"{name} must lie in the open interval (0, 1); got {value!r}.", name
        )
    return value


def as_positive(name, value, integer=False):
    """Return ``value`` as a positive float (or int when ``integer``)."""
    if integer:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ArgumentTypeError(f"{name} must be a positive integer; got {value!r}.", name)
        if value < 1:
            raise ArgumentError(f"{name} must be a positive integer; got {value!r}.", name)
        return int(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a positive real number; got {value!r}.", name)
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ArgumentError(f"{name} must be a positive finite number; got {value!r}.", name)
    return value


def as_count(name, value):
    """Return ``value`` as an int ``>= 0``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ArgumentError(f"{name} must be an integer >= 0; got {value!r}.", name)
    return int(value)


def as_nonnegative(name, value):
    """Return ``value`` as a finite float ``>= 0``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a non-negative real number; got {value!r}.",
                                name)
    value = float(value)
    if not np.isfinite(value) or value < 0.0:
        raise ArgumentError(f"{name} must be a finite number >= 0; got {value!r}.", name)
    return value


def as_choice(name, value, choices):
    """Return ``value`` when it is one of ``choices`` (strings)."""
    if not isinstance(value, str) or value not in choices:
        raise ArgumentError(f"{name} must be one of {tuple(choices)}; got {value!r}.", name)
    return value


def as_list(name, value, what):
    """``list(value)``, or an :class:`ArgumentTypeError` naming ``name`` and ``what`` it must
    be a sequence of."""
    try:
        return list(value)
    except TypeError:
        raise ArgumentTypeError(f"{name} must be a sequence of {what}; got "
                                f"{type(value).__name__}.", name) from None


def as_bool(name, value):
    """Return ``value`` when it is a bool (``numpy.bool_`` included); no truthy stand-ins."""
    if not isinstance(value, bool | np.bool_):
        raise ArgumentTypeError(f"{name} must be True or False; got {value!r}.", name)
    return bool(value)


def as_seed(name, seed):
    """Check ``seed``: None, a non-negative integer, a ``SeedSequence`` or a ``Generator``."""
    if seed is None or isinstance(seed, np.random.SeedSequence | np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ArgumentTypeError(f"{name} must be a non-negative integer, a numpy SeedSequence "
                                f"or Generator, or None; got {seed!r}.", name)
    if seed < 0:
        raise ArgumentError(f"{name} must be a non-negative integer; got {seed!r}.", name)
    return int(seed)


def check_names(what, given, allowed):
    """Raise :class:`ArgumentTypeError` naming the first of ``given`` not in ``allowed``.

    ``what`` starts the message: ``"replace() got unknown arguments"``.
    """
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ArgumentTypeError(f"{what} {unknown}; expected some of {sorted(allowed)}.",
                                unknown[0])


def _fmt_shape(shape):
    inner = ", ".join("n" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"
