"""The belief-model interface: everything that differs between belief models."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..errors import ArgumentError, ArgumentTypeError
from ..problem import Problem

__all__ = ["AffineBelief", "BeliefModel", "grid_verdict"]


@dataclass(frozen=True)
class AffineBelief:
    """The expected belief of a ``k``-interval plan as an affine function of its controls.

    The interval means follow ``x_{i+1} = Φ x_i + Ψ u_i`` from ``x_0``; inside interval
    ``i`` the mean at check point ``j`` is ``Φ_j x_i + Ψ_j u_i`` (what the model's check
    evaluates there), its rate ``A x + B u``. The covariances do not depend on the controls.
    What :func:`symgbt.refine` poses its convex programs on.

    Attributes
    ----------
    start : ndarray, shape (n,)
        ``x_0``.
    Phi, Psi : ndarray, shape (n, n), (n, m)
        One whole interval.
    Phi_j, Psi_j : ndarray, shape (P, n, n), (P, n, m)
        The ``P`` check points of an interval.
    Gamma : ndarray, shape (k, P, n, n)
        ``Σ + Λ`` at every check point (state constraints).
    Gamma_rate : ndarray or None, shape (k, P, n, n)
        Its time derivative, when the check has the barrier condition.
    control_points : ndarray of int
        The check points where the control faces are checked.
    control_cov : ndarray, shape (k, Pc, m, m)
        ``K Λ Kᵀ`` there, the covariance of the feedback's control.
    control_rate : ndarray or None, shape (k, Pc, m, m)
        Its time derivative (barrier condition).
    rate : float or None
        The barrier rate ``λ``, None for a check of ``h ≥ 0`` only.
    A, B : ndarray
        The system (the rate of the mean).
    dense_Phi, dense_Psi : ndarray, shape (S, n, n), (S, n, m)
        The dense grid of one interval (the path length).
    Gamma_end : ndarray, shape (n, n)
        ``Σ + Λ`` at the plan's end (the goal test).
    """

    start: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray
    Phi_j: np.ndarray
    Psi_j: np.ndarray
    Gamma: np.ndarray
    Gamma_rate: np.ndarray | None
    control_points: np.ndarray
    control_cov: np.ndarray
    control_rate: np.ndarray | None
    rate: float | None
    A: np.ndarray
    B: np.ndarray
    dense_Phi: np.ndarray
    dense_Psi: np.ndarray
    Gamma_end: np.ndarray

    @property
    def n_intervals(self):
        """``k``."""
        return self.Gamma.shape[0]

    def means(self, controls):
        """The interval means ``x_0 .. x_k`` under ``controls``.

        Parameters
        ----------
        controls : ndarray, shape (k, m)
            Nominal controls.

        Returns
        -------
        ndarray, shape (k + 1, n)
        """
        X = [self.start]
        for u in controls:
            X.append(self.Phi @ X[-1] + self.Psi @ u)
        return np.array(X)


class BeliefModel(ABC):
    """A belief model of a problem: how beliefs evolve, are checked and are steered.

    A model owns everything that differs between models (continuous-time or discrete-time
    checks, LTI or not, one gain or several): the feedback gain(s), the nominal over one or
    several intervals, the steering control toward a sampled point, the interval check
    (kernel call, verdict, belief after the update), the steady state and the feasibility
    checks with their error messages, the belief along a plan, the interval's cost pieces,
    and the controller the plan assumes in closed loop. The planners, :class:`~symgbt.Plan`,
    :mod:`symgbt.montecarlo` and :mod:`symgbt.plotting` talk to a model and never ask which
    one it is.

    Subclasses set :attr:`mode`, the name that picks them in ``sg.plan(..., mode=...)``.

    Parameters
    ----------
    problem : Problem
        The problem.
    backend : {"auto", "jit", "sx"}
        Backend of the compiled interval kernel.

    Attributes
    ----------
    problem : Problem
        The problem.
    constraints : Constraints
        Its constraints (order, names and kinds).
    gain : ndarray, shape (m, n)
        The feedback gain of the controller the model assumes (the first of :attr:`gains`).
    gains : ndarray, shape (G, m, n)
        The gains a planner chooses from per edge (``G = 1`` for a fixed gain).
    end : tuple of ndarray
        The belief ``(mean, Sigma, Lambda)`` after the update at the end of the interval
        last checked (views that the next check overwrites).
    """

    #: The name of the model (``plan.mode``).
    mode = None
    #: Whether the model proves its intervals (:meth:`certify_interval`, ``check="certified"``).
    certifiable = False
    #: Whether its feedback is computed at each measurement and held until the next one
    #: (else it acts continuously on the predicted estimate).
    held_feedback = False
    #: Whether it designs its own gain on every interval (then it takes no ``gain``).
    designs_gains = False

    def __init__(self, problem, backend="auto"):
        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        if problem.check == "certified" and not self.certifiable:
            raise ArgumentError(f"check must be 'barrier' or 'dense' for the {self.mode!r} "
                                "belief model, which has no certified check; got "
                                "'certified'.", "check")
        self.problem = problem
        self.constraints = problem.constraints
        self.backend = backend

    @property
    def kinds(self):
        """The kind of each constraint (``"obstacle"``, ``"workspace"``, ..., ``"control"``)."""
        return self.constraints.kinds

    # ---------------------------------------------------------------- feasibility
    @abstractmethod
    def check_feasible(self):
        """Raise when no plan can exist under this model.

        Raises
        ------
        InvalidGoalError
            When the model's own steady-state spread cannot meet the goal test.
        InfeasibleControlError
            When the feedback's spread leaves no nominal control inside the control set.
        """

    # ---------------------------------------------------------------- planning
    def prepare(self):
        """Build what the checks need (a compiled kernel, say) before a search starts its clock.

        A model builds it on the first :meth:`check` otherwise.
        """
        return None  # a model with nothing to build

    @abstractmethod
    def steering(self, max_steps):
        """The steering of one search: proposes the nominal control of an edge.

        Parameters
        ----------
        max_steps : int
            Most measurement intervals of one edge.

        Returns
        -------
        object
            Called as ``steer(mean, key, k, candidates, n_candidates, steer)``; returns the
            chosen control or None (see the LTI models); ``steer.reach`` is the largest
            distance the mean can move in one edge of ``max_steps`` intervals. A steering
            that can join two means exactly also has ``steer.connect(mean, target)``,
            returning one control per interval, shape ``(k, m)``, or None; RRBT needs it.
        """

    #: How many feedback gains the planner chooses from per edge (:attr:`gains`).
    n_gains = 1

    @abstractmethod
    def check(self, mean, Sigma, Lambda, u, gain=0):
        """Check one measurement interval from a belief under a nominal control.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start (after the previous update).
        u : ndarray, shape (m,)
            Nominal control.
        gain : int
            Which of the model's gains feeds back over the interval (``0 .. n_gains − 1``).

        Returns
        -------
        int
            ``-1`` when valid, else the index of the violated constraint; :attr:`end`
            then holds the belief after the update at the interval's end.
        """

    @abstractmethod
    def interval_length(self, mean, u):
        """Length of the nominal path in the workspace over one interval.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        u : ndarray, shape (m,)
            Nominal control.

        Returns
        -------
        float
        """

    def certify_interval(self, mean, Sigma, Lambda, u):
        """Certified lower bounds of every constraint over one interval.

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
        CertifiedOutput
            Per sub-interval of the problem's grid, a lower bound of each ``h_j`` over it
            (and with ``risk="tight"`` an upper bound of the total risk needed there).

        Raises
        ------
        ArgumentError
            When the model cannot prove its intervals (:attr:`certifiable` is False).
        """
        raise ArgumentError(f"plan must be of a belief model with a certified check; the "
                            f"{self.mode!r} model has none.", "plan")

    def affine_belief(self, n_intervals):
        """The belief of an ``n_intervals``-interval plan from the start, affine in its
        controls (for convex refinement).

        Parameters
        ----------
        n_intervals : int
            ``k``.

        Returns
        -------
        AffineBelief

        Raises
        ------
        ArgumentError
            When the model's mean is not affine in the controls or its covariances depend
            on them.
        """
        raise ArgumentError(f"plan must be of a belief model whose mean is affine in the "
                            f"controls; the {self.mode!r} model is not, so it has no convex "
                            f"refinement.", "plan")

    def end_belief(self, mean, Sigma, Lambda, u, gain=0):
        """The belief after the update at the end of one interval.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start.
        u : ndarray, shape (m,)
            Nominal control.
        gain : int
            Which of the model's gains.

        Returns
        -------
        mean, Sigma, Lambda : ndarray
        """
        self.check(mean, Sigma, Lambda, u, gain)
        return tuple(a.copy() for a in self.end)

    # ---------------------------------------------------------------- plans
    def plan_gains(self, trajectory, gains=None):
        """The gain of each interval of a plan, or None when one gain (:attr:`gain`) serves
        every interval.

        Parameters
        ----------
        trajectory : BeliefTrajectory
            The plan's belief (:meth:`trajectory`).
        gains : array_like of int, shape (k,), optional
            The gain index of each interval.

        Returns
        -------
        ndarray, shape (k, m, n), or None
        """
        if self.n_gains == 1:
            return None
        return self.gains[self._gain_indices(gains, len(trajectory.controls))]

    @abstractmethod
    def trajectory(self, controls, gains=None):
        """The expected belief from the problem's start under ``controls``.

        Parameters
        ----------
        controls : array_like, shape (k, m)
            One nominal control per measurement interval.
        gains : array_like of int, shape (k,), optional
            The gain index of each interval; 0 (the first gain) by default.

        Returns
        -------
        BeliefTrajectory
            On the model's grid (dense for a continuous-time model).
        """

    @classmethod
    @abstractmethod
    def belief_dynamics(cls, system, gain):
        """The belief dynamics of the model for a system and gain (no problem needed).

        What a saved plan needs to re-propagate its belief between grid points.

        Parameters
        ----------
        system : LinearSystem
            The system.
        gain : array_like, shape (m, n)
            The feedback gain.

        Returns
        -------
        object
            With ``system``, ``K``, ``propagate`` and ``flow``.
        """

    @classmethod
    @abstractmethod
    def grid_points(cls, n_intervals, substeps):
        """The number of points of the model's belief grid along ``n_intervals`` intervals.

        Parameters
        ----------
        n_intervals : int
            Measurement intervals.
        substeps : int
            Grid sub-steps per interval of the problem.

        Returns
        -------
        int
        """

    @classmethod
    @abstractmethod
    def dense_means(cls, plan):
        """The nominal means of a plan on its dense grid (``k m + 1`` points).

        Parameters
        ----------
        plan : Plan
            A plan of this model.

        Returns
        -------
        ndarray, shape (k m + 1, n)
        """

    # ---------------------------------------------------------------- closed loop
    @abstractmethod
    def feedback(self, controls, fine_steps, gains=None):
        """The controller the plan assumes, for the Monte-Carlo simulation.

        Parameters
        ----------
        controls : ndarray, shape (k, m)
            The plan's nominal controls.
        fine_steps : int
            Fine steps per measurement interval.
        gains : array_like of int, shape (k,), optional
            The gain index of each interval; 0 by default.

        Returns
        -------
        object
            ``begin(k, d)`` at the start of interval ``k``, ``step(j, d) -> (d, u)`` for
            fine step ``j`` of it, and ``control(k, d)``, the control at ``t_k``; ``held``
            says whether ``u`` is constant over an interval.
        """

    def __repr__(self):
        return f"{type(self).__name__}({self.problem!r})"


def grid_verdict(h, cond, cap, risk, barrier, p_safe):
    """The verdict of a check on a dense grid: ``-1`` when every grid point holds, else the
    index of the violated constraint at the first grid point that fails.

    Parameters
    ----------
    h, cond : ndarray, shape (N, M)
        Barrier values and barrier conditions at the grid points.
    cap : ndarray or None, shape (N, M)
        Capacities (tight risk), else None.
    risk : ndarray or None, shape (N,)
        Risk needed per grid point (tight risk), else None.
    barrier : bool
        Whether the barrier condition is checked.
    p_safe : float
        The risk bound.

    Returns
    -------
    int
    """
    if risk is not None:
        if risk.max() <= p_safe:
            return -1
        i = int(np.argmax(risk > p_safe))
        return int(np.argmin(cap[i]))
    if barrier:
        if h.min() >= 0.0 and cond.min() >= 0.0:
            return -1
        bad = (h < 0.0) | (cond < 0.0)
    else:
        if h.min() >= 0.0:
            return -1
        bad = h < 0.0
    i = int(np.argmax(bad.any(axis=1)))
    return int(np.argmax(bad[i]))
