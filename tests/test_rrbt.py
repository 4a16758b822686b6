"""RRBT: the partial order, beliefs kept side by side at a vertex, its plans' chance
constraints, exact connections, parameters and statistics."""

import numpy as np
import pytest
from _risk import assert_keeps_its_chance_constraint

import symgbt as sg
from symgbt import Box
from symgbt.errors import ArgumentError
from symgbt.planners.rrbt import dominates


def _lit_detour():
    """A wall with a 5-wide gap, dark but for a patch above the straight route and the goal's
    side: straight to the gap the spread grows too wide; through the patch it passes."""
    s = sg.single_integrator(dt=0.2, process_noise=0.5, measurement_noise=0.01)
    good = 0.01 * np.eye(2)
    sensing = sg.Sensing([sg.SensingRegion(Box([30.0, 14.0], [38.0, 24.0]), good),
                          sg.SensingRegion(Box([46.0, 0.0], [60.0, 20.0]), good)])
    return sg.Problem(s, sg.GaussianBelief([5.0, 10.0], 0.05 * np.eye(2)),
                      [Box([40.0, 0.0], [44.0, 7.5]), Box([40.0, 12.5], [44.0, 40.0])],
                      goal=Box([52.0, 7.0], [58.0, 13.0]), bounds=Box([0.0, 0.0], [60.0, 40.0]),
                      control_bounds=Box([-10.0, -10.0], [10.0, 10.0]), p_safe=0.1,
                      sensing=sensing)


@pytest.fixture(scope="module")
def detour_run():
    p = _lit_detour()
    algo = sg.planners.RRBT(max_steps=10)
    r = sg.plan(p, algo, "ct", seed=0, max_iterations=300, time_limit=None)
    return p, algo, r


def test_the_partial_order():
    I = np.eye(2)
    assert dominates(1.0, I, I, 2.0, 2 * I, 2 * I)            # cheaper, both smaller
    assert dominates(1.0, I, I, 1.0, I, I)                    # equal: either way
    assert not dominates(2.0, I, I, 1.0, 2 * I, 2 * I)        # smaller but costlier
    assert not dominates(1.0, I, 3 * I, 2.0, 2 * I, 2 * I)    # Σ smaller, Λ larger
    assert not dominates(1.0, 3 * I, I, 2.0, 2 * I, 2 * I)    # Λ smaller, Σ larger
    # not comparable in the Loewner order although the traces compare
    assert not dominates(1.0, np.diag([0.5, 1.5]), I, 2.0, I, I)
    # within the relative tolerance the covariances count as equal
    assert dominates(1.0, 1.05 * I, I, 2.0, I, I, tol=0.1)
    assert not dominates(1.0, 1.05 * I, I, 2.0, I, I, tol=0.01)


def _near_ties(rng, count, d):
    """Pairs of covariances, equal, a rounding apart, a little apart or far apart."""
    for _ in range(count):
        r = int(rng.integers(1, 7))
        A = rng.normal(size=(r, d, d))
        A = (A @ A.swapaxes(1, 2)) * rng.choice([1e-3, 1.0, 1e3])
        E = rng.normal(size=(d, d))
        B = A[int(rng.integers(r))] + rng.choice([0.0, 1e-15, 1e-9, 1e-3, 1.0]) * (E + E.T)
        yield A, B, float(rng.choice([0.0, 1e-9, 1e-6]))


@pytest.mark.parametrize("d", [1, 2])
def test_compiled_loewner_order_gives_numpy_verdicts(d, rng):
    from symgbt.kernels.small import compiled_dominance, compiled_loewner
    from symgbt.models._order import _loewner_numpy
    from symgbt.planners.rrbt import _dominance
    fast, dominance = compiled_loewner(), compiled_dominance()
    assert fast is not None and dominance is not None
    kept = discarded = 0
    for A, B, tol in _near_ties(rng, 400, d):
        for ref in (B, np.broadcast_to(B, A.shape).copy()):
            for x, y in zip(fast(A, ref, tol), _loewner_numpy(A, ref, tol)):
                np.testing.assert_array_equal(x, y)
        # the dominance of a belief (B, B/2) against nodes (A, A/2) of costs around its own
        tree = type("Tree", (), {})()
        tree.Sigma, tree.Lambda = A, 0.5 * A
        tree.cost = rng.choice([0.5, 1.0, 2.0], size=len(A))
        here, same = np.arange(len(A)), rng.random(len(A)) < 0.8
        want = _dominance(sg.models.loewner_orders, tree, here, same, B, 0.5 * B, 1.0, tol)
        got = dominance(list(here), tree.Sigma, tree.Lambda, tree.cost, same, B, 0.5 * B,
                        1.0, tol)
        assert (got is None) == (want is None)
        if want is not None:
            assert got == want.tolist()
            kept += 1
        discarded += want is None
    assert kept and discarded


def test_two_beliefs_at_a_vertex_and_the_more_certain_one_wins(detour_run):
    p, algo, r = detour_run
    assert r.solved
    tree, graph = algo.tree_, algo.graph_
    model = sg.models.model(p, "ct")
    goal = [i for i in range(tree.size) if tree.alive[i] and tree.goal[i]
            and abs(tree.cost[i] - r.cost) < 1e-9]
    path = tree.path(goal[0])
    found = 0
    for at, n in enumerate(path):
        v = graph.vertex.get(n)
        if v is None:
            continue
        for o in graph.nodes[v]:
            if o == n or tree.cost[o] >= tree.cost[n]:
                continue
            # a cheaper belief kept beside the plan's: more uncertain (not dominated) ...
            assert not dominates(tree.cost[n], tree.Sigma[n], tree.Lambda[n], tree.cost[o],
                                 tree.Sigma[o], tree.Lambda[o], tol=algo.dominance_tol)
            assert np.trace(tree.Sigma[o] + tree.Lambda[o]) > np.trace(
                tree.Sigma[n] + tree.Lambda[n])
            # ... that cannot follow the plan's rest to the goal
            x, S, L = graph.means[v], tree.Sigma[o], tree.Lambda[o]
            ok = True
            for m in path[at + 1:]:
                for u in tree.edge_u[m, : tree.edge_k[m]]:
                    res = model.check(x, S, L, u)
                    if not res.valid:
                        ok = False
                        break
                    x, S, L = res.end
                if not ok:
                    break
            assert not (ok and p.goal_test(x, S, L))
            found += 1
    assert found >= 1
    # the plan took the lit patch: measured before the wall
    k_wall = np.argmax(r.plan.belief.means[:: p.substeps, 0] > 40.0)
    assert r.plan.measured[: k_wall].any()


def test_its_ct_plan_keeps_the_chance_constraint(detour_run):
    p, _, r = detour_run
    assert_keeps_its_chance_constraint(p, r.plan)


def test_statistics_and_graph(detour_run):
    p, algo, r = detour_run
    st, graph = r.stats, algo.graph_
    assert st["vertices"] == graph.n_vertices
    assert st["edges"] == len(graph.edges)
    assert st["belief_nodes"] == algo.tree_.n_alive >= st["vertices"] - 1
    assert st["belief_nodes"] > st["vertices"]        # some vertex holds two beliefs
    assert st["propagations"] >= st["belief_nodes_added"] - st["vertices"]
    for kind in ("dominated", "discarded", "bounded", "rejected", "cut_by_time"):
        assert kind in st
    # every node in a vertex's set sits at that vertex's mean
    for v in range(graph.n_vertices):
        for n in graph.nodes[v]:
            np.testing.assert_allclose(algo.tree_.mean[n], graph.means[v])
    # exact connections: each edge's controls bring its source's mean to its target's
    s = p.system
    F, H = s.discretize()[:2]
    for src, dst, U, _ in graph.edges[:200]:
        x = graph.means[src]
        for u in U:
            x = F @ x + H @ u
        np.testing.assert_allclose(x, graph.means[dst], atol=1e-8)


def test_measured_everywhere_one_belief_per_vertex():
    """Without sensing regions the belief does not depend on the path (past the transient):
    RRBT keeps about one node per vertex, an RRG with the chance-constrained check."""
    p = sg.benchmarks.problem("env1")
    r = sg.plan(p, "rrbt", "ct", seed=0, max_iterations=150, time_limit=None)
    assert r.solved
    st = r.stats
    assert st["belief_nodes"] <= 1.2 * st["vertices"]
    assert_keeps_its_chance_constraint(p, r.plan)


@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_solves_a_scene(mode):
    p = sg.benchmarks.problem("gbt-block")
    r = sg.plan(p, "rrbt", mode, seed=0, stop=sg.planners.FirstSolution(), time_limit=60,
                **sg.benchmarks.planner_settings("gbt-block"))
    assert r.solved and r.plan.mode == mode
    assert p.goal_test(r.plan.belief.means[-1], r.plan.belief.Sigma[-1],
                       r.plan.belief.Lambda[-1])
    if mode == "ct":
        assert_keeps_its_chance_constraint(p, r.plan)


def test_few_neighbors_until_the_first_solution_then_the_graph():
    """With ``neighbors_until_solution`` the search to the first solution is the one with
    that many neighbours (the same plan), and after it the new vertices join up to
    ``max_neighbors`` (more edges than with that many throughout)."""
    p = sg.benchmarks.problem("env1")
    first = [sg.plan(p, sg.RRBT(**kw), "ct", seed=0, stop=sg.planners.FirstSolution(),
                     time_limit=None)
             for kw in ({"max_neighbors": 0}, {"neighbors_until_solution": 0})]
    assert first[0].solved
    np.testing.assert_array_equal(first[0].plan.controls, first[1].plan.controls)
    assert first[0].stats["iterations"] == first[1].stats["iterations"]
    n = first[0].stats["iterations"] + 60
    runs = [sg.plan(p, sg.RRBT(**kw), "ct", seed=0, max_iterations=n, time_limit=None)
            for kw in ({"max_neighbors": 0}, {"neighbors_until_solution": 0})]
    a, b = (r.stats for r in runs)
    assert b["edges"] > a["edges"] and b["vertices"] > 0
    assert runs[1].cost <= first[1].cost


def test_the_graph_is_filled_in_after_the_first_solution():
    """The vertices added with no neighbours until the first solution are joined, in the
    iteration after it, to every vertex within the radius that the exact connection reaches
    (``max_neighbors`` above their number): each such ordered pair has its edge, more than
    the graph had at the first solution."""
    p = sg.benchmarks.problem("env1")
    kw = {"neighbors_until_solution": 0, "max_neighbors": 10_000, "connect_radius": 10.0}
    before = sg.RRBT(**kw)
    first = sg.plan(p, before, "ct", seed=0, stop=sg.planners.FirstSolution(),
                    time_limit=None)
    planner = sg.RRBT(**kw)
    after = sg.plan(p, planner, "ct", seed=0, max_iterations=first.stats["iterations"] + 1,
                    time_limit=None)
    n = first.stats["vertices"]
    assert after.stats["filled_in"] == n - 1          # every vertex but the start's
    graph = planner.graph_
    edges = {(s, d) for s, d, *_ in graph.edges}
    connect = sg.models.model(p, "ct").steering(planner.max_steps).connect
    keys = graph.keys[:n]
    pairs = [(a, b) for a in range(n) for b in range(n)
             if a != b and np.sum((keys[a] - keys[b]) ** 2) <= 10.0 ** 2
             and connect(graph.means[a], graph.means[b]) is not None]
    assert all(pair in edges for pair in pairs)
    # a tree until then: each vertex and its parent, both ways
    assert len(before.graph_.edges) <= 2 * (n - 1) < len(pairs)


def test_connect_is_exact_and_respects_the_control_set():
    p = sg.benchmarks.problem("env1", system="double_integrator")
    model = sg.models.model(p, "ct")
    steer = model.steering(5)
    x0, x1 = np.array([5.0, 5.0, 0.0, 0.0]), np.array([9.0, 6.0, 1.0, 0.0])
    U = steer.connect(x0, x1)
    assert U is not None and U.shape[1] == 2 and 2 <= len(U) <= 5
    F, H = p.system.discretize()[:2]
    x = x0
    for u in U:
        x = F @ x + H @ u
    np.testing.assert_allclose(x, x1, atol=1e-9)
    lo, hi = p.control_bounds.lo, p.control_bounds.hi
    assert np.all(U >= lo) and np.all(U <= hi)
    assert steer.connect(x0, np.array([45.0, 45.0, 0.0, 0.0])) is None   # beyond 5 intervals


@pytest.mark.parametrize("system, control", [
    ("single_integrator", None), ("double_integrator", None),
    ("single_integrator", sg.Polytope([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, -1.0]],
                                      [8.0, 6.0, 6.0, 7.0]))])
def test_connect_screen_skips_no_interval_count_the_loop_takes(system, control, rng,
                                                                monkeypatch):
    # the screen of every k at once only starts connect's own loop later where no k before
    # can join: the controls are those of the loop from k = 1, to the bit
    from symgbt.models._steering import LeastSquaresSteering
    p = sg.benchmarks.problem("env1", system=system)
    if control is not None:
        p = p.replace(control_bounds=control)
    steer = sg.models.model(p, "ct").steering(12)
    n, pairs = p.system.n_states, []
    for _ in range(300):
        a, b = np.zeros(n), np.zeros(n)
        a[:2] = rng.uniform(5, 45, 2)
        b[:2] = a[:2] + rng.normal(scale=rng.choice([0.3, 2.0, 6.0, 20.0]), size=2)
        if n == 4:
            a[2:], b[2:] = rng.normal(size=2), rng.normal(size=2) * rng.choice([0.0, 1.0])
        pairs.append((a, b))
    screened = [steer.connect(a, b) for a, b in pairs]
    monkeypatch.setattr(LeastSquaresSteering, "_screen", lambda self, m, t, tol: 1)
    plain = [steer.connect(a, b) for a, b in pairs]
    lengths = set()
    for x, y in zip(screened, plain):
        assert (x is None) == (y is None)
        if y is not None:
            np.testing.assert_array_equal(x, y)
        lengths.add(None if y is None else len(y))
    assert None in lengths and len(lengths) >= 4      # joined in several k, and not at all


@pytest.mark.parametrize("param, value", [("connect_radius", -1.0), ("connect_radius", "a"),
                                          ("max_neighbors", -1), ("max_neighbors", 1.5),
                                          ("max_neighbors", None),
                                          ("neighbors_until_solution", -2),
                                          ("neighbors_until_solution", 0.5),
                                          ("bound", 1), ("dominance_tol", -0.1)])
def test_bad_parameters(param, value):
    p = sg.benchmarks.problem("env1")
    with pytest.raises(ArgumentError, match=param):
        sg.plan(p, "rrbt", seed=0, max_iterations=5, **{param: value})
