"""Linear stochastic systems with sampled measurements, and their feedback gains.

A :class:`LinearSystem` is the SDE ``dx = (A x + B u) dt + G dw`` (``E[dw dw^T] = Q dt``)
with measurements ``z_k = C x(t_k) + v_k``, ``v_k ~ N(0, R)``, every ``dt``.
"""

from __future__ import annotations

import numbers

import control
import numpy as np

from ._linalg import exact_flow
from ._validation import as_covariance, as_matrix, as_positive
from .errors import ArgumentError, ControllabilityError, DimensionError, ObservabilityError

__all__ = [
    "LinearSystem",
    "single_integrator",
    "double_integrator",
    "lqr_gain",
    "dlqr_gain",
]


class LinearSystem:
    """A linear SDE with noisy measurements sampled every ``dt``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Drift matrix.
    B : array_like, shape (n, m)
        Control input matrix.
    G : array_like, shape (n, r)
        Noise input matrix.
    Q : array_like, shape (r, r)
        Intensity of the Wiener process (symmetric positive semi-definite).
    C : array_like, shape (p, n)
        Measurement matrix.
    R : array_like, shape (p, p)
        Measurement noise covariance (symmetric positive definite).
    dt : float
        Time between measurements, ``dt > 0``.
    position : sequence of int, optional
        Indices of the state components that are workspace coordinates
        (default ``(0, 1)``). Obstacles and goals are stated in these coordinates.

    Raises
    ------
    DimensionError, NonFiniteError, CovarianceError
        For malformed matrices.
    ControllabilityError, ObservabilityError
        When ``(A, B)`` is not controllable or ``(A, C)`` is not observable.
    """

    def __init__(self, A, B, G, Q, C, R, dt, position=(0, 1)):
        self.A = as_matrix("A", A)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or n == 0:
            raise DimensionError(f"A must be a non-empty square matrix; got shape "
                                 f"{self.A.shape}.", "A")
        self.B = as_matrix("B", B, rows=n)
        self.G = as_matrix("G", G, rows=n)
        self.C = as_matrix("C", C, cols=n)
        for name, M, axis, what in (("B", self.B, 1, "control"), ("G", self.G, 1, "noise"),
                                    ("C", self.C, 0, "output")):
            if M.shape[axis] == 0:
                raise DimensionError(f"{name} must have at least one {what} "
                                     f"{'column' if axis else 'row'}; got shape {M.shape}.",
                                     name)
        self.Q = as_covariance("Q", Q, n=self.G.shape[1])
        self.R = as_covariance("R", R, n=self.C.shape[0], definite=True)
        self.dt = as_positive("dt", dt)
        self.position = _as_indices("position", position, n)
        self._check_structure()

    # ----------------------------------------------------------------- sizes
    @property
    def n_states(self):
        """Number of states ``n``."""
        return self.A.shape[0]

    @property
    def n_controls(self):
        """Number of controls ``m``."""
        return self.B.shape[1]

    @property
    def n_outputs(self):
        """Number of measured outputs ``p``."""
        return self.C.shape[0]

    @property
    def velocity(self):
        """The state indices that are not position components, in order."""
        return tuple(i for i in range(self.n_states) if i not in self.position)

    @property
    def process_noise(self):
        """The diffusion ``G Q G^T`` of the state, shape (n, n)."""
        return self.G @ self.Q @ self.G.T

    def discretize(self, dt=None):
        """Exact zero-order-hold discretisation.

        Parameters
        ----------
        dt : float, optional
            Time step; the measurement interval by default.

        Returns
        -------
        F, H, Qd : ndarray
            ``F = e^{A dt}``, ``H = int_0^dt e^{As} ds B`` and the Van Loan process noise.
        """
        dt = self.dt if dt is None else as_positive("dt", dt)
        return exact_flow(self.A, self.B, self.process_noise, dt)

    def __repr__(self):
        return (
            f"LinearSystem(n={self.n_states}, m={self.n_controls}, p={self.n_outputs}, "
            f"dt={self.dt}, position={self.position})"
        )

    def __eq__(self, other):
        if not isinstance(other, LinearSystem):
            return NotImplemented
        names = ("A", "B", "G", "Q", "C", "R")
        return (
            all(np.array_equal(getattr(self, k), getattr(other, k)) for k in names)
            and self.dt == other.dt
            and self.position == other.position
        )

    __hash__ = None

    def to_dict(self):
        """Plain-data form (lists and floats) for saving."""
        d = {k: getattr(self, k).tolist() for k in ("A", "B", "G", "Q", "C", "R")}
        d.update(dt=self.dt, position=list(self.position))
        return d

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        return cls(**data)

    # ------------------------------------------------------------ internals
    def _check_structure(self):
        n = self.n_states
        ctrb = control.ctrb(self.A, self.B)
        rank = np.linalg.matrix_rank(ctrb)
        if rank < n:
            raise ControllabilityError(
                "(A, B) must be controllable; "
                f"got a controllability matrix of rank {rank} < n = {n}.", "B")
        obsv = control.obsv(self.A, self.C)
        rank = np.linalg.matrix_rank(obsv)
        if rank < n:
            raise ObservabilityError(
                f"(A, C) must be observable; got an observability matrix of rank {rank} < n = {n}.",
                "C")


def _as_indices(name, value, n):
    try:
        idx = tuple(value)
    except TypeError:
        raise TypeError(f"{name} must be a sequence of state indices; got {value!r}.") from None
    if not idx or any(isinstance(i, bool) or not isinstance(i, numbers.Integral) for i in idx):
        raise TypeError(f"{name} must be a non-empty sequence of integers; got {value!r}.")
    idx = tuple(int(i) for i in idx)
    if any(i < 0 or i >= n for i in idx) or len(set(idx)) != len(idx):
        raise DimensionError(
            f"{name} must hold distinct state indices in [0, {n}); got {list(idx)}."
        )
    return idx


def _noise(name, value, dim):
    """A scalar intensity ``q`` means ``q * I``."""
    if np.isscalar(value):
        return as_positive(name, value) * np.eye(dim)
    return as_covariance(name, value, n=dim)


def single_integrator(dim=2, dt=0.5, process_noise=0.1, measurement_noise=0.1, C=None):
    """The single integrator ``dx = u dt + dw`` in ``dim`` dimensions.

    Parameters
    ----------
    dim : int
        Workspace dimension (states and controls).
    dt : float
        Measurement interval (the benchmark suite uses 0.5).
    process_noise : float or array_like
        Intensity ``Q`` of the Wiener process (scalar means ``q * I``); ``G = I``.
    measurement_noise : float or array_like
        Measurement covariance ``R`` (scalar means ``r * I``).
    C : array_like, optional
        Measurement matrix; full-state measurement ``I`` by default.

    Returns
    -------
    LinearSystem
    """
    return _integrator_chain(1, dim, dt, process_noise, measurement_noise, C)


def double_integrator(dim=2, dt=0.5, process_noise=0.1, measurement_noise=0.1, C=None):
    """The double integrator in ``dim`` dimensions: state (position, velocity).

    Noise enters through the acceleration: ``G = [0; I]``.

    Parameters
    ----------
    dim, dt, process_noise, measurement_noise, C : int, float, float or array_like, ...
        As for :func:`single_integrator`; the state has ``2 * dim`` components, ``Q`` is
        ``dim`` x ``dim`` and ``C`` is full-state measurement ``I`` by default.

    Returns
    -------
    LinearSystem
    """
    return _integrator_chain(2, dim, dt, process_noise, measurement_noise, C)


def _integrator_chain(order, dim, dt, process_noise, measurement_noise, C):
    """``order`` integrators in series per workspace axis; noise and control enter the last."""
    dim = as_positive("dim", dim, integer=True)
    n = order * dim
    A = np.zeros((n, n))
    A[: n - dim, dim:] = np.eye(n - dim)
    B = np.vstack([np.zeros((n - dim, dim)), np.eye(dim)])
    C = np.eye(n) if C is None else C
    p = np.shape(C)[0] if np.ndim(C) == 2 else n
    return LinearSystem(
        A=A,
        B=B,
        G=B.copy(),
        Q=_noise("process_noise", process_noise, dim),
        C=C,
        R=_noise("measurement_noise", measurement_noise, p),
        dt=dt,
        position=tuple(range(dim)),
    )


def _weights(system, Qx, Ru):
    n, m = system.n_states, system.n_controls
    Qx = np.eye(n) if Qx is None else as_covariance("Qx", Qx, n=n)
    Ru = np.eye(m) if Ru is None else as_covariance("Ru", Ru, n=m, definite=True)
    return Qx, Ru


def lqr_gain(system, Qx=None, Ru=None):
    """Continuous-time LQR gain ``K`` (shape (m, n)) for ``u = -K x``.

    Parameters
    ----------
    system : LinearSystem
        The system.
    Qx : array_like, optional
        State weight (n, n), positive semi-definite; identity by default.
    Ru : array_like, optional
        Control weight (m, m), positive definite; identity by default.

    Returns
    -------
    ndarray, shape (m, n)
    """
    _check_system(system)
    Qx, Ru = _weights(system, Qx, Ru)
    K, _, _ = control.lqr(system.A, system.B, Qx, Ru)
    return np.asarray(K, dtype=float)


def dlqr_gain(system, Qx=None, Ru=None):
    """Discrete-time LQR gain ``K_d`` for the exact discretisation over ``system.dt``.

    This is the gain of the discrete-time GBT baseline, whose feedback is computed at each
    measurement time and held until the next one.

    Parameters
    ----------
    system, Qx, Ru : LinearSystem, array_like, array_like
        The system and the weights, as for :func:`lqr_gain`.

    Returns
    -------
    ndarray, shape (m, n)
    """
    _check_system(system)
    Qx, Ru = _weights(system, Qx, Ru)
    F, H, _ = system.discretize()
    K, _, _ = control.dlqr(F, H, Qx, Ru)
    return np.asarray(K, dtype=float)


def _check_system(system):
    if not isinstance(system, LinearSystem):
        raise TypeError(f"system must be a LinearSystem; got {type(system).__name__}.")


def check_gain(system, K, name="K", discrete=False, stable=True):
    """Validate a feedback gain against ``system``; return it as an (m, n) array.

    With ``stable`` the gain must stabilise the closed loop: ``A − BK`` Hurwitz, or, for the
    discrete-time feedback held over ``dt`` (``discrete=True``), ``F − HK`` inside the unit
    circle.
    """
    K = as_matrix(name, K, rows=system.n_controls, cols=system.n_states)
    if not stable:
        return K
    if discrete:
        F, H, _ = system.discretize()
        ev = np.linalg.eigvals(F - H @ K)
        bad = ev[np.abs(ev) >= 1.0]
        what = "F − H·{0} (the feedback held over dt) has an eigenvalue of modulus {1:.4g}"
        worst = bad[np.argmax(np.abs(bad))] if bad.size else None
        if worst is not None:
            raise ArgumentError(f"{name} must stabilise the closed loop; "
                                + what.format(name, abs(worst)) + ".", name)
    else:
        ev = np.linalg.eigvals(system.A - system.B @ K)
        if np.any(ev.real >= 0.0):
            worst = ev[np.argmax(ev.real)]
            raise ArgumentError(f"{name} must stabilise the closed loop; A − B·{name} has an "
                                f"eigenvalue with real part {worst.real:.4g} >= 0.", name)
    return K
