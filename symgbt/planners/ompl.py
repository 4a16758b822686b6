"""OMPL's control planners on symgbt's belief model (the extra ``symgbt[ompl]``).

``sg.plan(problem, planner="ompl:KPIECE1")`` runs one of ``ompl.control``'s planners with
the belief model as its world (:class:`OMPLPlanner`, :func:`setup`):

* **State space.** A compound space of two parts. The *metric* part holds the sampled
  coordinates of the mean (positions, and velocities where bounded) and the spread
  ``sqrt(tr Γ)``, ``Γ = Σ + Λ`` on those coordinates, the Wasserstein-2 distance's
  covariance part for point samples (:meth:`~symgbt.models.BeliefModel.metric`); its bounds
  are the problem's sample bounds and ``[0, 0]`` for the spread, so OMPL's uniform samples
  are points and its Euclidean distance from a state to a sample is exactly the W2 distance
  symgbt's own trees use. The *belief* part, of weight 0 in the distance, holds the mean,
  ``Σ`` and ``Λ`` in full, the time, the task's progress, the cost so far and two flags
  (valid, reached); :class:`BeliefSpace` writes and reads it, exactly. (OMPL's Python
  bindings let no state space override its distance, so the W2 distance is this
  embedding's; between two beliefs it is the W2 lower bound ``sqrt(|Δx̄|² + (Δ sqrt(tr
  Γ))²)``, exact when the covariances are proportional. OMPL asks start states to lie in
  the bounds, so the root's spread coordinate is 0: its distance to a sample counts its
  mean only.)
* **Controls.** ``U``'s bounding box (:class:`~symgbt.geometry.Polytope` control sets are
  checked by the model: a control outside ``U`` fails its interval). The propagation step is
  the measurement interval ``Δt``, durations ``min_steps .. max_steps`` intervals, as
  symgbt's edges; every interval has the model's first gain.
* **Propagation and validity.** The state propagator is the model's interval propagation
  with its check (:meth:`~symgbt.models.BeliefModel.follow`, the same code symgbt's planners
  run): the belief after the update at the interval's end, the task advanced, and the valid
  flag cleared when the check of the interval fails (the CT check of every instant of it in
  ``"ct"`` mode, with the barrier condition). The validity checker reads the flag, so
  OMPL's ``propagateWhileValid`` — one ``Δt`` step at a time, each result checked — stops at
  the first interval whose check fails and keeps the valid ones before it, as symgbt's
  ``keep_prefix``.
* **Goal.** A sampleable region: satisfied where the task accepts (the goal test, a
  chance constraint, on the propagated belief), at the task's distance otherwise; its
  samples are points of the task's target (RRT's goal bias).
* **Objective.** The planner's cost (``"length"``, ``"duration"``, ``"effort"``) accumulated
  in the state: the cost of a motion is the difference of its ends'.

The result is a :class:`~symgbt.PlanResult` like any other: its plan is the model's
(:meth:`~symgbt.Plan.from_model`) from the controls of OMPL's path, re-checked from the
start, and OMPL's status is mapped (:data:`STATUSES`).

What the published bindings (``ompl`` 2.0.1) allow shapes what is offered: ``RRT``,
``KPIECE1`` and ``EST`` construct; ``SST`` and ``PDST`` are bound without a constructor, so
asking for them is a clear error until a release binds one (then they run as the others).
OMPL's ``ParamSet`` is not bound either: parameters pass by name to the planner's bound
setters (``goal_bias`` → ``setGoalBias``). A seed restarts OMPL's stream of generator seeds
before the solve (:func:`reseed`), so the same seed gives the same plan, as with symgbt's
planners (stopped by iterations, or found within the time limit).

Importing symgbt never imports ompl; :func:`load` does, on the first OMPL planner.
"""

from __future__ import annotations

import functools
import logging
import math
import re
import time
from typing import NamedTuple

import numpy as np

from ..errors import ArgumentError, ArgumentTypeError, MissingExtraError, SolverError
from ..plan import PlanStatus
from ._planner import COSTS, Found, Planner, interval_cost, target_box
from .termination import SearchState

__all__ = ["OMPLPlanner", "BeliefSpace", "ALGORITHMS", "STATUSES", "load", "setup",
           "constructible", "check_constructible", "path_controls", "reseed"]

log = logging.getLogger("symgbt")

#: OMPL's control planners symgbt can ask for (as ``"ompl:<name>"``).
ALGORITHMS = ("RRT", "SST", "KPIECE1", "PDST", "EST")

#: OMPL's planner status (``PlannerStatusType`` names) → symgbt's; the others raise.
STATUSES = {
    "EXACT_SOLUTION": PlanStatus.SOLVED,
    "APPROXIMATE_SOLUTION": PlanStatus.APPROXIMATE,
    "TIMEOUT": PlanStatus.TIMEOUT,
    "INVALID_START": PlanStatus.INVALID_START,
    "INVALID_GOAL": PlanStatus.INVALID_GOAL,
    "INFEASIBLE": PlanStatus.INFEASIBLE,
}

#: The bound of the belief part's coordinates (finite: OMPL multiplies extents by weights).
_UNBOUNDED = 1e100
#: The distance to the goal of a state it does not accept, at least, and the goal's
#: threshold (OMPL: satisfied where the distance is below it), so only acceptance satisfies.
_NOT_REACHED = 1e-9
_LOADED = {}


def load():
    """Import OMPL's Python package.

    Returns
    -------
    base, control, util : module
        ``ompl.base``, ``ompl.control``, ``ompl.util``.

    Raises
    ------
    MissingExtraError
        When ``ompl`` is not installed.
    """
    try:
        from ompl import base, control, util
    except ImportError as exc:
        raise MissingExtraError(
            "OMPL's planners need the package ompl: pip install \"symgbt[ompl]\"; got "
            f"{type(exc).__name__}: {exc}.", "ompl") from exc
    if "log" not in _LOADED:
        util.setLogLevel(util.LOG_WARN)       # OMPL's per-solve information lines off
        _LOADED["log"] = True
    return base, control, util


class Belief(NamedTuple):
    """A belief as an OMPL state holds it."""

    mean: np.ndarray
    Sigma: np.ndarray
    Lambda: np.ndarray
    time: float
    progress: int
    cost: float
    valid: bool
    reached: bool


class BeliefSpace:
    """The OMPL state space of a problem's beliefs (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem (its system, sampled coordinates and bounds).
    model : BeliefModel
        Its belief model (the metric).

    Attributes
    ----------
    space : ompl.base.CompoundStateSpace
        The space: part 0 the metric coordinates, part 1 the belief.
    """

    def __init__(self, problem, model):
        ob = load()[0]
        n = problem.system.n_states
        self.n = n
        self.key_index = problem.sample_indices
        ns = len(self.key_index)
        self.metric = model.metric(self.key_index, np.zeros((ns, ns)))
        lo, hi = problem.sample_bounds
        metric = ob.RealVectorStateSpace(ns + 1)
        bounds = ob.RealVectorBounds(ns + 1)
        for i in range(ns):
            bounds.setLow(i, float(lo[i]))
            bounds.setHigh(i, float(hi[i]))
        bounds.setLow(ns, 0.0)
        bounds.setHigh(ns, 0.0)
        metric.setBounds(bounds)
        # the belief: mean, Σ, Λ, then time, progress, cost, valid, reached
        self._sigma, self._lambda = n, n + n * n
        self._tail = n + 2 * n * n
        self.size = self._tail + 5
        belief = ob.RealVectorStateSpace(self.size)
        belief.setBounds(-_UNBOUNDED, _UNBOUNDED)
        self.space = ob.CompoundStateSpace()
        self.space.addSubspace(metric, 1.0)
        self.space.addSubspace(belief, 0.0)
        # the projection of KPIECE1 and EST: the workspace position, in cells of 1/20 of it
        d = len(problem.system.position)
        cells = [float(h - lo_) / 20.0 for lo_, h in zip(lo[:d], hi[:d])]
        metric.registerDefaultProjection(
            ob.RealVectorOrthogonalProjectionEvaluator(metric, cells, list(range(d))))
        self.space.registerDefaultProjection(ob.SubspaceProjectionEvaluator(self.space, 0))
        self._parts = (metric, belief)
        self.valid_index = self._tail + 3
        self._metric_size = ns + 1

    def write(self, state, mean, Sigma, Lambda, time=0.0, progress=0, cost=0.0, valid=True,
              reached=False, root=False):
        """Write a belief into an OMPL state of this space.

        Parameters
        ----------
        state : ompl.base.State
            A state of :attr:`space`.
        mean : ndarray, shape (n,)
        Sigma, Lambda : ndarray, shape (n, n)
        time : float
            Its time (a whole number of measurement intervals).
        progress : int
            The task's progress.
        cost : float
            The cost from the start.
        valid, reached : bool
            Whether the interval that ended here passed its check, and the task accepts.
        root : bool
            The start state: its spread coordinate is 0 (OMPL's bounds, see the module).
        """
        mean = np.asarray(mean, dtype=float)
        spread = 0.0 if root else math.sqrt(max(self.metric.constant(Sigma, Lambda), 0.0))
        state[0][0:self._metric_size] = np.append(mean[self.key_index], spread).tolist()
        state[1][0:self.size] = np.concatenate(
            (mean, np.ravel(Sigma), np.ravel(Lambda),
             (time, progress, cost, valid, reached))).tolist()

    def read(self, state):
        """The belief an OMPL state of this space holds.

        Parameters
        ----------
        state : ompl.base.State

        Returns
        -------
        Belief
        """
        v = np.array(state[1][0:self.size])
        n, s, lam, t = self.n, self._sigma, self._lambda, self._tail
        return Belief(v[:n], v[s:lam].reshape(n, n), v[lam:t].reshape(n, n), float(v[t]),
                      int(v[t + 1]), float(v[t + 2]), bool(v[t + 3] > 0.5),
                      bool(v[t + 4] > 0.5))


class _World:
    """The callbacks OMPL calls: propagation (with the check), validity, goal, objective."""

    def __init__(self, space, model, task, cost, rng, problem):
        self.space, self.model, self.task, self.cost = space, model, task, cost
        self.dt = model.system.dt
        self.m = model.system.n_controls
        self.rng = rng
        self.rejected = {kind: 0 for kind in model.rejection_kinds}
        self.propagations = self.valid = 0
        self.seconds = 0.0
        target = task.target(task.start(problem.start.mean, problem.start.Sigma,
                                         problem.start.Lambda))
        self.goal_box = target_box(problem, target)
        self.sample_lo, self.sample_hi = problem.sample_bounds
        self.d = len(problem.system.position)

    def propagate(self, start, control, duration, result):
        t0 = time.perf_counter()
        b = self.space.read(start)
        k = max(1, int(round(duration / self.dt)))
        u = np.array([control[i] for i in range(self.m)])
        run = self.model.follow(b.mean, b.Sigma, b.Lambda, (u,) * k, 0, self.task, b.progress,
                                b.time, stop_on_accept=False)
        cost = b.cost
        for (x, _, _) in run.beliefs[:-1]:
            cost += interval_cost(self.cost, self.model, x, u)
        x, S, L = run.beliefs[-1]
        ok = run.failure is None
        if not ok:
            self.rejected[run.failure.kind] += 1
        self.space.write(result, x, S, L, b.time + (len(run.beliefs) - 1) * self.dt,
                         run.progress, cost, ok, ok and run.reached)
        self.propagations += 1
        self.valid += ok
        self.seconds += time.perf_counter() - t0

    def is_valid(self, state):
        return state[1][self.space.valid_index] > 0.5

    def distance_goal(self, state):
        b = self.space.read(state)
        if b.reached:
            return 0.0
        return max(float(self.task.distance(b.mean, b.progress)), _NOT_REACHED)

    def sample_goal(self, state):
        """A point of the task's target (rejection into its polytope, else its box)."""
        glo, gspan, H, h = self.goal_box
        lo, hi = self.sample_lo, self.sample_hi
        key = lo + self.rng.random(lo.shape) * (hi - lo)
        g = glo + self.rng.random(self.d) * gspan
        if np.all(H @ g <= h):
            key[:self.d] = g
        mean = np.zeros(self.space.n)
        mean[self.space.key_index] = key
        zero = np.zeros((self.space.n, self.space.n))
        self.space.write(state, mean, zero, zero, root=True)


def reseed(seed):
    """Seed OMPL's random numbers for the next solve.

    OMPL's generators take their seeds, when created, from one process-wide stream;
    ``ompl.util.RNG.setSeed`` restarts that stream (OMPL logs an error once a generator
    exists, since those already made keep theirs: silenced here). Every generator of a solve
    is made after this call (the setup builds them), so the same seed gives the same search.

    Parameters
    ----------
    seed : int or None
        The seed (None: OMPL's stream goes on).

    Returns
    -------
    int or None
        The seed OMPL was given (in ``1 .. 2**31 - 1``).
    """
    util = load()[2]
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
        return None
    value = int(seed) % (2 ** 31 - 1) + 1
    level = util.getLogLevel()
    util.setLogLevel(util.LOG_NONE)
    try:
        util.RNG.setSeed(value)
    finally:
        util.setLogLevel(level)
    return value


def setup(problem, model, algorithm="RRT", max_steps=5, min_steps=1, cost="length", rng=None,
          **ompl_params):
    """An ``ompl.control.SimpleSetup`` of a problem under its belief model.

    Parameters
    ----------
    problem : Problem
        The problem.
    model : BeliefModel
        Its belief model (:func:`symgbt.models.model`), prepared.
    algorithm : str
        One of :data:`ALGORITHMS` (or None: no planner set, as for ``ompl.tools.Benchmark``).
    max_steps, min_steps : int
        Control durations in measurement intervals.
    cost : {"length", "duration", "effort"}
        The objective.
    rng : numpy.random.Generator, optional
        Randomness of the goal samples.
    **ompl_params
        The planner's parameters by name (its bound setters: ``goal_bias`` for RRT).

    Returns
    -------
    ss : ompl.control.SimpleSetup
    space : BeliefSpace
    world : object
        The callbacks, with their counters (``propagations``, ``valid``, ``seconds``,
        ``rejected``).
    """
    ob, oc, _ = load()
    s = problem.system
    space = BeliefSpace(problem, model)
    ulo, uhi = problem.control_bounds.bounding_box()
    controls = oc.RealVectorControlSpace(space.space, s.n_controls)
    cb = ob.RealVectorBounds(s.n_controls)
    for i in range(s.n_controls):
        cb.setLow(i, float(ulo[i]))
        cb.setHigh(i, float(uhi[i]))
    controls.setBounds(cb)
    ss = oc.SimpleSetup(controls)
    si = ss.getSpaceInformation()
    world = _World(space, model, problem.task, cost,
                   np.random.default_rng() if rng is None else rng, problem)
    si.setStatePropagator(world.propagate)
    ss.setStateValidityChecker(world.is_valid)
    si.setPropagationStepSize(s.dt)
    si.setMinMaxControlDuration(int(min_steps), int(max_steps))

    b = problem.start
    start = space.space.allocState()
    task = problem.task
    space.write(start, b.mean, b.Sigma, b.Lambda, 0.0, task.start(b.mean, b.Sigma, b.Lambda),
                0.0, True, False, root=True)
    ss.setStartState(start)
    goal, objective = _callback_classes()
    ss.setGoal(goal(si, world))
    ss.setOptimizationObjective(objective(si, world))
    if algorithm is not None:
        ss.setPlanner(_planner(oc, si, algorithm, ompl_params))
    ss.setup()
    return ss, space, world


@functools.cache
def _callback_classes():
    """OMPL's goal and objective with symgbt's callbacks (made once: they subclass OMPL's
    bound classes, so ompl is imported first)."""
    ob = load()[0]

    class Goal(ob.GoalSampleableRegion):
        def __init__(self, si, world):
            super().__init__(si)
            self.world = world
            self.setThreshold(_NOT_REACHED)   # (OMPL: satisfied where distance < threshold)

        def distanceGoal(self, state):  # noqa: N802 (OMPL's names)
            return self.world.distance_goal(state)

        def sampleGoal(self, state):  # noqa: N802
            self.world.sample_goal(state)

        def maxSampleCount(self):  # noqa: N802
            return 2 ** 31 - 1

    class Objective(ob.OptimizationObjective):
        def __init__(self, si, world):
            super().__init__(si)
            self.read = world.space.read

        def stateCost(self, state):  # noqa: N802
            return ob.Cost(0.0)

        def motionCost(self, s1, s2):  # noqa: N802
            return ob.Cost(self.read(s2).cost - self.read(s1).cost)

    return Goal, Objective


def _planner(oc, si, algorithm, params):
    check_constructible(algorithm)
    planner = getattr(oc, algorithm)(si)
    for name, value in params.items():
        setter = "set" + "".join(w.capitalize() for w in name.split("_"))
        if not hasattr(planner, setter):
            offered = sorted(_snake(a[3:]) for a in dir(planner)
                             if a.startswith("set") and a not in ("setup", "setName",
                                                                  "setProblemDefinition"))
            raise ArgumentError(
                f"ompl:{algorithm} has no parameter {name!r} in this ompl package's bindings "
                f"(no {setter}); its parameters: {offered or 'none'}.", name)
        try:
            getattr(planner, setter)(value)
        except TypeError:
            raise ArgumentTypeError(f"{name} of ompl:{algorithm} has the wrong type for "
                                    f"{setter}; got {type(value).__name__} {value!r}.",
                                    name) from None
    return planner


def _snake(camel):
    return re.sub(r"(?<!^)(?=[A-Z])", "_", camel).lower()


def constructible():
    """The :data:`ALGORITHMS` the installed ompl package can build.

    Returns
    -------
    list of str
    """
    _, oc, _ = load()
    return [a for a in ALGORITHMS if _has_init(getattr(oc, a, None))]


def check_constructible(algorithm):
    """Raise a clear error when the installed ompl package cannot build ``algorithm``.

    Parameters
    ----------
    algorithm : str
        One of :data:`ALGORITHMS`.

    Raises
    ------
    ArgumentError
        Naming the planners it can build.
    """
    if algorithm not in constructible():
        from importlib.metadata import version
        raise ArgumentError(
            f"planner 'ompl:{algorithm}' cannot be built: the ompl package "
            f"({version('ompl')}) binds ompl.control.{algorithm} without a constructor; use "
            f"one of {[f'ompl:{a}' for a in constructible()]}.", "planner")


def _has_init(cls):
    """Whether a bound class has a constructor of its own (a class bound without one keeps
    the slot wrapper that raises "no constructor defined")."""
    init = None if cls is None else vars(cls).get("__init__")
    return init is not None and not isinstance(init, type(object.__init__))


class OMPLPlanner(Planner):
    """One of OMPL's control planners on the belief model (see the module docstring).

    Parameters
    ----------
    algorithm : str
        One of :data:`ALGORITHMS`: ``"RRT"``, ``"KPIECE1"``, ``"EST"`` (``"SST"`` and
        ``"PDST"`` where the ompl package builds them).
    max_steps : int
        Most measurement intervals of one control (>= 1). Default 5.
    min_steps : int
        Fewest (>= 1, <= max_steps). Default 1.
    cost : {"length", "duration", "effort"}
        The objective (:data:`symgbt.planners.COSTS`). Default "length".
    backend : {"auto", "jit", "sx"}
        Backend of the interval kernel. Default "auto".
    **ompl_params
        The OMPL planner's own parameters by name, passed to its bound setters
        (``goal_bias=0.05`` → ``setGoalBias(0.05)`` for RRT).
    """

    def __init__(self, algorithm="RRT", max_steps=5, min_steps=1, cost="length",
                 backend="auto", **ompl_params):
        self.algorithm = algorithm
        self.max_steps = max_steps
        self.min_steps = min_steps
        self.cost = cost
        self.backend = backend
        self.ompl_params = dict(ompl_params)

    @property
    def name(self):
        return f"ompl:{self.algorithm}"

    def get_params(self):
        return {**super().get_params(), **self.ompl_params}

    def set_params(self, **params):
        own = set(self._defaults())
        for k, v in params.items():
            if k in own:
                setattr(self, k, v)
            else:
                self.ompl_params[k] = v
        return self

    def _validate(self, problem):
        if self.algorithm not in ALGORITHMS:
            raise ArgumentError(f"planner must be one of {[f'ompl:{a}' for a in ALGORITHMS]}; "
                                f"got 'ompl:{self.algorithm}'.", "planner")
        for name in ("max_steps", "min_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ArgumentError(f"{name} must be an integer >= 1; got {v!r}.", name)
        if self.min_steps > self.max_steps:
            raise ArgumentError(f"min_steps must be <= max_steps ({self.max_steps}); got "
                                f"{self.min_steps!r}.", "min_steps")
        if self.cost not in COSTS:
            raise ArgumentError(f"cost must be one of {list(COSTS)}; got {self.cost!r}.",
                                "cost")
        load()
        check_constructible(self.algorithm)

    def _search(self, request):
        ob, _, _ = load()
        problem, model, mode = request.problem, request.model, request.mode
        m = problem.system.n_controls
        b, task = problem.start, problem.task
        stats = {"rejected": {kind: 0 for kind in model.rejection_kinds}}
        if task.accepting(task.start(b.mean, b.Sigma, b.Lambda)):
            return Found(PlanStatus.SOLVED, np.zeros((0, m)), None, 0.0, "reached the goal",
                         stats, model)
        stats["ompl_seed"] = reseed(request.seed)
        ss, space, world = setup(problem, model, self.algorithm, self.max_steps,
                                 self.min_steps, self.cost, request.rng, **self.ompl_params)
        stats["setup_time"] = time.perf_counter() - request.setup_started
        state = SearchState(0, 1, math.inf, 0.0)
        pdef = ss.getProblemDefinition()
        stop, callback, every = request.stop, request.callback, request.callback_every
        flags = {"interrupted": False, "first": None, "error": None}
        t0 = time.perf_counter()

        def terminate():
            try:
                state.iteration += 1
                state.elapsed = time.perf_counter() - t0
                state.nodes = 1 + world.valid
                if flags["first"] is None and pdef.hasExactSolution():
                    flags["first"] = state.elapsed
                    state.best_cost = 0.0       # (a solution's cost is the plan's)
                if callback is not None and state.iteration % every == 0 and callback(
                        state.iteration, state.nodes, state.best_cost, state.elapsed):
                    return True
                return bool(stop(state))
            except KeyboardInterrupt:
                flags["interrupted"] = True
                return True
            except Exception as exc:    # reported after the search, not into OMPL
                flags["error"] = exc
                return True

        try:
            status = ss.solve(ob.PlannerTerminationCondition(terminate))
        except KeyboardInterrupt:
            flags["interrupted"] = True
            status = ss.getLastPlannerStatus()
        if flags["error"] is not None:
            raise flags["error"]
        elapsed = time.perf_counter() - t0
        kind = status.getStatus().name
        if kind not in STATUSES:
            raise SolverError(f"OMPL's {self.algorithm} ended with status {kind} "
                              f"({status.asString()}).")
        controls = np.zeros((0, m))
        if ss.haveSolutionPath():
            controls = path_controls(ss.getSolutionPath(), m, problem.system.dt)
        data = ob.PlannerData(ss.getSpaceInformation())
        ss.getPlannerData(data)
        first = flags["first"]
        if first is None and kind == "EXACT_SOLUTION":
            first = elapsed
        stats.update(
            iterations=state.iteration, nodes=int(data.numVertices()),
            edges=int(data.numEdges()), elapsed=elapsed,
            iterations_per_second=state.iteration / elapsed if elapsed > 0 else 0.0,
            time_to_first_solution=first, seed=request.seed,
            interrupted=flags["interrupted"], ompl_status=kind,
            ompl_planner=ss.getPlanner().getName(),
            ompl_time=float(ss.getLastPlanComputationTime()),
            propagations=world.propagations, valid_propagations=world.valid,
            propagation_seconds=world.seconds,
            seconds_per_propagation=world.seconds / max(world.propagations, 1),
            rejected=dict(world.rejected))
        status, msg, cost = self._verdict(kind, controls, model, task, problem)
        ss.clear()
        log.info("%s-%s: %s after %.3g s, %d propagations", mode, self.name, msg, elapsed,
                 world.propagations)
        return Found(status, controls, None, cost, msg, stats, model)

    def _verdict(self, kind, controls, model, task, problem):
        """symgbt's status of OMPL's answer, the plan re-checked from the start."""
        status = STATUSES[kind]
        if status in (PlanStatus.SOLVED, PlanStatus.APPROXIMATE) and len(controls) == 0:
            return PlanStatus.TIMEOUT, "stopped before any control left the start", math.inf
        if status is not PlanStatus.SOLVED and status is not PlanStatus.APPROXIMATE:
            return status, f"OMPL's {self.algorithm}: {kind.lower().replace('_', ' ')}", \
                math.inf
        b = problem.start
        run = model.follow(b.mean, b.Sigma, b.Lambda, controls, 0, task,
                           task.start(b.mean, b.Sigma, b.Lambda), 0.0, stop_on_accept=False)
        done = len(run.beliefs) - 1
        if status is PlanStatus.SOLVED and (run.failure is not None or not run.reached):
            raise SolverError(f"OMPL's {self.algorithm} returned an exact solution that the "
                              f"model's re-check rejects after {done} of {len(controls)} "
                              f"intervals ({run.failure}).")
        if status is PlanStatus.SOLVED:
            cost = sum(interval_cost(self.cost, model, x, u)
                       for (x, _, _), u in zip(run.beliefs, controls))
            return status, "reached the goal", cost
        x = run.beliefs[-1][0]
        return status, (f"stopped without reaching the goal; the plan ends "
                        f"{task.distance(x, run.progress):.3g} from it"), math.inf


def path_controls(path, m, dt):
    """One control per measurement interval along an OMPL control path.

    Parameters
    ----------
    path : ompl.control.PathControl
    m : int
        Control dimension.
    dt : float
        The measurement interval (the propagation step).

    Returns
    -------
    ndarray, shape (k, m)
    """
    rows = []
    for i in range(path.getControlCount()):
        k = max(1, int(round(path.getControlDuration(i) / dt)))
        c = path.getControl(i)
        rows += [[c[j] for j in range(m)]] * k
    return np.array(rows, dtype=float).reshape(-1, m)
