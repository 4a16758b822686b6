"""RRBT: the rapidly-exploring random belief tree (Bry and Roy, ICRA 2011) on a belief model.

A graph of nominal means (*vertices*) joined by nominal edges, and at each vertex the
beliefs that reach it along different paths (*belief nodes*; each has the node it was
propagated from as its parent, so they form a tree, stored in a
:class:`~symgbt.planners.BeliefTree`). Each iteration:

1. samples a mean and takes the belief node nearest to it (Wasserstein-2, as GBT-RRT);
2. propagates an edge from that node toward the sample as GBT-RRT does (``1 .. max_steps``
   intervals under one control, the valid prefix kept, stopped at the goal); its end is a
   new vertex, with the propagated belief as its first node;
3. joins the new vertex to its neighbours — the vertices within the connection radius (at
   most ``max_neighbors``, nearest first; ``neighbors_until_solution`` while there is no
   solution) and the vertex it grew from — both ways, by the model's exact connection
   (``steer.connect``: one control per interval, the fewest intervals that reach the other
   mean inside the tightened control set); in the iteration after the first solution, the
   vertices joined to fewer are joined to theirs within the radius then (oldest first);
4. propagates breadth first: every belief node at a vertex with a new out-edge is pushed
   along it, and every new belief node along all the out-edges of its vertex, until no new
   node survives. Each push checks every interval with the model's check (CT: the dense
   grid with the barrier condition; DT: the measurement times), exactly as a tree edge is.

A belief arriving at a vertex is kept when no node there dominates it, and it removes the
nodes it dominates (with their descendants, which its own propagation replaces). The
partial order is Bry and Roy's: node ``a`` dominates ``b`` when ``c_a ≤ c_b``,
``Σ_a ⪯ Σ_b`` and ``Λ_a ⪯ Λ_b`` (Loewner order of the full covariances, to the relative
tolerance ``dominance_tol`` of :func:`~symgbt.planners.sst.dominates`). The order of ``Σ``
survives every continuation (the Riccati flow and the Kalman update are monotone); that of
``Λ`` does when the covariances commute (isotropic beliefs, as in the GaussianBeliefTrees
scenes) and is otherwise the heuristic Bry and Roy use. Pruning by it can only cost
completeness or optimality, never safety: every plan returned was checked along every one
of its intervals from the start belief. With ``bound=True`` a node whose cost plus the
distance from its mean to the goal cannot beat the best solution is not added.

A node whose belief passes the goal test at its vertex is a solution; the search is anytime
(it runs until its budget) and returns the best. Where the belief does not depend on the
path (an LTI system measured everywhere, past its transient), every vertex keeps one node,
the cheapest, and RRBT is an RRG with the chance-constrained check.

Statistics (``result.stats``, besides the common ones): ``vertices``, ``edges``,
``belief_nodes`` (alive) and ``belief_nodes_added``, ``propagations`` (pushes of a node
along an edge), ``dominated`` (nodes taken out of their vertex's set), ``discarded``
(arrivals dominated there), ``bounded`` (cut by the cost bound), ``cut_by_time`` (queued
nodes left when the budget ran out in the middle of a propagation), ``filled_in``
(vertices joined to their neighbours after the first solution), ``connect_radius`` (the
last radius) and ``rejected`` per constraint kind.
"""

from __future__ import annotations

import math
import numbers
import time
from collections import deque

import numpy as np

from .._docs import shared
from ..errors import ArgumentError
from ..kernels.small import compiled_dominance
from ..models import loewner_orders
from . import sst
from ._base import TreePlanner
from .sst import check_dominance_tol

__all__ = ["RRBT", "dominates", "DOMINANCE_TOLERANCE"]

#: RRBT's default relative tolerance of the covariance order, coarser than SST's: on the
#: GaussianBeliefTrees scenes the transient from the start covariance (Σ falling, Λ rising
#: with time) leaves incomparable beliefs at most vertices, each propagated on. Measured
#: (first solution, 5 s budget, seeds 0 and 1): at 1e-3 neither gbt-block nor gbt-narrow was
#: solved, with 3-20 beliefs per vertex; at 0.03 gbt-block in 2.7-4.8 s; at 0.1 in 1.8-2.6 s.
DOMINANCE_TOLERANCE = 0.1


@shared
def dominates(cost_a, Sigma_a, Lambda_a, cost_b, Sigma_b, Lambda_b, tol=DOMINANCE_TOLERANCE):
    """RRBT's partial order: whether belief node ``a`` dominates node ``b`` at one vertex.

    ``c_a ≤ c_b``, ``Σ_b − Σ_a ⪰ 0`` and ``Λ_b − Λ_a ⪰ 0``, each covariance order to the
    relative tolerance ``tol`` (as :func:`symgbt.planners.sst.dominates`).

    {costs}
    Sigma_a, Lambda_a, Sigma_b, Lambda_b : ndarray, shape (n, n)
        The nodes' estimation and estimate covariances.
    {order_tol}
    """
    return (sst.dominates(cost_a, Sigma_a, cost_b, Sigma_b, tol)
            and sst.dominates(cost_a, Lambda_a, cost_b, Lambda_b, tol))


@shared
class RRBT(TreePlanner):
    """RRBT (see the module docstring).

    Parameters
    ----------
    connect_radius : float, optional
        Radius (> 0, sampled coordinates) of the neighbours a new vertex is joined to.
        Default: RRG's shrinking radius ``γ (log n / n)^{1/d}`` (``n`` vertices, ``d``
        sampled coordinates, ``γ = 2 (1 + 1/d)^{1/d} (μ / ζ_d)^{1/d}`` with ``μ`` the volume
        of the sampling box and ``ζ_d`` that of the unit ball), at most the reach of one edge.
    max_neighbors : int
        Most neighbours joined to a new vertex (>= 0; 0: only the vertex it grew from).
        Default 4.
    neighbors_until_solution : int, optional
        Most neighbours joined to a new vertex while there is no solution (>= 0). In the
        iteration after the first solution the vertices joined to fewer than
        ``max_neighbors`` are joined to their neighbours within the radius then, and the
        graph grows with ``max_neighbors``: fewer beliefs to propagate before the first
        solution, the same kind of graph after it. Default 0 (a tree until the first
        solution: on the GaussianBeliefTrees scenes 3.4-8.7 times sooner than with 4
        neighbours throughout, the cost after 30 s within 0.2 %: docs/results); None:
        ``max_neighbors`` throughout.
    bound : bool
        Do not add nodes that cannot improve on the best solution. Default True.
    dominance_tol : float
        Relative tolerance (>= 0) of the covariance order: covariances closer than this
        (relative to ``max(1, largest entry)``) count as equal. Default 0.1
        (:data:`DOMINANCE_TOLERANCE`).
    {planner_common}
    **common
        The parameters of :class:`~symgbt.planners.TreePlanner` above (by keyword).

    Attributes
    ----------
    tree_ : BeliefTree
        The belief nodes of the last :meth:`solve` (their parents are the nodes they were
        propagated from).
    graph_ : object
        Its graph: ``n_vertices``, ``means`` (vertices' means), ``nodes`` (the belief nodes
        at each vertex), ``edges`` (``(source, target, controls, gain)``), ``out`` (the
        out-edges of each vertex) and ``vertex`` (the vertex of each belief node).
    """

    name = "rrbt"

    def __init__(self, connect_radius=None, max_neighbors=4, neighbors_until_solution=0,
                 bound=True, dominance_tol=DOMINANCE_TOLERANCE, **common):
        super().__init__(**common)
        self.connect_radius = connect_radius
        self.max_neighbors = max_neighbors
        self.neighbors_until_solution = neighbors_until_solution
        self.bound = bound
        self.dominance_tol = dominance_tol

    def _validate_extra(self, problem):
        v = self.connect_radius
        if v is not None and (isinstance(v, bool) or not (
                isinstance(v, numbers.Real) and np.isfinite(v) and v > 0)):
            raise ArgumentError(f"connect_radius must be a positive number; got {v!r}.",
                                "connect_radius")
        for name in ("max_neighbors", "neighbors_until_solution"):
            v = getattr(self, name)
            if v is None and name != "max_neighbors":
                continue
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 0:
                raise ArgumentError(f"{name} must be an integer >= 0; got {v!r}.", name)
        if not isinstance(self.bound, bool | np.bool_):
            raise ArgumentError(f"bound must be True or False; got {self.bound!r}.", "bound")
        check_dominance_tol(self.dominance_tol)

    # ---------------------------------------------------------------- set-up
    def _begin(self, search):
        if not search.model.can("connect"):
            raise ArgumentError(f"planner 'rrbt' needs a belief model that joins two means "
                                f"exactly (steering with connect); the {search.model.mode!r} "
                                f"model {type(search.model).__name__} has none.", "planner")
        search.model.prepare(many=True)         # its out-edges are followed side by side
        p = search.problem
        graph = search.graph = _Graph(p.system.n_states, search.key_index)
        graph.add_vertex(p.start.mean)
        graph.attach(search.root, 0)
        d = len(search.key_index)
        lo, hi = p.sample_bounds
        volume = float(np.prod(hi - lo))
        ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
        search.gamma = 2 * (1 + 1 / d) ** (1 / d) * (volume / ball) ** (1 / d)
        search.counts = {"propagations": 0, "dominated": 0, "discarded": 0, "bounded": 0,
                         "cut_by_time": 0, "filled_in": 0}
        search.radius = self._radius(search)
        search.sparse = deque()      # vertices joined to fewer neighbours than max_neighbors

    def _radius(self, search):
        if self.connect_radius is not None:
            return float(self.connect_radius)
        n, d = search.graph.n_vertices, len(search.key_index)
        if n < 2:
            return search.steer.reach
        return min(search.steer.reach, search.gamma * (math.log(n) / n) ** (1 / d))

    # ---------------------------------------------------------------- iteration
    def _iterate(self, search):
        tree, graph = search.tree, search.graph
        if search.sparse and search.state.best_cost < np.inf:
            self._fill_in(search)
        key = self._sample(search)
        i = search.nearest(key)
        if not np.isfinite(tree.base[i]):      # no node left to extend
            return
        edge = self._extend(search, i, key)
        if edge is None:
            return
        most = self.max_neighbors          # (as the iteration starts: before its arrivals)
        solved = search.state.best_cost < np.inf
        if self.neighbors_until_solution is not None and not solved:
            most = self.neighbors_until_solution
        v = graph.vertex[i]
        queue = deque()
        w, e, _ = self._new_vertex(search, i, edge, queue)
        for n in list(graph.nodes[v]):
            if n != i:
                self._push(search, n, e, queue)
        search.radius = self._radius(search)
        self._join(search, w, v, most, edge[6], queue)
        if most < self.max_neighbors:
            search.sparse.append((w, edge[6]))
        self._spread(search, queue)

    def _fill_in(self, search):
        """Join the vertices added with fewer than ``max_neighbors`` neighbours (oldest first)
        to their neighbours within the present radius, and propagate the beliefs along the
        new edges (until the time budget is spent)."""
        graph, queue, deadline = search.graph, deque(), search.deadline
        while search.sparse:
            if deadline is not None and time.perf_counter() > deadline:
                break
            w, g = search.sparse.popleft()
            for e in self._join(search, w, None, self.max_neighbors, g, queue):
                for n in list(graph.nodes[w]):
                    self._push(search, n, e, queue)
            search.counts["filled_in"] += 1
        self._spread(search, queue)

    def _join(self, search, w, v, most, g, queue):
        """Join vertex ``w`` both ways to its neighbours within the radius it is not yet
        joined to (at most ``most``, nearest first) and to ``v`` (the vertex it grew from,
        one way: the edge from ``v`` exists), queueing the beliefs that take the new
        in-edges. Returns the new out-edges (``w``'s beliefs are not pushed along them)."""
        graph, connect = search.graph, search.steer.connect
        joined = {graph.edges[e][1] for e in graph.out[w]}
        out = []
        for u in graph.near(w, search.radius, most, v, joined):
            c = connect(graph.means[w], graph.means[u])
            if c is not None:
                out.append(graph.add_edge(w, u, c, g))
            if u == v:
                continue
            c = connect(graph.means[u], graph.means[w])
            if c is not None:
                e2 = graph.add_edge(u, w, c, g)
                for n in list(graph.nodes[u]):
                    self._push(search, n, e2, queue)
        return out

    def _new_vertex(self, search, i, edge, queue):
        """A new vertex at the end of ``edge`` from node ``i``, the edge to it and the
        belief arriving there: ``(vertex, edge, node)`` (node None when dominated)."""
        tree, graph = search.tree, search.graph
        x, S, L, cost, controls, reached, g, progress = edge
        w = graph.add_vertex(x)
        e = graph.add_edge(graph.vertex[i], w, controls, g)
        graph.edge_cost[e] = cost - tree.cost[i]
        return w, e, self._arrive(search, i, e, S, L, cost, progress, queue)

    def _admit(self, search, i, edge):
        queue = deque()
        _, _, j = self._new_vertex(search, i, edge, queue)
        self._spread(search, queue)
        return j

    def _spread(self, search, queue):
        """Breadth-first propagation of the queued nodes along every out-edge (until the
        queue is empty or the time budget is spent: the nodes added so far stay)."""
        graph = search.graph
        deadline = search.deadline
        while queue:
            if deadline is not None and time.perf_counter() > deadline:
                search.counts["cut_by_time"] += len(queue)
                return
            n, serial = queue.popleft()
            if graph.serial.get(n) != serial:
                continue                         # out of its set (or its slot reused) since
            edges = list(graph.out[graph.vertex[n]])
            ahead = self._follow_ahead(search, n, edges)
            for e in edges:
                if n not in graph.vertex:
                    break
                self._push(search, n, e, queue, ahead.get(e))

    def _follow_ahead(self, search, n, edges):
        """Node ``n``'s passages along those of ``edges`` the cost bound lets through now,
        followed side by side (:meth:`BeliefModel.follow_many`; a task with constraints of
        its own is followed edge by edge). The bound only tightens while they are taken in
        turn, so :meth:`_push` meets each edge as it would have without them."""
        if search.task.dense:
            return {}
        keep = [e for e in edges if not self._beyond_bound(search, n, e)]
        if len(keep) < 2:
            return {}
        graph, tree = search.graph, search.tree
        runs = search.model.follow_many(
            graph.means[graph.vertex[n]], tree.Sigma[n], tree.Lambda[n],
            [graph.edges[e][2] for e in keep], [graph.edges[e][3] for e in keep])
        return dict(zip(keep, runs))

    def _beyond_bound(self, search, n, e):
        """Whether the cost bound cuts node ``n``'s push along edge ``e`` before it is
        followed (its cost so far plus the edge's, known or bounded below, cannot beat the
        best solution)."""
        best = search.state.best_cost
        if not (self.bound and best < np.inf):       # (nothing to prune before a solution)
            return False
        src = search.graph.edges[e][0]
        return search.tree.cost[n] + max(search.graph.edge_cost[e], self._lower_bound(
            search, search.graph.means[src])) >= best

    def _push(self, search, n, e, queue, run=None):
        """Propagate belief node ``n`` along edge ``e`` (its passage ``run`` when already
        followed); keep the result when it survives."""
        tree, graph, model = search.tree, search.graph, search.model
        src, dst, controls, g = graph.edges[e]
        if self._beyond_bound(search, n, e):
            search.counts["bounded"] += 1
            return
        known = graph.edge_cost[e]          # the nominal's cost, once an edge was traversed
        search.counts["propagations"] += 1
        task = search.task
        t0 = tree.depth[n] * search.dt
        # a task with constraints of its own is followed along the edge's grid; the others
        # advance at the edge's end
        if run is None:
            run = model.follow(graph.means[src], tree.Sigma[n], tree.Lambda[n], controls, g,
                               *((task, int(tree.progress[n]), t0, False) if task.dense
                                 else ()))
        if run.failure is not None:
            search.stats["rejected"][run.failure.kind] += 1
            return
        if not known:
            ec = 0.0
            for b, u in zip(run.beliefs[:-1], controls):
                ec += self._interval_cost(search, b[0], u)
            graph.edge_cost[e] = known = ec
        cost = tree.cost[n] + known
        best = search.state.best_cost
        if self.bound and best < np.inf and cost + self._lower_bound(
                search, graph.means[dst]) >= best:
            search.counts["bounded"] += 1
            return
        _, S, L = run.end
        # the task advances at the edge's end, at the vertex's mean (the edge joins it
        # exactly)
        progress = run.progress if task.dense else task.advance(
            int(tree.progress[n]), t0 + len(controls) * search.dt, graph.means[dst], S, L)
        self._arrive(search, n, e, S, L, cost, progress, queue)

    def _arrive(self, search, parent, e, S, L, cost, progress, queue):
        """A belief reaching the end of edge ``e`` from node ``parent`` in the task's
        ``progress``: keep it unless a node there dominates it (then None; else the new node)
        and remove the nodes it dominates."""
        tree, graph, order = search.tree, search.graph, search.model.covariance_order
        _, dst, controls, g = graph.edges[e]
        here = graph.nodes[dst]
        beaten = ()
        if here:
            tol = self.dominance_tol
            same = search.task.comparable(tree.progress[here], progress)
            fast = _compiled_dominance(order, S.shape[0])
            if fast is not None:               # the same verdicts, compiled
                beaten = fast(here, tree.Sigma, tree.Lambda, tree.cost, same, S, L, cost, tol)
            else:
                beaten = _dominance(order, tree, np.array(here, dtype=np.int64), same, S, L,
                                    cost, tol)
            if beaten is None:
                search.counts["discarded"] += 1
                return None
        reached = search.task.accepting(progress)
        j = tree.add(parent, graph.means[dst], S, L, cost, controls, g, progress)
        graph.attach(j, dst)
        if len(beaten):
            ancestors = set(tree.path(j))
            for b in beaten:
                if int(b) not in ancestors:
                    self._remove(search, int(b))
        if reached:
            tree.mark_goal(j)
            search.record_solution(j, cost)
        else:
            queue.append((j, graph.serial[j]))
            search.note_closest(j)
        return j

    def _remove(self, search, b):
        """Take a dominated node out of its vertex's set: it is neither extended, propagated
        nor compared again. Its descendants stay (their paths were checked; nodes from the
        one that dominates it replace them where they can); a node left without children
        is freed, and so, recursively, are its parents that are out of their sets."""
        tree, graph = search.tree, search.graph
        graph.detach(b)
        tree.deactivate(b)
        search.counts["dominated"] += 1
        while b > 0 and tree.children[b] == 0 and b not in graph.vertex:
            p = int(tree.parent[b])
            tree.remove(b)
            b = p

    def _extra_stats(self, search):
        self.graph_ = search.graph
        g = search.graph
        return {"vertices": g.n_vertices, "edges": len(g.edges),
                "belief_nodes": search.tree.n_alive,
                "belief_nodes_added": search.tree.n_added,
                "connect_radius": search.radius, **search.counts}


class _Graph:
    """RRBT's graph: vertices (means, grown by doubling), directed edges, and the belief nodes
    (tree slots) at each vertex with their children."""

    def __init__(self, n, key_index, capacity=256):
        self.key_index = np.asarray(key_index)
        self.means = np.zeros((capacity, n))
        self.keys = np.zeros((capacity, len(key_index)))
        self.n_vertices = 0
        self.nodes, self.out, self.edges, self.edge_cost = [], [], [], []
        self.vertex, self.serial = {}, {}
        self._serial = 0

    def add_vertex(self, mean):
        if self.n_vertices == self.means.shape[0]:
            for name in ("means", "keys"):
                a = getattr(self, name)
                b = np.zeros((2 * a.shape[0], a.shape[1]))
                b[: a.shape[0]] = a
                setattr(self, name, b)
        w = self.n_vertices
        self.means[w] = mean
        self.keys[w] = mean[self.key_index]
        self.nodes.append([])
        self.out.append([])
        self.n_vertices += 1
        return w

    def add_edge(self, src, dst, controls, gain):
        self.edges.append((src, dst, np.asarray(controls, float), int(gain)))
        self.edge_cost.append(0.0)
        self.out[src].append(len(self.edges) - 1)
        return len(self.edges) - 1

    def attach(self, node, v):
        self.vertex[node] = v
        self.nodes[v].append(node)
        self._serial += 1
        self.serial[node] = self._serial

    def detach(self, node):
        self.nodes[self.vertex.pop(node)].remove(node)
        del self.serial[node]

    def near(self, w, radius, most, always=None, skip=()):
        """``always`` (when given) and the vertices within ``radius`` of ``w`` (nearest first,
        at most ``most``) other than those of ``skip``."""
        d2 = ((self.keys[: self.n_vertices] - self.keys[w]) ** 2).sum(axis=1)
        d2[w] = np.inf
        d2[list(skip)] = np.inf
        if always is not None:
            d2[always] = np.inf
        idx = np.flatnonzero(d2 <= radius * radius)
        idx = idx[np.argsort(d2[idx])][:most].tolist()
        return idx if always is None else [always, *idx]


def _compiled_dominance(order, d):
    """The compiled dominance test where the order is the Loewner order of ``d ≤ 2``
    covariances (:func:`~symgbt.kernels.small.compiled_dominance`), else None."""
    return compiled_dominance() if order is loewner_orders and d <= 2 else None


def _dominance(order, tree, here, same, S, L, cost, tol):
    """Whether a node of ``here`` dominates the belief ``(S, L)`` of cost ``cost`` (then
    None), else the nodes it dominates: Bry and Roy's partial order by ``order``."""
    k, d = here.size, S.shape[0]        # Σ's and Λ's orders in one call
    covs, ref = np.empty((2 * k, d, d)), np.empty((2 * k, d, d))
    covs[:k], covs[k:], ref[:k], ref[k:] = tree.Sigma[here], tree.Lambda[here], S, L
    over, under = order(covs, ref, tol)
    c = tree.cost[here]
    if np.any((c <= cost) & under[:k] & under[k:] & same):
        return None
    return here[(cost <= c) & over[:k] & over[k:] & same]
