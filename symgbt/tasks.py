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

from . import formulas
from ._docs import shared
from .barriers import risk_quantile
from .belief import IntervalGrid
from .constraints import GoalTest
from .errors import ArgumentError, ArgumentTypeError, DimensionError
from .geometry import Polytope

__all__ = ["Task", "ReachGoal", "TemporalTask", "TASKS", "task_from_dict"]


class Task(ABC):
    """What the robot must do (see the module docstring)."""

    #: The name of the kind of task (io).
    kind = None
    #: Whether the task has chance constraints of its own, checked on every interval's grid
    #: (:meth:`advance_grid`) rather than at measurement times (:meth:`advance`).
    dense = False
    #: The progress of a violated task (an interval that breaks it is invalid).
    VIOLATED = -1
    #: The chance constraints of its own that share ``P_safe`` with the world's.
    n_constraints = 0
    #: The region every plan ends in (the goal test's), or None.
    final_region = None
    #: The task's own regions by name (figures draw them).
    regions = {}

    def bind(self, problem):
        """The task for ``problem`` (its workspace coordinates, risks and grid); this one by
        default.

        Parameters
        ----------
        problem : Problem
            The problem the task is part of (its constraints and ``P_safe`` are set).

        Returns
        -------
        Task
        """
        return self

    def advance_grid(self, progress, t0, grid):
        """The progress after one interval from ``t0``, read on its grid (a dense task), or
        :attr:`VIOLATED`.

        Parameters
        ----------
        progress : int
            Progress at ``t0``.
        t0 : float
            The interval's start.
        grid : IntervalGrid
            The interval's belief (:meth:`symgbt.models.BeliefModel.interval_grid`).

        Returns
        -------
        int
        """
        raise NotImplementedError(f"{type(self).__name__} is not a dense task.")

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
    def rank(self, progress):
        """How far a progress state is from acceptance, in the task's own steps (the
        planners aim their goal bias at the lowest seen); 0 everywhere by default.

        {progress}

        Returns
        -------
        int
        """
        return 0

    @shared
    def group(self, progress):
        """A hashable key shared by the progress states that ask the same next (the planners
        grow such a group at a time, with its :meth:`target`); the state itself by default.

        {progress}

        Returns
        -------
        object
        """
        return progress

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
    def satisfied(self, positions, step):
        """Whether simulated rollouts did what the task asks.

        Parameters
        ----------
        positions : ndarray, shape (r, N, d)
            Workspace positions of ``r`` rollouts on the ``N`` fine steps of the plan.
        step : float
            Seconds between fine steps.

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
        self.goal = self.final_region = goal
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

    def satisfied(self, positions, step):
        """Whether each rollout's final position lies in the goal.

        Parameters
        ----------
        positions : ndarray, shape (r, N, d)
            Workspace positions of the rollouts (the last is read).
        step : float
            Unused.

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


class TemporalTask(Task):
    """A bounded signal-temporal-logic formula over regions of the workspace (:mod:`symgbt.stl`)
    with chance semantics, checked at every instant.

    **Chance semantics.** Each atom occurrence of the formula is a chance constraint that
    shares ``P_safe`` with the world's constraints: with ``M`` world constraints and ``K``
    atom occurrences, every one gets ``δ = P_safe / (M + K)`` (Boole at every instant). The
    atom ``A`` holds at ``t`` when ``P(p(t) ∈ A) ≥ 1 − δ``, bounded by Boole over ``A``'s faces
    (``δ/F`` each, the goal test's bound): every face's barrier ``h = g − hᵀp̄ − c(δ/F)σ ≥ 0``;
    ``!A`` holds when ``P(p(t) ∈ A) ≤ δ``, by the separating face of largest margin (an
    obstacle's barrier). On a grid of step ``h`` the instant ``t_j`` stands for
    ``[t_j, t_{j+1})``: the atom holds there when its barriers are ``≥ 0`` at both ends and,
    with the barrier condition of the model's check, ``ḣ + λh ≥ 0`` at ``t_j`` (so ``G``
    holds at every instant of its window, as the world's constraints do). The formula is
    then read on these values with the discrete-time semantics of :func:`symgbt.stl.satisfied`
    (``F[a,b]`` witnessed at a grid instant of ``[a, b]``).

    **What a plan guarantees**: at every instant, the probability that the robot breaks the
    world's constraints or an atom the formula needs then is at most ``P_safe`` (as the paper
    states it for obstacles). It does not bound the probability that a whole run violates
    the formula (nor that it collides somewhere); Monte Carlo reports that
    (``task_satisfaction_probability``).

    **Progress** is the formula progressed to the node's time (what must still hold), with
    the atoms' values there; a plan is accepted when the formula is decided true by its last
    instant, and an interval whose progression decides false is invalid. Every window must
    be decided within the plan: ``G[0,60] !B`` needs a plan of at least 60 s.

    Parameters
    ----------
    formula : str or Formula
        The formula (:func:`symgbt.stl.formula`); an atom ``goal`` that no region names is
        the problem's goal.
    regions : dict of str to Polytope
        The regions its atoms name, in workspace coordinates.
    """

    kind = "stl"
    dense = True
    horizon = None

    def __init__(self, formula, regions):
        formulas.check_regions(regions)
        self.regions = dict(regions)
        self._given = dict(regions)          # without the problem's goal (bind adds it)
        if isinstance(formula, str):
            self.text = formula
            self.formula = formulas.formula(formula, self.regions)
        elif isinstance(formula, formulas.Formula):
            self.formula, self.text = formula, str(formula)
            for a in formulas.atoms(formula):
                if a.name not in self.regions and a.name != formulas.GOAL:
                    raise ArgumentError(f"task: the atom {a.name!r} names no region; the "
                                        f"regions are {sorted(self.regions)}.", "task")
        else:
            raise ArgumentTypeError(f"task must be a formula (text or symgbt.stl.Formula); got "
                                    f"{type(formula).__name__}.", "task")
        self.occurrences = formulas.atoms(self.formula)
        self.n_constraints = len(self.occurrences)
        self._atoms = sorted(set(self.occurrences), key=str)
        self.position = None

    def bind(self, problem):
        regions = dict(self._given)
        if any(a.name == formulas.GOAL for a in self.occurrences) and formulas.GOAL not in regions:
            if problem.goal is None:
                raise ArgumentError("task names 'goal', the problem's goal; the problem has "
                                    "none (goal=None).", "task")
            regions[formulas.GOAL] = problem.goal
        task = TemporalTask(self.formula, regions)
        task.text, task._given = self.text, self._given
        task.position = list(problem.system.position)
        d = len(task.position)
        for name, r in task.regions.items():
            if r.dim != d:
                raise DimensionError(f"regions[{name!r}] must be a polytope of the workspace's "
                                     f"dimension {d}; got {r.dim}.", f"regions[{name!r}]")
        task.delta = problem.p_safe / (problem.constraints.n_constraints + self.n_constraints)
        task._faces = {name: r.unit_faces for name, r in task.regions.items()}
        task._c_out = float(risk_quantile(task.delta))
        task._c_in = {name: float(risk_quantile(task.delta / len(g)))
                      for name, (_, g) in task._faces.items()}
        task._bounds = problem.bounds
        task._table, task._ids, task._memo = [], {}, {}
        task._accepting = {}
        return task

    # ---------------------------------------------------------------- atoms on a belief
    def atom_values(self, grid):
        """Each atom's value on every segment ``[t_j, t_{j+1})`` of a grid and at its last
        point (see the class docstring).

        Parameters
        ----------
        grid : IntervalGrid
            An interval's belief.

        Returns
        -------
        segments : dict of Atom to ndarray of bool, shape (P − 1,)
        last : dict of Atom to bool
        """
        pos = self.position
        p = grid.means[:, pos]
        G = grid.Gamma[:, pos][:, :, pos]
        barrier = grid.rates is not None and grid.barrier_rate is not None
        seg, last = {}, {}
        for atom in self._atoms:
            H, g = self._faces[atom.name]
            var = np.einsum("fa,Pab,fb->Pf", H, G, H)
            sig = np.sqrt(np.maximum(var, 0.0))
            margin = p @ H.T - g                         # > 0: outside that face
            if atom.inside:
                h = -margin - self._c_in[atom.name] * sig              # every face
                point = np.all(h >= 0.0, axis=1)
            else:
                f = np.argmax(margin, axis=1)[:, None]
                sig = np.take_along_axis(sig, f, 1)
                h = np.take_along_axis(margin, f, 1) - self._c_out * sig
                point = h[:, 0] >= 0.0
            ok = point[:-1] & point[1:]
            if barrier:
                sign = -1.0 if atom.inside else 1.0
                Hf = H if atom.inside else H[f[:, 0]][:, None]         # (F, d) or (P, 1, d)
                pd = grid.rates[:, pos]
                Gd = grid.Gamma_rate[:, pos][:, :, pos]
                if atom.inside:
                    dm = sign * (pd @ H.T)
                    dvar = np.einsum("fa,Pab,fb->Pf", H, Gd, H)
                    c = self._c_in[atom.name]
                else:
                    dm = sign * np.einsum("Pfa,Pa->Pf", Hf, pd)
                    dvar = np.einsum("Pfa,Pab,Pfb->Pf", Hf, Gd, Hf)
                    c = self._c_out
                dsig = np.where(sig > 0, dvar / (2.0 * np.where(sig > 0, sig, 1.0)), 0.0)
                cond = dm - c * dsig + grid.barrier_rate * h
                ok &= np.all(cond >= 0.0, axis=1)[:-1]
            seg[atom] = ok
            last[atom] = bool(point[-1])
        return seg, last

    def _point_values(self, mean, Sigma, Lambda):
        """Each atom's value at one belief (its barriers only)."""
        G = Sigma + Lambda
        return self.atom_values(IntervalGrid(np.zeros(2), np.stack([mean, mean]), None,
                                             np.stack([G, G]), None, None))[1]

    # ---------------------------------------------------------------- progress
    def _intern(self, formula, values, h):
        key = (formula, tuple(values[a] for a in self._atoms), h)
        i = self._ids.get(key)
        if i is None:
            i = self._ids[key] = len(self._table)
            self._table.append(key)
        return i

    def _step(self, formula, values, h):
        key = (formula, tuple(values[a] for a in self._atoms), h)
        out = self._memo.get(key)
        if out is None:
            out = self._memo[key] = formulas.progress(formula, values, h)
        return out

    @shared
    def formula_at(self, progress):
        """What must still hold at the time of a progress state.

        {progress}

        Returns
        -------
        Formula
        """
        return self._table[progress][0]

    def start(self, mean, Sigma, Lambda):
        return self._intern(self.formula, self._point_values(mean, Sigma, Lambda), None)

    def advance(self, progress, t, mean, Sigma, Lambda):
        raise NotImplementedError("a temporal task advances on the grid of every interval "
                                  "(advance_grid), not at measurement times.")

    def advance_grid(self, progress, t0, grid):
        f = self._table[progress][0]
        seg, last = self.atom_values(grid)
        h = round(float(grid.times[1] - grid.times[0]), 12)
        for j in range(len(grid.times) - 1):
            f = self._step(f, {a: bool(v[j]) for a, v in seg.items()}, h)
            if f == formulas.FALSE:
                return self.VIOLATED
        return self._intern(f, last, h)

    def accepting(self, progress):
        out = self._accepting.get(progress)
        if out is None:
            f, vals, h = self._table[progress]
            if f in (formulas.TRUE, formulas.FALSE) or h is None:
                out = f == formulas.TRUE
            else:
                out = formulas.progress(f, dict(zip(self._atoms, vals)), h) == formulas.TRUE
            self._accepting[progress] = out
        return out

    @shared
    def rank(self, progress):
        """How many regions the formula still asks to reach in a progress state (0 when it
        asks none; the planners' goal bias follows the lowest).

        {progress}

        Returns
        -------
        int
        """
        return len(formulas.pending_targets(self.formula_at(progress)))

    @shared
    def plan_signals(self, model, plan):
        """The atoms' chance values on every segment of a plan's grid (what its
        progression read).

        {model_and_plan}

        Returns
        -------
        signals : dict of Atom to ndarray of bool, shape (J,)
            ``J`` grid instants ``t_j = j h``, the last one the plan's end (its point value).
        h : float
            The grid step.
        """
        st = model.problem.start
        index = model.gain_index(plan) if model.can("designs_gains") else \
            plan.gain_choices()[1]
        # the interval starts as the model's check follows them (what a planner read), and
        # past an interval it rejects (a plan made elsewhere) as the belief goes on
        starts = list(model.follow(st.mean, st.Sigma, st.Lambda, plan.controls, index).beliefs)
        while len(starts) < len(plan.controls):
            i = len(starts) - 1
            starts.append(model.end_belief(*starts[i], plan.controls[i], int(index[i])))
        seg = {a: [] for a in self._atoms}
        last, h = self._point_values(*starts[0]), model.taus[1]
        for (mean, S, L), u, g in zip(starts, plan.controls, index):
            grid = model.interval_grid(mean, S, L, u, int(g))
            vals, last = self.atom_values(grid)
            for a in self._atoms:
                seg[a].append(vals[a])
            h = float(grid.times[1] - grid.times[0])
        return {a: np.concatenate(seg[a] + [[last[a]]]) for a in self._atoms}, h

    @shared
    def requirements(self, model, plan):
        """The atoms a plan's satisfaction of the formula rests on, instant by instant: for
        ``G`` every instant of its window, for ``F`` and ``U`` the first instant of the
        window that witnesses them (:attr:`witnesses`), for ``|`` the first operand that
        holds. Each is a chance constraint of the plan at that instant.

        {model_and_plan}

        Returns
        -------
        needed : dict of int to set of Atom
            Grid instant ``j`` (time ``j h``) → the atoms needed there.
        witnesses : list of (str, (float, float), float)
            Each ``F``/``U`` witnessed: its operand, its window from ``t0`` and the time of
            its witness (:attr:`symgbt.Plan.witnesses`).
        h : float
            The grid step.
        """
        signals, h = self.plan_signals(model, plan)
        J = len(next(iter(signals.values())))
        witnesses = []

        def _witness(operand, f, t, k):
            """(operand, its window from t0, the witness's time) of an F or U read at t."""
            return (str(operand), (round(t * h + f.a, 9), round(t * h + f.b, 9)),
                    round((t + k) * h, 9))

        def every(reqs):
            """The requirements of every operand, None when one cannot hold."""
            out = []
            for r in reqs:
                if r is None:
                    return None
                out += r
            return out

        def need(f, t):
            if t >= J:
                return None
            if isinstance(f, formulas.Atom):
                return [(f, t)] if signals[f][t] else None
            if f == formulas.TRUE:
                return []
            if f == formulas.FALSE:
                return None
            if isinstance(f, formulas.And):
                return every(need(g, t) for g in f.args)
            if isinstance(f, formulas.Or):
                return next((r for r in (need(g, t) for g in f.args) if r is not None), None)
            ia, ib = formulas.window_steps(f.a, f.b, h)
            if isinstance(f, formulas.Always):
                return every(need(f.arg, t + k) for k in range(ia, ib + 1))
            if isinstance(f, formulas.Eventually):
                for k in range(ia, ib + 1):
                    r = need(f.arg, t + k)
                    if r is not None:
                        witnesses.append(_witness(f.arg, f, t, k))
                        return r
                return None
            before = []
            for k in range(ib + 1):
                if k >= ia:
                    r = need(f.right, t + k)
                    if r is not None:
                        witnesses.append(_witness(f.right, f, t, k))
                        return before + r
                r = need(f.left, t + k)
                if r is None:
                    return None
                before += r
            return None

        found = need(self.formula, 0)
        # a G's instances share witnesses; a plan that does not satisfy the formula claims none
        witnesses = list(dict.fromkeys(witnesses)) if found is not None else []
        needed = {}
        for atom, t in found or ():
            needed.setdefault(t, set()).add(atom)
        return needed, witnesses, h

    @shared
    def group(self, progress):
        """The regions the formula still asks for, in order (:func:`symgbt.stl.pending_targets`).

        {progress}

        Returns
        -------
        tuple of str
        """
        return tuple(formulas.pending_targets(self.formula_at(progress)))

    def distance(self, mean, progress=0):
        names = formulas.pending_targets(self.formula_at(progress))
        if not names:
            return 0.0
        return float(self.regions[names[0]].signed_distance(mean[self.position]))

    def target(self, progress=0):
        names = formulas.pending_targets(self.formula_at(progress))
        return self.regions[names[0]] if names else self._bounds

    def satisfied(self, positions, step):
        """Whether each rollout satisfies the formula (positions exactly in or out of each
        region; the discrete-time semantics on the fine grid).

        Parameters
        ----------
        positions : ndarray, shape (r, N, d)
            Workspace positions of the rollouts on the fine grid from ``t0``.
        step : float
            Seconds between fine steps.

        Returns
        -------
        ndarray of bool, shape (r,)
        """
        signals = self.signals(positions)
        return formulas.satisfied(self.formula, signals, step)[:, 0]

    def signals(self, positions):
        """Whether each position lies in each region (closed), per positive atom.

        Parameters
        ----------
        positions : ndarray, shape (..., d)
            Workspace positions.

        Returns
        -------
        dict of Atom to ndarray of bool, shape (...)
        """
        out = {}
        for name, r in self.regions.items():
            H, g = r.H, r.g
            out[formulas.Atom(name)] = np.all(positions @ H.T <= g + 1e-12, axis=-1)
        return out

    def to_dict(self):
        return {"kind": self.kind, "formula": self.text,
                "regions": {k: r.to_dict() for k, r in self._given.items()}}

    def __repr__(self):
        return f"TemporalTask({self.text!r})"


#: The kinds of task by name.
TASKS = {ReachGoal.kind: ReachGoal, TemporalTask.kind: TemporalTask}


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
    if kind == TemporalTask.kind:
        return TemporalTask(data["formula"], {k: Polytope.from_dict(r)
                                              for k, r in data["regions"].items()})
    return ReachGoal(goal, position, p_safe)
