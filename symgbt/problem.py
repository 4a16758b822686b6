"""The planning problem: a declaration of system, start, environment, control bounds, risk
and settings, checked when it is made.

A :class:`Problem` validates its data and derives its constants (the constraints, their
quantiles, the goal test); it knows no belief model. It rejects, with errors that say what
to change and name the argument (:attr:`~symgbt.errors.SymgbtError.parameter`):

* malformed data: wrong types, shapes or dimensions, NaN, ``p_safe`` outside ``(0, 1)``,
  unknown settings;
* a goal outside the workspace or inside an obstacle (decided by linear programs, never
  by enumerating vertices);
* a start belief that already violates a chance constraint: the state constraints at
  ``t0`` are the same for every belief model, so the message names the constraint, its
  barrier value ``h = αᵀx̄ − γ − c(δ)σ`` and the two parts of it (``risk="tight"``: the total
  risk it needs).

What depends on a belief model (a goal too small for that model's steady-state spread,
control bounds its feedback cannot keep) is checked by the model
(:meth:`symgbt.models.BeliefModel.check_feasible`); a planner reports it as the status of
its result.
"""

from __future__ import annotations

import warnings

import numpy as np

from ._validation import as_list, as_probability, check_names
from .barriers import capacity, quantile_risk, risk_quantile, uniform_risk
from .belief import GaussianBelief
from .constraints import Constraints
from .errors import (
    ArgumentError,
    ArgumentTypeError,
    DimensionError,
    InfeasibleStartError,
    InvalidGoalError,
    PolytopeError,
)
from .geometry import Box, Polytope
from .sensing import Sensing
from .settings import SETTING_NAMES, CheckSettings
from .systems import NonlinearSystem, check_gain, check_system, lqr_gain
from .tasks import ReachGoal, Task

__all__ = ["Problem"]


class Problem:
    """A chance-constrained motion-planning problem in Gaussian belief space.

    Parameters
    ----------
    system : LinearSystem or NonlinearSystem
        The SDE and its sensor. For a nonlinear system the start's linearisation (at
        ``system.u_ref``) must be stabilisable and detectable, and the gains are designed per
        interval (``gain`` is then the LQR gain there, ``gains`` must be None).
    start : GaussianBelief
        Belief at ``t0 = 0`` (``Lambda`` zero unless given).
    obstacles : sequence of Polytope
        Convex obstacles in workspace coordinates.
    goal : Polytope or None
        Goal region in workspace coordinates; None for a task that asks for no goal region
        (a :class:`~symgbt.TemporalTask` whose formula does not name ``goal``).
    bounds : Box
        Workspace keep-in bounds.
    control_bounds : Polytope
        The control set ``U`` (nominal controls and their feedback spread must stay in it).
    p_safe : float
        Bound on the total risk at every instant, in (0, 1).
    gain : array_like, shape (m, n), optional
        Feedback gain of the continuous-time controller; continuous LQR with identity
        weights by default. The discrete-time baseline uses its own gain (the discrete LQR
        gain; see :class:`symgbt.models.DiscreteLTI`).
    velocity_bounds : Box, optional
        Keep-in bounds of the velocity components (the non-position states, in order).
    substeps : int, optional
        Deprecated (``settings=CheckSettings(substeps=...)``, :class:`symgbt.CheckSettings`);
        accepted with a ``DeprecationWarning``, as are the four below.
    risk : {"uniform", "tight"}, optional
        Deprecated: ``CheckSettings(risk=...)``.
    barrier_rate : float, optional
        Deprecated: ``CheckSettings(barrier_rate=...)``.
    check : {"barrier", "dense", "certified"}, optional
        Deprecated: ``CheckSettings(check=...)``.
    gains : sequence, optional
        Deprecated: ``CheckSettings(gains=...)``.
    sensing : Sensing, optional
        Where the sensor measures, and with which ``R`` (:class:`symgbt.Sensing`); the
        system's ``R`` at every measurement time by default.
    settings : CheckSettings, optional
        How intervals are checked (sub-steps, risk allocation, check kind, barrier rate,
        gain choices); the defaults of :class:`~symgbt.CheckSettings` by default. Gain
        choices (``gains``) are positive numbers ``ρ``, the LQR gain with weights
        ``Q = I``, ``R = ρ I`` (continuous LQR for the continuous-time model, discrete LQR
        for the discrete-time baseline), or ``(m, n)`` matrices, gains of the
        continuous-time controller (which the discrete-time model refuses).
    task : Task, optional
        What the robot must do (:mod:`symgbt.tasks`); reach ``goal`` keeping every
        constraint (:class:`~symgbt.tasks.ReachGoal`) by default.

    Raises
    ------
    InfeasibleStartError
        If the start belief violates a state chance constraint.
    InvalidGoalError
        If the goal misses the workspace or lies inside an obstacle.

    Attributes
    ----------
    constraints : Constraints
        The constraints, their order, names and kinds.
    quantiles : ndarray, shape (M,)
        ``c(P_safe / M)`` for every constraint (uniform allocation).
    goal_test : GoalTest or None
        The goal condition at a measurement time (None without a goal).
    settings : CheckSettings
        How intervals are checked.
    task : Task
        What the robot must do.
    """

    def __init__(self, system, start, obstacles, goal, bounds, control_bounds, p_safe,
                 gain=None, velocity_bounds=None, substeps=None, risk=None,
                 barrier_rate=None, check=None, sensing=None, gains=None, settings=None,
                 task=None):
        self.system = check_system(system)
        n, d = system.n_states, len(system.position)
        if not isinstance(start, GaussianBelief):
            raise ArgumentTypeError(
                f"start must be a GaussianBelief; got {type(start).__name__}.", "start")
        if start.n != n:
            raise DimensionError(f"start must be a belief of dimension {n}; got {start.n}.",
                                 "start")
        self.start = start
        self.obstacles = as_list("obstacles", obstacles, "Polytopes")
        for i, o in enumerate(self.obstacles):
            _check_polytope(f"obstacles[{i}]", o, d)
        if goal is None:
            if not isinstance(task, Task) or task.final_region is not None:
                raise ArgumentTypeError("goal must be a Polytope (None only with a task that "
                                        "asks for no goal region, such as a TemporalTask); "
                                        "got None.", "goal")
        else:
            _check_polytope("goal", goal, d)
        self.goal = goal
        if not isinstance(bounds, Box):
            raise ArgumentTypeError(
                f"bounds must be a Box (the workspace); got {type(bounds).__name__}.", "bounds")
        _check_polytope("bounds", bounds, d)
        self.bounds = bounds
        _check_polytope("control_bounds", control_bounds, system.n_controls)
        self.control_bounds = control_bounds
        if velocity_bounds is not None:
            if not isinstance(velocity_bounds, Box):
                raise ArgumentTypeError(
                    f"velocity_bounds must be a Box; got {type(velocity_bounds).__name__}.",
                    "velocity_bounds")
            nv = len(system.velocity)
            if nv == 0:
                raise DimensionError(
                    "velocity_bounds must be None for a system whose states are all positions.",
                    "velocity_bounds")
            _check_polytope("velocity_bounds", velocity_bounds, nv)
        self.velocity_bounds = velocity_bounds
        self.p_safe = as_probability("p_safe", p_safe)
        old = {k: v for k, v in (("substeps", substeps), ("risk", risk),
                                 ("barrier_rate", barrier_rate), ("check", check),
                                 ("gains", gains)) if v is not None}
        if old:
            warnings.warn(f"Problem({', '.join(f'{k}=' for k in old)}...) is deprecated: "
                          f"the check settings live in settings=sg.CheckSettings("
                          f"{', '.join(f'{k}=...' for k in old)}).", DeprecationWarning,
                          stacklevel=2)
        settings = _settings(settings, old)
        gains = settings.gains
        if isinstance(system, NonlinearSystem):
            reference = system.check_linearization(start.mean, "start")
            for i, g in enumerate(gains or ()):
                if np.ndim(g):
                    raise ArgumentError(f"gains[{i}] must be a positive number ρ for a "
                                        f"nonlinear system (its gain is designed on every "
                                        f"interval, with the control weight ρ Ru); got a "
                                        f"matrix.", f"gains[{i}]")
            if gain is not None and not np.allclose(gain, reference, rtol=1e-6, atol=1e-9):
                raise ArgumentError("gain must be None for a nonlinear system (its gain is the "
                                    "LQR gain of the linearisation on every interval; tune "
                                    "it by NonlinearSystem(Qx=, Ru=)); got a gain.", "gain")
            self.gain = reference
        else:
            self.gain = lqr_gain(system) if gain is None else check_gain(system, gain, "gain")
        if gains is not None:
            settings = settings.replace(gains=_check_gains(system, gains))
        self.settings = settings
        if sensing is not None:
            if not isinstance(sensing, Sensing):
                raise ArgumentTypeError(f"sensing must be a Sensing or None; got "
                                        f"{type(sensing).__name__}.", "sensing")
            sensing.validate(system)
        self.sensing = sensing
        self.constraints = Constraints.build(
            system, self.obstacles, control_bounds=control_bounds, workspace=bounds,
            velocity_bounds=velocity_bounds,
        )
        if task is not None and not isinstance(task, Task):
            raise ArgumentTypeError(f"task must be a Task or None; got {type(task).__name__}.",
                                    "task")
        if task is not None and task.n_constraints and self.settings.risk != "uniform":
            raise ArgumentError(f"settings.risk must be 'uniform' with a task that has chance "
                                f"constraints of its own ({task!r}): they share P_safe with "
                                f"the world's by the uniform allocation; got "
                                f"{self.settings.risk!r}.", "settings.risk")
        # the world's constraints and the task's own share P_safe (uniform, Boole)
        M = self.constraints.n_constraints
        share = M + (0 if task is None else task.n_constraints)
        self.quantiles = np.full(M, risk_quantile(uniform_risk(self.p_safe, share)))
        reach = None if goal is None else ReachGoal(goal, system.position, self.p_safe)
        self.task = reach if task is None else task.bind(self)
        self.goal_test = None if reach is None else reach.test
        if goal is not None:
            self._check_goal()
        self._check_start()

    # ---------------------------------------------------------------- settings
    substeps = property(lambda self: self.settings.substeps,
                        doc="Grid sub-steps ``m`` per interval (:attr:`settings`).")
    risk = property(lambda self: self.settings.risk,
                    doc="The risk allocation (:attr:`settings`).")
    check = property(lambda self: self.settings.check,
                     doc="The kind of check (:attr:`settings`).")
    gains = property(lambda self: self.settings.gains,
                     doc="The gain choices (:attr:`settings`), or None for one gain.")

    @property
    def barrier_rate(self):
        """``λ`` of the barrier condition, ``m/Δt`` unless set (:attr:`settings`)."""
        return self.settings.rate(self.system.dt)

    # ---------------------------------------------------------------- derived
    @property
    def n_constraints(self):
        """``M``: one per obstacle, every keep-in face and every control face."""
        return self.constraints.n_constraints

    @property
    def constraint_budget(self):
        """The share of ``P_safe`` the ``M`` constraints take at an instant: all of it, less
        ``δ`` for each chance constraint of the task's own (``K`` atom occurrences of a
        temporal task: ``P_safe M / (M + K)``), so that Boole over both stays at most
        ``P_safe``."""
        M, K = self.n_constraints, self.task.n_constraints
        return self.p_safe if K == 0 else self.p_safe * M / (M + K)

    @property
    def constraint_names(self):
        """Readable names of the ``M`` constraints, in order."""
        return self.constraints.names

    @property
    def state_columns(self):
        """Boolean mask of the state constraints among the ``M`` (the rest are controls)."""
        return self.constraints.state_mask

    @property
    def sample_indices(self):
        """State indices the planners sample: the positions, then bounded velocities."""
        idx = list(self.system.position)
        if self.velocity_bounds is not None:
            idx += list(self.system.velocity)
        return np.array(idx, dtype=int)

    @property
    def sample_bounds(self):
        """``(lo, hi)`` of the sampled components (:attr:`sample_indices`)."""
        lo, hi = [self.bounds.lo], [self.bounds.hi]
        if self.velocity_bounds is not None:
            lo.append(self.velocity_bounds.lo)
            hi.append(self.velocity_bounds.hi)
        return np.concatenate(lo), np.concatenate(hi)

    def replace(self, **changes):
        """A copy of the problem with some constructor arguments or check settings changed.

        Parameters
        ----------
        **changes
            Constructor arguments (``p_safe=0.05``, ``sensing=...``) or settings of
            :class:`~symgbt.CheckSettings` (``check="dense"``, ``substeps=40``) to change. A
            barrier rate left at its default follows ``substeps``.

        Returns
        -------
        Problem
        """
        args = self.arguments()
        check_names("replace() got unknown arguments", changes, list(args) + list(SETTING_NAMES))
        new = {k: changes.pop(k) for k in SETTING_NAMES if k in changes}
        if isinstance(self.system, NonlinearSystem):
            args["gain"] = None     # the LQR gain at the start: designed again from a new one
        args.update(changes)
        if new:
            args["settings"] = args["settings"].replace(**new)
        return Problem(**args)

    def arguments(self):
        """The constructor arguments that make this problem.

        Returns
        -------
        dict
        """
        return dict(system=self.system, start=self.start, obstacles=self.obstacles,
                    goal=self.goal, bounds=self.bounds, control_bounds=self.control_bounds,
                    p_safe=self.p_safe, gain=self.gain, velocity_bounds=self.velocity_bounds,
                    sensing=self.sensing, settings=self.settings, task=self._own_task())

    def _own_task(self):
        """The task if it is not the default one of the goal (which follows the goal)."""
        return None if isinstance(self.task, ReachGoal) else self.task

    def __repr__(self):
        return (f"Problem(n={self.system.n_states}, obstacles={len(self.obstacles)}, "
                f"M={self.n_constraints}, p_safe={self.p_safe}, risk={self.risk!r}, "
                f"check={self.check!r}, barrier_rate={self.barrier_rate:g}"
                + ("" if self.sensing is None else f", sensing={self.sensing!r}") + ")")

    # ---------------------------------------------------------------- checks
    def _check_goal(self):
        ws, goal = self.bounds, self.goal
        try:
            inside = goal.intersect(ws)
        except PolytopeError:
            raise InvalidGoalError(
                f"goal must overlap the workspace {ws!r} with non-empty interior; got {goal!r}.",
                "goal") from None
        for i, o in enumerate(self.obstacles):
            if o.contains_polytope(inside):
                raise InvalidGoalError(
                    f"goal must not lie inside an obstacle; its part in the workspace is "
                    f"inside obstacles[{i}] = {o!r}.", "goal")

    def _check_start(self):
        """The state chance constraints at ``t0``, with the problem's risk allocation."""
        b, cons = self.start, self.constraints
        zero = np.zeros((1, self.system.n_states))
        G = (b.Sigma + b.Lambda)[None]
        margin, sigma, _, _ = (t[0] for t in cons.state_terms(b.mean[None], zero, G,
                                                               np.zeros_like(G)))
        names = cons.names
        q = self.quantiles[: cons.n_state]
        if self.risk == "uniform":
            h = margin - q * sigma
            bad = np.flatnonzero(h < 0)
            if bad.size:
                j = bad[np.argmin(h[bad])]
                raise InfeasibleStartError(
                    f"start must satisfy every chance constraint; it violates "
                    f"{names[j]}: h = {h[j]:.4g} < 0 (margin {margin[j]:.4g} "
                    f"minus c(δ)σ = {q[j]:.3g} × {sigma[j]:.4g}, "
                    f"δ = {self.p_safe / self.n_constraints:.3g}).", "start")
        else:
            risks = quantile_risk(capacity(margin, sigma, 0.0, 0.0, 1.0, check="dense"))
            if risks.sum() > self.p_safe:
                j = int(np.argmax(risks))
                raise InfeasibleStartError(
                    f"start must keep the total risk below p_safe = {self.p_safe:g}; it needs "
                    f"{risks.sum():.4g}, most of it from {names[j]} "
                    f"(risk {risks[j]:.4g}, margin {margin[j]:.4g}, σ = {sigma[j]:.4g}).",
                    "start")


def _settings(settings, old):
    """The problem's check settings: ``settings`` (defaults when None) with the deprecated
    keyword arguments ``old`` applied."""
    if settings is None:
        settings = CheckSettings()
    elif not isinstance(settings, CheckSettings):
        raise ArgumentTypeError(f"settings must be a CheckSettings or None; got "
                                f"{type(settings).__name__}.", "settings")
    return settings.replace(**old) if old else settings


def _check_gains(system, gains):
    """The gain choices with their matrices checked against the system."""
    return tuple(g if np.ndim(g) == 0 else check_gain(system, g, f"gains[{i}]")
                 for i, g in enumerate(gains))


def _check_polytope(name, value, dim):
    if not isinstance(value, Polytope):
        raise ArgumentTypeError(f"{name} must be a Polytope; got {type(value).__name__}.", name)
    if value.dim != dim:
        raise DimensionError(f"{name} must be {dim}-D; got a {value.dim}-D polytope.", name)
