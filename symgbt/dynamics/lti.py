"""The belief dynamics of LTI systems: the exact hybrid flow (Theorem 1) and the
discrete-time baseline (eqs. discreteKF1–4)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._docs import shared
from .._linalg import exact_flow, symmetrize
from .._validation import as_array, as_positive
from ..belief import BeliefTrajectory, GaussianBelief
from ..systems import LinearSystem, check_gain, dlqr_gain, lqr_gain
from ._common import (
    SYSTEM_NOISE,
    FlowTables,
    _check_belief,
    _controls,
    _noises,
    _tables,
    belief_rhs,
    kalman_jump,
    kalman_update,
    propagate_tables,
)

__all__ = ["BeliefDynamics", "DiscreteBeliefDynamics"]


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

    @shared
    def flow(self, belief, u, tau):
        """Exact flow of ``belief`` under nominal control ``u`` for a time ``tau`` (no jump).

        {flow}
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
        return X, S, L, GaussianBelief.computed(X[-1], Sp, Lp)

    @shared
    def propagate(self, b0, u, steps=None, substeps=10, t0=0.0, schedule=None, chain=None):
        """Propagate the expected belief over whole measurement intervals (the belief at
        ``t0`` is not updated at ``t0``).

        {propagated}
        substeps : int
            Grid sub-steps ``m`` per interval.
        {t0_schedule}
        chain : callable, optional
            The interval ends by a compiled kernel of these dynamics
            (:meth:`symgbt.kernels.IntervalKernel.chain`) instead of numpy; the grid
            between them is the tables' flow either way.

        Returns
        -------
        BeliefTrajectory
            ``k * m + 1`` grid points; at each measurement time the belief after the update.
        """
        times, means, Sig, Lam, U = propagate_tables(
            self.system, b0, u, steps, substeps, t0, schedule,
            self.flow_tables(substeps), self.update, chain)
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
        return symmetrize(Sm), GaussianBelief.computed(x, Sp, Lp)

    @shared
    def propagate(self, b0, u, steps=None, t0=0.0, schedule=None):
        """Propagate at measurement times only.

        {propagated}
        {t0_schedule}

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
