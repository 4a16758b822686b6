"""Stochastic systems with sampled measurements, and their feedback gains.

A :class:`LinearSystem` is the SDE ``dx = (A x + B u) dt + G dw`` (``E[dw dw^T] = Q dt``)
with measurements ``z_k = C x(t_k) + v_k``, ``v_k ~ N(0, R)``, every ``dt``.
A :class:`NonlinearSystem` is ``dx = f(x, u) dt + G dw`` with ``f`` written in CasADi
operations and ``z_k = C x(t_k) + v_k`` (or ``h(x(t_k)) + v_k``); its belief model is
linearised along the nominal (:mod:`symgbt.models.nonlinear`). The built-in robots are in
:mod:`symgbt.robots`.
"""

from __future__ import annotations

import numbers

import casadi as ca
import numpy as np

from ._docs import shared
from ._linalg import care_gain, exact_flow, wrap_angle
from ._validation import as_array, as_covariance, as_matrix, as_positive
from .errors import (
    ArgumentError,
    ArgumentTypeError,
    ControllabilityError,
    DimensionError,
    ObservabilityError,
)

__all__ = [
    "LinearSystem",
    "NonlinearSystem",
    "system_from_dict",
    "check_system",
    "single_integrator",
    "double_integrator",
    "lqr_gain",
    "dlqr_gain",
]


def _control():
    """python-control, imported when a gain is first designed (it takes a second to import,
    which commands that design none need not pay)."""
    import control

    return control


class _Sampled:
    """What every system with sampled measurements has: positions, velocities, diffusion,
    the wrapping of angle differences."""

    @property
    def velocity(self):
        """The state indices that are not position components, in order."""
        return tuple(i for i in range(self.n_states) if i not in self.position)

    @property
    def process_noise(self):
        """The diffusion ``G Q G^T`` of the state, shape (n, n)."""
        return self.G @ self.Q @ self.G.T

    #: State indices that are angles (none for a linear system).
    angles = ()

    def wrap(self, d):
        """Differences of states with their angle components (:attr:`angles`) wrapped into
        ``[−π, π)``; ``d`` itself when there are none.

        Parameters
        ----------
        d : ndarray, shape (..., n)
            Differences of two states.

        Returns
        -------
        ndarray
        """
        if not self.angles:
            return d
        d = np.array(d, dtype=float)
        a = list(self.angles)
        d[..., a] = wrap_angle(d[..., a])
        return d


class LinearSystem(_Sampled):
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
        ctrb = _control().ctrb(self.A, self.B)
        rank = np.linalg.matrix_rank(ctrb)
        if rank < n:
            raise ControllabilityError(
                "(A, B) must be controllable; "
                f"got a controllability matrix of rank {rank} < n = {n}.", "B")
        obsv = _control().obsv(self.A, self.C)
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
    K, _, _ = _control().lqr(system.A, system.B, Qx, Ru)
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
    K, _, _ = _control().dlqr(F, H, Qx, Ru)
    return np.asarray(K, dtype=float)


def check_system(system, name="system"):
    """Raise unless ``system`` is a system (a :class:`LinearSystem` or a
    :class:`NonlinearSystem`).

    Parameters
    ----------
    system : object
        The value given.
    name : str
        The parameter, for the message.

    Returns
    -------
    LinearSystem or NonlinearSystem
    """
    if not isinstance(system, LinearSystem | NonlinearSystem):
        raise ArgumentTypeError(f"{name} must be a LinearSystem or NonlinearSystem; got "
                                f"{type(system).__name__}.", name)
    return system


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


# --------------------------------------------------------------------------- nonlinear
class NonlinearSystem(_Sampled):
    """A nonlinear SDE ``dx = f(x, u) dt + G dw`` with noisy measurements every ``dt``.

    ``f`` is a Python function written with CasADi operations (``casadi.sin``, ``*``,
    ``casadi.vertcat``, ...), or a :class:`casadi.Function` of ``(x, u)``. symgbt calls it
    once on symbols and keeps the expression as :attr:`f`; the Jacobians ``∂f/∂x``,
    ``∂f/∂u`` along a nominal are taken from it by algorithmic differentiation. The
    measurement is ``z = C x + v`` or, with ``h``, ``z = h(x) + v`` (then ``C(x) = ∂h/∂x``
    at the nominal). The belief model of such a system is linearised along the nominal
    (:class:`symgbt.models.ContinuousNonlinear`); its feedback gain is the LQR gain of the
    linearisation at the start of every interval, with the weights ``Qx``, ``Ru``.

    Parameters
    ----------
    f : callable or casadi.Function
        The drift ``f(x, u)`` returning ``ẋ``, shape (n,).
    n_states, n_controls : int
        ``n`` and ``m``.
    G : array_like, shape (n, r)
        Noise input matrix.
    Q : array_like, shape (r, r)
        Intensity of the Wiener process.
    C : array_like, shape (p, n), optional
        Measurement matrix; None when ``h`` is given.
    R : array_like, shape (p, p)
        Measurement noise covariance.
    dt : float
        Time between measurements.
    position : sequence of int
        Indices of the workspace coordinates.
    angles : sequence of int
        Indices of the states that are angles (headings): differences of them are wrapped
        into ``[−π, π)`` (estimate minus nominal, Monte-Carlo errors, innovations).
    h : callable or casadi.Function, optional
        A nonlinear measurement ``h(x)``, shape (p,), instead of ``C``.
    u_ref : array_like, shape (m,), optional
        The control at which the linearisation is checked and :attr:`reference_gain`
        designed (zeros by default; a unicycle needs a forward speed there).
    Qx, Ru : array_like, optional
        LQR weights of the per-interval gains (identities by default).
    name : str, optional
        A label (the built-in robots set it).

    Raises
    ------
    ArgumentError
        When ``f`` (or ``h``) cannot be evaluated on CasADi symbols (numpy inside, say),
        returns the wrong shape, or is not finite or not differentiable at ``(0, u_ref)``.
    DimensionError, NonFiniteError, CovarianceError
        For malformed matrices.

    Attributes
    ----------
    f : casadi.Function
        ``f(x, u) -> ẋ``.
    linearization : casadi.Function
        ``(x, u) -> (f, ∂f/∂x, ∂f/∂u)``.
    measurement : casadi.Function
        ``x -> (h(x), ∂h/∂x)`` (``C x`` and ``C`` without ``h``).
    """

    def __init__(self, f, n_states, n_controls, G, Q, C=None, R=None, dt=0.5,
                 position=(0, 1), angles=(), h=None, u_ref=None, Qx=None, Ru=None, name=None):
        n = as_positive("n_states", n_states, integer=True)
        m = as_positive("n_controls", n_controls, integer=True)
        self._n, self._m = n, m
        self.G = as_matrix("G", G, rows=n)
        self.Q = as_covariance("Q", Q, n=self.G.shape[1])
        self.dt = as_positive("dt", dt)
        self.position = _as_indices("position", position, n)
        self.angles = () if len(tuple(angles)) == 0 else _as_indices("angles", angles, n)
        self.u_ref = np.zeros(m) if u_ref is None else as_array("u_ref", u_ref, shape=(m,))
        self.name = name
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        xdot = _symbolic("f", f, (x, u), n, "f(x, u)")
        self.f = ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])
        self.linearization = ca.Function(
            "linearization", [x, u], [ca.densify(xdot), ca.densify(ca.jacobian(xdot, x)),
                                      ca.densify(ca.jacobian(xdot, u))],
            ["x", "u"], ["f", "A", "B"])
        if (h is None) == (C is None):
            raise ArgumentError("C or h must be given (one of them): the measurement "
                                "z = C x + v or z = h(x) + v; got "
                                f"{'both' if h is not None else 'neither'}.", "C")
        if h is None:
            self.C = as_matrix("C", C, cols=n)
            if self.C.shape[0] == 0:
                raise DimensionError(f"C must have at least one output row; got shape "
                                     f"{self.C.shape}.", "C")
            z = ca.mtimes(ca.DM(self.C), x)
            p = self.C.shape[0]
        else:
            self.C = None
            hx = _symbolic("h", h, (x,), None, "h(x)")
            z, p = hx, hx.shape[0]
        self.measurement = ca.Function("measurement", [x], [z, ca.jacobian(z, x)], ["x"],
                                       ["z", "C"])
        self.R = as_covariance("R", R, n=p, definite=True)
        self.Qx, self.Ru = _weights(self, Qx, Ru)
        self._p = p
        self._signature = str(xdot) + "|" + str(z)
        # the output components that are angles (an output equal to one angle state)
        Cm = np.array(self.measurement(np.zeros(n))[1])
        self.output_angles = tuple(
            i for i in range(p) if np.count_nonzero(Cm[i]) == 1
            and int(np.flatnonzero(Cm[i])[0]) in self.angles and Cm[i].max() == 1.0)
        self.linearize(np.zeros(n), self.u_ref, "f")

    # ----------------------------------------------------------------- sizes
    n_states = property(lambda self: self._n, doc="Number of states ``n``.")
    n_controls = property(lambda self: self._m, doc="Number of controls ``m``.")
    n_outputs = property(lambda self: self._p, doc="Number of measured outputs ``p``.")
    signature = property(lambda self: self._signature,
                         doc="The structure of ``f`` and of the measurement as text (kernels "
                             "are cached by it).")

    # ----------------------------------------------------------------- maths
    @shared
    def output_jacobian(self, x):
        """``∂h/∂x`` at ``x``, an ndarray (p, n): ``C`` itself for a linear measurement
        (shared: do not modify it), else the measurement's Jacobian there.

        {at_state}
        """
        if self.C is not None:
            return self.C
        return np.array(self.measurement(x)[1], dtype=float)

    def linearize(self, x, u, name="x"):
        """``(A, B) = (∂f/∂x, ∂f/∂u)`` at ``(x, u)``.

        Parameters
        ----------
        x : array_like, shape (n,)
            State.
        u : array_like, shape (m,)
            Control.
        name : str
            The argument named in the error.

        Returns
        -------
        A, B : ndarray

        Raises
        ------
        ArgumentError
            When ``f`` or its Jacobians are not finite there (not differentiable).
        """
        fx, A, B = (np.array(v, dtype=float) for v in self.linearization(x, u))
        if not (np.all(np.isfinite(fx)) and np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            what = "finite" if not np.all(np.isfinite(fx)) else "differentiable"
            raise ArgumentError(f"f must be {what} at x = {np.round(x, 6).tolist()}, u = "
                                f"{np.round(u, 6).tolist()}; got a non-finite "
                                f"{'value' if what == 'finite' else 'Jacobian'} there.", name)
        return A, B

    def gain_at(self, x, u, Ru=None):
        """The LQR gain of the linearisation at ``(x, u)`` (weights ``Qx``, ``Ru``), or None
        where it is not stabilisable.

        Parameters
        ----------
        x : array_like, shape (n,)
            State.
        u : array_like, shape (m,)
            Control.
        Ru : ndarray, shape (m, m), optional
            The control weight; the system's by default (a choice of gains scales it).

        Returns
        -------
        ndarray, shape (m, n), or None
        """
        A, B = self.linearize(x, u)
        return care_gain(A, B, self.Qx, self.Ru if Ru is None else Ru)

    def check_linearization(self, x, name="start"):
        """Raise unless the linearisation at ``(x, u_ref)`` is stabilisable and detectable.

        Parameters
        ----------
        x : array_like, shape (n,)
            The state (a start mean).
        name : str
            The argument named in the errors.

        Returns
        -------
        ndarray, shape (m, n)
            The LQR gain there (python-control's ``lqr``).

        Raises
        ------
        ControllabilityError, ObservabilityError
        """
        A, B = self.linearize(x, self.u_ref, "f")
        C = np.array(self.measurement(x)[1], dtype=float)
        at = f"at x = {np.round(x, 4).tolist()}, u_ref = {np.round(self.u_ref, 4).tolist()}"
        if not _stabilisable(A, B):
            raise ControllabilityError(
                f"{name} must be where the linearisation of f is stabilisable; (∂f/∂x, ∂f/∂u) "
                f"{at} has an uncontrollable mode that is not stable. Give u_ref, a control "
                "where the robot can steer (a forward speed for a wheeled robot).", name)
        if not _stabilisable(A.T, C.T):
            raise ObservabilityError(
                f"{name} must be where the linearisation is detectable; (∂f/∂x, C) {at} has an "
                "unobservable mode that is not stable: measure more of the state.", name)
        K, _, _ = _control().lqr(A, B, self.Qx, self.Ru)
        return np.asarray(K, dtype=float)

    # ----------------------------------------------------------------- data
    def __repr__(self):
        label = f"{self.name!r}, " if self.name else ""
        return (f"NonlinearSystem({label}n={self.n_states}, m={self.n_controls}, "
                f"p={self.n_outputs}, dt={self.dt}, position={self.position}, "
                f"angles={self.angles})")

    def __eq__(self, other):
        if not isinstance(other, NonlinearSystem):
            return NotImplemented
        return (self.signature == other.signature and self.dt == other.dt
                and self.position == other.position and self.angles == other.angles
                and all(np.array_equal(getattr(self, k), getattr(other, k))
                        for k in ("G", "Q", "R", "Qx", "Ru", "u_ref")))

    __hash__ = None

    def to_dict(self):
        """Plain-data form for saving: the matrices and ``f`` (and ``h``) serialised by
        CasADi."""
        d = {k: getattr(self, k).tolist() for k in ("G", "Q", "R", "Qx", "Ru", "u_ref")}
        d.update(kind="nonlinear", n_states=self.n_states, n_controls=self.n_controls,
                 dt=self.dt, position=list(self.position), angles=list(self.angles),
                 f=self.f.serialize(), name=self.name)
        if self.C is not None:
            d["C"] = self.C.tolist()
        else:
            x = ca.SX.sym("x", self.n_states)
            d["h"] = ca.Function("h", [x], [self.measurement(x)[0]]).serialize()
        return d

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`."""
        d = {k: v for k, v in data.items() if k != "kind"}
        d["f"] = ca.Function.deserialize(d["f"])
        if "h" in d:
            d["h"] = ca.Function.deserialize(d["h"])
        return cls(**d)


def _symbolic(name, fn, args, rows, call):
    """``fn(*args)`` as one SX column, with the errors the issue of a bad function needs."""
    try:
        out = fn(*args)
    except Exception as exc:  # noqa: BLE001 - any failure of user code on symbols
        raise ArgumentError(f"{name} must be written with CasADi operations (casadi.sin, "
                            f"casadi.vertcat, ...) so that symgbt can differentiate it; "
                            f"calling {call} on CasADi symbols raised {type(exc).__name__}: "
                            f"{exc}", name) from None
    if isinstance(out, list | tuple) or (isinstance(out, np.ndarray) and out.dtype == object):
        try:
            out = ca.vertcat(*[o for o in np.asarray(out, dtype=object).ravel()])
        except Exception as exc:  # noqa: BLE001
            raise ArgumentError(f"{name} must return a CasADi vector; got a sequence that "
                                f"does not stack ({exc}).", name) from None
    if isinstance(out, ca.MX):
        raise ArgumentError(f"{name} must be written with SX-compatible CasADi operations; "
                            "got an MX expression.", name)
    if not isinstance(out, ca.SX):
        try:
            out = ca.SX(ca.DM(np.asarray(out, dtype=float)))
        except Exception:  # noqa: BLE001
            raise ArgumentError(f"{name} must return a CasADi expression of its arguments; "
                                f"got {type(out).__name__}.", name) from None
    if out.is_constant() and not np.all(np.isfinite(np.array(ca.DM(out)))):
        raise ArgumentError(f"{name} must be written with CasADi operations (casadi.sin, "
                            f"casadi.vertcat, ...); {call} on CasADi symbols gave the constant "
                            f"{np.array(ca.DM(out)).ravel().tolist()}: a numpy or math function "
                            "inside turns symbols into numbers.", name)
    if out.shape[1] != 1 and out.shape[0] == 1:
        out = out.T
    if out.shape[1] != 1 or (rows is not None and out.shape[0] != rows):
        want = f"({rows},)" if rows is not None else "(p,)"
        raise DimensionError(f"{name} must return a vector of shape {want}; {call} returned "
                             f"shape {out.shape}.", name)
    return out


def _stabilisable(A, B):
    """PBH test: every eigenvalue with real part >= 0 is controllable."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-9:
            continue
        M = np.hstack([lam * np.eye(n) - A, B])
        if np.linalg.matrix_rank(M, tol=1e-9) < n:
            return False
    return True



def system_from_dict(data):
    """A system from :meth:`LinearSystem.to_dict` or :meth:`NonlinearSystem.to_dict`.

    Parameters
    ----------
    data : dict
        The saved system.

    Returns
    -------
    LinearSystem or NonlinearSystem
    """
    if data.get("kind") == "nonlinear":
        return NonlinearSystem.from_dict(data)
    return LinearSystem.from_dict(data)
