"""GBT-RRT: a rapidly-exploring random tree in Gaussian belief space (Algorithm 1)."""

from __future__ import annotations

import math
import numbers

from ..errors import ArgumentError
from ._base import TreePlanner
from .termination import FirstSolution

__all__ = ["RRT"]

#: How much a dynamic domain's radius grows at each extension from its node that adds a
#: node (Jaillet et al.'s adaptive variant: a node whose failure was a near miss regains
#: its reach).
DOMAIN_GROWTH = 0.1


class RRT(TreePlanner):
    """GBT-RRT: grow a belief tree toward random samples, stop at the first solution.

    Each iteration samples a mean (uniform in the workspace and velocity bounds; in the
    goal with probability ``goal_bias``), takes the nearest node under the Wasserstein-2
    distance, propagates an edge of ``1 .. max_steps`` intervals under the best of the
    candidate controls, checks it and adds it. By default the search stops at the first
    solution (``FirstSolution``), within the budget given to :meth:`solve`.

    With ``dynamic_domain`` (Yershova et al.'s dynamic-domain RRT, with Jaillet et al.'s
    growth), a node from which an extension added nothing samples only within a radius of
    it: ``dynamic_domain`` times the steering's reach (the distance one edge of
    ``max_steps`` intervals can move the mean), grown by :data:`DOMAIN_GROWTH` at each
    extension from it that adds a node. A sample farther from its nearest node than that
    node's radius is drawn again at the next iteration, without an extension (counted in
    ``stats["outside_domain"]``): the nodes pressed against an obstacle stop drawing the
    samples beyond it, which for a robot that must turn (the car on env4) are most of them.

    Parameters
    ----------
    dynamic_domain : float, optional
        The radius of a node after a failed extension, in steering reaches (> 0); None (the
        default) samples everywhere from every node.
    goal_bias : float
        Probability of sampling in the goal, in [0, 1). Default 0.05.
    max_steps : int
        Most measurement intervals of one edge (>= 1); the number is drawn uniformly in
        ``1 .. max_steps``. Default 5 (2.5 s at Δt = 0.5).
    n_candidates : int
        Controls drawn uniformly in ``U`` per iteration (>= 0); the one whose propagated
        mean ends nearest the sample is used. Default 4.
    steer : bool or None
        Add the model's steering control to the candidates. Default None: as the model's
        steering says (``adds_control``): for LTI models the least-squares control toward
        the sample is added, for nonlinear ones the Gauss–Newton step is not (the random
        candidates alone reach a first solution in fewer iterations, on every environment
        measured: ``docs/results.rst``).
    keep_prefix : bool
        Keep the valid intervals of an edge that fails later on. Default True.
    sample_cov : float or array_like
        Covariance of the sampled belief: a variance ``s`` (meaning ``s I``) or an
        ``(ns, ns)`` matrix over the sampled coordinates. Default 0 (point samples: the W2
        distance is then ``sqrt(|x̄ − s|² + tr Γ)``).
    cost : {"length", "duration", "effort"}
        Nominal path length in the workspace, plan duration, or control effort
        ``Σ |ǔ_k|² Δt``. Default "length".
    backend : {"auto", "jit", "sx"}
        Backend of the interval kernel. Default "auto".
    refine : bool
        Refine the first solution by convex programming (:func:`symgbt.refine`) before
        returning it; the time counts in the budget. Default False.
    refine_allocation : {"fixed", "optimal"}
        The risks of that refinement (``"optimal"``: the plan is checked and returned with
        ``risk="tight"``). Default "fixed".

    Attributes
    ----------
    tree_ : BeliefTree
        The tree of the last :meth:`solve`.
    domain_ : dict or None
        With ``dynamic_domain``: the radius of each node of that tree an extension from
        failed, by node index.
    """

    name = "rrt"

    def __init__(self, dynamic_domain=None, **common):
        super().__init__(**common)
        self.dynamic_domain = dynamic_domain

    def _validate_extra(self, problem):
        v = self.dynamic_domain
        if v is not None and (isinstance(v, bool) or not (
                isinstance(v, numbers.Real) and math.isfinite(v) and v > 0)):
            raise ArgumentError("dynamic_domain must be None or a number > 0 (a node's "
                                f"radius in steering reaches); got {v!r}.", "dynamic_domain")

    def _default_stop(self):
        return [FirstSolution()]

    def _begin(self, search):
        search.domain = None if self.dynamic_domain is None else _Domain(
            self.dynamic_domain * search.steer.reach)

    def _iterate(self, search):
        key = self._sample(search)
        i = search.nearest(key)
        domain = search.domain
        if domain is not None and not domain.admits(i, search.tree.distance2(i, key)):
            return
        edge = self._extend(search, i, key)
        if domain is not None:
            domain.record(i, edge is not None)
        if edge is not None:
            self._admit(search, i, edge)

    def _extra_stats(self, search):
        domain = search.domain
        self.domain_ = None if domain is None else domain.radius
        return {} if domain is None else {"outside_domain": domain.outside,
                                          "bounded_nodes": len(domain.radius)}


class _Domain:
    """The dynamic domains of a search's nodes: a radius for each node an extension from
    failed (the others sample everywhere)."""

    def __init__(self, radius):
        self.reset, self.radius, self.outside = float(radius), {}, 0

    def admits(self, i, d2):
        """Whether a sample at squared distance ``d2`` from node ``i`` lies in its domain
        (counting those that do not)."""
        r = self.radius.get(i)
        if r is None or d2 <= r * r:
            return True
        self.outside += 1
        return False

    def record(self, i, added):
        """An extension from node ``i``: its radius is the reset one after a failure and
        grows after a success."""
        if not added:
            self.radius[i] = self.reset
        elif i in self.radius:
            self.radius[i] *= 1.0 + DOMAIN_GROWTH
