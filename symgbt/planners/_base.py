"""What GBT-RRT and GBT-SST share: parameters, sampling, edge propagation, results.

A planner asks the belief model (:mod:`symgbt.models`) everything that depends on the model:
the nominal control of an edge toward a sample (the model's steering, from candidate
controls the planner draws), the check of each interval and the belief after it, the cost
of an interval, and whether any plan can exist at all. An edge from a node lasts
``1 .. max_steps`` measurement intervals (drawn uniformly) under one nominal control; it is
checked interval by interval and the goal test applied at each measurement time; with
``keep_prefix=True`` the valid intervals before a violation are kept as an edge of their own.

Everything one solve works on lives in a :class:`_Search` record, so a planner object holds
only its parameters (and, afterwards, ``tree_``) and :meth:`TreePlanner.solve` is re-entrant.
"""

from __future__ import annotations

import logging
import math
import numbers
import time

import numpy as np

from .._validation import as_array, as_bool, as_choice, as_covariance
from ..errors import ArgumentError
from ..plan import Plan, PlanStatus
from ..refinement import ALLOCATIONS, Refiner
from ._planner import COSTS, Found, Planner, interval_cost, run_costs, target_box
from ._tree import BeliefTree
from .termination import SearchState

__all__ = ["TreePlanner"]

log = logging.getLogger("symgbt")

_BACKENDS = ("auto", "jit", "sx")
_BLOCK = 512


class _Stream:
    """Random numbers drawn in blocks (one generator call per block, not per use).

    ``controls[i]`` holds the ``nc`` candidate controls of iteration ``i`` already scaled
    into the bounding box of ``U``, plus one spare row for the steering control.
    """

    def __init__(self, rng, ns, nc, max_steps, ulo, uhi, n_gains=1, focus=False):
        self.rng, self.ns, self.nc, self.max_steps = rng, ns, nc, max_steps
        self.ulo, self.uspan = ulo, uhi - ulo
        self.n_gains, self.focus = n_gains, focus
        self.gains = np.zeros(_BLOCK, dtype=np.int64)
        self.i = _BLOCK

    def refill(self):
        r = self.rng
        self.unit = r.random((_BLOCK, self.ns))
        self.bias = r.random(_BLOCK)
        self.steps = r.integers(1, self.max_steps + 1, _BLOCK)
        m = self.ulo.shape[0]
        self.controls = np.empty((_BLOCK, self.nc + 1, m))
        self.controls[:, : self.nc] = self.ulo + r.random((_BLOCK, self.nc, m)) * self.uspan
        if self.n_gains > 1:     # drawn only when there is a choice: fixed-gain streams unchanged
            self.gains = r.integers(0, self.n_gains, _BLOCK)
        if self.focus:           # likewise for a task with progress of its own
            self.pick = r.random((_BLOCK, 2))
        self.i = 0


#: The share of samples that a task with progress of its own spends on one group of nodes
#: at a time (:meth:`_Search.focus`), and within those the share on the groups that have
#: come furthest.
FOCUS_SHARE, FURTHEST_SHARE = 0.5, 0.7
#: The share of focused samples that extend a group's latest nodes only, and the share of
#: its nodes that are the latest.
LATEST_SHARE = 0.3
#: The goal bias of a focused sample (toward its group's target), at least.
FOCUS_BIAS = 0.3


class _Search:
    """Everything one solve works on: the model, the tree, the random stream, the best plan.

    Parameters
    ----------
    planner : TreePlanner
        The planner (its parameters).
    problem : Problem
        The problem.
    model : BeliefModel
        The belief model.
    rng : numpy.random.Generator
        Randomness of the search.
    sample_cov : ndarray
        Covariance of the sampled belief.
    """

    def __init__(self, planner, problem, model, rng, sample_cov):
        s, b = problem.system, problem.start
        self.problem, self.model, self.task = problem, model, problem.task
        self.steer = model.steering(planner.max_steps)
        # whether the steering control joins the candidates: the planner's word, else the
        # steering's
        self.steer_control = (self.steer.adds_control if planner.steer is None
                              else bool(planner.steer))
        if planner.n_candidates == 0 and not self.steer_control:
            raise ArgumentError("n_candidates must be >= 1 when steer is False (given, or "
                                f"the {model.mode!r} model's steering's default); got 0.",
                                "n_candidates")
        self.key_index = problem.sample_indices
        self.tree = BeliefTree(s.n_states, s.n_controls, planner.max_steps, self.key_index,
                               sample_cov, metric=model.metric(self.key_index, sample_cov))
        self.root = self.tree.add(-1, b.mean, b.Sigma, b.Lambda, 0.0,
                                  np.zeros((0, s.n_controls)),
                                  progress=self.task.start(b.mean, b.Sigma, b.Lambda))
        ulo, uhi = problem.control_bounds.bounding_box()
        self.stream = _Stream(rng, len(self.key_index), planner.n_candidates,
                              planner.max_steps, ulo, uhi, model.n_gains, self.task.dense)
        # Sampling: uniform over the sampled coordinates, or in the task's target region's
        # part of the workspace (its bounding box, rejected into the polytope) with goal_bias.
        lo, hi = problem.sample_bounds
        self.lo, self.span = lo, hi - lo
        self.mask, self._groups = None, {}
        self.glo, self.gspan, self.goal_H, self.goal_g = self._target_box(
            self.task.target(self.tree.progress[self.root]))
        self.d = len(s.position)
        self.dt = s.dt
        self.state = SearchState(0, 1, math.inf, 0.0)
        self.stats = {"rejected": {kind: 0 for kind in model.rejection_kinds}}
        self.best, self.best_cost, self.first, self.history = None, math.inf, None, []
        self.best_gains = None
        self.closest = (self.task.distance(b.mean), np.zeros((0, s.n_controls)),
                        np.zeros(0, dtype=np.int64))
        self.t0 = time.perf_counter()
        self.deadline = None
        # refinement of each new best solution (planner parameter ``refine``)
        self.refiner = None
        if planner.refine:
            objective = {"length": "length", "effort": "energy"}[planner.cost]
            self.refiner = Refiner(problem, model.mode, objective, planner.refine_allocation,
                                   model=model, settings=model.settings)
        self.refined, self.refined_cost, self.first_refined = None, math.inf, None
        self.refinements = []

    def record_solution(self, i, cost, elapsed=None):
        """A node that reached the goal at ``cost``: keep it when it is the best so far (and,
        with ``refine``, refine it; the tree and its pruning keep the unrefined cost)."""
        if cost < self.best_cost:
            elapsed = time.perf_counter() - self.t0 if elapsed is None else elapsed
            self.best_cost = cost
            self.best, self.best_gains = self.tree.edges_to(i)
            if self.first is None:
                self.first = elapsed
            self.history.append([elapsed, self.state.iteration + 1, cost])
            self.state.best_cost = cost
            if self.refiner is not None:
                self._refine(self.best, cost)

    def _refine(self, controls, cost):
        limit = None
        if self.deadline is not None:
            limit = self.deadline - time.perf_counter()
            if limit <= 0:
                return
        res = self.refiner.refine(controls, time_limit=limit, gains=self.best_gains)
        now = time.perf_counter() - self.t0
        self.refinements.append({"elapsed": now, "cost": cost, "refined_cost": res.cost,
                                 "iterations": res.iterations, "seconds": res.elapsed,
                                 "status": res.status.value})
        if res.cost < self.refined_cost:
            self.refined, self.refined_cost = res.plan.controls, res.cost
            self.refined_gains = self.best_gains
            self.refined_allocation = res.allocation
        if self.first_refined is None:
            self.first_refined = now

    def nearest(self, key):
        """The node nearest a sample (:meth:`BeliefTree.nearest`), only the focused group's
        in reach (:meth:`focus`)."""
        return self.tree.nearest(key, self.mask)

    def best_within(self, key, r2):
        """SST's selection (:meth:`BeliefTree.best_within`), only the focused group's nodes
        in reach (:meth:`focus`)."""
        return self.tree.best_within(key, r2, self.mask)

    def _target_box(self, target):
        return target_box(self.problem, target)

    def _group(self, progress):
        """``(key, rank, target box)`` of a progress state's group (:meth:`Task.group`)."""
        g = self._groups.get(progress)
        if g is None:
            key = self.task.group(progress)
            g = self._groups[progress] = (key, self.task.rank(progress),
                                          self._target_box(self.task.target(progress)))
        return g

    def focus(self, r, r_time):
        """Grow the search from one group of nodes of a task with progress of its own (the
        nodes whose task asks the same of them next, :meth:`Task.group`): with probability
        :data:`FURTHEST_SHARE` one of the groups that have come furthest (the lowest
        :meth:`Task.rank`), else any; ``r`` uniform in ``[0, 1)`` picks it. The sample's
        goal bias aims at that group's target and only its nodes are extended; with
        probability :data:`LATEST_SHARE` (``r_time``) only its latest nodes (the last
        :data:`LATEST_SHARE` of its times), so that a task with long windows grows on in
        time too.

        Parameters
        ----------
        r, r_time : float
            Uniform in ``[0, 1)``.

        Returns
        -------
        tuple
            The group's target box ``(lo, span, H, g)``.
        """
        tree = self.tree
        n = tree.size
        live = np.isfinite(tree.base[:n])
        ids, inv = np.unique(tree.progress[:n], return_inverse=True)
        info = [self._group(int(p)) for p in ids]
        keys = sorted({info[j][0]: info[j][1] for j in np.unique(inv[live])}.items(),
                      key=lambda kv: (kv[1], str(kv[0])))
        best = [k for k, rank in keys if rank == keys[0][1]]
        if r < FURTHEST_SHARE:
            key = best[int(r / FURTHEST_SHARE * len(best))]
        else:
            key = keys[int((r - FURTHEST_SHARE) / (1 - FURTHEST_SHARE) * len(keys))][0]
        member = np.array([g[0] == key for g in info])
        self.mask = live & member[inv]
        if r_time < LATEST_SHARE:
            depth = tree.depth[:n]
            self.mask &= depth >= np.quantile(depth[self.mask], 1.0 - LATEST_SHARE)
        return next(g[2] for g in info if g[0] == key)

    def arrived(self, j, reached, cost):
        """A node added: a solution when it reached the goal, else perhaps the closest."""
        if reached:
            self.tree.mark_goal(j)
            self.record_solution(j, cost)
        else:
            self.note_closest(j)

    def note_closest(self, i):
        """A node that did not reach the goal: keep it when it is the closest so far."""
        d = self.task.distance(self.tree.mean[i], self.tree.progress[i])
        if d < self.closest[0]:
            self.closest = (d, *self.tree.edges_to(i))


class TreePlanner(Planner):
    """Base class of the belief-tree planners: GBT-RRT, GBT-SST and RRBT.

    Parameters are stored as given and validated by :meth:`solve`
    (:class:`~symgbt.planners.Planner`).

    Parameters
    ----------
    goal_bias : float
        Probability of sampling in the goal, in [0, 1).
    max_steps : int
        Most measurement intervals of one edge (>= 1).
    n_candidates : int
        Controls drawn uniformly in ``U`` per iteration (>= 0).
    steer : bool or None
        Add the model's steering control to the candidates; None: as the model's steering
        says (:attr:`adds_control`).
    keep_prefix : bool
        Keep the valid intervals of an edge that fails later on.
    sample_cov : float or array_like
        Covariance of the sampled belief: a variance ``s`` (meaning ``s I``) or an
        ``(ns, ns)`` matrix over the sampled coordinates.
    cost : {"length", "duration", "effort"}
        Nominal path length in the workspace, plan duration, or control effort
        ``Σ |ǔ_k|² Δt``.
    backend : {"auto", "jit", "sx"}
        Backend of the interval kernel.
    refine : bool
        Refine every new best solution by convex programming (:func:`symgbt.refine`, the
        objective of ``cost``: the length, or the energy for ``"effort"``); the time counts
        in the budget. The tree, its pruning and the stop conditions keep the unrefined
        costs; the result is the best refined plan.
    refine_allocation : {"fixed", "optimal"}
        The risks of the refinement (``"optimal"``: the result is checked, and returned,
        with ``risk="tight"``).
    """

    def __init__(self, goal_bias=0.05, max_steps=5, n_candidates=4, steer=None,
                 keep_prefix=True, sample_cov=0.0, cost="length", backend="auto",
                 refine=False, refine_allocation="fixed"):
        self.goal_bias = goal_bias
        self.max_steps = max_steps
        self.n_candidates = n_candidates
        self.steer = steer
        self.keep_prefix = keep_prefix
        self.sample_cov = sample_cov
        self.cost = cost
        self.backend = backend
        self.refine = refine
        self.refine_allocation = refine_allocation

    # ---------------------------------------------------------------- validation
    def _validate(self, problem):
        p = self.get_params()
        gb = p["goal_bias"]
        if isinstance(gb, bool) or not (isinstance(gb, numbers.Real) and 0 <= gb < 1):
            raise ArgumentError(f"goal_bias must lie in [0, 1); got {gb!r}.", "goal_bias")
        v = p["max_steps"]
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
            raise ArgumentError(f"max_steps must be an integer >= 1; got {v!r}.", "max_steps")
        v = p["n_candidates"]
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 0:
            raise ArgumentError(f"n_candidates must be an integer >= 0; got {v!r}.",
                                "n_candidates")
        if p["steer"] is not None:
            as_bool("steer", p["steer"])
        as_bool("keep_prefix", p["keep_prefix"])
        as_choice("cost", p["cost"], COSTS)
        as_choice("backend", p["backend"], _BACKENDS)
        if as_bool("refine", p["refine"]) and p["cost"] == "duration":
            raise ArgumentError("refine must be False with cost='duration': a refinement "
                                "keeps the number of intervals, so it cannot shorten a plan; "
                                "got True.", "refine")
        as_choice("refine_allocation", p["refine_allocation"], ALLOCATIONS)
        self._validate_extra(problem)
        ns = len(problem.sample_indices)
        sc = p["sample_cov"]
        if np.isscalar(sc) and not isinstance(sc, str):
            if isinstance(sc, bool) or not (isinstance(sc, numbers.Real) and np.isfinite(sc)
                                            and sc >= 0):
                raise ArgumentError(f"sample_cov must be a variance >= 0 or an ({ns}, {ns}) "
                                    f"covariance; got {sc!r}.", "sample_cov")
            return float(sc) * np.eye(ns)
        return as_covariance("sample_cov", sc, n=ns)

    # ---------------------------------------------------------------- pieces
    def _sample(self, search):
        """A sampled mean on the sampled coordinates (goal-biased)."""
        st = search.stream
        i = st.i
        u = st.unit[i]
        box = (search.glo, search.gspan, search.goal_H, search.goal_g)
        search.mask = None
        bias = self.goal_bias
        if st.focus and st.pick[i, 0] < FOCUS_SHARE:
            box = search.focus(st.pick[i, 0] / FOCUS_SHARE, st.pick[i, 1])
            bias = max(bias, FOCUS_BIAS)
        if st.bias[i] < bias:
            d = search.d
            glo, gspan, H, h = box
            key = search.lo + u * search.span
            g = glo + u[:d] * gspan
            # rejection into a general goal polytope: fall back to the box sample
            if np.all(H @ g <= h):
                key[:d] = g
            return key
        return search.lo + u * search.span

    def _interval_cost(self, search, x, u):
        return interval_cost(self.cost, search.model, x, u)

    def _lower_bound(self, search, x, progress=0):
        """A lower bound of the cost from mean ``x`` to the task's acceptance (0 unless the
        cost is the length: then the task's bound, for reaching a goal the largest face
        violation, a lower bound of the distance)."""
        if self.cost != "length":
            return 0.0
        return search.task.lower_bound(x, progress)

    def _extend(self, search, i, key):
        """Propagate one edge from node ``i`` toward ``key``.

        Returns ``(mean, Sigma, Lambda, cost, controls, reached, gain, progress)`` of the new
        node (``gain``: the index of the edge's feedback gain, drawn per iteration when the
        model offers several; ``progress``: the task's), or None when no interval is valid;
        the caller decides whether to add it.
        """
        st, tree, model = search.stream, search.tree, search.model
        k = int(st.steps[st.i])
        g = int(st.gains[st.i])
        x = tree.mean[i]
        u = search.steer(x, key, k, st.controls[st.i], self.n_candidates,
                         search.steer_control)
        if u is None:
            return None
        U = np.empty((k, u.shape[0]))
        U[:] = u                                # the edge's controls, one row per interval
        run = model.follow(x, tree.Sigma[i], tree.Lambda[i], U, g, search.task,
                           tree.progress[i], tree.depth[i] * search.dt)
        if run.failure is not None:
            search.stats["rejected"][run.failure.kind] += 1
        beliefs = run.beliefs
        done = len(beliefs) - 1
        if done == 0 or (done < k and not run.reached and not self.keep_prefix):
            return None
        cost = tree.cost[i]
        for c in run_costs(self.cost, model, [b[0] for b in beliefs[:done]], u):
            cost += c
        x, S, L = beliefs[done]
        return x, S, L, cost, U[:done], run.reached, g, run.progress

    # ---------------------------------------------------------------- search
    def _warm_starts(self, warm_start, model):
        if warm_start is None:
            return None
        return [_warm_controls(w, model) for w in
                (warm_start if isinstance(warm_start, list) else [warm_start])]

    def _search(self, request):
        """Grow the tree until the stop condition holds (see :meth:`Planner.solve`)."""
        problem, model, stop, callback = request.problem, request.model, request.stop, \
            request.callback
        search = _Search(self, problem, model, request.rng, request.validated)
        stats, state, tree, st = search.stats, search.state, search.tree, search.stream
        if search.task.accepting(tree.progress[search.root]):
            search.record_solution(search.root, 0.0, elapsed=0.0)
        self._begin(search)
        if request.warm is not None:
            # branches in turn, until one reaches the goal
            stats["warm_intervals"] = [self._warm(search, *w) for w in request.warm
                                       if search.best is None]
        stats["setup_time"] = time.perf_counter() - request.setup_started
        t0 = search.t0 = time.perf_counter()
        if request.time_limit is not None:
            search.deadline = t0 + request.time_limit
        it, interrupted, every = 0, False, request.callback_every
        try:
            while not stop(state):
                if st.i == _BLOCK:
                    st.refill()
                it += 1
                self._iterate(search)
                st.i += 1
                state.iteration = it
                state.nodes = tree.n_alive
                state.elapsed = time.perf_counter() - t0
                if callback is not None and it % every == 0:
                    if callback(it, tree.n_alive, state.best_cost, state.elapsed):
                        break
        except KeyboardInterrupt:  # an interrupt ends the search; what it found is returned
            interrupted = True
            log.warning("%s search interrupted after %d iterations", self.name, it)
        elapsed = time.perf_counter() - t0
        self.tree_ = tree
        if callback is not None:
            callback(it, tree.n_alive, state.best_cost, elapsed)
        stats.update(
            iterations=it, nodes=tree.n_alive, nodes_added=tree.n_added, elapsed=elapsed,
            iterations_per_second=it / elapsed if elapsed > 0 else 0.0,
            time_to_first_solution=search.first, cost_history=search.history,
            memory_bytes=tree.nbytes, seed=request.seed, interrupted=interrupted,
        )
        stats.update(self._extra_stats(search))
        if search.refiner is not None:
            stats.update(refinements=search.refinements,
                         refine_time=sum(r["seconds"] for r in search.refinements),
                         time_to_first_refined=search.first_refined,
                         unrefined_cost=search.best_cost)
        gains = None
        if search.best is not None:
            controls, cost, gains = search.best, search.best_cost, search.best_gains
            if search.refined is not None and search.refined_cost < cost:
                # (refinement holds each interval's gain)
                controls, cost, gains = search.refined, search.refined_cost, \
                    search.refined_gains
                if search.refiner.allocation == "optimal":
                    model = search.refiner.model
                    stats["allocation"] = search.refined_allocation.tolist()
            status, msg = PlanStatus.SOLVED, "reached the goal"
        else:
            dist, controls, gains = search.closest
            cost = math.inf
            if len(controls) == 0:
                status, msg = PlanStatus.TIMEOUT, "stopped before any edge left the start"
            else:
                status = PlanStatus.APPROXIMATE
                msg = f"stopped without reaching the goal; the plan ends {dist:.3g} from it"
        log.info("%s-%s: %s after %d iterations, %d nodes, %.3g s", request.mode, self.name,
                 msg, it, tree.n_alive, elapsed)
        return Found(status, controls, gains, cost, msg, stats, model)

    def _warm(self, search, controls, gains):
        """Follow a warm start from the root in edges of at most ``max_steps`` intervals of
        one gain, each admitted as the planner admits its own (:meth:`_admit`); returns how
        many intervals entered the tree."""
        tree, model, task = search.tree, search.model, search.task
        i, done, k = search.root, 0, len(controls)
        while done < k:
            g = int(gains[done])
            end = done + 1
            while end < k and end - done < self.max_steps and gains[end] == g:
                end += 1
            x = tree.mean[i]
            run = model.follow(x, tree.Sigma[i], tree.Lambda[i], controls[done:end], g, task,
                               tree.progress[i], tree.depth[i] * search.dt)
            steps = len(run.beliefs) - 1
            if steps == 0:
                break
            cost = tree.cost[i]
            for (xj, _, _), u in zip(run.beliefs, controls[done:done + steps]):
                cost += self._interval_cost(search, xj, u)
            x1, S1, L1 = run.beliefs[-1]
            i = self._admit(search, i, (x1, S1, L1, cost, controls[done:done + steps],
                                        run.reached, g, run.progress))
            if i is None:
                break
            full = done + steps == end
            done += steps
            if run.reached or not full:
                break
        return done

    # subclass hooks
    def _admit(self, search, i, edge):
        """Add the node at the end of ``edge`` from node ``i`` (as :meth:`_extend` gives it)
        when the planner keeps it; returns it, or None. GBT-RRT keeps every one."""
        x, S, L, cost, controls, reached, g, progress = edge
        j = search.tree.add(i, x, S, L, cost, controls, g, progress)
        search.arrived(j, reached, cost)
        return j

    def _validate_extra(self, problem):
        pass

    def _begin(self, search):
        pass

    def _extra_stats(self, search):
        return {}

    def _iterate(self, search):
        raise NotImplementedError


def _warm_controls(warm, model):
    """The controls of a warm start and the index of each interval's gain in the model's."""
    m = model.system.n_controls
    if isinstance(warm, Plan):
        controls = warm.controls
        gains = np.zeros(len(controls), dtype=np.int64)
        if model.n_gains > 1 and not model.can("designs_gains"):
            for k, K in enumerate(warm.gains):
                hit = np.flatnonzero(np.all(np.isclose(model.gains, K), axis=(1, 2)))
                gains[k] = hit[0] if hit.size else 0
        return controls, gains
    controls = np.zeros((0, m)) if np.size(warm) == 0 else \
        as_array("warm_start", warm, shape=(None, m))
    return controls, np.zeros(len(controls), dtype=np.int64)
