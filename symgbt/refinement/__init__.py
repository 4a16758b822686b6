"""Convex refinement of plans: sequential convex programming solved by Clarabel.

For a belief model whose mean is affine in the nominal controls and whose covariances do not
depend on them (the LTI models, :meth:`symgbt.models.BeliefModel.affine_belief`), every
chance constraint of the check is linear in the controls once its separating half-space is
held fixed: at each check point ``αᵀx̄ − γ − c(δ)σ ≥ 0`` with ``σ = sqrt(αᵀΓα)`` fixed, the
barrier condition ``αᵀ(ẋ̄ + λx̄) − λγ − c(δ)(σ̇ + λσ) ≥ 0`` likewise, the control faces
``βᵀu − η − c(δ)σ_u ≥ 0`` (and their condition), and the goal test's faces. Refining a plan
is then a convex program (a second-order cone program for the path length); :func:`refine`
solves it in a trust region around the current controls, re-separates at the new means
(closed form for boxes, the face of largest margin for general polytopes: the half-spaces
the model's check takes) and repeats. Any half-space whose complement holds the obstacle
proves the constraint, so the program's solution keeps every constraint that the program
states; it is kept only if the model's own check accepts every interval of it and it meets
the goal test, so a refined plan has exactly the guarantee of an unrefined one.

With ``allocation="optimal"`` the risks are decision variables too, one per interval and
constraint with ``Σ_j δ_ij ≤ P_safe`` on every interval (so at every instant). ``c(δ)`` is
convex and decreasing on ``(0, 1/2)``: its chord interpolant ``ĉ`` on a geometric grid of
breakpoints lies above it and is the largest of its chords, so ``C ≥ ĉ(δ)`` is linear and
``αᵀx̄ − γ − σC ≥ 0`` is sound; where a condition needs ``c`` from below, a tangent at the
current risk bounds it (``c`` is convex). The refined plan is then checked with
``risk="tight"`` (each constraint's needed risk, summed against ``P_safe``), the check
whose guarantee that allocation has.

A nonlinear robot's belief is affine in its controls only to first order: its programs are
posed on the linearisation about the current iterate (the nominal's sensitivities on the
grid, the iterate's covariances and gains held, :meth:`AffineBelief` with ``exact=False``),
re-linearised after every accepted step; the trust region and the model's own check, which
accepts or rejects every candidate, keep the guarantee exactly as above. Shortcuts, which
move whole windows far from the plan, are for exact maps only.

The programs move a plan within its homotopy class (the side of each obstacle is held with
its half-space); shortcuts over windows of intervals come first (the straightest controls
between the window's end means, a straight segment for the single integrator), kept under
the same check.

What does not change with the iterate (dynamics, objective, the control faces of a fixed
allocation, the chords) is assembled once per plan length as sparse matrices; each program
adds the state constraints near activity (constraint generation adds any the solution breaks)
and goes to Clarabel in conic form. (Posed through cvxpy, the same program cost 40 ms of
canonicalisation per solve, and 8 s to compile once as a DPP problem with the half-spaces
as parameters, against 20–80 ms for Clarabel itself: too slow for a planner's loop.)
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numpy as np

from .. import models
from .._docs import shared
from .._validation import as_choice, as_positive
from ..errors import ArgumentError, ArgumentTypeError
from ..plan import Plan
from ..problem import Problem
from ._program import _Program, _uniform_risks, _WindowMaps

__all__ = ["refine", "RefineResult", "RefineStatus", "Refiner", "OBJECTIVES", "ALLOCATIONS"]

#: What a refinement minimises: the nominal path length (the planners' cost) or the control
#: energy ``Σ |ǔ_k|² Δt``.
OBJECTIVES = ("length", "energy")
#: The risks: the problem's allocation, or risks chosen by the program.
ALLOCATIONS = ("fixed", "optimal")

#: Relative cost decrease below which the refinement has converged.
_TOLERANCE = 5e-3


class RefineStatus(enum.Enum):
    """How a refinement ended."""

    #: The cost stopped improving.
    CONVERGED = "converged"
    #: ``max_iterations`` programs were solved.
    MAX_ITERATIONS = "max iterations"
    #: The time limit ran out.
    TIME_LIMIT = "time limit"
    #: No iterate was accepted (the trust region shrank to nothing); the plan is the input.
    UNCHANGED = "unchanged"


@dataclass
class RefineResult:
    """The result of :func:`refine`.

    Attributes
    ----------
    plan : Plan
        The refined plan (the input plan when no iterate was accepted).
    cost : float
        Its cost (the objective's).
    history : list of float
        The cost of every accepted iterate, the input plan's first.
    status : RefineStatus
        How it ended.
    problem : Problem
        The input problem (the plan's :attr:`~symgbt.Plan.settings` say how it was
        checked: with ``allocation="optimal"``, ``risk="tight"``).
    allocation : ndarray or None, shape (k, M)
        The risk of every interval and constraint (``allocation="optimal"``).
    iterations : int
        Programs solved.
    rejected : int
        Iterates the model's check or the goal test refused (each shrinks the trust region).
    elapsed : float
        Seconds, the program's first build included.
    build_time, solve_time : float
        Seconds building the program and in the solver.
    times : list of float
        Seconds from the start at each accepted iterate (the input's at 0).
    original : Plan or None
        The plan that was refined.
    """

    plan: Plan
    cost: float
    history: list
    status: RefineStatus
    problem: Problem
    allocation: np.ndarray | None
    iterations: int
    rejected: int
    elapsed: float
    build_time: float
    solve_time: float
    times: list = field(default_factory=list)
    original: Plan | None = None

    def plot(self, axes=None):
        """The plans before and after, the cost per iterate and the allocation
        (:func:`symgbt.plotting.plot_refinement`).

        Parameters
        ----------
        axes : sequence of matplotlib Axes, optional
            Where to draw.

        Returns
        -------
        list of matplotlib artists
        """
        from ..plotting import plot_refinement

        return plot_refinement(self.problem, self.original, self, axes=axes)

    @property
    def improvement(self):
        """``1 − cost / history[0]``: the share of the input's cost saved."""
        return 1.0 - self.cost / self.history[0] if self.history[0] > 0 else 0.0


@shared
class Refiner:
    """Refines plans of one problem and belief model (:func:`refine` makes one per call; a
    planner keeps one per search, so the programs of each plan length are built once).

    {problem}
    mode : str
        The belief model (:data:`symgbt.models.MODES`).
    objective : {"length", "energy"}
        What to minimise.
    allocation : {"fixed", "optimal"}
        The problem's risks, or risks chosen by the program (checked with ``risk="tight"``).
    gain : array_like, optional
        The feedback gain of the model (its default otherwise).
    backend : {"auto", "jit", "sx"}
        Kernel backend of the model's check.
    model : BeliefModel, optional
        The model to check with (a planner's own; used unless the risks are variable, which
        are checked with ``risk="tight"``).
    shortcuts : bool
        Try shortcuts over windows of intervals first (see :meth:`refine`).
    settings : CheckSettings, optional
        How the plans are checked (the model's, else the problem's); with
        ``allocation="optimal"`` the same with ``risk="tight"``.
    """

    def __init__(self, problem, mode="ct", objective="length", allocation="fixed", gain=None,
                 backend="auto", model=None, shortcuts=True, settings=None):
        if not isinstance(problem, Problem):
            raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                    "problem")
        self.objective = as_choice("objective", objective, OBJECTIVES)
        self.allocation = as_choice("allocation", allocation, ALLOCATIONS)
        self.problem = problem
        if settings is None:
            settings = problem.settings if model is None else model.settings
        self.settings = settings.replace(risk="tight") if allocation == "optimal" else settings
        if model is None or allocation == "optimal":
            model = models.model(problem, mode, gain=gain, backend=backend,
                                 settings=self.settings)
        self.model = model
        model.require("refine", "plan", "a convex refinement")
        self.shortcuts = bool(shortcuts)
        self._gains = None                        # the gain index of each interval
        self._programs = {}
        self.build_time = 0.0

    # ---------------------------------------------------------------- evaluation
    @shared
    def cost(self, controls):
        """The objective of ``controls``: the planners' ``"length"`` on the dense grid (as
        :meth:`Plan.length`) or the energy.

        {controls}

        Returns
        -------
        float
        """
        if len(controls) == 0:
            return 0.0
        controls = np.asarray(controls, float)
        return self._program(len(controls), controls=controls).cost(controls)

    def _set_gains(self, gains, k):
        """Hold the gain index of each of ``k`` intervals (None: the model's one gain)."""
        self._gains = None if gains is None or self.model.n_gains == 1 else \
            self.model._gain_indices(gains, k)

    @shared
    def accepts(self, controls, gains=None):
        """Whether the model's check passes every interval of ``controls`` from the start and
        the last belief meets the goal test.

        {controls}
        gains : array_like of int, shape (k,), optional
            The gain index of each interval (a plan that chose one per edge); the ones the
            refinement holds by default.

        Returns
        -------
        bool
        """
        if gains is not None:
            self._set_gains(gains, len(controls))
        b, task = self.problem.start, self.problem.task
        g = self._gain_of(len(controls))
        if task.dense:              # its own constraints along the whole plan
            run = self.model.follow(b.mean, b.Sigma, b.Lambda, controls, g, task,
                                    task.start(b.mean, b.Sigma, b.Lambda), 0.0, False)
            return run.failure is None and bool(task.accepting(run.progress))
        run = self.model.follow(b.mean, b.Sigma, b.Lambda, controls, g)
        if run.failure is not None:
            return False
        return bool(task.accepting(task.along(run.beliefs, self.problem.system.dt)))

    def _gain_of(self, k):
        """The gain index of each of ``k`` intervals (the first gain without a choice)."""
        return 0 if self._gains is None else self._gains[:k]

    def _program(self, k, optimal=False, controls=None):
        """The program of ``k`` intervals, for the measurements ``controls`` make (with
        sensing regions the schedule is held fixed in the program; the model's check of
        each candidate decides) and the refinement's gains. A model whose map is a
        linearisation (a nonlinear robot) has it rebuilt about ``controls`` whenever they
        change."""
        schedule = None if controls is None else self.model.schedule(controls)
        key = (k, optimal,
               None if schedule is None else tuple(R is None or R.tobytes()
                                                   for R in schedule.noises),
               None if self._gains is None else self._gains.tobytes())
        prog = self._programs.get(key)
        if prog is None or (not prog.ab.exact and controls is not None
                            and not np.array_equal(prog.at, controls)):
            t = time.perf_counter()
            ab = self.model.affine_belief(k, schedule=schedule, gains=self._gains,
                                          controls=controls)
            self._programs[key] = prog = _Program(self, ab, optimal)
            prog.at = None if controls is None else np.array(controls, dtype=float)
            self.build_time += time.perf_counter() - t
        return prog

    # ---------------------------------------------------------------- refinement
    def refine(self, controls, max_iterations=20, time_limit=None, clock=None, gains=None):
        """Refine a plan's controls (see :func:`refine`). With ``allocation="optimal"`` the
        problem's risks come first and the risks are set free from the result, so the
        optimal allocation is never costlier than the fixed one.

        Parameters
        ----------
        controls : ndarray, shape (k, m)
            Controls that the model's check accepts and that meet the goal test.
        max_iterations : int
            Most programs solved (both phases together).
        time_limit : float, optional
            Seconds.
        clock : float, optional
            ``time.perf_counter()`` at the start of the budget (now by default).
        gains : array_like of int, shape (k,), optional
            The gain index of each interval in the model's gains (a plan that chose one per
            edge); held fixed.

        Returns
        -------
        RefineResult
        """
        t0 = time.perf_counter() if clock is None else clock
        max_iterations = as_positive("max_iterations", max_iterations, integer=True)
        if time_limit is not None:
            time_limit = as_positive("time_limit", time_limit)
        U = np.array(controls, dtype=float)
        self._set_gains(gains, len(U))
        original = Plan.from_model(self.model, U, self._gains)
        build0 = self.build_time
        run = _Run(self.cost(U), time.perf_counter() - t0)
        if len(U) and self.shortcuts:
            U = self._shortcut(U, run, t0, time_limit)
        if len(U) and run.status is not RefineStatus.TIME_LIMIT:
            phases = [False] + ([True] if self.allocation == "optimal" else [])
            for optimal in phases:
                alloc = _uniform_risks(self.problem, len(U)) if optimal else None
                U, alloc = self._phase(optimal, U, alloc, run, max_iterations, time_limit, t0)
                if run.status in (RefineStatus.TIME_LIMIT, RefineStatus.MAX_ITERATIONS):
                    break
            run.alloc = alloc
        elif len(U) == 0:
            run.status = RefineStatus.CONVERGED
        if run.status is RefineStatus.CONVERGED and len(run.history) == 1 and run.rejected:
            run.status = RefineStatus.UNCHANGED
        return RefineResult(Plan.from_model(self.model, U, self._gains), run.history[-1],
                            run.history,
                            run.status, self.problem,
                            None if run.alloc is None else run.alloc.copy(), run.iterations,
                            run.rejected, time.perf_counter() - t0, self.build_time - build0,
                            run.solve_time, run.times, original)

    def _phase(self, optimal, U, alloc, run, max_iterations, time_limit, t0):
        """Programs around the current iterate until the cost stops improving (the program
        of the iterate's measurements, with sensing regions)."""
        prog = self._program(len(U), optimal, U)
        radius = prog.initial_radius
        cost = run.history[-1]
        run.status = RefineStatus.MAX_ITERATIONS
        while run.iterations < max_iterations:
            if time_limit is not None and time.perf_counter() - t0 >= time_limit:
                run.status = RefineStatus.TIME_LIMIT
                break
            run.iterations += 1
            prog = self._program(len(U), optimal, U)   # the iterate's measurements
            ts = time.perf_counter()
            new = prog.solve(U, alloc, radius)
            run.solve_time += time.perf_counter() - ts
            if new is not None and cost - new[2] < _TOLERANCE * cost:
                run.status = RefineStatus.CONVERGED  # the program promises nothing cheaper
                break
            new = None if new is None else self._line_search(U, alloc, *new[:2])
            if new is not None:
                c = self.cost(new[0])
                if c < cost:
                    gain = (cost - c) / max(cost, 1e-300)
                    U, alloc, cost = new[0], new[1], c
                    run.history.append(c)
                    run.times.append(time.perf_counter() - t0)
                    if gain < _TOLERANCE:
                        run.status = RefineStatus.CONVERGED
                        break
                    radius = min(2.0 * radius, prog.max_radius)
                    continue
            run.rejected += 1
            radius *= 0.5
            if radius < 1e-3 * prog.initial_radius:
                run.status = RefineStatus.CONVERGED
                break
        return U, alloc

    def _shortcut(self, U, run, t0, time_limit, rounds=1, min_gain=1e-3):
        """Shortcuts before the convex programs (which only move a plan within its
        homotopy class): replace the controls of a window of intervals ``[a, b)`` by the
        controls that bring the mean from ``x_a`` to the same ``x_b`` with the least sum of
        squared steps of the nominal position on the dense grid (for equal steps, the least
        such sum is a straight line at constant speed: the single integrator's window is a
        straight segment), and keep them when they lower the cost and the model's check
        passes the window. The covariances do not depend on the controls and the mean is
        unchanged from ``b`` on, so only the window is priced and checked. Windows from the
        longest, every start ``a``, ``rounds`` sweeps; a window must save ``min_gain`` of the
        cost to be checked (measured on the suite: one sweep and 0.1 % keep nearly all of
        the gain of more and cost a fraction of their time)."""
        mdl = self.model
        prog = self._program(len(U), controls=U)        # its interval costs
        ab = prog.ab
        if not ab.exact:          # a window far from the plan is beyond its linearisation
            return U
        k, m = len(U), ab.Psi.shape[2]
        starts = self._beliefs(U)                          # (Sigma, Lambda) at each t_i
        if starts is None:
            return U
        maps = _WindowMaps(ab, list(self.problem.constraints.position), k)
        energy = self.objective == "energy"
        dt = self.problem.system.dt
        d, S = maps.d, maps.S
        cons = self.problem.constraints

        def inside(P):
            """Per window (last axis), whether a dense position lies in an obstacle (the
            window surely fails); ``P`` has shape (points, d, windows)."""
            hit = np.zeros(P.shape[2], dtype=bool)
            for lo, hi in zip(cons.box_lo, cons.box_hi):
                hit |= np.any(np.all((P > lo[:, None]) & (P < hi[:, None]), axis=1), axis=0)
            for H, g in cons.polytopes:
                hit |= np.any(np.all(np.einsum("fd,pdw->pfw", H, P) < g[:, None], axis=1),
                              axis=0)
            return hit

        for _ in range(rounds):
            improved = False
            X = ab.means(U)
            per = prog.interval_costs(U)
            total = per.sum()
            for length in range(k, 1, -1):
                if time_limit is not None and time.perf_counter() - t0 >= time_limit:
                    run.status = RefineStatus.TIME_LIMIT
                    return U
                Ma, Mb, Tx, Tw = maps(length)
                a0 = 0
                while a0 <= k - length:
                    # every window of this length from a0 at once: controls, positions, cost
                    A_ = np.arange(a0, k - length + 1)
                    W = Ma @ X[A_].T + Mb @ X[A_ + length].T                # (l m, windows)
                    P = (Tx @ X[A_].T + Tw @ W).reshape(length * S, d, len(A_))
                    if energy:
                        new = np.sum(W * W, axis=0) * dt
                    else:
                        new = np.sum(np.sqrt(np.sum(np.diff(P, axis=0) ** 2, axis=1)), axis=0)
                    cs = np.concatenate([[0.0], np.cumsum(per)])
                    old = cs[A_ + length] - cs[A_]
                    good = np.flatnonzero(new < old - min_gain * total)
                    if len(good):
                        good = good[~inside(P[:, :, good])]
                    a0 = k - length + 1
                    for i in good:
                        a = int(A_[i])
                        cand = U.copy()
                        cand[a:a + length] = W[:, i].reshape(length, m)
                        if (self.accepts(cand) if self.problem.task.dense else
                                self._window_ok(mdl, X[a], starts[a], cand[a:a + length],
                                                self._gains, a)):
                            U, improved = cand, True
                            X = ab.means(U)
                            per = prog.interval_costs(U)
                            run.history.append(self.cost(U))
                            run.times.append(time.perf_counter() - t0)
                            a0 = a + 1                 # the rest of this length, afresh
                            break
            if not improved:
                break
        return U

    def _beliefs(self, U):
        """``(Sigma, Lambda)`` at the start of every interval of ``U`` (None if it fails)."""
        b = self.problem.start
        run = self.model.follow(b.mean, b.Sigma, b.Lambda, U, self._gain_of(len(U)))
        if run.failure is not None:
            return None
        return [(S, L) for _, S, L in run.beliefs[:-1]]

    @staticmethod
    def _window_ok(mdl, x, belief, controls, gains, a):
        S, L = belief
        g = 0 if gains is None else gains[a:a + len(controls)]
        return mdl.follow(x, S, L, controls, g).failure is None

    def _line_search(self, U, alloc, newU, new_alloc, steps=5):
        """The program's solution, or the first of the points halfway, a quarter of the way,
        ... toward it that the model's check and the goal test accept (every such point
        satisfies the program, whose constraints are linear; the check decides). None when
        none is accepted."""
        theta = 1.0
        for _ in range(steps):
            cand = U + theta * (newU - U)
            if self.accepts(cand):
                a = None if alloc is None else alloc + theta * (new_alloc - alloc)
                return cand, a
            theta *= 0.5
        return None


@dataclass
class _Run:
    """The running record of one refinement."""

    cost0: float
    time0: float
    status: RefineStatus = RefineStatus.CONVERGED
    iterations: int = 0
    rejected: int = 0
    solve_time: float = 0.0
    alloc: np.ndarray | None = None

    def __post_init__(self):
        self.history, self.times = [self.cost0], [self.time0]


def refine(problem, plan, objective="length", allocation="fixed", max_iterations=20,
           time_limit=None):
    """Refine a plan by sequential convex programming (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem the plan was made for.
    plan : Plan or PlanResult
        A plan that the model's check accepts and that meets the goal test (a solved
        result's plan).
    objective : {"length", "energy"}
        The nominal path length (the planners' cost) or the control energy.
    allocation : {"fixed", "optimal"}
        The problem's risks, or risks chosen by the program per interval and constraint
        (the refined plan is checked with ``risk="tight"``).
    max_iterations : int
        Most convex programs solved.
    time_limit : float, optional
        Seconds.

    Returns
    -------
    RefineResult

    Raises
    ------
    ArgumentError
        When the plan is not one of the problem, its model has no affine belief, or it does
        not pass the model's check and the goal test.

    Notes
    -----
    The guarantee kept is the check's, at every instant. A refined plan runs closer to its
    constraints for longer, so the probability of a collision somewhere along the whole plan
    rises, most with ``allocation="optimal"`` (docs/results measures it).
    """
    from ..plan import PlanResult

    if isinstance(plan, PlanResult):
        if not plan.solved:
            raise ArgumentError("plan must be a solved result (a plan that reaches the goal); "
                                f"got status {plan.status.value!r}.", "plan")
        plan = plan.plan
    if not isinstance(plan, Plan):
        raise ArgumentTypeError(f"plan must be a Plan or PlanResult; got "
                                f"{type(plan).__name__}.", "plan")
    plan.check_problem(problem, "the plan is refined on this problem")
    model, index = models.plan_model(problem, plan)
    ref = Refiner(problem, plan.mode, objective, allocation,
                  gain=None if model.can("designs_gains") else model.gains, model=model)
    if not ref.accepts(plan.controls, index):
        raise ArgumentError("plan must pass the model's check and the goal test to be "
                            "refined; it does not" + (" with risk='tight'" if allocation
                                                      == "optimal" else "") + ".", "plan")
    return ref.refine(plan.controls, max_iterations, time_limit, gains=index)
