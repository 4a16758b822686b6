"""Segment validity (the paper's ``isCollisionFreeBelief``) and the goal test.

:class:`ContinuousValidity` checks one measurement interval of an edge on the dense grid of
``m`` sub-steps through the compiled :class:`~symgbt.kernels.IntervalKernel`: every
constraint (obstacles through their separating half-spaces, workspace and velocity
keep-ins, control faces) at every grid point, from the belief after the previous update to
the belief before the next. With ``check="barrier"`` it needs ``h ≥ 0`` and
``ḣ + λh ≥ 0`` (Theorem 2); with ``check="dense"`` only ``h ≥ 0``. With ``risk="tight"`` it
needs ``Σ_j δ_j ≤ P_safe`` with each ``δ_j`` the risk constraint ``j`` needs.

:class:`DiscreteValidity` is the discrete-time baseline: the DT belief model (discrete
LQR gain, eqs. discreteKF1–4) checked at the measurement times only. The control faces are
checked at the start of each interval with ``K_d Λ⁺ K_dᵀ`` (the feedback is held over the
interval) and the state constraints at its end.

Both return, for an interval, ``-1`` when it is valid or the index of the violated
constraint (the first at the first failing grid point; in tight mode the one with the
least capacity there), and leave the belief after the update at the interval's end in
:attr:`end`.
"""

from __future__ import annotations

import numpy as np

from .barriers import quantile_risk
from .dynamics import BeliefDynamics
from .kernels import IntervalKernel
from .problem import Problem, check_control_reachable, goal_risk, steady_state

__all__ = ["ContinuousValidity", "DiscreteValidity", "GoalTest", "validity_checker"]


class _KernelValidity:
    """Shared part: the kernel, its buffers and the end-of-interval belief."""

    mode = None

    def __init__(self, problem, kernel):
        self.problem = problem
        self.kernel = kernel
        self.kinds = list(problem.constraints.kinds)
        self.names = list(problem.constraint_names)
        self.n_state = int(np.sum(problem.state_columns))
        self.p_safe = problem.p_safe
        out = kernel._result
        self._h, self._cond = out.h, out.condition
        self._cap, self._risk = out.capacity, out.risk
        #: Belief after the update at the end of the last interval checked (views).
        self.end = (out.mean, out.Sigma, out.Lambda)
        self._x, self._S, self._L, self._u = kernel.inputs
        n = problem.system.n_states
        self._Sv, self._Lv = self._S.reshape(n, n), self._L.reshape(n, n)

    def __call__(self, mean, Sigma, Lambda, u):
        """Check one interval.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start (after the previous update).
        u : ndarray, shape (m,)
            Nominal control.

        Returns
        -------
        int
            ``-1`` when valid, else the index of the violated constraint.
        """
        self._x[:] = mean
        self._Sv[...] = Sigma
        self._Lv[...] = Lambda
        self._u[:] = u
        self.kernel.evaluate_loaded()
        return self._verdict()

    def kind(self, j):
        """The kind of constraint ``j`` ("obstacle", "workspace", "velocity", "control").

        Parameters
        ----------
        j : int
            Constraint index.

        Returns
        -------
        str
        """
        return self.kinds[j]


class ContinuousValidity(_KernelValidity):
    """Continuous-time validity of an interval on the dense grid (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem (its ``substeps``, ``risk``, ``check`` and ``barrier_rate`` are used).
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    """

    mode = "ct"

    def __init__(self, problem, backend="auto"):
        if not isinstance(problem, Problem):
            raise TypeError(f"problem must be a Problem; got {type(problem).__name__}.")
        kernel = IntervalKernel(
            problem.dynamics, problem.constraints, problem.quantiles,
            substeps=problem.substeps, barrier_rate=problem.barrier_rate,
            risk=problem.risk, check=problem.check, backend=backend,
        )
        super().__init__(problem, kernel)
        self._barrier = problem.check == "barrier"
        self.tables = kernel.tables

    def _verdict(self):
        if self._risk is not None:
            r = self._risk
            if r.max() <= self.p_safe:
                return -1
            i = int(np.argmax(r > self.p_safe))
            return int(np.argmin(self._cap[i]))
        h = self._h
        if self._barrier:
            if h.min() >= 0.0 and self._cond.min() >= 0.0:
                return -1
            bad = (h < 0.0) | (self._cond < 0.0)
        else:
            if h.min() >= 0.0:
                return -1
            bad = h < 0.0
        i = int(np.argmax(bad.any(axis=1)))
        return int(np.argmax(bad[i]))


class DiscreteValidity(_KernelValidity):
    """Discrete-time validity of an interval, at the measurement times only.

    Parameters
    ----------
    problem : Problem
        The problem; the DT model uses :attr:`Problem.dt_gain`.
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    """

    mode = "dt"

    def __init__(self, problem, backend="auto"):
        if not isinstance(problem, Problem):
            raise TypeError(f"problem must be a Problem; got {type(problem).__name__}.")
        dtm = problem.dt_dynamics
        tables = dtm.grid_tables()
        check_control_reachable(problem, dtm.K, steady_state(tables, problem.dynamics),
                                "the discrete LQR gain")
        kernel = IntervalKernel(
            BeliefDynamics(problem.system, dtm.K), problem.constraints, problem.quantiles,
            substeps=1, risk=problem.risk, check="dense", backend=backend, tables=tables,
        )
        super().__init__(problem, kernel)
        self.tables = tables

    def _verdict(self):
        ns = self.n_state
        if self._risk is not None:
            # Boole at t_k: states and the held control there; at t_{k+1}: the states (its
            # control is checked at the start of the next interval).
            if self._risk[0] > self.p_safe:
                return int(np.argmin(self._cap[0]))
            if quantile_risk(self._cap[1, :ns]).sum() > self.p_safe:
                return int(np.argmin(self._cap[1, :ns]))
            return -1
        h0, h1 = self._h[0], self._h[1, :ns]
        if h0.min() >= 0.0 and h1.min() >= 0.0:
            return -1
        if h0.min() < 0.0:
            return int(np.argmax(h0 < 0.0))
        return int(np.argmax(h1 < 0.0))


def validity_checker(problem, mode="ct", backend="auto"):
    """The segment checker of a mode.

    Parameters
    ----------
    problem : Problem
        The problem.
    mode : {"ct", "dt"}
        Continuous-time (dense grid) or discrete-time (measurement times).
    backend : {"auto", "jit", "sx"}
        Kernel backend.

    Returns
    -------
    ContinuousValidity or DiscreteValidity
    """
    if mode == "ct":
        return ContinuousValidity(problem, backend)
    if mode == "dt":
        return DiscreteValidity(problem, backend)
    raise ValueError(f"mode must be 'ct' or 'dt'; got {mode!r}.")


class GoalTest:
    """``P(x ∈ X_goal) ≥ 1 − P_safe``, bounded by Boole over the goal's faces.

    With ``x ~ N(x̄, Γ)`` restricted to the workspace coordinates, the belief passes when
    ``Σ_i Φ(−(g_i − h_iᵀp̄)/σ_i) ≤ P_safe`` (unit face normals ``h_i``,
    ``σ_i² = h_iᵀΓ_p h_i``). Tested at measurement times.

    Parameters
    ----------
    problem : Problem
        The problem (goal, position indices, ``P_safe``).
    """

    def __init__(self, problem):
        self.goal = problem.goal
        self.position = np.array(problem.system.position)
        self.p_safe = problem.p_safe
        self._H, self._g = problem.goal.unit_faces
        self._ix = np.ix_(self.position, self.position)
        self._half = self.p_safe < 0.5

    def risk(self, mean, Sigma, Lambda):
        """Boole bound on ``P(x ∉ X_goal)``.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances.

        Returns
        -------
        float
        """
        G = (Sigma + Lambda)[self._ix]
        return float(goal_risk(self.goal, mean[self.position], G))

    def __call__(self, mean, Sigma, Lambda):
        """Whether the belief meets the goal test.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances.

        Returns
        -------
        bool
        """
        if self._half and (self._H @ mean[self.position] - self._g).max() > 0.0:
            return False  # a mean outside the goal leaves at least half the mass outside
        return self.risk(mean, Sigma, Lambda) <= self.p_safe

    def distance(self, mean):
        """Signed distance of the mean position to the goal (negative inside).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean.

        Returns
        -------
        float
        """
        return float(np.max(self._H @ mean[self.position] - self._g))
