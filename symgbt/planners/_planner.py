"""What every planner shares: its parameters, and a solve around its search.

A planner is its search. :meth:`Planner.solve` does the rest the same way for all of them:
it checks the problem and the arguments, builds the belief model, asks it whether any plan
can exist (``INVALID_GOAL``, ``INVALID_START``), prepares it, hands a :class:`Request` to the
planner's :meth:`Planner._search`, and turns what the search :class:`Found` into a
:class:`~symgbt.PlanResult` whose plan is the model's (:meth:`~symgbt.Plan.from_model`), so
that Monte Carlo, certificates, refinement and the figures apply to any planner's plan.
"""

from __future__ import annotations

import dataclasses
import inspect
import numbers
import time

import numpy as np

from .. import models
from .._docs import shared
from .._validation import as_positive, as_seed, check_names
from ..errors import ArgumentError, ArgumentTypeError, InfeasibleControlError, InvalidGoalError
from ..plan import Plan, PlanResult, PlanStatus
from ..problem import Problem
from .termination import IterationLimit, StopCondition, TimeLimit

__all__ = ["Planner", "Request", "Found", "interval_cost", "run_costs", "target_box",
           "COSTS"]

#: The planners' costs: nominal path length in the workspace, duration, control effort.
COSTS = ("length", "duration", "effort")


def interval_cost(cost, model, mean, u):
    """The cost of one measurement interval from ``mean`` under the nominal ``u``.

    Parameters
    ----------
    cost : {"length", "duration", "effort"}
        Nominal path length in the workspace, the interval's duration ``Δt``, or the
        control effort ``|u|² Δt``.
    model : BeliefModel
        The belief model (its :meth:`~symgbt.models.BeliefModel.interval_length`).
    mean, u : ndarray
        The mean at the interval's start, shape ``(n,)``, and its nominal control, ``(m,)``.

    Returns
    -------
    float
    """
    return run_costs(cost, model, (mean,), u)[0]


def run_costs(cost, model, means, u):
    """The cost of each interval of a run under one nominal control ``u`` (:func:`interval_cost`
    of each), from each of ``means``: a list of floats."""
    if cost == "length":
        return model.interval_lengths(means, u)
    if cost == "duration":
        return [model.system.dt] * len(means)
    return [float(u @ u) * model.system.dt] * len(means)


@dataclasses.dataclass
class Request:
    """What one search is asked: the problem, its prepared model and the budgets.

    Attributes
    ----------
    problem : Problem
    model : BeliefModel
        Built, checked feasible and prepared.
    mode : str
    rng : numpy.random.Generator
        Randomness of the search.
    seed : int or None
        The seed as recorded in the result.
    stop : StopCondition
        When to stop (the planner's default combined with the budgets).
    time_limit : float or None
    callback : callable or None
    callback_every : int
    warm : list of (controls, gains) or None
        The warm starts in the model's terms.
    validated : object
        What the planner's :meth:`Planner._validate` returned.
    setup_started : float
        ``time.perf_counter()`` when the model's construction began.
    """

    problem: Problem
    model: object
    mode: str
    rng: np.random.Generator
    seed: object
    stop: object
    time_limit: object
    callback: object
    callback_every: int
    warm: object
    validated: object
    setup_started: float


@dataclasses.dataclass
class Found:
    """What a search found: the plan's controls (and gains) under ``model``, and how it ended.

    ``cost`` is the search's cost of a solution (the result recomputes it from the plan when
    the status is not ``SOLVED``); ``model`` may differ from the request's (a refinement with
    optimal risks returns its own).
    """

    status: PlanStatus
    controls: np.ndarray
    gains: object
    cost: float
    message: str
    stats: dict
    model: object


def target_box(problem, target):
    """Where a goal-biased sample of a target falls: its box within the workspace and its
    faces (a sample in the box is kept when it lies in the target).

    Parameters
    ----------
    problem : Problem
        The problem (its workspace bounds).
    target : Polytope
        The task's target region.

    Returns
    -------
    lo, span : ndarray, shape (d,)
        The box ``[lo, lo + span]``.
    H, g : ndarray
        The target's unit faces.
    """
    lo, hi = target.intersect(problem.bounds).bounding_box()
    return (lo, hi - lo, *target.unit_faces)


class Planner:
    """Base class of the planners (parameters in the scikit-learn manner).

    Parameters are stored as given and validated by :meth:`solve`; their names and
    defaults are those of the ``__init__`` signatures along the class's bases. Every planner
    has a ``cost`` (``"length"``, ``"duration"`` or ``"effort"``) and a kernel ``backend``.
    """

    name = None

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        # The signature users see: every parameter of the class and its bases.
        params = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
                  for name, default in cls._defaults().items()]
        cls.__signature__ = inspect.Signature(params)

    @classmethod
    def _defaults(cls):
        """Parameter names and defaults, from the ``__init__`` signatures along the MRO."""
        out = {}
        for klass in reversed(cls.__mro__):
            init = vars(klass).get("__init__")
            if init is None or not issubclass(klass, Planner):
                continue
            for p in inspect.signature(init).parameters.values():
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                    out[p.name] = p.default
        return out

    def get_params(self):
        """The planner's parameters as a dict.

        Returns
        -------
        dict
        """
        return {k: getattr(self, k) for k in self._defaults()}

    def set_params(self, **params):
        """Change parameters (validated at the next :meth:`solve`).

        Parameters
        ----------
        **params
            Parameter values by name.

        Returns
        -------
        self
        """
        check_names(f"{type(self).__name__} got unknown parameters", params, self._defaults())
        for k, v in params.items():
            setattr(self, k, v)
        return self

    def __repr__(self):
        defaults = self._defaults()
        changed = {k: v for k, v in self.get_params().items() if not _same(v, defaults[k])}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    # ---------------------------------------------------------------- driver
    @shared
    def solve(self, problem, mode="ct", seed=None, stop=None, time_limit=None,
              max_iterations=None, callback=None, callback_every=100, warm_start=None):
        """Search for a plan.

        {problem}
        mode : str
            The belief model (:data:`symgbt.models.MODES`): ``"ct"`` checks every interval on
            the dense grid with the barrier condition, ``"dt"`` the measurement times only.
        seed : int, numpy.random.SeedSequence or numpy.random.Generator, optional
            Randomness of the search. The same seed gives the same tree and plan when the
            search stops by iterations or a cost (not by time: the iterations done within a
            time limit vary with the machine's speed); RRT's plan, found at its first
            solution, is the same whatever the time limit as long as it is found within it.
        stop : StopCondition or callable, optional
            When to stop; by default the planner's own (see the subclass) combined with
            ``time_limit`` and ``max_iterations``.
        time_limit : float, optional
            Wall-clock budget in seconds (added to ``stop``).
        max_iterations : int, optional
            Iteration budget (added to ``stop``).
        callback : callable, optional
            ``callback(iteration, nodes, best_cost, elapsed)`` every ``callback_every``
            iterations and when the search ends; returning True stops the search.
        callback_every : int
            Iterations between callbacks.
        warm_start : Plan, array_like of shape (k, m), or a list of them, optional
            Controls to follow from the start before the search (replanning: the rest of
            the plan being flown): their valid intervals enter the tree as its first
            branch, each admitted as the planner admits its own edges, so a warm start
            that still reaches the goal is a solution at once (RRT returns the first). A
            :class:`~symgbt.Plan` brings its gains where the model has a choice of them; a
            list gives several branches, followed in turn until one reaches the goal.

        Returns
        -------
        PlanResult
            With status ``INVALID_GOAL`` when the model's spread cannot meet the goal test,
            ``INVALID_START`` when no control from the start keeps the control constraints,
            ``SOLVED``, ``APPROXIMATE`` (a plan to the node closest to the goal) or
            ``TIMEOUT`` (no edge left the start). An interrupt (``KeyboardInterrupt``,
            Ctrl-C) ends the search like a stop condition: the result is what it found, with
            ``stats["interrupted"]`` True.
        """
        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        models.model_class(mode, problem.system)
        validated = self._validate(problem)
        stop = self._stop_condition(stop, time_limit, max_iterations)
        if callback is not None and not callable(callback):
            raise ArgumentTypeError(
                f"callback must be callable; got {type(callback).__name__}.", "callback")
        if isinstance(callback_every, bool) or not isinstance(callback_every, numbers.Integral) \
                or callback_every < 1:
            raise ArgumentError(f"callback_every must be an integer >= 1; got "
                                f"{callback_every!r}.", "callback_every")
        seed = as_seed("seed", seed)
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        seed_record = seed if seed is None or isinstance(seed, int) else None
        t_setup = time.perf_counter()
        model = models.model(problem, mode, backend=self.backend)
        warm = self._warm_starts(warm_start, model)
        try:
            model.check_feasible()
        except InvalidGoalError as exc:
            return self._result(PlanStatus.INVALID_GOAL, None, problem, mode, seed_record,
                                {}, str(exc))
        except InfeasibleControlError as exc:
            return self._result(PlanStatus.INVALID_START, None, problem, mode, seed_record,
                                {}, f"no control from the start keeps the control chance "
                                    f"constraints: {exc}")
        model.prepare()
        found = self._search(Request(problem, model, mode, rng, seed_record, stop, time_limit,
                                     callback, callback_every, warm, validated, t_setup))
        plan, cost = None, found.cost
        if len(found.controls) or found.status is PlanStatus.SOLVED:
            plan = Plan.from_model(found.model, found.controls, found.gains)
            if found.status is not PlanStatus.SOLVED:
                cost = self._plan_cost(plan)
        return self._result(found.status, plan, problem, mode, seed_record, found.stats,
                            found.message, cost)

    def _plan_cost(self, plan):
        if self.cost == "length":
            return plan.length()
        if self.cost == "duration":
            return plan.duration
        return float(np.sum(plan.controls ** 2) * plan.system.dt)

    def _result(self, status, plan, problem, mode, seed, stats, msg, cost=np.inf):
        return PlanResult(status, plan, cost, stats, seed, self.name, mode, self.get_params(),
                          problem, msg)

    def _stop_condition(self, stop, time_limit, max_iterations):
        conds = []
        if stop is not None:
            if not callable(stop):
                raise ArgumentTypeError(
                    f"stop must be a StopCondition or callable; got {stop!r}.", "stop")
            conds.append(stop)
        else:
            conds += self._default_stop()
        if time_limit is not None:
            conds.append(TimeLimit(as_positive("time_limit", time_limit)))
        if max_iterations is not None:
            conds.append(IterationLimit(as_positive("max_iterations", max_iterations,
                                                    integer=True)))
        if not conds:
            raise ArgumentError("the search needs a budget: give time_limit, max_iterations "
                                "or stop; got none.", "time_limit")
        if len(conds) == 1:
            return conds[0]
        out = conds[0]
        for c in conds[1:]:
            out = (out if isinstance(out, StopCondition) else _Wrap(out)) | c
        return out

    # subclass hooks
    def _validate(self, problem):
        """Check the parameters against ``problem``; the value is the request's
        ``validated``."""
        return None

    def _warm_starts(self, warm_start, model):
        """The warm starts in the model's terms (None without one)."""
        if warm_start is not None:
            raise ArgumentError(f"warm_start is not supported by {type(self).__name__}; got "
                                f"{type(warm_start).__name__}.", "warm_start")
        return None

    def _default_stop(self):
        return []

    def _search(self, request):
        """Search; returns what it :class:`Found`."""
        raise NotImplementedError


class _Wrap(StopCondition):
    def __init__(self, fn):
        self.fn = fn

    def __call__(self, state):
        return bool(self.fn(state))


def _same(a, b):
    try:
        return bool(np.all(a == b)) and np.shape(a) == np.shape(b)
    except (TypeError, ValueError):
        return a is b
