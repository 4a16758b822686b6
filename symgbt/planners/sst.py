"""GBT-SST: Stable Sparse RRT in Gaussian belief space, with real pruning.

Each iteration selects, among the active nodes within ``selection_radius`` (δ_BN) of a
random sample, the one of least cost (the nearest when none is that close), propagates an
edge as GBT-RRT does and keeps the new node only if no representative of its witness
dominates it: witnesses are beliefs at least ``pruning_radius`` (δ_s) apart, each
represented by the nodes seen within δ_s of it that no other dominates. A node *dominates*
another (:func:`dominates`) when its cost is not higher and its total covariance on the
sampled coordinates is not larger in the Loewner order (``Γ_b − Γ_a ⪰ 0``, to a relative
tolerance, ``dominance_tol``): it is then at least as good for every continuation (up to
that tolerance), so pruning the
other loses nothing. A node with a higher cost but a smaller covariance (it has seen a
sensor the cheaper one missed) is kept beside it. When every belief at a place has the same
covariance (an LTI system measured everywhere, past its transient) this is SST's rule:
one representative per witness, the cheapest. A dominated representative is made inactive;
an inactive leaf is removed from the tree, and so, recursively, is its parent when that is
inactive and left without children. Distances are Wasserstein-2 between the beliefs'
marginals on the sampled coordinates. With ``bound=True`` a node whose cost plus a lower
bound of the remaining cost (the distance of its mean to the goal, for the length cost)
cannot beat the best solution is discarded.

The search is anytime: it runs until its budget, records the best cost over time in
``stats["cost_history"]`` and returns the best plan found.
"""

from __future__ import annotations

import numbers

import numpy as np

from .._docs import shared
from ..belief import bures2
from ..errors import ArgumentError
from ..kernels.small import compiled_nearest_witness
from ..models import loewner_orders
from ._base import TreePlanner

__all__ = ["SST", "dominates", "check_dominance_tol"]

#: Relative tolerance of the covariance order in :func:`dominates` (and SST's default).
DOMINANCE_TOLERANCE = 1e-3


def check_dominance_tol(value):
    """Raise unless ``value`` is a valid ``dominance_tol`` (a finite number >= 0).

    Parameters
    ----------
    value : object
        The parameter.
    """
    if isinstance(value, bool) or not (isinstance(value, numbers.Real) and np.isfinite(value)
                                       and value >= 0):
        raise ArgumentError(f"dominance_tol must be a number >= 0; got {value!r}.",
                            "dominance_tol")


@shared
def dominates(cost_a, cov_a, cost_b, cov_b, tol=DOMINANCE_TOLERANCE):
    """Whether belief node ``a`` dominates node ``b``: no costlier and no more uncertain.

    ``cost_a <= cost_b`` and ``cov_b − cov_a`` positive semi-definite, its smallest
    eigenvalue at least ``−tol · max(1, ‖cov_a‖, ‖cov_b‖)`` (max-abs entries; so that
    equal covariances, up to rounding or a transient's last traces, compare by cost alone).

    {costs}
    cov_a, cov_b : ndarray, shape (ns, ns)
        Total covariances on the sampled coordinates.
    {order_tol}
    """
    if cost_a > cost_b:
        return False
    under = loewner_orders(np.asarray(cov_a, float)[None], np.asarray(cov_b, float), tol)[1]
    return bool(under[0])


@shared
class SST(TreePlanner):
    """GBT-SST (see the module docstring).

    Parameters
    ----------
    selection_radius : float, optional
        δ_BN (> 0), in the units of the sampled coordinates. Default 5 % of the diagonal
        of the workspace, at most the reach of one edge.
    pruning_radius : float, optional
        δ_s (> 0). Default 2.5 % of the workspace diagonal, at most half the reach of one
        edge (so that a new node can leave its parent's witness region when controls are
        small).
    bound : bool
        Discard nodes that cannot improve on the best solution. Default True.
    dominance_tol : float
        Relative tolerance (>= 0) of the covariance order of the dominance rule
        (:func:`dominates`): covariances closer than this count as equal, and the cheaper
        node alone represents its witness. Default 1e-3.
    {planner_common}
    **common
        The parameters of :class:`~symgbt.planners.TreePlanner` above (by keyword).

    Attributes
    ----------
    tree_ : BeliefTree
        The tree of the last :meth:`solve`.
    witnesses_ : object
        Its witnesses (``count``, ``key``, ``cov`` and ``reps``, the representatives of
        each).
    """

    name = "sst"

    def __init__(self, selection_radius=None, pruning_radius=None, bound=True,
                 dominance_tol=DOMINANCE_TOLERANCE, **common):
        super().__init__(**common)
        self.selection_radius = selection_radius
        self.pruning_radius = pruning_radius
        self.bound = bound
        self.dominance_tol = dominance_tol

    def _validate_extra(self, problem):
        for name in ("selection_radius", "pruning_radius"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not (
                    isinstance(v, numbers.Real) and np.isfinite(v) and v > 0)):
                raise ArgumentError(f"{name} must be a positive number; got {v!r}.", name)
        if not isinstance(self.bound, bool | np.bool_):
            raise ArgumentError(f"bound must be True or False; got {self.bound!r}.", "bound")
        check_dominance_tol(self.dominance_tol)

    def _radii(self, search):
        """δ_BN and δ_s: as given, else scaled to the workspace and to one edge's reach.

        The defaults are 5 % and 2.5 % of the workspace diagonal, but at most the reach of
        the longest edge (``max_steps`` intervals at the largest steering control) and half
        of it: a new node must be able to leave its parent's witness region, or slow systems
        (small ``U``) never grow past the root.
        """
        bounds = search.problem.bounds
        diag = float(np.linalg.norm(bounds.hi - bounds.lo))
        reach = search.steer.reach
        bn = self.selection_radius if self.selection_radius is not None else min(0.05 * diag,
                                                                                  reach)
        ps = self.pruning_radius if self.pruning_radius is not None else min(0.025 * diag,
                                                                             0.5 * reach)
        return float(bn), float(ps)

    # ---------------------------------------------------------------- witnesses
    def _begin(self, search):
        search.selection_radius, search.pruning_radius = self._radii(search)
        search.witnesses = _Witnesses(len(search.key_index), search.pruning_radius)
        search.kx = np.ix_(search.key_index, search.key_index)
        # the sampled coordinates every state in order (the integrators in the plane): the
        # covariances as they are
        search.whole = np.array_equal(search.key_index, np.arange(search.tree.n))
        search.counts = {"pruned": 0, "discarded": 0, "bounded": 0, "kept_beside": 0}
        self._new_witness(search, search.root)

    def _new_witness(self, search, i):
        tree = search.tree
        search.witnesses.add(tree.key[i], self._sampled(search, tree.Sigma[i] + tree.Lambda[i]),
                             i)

    def _sampled(self, search, G):
        """The total covariance ``G`` (one, or a stack) on the sampled coordinates."""
        if search.whole:
            return G
        return G[search.kx] if G.ndim == 2 else G[:, search.key_index][:, :, search.key_index]

    def _covs(self, search, nodes):
        tree = search.tree
        return self._sampled(search, tree.Sigma[nodes] + tree.Lambda[nodes])

    def _prune(self, search, i):
        """Deactivate node ``i``; remove it and its inactive ancestors while they are leaves."""
        tree = search.tree
        tree.deactivate(i)
        while i > 0 and tree.children[i] == 0 and not tree.active[i]:
            p = int(tree.parent[i])
            tree.remove(i)
            search.counts["pruned"] += 1
            i = p

    # ---------------------------------------------------------------- iteration
    def _iterate(self, search):
        key = self._sample(search)
        # the best node in a W2 ball: its cost decides, not which way it faces (with the
        # metric's turn here the car's and the unicycle's first solutions on env4 and env6
        # took 1.5-2 times as long; benchmarks/bench_nonlinear.py)
        i = search.best_within(key, search.selection_radius ** 2)
        edge = self._extend(search, i, key)
        if edge is not None:
            self._admit(search, i, edge)

    def _admit(self, search, i, edge):
        tree, wit = search.tree, search.witnesses
        x, S, L, cost, controls, reached, g, progress = edge
        best = search.state.best_cost          # (no bound to compute before a solution)
        if self.bound and best < np.inf and cost + self._lower_bound(search, x, progress) >= \
                best:
            search.counts["bounded"] += 1
            return None
        cov = self._sampled(search, S + L)
        w = wit.nearest(x[search.key_index], cov)
        if w >= 0:
            reps = np.array([r for r in wit.reps[w] if tree.alive[r]], dtype=np.int64)
            # the representatives against the new node, both ways, in one batch
            over, under = search.model.covariance_order(self._covs(search, reps), cov,
                                                        self.dominance_tol)
            if len(reps):       # the task says which progress may stand for which
                same = search.task.comparable(tree.progress[reps], progress)
                over, under = over & same, under & same
            rc = tree.cost[reps]
            if np.any((rc <= cost) & under):          # one is no costlier, no more uncertain
                search.counts["discarded"] += 1
                return None
            beaten = (cost <= rc) & over
        j = tree.add(i, x, S, L, cost, controls, g, progress)
        if w < 0:
            self._new_witness(search, j)
        else:
            for r in reps[beaten]:
                self._prune(search, int(r))
            keep = reps[~beaten].tolist()
            search.counts["kept_beside"] += len(keep)
            wit.reps[w] = keep + [j]
        search.arrived(j, reached, cost)
        return j

    def _extra_stats(self, search):
        self.witnesses_ = search.witnesses
        return {"witnesses": search.witnesses.count, **search.counts,
                "selection_radius": search.selection_radius,
                "pruning_radius": search.pruning_radius}


class _Witnesses:
    """SST's witnesses: beliefs at least δ_s apart (W2 on the sampled coordinates), each with
    its representatives, the nodes near it that no other dominates; arrays grown by
    doubling."""

    def __init__(self, ns, radius, capacity=256):
        self.key = np.zeros((capacity, ns))
        self.cov = np.zeros((capacity, ns, ns))
        self.reps = []
        self.count = 0
        self.r2 = radius ** 2

    def add(self, key, cov, rep):
        if self.count == self.key.shape[0]:
            for name in ("key", "cov"):
                a = getattr(self, name)
                b = np.zeros((2 * a.shape[0], *a.shape[1:]), dtype=a.dtype)
                b[: a.shape[0]] = a
                setattr(self, name, b)
        w = self.count
        self.key[w], self.cov[w] = key, cov
        self.reps.append([rep])
        self.count += 1
        return w

    def nearest(self, key, cov):
        """Index of the witness nearest (W2) to the belief ``N(key, cov)``, or -1 beyond δ_s."""
        if key.shape[0] == 2 and (fast := compiled_nearest_witness()) is not None:
            return fast(self.key, self.cov, self.count, key, cov, self.r2)   # the same, in C
        dk = self.key[: self.count] - key
        d2 = np.einsum("ij,ij->i", dk, dk)
        cand = np.flatnonzero(d2 <= self.r2)          # |Δmean| <= W2, so a safe pre-filter
        if cand.size == 0:
            return -1
        w2 = d2[cand] + bures2(self.cov[cand], cov)
        j = int(np.argmin(w2))
        return int(cand[j]) if w2[j] <= self.r2 else -1
