"""The belief-model interface: everything that differs between belief models."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from .._docs import shared
from ..errors import ArgumentError, ArgumentTypeError
from ..problem import Problem
from ..settings import CheckSettings
from ._check import NO_GAIN, VALID, CheckResult, Passage
from ._online import Controller
from ._order import BeliefMetric, loewner_orders

__all__ = ["BeliefModel", "CAPABILITIES"]



#: What a belief model can do (:attr:`BeliefModel.capabilities`), declared as data: callers
#: ask :meth:`BeliefModel.can` and never probe for methods or compare mode names. Each maps
#: to what it is, as error messages name it.
CAPABILITIES = {
    "certify": "a certified check (certify_interval, certification_flow: sg.certify)",
    "refine": "a belief affine in the controls, exactly or linearised about a plan, "
              "with its covariances held (affine_belief: sg.refine)",
    "connect": "exact connections between two means (steering(...).connect: RRBT)",
    "affine_mean": "a mean exactly affine in the controls, an LTI model's (the deterministic "
                   "STL baseline, sg.baselines.stl_milp)",
    "gain_choice": "a choice of feedback gains per edge (CheckSettings(gains=...))",
    "designs_gains": "a gain designed on every interval (it takes no gain)",
    "held_feedback": "a feedback computed at each measurement and held until the next",
    "true_schedule": "a closed loop that measures where each rollout truly is "
                     "(montecarlo schedule='true')",
    "reference": "a numpy reference of its check on its grid (reference, taus)",
}

@shared
class BeliefModel(ABC):
    """A belief model of a problem: how beliefs evolve, are checked, steered, compared and
    executed.

    A model owns everything that differs between models (continuous-time or discrete-time
    checks, LTI or linearised, one gain or several, measured everywhere or in regions): the
    feedback gain(s), the nominal over one or several intervals, the steering control toward
    a sampled point, the interval check (:meth:`check`, a :class:`CheckResult`) and the loop
    over intervals that planners and refinement share (:meth:`follow`), the steady state and
    the feasibility checks with their error messages, the belief along a plan, the
    interval's cost pieces, the distance and order between beliefs that the planners use,
    and the closed loop the plan assumes (:meth:`closed_loop`, which Monte Carlo runs).
    :attr:`capabilities` says what else it offers (certificates, refinement, exact
    connections, ...). The planners, :class:`~symgbt.Plan`, :mod:`symgbt.montecarlo`,
    refinement, certificates and :mod:`symgbt.plotting` talk to a model and never ask which
    one it is.

    Subclasses set :attr:`mode`, the name that picks them in ``sg.plan(..., mode=...)``,
    and :attr:`capabilities`.

    {problem}
    backend : {"auto", "jit", "sx"}
        Backend of the compiled interval kernel.
    settings : CheckSettings, optional
        How intervals are checked; the problem's (:attr:`Problem.settings`) by default.

    Attributes
    ----------
    problem : Problem
        The problem.
    settings : CheckSettings
        How the model checks (sub-steps, risk allocation, check kind, barrier rate).
    constraints : Constraints
        Its constraints (order, names and kinds).
    gain : ndarray, shape (m, n)
        The feedback gain of the controller the model assumes (the first of :attr:`gains`).
    gains : ndarray, shape (G, m, n)
        The gains a planner chooses from per edge (``G = 1`` for a fixed gain).
    """

    #: The name of the model (``plan.mode``).
    mode = None
    #: What the model can do: keys of :data:`CAPABILITIES`.
    capabilities = frozenset()
    #: Whether its belief lives on the dense grid (``k m + 1`` points) or at the
    #: measurement times (``k + 1``).
    dense_grid = True

    def __init__(self, problem, backend="auto", settings=None):
        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        settings = problem.settings if settings is None else settings
        if not isinstance(settings, CheckSettings):
            raise ArgumentTypeError(f"settings must be a CheckSettings; got "
                                    f"{type(settings).__name__}.", "settings")
        if settings.check == "certified" and not self.can("certify"):
            raise ArgumentError(f"check must be 'barrier' or 'dense' for the {self.mode!r} "
                                f"belief model {type(self).__name__}, which has no certified "
                                f"check; got 'certified'.", "check")
        self.problem = problem
        self.settings = settings
        self.substeps = settings.substeps
        self.constraints = problem.constraints
        self.quantiles = problem.quantiles
        self.backend = backend
        names, kinds = self.constraints.names, self.constraints.kinds
        self._failures = [CheckResult("constraint", j, names[j], kinds[j])
                          for j in range(len(names))]
        self._no_gain = CheckResult("no_gain", -1, "no stabilising feedback gain", "no_gain")
        self._task_failure = CheckResult("task", -1, "the task's own constraints", "task")

    @classmethod
    def can(cls, capability):
        """Whether the model has a capability (a key of :data:`CAPABILITIES`).

        Parameters
        ----------
        capability : str
            The capability.

        Returns
        -------
        bool
        """
        if capability not in CAPABILITIES:
            raise ArgumentError(f"capability must be one of {sorted(CAPABILITIES)}; got "
                                f"{capability!r}.", "capability")
        return capability in cls.capabilities

    @classmethod
    def require(cls, capability, parameter, what):
        """Raise a clear error unless the model has ``capability``.

        Parameters
        ----------
        capability : str
            The capability needed.
        parameter : str
            The parameter to name in the error.
        what : str
            What needs it (for the message).
        """
        if not cls.can(capability):
            raise ArgumentError(f"{parameter} must be of a belief model with "
                                f"{CAPABILITIES[capability].split(' (')[0]} for {what}; the "
                                f"{cls.mode!r} model {cls.__name__} has none.", parameter)

    @property
    def kinds(self):
        """The kind of each constraint (``"obstacle"``, ``"workspace"``, ..., ``"control"``)."""
        return self.constraints.kinds

    @property
    def rejection_kinds(self):
        """The kinds a check can fail by: the constraints', ``"no_gain"`` for a model that
        designs its gains, and ``"task"`` for a task with constraints of its own."""
        kinds = list(dict.fromkeys(self.kinds))
        return kinds + (["no_gain"] if self.can("designs_gains") else []) + (
            ["task"] if self.problem.task.dense else [])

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
    def prepare(self, many=False):
        """Build what the checks need (a compiled kernel, say) before a search starts its clock.

        A model builds it on the first :meth:`check` otherwise.

        Parameters
        ----------
        many : bool
            Also what :meth:`follow_many` needs (a planner that calls it, before its clock).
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
            distance the mean can move in one edge of ``max_steps`` intervals. A model with
            the ``"connect"`` capability gives a steering with ``connect(mean, target)``,
            returning one control per interval, shape ``(k, m)``, or None.
        """

    #: How many feedback gains the planner chooses from per edge (:attr:`gains`).
    n_gains = 1

    @shared
    def check(self, mean, Sigma, Lambda, u, gain=0, keep_end=False):
        """Check one measurement interval from a belief under a nominal control.

        {interval}
        gain : int
            Which of the model's gains feeds back over the interval (``0 .. n_gains − 1``).
        keep_end : bool
            Give the belief at the interval's end also when the interval is invalid (where
            the model computed it: not where no gain exists). Planners leave it off: a
            rejected interval costs no copies.

        Returns
        -------
        CheckResult
            Valid with the belief after the update at the interval's end (copies the caller
            owns), or the violated constraint, or ``"no_gain"``.
        """
        r = self._check(mean, Sigma, Lambda, u, gain)
        if r == VALID:
            x, S, L = self._end
            return CheckResult("valid", -1, None, None, x.copy(), S.copy(), L.copy())
        failure = self._no_gain if r == NO_GAIN else self._failures[r]
        if keep_end and r != NO_GAIN and self._end is not None:
            x, S, L = self._end
            return CheckResult(failure.reason, failure.index, failure.name, failure.kind,
                               x.copy(), S.copy(), L.copy())
        return failure

    def _run_check(self, mean, controls, gain, each):
        """The check of each interval of a run (:meth:`follow`): ``check(i, mean, Sigma,
        Lambda)`` gives :meth:`_check`'s verdict of interval ``i`` from that belief. A model
        may prepare once what the whole run shares (the LTI models: every interval's
        measurement, decided by the nominal); ``each``: one gain per interval."""
        check = self._check
        if each:
            return lambda i, x, S, L: check(x, S, L, controls[i], int(gain[i]))
        return lambda i, x, S, L: check(x, S, L, controls[i], gain)

    def _ends(self, mean, Sigma, Lambda, controls, gain, each):
        """Each interval's end belief ``(mean, Sigma, Lambda)`` of a run in turn, checked;
        at the first that fails, its failure instead, and no more (:meth:`follow`'s
        intervals). A model may run them all at once (the LTI models: the kernel's compiled
        run); the beliefs and the failure are those of the checks one by one."""
        check = self._run_check(mean, controls, gain, each)  # no result object per step
        for i in range(len(controls)):
            r = check(i, mean, Sigma, Lambda)
            if r != VALID:
                yield self._no_gain if r == NO_GAIN else self._failures[r]
                return
            x, S, L = self._end
            mean, Sigma, Lambda = x.copy(), S.copy(), L.copy()
            yield mean, Sigma, Lambda

    @abstractmethod
    def _check(self, mean, Sigma, Lambda, u, gain):
        """The check's verdict: :data:`VALID` (then ``self._end`` holds views of the belief
        after the update, which the next check overwrites), the index of the violated
        constraint, or :data:`NO_GAIN`."""

    def follow(self, mean, Sigma, Lambda, controls, gain=0, task=None, progress=None,
               t0=0.0, stop_on_accept=True):
        """Check the intervals of ``controls`` in turn from a belief: the one loop over
        intervals that the planners, refinement and certificates share.

        Stops at the first invalid interval (the model's check, or a task with constraints
        of its own, :attr:`symgbt.tasks.Task.dense`, on :meth:`interval_grid`), or where the
        task accepts.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the first interval's start.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances there.
        controls : sequence of ndarray, shape (m,)
            One nominal control per interval.
        gain : int or sequence of int
            Which of the model's gains feeds back: one for every interval, or one each.
        task : Task, optional
            Advanced at every measurement time (:meth:`symgbt.tasks.Task.advance`).
        progress : object, optional
            The task's progress at the start.
        t0 : float
            Time of the first interval's start (for the task).
        stop_on_accept : bool
            Stop where the task accepts (a planner's edge), or follow every interval (a whole
            plan).

        Returns
        -------
        Passage
        """
        beliefs = [(mean, Sigma, Lambda)]
        failure, reached = None, False
        dense = task is not None and task.dense
        if task is not None:
            advance, accepting, dt = task.advance, task.accepting, self.problem.system.dt
            t0 = float(t0)
        each = type(gain) is not int and np.ndim(gain) > 0
        for i, end in enumerate(self._ends(mean, Sigma, Lambda, controls, gain, each)):
            if type(end) is not tuple:           # the failure of interval i
                failure = end
                break
            if dense:
                g = int(gain[i]) if each else gain
                after = task.advance_grid(progress, t0 + i * dt,
                                          self.interval_grid(*beliefs[-1], controls[i], g))
                if after == task.VIOLATED:
                    failure = self._task_failure
                    break
                progress = after
            beliefs.append(end)
            if task is not None:
                if not dense:
                    progress = advance(progress, t0 + (i + 1) * dt, *end)
                if accepting(progress) and stop_on_accept:
                    reached = True
                    break
        if task is not None and failure is None and not reached and accepting(progress):
            reached = True
        return Passage(beliefs, failure, progress, reached)

    def follow_many(self, mean, Sigma, Lambda, runs, gains):
        """Follow several runs from one belief, each as :meth:`follow` without a task (the
        edges out of one vertex of RRBT). A model may check the runs' intervals side by
        side; the passages are those :meth:`follow` gives, run by run.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean where every run starts.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances there.
        runs : sequence of ndarray, shape (k_i, m)
            Each run's nominal controls, one per interval.
        gains : sequence of int
            Each run's gain (one for all its intervals).

        Returns
        -------
        list of Passage
        """
        return [self.follow(mean, Sigma, Lambda, U, g) for U, g in zip(runs, gains)]

    @abstractmethod
    @shared
    def interval_length(self, mean, u):
        """Length of the nominal path in the workspace over one interval.

        {mean_u}

        Returns
        -------
        float
        """

    def interval_lengths(self, means, u):
        """The length of the nominal path over each interval of a run under one control,
        from each of ``means`` (:meth:`interval_length` of each; a model whose length does
        not depend on the mean computes it once).

        Parameters
        ----------
        means : sequence of ndarray, shape (n,)
            The mean at each interval's start.
        u : ndarray, shape (m,)
            The run's nominal control.

        Returns
        -------
        list of float
        """
        return [self.interval_length(x, u) for x in means]

    @abstractmethod
    @shared
    def interval_grid(self, mean, Sigma, Lambda, u, gain=0):
        """The belief at the points the check of one interval evaluates, with the rates its
        barrier condition reads (:class:`IntervalGrid`).

        {interval}
        gain : int
            Which of the model's gains.

        Returns
        -------
        IntervalGrid
        """

    @shared
    def end_belief(self, mean, Sigma, Lambda, u, gain=0):
        """The belief after the update at the end of one interval, whether or not it is
        valid.

        {interval}
        gain : int
            Which of the model's gains.

        Returns
        -------
        mean, Sigma, Lambda : ndarray
        """
        out = self.reference(mean, Sigma, Lambda, u, gain=gain)
        return out.mean, out.Sigma, out.Lambda

    @abstractmethod
    @shared
    def end_noise(self, mean, u):
        """The measurement covariance at the end of an interval (None: no measurement).

        {mean_u}

        Returns
        -------
        ndarray or None
        """

    @abstractmethod
    def schedule(self, controls):
        """The measurements of a plan at ``t_1 .. t_k``, decided by its nominal.

        Parameters
        ----------
        controls : array_like, shape (k, m)
            Nominal controls from the problem's start.

        Returns
        -------
        Schedule or None
            None when the problem has no sensing regions (the system's ``R`` everywhere).
        """

    # ---------------------------------------------------------------- beliefs compared
    def metric(self, key_index, sample_cov):
        """The distance between a node's belief and a sampled belief the planners use for
        their nearest neighbour: Wasserstein-2 between ``N(x̄, Σ + Λ)`` and
        ``N(s, S_s)`` on the sampled coordinates (:class:`BeliefMetric`).

        Parameters
        ----------
        key_index : array_like of int
            The sampled state indices.
        sample_cov : ndarray, shape (ns, ns)
            The sample's covariance.

        Returns
        -------
        BeliefMetric
        """
        return BeliefMetric(key_index, sample_cov)

    #: The order between covariances that the planners' dominance uses
    #: (``covariance_order(covs, cov, tol) -> (over, under)``): the Loewner order,
    #: :func:`loewner_orders` (the planners compile it for small covariances).
    covariance_order = staticmethod(loewner_orders)

    # ---------------------------------------------------------------- optional pieces
    @shared
    def reference(self, mean, Sigma, Lambda, u, risk=None, gain=0):
        """The interval of :meth:`check` by the numpy reference on the model's grid
        (capability ``"dense_reference"``).

        {interval}
        risk : {"uniform", "tight"}, optional
            The settings' allocation by default; ``"tight"`` adds each constraint's
            capacity and the risk needed per grid point.
        gain : int
            Which of the model's gains.

        Returns
        -------
        IntervalOutput
        """
        self.require("dense_reference", "plan", "the barrier values on its grid")

    @property
    def taus(self):
        """The times of the check's grid in one interval."""
        return np.linspace(0.0, self.problem.system.dt, self.substeps + 1)

    @shared
    def certify_interval(self, mean, Sigma, Lambda, u):
        """Certified lower bounds of every constraint over one interval (capability
        ``"certify"``).

        {interval}

        Returns
        -------
        CertifiedOutput
            Per sub-interval of the settings' grid, a lower bound of each ``h_j`` over it
            (and with ``risk="tight"`` an upper bound of the total risk needed there).
        """
        self.require("certify", "plan", "a certificate")

    @classmethod
    def certificate_settings(cls, settings):
        """The settings a certificate of the model's plans proves with (capability
        ``"certify"``): the plan's own by default.

        Parameters
        ----------
        settings : CheckSettings
            The plan's settings.

        Returns
        -------
        CheckSettings
        """
        cls.require("certify", "plan", "a certificate")
        return settings

    def certification_flow(self):
        """The model's belief between the grid points of one interval, for certificates
        (capability ``"certify"``).

        Returns
        -------
        CertificationFlow
        """
        self.require("certify", "plan", "a certificate")

    def affine_belief(self, n_intervals, schedule=None, gains=None, controls=None):
        """The belief of an ``n_intervals``-interval plan from the start, affine in its
        controls (capability ``"refine"``, for convex refinement): exact for an LTI model,
        the linearisation about ``controls`` for a nonlinear robot.

        The covariances are held: with sensing regions the plan's schedule is given (a
        program around it is valid for plans that keep it), and a nonlinear robot's are
        those of ``controls``; the model's own check accepts or rejects every candidate.

        Parameters
        ----------
        n_intervals : int
            ``k``.
        schedule : Schedule, optional
            The measurement of each interval (required with sensing regions).
        gains : array_like of int, shape (k,), optional
            The gain index of each interval; 0 by default.
        controls : ndarray, shape (k, m), optional
            The plan linearised about (required by a model whose map is not exact).

        Returns
        -------
        AffineBelief
        """
        self.require("refine", "plan", "a convex refinement")

    def _affine_noises(self, n_intervals, schedule):
        """The measurement of each interval of :meth:`affine_belief` (the schedule's)."""
        if self.sensing is not None and schedule is None:
            raise ArgumentError("schedule must be the plan's measurements (model.schedule("
                                "controls)) for a problem with sensing regions: where the robot "
                                "measures decides the covariances; got None.", "schedule")
        if schedule is not None and len(schedule) != n_intervals:
            raise ArgumentError(f"schedule must hold {n_intervals} measurements; got "
                                f"{len(schedule)}.", "schedule")
        return [self.system.R] * n_intervals if schedule is None else schedule.noises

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

    def _gain_indices(self, gains, k):
        """The gain index of each of ``k`` intervals (zeros for a fixed gain)."""
        if gains is None:
            return np.zeros(k, dtype=np.int64)
        g = np.asarray(gains, dtype=np.int64).reshape(-1)
        if g.shape != (k,) or g.min(initial=0) < 0 or g.max(initial=0) >= self.n_gains:
            raise ArgumentError(f"gains must hold one index in 0 .. {self.n_gains - 1} per "
                                f"interval ({k}); got {np.asarray(gains).tolist()!r}.", "gains")
        return g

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
        system : LinearSystem or NonlinearSystem
            The system.
        gain : array_like, shape (m, n)
            The feedback gain.

        Returns
        -------
        object
            With ``system``, ``K``, ``propagate`` and ``flow``.
        """

    @classmethod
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
        return n_intervals * substeps + 1 if cls.dense_grid else n_intervals + 1

    @classmethod
    @abstractmethod
    @shared
    def dense_means(cls, plan):
        """The nominal means of a plan on its dense grid (``k m + 1`` points).

        {model_plan}

        Returns
        -------
        ndarray, shape (k m + 1, n)
        """

    # ---------------------------------------------------------------- closed loop
    @abstractmethod
    @shared
    def closed_loop(self, plan, fine_steps, true_schedule=False):
        """The true closed loop the plan assumes: the system's SDE, its sensor, the robot's
        filter and the model's controller, for Monte Carlo (:mod:`symgbt.montecarlo` only
        runs it).

        {model_plan}
        fine_steps : int
            Fine steps per measurement interval.
        true_schedule : bool
            Measure where each rollout truly is (capability ``"true_schedule"``) rather than
            by the plan's schedule.

        Returns
        -------
        ClosedLoop
            ``run(noise, tally)`` simulates a chunk of rollouts (see
            :class:`symgbt.models.ClosedLoop`).
        """

    # ---------------------------------------------------------------- online
    @shared
    def controller(self, plan, estimate=None, fine_steps=None):
        """The plan's controller online: its feedback on the robot's filter, one call at a
        time (:class:`symgbt.models.Controller`; what :class:`symgbt.Executor` runs).

        {model_plan}
        estimate : GaussianBelief, optional
            The robot's estimate at the plan's start (its mean) and the filter's covariance
            (its ``Sigma``); the problem's start by default.
        fine_steps : int, optional
            Steps ``M`` per measurement interval of the nonlinear filter's prediction
            (``4 m`` by default, as Monte Carlo's).

        Returns
        -------
        Controller
        """
        b = self.problem.start if estimate is None else estimate
        return self.plan_controller(plan, b, fine_steps)

    @classmethod
    def plan_controller(cls, plan, estimate, fine_steps=None):
        """:meth:`controller` without a problem (the class's: nothing of a model's problem
        is needed).

        Parameters
        ----------
        plan : Plan
            A plan of the model.
        estimate : GaussianBelief
            The robot's estimate at the plan's start and its filter's covariance.
        fine_steps : int, optional
            As for :meth:`controller`.

        Returns
        -------
        Controller
        """
        fine = 4 * plan.substeps if fine_steps is None else int(fine_steps)
        return Controller(plan, cls._filter(plan.system, plan.system.dt / fine),
                          cls.dense_means(plan), cls.can("held_feedback"), estimate.mean,
                          estimate.Sigma)

    @classmethod
    @abstractmethod
    def plant(cls, system, step):
        """The true system the model assumes (its SDE and sensor), driven with the control
        held between calls (:class:`symgbt.models.LinearPlant` or
        :class:`~symgbt.models.NonlinearPlant`; what :func:`symgbt.execute` flies).

        Parameters
        ----------
        system : LinearSystem or NonlinearSystem
            The system.
        step : float
            Longest step of a nonlinear SDE's integration (Monte Carlo's ``Δt / 4m``).

        Returns
        -------
        LinearPlant or NonlinearPlant
        """

    def __repr__(self):
        return f"{type(self).__name__}({self.problem!r})"
