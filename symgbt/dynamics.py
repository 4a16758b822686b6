"""Hybrid belief dynamics: the ODEs of Theorem 1 between measurements, Kalman jumps at them.

Between measurements (``τ ∈ [0, Δt]`` after ``t_k``) the expected belief flows by

    x̄' = A x̄ + B ǔ,   Σ' = A Σ + Σ Aᵀ + G Q Gᵀ,   Λ' = A_cl Λ + Λ A_clᵀ,  A_cl = A − B K,

whose exact solution for LTI systems is tabulated on the sub-step grid (:class:`FlowTables`).
At a measurement ``S = C Σ⁻ Cᵀ + R``, ``L = Σ⁻ Cᵀ S⁻¹``, ``Σ⁺ = (I − LC) Σ⁻ (I − LC)ᵀ + L R Lᵀ``
and ``Λ⁺ = Λ⁻ + L S Lᵀ``, so ``Γ = Σ + Λ`` is continuous across the jump. Where a sensing
schedule (:mod:`symgbt.sensing`) has no measurement, there is no jump.

The right-hand side and the jump are also built symbolically in CasADi
(:func:`belief_rhs`, :func:`kalman_jump`): those expressions are what the barrier
derivatives differentiate along and what the compiled interval kernel is made of.

:class:`DiscreteBeliefDynamics` is the discrete-time baseline (the paper's eqs.
discreteKF1–4), which knows the belief at measurement times only.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ._linalg import exact_flow, symmetrize
from ._validation import as_array, as_positive
from .belief import BeliefTrajectory, GaussianBelief
from .errors import ArgumentError, DimensionError
from .systems import LinearSystem, NonlinearSystem, check_gain, dlqr_gain, lqr_gain

__all__ = [
    "BeliefDynamics",
    "DiscreteBeliefDynamics",
    "FlowTables",
    "NonlinearBeliefDynamics",
    "DiscreteNonlinearDynamics",
    "discrete_step",
    "linearised_step",
    "belief_rhs",
    "kalman_jump",
    "kalman_update",
    "SYSTEM_NOISE",
]

#: The default measurement covariance of an update: the system's own ``R``.
SYSTEM_NOISE = "system"


# --------------------------------------------------------------------------- symbolic
def belief_rhs(A, B, D, K, x, Sigma, Lambda, u):
    """Symbolic right-hand side of Theorem 1.

    Works on CasADi SX/MX symbols and on numeric matrices alike.

    Parameters
    ----------
    A, B : casadi matrix
        Drift and input matrices.
    D : casadi matrix
        The diffusion ``G Q Gᵀ``.
    K : casadi matrix
        The feedback gain.
    x : casadi vector
        The mean.
    Sigma, Lambda : casadi matrix
        The covariances.
    u : casadi vector
        The nominal control.

    Returns
    -------
    xdot, Sigmadot, Lambdadot
    """
    Acl = A - ca.mtimes(B, K)
    xdot = ca.mtimes(A, x) + ca.mtimes(B, u)
    Sdot = ca.mtimes(A, Sigma) + ca.mtimes(Sigma, A.T) + D
    Ldot = ca.mtimes(Acl, Lambda) + ca.mtimes(Lambda, Acl.T)
    return xdot, Sdot, Ldot


def kalman_jump(C, R, Sigma, Lambda):
    """Symbolic Kalman update of the expected belief (Joseph form).

    Parameters
    ----------
    C : casadi matrix
        Measurement matrix.
    R : casadi matrix
        Measurement covariance.
    Sigma, Lambda : casadi matrix
        Covariances just before the measurement.

    Returns
    -------
    Sigma_plus, Lambda_plus
    """
    n = Sigma.shape[0]
    S = ca.mtimes(ca.mtimes(C, Sigma), C.T) + R
    # L = Σ Cᵀ S⁻¹, computed as a solve with the symmetric S.
    L = ca.solve(S, ca.mtimes(C, Sigma)).T
    IL = ca.DM.eye(n) - ca.mtimes(L, C)
    Sp = ca.mtimes(ca.mtimes(IL, Sigma), IL.T) + ca.mtimes(ca.mtimes(L, R), L.T)
    Lp = Lambda + ca.mtimes(ca.mtimes(L, S), L.T)
    return Sp, Lp


def kalman_update(C, R, Sigma, Lambda):
    """Kalman update of the expected belief in numpy (Joseph form; batched over leading axes).

    The numeric twin of :func:`kalman_jump`: ``S = CΣ⁻Cᵀ + R``, ``L = Σ⁻CᵀS⁻¹``,
    ``Σ⁺ = (I − LC)Σ⁻(I − LC)ᵀ + LRLᵀ``, ``Λ⁺ = Λ⁻ + LSLᵀ``, both symmetrised.

    Parameters
    ----------
    C : ndarray, shape (p, n)
        Measurement matrix.
    R : ndarray, shape (p, p), or None
        Measurement covariance; None for no measurement (no jump: the covariances are
        returned, symmetrised).
    Sigma, Lambda : ndarray, shape (..., n, n)
        Covariances just before the measurement.

    Returns
    -------
    Sigma_plus, Lambda_plus : ndarray
    """
    if R is None:
        return symmetrize(Sigma), symmetrize(Lambda)
    S = C @ Sigma @ C.T + R
    L = np.swapaxes(np.linalg.solve(S, C @ Sigma), -1, -2)
    IL = np.eye(Sigma.shape[-1]) - L @ C
    Sp = IL @ Sigma @ np.swapaxes(IL, -1, -2) + L @ R @ np.swapaxes(L, -1, -2)
    Lp = Lambda + L @ S @ np.swapaxes(L, -1, -2)
    return symmetrize(Sp), symmetrize(Lp)


# --------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class FlowTables:
    """The exact flow over the sub-step grid ``τ_j = j Δt / m``, ``j = 0..m``.

    Attributes
    ----------
    taus : ndarray, shape (m + 1,)
    Phi : ndarray, shape (m + 1, n, n)
        ``e^{A τ_j}``.
    Psi : ndarray, shape (m + 1, n, m_u)
        ``∫_0^{τ_j} e^{As} ds B``.
    W : ndarray, shape (m + 1, n, n)
        ``∫_0^{τ_j} e^{As} G Q Gᵀ e^{Aᵀs} ds``.
    Phi_cl : ndarray, shape (m + 1, n, n)
        ``e^{(A − BK) τ_j}``.
    """

    taus: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray
    W: np.ndarray
    Phi_cl: np.ndarray

    @property
    def substeps(self):
        """Number of sub-steps ``m``."""
        return self.taus.shape[0] - 1

    def flow(self, mean, Sigma, Lambda, u=None):
        """The exact flow from one belief to every grid point (no jump, not symmetrised).

        The one numpy implementation of the interval flow: the belief model, the numpy
        kernel reference and the steady-state iteration all call it.

        Parameters
        ----------
        mean : ndarray, shape (n,) or None
            Mean at the interval's start (None: covariances only).
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start.
        u : ndarray, shape (m_u,), optional
            Nominal control (needed with ``mean``).

        Returns
        -------
        means : ndarray, shape (N, n) or None
        Sigma, Lambda : ndarray, shape (N, n, n)
        """
        X = None if mean is None else self.Phi @ mean + self.Psi @ u
        S = self.Phi @ Sigma @ np.swapaxes(self.Phi, 1, 2) + self.W
        L = self.Phi_cl @ Lambda @ np.swapaxes(self.Phi_cl, 1, 2)
        return X, S, L


def _tables(A, B, D, Acl, dt, substeps):
    taus = np.linspace(0.0, dt, substeps + 1)
    n, mu = B.shape
    Phi = np.empty((substeps + 1, n, n))
    Psi = np.empty((substeps + 1, n, mu))
    W = np.empty((substeps + 1, n, n))
    Pcl = np.empty((substeps + 1, n, n))
    zero_b = np.zeros((n, 0))
    for j, tau in enumerate(taus):
        Phi[j], Psi[j], W[j] = exact_flow(A, B, D, tau)
        Pcl[j] = exact_flow(Acl, zero_b, np.zeros((n, n)), tau)[0]
    return FlowTables(taus, Phi, Psi, W, Pcl)


# --------------------------------------------------------------------------- controls
def _controls(u, steps, m):
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        if steps is None:
            raise TypeError("steps must be given when u is a single control of shape (m,).")
        steps = as_positive("steps", steps, integer=True)
        u = np.broadcast_to(as_array("u", u, shape=(m,)), (steps, m)).copy()
    elif u.ndim == 2:
        u = as_array("u", u, shape=(None, m))
        if u.shape[0] == 0:
            raise DimensionError("u must hold at least one control; got shape (0, m).")
        if steps is not None and steps != u.shape[0]:
            raise DimensionError(
                f"steps must equal the number of controls u.shape[0] = {u.shape[0]}; got {steps}."
            )
    else:
        raise DimensionError(f"u must have shape ({m},) or (k, {m}); got shape {u.shape}.")
    return u


def _noises(schedule, k):
    """The measurement covariance of each of ``k`` intervals' ends from a schedule."""
    if schedule is None:
        return [SYSTEM_NOISE] * k
    if len(schedule) != k:
        raise DimensionError(f"schedule must hold one measurement per interval ({k}); got "
                             f"{len(schedule)}.", "schedule")
    return list(schedule.noises)


def _check_belief(belief, n):
    if not isinstance(belief, GaussianBelief):
        raise TypeError(f"b0 must be a GaussianBelief; got {type(belief).__name__}.")
    if belief.n != n:
        raise DimensionError(f"b0 must have dimension {n}; got {belief.n}.")


# --------------------------------------------------------------------------- CT model
class BeliefDynamics:
    """The continuous-time hybrid belief model of a system under LQR feedback.

    Parameters
    ----------
    system : LinearSystem
        The system.
    K : array_like, shape (m, n), optional
        Feedback gain of ``u = ǔ − K (x̂ − x̌)``; the continuous LQR gain with identity
        weights by default.
    """

    def __init__(self, system, K=None):
        if not isinstance(system, LinearSystem):
            raise TypeError(f"system must be a LinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = lqr_gain(system) if K is None else check_gain(system, K, stable=False)
        self.A_cl = system.A - system.B @ self.K
        self._tables = {}
        self._symbolic = None

    # ---------------------------------------------------------- symbolic parts
    def _build_symbolic(self):
        s = self.system
        n, m = s.n_states, s.n_controls
        x = ca.SX.sym("x", n)
        S = ca.SX.sym("Sigma", n, n)
        L = ca.SX.sym("Lambda", n, n)
        u = ca.SX.sym("u", m)
        xd, Sd, Ld = belief_rhs(
            ca.DM(s.A), ca.DM(s.B), ca.DM(s.process_noise), ca.DM(self.K), x, S, L, u
        )
        rhs = ca.Function(
            "belief_rhs", [x, S, L, u], [xd, Sd, Ld],
            ["x", "Sigma", "Lambda", "u"], ["xdot", "Sigmadot", "Lambdadot"],
        )
        Sp, Lp = kalman_jump(ca.DM(s.C), ca.DM(s.R), S, L)
        jump = ca.Function(
            "kalman_jump", [S, L], [Sp, Lp], ["Sigma", "Lambda"], ["Sigma_plus", "Lambda_plus"]
        )
        self._symbolic = (rhs, jump)

    @property
    def rhs_function(self):
        """CasADi Function ``(x, Sigma, Lambda, u) -> (xdot, Sigmadot, Lambdadot)``."""
        if self._symbolic is None:
            self._build_symbolic()
        return self._symbolic[0]

    @property
    def jump_function(self):
        """CasADi Function ``(Sigma, Lambda) -> (Sigma_plus, Lambda_plus)`` (Kalman update)."""
        if self._symbolic is None:
            self._build_symbolic()
        return self._symbolic[1]

    # ---------------------------------------------------------- numeric parts
    def derivative(self, belief, u):
        """Time derivative ``ḃ = (x̄', Σ', Λ')`` of a belief under nominal control ``u``.

        Parameters
        ----------
        belief : GaussianBelief
            The belief.
        u : array_like, shape (m,)
            The nominal control.

        Returns
        -------
        tuple of ndarray
        """
        s = self.system
        u = as_array("u", u, shape=(s.n_controls,))
        xd = s.A @ belief.mean + s.B @ u
        Sd = s.A @ belief.Sigma + belief.Sigma @ s.A.T + s.process_noise
        Ld = self.A_cl @ belief.Lambda + belief.Lambda @ self.A_cl.T
        return xd, Sd, Ld

    def update(self, Sigma, Lambda, R=SYSTEM_NOISE):
        """Kalman jump of the expected belief (numpy; batched over leading axes).

        Parameters
        ----------
        Sigma, Lambda : ndarray, shape (..., n, n)
            Covariances just before the measurement.
        R : ndarray or None, optional
            The measurement covariance (None: no measurement); the system's by default.

        Returns
        -------
        Sigma_plus, Lambda_plus : ndarray
        """
        return kalman_update(self.system.C, self.system.R if R is SYSTEM_NOISE else R,
                             Sigma, Lambda)

    def flow(self, belief, u, tau):
        """Exact flow of ``belief`` under nominal control ``u`` for a time ``tau`` (no jump).

        Parameters
        ----------
        belief : GaussianBelief
            The belief at the start.
        u : array_like, shape (m,)
            The nominal control.
        tau : float
            Elapsed time, ``0 <= tau``.

        Returns
        -------
        GaussianBelief
        """
        s = self.system
        u = as_array("u", u, shape=(s.n_controls,))
        Phi, Psi, W = exact_flow(s.A, s.B, s.process_noise, tau)
        Pcl = exact_flow(self.A_cl, np.zeros((s.n_states, 0)), np.zeros_like(s.A), tau)[0]
        return GaussianBelief(
            Phi @ belief.mean + Psi @ u,
            symmetrize(Phi @ belief.Sigma @ Phi.T + W),
            symmetrize(Pcl @ belief.Lambda @ Pcl.T),
        )

    def flow_tables(self, substeps=10):
        """The exact flow tables on the grid of ``substeps`` sub-steps per interval.

        Parameters
        ----------
        substeps : int
            Number of grid sub-steps ``m`` per measurement interval.

        Returns
        -------
        FlowTables
        """
        substeps = as_positive("substeps", substeps, integer=True)
        tab = self._tables.get(substeps)
        if tab is None:
            s = self.system
            tab = _tables(s.A, s.B, s.process_noise, self.A_cl, s.dt, substeps)
            self._tables[substeps] = tab
        return tab

    def interval(self, belief, u, substeps=10, R=SYSTEM_NOISE):
        """One measurement interval on the grid.

        Returns the grid beliefs from the start (after the previous update) to the end
        (before the next update) and the belief after the update at the end.

        Parameters
        ----------
        belief : GaussianBelief
            Belief at the start of the interval.
        u : array_like, shape (m,)
            Nominal control of the interval.
        substeps : int
            Grid sub-steps ``m``.
        R : ndarray or None, optional
            Measurement covariance at the end (None: no measurement); the system's by default.

        Returns
        -------
        means, Sigma, Lambda : ndarray, shapes (m + 1, n) and (m + 1, n, n)
        posterior : GaussianBelief
        """
        tab = self.flow_tables(substeps)
        u = as_array("u", u, shape=(self.system.n_controls,))
        X, S, L = tab.flow(belief.mean, belief.Sigma, belief.Lambda, u)
        S, L = symmetrize(S), symmetrize(L)
        Sp, Lp = self.update(S[-1], L[-1], R)
        return X, S, L, GaussianBelief(X[-1], Sp, Lp)

    def propagate(self, b0, u, steps=None, substeps=10, t0=0.0, schedule=None):
        """Propagate the expected belief over whole measurement intervals.

        Parameters
        ----------
        b0 : GaussianBelief
            Belief at ``t0`` (not updated at ``t0``).
        u : array_like, shape (m,) or (k, m)
            One nominal control held for all ``steps`` intervals, or one per interval.
        steps : int, optional
            Number of intervals ``k``; required when ``u`` is a single control.
        substeps : int
            Grid sub-steps ``m`` per interval.
        t0 : float
            Start time.
        schedule : Schedule, optional
            The measurement covariance at each of ``t_1 .. t_k`` (None entries: no
            measurement); the system's ``R`` at every one by default.

        Returns
        -------
        BeliefTrajectory
            ``k * m + 1`` grid points; at each measurement time the belief after the update.
        """
        s = self.system
        _check_belief(b0, s.n_states)
        U = _controls(u, steps, s.n_controls)
        k = U.shape[0]
        m = as_positive("substeps", substeps, integer=True)
        n = s.n_states
        N = k * m + 1
        times = t0 + np.arange(N) * (s.dt / m)
        means = np.empty((N, n))
        Sig = np.empty((N, n, n))
        Lam = np.empty((N, n, n))
        b = b0
        noises = _noises(schedule, k)
        for i in range(k):
            X, S, L, b = self.interval(b, U[i], m, noises[i])
            sl = slice(i * m, (i + 1) * m)
            means[sl], Sig[sl], Lam[sl] = X[:-1], S[:-1], L[:-1]
        means[-1], Sig[-1], Lam[-1] = b.mean, b.Sigma, b.Lambda
        # Grid times: multiples of dt/m exactly at measurement times.
        times[::m] = t0 + np.arange(k + 1) * s.dt
        return BeliefTrajectory(times, means, Sig, Lam, controls=U, dynamics=self, t0=t0)

    def __getstate__(self):
        # Symbolic objects are rebuilt on demand, never pickled.
        state = self.__dict__.copy()
        state["_symbolic"] = None
        return state

    def __repr__(self):
        return f"BeliefDynamics({self.system!r})"


# --------------------------------------------------------------------------- DT model
class DiscreteBeliefDynamics:
    """The discrete-time GBT belief model (the paper's eqs. discreteKF1–4).

    ``F = e^{AΔt}``, ``H = ∫_0^Δt e^{As} ds B``, ``Q_d`` by Van Loan, and the feedback
    ``u_k = ǔ_k − K_d (x̂_k − x̌_k)`` computed at each measurement and held.

    Parameters
    ----------
    system : LinearSystem
        The system.
    K : array_like, shape (m, n), optional
        Discrete feedback gain; the discrete LQR gain with identity weights by default.
    """

    def __init__(self, system, K=None):
        if not isinstance(system, LinearSystem):
            raise TypeError(f"system must be a LinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = dlqr_gain(system) if K is None else check_gain(system, K, stable=False)
        self.F, self.H, self.Qd = system.discretize()
        self.F_cl = self.F - self.H @ self.K

    def grid_tables(self):
        """The DT model as a two-point grid ``(t_k, t_{k+1})`` in :class:`FlowTables` form.

        ``Phi = (I, F)``, ``Psi = (0, H)``, ``W = (0, Q_d)``, ``Phi_cl = (I, F − H K_d)``: the
        second point is the prior at the next measurement, and the Kalman jump applied to it
        gives discreteKF3–4. The interval kernel evaluates the DT model on this grid.

        Returns
        -------
        FlowTables
        """
        n, mu = self.H.shape
        eye, zero = np.eye(n), np.zeros((n, n))
        return FlowTables(
            np.array([0.0, self.system.dt]),
            np.stack([eye, self.F]),
            np.stack([np.zeros((n, mu)), self.H]),
            np.stack([zero, self.Qd]),
            np.stack([eye, self.F_cl]),
        )

    def step(self, belief, u, R=SYSTEM_NOISE):
        """One interval: returns ``(Sigma_prior, posterior belief)``.

        Parameters
        ----------
        belief : GaussianBelief
            Belief at ``t_k`` (after the update there).
        u : array_like, shape (m,)
            Nominal control of the interval.
        R : ndarray or None, optional
            Measurement covariance at ``t_{k+1}`` (None: no measurement); the system's by
            default.

        Returns
        -------
        Sigma_prior : ndarray, shape (n, n)
        posterior : GaussianBelief
        """
        x = self.F @ belief.mean + self.H @ np.asarray(u, dtype=float)
        Sm = self.F @ belief.Sigma @ self.F.T + self.Qd                    # discreteKF1
        Lm = self.F_cl @ belief.Lambda @ self.F_cl.T
        # discreteKF2-4: the Kalman gain, the posterior Σ, and Λ⁺ = Λ⁻ + L S Lᵀ
        Sp, Lp = kalman_update(self.system.C, self.system.R if R is SYSTEM_NOISE else R,
                               Sm, Lm)
        return symmetrize(Sm), GaussianBelief(x, Sp, Lp)

    def propagate(self, b0, u, steps=None, t0=0.0, schedule=None):
        """Propagate at measurement times only.

        Parameters
        ----------
        b0 : GaussianBelief
            Belief at ``t0``.
        u : array_like, shape (m,) or (k, m)
            One nominal control for all ``steps`` intervals, or one per interval.
        steps : int, optional
            Number of intervals; required when ``u`` is a single control.
        t0 : float
            Start time.
        schedule : Schedule, optional
            The measurement covariance at each of ``t_1 .. t_k`` (None entries: no
            measurement); the system's ``R`` at every one by default.

        Returns
        -------
        BeliefTrajectory
            ``k + 1`` points at the measurement times (after each update).
        """
        s = self.system
        _check_belief(b0, s.n_states)
        U = _controls(u, steps, s.n_controls)
        k = U.shape[0]
        bs = [b0]
        noises = _noises(schedule, k)
        for i in range(k):
            bs.append(self.step(bs[-1], U[i], noises[i])[1])
        times = t0 + np.arange(k + 1) * s.dt
        return BeliefTrajectory(
            times,
            np.array([b.mean for b in bs]),
            np.array([b.Sigma for b in bs]),
            np.array([b.Lambda for b in bs]),
            controls=U,
            dynamics=self,
            t0=t0,
        )

    def flow(self, belief, u, tau):
        """Not defined: the DT model knows beliefs at measurement times only.

        Parameters
        ----------
        belief : GaussianBelief
            Belief at a measurement time.
        u : array_like, shape (m,)
            Nominal control.
        tau : float
            Elapsed time.

        Raises
        ------
        ValueError
            Always.
        """
        raise ValueError(
            "the discrete-time model defines beliefs at measurement times only; "
            f"got a time {tau:g} after a grid point."
        )

    def __repr__(self):
        return f"DiscreteBeliefDynamics({self.system!r})"


# --------------------------------------------------------------------------- linearised
def linearised_step(system, internal_steps):
    """One grid step of the belief linearised along the nominal of a nonlinear system, as a
    CasADi SX function ``(y, u, K, D, h) -> y⁺``.

    ``y = (x̄, vec Σ, vec Λ)``; ``ẋ̄ = f(x̄, ǔ)``, ``Σ̇ = AΣ + ΣAᵀ + D``,
    ``Λ̇ = (A − BK)Λ + Λ(A − BK)ᵀ`` with ``A, B`` the Jacobians of ``f`` at ``(x̄, ǔ)``
    (:func:`symgbt.dynamics.belief_rhs`), integrated by ``internal_steps`` classical
    Runge–Kutta (RK4) steps of ``h / internal_steps``. The compiled kernel and the
    model's trajectory both use it.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    internal_steps : int
        RK4 steps per grid step.

    Returns
    -------
    step : casadi.Function
    rhs : casadi.Function
        ``(y, u, K, D) -> ẏ``.
    """
    n, m = system.n_states, system.n_controls
    y, u = ca.SX.sym("y", n * (2 * n + 1)), ca.SX.sym("u", m)
    K, D, h = ca.SX.sym("K", m, n), ca.SX.sym("D", n, n), ca.SX.sym("h")
    rhs = ca.Function("rhs", [y, u, K, D], [_linearised_rhs(system, y, u, K, D)],
                      ["y", "u", "K", "D"], ["ydot"])
    hs = h / internal_steps
    z = y
    for _ in range(internal_steps):
        k1 = rhs(z, u, K, D)
        k2 = rhs(z + 0.5 * hs * k1, u, K, D)
        k3 = rhs(z + 0.5 * hs * k2, u, K, D)
        k4 = rhs(z + hs * k3, u, K, D)
        z = z + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [y, u, K, D, h], [z], ["y", "u", "K", "D", "h"], ["y_next"],
                       {"cse": True})
    return step, rhs


def _linearised_rhs(system, y, u, K, D):
    n = system.n_states
    x = y[:n]
    S = ca.reshape(y[n:n + n * n], n, n)
    L = ca.reshape(y[n + n * n:], n, n)
    fx, A, B = system.linearization(x, u)
    _, Sd, Ld = belief_rhs(A, B, D, K, x, S, L, u)
    return ca.vertcat(fx, ca.vec(Sd), ca.vec(Ld))


#: RK4 steps per grid sub-step of the linearised belief (measured: with the suite's fastest
#: unicycle control, v = 5, ω = 1.5, one interval's Λ is within 2e-9 of an adaptive
#: integrator at rtol 1e-12; benchmarks/bench_nonlinear.py).
INTERNAL_STEPS = 3

_STEPS = {}


def _step_function(system):
    """The grid step of a system's linearised belief, built once per expression."""
    key = (system.signature, system.n_states, system.n_controls)
    if key not in _STEPS:
        _STEPS[key] = linearised_step(system, INTERNAL_STEPS)[0]
    return _STEPS[key]


class NonlinearBeliefDynamics:
    """The expected belief of a :class:`~symgbt.NonlinearSystem` linearised along its nominal.

    The nominal follows ``ẋ̄ = f(x̄, ǔ)``; ``Σ`` and ``Λ`` follow Theorem 1's ODEs with
    ``A(t) = ∂f/∂x``, ``B(t) = ∂f/∂u`` along it and the interval's gain ``K_k`` (the LQR
    gain of the linearisation at the interval's start), integrated by
    :func:`linearised_step` (the compiled kernel's scheme); the Kalman update uses
    ``C = ∂h/∂x`` at the nominal.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    K : array_like, shape (m, n), optional
        The gain of :meth:`flow` (an interval's gain); :meth:`propagate` designs its own.
    """

    def __init__(self, system, K=None):
        if not isinstance(system, NonlinearSystem):
            raise TypeError(f"system must be a NonlinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = None if K is None else as_array("K", K, shape=(system.n_controls,
                                                                 system.n_states))
        self._step = _step_function(system)
        self._D = system.process_noise

    def _advance(self, y, u, K, h):
        return np.array(self._step(y, u, K, self._D, h)).ravel()

    def _pack(self, belief):
        return np.concatenate([belief.mean, belief.Sigma.ravel(order="F"),
                               belief.Lambda.ravel(order="F")])

    def _unpack(self, y):
        n = self.system.n_states
        return (y[:n], symmetrize(y[n:n + n * n].reshape(n, n, order="F")),
                symmetrize(y[n + n * n:].reshape(n, n, order="F")))

    def gain(self, mean, u, k=0):
        """The LQR gain of the linearisation at ``(mean, u)``.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            The interval's start.
        u : ndarray, shape (m,)
            Its nominal control.
        k : int
            The interval (named in the error).

        Returns
        -------
        ndarray, shape (m, n)

        Raises
        ------
        ArgumentError
            When the linearisation there is not stabilisable.
        """
        K = self.system.gain_at(mean, u)
        if K is None:
            raise ArgumentError(f"u must keep the linearisation stabilisable; at interval {k} "
                                f"(x̄ = {np.round(mean, 4).tolist()}, ǔ = "
                                f"{np.round(u, 4).tolist()}) no LQR gain stabilises it.", "u")
        return K

    def interval(self, belief, u, K, substeps=10, R=SYSTEM_NOISE):
        """One measurement interval on the grid (as :meth:`BeliefDynamics.interval`) under
        the gain ``K``.

        Parameters
        ----------
        belief : GaussianBelief
            Belief at the interval's start.
        u : array_like, shape (m,)
            Nominal control.
        K : ndarray, shape (m, n)
            The interval's gain.
        substeps : int
            Grid sub-steps.
        R : ndarray or None, optional
            Measurement covariance at the end (None: none); the system's by default.

        Returns
        -------
        means, Sigma, Lambda : ndarray
        posterior : GaussianBelief
        """
        s = self.system
        n, h = s.n_states, s.dt / substeps
        y = self._pack(belief)
        X, S, L = np.empty((substeps + 1, n)), np.empty((substeps + 1, n, n)), \
            np.empty((substeps + 1, n, n))
        for j in range(substeps + 1):
            if j:
                y = self._advance(y, u, K, h)
            X[j], S[j], L[j] = self._unpack(y)
        R = s.R if R is SYSTEM_NOISE else R
        if R is None:
            Sp, Lp = S[-1], L[-1]
        else:
            C = np.array(s.measurement(X[-1])[1], dtype=float)
            Sp, Lp = kalman_update(C, R, S[-1], L[-1])
        return X, S, L, GaussianBelief(X[-1], Sp, Lp)

    def flow(self, belief, u, tau):
        """The belief a time ``tau`` after ``belief`` under ``u`` and this object's gain.

        Parameters
        ----------
        belief : GaussianBelief
            The belief at the start.
        u : array_like, shape (m,)
            The nominal control.
        tau : float
            Elapsed time, ``0 <= tau``.

        Returns
        -------
        GaussianBelief
        """
        if self.K is None:
            raise ArgumentError("K must be given to flow a belief (the interval's gain); got "
                                "None.", "K")
        steps = max(1, int(np.ceil(tau / (self.system.dt / 10) - 1e-9)))
        y = self._pack(belief)
        for _ in range(steps):
            y = self._advance(y, np.asarray(u, float), self.K, tau / steps)
        return GaussianBelief(*self._unpack(y))

    def propagate(self, b0, u, steps=None, substeps=10, t0=0.0, schedule=None, gains=None):
        """Propagate the expected belief over whole intervals, designing each interval's
        gain at its start (or taking ``gains``).

        Parameters
        ----------
        b0 : GaussianBelief
            Belief at ``t0``.
        u : array_like, shape (m,) or (k, m)
            Nominal controls.
        steps : int, optional
            ``k`` when ``u`` is one control.
        substeps : int
            Grid sub-steps.
        t0 : float
            Start time.
        schedule : Schedule, optional
            Measurement covariances at ``t_1 .. t_k``.
        gains : array_like, shape (k, m, n), optional
            The gains; the LQR gains along the nominal by default.

        Returns
        -------
        BeliefTrajectory
            Its ``dynamics`` holds one :class:`NonlinearBeliefDynamics` per interval, with
            that interval's gain.
        """
        s = self.system
        _check_belief(b0, s.n_states)
        U = _controls(u, steps, s.n_controls)
        k = U.shape[0]
        m = as_positive("substeps", substeps, integer=True)
        n = s.n_states
        N = k * m + 1
        times = t0 + np.arange(N) * (s.dt / m)
        means, Sig, Lam = np.empty((N, n)), np.empty((N, n, n)), np.empty((N, n, n))
        noises = _noises(schedule, k)
        b, per = b0, []
        for i in range(k):
            K = self.gain(b.mean, U[i], i) if gains is None else np.asarray(gains[i], float)
            X, S, L, b = self.interval(b, U[i], K, m, noises[i])
            sl = slice(i * m, (i + 1) * m)
            means[sl], Sig[sl], Lam[sl] = X[:-1], S[:-1], L[:-1]
            per.append(NonlinearBeliefDynamics(s, K))
        means[-1], Sig[-1], Lam[-1] = b.mean, b.Sigma, b.Lambda
        times[::m] = t0 + np.arange(k + 1) * s.dt
        return BeliefTrajectory(times, means, Sig, Lam, controls=U, dynamics=per or self, t0=t0)

    def __repr__(self):
        return f"NonlinearBeliefDynamics({self.system!r})"


def discrete_step(system, steps):
    """The flow of a nonlinear system over a time ``length`` and its sensitivities, as a
    CasADi SX function ``(x0, u, length) -> (x, F, H, W)``: ``F = ∂x/∂x0``, ``H = ∂x/∂u``
    (the variational equations ``Φ̇ = AΦ``, ``Ψ̇ = AΨ + B``) and
    ``W = ∫ Φ(t, s) GQGᵀ Φ(t, s)ᵀ ds`` (``Ẇ = AW + WAᵀ + GQGᵀ`` from 0), by ``steps`` RK4
    steps. The discrete-time model of a nonlinear system (the discrete EKF belief:
    ``Σ⁻ = FΣFᵀ + W``, ``Λ⁻ = (F − HK_d)Λ(F − HK_d)ᵀ``) is built on it.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    steps : int
        RK4 steps over ``length``.

    Returns
    -------
    casadi.Function
    """
    n, m = system.n_states, system.n_controls
    x0, u, T = ca.SX.sym("x0", n), ca.SX.sym("u", m), ca.SX.sym("length")
    D = ca.DM(system.process_noise)

    def rhs(z):
        x = z[:n]
        Ph = ca.reshape(z[n:n + n * n], n, n)
        Ps = ca.reshape(z[n + n * n:n + n * n + n * m], n, m)
        W = ca.reshape(z[n + n * n + n * m:], n, n)
        fx, A, B = system.linearization(x, u)
        return ca.vertcat(fx, ca.vec(ca.mtimes(A, Ph)), ca.vec(ca.mtimes(A, Ps) + B),
                          ca.vec(ca.mtimes(A, W) + ca.mtimes(W, A.T) + D))

    z = ca.vertcat(x0, ca.vec(ca.DM.eye(n)), ca.DM.zeros(n * m), ca.DM.zeros(n * n))
    h = T / steps
    for _ in range(steps):
        k1 = rhs(z)
        k2 = rhs(z + 0.5 * h * k1)
        k3 = rhs(z + 0.5 * h * k2)
        k4 = rhs(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    W = ca.reshape(z[n + n * n + n * m:], n, n)
    return ca.Function("discrete_step", [x0, u, T],
                       [z[:n], ca.reshape(z[n:n + n * n], n, n),
                        ca.reshape(z[n + n * n:n + n * n + n * m], n, m), 0.5 * (W + W.T)],
                       ["x0", "u", "length"], ["x", "F", "H", "W"], {"cse": True})


_DISCRETE = {}


def discrete_function(system, substeps):
    key = (system.signature, system.n_states, system.n_controls, substeps)
    if key not in _DISCRETE:
        _DISCRETE[key] = discrete_step(system, substeps * INTERNAL_STEPS)
    return _DISCRETE[key]


class DiscreteNonlinearDynamics:
    """The discrete-time baseline's belief of a :class:`~symgbt.NonlinearSystem`: the
    discrete EKF at the measurement times, with the feedback computed at each ``t_k`` and
    held (:func:`discrete_step`; the gain of each interval is the discrete LQR gain of the
    flow's Jacobians ``(F, H)`` at its start).

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    K : array_like, shape (m, n), optional
        The held gain of :meth:`flow` (an interval's gain).
    substeps : int
        RK4 steps per interval, over :data:`INTERNAL_STEPS` (the grid of the
        continuous-time model's integration).
    """

    def __init__(self, system, K=None, substeps=10):
        if not isinstance(system, NonlinearSystem):
            raise TypeError(f"system must be a NonlinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = None if K is None else as_array("K", K, shape=(system.n_controls,
                                                                 system.n_states))
        self.substeps = as_positive("substeps", substeps, integer=True)
        self._step = discrete_function(system, self.substeps)

    def sensitivities(self, mean, u, length=None):
        """``(x, F, H, W)`` over ``length`` (:func:`discrete_step`).

        Parameters
        ----------
        mean : array_like, shape (n,)
            The start.
        u : array_like, shape (m,)
            The nominal control.
        length : float, optional
            The time; the interval ``dt`` by default.

        Returns
        -------
        x : ndarray, shape (n,)
        F, H, W : ndarray
        """
        x, F, H, W = (v.full() for v in self._step(mean, u,
                                                   self.system.dt if length is None else length))
        return x.ravel(), F, H, W

    def gain(self, F, H, k=0):
        """The discrete LQR gain of ``(F, H)`` with the system's weights.

        Parameters
        ----------
        F, H : ndarray, shape (n, n), (n, m)
            The flow's Jacobians over the interval.
        k : int
            The interval (named in the error).

        Returns
        -------
        ndarray, shape (m, n)

        Raises
        ------
        ArgumentError
            When no gain stabilises it.
        """
        from ._linalg import dare_gain

        K = dare_gain(F, H, self.system.Qx, self.system.Ru)
        if K is None:
            raise ArgumentError(f"u must keep the discretised linearisation stabilisable; at "
                                f"interval {k} no discrete LQR gain stabilises it.", "u")
        return K

    def step(self, belief, u, K=None, R=SYSTEM_NOISE, k=0):
        """One interval: the belief after the update at its end, and the gain used.

        Parameters
        ----------
        belief : GaussianBelief
            Belief after the update at the interval's start.
        u : array_like, shape (m,)
            Nominal control.
        K : ndarray, optional
            The held gain; designed from ``(F, H)`` by default.
        R : ndarray or None, optional
            Measurement covariance at the end (None: none); the system's by default.
        k : int
            The interval (named in errors).

        Returns
        -------
        posterior : GaussianBelief
        K : ndarray, shape (m, n)
        """
        x, F, H, W = self.sensitivities(belief.mean, u)
        K = self.gain(F, H, k) if K is None else K
        Fc = F - H @ K
        S = symmetrize(F @ belief.Sigma @ F.T + W)
        L = symmetrize(Fc @ belief.Lambda @ Fc.T)
        R = self.system.R if R is SYSTEM_NOISE else R
        if R is not None:
            C = np.array(self.system.measurement(x)[1], dtype=float)
            S, L = kalman_update(C, R, S, L)
        return GaussianBelief(x, S, L), K

    def propagate(self, b0, u, steps=None, t0=0.0, schedule=None, gains=None):
        """The belief at ``t_0 .. t_k`` (after each update).

        Parameters
        ----------
        b0 : GaussianBelief
            Belief at ``t0``.
        u : array_like, shape (m,) or (k, m)
            Nominal controls.
        steps : int, optional
            ``k`` when ``u`` is one control.
        t0 : float
            Start time.
        schedule : Schedule, optional
            Measurement covariances at ``t_1 .. t_k``.
        gains : array_like, shape (k, m, n), optional
            The held gains; designed per interval by default.

        Returns
        -------
        BeliefTrajectory
            ``k + 1`` points; its ``dynamics`` one object per interval with its gain.
        """
        s = self.system
        _check_belief(b0, s.n_states)
        U = _controls(u, steps, s.n_controls)
        noises = _noises(schedule, len(U))
        b, out, per = b0, [b0], []
        for i, ui in enumerate(U):
            b, K = self.step(b, ui, None if gains is None else np.asarray(gains[i], float),
                             noises[i], i)
            out.append(b)
            per.append(DiscreteNonlinearDynamics(s, K, self.substeps))
        times = t0 + np.arange(len(U) + 1) * s.dt
        return BeliefTrajectory(times, [o.mean for o in out], [o.Sigma for o in out],
                                [o.Lambda for o in out], controls=U, dynamics=per or self,
                                t0=t0)

    def flow(self, belief, u, tau):
        """The belief a time ``tau`` after a measurement under the held feedback:
        ``Σ(τ) = Φ(τ)ΣΦ(τ)ᵀ + W(τ)``, ``Λ(τ) = (Φ(τ) − Ψ(τ)K)Λ(…)ᵀ``.

        Parameters
        ----------
        belief : GaussianBelief
            The belief at the interval's start (after its update).
        u : array_like, shape (m,)
            The nominal control.
        tau : float
            Elapsed time.

        Returns
        -------
        GaussianBelief
        """
        if self.K is None:
            raise ArgumentError("K must be given to flow a belief (the interval's gain); got "
                                "None.", "K")
        x, F, H, W = self.sensitivities(belief.mean, u, tau)
        Fc = F - H @ self.K
        return GaussianBelief(x, symmetrize(F @ belief.Sigma @ F.T + W),
                              symmetrize(Fc @ belief.Lambda @ Fc.T))

    def __repr__(self):
        return f"DiscreteNonlinearDynamics({self.system!r})"
