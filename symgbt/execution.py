"""Executing a plan: its filter and feedback online, replanning when the world or the belief
says so, and the true system flown by them.

:class:`Executor` is the plan's controller for a user's robot or simulator, one call at a
time: :meth:`Executor.control` gives the control to apply now, :meth:`Executor.measure`
updates the robot's filter, :meth:`Executor.reveal` adds an obstacle learnt now. The
controller and the filter are the plan's belief model's (:meth:`BeliefModel.controller`:
the Kalman filter or the robot's EKF predicting with the control applied, the plan's
feedback on its estimate, held where the model holds it).

**Replanning** (:class:`Replanning`) is decided at the measurement times of the plan being
flown, after the update, on the robot's current belief ``N(x̂, P)``:

* ``"revealed"``: an obstacle revealed since the last one and the rest of the plan, followed
  from the current belief, is no longer valid;
* ``"goal"``: the plan has ended and its goal test fails on the current belief;
* ``"tube"``: the estimate has left the plan's tube, ``dᵀ Λ(t)⁺ d > χ²_n(tube)`` for the
  deviation ``d = wrap(x̂ − x̌(t))`` of the estimate from the nominal and the covariance
  ``Λ(t)`` the plan expected of it (the tube has probability ``tube`` under the plan);
* ``"control"``: the control the feedback gives now lies outside ``U``;
* ``"period"``: ``period`` seconds have passed since the plan was adopted.

The first that holds is the reason. A replan plans from the current belief (mean ``x̂``, ``Σ
= P``, ``Λ = 0``: the estimate is known now) and time, with the problem's obstacles and
those revealed, warm started with the rest of the current plan as the tree's first branch
(the rest re-anchored: its controls corrected by the feedback along the mean they steer from
the estimate, back to the plan's nominal, within the range of the plan's own controls; then
half corrected, then as it was, for when the feedback's correction is what left ``U``; a
rest still valid from there is a solution at once), within ``time_limit``. Planning is
synchronous: the new plan starts at the measurement time that triggered it (its latency is
recorded, not flown). A solved plan is adopted; an approximate one (safe, ending short of
the goal, where the goal trigger replans again) when the current plan is no longer valid (a
revealed obstacle across it, a control outside ``U`` now) or has ended short of the goal and
the new one ends nearer; otherwise the current plan is kept and the trigger is tried again
at the next measurement. Every attempt is recorded (:class:`Replan`). Replanning needs the
"reach the goal" task (a temporal task's deadlines would have to be shifted by the time
flown and its progress carried: not offered).

**Measurements**: ``None`` is no measurement; a measurement of the wrong shape is an error;
one with NaN or inf is rejected with a warning and treated as missing; one whose normalised
innovation squared exceeds ``χ²_p(gate)`` is an outlier, reported (:attr:`Executor.outliers`,
a logged warning) and not used.

:func:`execute` flies a plan on the true system its model assumes (the SDE and sensor of
Monte Carlo, :meth:`BeliefModel.plant`) with an executor, the controller called at every
fine step and measured at every measurement time (where the true position has a sensor,
with sensing regions), and returns a :class:`Run`.
"""

from __future__ import annotations

import copy
import logging
import math
import numbers
import time
import warnings

import numpy as np
from scipy.stats import chi2

from . import models, planners
from ._docs import shared
from ._linalg import sqrt_psd
from ._validation import (
    as_bool,
    as_count,
    as_covariance,
    as_positive,
    as_probability,
    as_seed,
    check_names,
)
from .belief import GaussianBelief
from .errors import ArgumentError, ArgumentTypeError, DimensionError, SymgbtError
from .geometry import Polytope
from .plan import Plan, PlanStatus
from .problem import Problem
from .tasks import ReachGoal

__all__ = ["Executor", "Replanning", "Replan", "Run", "execute", "REASONS"]

log = logging.getLogger("symgbt")

#: The reasons to replan, in the order they are tried.
REASONS = ("revealed", "goal", "tube", "control", "period")

_TOL = 1e-9


class Replanning:
    """When and how an :class:`Executor` plans again (see :mod:`symgbt.execution`).

    Parameters
    ----------
    tube : float or None
        Probability of the plan's tube of the estimate around the nominal, in (0, 1); the
        estimate leaving it triggers a replan. None: no tube trigger.
    control : bool
        Replan when the feedback's control at a measurement lies outside ``U``.
    revealed : bool
        Replan when a revealed obstacle makes the rest of the plan invalid.
    goal : bool
        Replan when the plan ends without its goal test holding on the current belief.
    period : float or None
        Replan every ``period`` seconds (rounded up to measurement times). None: never.
    planner : str or TreePlanner
        The planner, by name (then ``params`` are its parameters) or as an instance.
    time_limit : float
        Wall-clock budget of one replan, seconds.
    warm : bool
        Warm start each replan with the rest of the current plan.
    max_replans : int
        Most replans of one execution (attempts that failed count).
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Randomness of the replans' searches.
    **params
        Planner parameters (only with a planner given by name).
    """

    def __init__(self, tube=0.999, control=True, revealed=True, goal=True, period=None,
                 planner="rrt", time_limit=1.0, warm=True, max_replans=20, seed=0,
                 **params):
        self.tube = None if tube is None else as_probability("tube", tube)
        self.control, self.revealed = as_bool("control", control), as_bool("revealed", revealed)
        self.goal, self.warm = as_bool("goal", goal), as_bool("warm", warm)
        self.period = None if period is None else as_positive("period", period)
        if isinstance(planner, planners.Planner):
            if params:
                raise ArgumentTypeError(f"params must be empty when planner is an instance; "
                                        f"got {sorted(params)}.", "params")
            self.planner = planner
        else:
            self.planner = planners.planner(planner, **params)
        self.time_limit = as_positive("time_limit", time_limit)
        self.max_replans = as_count("max_replans", max_replans)
        self.seed = as_seed("seed", seed)

    @classmethod
    def of(cls, replan):
        """``replan`` as replanning settings: True the defaults, False or None none.

        Parameters
        ----------
        replan : bool, None or Replanning
            What a user gave.

        Returns
        -------
        Replanning or None
        """
        if replan is None or replan is False:
            return None
        if replan is True:
            return cls()
        if isinstance(replan, cls):
            return replan
        raise ArgumentTypeError(f"replan must be a bool, None or a Replanning; got "
                                f"{type(replan).__name__}.", "replan")

    def __repr__(self):
        return (f"Replanning(tube={self.tube}, control={self.control}, "
                f"revealed={self.revealed}, goal={self.goal}, period={self.period}, "
                f"planner={self.planner.name!r}, time_limit={self.time_limit:g})")


class Replan:
    """One replanning attempt of an :class:`Executor`.

    Parameters
    ----------
    time, reason, seconds, status, cost, adopted, warm_intervals, message : object
        As the attributes.

    Attributes
    ----------
    time : float
        When it was triggered (a measurement time of the plan flown).
    reason : str
        One of :data:`REASONS`.
    seconds : float
        Wall-clock time from the trigger to the new plan (or to giving up).
    status : str
        The planner's status (:class:`~symgbt.PlanStatus` value), or ``"invalid_start"``
        when the current belief is not a valid start.
    cost : float
        The new plan's cost (inf without one).
    adopted : bool
        Whether the executor flies the new plan from :attr:`time`.
    warm_intervals : int
        Intervals of the current plan's rest that entered the new tree (the longest of its
        branches).
    message : str
        What the planner said.
    """

    def __init__(self, time, reason, seconds, status, cost, adopted, warm_intervals,
                 message):
        self.time, self.reason, self.seconds = time, reason, seconds
        self.status, self.cost, self.adopted = status, cost, adopted
        self.warm_intervals, self.message = warm_intervals, message

    def to_dict(self):
        """Plain data."""
        return dict(vars(self))

    def __repr__(self):
        return (f"Replan(t={self.time:g}, {self.reason}, {self.status}, "
                f"{self.seconds * 1e3:.3g} ms, adopted={self.adopted})")


@shared
class Executor:
    """A plan's controller online, replanning when the world or the belief says so (see
    :mod:`symgbt.execution`). Times are seconds from the start of the plan given.

    {problem}
    plan : Plan
        The plan to fly (its belief model decides the filter and the feedback).
    replan : bool or Replanning
        Whether and how to replan (True: :class:`Replanning`'s defaults).
    estimate : GaussianBelief, optional
        The robot's estimate at ``t = 0`` (its mean) and its filter's covariance (its
        ``Sigma``); the problem's start by default.
    gate : float or None
        Probability of the chi-square gate on the normalised innovation squared; a
        measurement beyond it is an outlier, not used. None: no gate.
    fine_steps : int, optional
        Steps per measurement interval of a nonlinear filter's prediction (``4 m``).

    Attributes
    ----------
    plan : Plan
        The plan being flown (a new one after each adopted replan).
    plan_start : float
        When it started.
    problem : Problem
        The problem with the obstacles revealed so far.
    replans : list of Replan
        Every replanning attempt.
    plans : list of (float, Plan)
        Every plan flown and when it started.
    outliers : list of (float, float)
        ``(t, nis)`` of every measurement the gate rejected.
    rejected : list of float
        Times of the measurements rejected as not finite.
    revealed : list of (float, Polytope)
        The obstacles revealed and when.
    t : float
        The latest time the executor was called with.
    """

    def __init__(self, problem, plan, replan=False, estimate=None, gate=0.9999,
                 fine_steps=None):
        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        Plan.judged_on(plan, problem, "the executor flies it in this problem")
        if plan.n_intervals == 0:
            raise ArgumentError("plan must have at least one interval; got an empty plan.",
                                "plan")
        self.replanning = Replanning.of(replan)
        if self.replanning is not None and not isinstance(problem.task, ReachGoal):
            raise ArgumentError(f"replan must be False for a problem with a "
                                f"{type(problem.task).__name__}: replanning needs the "
                                f"'reach the goal' task (a temporal task's deadlines are not "
                                f"shifted); got {replan!r}.", "replan")
        if estimate is None:
            estimate = problem.start
        elif not isinstance(estimate, GaussianBelief):
            raise ArgumentTypeError(f"estimate must be a GaussianBelief; got "
                                    f"{type(estimate).__name__}.", "estimate")
        elif estimate.n != problem.system.n_states:
            raise DimensionError(f"estimate must have {problem.system.n_states} states; got "
                                 f"{estimate.n}.", "estimate")
        self.gate = None if gate is None else as_probability("gate", gate)
        p = problem.system.n_outputs
        self._nis_max = math.inf if self.gate is None else float(chi2.ppf(self.gate, p))
        self.fine_steps = fine_steps
        self.problem = self._base = problem
        self.system = problem.system
        self.dt = problem.system.dt
        self.replans, self.plans, self.outliers, self.rejected, self.revealed = \
            [], [], [], [], []
        self.t = 0.0
        self._pending_reveal = False
        self._rng = None
        if self.replanning is not None:
            seed = self.replanning.seed
            self._rng = seed if isinstance(seed, np.random.Generator) \
                else np.random.default_rng(seed)
            n = problem.system.n_states
            self._tube_max = None if self.replanning.tube is None \
                else float(chi2.ppf(self.replanning.tube, n))
        self._adopt(plan, 0.0, estimate.mean, estimate.Sigma)

    # ---------------------------------------------------------------- state
    @property
    def estimate(self):
        """The robot's belief now: its estimate and the filter's covariance
        (:class:`~symgbt.GaussianBelief`, ``Lambda = 0``)."""
        return GaussianBelief(self._ctl.mean.copy(), self._ctl.P.copy())

    @property
    def mean(self):
        """The robot's estimate now (a copy of the filter's; :attr:`estimate` as a belief)."""
        return self._ctl.mean.copy()

    @property
    def covariance(self):
        """The filter's covariance now (a copy)."""
        return self._ctl.P.copy()

    @property
    def end(self):
        """When the plan being flown ends."""
        return self.plan_start + self._ctl.duration

    @property
    def done(self):
        """Whether the plan has been flown to its end (and no replan continues it)."""
        return self._ended

    # ---------------------------------------------------------------- calls
    def control(self, t):
        """The control to apply from ``t`` until the next call (nominal plus feedback on the
        estimate predicted to ``t``).

        Parameters
        ----------
        t : float
            Now; not before the previous call, not after the plan's end (:attr:`end`).

        Returns
        -------
        ndarray, shape (m,)
        """
        t = self._time("t", t)
        if t > self.end + _TOL * max(1.0, self.end):
            raise ArgumentError(f"t must not pass the end of the plan being flown "
                                f"(t = {self.end:g}; done = {self.done}); got {t:g}.", "t")
        self.t = t
        return self._ctl.control(t - self.plan_start).copy()

    def apply(self, t, u):
        """Another control applied from ``t`` (a user's, not :meth:`control`'s): the filter
        predicts with it until the next call.

        Parameters
        ----------
        t : float
            Now; not before the previous call.
        u : array_like, shape (m,)
            The control applied.
        """
        m = self.system.n_controls
        u = np.asarray(u, dtype=float)
        if u.shape != (m,) or not np.all(np.isfinite(u)):
            raise DimensionError(f"u must be a finite control of shape ({m},); got "
                                 f"{u.tolist()!r}.", "u")
        self.advance(t)
        self._ctl.u = u.copy()

    def measure(self, t, z, R=None):
        """A measurement taken at ``t``: the filter's update, then, at a measurement time of
        the plan, the replanning triggers.

        Parameters
        ----------
        t : float
            When it was taken; not before the previous call.
        z : array_like, shape (p,) or None
            The measurement; None for none.
        R : array_like, shape (p, p), optional
            Its noise covariance; by default the sensor's where the estimate is (the
            problem's sensing regions) or the system's ``R``.

        Returns
        -------
        bool
            Whether the measurement was used (not missing, finite, inside the gate).
        """
        t = self._time("t", t)
        self.t = t
        used = False
        if z is not None:
            p = self.system.n_outputs
            z = np.asarray(z, dtype=float)
            if z.shape != (p,):
                raise DimensionError(f"z must have shape ({p},); got shape {z.shape}.", "z")
            if not np.all(np.isfinite(z)):
                warnings.warn(f"measurement at t = {t:g} is not finite ({z.tolist()}); "
                              f"treated as missing.", RuntimeWarning, stacklevel=2)
                self.rejected.append(t)
            else:
                R = self._noise(R)
                if R is not None:
                    nis, used = self._ctl.update(t - self.plan_start, z, R, self._nis_max)
                    if not used:
                        self.outliers.append((t, nis))
                        log.warning("measurement at t = %g is an outlier (NIS %.3g > %.3g); "
                                    "not used", t, nis, self._nis_max)
        self._ctl.advance(t - self.plan_start)
        tau = t - self.plan_start
        k = tau / self.dt
        if abs(k - round(k)) <= 1e-6 and round(k) >= 1:
            self._at_measurement(t, int(round(k)))
        return used

    def advance(self, t):
        """Predict the filter to ``t`` with the control applied (nothing else changes).

        Parameters
        ----------
        t : float
            Now; not before the previous call.
        """
        t = self._time("t", t)
        self.t = t
        self._ctl.advance(t - self.plan_start)

    def reveal(self, polytope):
        """An obstacle learnt now: kept from here on (and the rest of the plan checked
        against it at the next measurement time).

        Parameters
        ----------
        polytope : Polytope
            The obstacle, in the workspace's coordinates.
        """
        if not isinstance(polytope, Polytope):
            raise ArgumentTypeError(f"polytope must be a Polytope; got "
                                    f"{type(polytope).__name__}.", "polytope")
        d = len(self.system.position)
        if polytope.dim != d:
            raise DimensionError(f"polytope must have dimension {d} (the workspace's); got "
                                 f"{polytope.dim}.", "polytope")
        self.revealed.append((self.t, polytope))
        self._pending_reveal = True
        try:
            self.problem = self._problem_now()
        except SymgbtError as exc:     # the belief now violates it: the rest is invalid
            log.warning("revealed obstacle %r: %s", polytope, exc)

    # ---------------------------------------------------------------- inside
    def _time(self, name, t):
        if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(t):
            raise ArgumentError(f"{name} must be a finite time in seconds; got {t!r}.", name)
        t = float(t)
        if t < self.t - _TOL * max(1.0, self.t):
            raise ArgumentError(f"{name} must not go back in time (the last call was at "
                                f"t = {self.t:g}); got {t:g}.", name)
        return max(t, self.t)

    def _noise(self, R):
        s = self.system
        if R is not None:
            return as_covariance("R", R, n=s.n_outputs, definite=True)
        sensing = self.problem.sensing
        if sensing is None:
            return s.R
        R = sensing.noise(int(sensing.sensor(self._ctl.mean[list(s.position)])))
        return s.R if R is None else R

    def _problem_now(self, start=None):
        """The problem with the obstacles revealed, from ``start`` (the current belief)."""
        start = GaussianBelief(self._ctl.mean, self._ctl.P) if start is None else start
        return self._base.replace(start=start, obstacles=list(self._base.obstacles)
                                  + [p for _, p in self.revealed])

    def _adopt(self, plan, t, mean, P):
        self.plan, self.plan_start = plan, t
        self._ctl = models.model_class(plan.mode, plan.system).plan_controller(
            plan, GaussianBelief(mean, P), self.fine_steps)
        self.plans.append((t, plan))
        self._ended = False

    def _at_measurement(self, t, k):
        """At ``t_k`` of the plan flown, after its update: replan when a trigger holds."""
        last = k >= self.plan.n_intervals
        reason = self._trigger(t, k, last) if self.replanning is not None else None
        if reason is not None and len(self.replans) < self.replanning.max_replans:
            self._replan(t, k, reason)
            if self.replans[-1].adopted:
                return
        if last:
            self._ended = True

    def _trigger(self, t, k, last):
        rp, ctl = self.replanning, self._ctl
        tau = t - self.plan_start
        if self._pending_reveal:
            self._pending_reveal = False
            if rp.revealed and not last and not self._rest_valid(k):
                return "revealed"
        if last:
            if rp.goal:
                task = self.problem.task
                x, P = ctl.mean, ctl.P
                if not task.accepting(task.start(x, P, np.zeros_like(P))):
                    return "goal"
            return None
        if self._tube_max is not None:
            d = ctl.deviation(tau)
            Lam = self.plan.belief.Lambda[k * self.plan.belief.stride]
            w, V = np.linalg.eigh(Lam)
            keep = w > 1e-12 * max(w.max(initial=0.0), 1e-300)
            if keep.any():
                y = V[:, keep].T @ d
                if float(y @ (y / w[keep])) > self._tube_max:
                    return "tube"
        if rp.control:
            u = ctl.law(tau)
            if self.problem.constraints.control_violations(u[None])[0]:
                return "control"
        if rp.period is not None and t - self.plan_start >= rp.period - _TOL:
            return "period"
        return None

    def _rest_valid(self, k):
        """Whether the rest of the plan, followed from the current belief, is valid in the
        problem as it is now."""
        try:
            model = models.plan_model(self._problem_now(), self.plan)[0]
        except SymgbtError:
            return False
        x, P = self._ctl.mean, self._ctl.P
        run = model.follow(x, P, np.zeros_like(P), self.plan.controls[k:], 0,
                           stop_on_accept=False)
        return run.failure is None

    def _take_partial(self, reason, plan):
        """Whether an approximate plan (safe, ending short of the goal) replaces the current
        one: when that is no longer valid (a revealed obstacle across it, a control outside
        ``U`` now), or has ended (the goal missed) and the new one ends nearer the goal."""
        if reason in ("revealed", "control"):
            return True
        if reason == "goal":
            task = self.problem.task
            return task.distance(plan.belief.means[-1]) < task.distance(self._ctl.mean)
        return False

    def _replan(self, t, k, reason):
        rp, ctl = self.replanning, self._ctl
        t0 = time.perf_counter()
        x, P = ctl.mean.copy(), ctl.P.copy()
        # the rest re-anchored, half re-anchored, and as it was (a full correction may leave
        # the room the check needs when the feedback is what triggered)
        rest = [ctl.rest(k, share) for share in (1.0, 0.5, 0.0)] if rp.warm else None
        warm_intervals, cost, msg = 0, math.inf, ""
        try:
            problem = self._problem_now(GaussianBelief(x, P))
        except SymgbtError as exc:
            status, plan, msg = "invalid_start", None, str(exc)
        else:
            result = rp.planner.solve(problem, mode=self.plan.mode, seed=self._rng,
                                      time_limit=rp.time_limit, warm_start=rest)
            status, plan, msg = result.status.value, result.plan, result.message
            cost = result.cost
            warm_intervals = max(result.stats.get("warm_intervals", []), default=0)
        seconds = time.perf_counter() - t0
        adopt = plan is not None and plan.n_intervals > 0 and (
            status == PlanStatus.SOLVED.value
            or (status == PlanStatus.APPROXIMATE.value and self._take_partial(reason, plan)))
        self.replans.append(Replan(t, reason, seconds, status, cost, adopt, warm_intervals,
                                   msg))
        log.info("replan at t = %g (%s): %s in %.3g s%s", t, reason, status, seconds,
                 "" if adopt else ", kept the current plan")
        if adopt:
            self.problem = problem
            self._adopt(plan, t, x, P)


class Run:
    """One execution of a plan on the true system (:func:`execute`).

    Parameters
    ----------
    **fields
        The attributes, by name.

    Attributes
    ----------
    times : ndarray, shape (N,)
        The fine steps' times.
    states : ndarray, shape (N, n)
        The true states.
    estimates : ndarray, shape (N, n)
        The robot's estimates (after the update at a measurement time).
    covariances : ndarray, shape (N, n, n)
        Its filter's covariances.
    controls : ndarray, shape (N - 1, m)
        The control applied over each fine step.
    measurements : list of (float, ndarray or None)
        Every measurement time and what was measured (None where no sensor was).
    replans : list of Replan
        Every replanning attempt.
    plans : list of (float, Plan)
        Every plan flown and when it started.
    revealed : list of (float, Polytope)
        The obstacles revealed and when.
    collided : bool
        Whether a true state violated a state constraint (an obstacle, including those
        revealed, which were there all along; the workspace; the velocity bounds).
    collided_revealed : bool
        Whether a true position entered a revealed obstacle.
    control_violated : bool
        Whether a control left ``U``.
    reached_goal : bool
        Whether the task holds on the true path (the final position in the goal).
    success : bool
        ``reached_goal`` and neither collided nor violated a control.
    """

    _FIELDS = frozenset({"times", "states", "estimates", "covariances", "controls",
                         "measurements", "replans", "plans", "revealed", "collided",
                         "collided_revealed", "control_violated", "reached_goal", "success"})

    def __init__(self, **fields):
        check_names("Run got unknown fields", fields, self._FIELDS)
        self.__dict__.update(fields)

    @property
    def n_replans(self):
        """Replanning attempts."""
        return len(self.replans)

    def plot(self, problem, ax=None, ellipses=True):
        """Draw the run over its plans (:func:`symgbt.plotting.plot_run`).

        Parameters
        ----------
        problem : Problem
            The problem flown (obstacles, goal, workspace).
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.
        ellipses : bool
            Draw the estimate's 95 % ellipses at the measurement times.

        Returns
        -------
        list of matplotlib artists
        """
        from .plotting import plot_run

        return plot_run(problem, self, ax=ax, ellipses=ellipses)

    def __repr__(self):
        return (f"Run(t_end={self.times[-1]:g}, success={self.success}, "
                f"reached_goal={self.reached_goal}, collided={self.collided}, "
                f"control_violated={self.control_violated}, replans={self.n_replans})")


@shared
def execute(problem, plan, seed=0, replan=False, reveal=(), fine_steps=None, gate=0.9999,
            max_duration=None):
    """Fly ``plan`` on the true system with an :class:`Executor`.

    The true initial state and the robot's estimate are drawn as Monte Carlo draws them
    (``x̂₀ ~ N(x̌₀, Λ₀)``, ``x₀ ~ N(x̂₀, Σ₀)``); the controller is called at every fine step
    ``h = Δt / M`` and its control held over it; at every measurement time the true system
    is measured (where its true position has a sensor, with sensing regions, else nothing)
    and the executor updated. An obstacle of ``reveal`` is revealed to the executor at its
    time, and is in the world all along. The run ends when the executor is done, or at
    ``max_duration``.

    {problem}
    plan : Plan
        The plan.
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Randomness of the run (the replans' searches draw from their own stream).
    replan : bool or Replanning
        Whether and how to replan.
    reveal : sequence of (float, Polytope)
        Obstacles revealed to the executor during the run, and when.
    fine_steps : int, optional
        Fine steps ``M`` per measurement interval, a multiple of the plan's sub-steps
        (``4 m`` by default, as Monte Carlo).
    gate : float or None
        The executor's chi-square gate (:class:`Executor`).
    max_duration : float, optional
        Longest run in seconds (default four times the plan's duration plus ten intervals).

    Returns
    -------
    Run
    """
    events = _reveal_events(reveal, problem)
    fine = plan.fine_steps(fine_steps)
    rng = _generator(seed)
    s = problem.system
    max_duration = 4 * plan.duration + 10 * s.dt if max_duration is None \
        else as_positive("max_duration", max_duration)
    b0 = problem.start
    xh = b0.mean + sqrt_psd(b0.Lambda) @ rng.standard_normal(s.n_states)
    x = xh + sqrt_psd(b0.Sigma) @ rng.standard_normal(s.n_states)
    replanning = Replanning.of(replan)
    if replanning is not None:
        replanning = _with_seed(replanning, rng)
    ex = Executor(problem, plan, replanning, GaussianBelief(xh, b0.Sigma), gate, fine)
    world = problem.replace(obstacles=list(problem.obstacles) + [p for _, p in events]) \
        if events else problem
    cons, sensing = world.constraints, problem.sensing
    plant = models.model_class(plan.mode, s).plant(s, s.dt / fine)
    h = s.dt / fine
    pos = list(s.position)
    times, states, estimates, covs, controls, measurements = [0.0], [x], [xh], \
        [b0.Sigma.copy()], [], []
    pending = list(events)
    i = 0
    while not ex.done and i * h < max_duration - _TOL:
        t = i * h
        while pending and pending[0][0] <= t + _TOL:
            ex.reveal(pending.pop(0)[1])
        u = ex.control(t)
        x = plant.step(x, u, h, rng)
        i += 1
        t = i * h
        if i % fine == 0:
            R = s.R
            if sensing is not None:
                R = sensing.noise(int(sensing.sensor(x[pos])))
            z = None if R is None else plant.observe(x, R, rng)
            measurements.append((t, z))
            ex.measure(t, z, R)
        else:
            ex.advance(t)
        times.append(t)
        states.append(x)
        estimates.append(ex.mean)
        covs.append(ex.covariance)
        controls.append(u)
    states = np.array(states)
    controls = np.array(controls).reshape(-1, s.n_controls)
    collided = bool(any(v.any() for v in cons.state_violations(states).values()))
    ctrl_bad = bool(cons.control_violations(controls).any()) if len(controls) else False
    P = states[:, pos]
    revealed_hit = any(bool(np.any(np.all(P @ poly.H.T <= poly.g, axis=1)))
                       for _, poly in events)
    reached = bool(problem.task.satisfied(states[None][:, :, pos], h)[0])
    return Run(times=np.array(times), states=states, estimates=np.array(estimates),
               covariances=np.array(covs), controls=controls,
               measurements=measurements, replans=ex.replans, plans=ex.plans,
               revealed=ex.revealed, collided=collided, collided_revealed=revealed_hit,
               control_violated=ctrl_bad, reached_goal=reached,
               success=reached and not collided and not ctrl_bad)


def _generator(seed):
    seed = as_seed("seed", seed)
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _with_seed(replanning, rng):
    """The replanning settings with the replans' stream drawn from the run's."""
    out = copy.copy(replanning)
    out.seed = np.random.default_rng(int(rng.integers(2 ** 63)))
    return out


def _reveal_events(reveal, problem):
    """``reveal`` validated and sorted by time."""
    if reveal is None:
        return []
    try:
        events = [tuple(e) for e in reveal]
    except TypeError:
        raise ArgumentTypeError(f"reveal must be a sequence of (time, Polytope) pairs; got "
                                f"{reveal!r}.", "reveal") from None
    d = len(problem.system.position)
    out = []
    for j, e in enumerate(events):
        if len(e) != 2 or not isinstance(e[1], Polytope) or isinstance(e[0], bool) \
                or not isinstance(e[0], numbers.Real) or not math.isfinite(e[0]) or e[0] < 0:
            raise ArgumentError(f"reveal[{j}] must be a pair (time >= 0, Polytope); got "
                                f"{e!r}.", "reveal")
        if e[1].dim != d:
            raise DimensionError(f"reveal[{j}] must be a polytope of dimension {d}; got "
                                 f"{e[1].dim}.", "reveal")
        out.append((float(e[0]), e[1]))
    return sorted(out, key=lambda e: e[0])
