"""GBT-SST: Stable Sparse RRT in Gaussian belief space, with real pruning.

Each iteration selects, among the active nodes within ``selection_radius`` (δ_BN) of a
random sample, the one of least cost (the nearest when none is that close), propagates an
edge as GBT-RRT does and keeps the new node only if it is the best node near its witness:
witnesses are beliefs at least ``pruning_radius`` (δ_s) apart, each represented by the
cheapest node seen within δ_s of it. A new representative makes the old one inactive; an
inactive leaf is removed from the tree, and so, recursively, is its parent when that is
inactive and left without children. Distances are Wasserstein-2 between the beliefs'
marginals on the sampled coordinates. With ``bound=True`` a node whose cost plus a lower
bound of the remaining cost (the distance of its mean to the goal, for the length cost)
cannot beat the best solution is discarded.

The search is anytime: it runs until its budget, records the best cost over time in
``stats["cost_history"]`` and returns the best plan found.
"""

from __future__ import annotations

import numbers
import time

import numpy as np

from .._linalg import sqrt_psd
from ._base import COMMON_DEFAULTS, TreePlanner

__all__ = ["SST"]


class SST(TreePlanner):
    """GBT-SST (see the module docstring).

    Parameters
    ----------
    goal_bias : float
        Probability of sampling in the goal, in [0, 1). Default 0.05.
    max_steps : int
        Most measurement intervals of one edge (>= 1). Default 5.
    n_candidates : int
        Random controls per iteration (>= 0). Default 4.
    steer : bool
        Add the steering control to the candidates. Default True.
    keep_prefix : bool
        Keep the valid prefix of an edge that fails. Default True.
    sample_cov : float or array_like
        Covariance of the sampled belief (see :class:`RRT`). Default 0.
    cost : {"length", "duration", "effort"}
        Cost to minimise. Default "length".
    backend : {"auto", "jit", "sx"}
        Interval kernel backend. Default "auto".
    selection_radius : float, optional
        δ_BN (> 0), in the units of the sampled coordinates. Default 5 % of the diagonal
        of the workspace (3.5 for the suite's 50 × 50), at most the reach of one edge.
    pruning_radius : float, optional
        δ_s (> 0). Default 2.5 % of the workspace diagonal (1.8 for the suite), at most
        half the reach of one edge (0.64 for the suite's single integrator with
        U = [−1, 1]²).
    bound : bool
        Discard nodes that cannot improve on the best solution. Default True.

    Attributes
    ----------
    tree_ : BeliefTree
        The tree of the last :meth:`solve`.
    """

    name = "sst"
    _defaults = {**COMMON_DEFAULTS, "selection_radius": None, "pruning_radius": None,
                 "bound": True}

    def __init__(self, goal_bias=0.05, max_steps=5, n_candidates=4, steer=True,
                 keep_prefix=True, sample_cov=0.0, cost="length", backend="auto",
                 selection_radius=None, pruning_radius=None, bound=True):
        super().__init__(goal_bias=goal_bias, max_steps=max_steps, n_candidates=n_candidates,
                         steer=steer, keep_prefix=keep_prefix, sample_cov=sample_cov,
                         cost=cost, backend=backend, selection_radius=selection_radius,
                         pruning_radius=pruning_radius, bound=bound)

    def _validate_extra(self, problem):
        for name in ("selection_radius", "pruning_radius"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, numbers.Real) and np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number; got {v!r}.")

    def _radii(self, problem):
        """δ_BN and δ_s: as given, else scaled to the workspace and to one edge's reach.

        The defaults are 5 % and 2.5 % of the workspace diagonal, but at most the reach of
        the longest edge (``max_steps`` intervals at the largest steering control) and half
        of it: a new node must be able to leave its parent's witness region, or slow systems
        (small ``U``) never grow past the root.
        """
        diag = float(np.linalg.norm(problem.bounds.hi - problem.bounds.lo))
        corners = np.array(np.meshgrid(*zip(self._slo, self._shi))).reshape(len(self._slo), -1).T \
            if self._ubox else problem.control_bounds.vertices()
        reach = float(np.max(np.linalg.norm(corners @ self._PsiKsT[self.max_steps], axis=1)))
        bn = self.selection_radius if self.selection_radius is not None else min(0.05 * diag,
                                                                                  reach)
        ps = self.pruning_radius if self.pruning_radius is not None else min(0.025 * diag,
                                                                             0.5 * reach)
        self._selection_radius, self._pruning_radius = float(bn), float(ps)

    # ---------------------------------------------------------------- witnesses
    def _begin(self, problem, tree, root):
        self._radii(problem)
        ns = len(problem.sample_indices)
        cap = 256
        self._wkey = np.zeros((cap, ns))
        self._wcov = np.zeros((cap, ns, ns))
        self._wrep = np.full(cap, -1, dtype=np.int64)
        self._nw = 0
        self._pruned = 0
        self._discarded = 0
        self._bounded = 0
        self._kx = np.ix_(problem.sample_indices, problem.sample_indices)
        self._new_witness(tree, root)

    def _new_witness(self, tree, i):
        if self._nw == self._wkey.shape[0]:
            for name in ("_wkey", "_wcov", "_wrep"):
                a = getattr(self, name)
                b = np.zeros((2 * a.shape[0], *a.shape[1:]), dtype=a.dtype)
                b[: a.shape[0]] = a
                setattr(self, name, b)
        w = self._nw
        self._wkey[w] = tree.key[i]
        self._wcov[w] = (tree.Sigma[i] + tree.Lambda[i])[self._kx]
        self._wrep[w] = i
        self._nw += 1
        return w

    def _nearest_witness(self, key, cov):
        """Index of the witness nearest (W2) to the belief, or -1 beyond δ_s."""
        nw = self._nw
        dk = self._wkey[:nw] - key
        d2 = np.einsum("ij,ij->i", dk, dk)
        r2 = self._pruning_radius ** 2
        cand = np.flatnonzero(d2 <= r2)          # |Δmean| <= W2, so a safe pre-filter
        if cand.size == 0:
            return -1
        root = sqrt_psd(cov)
        Wc = self._wcov[cand]
        ev = np.linalg.eigvalsh(root @ Wc @ root)
        bures = (np.trace(cov) + np.trace(Wc, axis1=1, axis2=2)
                 - 2.0 * np.sqrt(np.clip(ev, 0.0, None)).sum(axis=1))
        w2 = d2[cand] + np.maximum(bures, 0.0)
        j = int(np.argmin(w2))
        return int(cand[j]) if w2[j] <= r2 else -1

    def _prune(self, tree, i):
        """Deactivate node ``i``; remove it and its inactive ancestors while they are leaves."""
        tree.deactivate(i)
        while i > 0 and tree.children[i] == 0 and not tree.active[i]:
            p = int(tree.parent[i])
            tree.remove(i)
            self._pruned += 1
            i = p

    def _lower_bound(self, x):
        if self.cost != "length":
            return 0.0
        # the largest face violation is a lower bound of the Euclidean distance to the goal
        return max(self._search["goal"].distance(x), 0.0)

    # ---------------------------------------------------------------- iteration
    def _iterate(self, checker, goal, tree, st, stats, state, t0):
        key = self._sample(st)
        d2 = tree.distances2(key)
        near = d2 <= self._selection_radius ** 2
        if near.any():
            i = int(np.argmin(np.where(near, tree.cost[: tree.size], np.inf)))
        else:
            i = int(np.argmin(d2))
        edge = self._extend(checker, goal, tree, i, key, st, stats)
        if edge is None:
            return
        x, S, L, cost, controls, reached = edge
        if self.bound and cost + self._lower_bound(x) >= state.best_cost:
            self._bounded += 1
            return
        xkey = x[self._key_index]
        w = self._nearest_witness(xkey, (S + L)[self._kx])
        if w >= 0:
            rep = int(self._wrep[w])
            if rep >= 0 and tree.alive[rep] and tree.cost[rep] <= cost:
                self._discarded += 1
                return
        j = tree.add(i, x, S, L, cost, controls)
        if w < 0:
            self._new_witness(tree, j)
        else:
            rep = int(self._wrep[w])
            self._wrep[w] = j
            if rep >= 0 and tree.alive[rep]:
                self._prune(tree, rep)
        if reached:
            tree.mark_goal(j)
            self._record_solution(tree, j, cost, state, time.perf_counter() - t0)
        else:
            self._note_closest(tree, j)

    def _extra_stats(self):
        return {"witnesses": self._nw, "pruned": self._pruned, "discarded": self._discarded,
                "bounded": self._bounded, "selection_radius": self._selection_radius,
                "pruning_radius": self._pruning_radius}

