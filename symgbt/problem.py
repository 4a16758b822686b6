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

import numpy as np

from ._validation import as_choice, as_positive, as_probability, check_names
from .barriers import CHECKS, RISKS, capacity, quantile_risk, risk_quantile, uniform_risk
from .belief import GaussianBelief
from .constraints import Constraints, GoalTest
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
from .systems import LinearSystem, NonlinearSystem, check_gain, lqr_gain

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
    goal : Polytope
        Goal region in workspace coordinates.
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
    substeps : int
        Grid sub-steps ``m`` per measurement interval for the continuous-time check.
    risk : {"uniform", "tight"}
        Risk allocation: ``P_safe / M`` per constraint (the paper) or exactly the risk each
        constraint needs, summed and compared with ``P_safe``.
    barrier_rate : float, optional
        ``λ`` of the barrier condition ``ḣ + λh ≥ 0``; ``1/δt = m/Δt`` by default.
    check : {"barrier", "dense", "certified"}
        ``"barrier"`` checks ``h ≥ 0`` and ``ḣ + λh ≥ 0`` at every grid point (the paper);
        ``"dense"`` checks ``h ≥ 0`` only; ``"certified"`` proves ``h ≥ 0`` at every instant
        of every sub-interval (docs/concepts, "The certified check"). The discrete-time
        baseline always checks the measurement times.
    sensing : Sensing, optional
        Where the sensor measures, and with which ``R`` (:class:`symgbt.Sensing`); the
        system's ``R`` at every measurement time by default.
    gains : sequence, optional
        Feedback gains the planners choose from, one per edge (sampled like a control).
        Each is a positive number ``ρ``, the LQR gain with weights ``Q = I``, ``R = ρ I``
        (continuous LQR for the continuous-time model, discrete LQR for the discrete-time
        baseline), or an ``(m, n)`` matrix, a gain of the continuous-time controller (which
        the discrete-time model refuses). None (default): one gain, ``gain``.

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
    goal_test : GoalTest
        The goal condition at a measurement time.
    """

    def __init__(self, system, start, obstacles, goal, bounds, control_bounds, p_safe,
                 gain=None, velocity_bounds=None, substeps=10, risk="uniform",
                 barrier_rate=None, check="barrier", sensing=None, gains=None):
        if not isinstance(system, LinearSystem | NonlinearSystem):
            raise ArgumentTypeError(
                f"system must be a LinearSystem or NonlinearSystem; got "
                f"{type(system).__name__}.", "system")
        self.system = system
        n, d = system.n_states, len(system.position)
        if not isinstance(start, GaussianBelief):
            raise ArgumentTypeError(
                f"start must be a GaussianBelief; got {type(start).__name__}.", "start")
        if start.n != n:
            raise DimensionError(f"start must be a belief of dimension {n}; got {start.n}.",
                                 "start")
        self.start = start
        try:
            self.obstacles = list(obstacles)
        except TypeError:
            raise ArgumentTypeError(f"obstacles must be a sequence of Polytopes; got "
                                    f"{type(obstacles).__name__}.", "obstacles") from None
        for i, o in enumerate(self.obstacles):
            _check_polytope(f"obstacles[{i}]", o, d)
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
        if isinstance(system, NonlinearSystem):
            reference = system.check_linearization(start.mean, "start")
            if gains is not None:
                raise ArgumentError("gains must be None for a nonlinear system (its gain is "
                                    "designed on every interval); got a choice of gains.",
                                    "gains")
            if gain is not None and not np.allclose(gain, reference, rtol=1e-6, atol=1e-9):
                raise ArgumentError("gain must be None for a nonlinear system (its gain is the "
                                    "LQR gain of the linearisation on every interval; tune "
                                    "it by NonlinearSystem(Qx=, Ru=)); got a gain.", "gain")
            self.gain = reference
        else:
            self.gain = lqr_gain(system) if gain is None else check_gain(system, gain, "gain")
        self.substeps = as_positive("substeps", substeps, integer=True)
        self.risk = as_choice("risk", risk, RISKS)
        self.check = as_choice("check", check, CHECKS)
        self.barrier_rate = (self.substeps / system.dt if barrier_rate is None
                             else as_positive("barrier_rate", barrier_rate))
        if sensing is not None:
            if not isinstance(sensing, Sensing):
                raise ArgumentTypeError(f"sensing must be a Sensing or None; got "
                                        f"{type(sensing).__name__}.", "sensing")
            sensing.validate(system)
        self.sensing = sensing
        self.gains = None if gains is None else _check_gains(system, gains)
        self.constraints = Constraints.build(
            system, self.obstacles, control_bounds=control_bounds, workspace=bounds,
            velocity_bounds=velocity_bounds,
        )
        M = self.constraints.n_constraints
        self.quantiles = np.full(M, risk_quantile(uniform_risk(self.p_safe, M)))
        self.goal_test = GoalTest(goal, system.position, self.p_safe)
        self._check_goal()
        self._check_start()

    # ---------------------------------------------------------------- derived
    @property
    def n_constraints(self):
        """``M``: one per obstacle, every keep-in face and every control face."""
        return self.constraints.n_constraints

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
        """A copy of the problem with some constructor arguments changed.

        Parameters
        ----------
        **changes
            Constructor arguments to change (``p_safe=0.05``, ``check="dense"``, ...).

        Returns
        -------
        Problem
        """
        args = self.arguments()
        check_names("replace() got unknown arguments", changes, args)
        args.update(changes)
        if "substeps" in changes and "barrier_rate" not in changes and self._default_rate:
            args["barrier_rate"] = None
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
                    substeps=self.substeps, risk=self.risk, barrier_rate=self.barrier_rate,
                    check=self.check, sensing=self.sensing, gains=self.gains)

    @property
    def _default_rate(self):
        return self.barrier_rate == self.substeps / self.system.dt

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


def _check_gains(system, gains):
    """The gain choices as a tuple of floats (LQR weights) and (m, n) arrays."""
    if isinstance(gains, str | np.ndarray) and np.ndim(gains) != 3:
        raise ArgumentTypeError(f"gains must be a sequence of LQR weights or gain matrices; "
                                f"got {type(gains).__name__}.", "gains")
    try:
        items = list(gains)
    except TypeError:
        raise ArgumentTypeError(f"gains must be a sequence of LQR weights or gain matrices; "
                                f"got {type(gains).__name__}.", "gains") from None
    if not items:
        raise ArgumentError("gains must hold at least one gain; got an empty sequence.",
                            "gains")
    out = []
    for i, g in enumerate(items):
        if np.ndim(g) == 0:
            out.append(as_positive(f"gains[{i}]", g))
        else:
            out.append(check_gain(system, g, f"gains[{i}]"))
    return tuple(out)


def _check_polytope(name, value, dim):
    if not isinstance(value, Polytope):
        raise ArgumentTypeError(f"{name} must be a Polytope; got {type(value).__name__}.", name)
    if value.dim != dim:
        raise DimensionError(f"{name} must be {dim}-D; got a {value.dim}-D polytope.", name)
