"""What GBT-RRT and GBT-SST share: parameters, sampling, steering, edge propagation,
results.

An edge from a node lasts ``1 .. max_steps`` measurement intervals (drawn uniformly) under
one nominal control. The control is the best, by the distance of the propagated nominal
mean to the sample, of ``n_candidates`` controls drawn uniformly in ``U`` and, with
``steer=True``, the least-squares control that would bring the mean to the sample in that
many intervals (clipped into ``U`` tightened by the feedback's steady-state spread, where
the control constraints can hold). The candidates are compared as one batch on the mean
alone (it does not depend on the covariances); only the chosen one is checked. The edge is
checked interval by interval (:mod:`symgbt.validity`) and the goal test applied at each
measurement time; with ``keep_prefix=True`` the valid intervals before a violation are
kept as an edge of their own.
"""

from __future__ import annotations

import logging
import math
import numbers
import time

import numpy as np

from ..geometry import Box
from ..plan import Plan, PlanResult, PlanStatus
from ..problem import Problem, control_spread, goal_risk, steady_state
from ..validity import GoalTest, validity_checker
from ._tree import BeliefTree
from .termination import IterationLimit, SearchState, StopCondition, TimeLimit

__all__ = ["TreePlanner", "COMMON_DEFAULTS"]

log = logging.getLogger("symgbt")

_COSTS = ("length", "duration", "effort")

#: Parameters shared by the tree planners, with their defaults.
COMMON_DEFAULTS = {
    "goal_bias": 0.05,
    "max_steps": 5,
    "n_candidates": 4,
    "steer": True,
    "keep_prefix": True,
    "sample_cov": 0.0,
    "cost": "length",
    "backend": "auto",
}
_BLOCK = 512


class _Stream:
    """Random numbers drawn in blocks (one generator call per block, not per use).

    ``controls[i]`` holds the ``nc`` candidate controls of iteration ``i`` already scaled
    into the bounding box of ``U``, plus one spare row for the steering control.
    """

    def __init__(self, rng, ns, nc, max_steps, ulo, uhi):
        self.rng, self.ns, self.nc, self.max_steps = rng, ns, nc, max_steps
        self.ulo, self.uspan = ulo, uhi - ulo
        self.i = _BLOCK

    def refill(self):
        r = self.rng
        self.unit = r.random((_BLOCK, self.ns))
        self.bias = r.random(_BLOCK)
        self.steps = r.integers(1, self.max_steps + 1, _BLOCK)
        m = self.ulo.shape[0]
        self.controls = np.empty((_BLOCK, self.nc + 1, m))
        self.controls[:, : self.nc] = self.ulo + r.random((_BLOCK, self.nc, m)) * self.uspan
        self.i = 0


class TreePlanner:
    """Base class of the belief-tree planners (parameters in the scikit-learn manner).

    Parameters are stored as given and validated by :meth:`solve`; see the subclasses.
    """

    name = None
    _defaults = {}

    def __init__(self, **params):
        unknown = set(params) - set(self._defaults)
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown parameters {sorted(unknown)}; "
                            f"expected some of {sorted(self._defaults)}.")
        for k, v in {**self._defaults, **params}.items():
            setattr(self, k, v)

    def get_params(self):
        """The planner's parameters as a dict.

        Returns
        -------
        dict
        """
        return {k: getattr(self, k) for k in self._defaults}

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
        unknown = set(params) - set(self._defaults)
        if unknown:
            raise TypeError(f"{type(self).__name__} got unknown parameters {sorted(unknown)}; "
                            f"expected some of {sorted(self._defaults)}.")
        for k, v in params.items():
            setattr(self, k, v)
        return self

    def __repr__(self):
        changed = {k: v for k, v in self.get_params().items() if v != self._defaults[k]}
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in changed.items())})"

    # ---------------------------------------------------------------- validation
    def _validate(self, problem):
        p = self.get_params()
        if not (isinstance(p["goal_bias"], numbers.Real) and 0 <= p["goal_bias"] < 1):
            raise ValueError(f"goal_bias must lie in [0, 1); got {p['goal_bias']!r}.")
        v = p["max_steps"]
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
            raise ValueError(f"max_steps must be an integer >= 1; got {v!r}.")
        v = p["n_candidates"]
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 0:
            raise ValueError(f"n_candidates must be an integer >= 0; got {v!r}.")
        if v == 0 and not p["steer"]:
            raise ValueError("n_candidates must be >= 1 when steer is False; got 0.")
        if p["cost"] not in _COSTS:
            raise ValueError(f"cost must be one of {_COSTS}; got {p['cost']!r}.")
        ns = len(problem.sample_indices)
        sc = p["sample_cov"]
        if np.isscalar(sc):
            if not (np.isfinite(sc) and sc >= 0):
                raise ValueError(f"sample_cov must be a variance >= 0 or an ({ns}, {ns}) "
                                 f"covariance; got {sc!r}.")
            cov = float(sc) * np.eye(ns)
        else:
            from .._validation import as_covariance

            cov = as_covariance("sample_cov", sc, n=ns)
        return cov

    # ---------------------------------------------------------------- set-up
    def _setup(self, problem, mode):
        """Everything the loop needs, built once per solve."""
        s = problem.system
        checker = validity_checker(problem, mode, backend=self.backend)
        tab = checker.tables
        N = tab.taus.shape[0]
        idx = problem.sample_indices
        self._key_index = idx
        dyn = problem.dynamics
        # Flow over k whole intervals under one control (mean only): x_k = Φ_k x + Ψ_k u.
        F, H = s.discretize()[:2]
        PhiK, PsiK = [np.eye(s.n_states)], [np.zeros((s.n_states, s.n_controls))]
        for _ in range(self.max_steps):
            PhiK.append(F @ PhiK[-1])
            PsiK.append(F @ PsiK[-1] + H)
        self._PhiKs = [P[idx] for P in PhiK]
        self._PsiKs = [P[idx] for P in PsiK]
        self._PsiKsT = [np.ascontiguousarray(P.T) for P in self._PsiKs]
        self._pinv = [np.linalg.pinv(P) if k else None for k, P in enumerate(self._PsiKs)]
        # Nominal positions on the dense grid of one interval: P = T [x; u].
        ct = dyn.flow_tables(problem.substeps)
        pos = list(s.position)
        self._T = np.concatenate([ct.Phi[:, pos, :], ct.Psi[:, pos, :]], axis=2).reshape(
            -1, s.n_states + s.n_controls)
        self._d = len(pos)
        self._N_ct = problem.substeps + 1
        self._dt = s.dt
        self._straight = not np.any(s.A)
        # Control sampling box and the steering box (U tightened by the feedback's spread).
        U = problem.control_bounds
        verts = U.vertices()
        self._ulo, self._uhi = verts.min(axis=0), verts.max(axis=0)
        self._ubox = isinstance(U, Box)
        K = checker.kernel.dynamics.K
        steady = steady_state(tab if mode == "dt" else ct, dyn, start=problem.start)
        Hn, gn = U.unit_faces
        # the largest spread of the control, transient from the start included
        sig = control_spread(U, K, steady["Lambda_transient"])
        c = problem.quantiles[~problem.state_columns]
        self._U_H, self._U_g_tight = Hn, gn - c * sig
        self._U_g = gn
        if self._ubox:
            d = U.dim
            self._slo = U.lo + (c * sig)[d:]
            self._shi = U.hi - (c * sig)[:d]
        lo, hi = problem.sample_bounds
        self._lo, self._span = lo, hi - lo
        gv = _goal_vertices(problem)
        self._glo, self._gspan = gv.min(axis=0), gv.max(axis=0) - gv.min(axis=0)
        self._goal_H, self._goal_g = problem.goal.unit_faces
        self._steady = steady
        self._N = N
        return checker

    # ---------------------------------------------------------------- pieces
    def _sample(self, st):
        """A sampled mean on the sampled coordinates (goal-biased)."""
        i = st.i
        u = st.unit[i]
        if st.bias[i] < self.goal_bias:
            d = self._d
            key = self._lo + u * self._span
            g = self._glo + u[:d] * self._gspan
            # rejection into a general goal polytope: fall back to the box sample
            if np.all(self._goal_H @ g <= self._goal_g):
                key[:d] = g
            return key
        return self._lo + u * self._span

    def _control(self, st, x, key, k):
        """The nominal control of the edge: the candidate whose mean ends nearest the sample."""
        nc = self.n_candidates
        cands = st.controls[st.i]
        r = key - self._PhiKs[k] @ x                      # what the control must add
        if self.steer:
            u = cands[nc]
            np.dot(self._pinv[k], r, out=u)
            if self._ubox:
                np.minimum(np.maximum(u, self._slo, out=u), self._shi, out=u)
                cands = cands if nc else cands[nc:]
            else:
                ok = (self._U_H @ u <= self._U_g_tight).all()
                cands = cands if ok else cands[:nc]
        else:
            cands = cands[:nc]
        if not self._ubox:
            cands = cands[(cands @ self._U_H.T <= self._U_g).all(axis=1)]
            if len(cands) == 0:
                return None
        if len(cands) == 1:
            return cands[0]
        diff = cands @ self._PsiKsT[k] - r
        return cands[int(np.argmin((diff * diff).sum(axis=1)))]

    def _interval_cost(self, x, u):
        if self.cost == "length":
            if self._straight:
                dp = (self._PsiKs[1][: self._d] @ u)
                return math.sqrt(dp @ dp)
            P = (self._T @ np.concatenate([x, u])).reshape(self._N_ct, self._d)
            dP = P[1:] - P[:-1]
            return float(np.sqrt(np.einsum("ij,ij->i", dP, dP)).sum())
        if self.cost == "duration":
            return self._dt
        return float(u @ u) * self._dt

    def _extend(self, checker, goal, tree, i, key, st, stats):
        """Propagate one edge from node ``i`` toward ``key``.

        Returns ``(mean, Sigma, Lambda, cost, controls, reached)`` of the new node, or None
        when no interval is valid; the caller decides whether to add it.
        """
        k = int(st.steps[st.i])
        x = tree.mean[i]
        u = self._control(st, x, key, k)
        if u is None:
            return None
        S, L = tree.Sigma[i], tree.Lambda[i]
        cost = tree.cost[i]
        done, reached = 0, False
        for _ in range(k):
            c = self._interval_cost(x, u)
            r = checker(x, S, L, u)
            if r >= 0:
                stats["rejected"][checker.kinds[r]] += 1
                break
            # copies: a failing next interval overwrites the kernel's outputs
            x, S, L = (a.copy() for a in checker.end)
            cost += c
            done += 1
            if goal(x, S, L):
                reached = True
                break
        if done == 0 or (done < k and not reached and not self.keep_prefix):
            return None
        return x, S, L, cost, np.repeat(u[None], done, axis=0), reached

    # ---------------------------------------------------------------- driver
    def solve(self, problem, mode="ct", seed=None, stop=None, time_limit=None,
              max_iterations=None, callback=None, callback_every=100):
        """Search for a plan.

        Parameters
        ----------
        problem : Problem
            The problem.
        mode : {"ct", "dt"}
            Continuous-time (dense grid, barrier condition) or discrete-time (measurement
            times only) validity.
        seed : int or numpy.random.Generator, optional
            Randomness of the search; the same seed gives the same tree and plan.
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

        Returns
        -------
        PlanResult
        """
        if not isinstance(problem, Problem):
            raise TypeError(f"problem must be a Problem; got {type(problem).__name__}.")
        if mode not in ("ct", "dt"):
            raise ValueError(f"mode must be 'ct' or 'dt'; got {mode!r}.")
        sample_cov = self._validate(problem)
        self._validate_extra(problem)
        stop = self._stop_condition(stop, time_limit, max_iterations)
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable; got {type(callback).__name__}.")
        if not isinstance(callback_every, numbers.Integral) or callback_every < 1:
            raise ValueError(f"callback_every must be an integer >= 1; got {callback_every!r}.")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        seed_record = None if isinstance(seed, np.random.Generator) else seed
        t_setup = time.perf_counter()
        checker = self._setup(problem, mode)
        goal = GoalTest(problem)
        stats = {"rejected": {kind: 0 for kind in dict.fromkeys(checker.kinds)},
                 "setup_time": time.perf_counter() - t_setup}
        b = problem.start
        invalid = self._check_start(problem, checker, mode)
        if invalid is not None:
            return self._result(PlanStatus.INVALID_START, None, problem, mode, seed_record,
                                stats, invalid)
        if mode == "dt":
            pos = list(problem.system.position)
            center = problem.goal.chebyshev_center
            r = goal_risk(problem.goal, center, self._steady["Gamma_meas"][np.ix_(pos, pos)])
            if r > problem.p_safe:
                return self._result(PlanStatus.INVALID_GOAL, None, problem, mode, seed_record,
                                    stats, f"the DT model's steady spread leaves {r:.3g} outside "
                                    f"the goal even at its centre (p_safe {problem.p_safe:g}).")
        s = problem.system
        tree = BeliefTree(s.n_states, s.n_controls, self.max_steps, problem.sample_indices,
                          sample_cov)
        root = tree.add(-1, b.mean, b.Sigma, b.Lambda, 0.0, np.zeros((0, s.n_controls)))
        nc = self.n_candidates
        st = _Stream(rng, len(problem.sample_indices), nc, self.max_steps, self._ulo, self._uhi)
        state = SearchState(0, 1, math.inf, 0.0)
        self._search = {"best": None, "best_cost": math.inf, "first": None, "history": [],
                        "closest": (goal.distance(b.mean), np.zeros((0, s.n_controls))),
                        "goal": goal}
        if goal(b.mean, b.Sigma, b.Lambda):
            self._record_solution(tree, root, 0.0, state, 0.0)
        self._begin(problem, tree, root)
        t0 = time.perf_counter()
        it = 0
        while not stop(state):
            if st.i == _BLOCK:
                st.refill()
            it += 1
            self._iterate(checker, goal, tree, st, stats, state, t0)
            st.i += 1
            state.iteration = it
            state.nodes = tree.n_alive
            state.elapsed = time.perf_counter() - t0
            if callback is not None and it % callback_every == 0:
                if callback(it, tree.n_alive, state.best_cost, state.elapsed):
                    break
        elapsed = time.perf_counter() - t0
        self.tree_ = tree
        if callback is not None:
            callback(it, tree.n_alive, state.best_cost, elapsed)
        srch = self._search
        stats.update(
            iterations=it, nodes=tree.n_alive, nodes_added=tree.n_added, elapsed=elapsed,
            iterations_per_second=it / elapsed if elapsed > 0 else 0.0,
            time_to_first_solution=srch["first"], cost_history=srch["history"],
            memory_bytes=tree.nbytes, seed=seed_record,
        )
        stats.update(self._extra_stats())
        if srch["best"] is not None:
            controls, cost = srch["best"], srch["best_cost"]
            status, msg = PlanStatus.SOLVED, "reached the goal"
        else:
            dist, controls = srch["closest"]
            cost = math.inf
            if len(controls) == 0:
                status, msg = PlanStatus.TIMEOUT, "stopped before any edge left the start"
            else:
                status = PlanStatus.APPROXIMATE
                msg = (f"stopped without reaching the goal; the plan ends {dist:.3g} from it")
        plan = None
        if len(controls) or status is PlanStatus.SOLVED:
            gain = checker.kernel.dynamics.K
            plan = Plan.from_controls(mode, s, gain, b, controls, problem.substeps)
            if status is not PlanStatus.SOLVED:
                cost = self._plan_cost(plan)
        log.info("%s-%s: %s after %d iterations, %d nodes, %.3g s", mode, self.name, msg, it,
                 tree.n_alive, elapsed)
        return self._result(status, plan, problem, mode, seed_record, stats, msg, cost)

    def _plan_cost(self, plan):
        if self.cost == "length":
            return plan.length()
        if self.cost == "duration":
            return plan.duration
        return float(np.sum(plan.controls ** 2) * plan.system.dt)

    def _check_start(self, problem, checker, mode):
        b = problem.start
        checker(b.mean, b.Sigma, b.Lambda, np.zeros(problem.system.n_controls))
        h0 = checker.kernel._result.h[0]       # the start itself, first grid point
        bad = np.flatnonzero(problem.state_columns & (h0 < 0))
        if bad.size:
            j = int(bad[0])
            return (f"the start violates {checker.names[j]} under the {mode.upper()} check "
                    f"(h = {h0[j]:.4g}).")
        return None

    def _result(self, status, plan, problem, mode, seed, stats, msg, cost=math.inf):
        return PlanResult(status, plan, cost, stats, seed, self.name, mode, self.get_params(),
                          problem, msg)

    def _record_solution(self, tree, i, cost, state, elapsed):
        srch = self._search
        if cost < srch["best_cost"]:
            srch["best_cost"] = cost
            srch["best"] = tree.controls_to(i)
            if srch["first"] is None:
                srch["first"] = elapsed
            srch["history"].append([elapsed, state.iteration + 1, cost])
            state.best_cost = cost

    def _note_closest(self, tree, i):
        srch = self._search
        d = srch["goal"].distance(tree.mean[i])
        if d < srch["closest"][0]:
            srch["closest"] = (d, tree.controls_to(i))

    def _stop_condition(self, stop, time_limit, max_iterations):
        conds = []
        if stop is not None:
            if not callable(stop):
                raise TypeError(f"stop must be a StopCondition or callable; got {stop!r}.")
            conds.append(stop)
        else:
            conds += self._default_stop()
        if time_limit is not None:
            conds.append(TimeLimit(time_limit))
        if max_iterations is not None:
            conds.append(IterationLimit(max_iterations))
        if not conds:
            raise ValueError("the search needs a budget: give time_limit, max_iterations or "
                             "stop; got none.")
        if len(conds) == 1:
            return conds[0]
        out = conds[0]
        for c in conds[1:]:
            out = (out if isinstance(out, StopCondition) else _Wrap(out)) | c
        return out

    # subclass hooks
    def _default_stop(self):
        return []

    def _validate_extra(self, problem):
        pass

    def _begin(self, problem, tree, root):
        pass

    def _extra_stats(self):
        return {}

    def _iterate(self, checker, goal, tree, st, stats, state, t0):
        raise NotImplementedError


class _Wrap(StopCondition):
    def __init__(self, fn):
        self.fn = fn

    def __call__(self, state):
        return bool(self.fn(state))


def _goal_vertices(problem):
    """Vertices of the goal's part inside the workspace (for goal-biased sampling)."""
    from ..geometry import Polytope

    g, ws = problem.goal, problem.bounds
    return Polytope(np.vstack([g.H, ws.H]), np.concatenate([g.g, ws.g])).vertices()


