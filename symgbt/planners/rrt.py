"""GBT-RRT: a rapidly-exploring random tree in Gaussian belief space (Algorithm 1)."""

from __future__ import annotations

from ._base import TreePlanner
from .termination import FirstSolution

__all__ = ["RRT"]


class RRT(TreePlanner):
    """GBT-RRT: grow a belief tree toward random samples, stop at the first solution.

    Each iteration samples a mean (uniform in the workspace and velocity bounds; in the
    goal with probability ``goal_bias``), takes the nearest node under the Wasserstein-2
    distance, propagates an edge of ``1 .. max_steps`` intervals under the best of the
    candidate controls, checks it and adds it. By default the search stops at the first
    solution (``FirstSolution``), within the budget given to :meth:`solve`.

    Parameters
    ----------
    goal_bias : float
        Probability of sampling in the goal, in [0, 1). Default 0.05.
    max_steps : int
        Most measurement intervals of one edge (>= 1); the number is drawn uniformly in
        ``1 .. max_steps``. Default 5 (2.5 s at Δt = 0.5).
    n_candidates : int
        Controls drawn uniformly in ``U`` per iteration (>= 0); the one whose propagated
        mean ends nearest the sample is used. Default 4.
    steer : bool
        Add the model's steering control (for LTI models the least-squares control toward
        the sample) to the candidates. Default True.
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
    """

    name = "rrt"

    def _default_stop(self):
        return [FirstSolution()]

    def _iterate(self, search):
        key = self._sample(search)
        i = search.nearest(key)
        edge = self._extend(search, i, key)
        if edge is not None:
            self._admit(search, i, edge)
