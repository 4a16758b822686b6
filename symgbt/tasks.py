"""Tasks: what the robot must do, apart from how beliefs evolve and are checked.

A task answers what the planners, the checks, Monte Carlo, refinement, certificates and io
need to know of a mission:

* its *progress*: a small value a planner node carries (:meth:`Task.start` at the root,
  :meth:`Task.advance` at every measurement time along an edge), and which progress is
  *accepting* (:meth:`Task.accepting`: a plan may end there);
* which of the problem's constraints are active at a time in a progress state
  (:meth:`Task.active`; the world's obstacles and bounds always are);
* how far a belief is from acceptance (:meth:`Task.distance`, :meth:`Task.lower_bound`) and
  where to bias samples (:meth:`Task.target`), for goal bias and SST's cost-to-go;
* whether a simulated rollout did what was asked (:meth:`Task.satisfied`, per rollout).

:class:`ReachGoal`, "reach the goal while keeping every constraint", is the first task and
the default of every problem: progress ``0`` until the goal test ``P(x ∈ X_goal) ≥ 1 − P_safe``
holds at a measurement time, then ``1`` (accepting). A new kind of task is a subclass here
and a name in :data:`TASKS` (for io).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ._docs import shared
from .constraints import GoalTest
from .errors import ArgumentError

__all__ = ["Task", "ReachGoal", "TASKS", "task_from_dict"]


class Task(ABC):
    """What the robot must do (see the module docstring)."""

    #: The name of the kind of task (io).
    kind = None

    @abstractmethod
    def start(self, mean, Sigma, Lambda):
        """The progress at ``t0`` from the start belief.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Start mean.
        Sigma, Lambda : ndarray, shape (n, n)
            Start covariances.

        Returns
        -------
        int
        """

    @abstractmethod
    def advance(self, progress, t, mean, Sigma, Lambda):
        """The progress at the measurement time ``t`` (after its update) from the progress
        one interval before.

        Parameters
        ----------
        progress : int
            Progress at the interval's start.
        t : float
            The interval's end.
        mean : ndarray, shape (n,)
            Mean there.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances there.

        Returns
        -------
        int
        """

    @abstractmethod
    @shared
    def accepting(self, progress):
        """Whether a plan may end in ``progress``.

        {progress}

        Returns
        -------
        bool
        """

    @shared
    def comparable(self, progresses, progress):
        """Whether nodes in ``progresses`` and a node in ``progress`` may dominate one another
        (planners prune by cost and covariance only among comparable nodes): equal progress
        by default.

        {progresses}
        """
        return np.asarray(progresses) == progress

    def along(self, beliefs, dt, progress=None, t0=0.0):
        """The progress after a sequence of measurement times.

        Parameters
        ----------
        beliefs : sequence of tuple
            ``(mean, Sigma, Lambda)`` at ``t0`` and at every measurement time after it (a
            :attr:`symgbt.models.Passage.beliefs`).
        dt : float
            The measurement interval.
        progress : int, optional
            The progress at ``t0``; from the first belief by :meth:`start` by default.
        t0 : float
            The first belief's time.

        Returns
        -------
        int
        """
        if progress is None:
            progress = self.start(*beliefs[0])
        for i, b in enumerate(beliefs[1:]):
            progress = self.advance(progress, t0 + (i + 1) * dt, *b)
        return progress

    @shared
    def active(self, progress, t):
        """The task's own constraints active at ``t`` in ``progress``, beside the world's
        (which are always active).

        {progress}
        t : float
            A time.

        Returns
        -------
        tuple
            Empty for a task without constraints of its own.
        """
        return ()

    @abstractmethod
    @shared
    def distance(self, mean, progress=0):
        """Signed distance of a mean to the task's next acceptance (negative inside).

        {task_mean}
        """

    @shared
    def lower_bound(self, mean, progress=0):
        """A lower bound of the path length from ``mean`` to acceptance.

        {task_mean}
        """
        return max(self.distance(mean, progress), 0.0)

    @abstractmethod
    @shared
    def target(self, progress=0):
        """The region to bias samples toward in ``progress`` (workspace coordinates).

        {progress}

        Returns
        -------
        Polytope
        """

    @abstractmethod
    def satisfied(self, positions):
        """Whether simulated rollouts did what the task asks.

        Parameters
        ----------
        positions : ndarray, shape (r, N, d)
            Workspace positions of ``r`` rollouts on the ``N`` fine steps of the plan.

        Returns
        -------
        ndarray of bool, shape (r,)
        """

    #: How many trailing fine steps of the positions :meth:`satisfied` reads (None: all).
    horizon = None

    @abstractmethod
    def to_dict(self):
        """The task as plain data (:func:`task_from_dict`).

        Returns
        -------
        dict
        """


class ReachGoal(Task):
    """Reach the goal, keeping every constraint on the way: progress 1 at a measurement
    time where the goal test holds, else 0 (a plan ends where it is accepted).

    Parameters
    ----------
    goal : Polytope
        The goal region (workspace coordinates).
    position : sequence of int
        The state indices of the workspace coordinates.
    p_safe : float
        The goal test's risk bound.

    Attributes
    ----------
    test : GoalTest
        ``P(x ∈ X_goal) ≥ 1 − P_safe`` (Boole over the goal's faces).
    """

    kind = "reach"
    horizon = 1

    def __init__(self, goal, position, p_safe):
        self.goal = goal
        self.position = list(position)
        self.test = GoalTest(goal, position, p_safe)
        self._H, self._g = goal.unit_faces

    def start(self, mean, Sigma, Lambda):
        return 1 if self.test(mean, Sigma, Lambda) else 0

    def advance(self, progress, t, mean, Sigma, Lambda):
        # where the belief is now decides: a plan is accepted where it ends in the goal
        return 1 if self.test(mean, Sigma, Lambda) else 0

    def accepting(self, progress):
        return progress == 1

    @shared
    def comparable(self, progresses, progress):
        """Always: acceptance is monotone in the covariance at one mean, so a node that
        dominates another reaches the goal wherever it does (to the order's tolerance).

        {progresses}
        """
        return np.ones(np.shape(progresses), dtype=bool)

    def distance(self, mean, progress=0):
        return self.test.distance(mean)

    def target(self, progress=0):
        return self.goal

    def satisfied(self, positions):
        """Whether each rollout's final position lies in the goal.

        Parameters
        ----------
        positions : ndarray, shape (r, N, d)
            Workspace positions of the rollouts (the last is read).

        Returns
        -------
        ndarray of bool, shape (r,)
        """
        last = positions[:, -1]
        return (last @ self._H.T <= self._g).all(axis=1)

    def to_dict(self):
        return {"kind": self.kind}

    def __repr__(self):
        return f"ReachGoal({self.goal!r})"


#: The kinds of task by name.
TASKS = {ReachGoal.kind: ReachGoal}


def task_from_dict(data, goal, position, p_safe):
    """The task of :meth:`Task.to_dict` for a problem's goal, positions and ``P_safe``.

    Parameters
    ----------
    data : dict or None
        The task's data; None: reach the goal.
    goal : Polytope
        The problem's goal.
    position : sequence of int
        Workspace state indices.
    p_safe : float
        The risk bound.

    Returns
    -------
    Task
    """
    kind = "reach" if data is None else data.get("kind")
    if kind not in TASKS:
        raise ArgumentError(f"task kind must be one of {sorted(TASKS)}; got {kind!r}.", "task")
    return ReachGoal(goal, position, p_safe)
