import json

import numpy as np
import pytest
from _risk import assert_keeps_its_chance_constraint

import symgbt as sg
from symgbt.barriers import quantile_risk
from symgbt.kernels import interval_reference
from symgbt.planners import (
    BeliefTree,
    CostReached,
    FirstSolution,
    IterationLimit,
    SearchState,
    TimeLimit,
)

RRT_BUDGET = FirstSolution() | IterationLimit(20000)  # deterministic: RRT stops far earlier


@pytest.fixture(scope="module")
def problems():
    return {(env, s): sg.benchmarks.problem(env, system=s)
            for env in ("env1", "env4", "env6") for s in sg.benchmarks.SYSTEMS}


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("mode", ["ct", "dt"])
@pytest.mark.parametrize("planner", ["rrt", "sst"])
def test_planners_solve_a_small_problem(problems, planner, mode, system):
    p = problems[("env1", system)]
    r = sg.plan(p, planner, mode, seed=3, stop=RRT_BUDGET)
    assert r.solved and r.status is sg.PlanStatus.SOLVED
    plan = r.plan
    k, m = plan.controls.shape
    assert plan.mode == mode and m == p.system.n_controls
    assert len(plan.belief) == (k * p.substeps + 1 if mode == "ct" else k + 1)
    np.testing.assert_allclose(plan.gain, p.gain if mode == "ct" else sg.dlqr_gain(p.system))
    assert np.all(np.abs(plan.controls) <= 10.0)
    assert p.goal_test(plan.belief.means[-1], plan.belief.Sigma[-1], plan.belief.Lambda[-1])
    assert r.cost == pytest.approx(plan.length(), rel=1e-9)
    assert r.stats["nodes"] >= 2 and r.stats["iterations"] >= 1
    assert r.stats["time_to_first_solution"] is not None


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("env", ["env4", "env6"])
def test_ct_plans_keep_the_chance_constraint_on_a_finer_grid(problems, env, system):
    """Re-propagate independently (numpy, 4x finer grid) and measure the risk two ways."""
    p = problems[(env, system)]
    r = sg.plan(p, "rrt", "ct", seed=11, stop=RRT_BUDGET)
    assert r.solved
    assert_keeps_its_chance_constraint(p, r.plan)


def test_same_seed_same_tree_and_plan(problems):
    p = problems[("env4", "single_integrator")]
    runs = []
    for seed in (5, 5, 6):
        planner = sg.SST()
        r = planner.solve(p, "ct", seed=seed, max_iterations=1500)
        t = planner.tree_
        runs.append((r, t.mean[: t.size].copy(), t.parent[: t.size].copy()))
    (a, ma, pa), (b, mb, pb), (c, mc, _) = runs
    np.testing.assert_array_equal(ma, mb)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.plan.controls, b.plan.controls)
    assert a.cost == b.cost and a.stats["rejected"] == b.stats["rejected"]
    assert ma.shape != mc.shape or not np.array_equal(ma, mc)


def test_a_generator_seed_is_used_and_not_recorded(problems):
    p = problems[("env1", "single_integrator")]
    r1 = sg.plan(p, seed=np.random.default_rng(2), max_iterations=300)
    r2 = sg.plan(p, seed=2, max_iterations=300)
    np.testing.assert_array_equal(r1.plan.controls, r2.plan.controls)
    assert r1.seed is None and r2.seed == 2 and r2.stats["seed"] == 2


def test_sst_prunes_and_keeps_a_consistent_tree(problems):
    p = problems[("env4", "single_integrator")]
    planner = sg.SST()
    r = planner.solve(p, "ct", seed=1, max_iterations=4000)
    t = planner.tree_
    assert r.solved and r.stats["pruned"] > 0
    alive = np.flatnonzero(t.alive[: t.size])
    assert len(alive) == r.stats["nodes"] == len(t)
    counts = np.bincount(t.parent[alive][t.parent[alive] >= 0], minlength=t.size)
    np.testing.assert_array_equal(counts[alive], t.children[alive])
    for i in alive[1:]:
        assert t.alive[t.parent[i]]
        if t.children[i] == 0:  # every leaf is expandable or has reached the goal
            assert t.active[i] or t.goal[i]
    # every node ever added is either still in the tree or was pruned from it
    assert r.stats["nodes_added"] == len(alive) + r.stats["pruned"]
    assert sorted(np.flatnonzero(~t.alive[: t.size])) == sorted(t._free)
    # the anytime search only ever improves its best cost
    costs = [c for _, _, c in r.stats["cost_history"]]
    assert costs == sorted(costs, reverse=True) and costs[-1] == r.cost


def test_sst_improves_on_rrt(problems):
    p = problems[("env4", "single_integrator")]
    rrt = [sg.plan(p, "rrt", seed=s, stop=RRT_BUDGET).cost for s in range(4)]
    sst = [sg.plan(p, "sst", seed=s, max_iterations=3000).cost for s in range(4)]
    assert np.mean(sst) < np.mean(rrt)
    straight = np.linalg.norm(np.array([42.0, 42.0]) - 5.0)
    assert min(sst) >= straight  # no plan is shorter than the straight line to the goal


def test_nearest_neighbour_is_the_w2_nearest(rng):
    for sample_var in (0.0, 0.3):
        tree = BeliefTree(4, 2, 3, [0, 1, 2, 3], sample_var * np.eye(4))
        beliefs = []
        for _ in range(300):
            A = rng.normal(size=(4, 4))
            S, L = 0.1 * np.eye(4) + 0.05 * A @ A.T, 0.02 * np.eye(4)
            mean = rng.uniform(0, 10, 4)
            tree.add(-1 if not beliefs else 0, mean, S, L, 0.0, np.zeros((1, 2)))
            beliefs.append((mean, S + L))
        for _ in range(20):
            s = rng.uniform(0, 10, 4)
            w2 = [sg.wasserstein2(mu, G, s, sample_var * np.eye(4)) for mu, G in beliefs]
            assert tree.nearest(s) == int(np.argmin(w2))
            np.testing.assert_allclose(np.sqrt(np.maximum(tree.distances2(s), 0)), w2,
                                       atol=1e-6)


def test_tree_grows_and_frees_slots():
    tree = BeliefTree(2, 2, 2, [0, 1], np.zeros((2, 2)), capacity=2)
    root = tree.add(-1, np.zeros(2), np.eye(2), np.zeros((2, 2)), 0.0, np.zeros((0, 2)))
    kids = [tree.add(root, np.full(2, i), np.eye(2), np.zeros((2, 2)), 1.0, np.ones((2, 2)))
            for i in range(5)]
    assert tree.capacity == 8 and len(tree) == 6 and tree.children[root] == 5
    with pytest.raises(ValueError, match="only leaves"):
        tree.remove(root)
    tree.remove(kids[2])
    assert len(tree) == 5 and tree.children[root] == 4
    j = tree.add(kids[0], np.full(2, 9.0), np.eye(2), np.zeros((2, 2)), 2.0, np.ones((1, 2)))
    assert j == kids[2] and tree.depth[j] == 3 and tree.path(j) == [root, kids[0], j]
    assert tree.controls_to(j).shape == (3, 2)


def test_stop_conditions_and_callback(problems):
    p = problems[("env4", "single_integrator")]
    r = sg.plan(p, "sst", seed=0, stop=IterationLimit(250))
    assert r.stats["iterations"] == 250
    seen = []

    def cb(iteration, nodes, best_cost, elapsed):
        seen.append((iteration, nodes, best_cost, elapsed))
        return iteration >= 300

    r = sg.plan(p, "sst", seed=0, max_iterations=5000, callback=cb, callback_every=100)
    assert r.stats["iterations"] == 300
    assert [s[0] for s in seen] == [100, 200, 300, 300]
    assert all(isinstance(s[1], int) and s[3] >= 0 for s in seen)
    # cost reached: the search stops at the first improvement that meets the target
    full = sg.plan(p, "sst", seed=0, max_iterations=3000)
    costs = [c for _, _, c in full.stats["cost_history"]]
    assert len(costs) >= 3
    target = 0.5 * (costs[1] + costs[2])  # met by the third solution, not the second
    r = sg.plan(p, "sst", seed=0, stop=CostReached(target) | IterationLimit(3000))
    assert r.cost == costs[2] <= target < costs[1]
    assert r.stats["iterations"] == full.stats["cost_history"][2][1]
    state = SearchState(iteration=10, nodes=3, best_cost=5.0, elapsed=2.0)
    assert (TimeLimit(1.0) | IterationLimit(100))(state)
    assert not (TimeLimit(1.0) & IterationLimit(100))(state)
    assert (FirstSolution() & CostReached(5.0))(state)
    assert len((TimeLimit(1) | FirstSolution() | IterationLimit(5)).conditions) == 3


def test_the_steering_control_joins_the_candidates_as_the_model_says():
    """steer=None takes the model's steering's word: the LTI least-squares control joins
    the drawn candidates, the nonlinear Gauss–Newton one does not; each search is then the
    one with steer given so (the same plan, iterations and tree), and the other differs."""
    for env, system, adds in (("env1", "double_integrator", True), ("env1", "unicycle", False)):
        p = sg.benchmarks.problem(env, system=system)
        assert sg.models.model(p, "ct").steering(5).adds_control is adds
        runs = {steer: sg.plan(p, "rrt", "ct", seed=3, max_iterations=3000, steer=steer)
                for steer in (None, True, False)}
        assert all(r.solved for r in runs.values())
        same, other = runs[adds], runs[not adds]
        np.testing.assert_array_equal(runs[None].plan.controls, same.plan.controls)
        assert runs[None].stats["iterations"] == same.stats["iterations"]
        assert runs[None].stats["nodes"] == same.stats["nodes"]
        assert (other.stats["iterations"], other.stats["nodes"]) != (
            same.stats["iterations"], same.stats["nodes"])
    # no drawn candidate and no steering control: nothing to extend with
    with pytest.raises(ValueError, match="n_candidates must be >= 1 when steer is False"):
        sg.plan(sg.benchmarks.problem("env1", system="unicycle"), "rrt", n_candidates=0,
                max_iterations=5)


def test_a_search_that_runs_out_returns_what_it_found(problems):
    p = problems[("env6", "double_integrator")]
    r = sg.plan(p, "rrt", seed=0, max_iterations=40)
    assert r.status is sg.PlanStatus.APPROXIMATE and not r.solved
    assert r.plan is not None and np.isfinite(r.cost) and "ends" in r.message
    d_end = p.goal_test.distance(r.plan.belief.means[-1])
    assert d_end < p.goal_test.distance(p.start.mean)


def test_save_and_load_round_trip_exactly(problems, tmp_path):
    for mode in ("ct", "dt"):
        p = problems[("env4", "double_integrator")]
        r = sg.plan(p, "sst", mode, seed=4, max_iterations=800)
        path = r.save(tmp_path / f"result_{mode}.json")
        data = json.loads(path.read_text())  # plain JSON, no pickled objects
        assert data["format"].startswith("symgbt-plan-result")
        q = sg.PlanResult.load(path)
        assert q.status is r.status and q.cost == r.cost and q.seed == r.seed
        assert json.dumps(q.stats, sort_keys=True) == json.dumps(r.stats, sort_keys=True)
        assert q.params == r.params and q.mode == mode and q.planner == "sst"
        for name in ("times", "means", "Sigma", "Lambda"):
            np.testing.assert_array_equal(getattr(q.plan.belief, name),
                                          getattr(r.plan.belief, name))
        np.testing.assert_array_equal(q.plan.controls, r.plan.controls)
        np.testing.assert_array_equal(q.plan.gain, r.plan.gain)
        assert sg.io.problem_to_dict(q.problem) == sg.io.problem_to_dict(p)
        if mode == "ct":
            t = 0.5 * (q.plan.belief.times[3] + q.plan.belief.times[4])
            a, b = q.plan.belief.sample(t), r.plan.belief.sample(t)
            np.testing.assert_array_equal(a.mean, b.mean)
    with pytest.raises(ValueError, match="saved PlanResult"):
        sg.PlanResult.from_dict({"format": "other"})


def test_costs(problems):
    p = problems[("env1", "single_integrator")]
    r = sg.plan(p, "rrt", seed=0, cost="duration", stop=RRT_BUDGET)
    assert r.cost == pytest.approx(r.plan.duration)
    r = sg.plan(p, "rrt", seed=0, cost="effort", stop=RRT_BUDGET)
    assert r.cost == pytest.approx(np.sum(r.plan.controls ** 2) * p.system.dt)


def test_a_dynamic_domain_keeps_failed_nodes_to_their_radius(problems):
    """RRT(dynamic_domain=ρ): a node an extension from failed samples only within ρ times
    the steering's reach (then grows by DOMAIN_GROWTH at each success from it); samples
    beyond are drawn again, not extended. The search still solves, its plan passes the
    model's check, and without the option the search is RRT's own."""
    from symgbt.planners.rrt import DOMAIN_GROWTH, _Domain

    dom = _Domain(3.0)
    assert dom.admits(7, 1e9)                       # no failure yet: everywhere
    dom.record(7, False)
    assert dom.admits(7, 9.0) and not dom.admits(7, 9.0 + 1e-9) and dom.outside == 1
    dom.record(7, True)
    assert dom.radius[7] == pytest.approx(3.0 * (1 + DOMAIN_GROWTH))
    dom.record(8, True)
    assert 8 not in dom.radius                      # successes alone bound nothing
    p = problems[("env6", "single_integrator")]
    plain = sg.plan(p, "rrt", seed=3, stop=RRT_BUDGET)
    assert sg.plan(p, sg.RRT(dynamic_domain=None), seed=3, stop=RRT_BUDGET).stats[
        "iterations"] == plain.stats["iterations"]
    algo = sg.RRT(dynamic_domain=0.5)
    r = sg.plan(p, algo, seed=3, stop=RRT_BUDGET)
    assert r.solved and r.stats["outside_domain"] > 0 and r.stats["bounded_nodes"] > 0
    model = sg.models.model(p, "ct")
    b = p.start
    assert model.follow(b.mean, b.Sigma, b.Lambda, r.plan.controls).failure is None
    reach = model.steering(algo.max_steps).reach
    radii = np.array(list(algo.domain_.values()))
    assert len(radii) == r.stats["bounded_nodes"] and np.all(radii >= 0.5 * reach - 1e-12)


def test_parameters_in_the_scikit_learn_manner(problems):
    p = problems[("env1", "single_integrator")]
    sst = sg.SST(selection_radius=2.0)
    assert sst.get_params()["selection_radius"] == 2.0
    assert sst.set_params(pruning_radius=0.5, goal_bias=0.1) is sst
    assert sst.get_params()["pruning_radius"] == 0.5
    with pytest.raises(TypeError, match="unexpected keyword argument 'radius'"):
        sg.SST(radius=1.0)
    with pytest.raises(TypeError, match="unknown parameters"):
        sst.set_params(radius=1.0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'colour'"):
        sg.plan(p, "rrt", colour="red")
    with pytest.raises(ValueError, match="goal_bias must lie in"):
        sg.plan(p, "rrt", goal_bias=1.5, max_iterations=5)
    with pytest.raises(ValueError, match="max_steps must be an integer"):
        sg.plan(p, "rrt", max_steps=0, max_iterations=5)
    with pytest.raises(ValueError, match="n_candidates must be >= 1 when steer is False"):
        sg.plan(p, "rrt", n_candidates=0, steer=False, max_iterations=5)
    with pytest.raises(ValueError, match="cost must be one of"):
        sg.plan(p, "rrt", cost="risk", max_iterations=5)
    with pytest.raises(ValueError, match="selection_radius must be a positive number"):
        sg.plan(p, "sst", selection_radius=-1.0, max_iterations=5)
    for bad in (0.0, -1.0, float("nan"), True, "wide"):
        with pytest.raises(ValueError, match=r"dynamic_domain must be None or a number > 0"):
            sg.plan(p, "rrt", dynamic_domain=bad, max_iterations=5)
    with pytest.raises(ValueError, match="planner must be one of"):
        sg.plan(p, "prm")
    with pytest.raises(ValueError, match=r"mode must be one of \('ct', 'dt'\)"):
        sg.plan(p, "rrt", "hybrid")
    with pytest.raises(TypeError, match="steer must be True or False"):
        sg.plan(p, "rrt", steer="no", max_iterations=5)
    with pytest.raises(ValueError, match="needs a budget"):
        sg.plan(p, "sst", time_limit=None)
    with pytest.raises(TypeError, match="callback must be callable"):
        sg.plan(p, "rrt", callback=3, max_iterations=5)
    with pytest.raises(TypeError, match="params must be empty"):
        sg.plan(p, sg.RRT(), goal_bias=0.2)


def test_a_start_that_meets_the_goal_test_is_a_plan_of_no_intervals():
    p = sg.Problem(sg.single_integrator(), sg.GaussianBelief([45.0, 45.0], 0.1 * np.eye(2)),
                   [sg.Box([17, 17], [33, 33])], sg.Box([42, 42], [48, 48]),
                   sg.Box([0, 0], [50, 50]), sg.Box([-10, -10], [10, 10]), 0.1)
    for mode in ("ct", "dt"):
        r = sg.plan(p, "rrt", mode, seed=0, stop=RRT_BUDGET)
        assert r.solved and r.cost == 0.0 and r.plan.n_intervals == 0
        assert r.stats["time_to_first_solution"] == 0.0
        assert len(r.plan.belief) == 1 and r.stats["iterations"] == 0


def test_figure3_variant_is_solved_despite_the_feedback_spread():
    """U = [-1, 1]²: the feedback's spread just after the first update leaves |ǔ| <~ 0.36;
    the steering control is clipped into the box that spread allows, so the tree grows."""
    p = sg.benchmarks.problem("env1", control_limit=1.0)
    sst = sg.plan(p, "sst", "ct", seed=0, stop=FirstSolution() | IterationLimit(20000))
    # SST's default pruning radius shrinks to half an edge's reach, so the tree grows
    assert sst.solved and sst.stats["pruning_radius"] < 0.7
    for mode in ("ct", "dt"):
        r = sg.plan(p, "rrt", mode, seed=0, stop=RRT_BUDGET)
        assert r.solved, mode
        # CT: c(δ)σ_u peaks at 0.64 after the first update; the DT gain spreads less
        assert np.all(np.abs(r.plan.controls) <= (0.37 if mode == "ct" else 0.47))


# --------------------------------------------------------------------------- statuses
def small_problem(**changes):
    args = dict(system=sg.single_integrator(), start=sg.GaussianBelief([5.0, 5.0], 0.1 * np.eye(2)),
                obstacles=[sg.Box([17, 17], [33, 33])], goal=sg.Box([42, 42], [48, 48]),
                bounds=sg.Box([0, 0], [50, 50]), control_bounds=sg.Box([-10, -10], [10, 10]),
                p_safe=0.1)
    args.update(changes)
    return sg.Problem(**args)


def test_a_goal_too_small_for_the_models_spread_is_an_invalid_goal():
    p = small_problem(goal=sg.Box([44, 44], [44.5, 44.5]))
    for mode in ("ct", "dt"):
        r = sg.plan(p, "rrt", mode, seed=0, max_iterations=10)
        assert r.status is sg.PlanStatus.INVALID_GOAL and r.plan is None and not r.solved
        assert "large enough" in r.message and r.stats == {}


def test_control_bounds_the_feedback_cannot_keep_make_an_invalid_start():
    # The double integrator's feedback alone spreads its control beyond U = [-1, 1]^2.
    di = sg.double_integrator()
    p = sg.Problem(di, sg.GaussianBelief([5.0, 5.0, 0, 0], 0.1 * np.eye(4)), [],
                   sg.Box([42, 42], [48, 48]), sg.Box([0, 0], [50, 50]), sg.Box([-1, -1], [1, 1]),
                   0.1, velocity_bounds=sg.Box([-10, -10], [10, 10]))
    for mode in ("ct", "dt"):
        r = sg.plan(p, "sst", mode, seed=0, max_iterations=10)
        assert r.status is sg.PlanStatus.INVALID_START and r.plan is None
        assert "control_bounds must leave room" in r.message


def test_a_start_boxed_in_by_its_own_spread_times_out():
    """Walls 0.85 from the start on every side: the start's h is positive (c σ0 = 0.76), but
    before the first measurement Σ grows to 0.15 and c σ = 0.93 > 0.85 for any control."""
    x0, gap = 25.0, 0.85
    walls = [sg.Box([x0 - gap - 2, x0 - 3], [x0 - gap, x0 + 3]),
             sg.Box([x0 + gap, x0 - 3], [x0 + gap + 2, x0 + 3]),
             sg.Box([x0 - 3, x0 - gap - 2], [x0 + 3, x0 - gap]),
             sg.Box([x0 - 3, x0 + gap], [x0 + 3, x0 + gap + 2])]
    p = small_problem(start=sg.GaussianBelief([x0, x0], 0.1 * np.eye(2)), obstacles=walls)
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=200)
    assert r.status is sg.PlanStatus.TIMEOUT and r.plan is None and r.cost == np.inf
    assert r.stats["nodes"] == 1 and sum(r.stats["rejected"].values()) > 0


def test_tight_risk_plans_from_a_start_that_only_tight_risk_admits():
    """x = 0.5 from the wall: uniform risk (c = 2.4) rejects the start, the tight allocation
    (total need 0.057 <= 0.1) accepts it, and the planner plans from it (it used to return
    INVALID_START: its own start check used the uniform quantiles)."""
    start = sg.GaussianBelief([0.5, 5.0], 0.1 * np.eye(2))
    with pytest.raises(sg.errors.InfeasibleStartError):
        small_problem(start=start)
    p = small_problem(start=start, settings=sg.CheckSettings(risk="tight"))
    for planner in ("rrt", "sst"):
        r = sg.plan(p, planner, "ct", seed=1, stop=RRT_BUDGET)
        assert r.status is sg.PlanStatus.SOLVED, r.message
        assert_keeps_its_chance_constraint(p, r.plan)


def test_a_polytope_control_set_and_polytope_obstacles_end_to_end():
    octagon = np.array([[np.cos(a), np.sin(a)] for a in np.arange(8) * np.pi / 4])
    U = sg.Polytope(octagon, np.full(8, 9.0))                # |u| <= 9 along 8 directions
    hexagon = sg.Polytope(octagon[::-1][:6] * 0 + np.array(
        [[np.cos(a), np.sin(a)] for a in np.arange(6) * np.pi / 3]),
        np.array([[np.cos(a), np.sin(a)] for a in np.arange(6) * np.pi / 3]) @ [25.0, 25.0]
        + 7.0)
    p = small_problem(obstacles=[hexagon, sg.Box([30, 8], [38, 20])], control_bounds=U)
    r = sg.plan(p, "rrt", "ct", seed=2, stop=RRT_BUDGET)
    assert r.solved
    assert np.all(r.plan.controls @ U.unit_faces[0].T <= U.unit_faces[1] + 1e-12)
    # the planner's own check against an independent one: the separating faces, Boole
    dyn = sg.BeliefDynamics(p.system, p.gain)
    zeros = np.zeros(p.n_constraints)
    for k, u in enumerate(r.plan.controls):
        b = r.plan.belief[k * p.substeps]
        out = interval_reference(dyn, p.constraints, zeros, b.mean, b.Sigma, b.Lambda, u,
                                 substeps=4 * p.substeps, risk="tight", check="dense")
        assert quantile_risk(out.capacity).sum(axis=1).max() <= p.p_safe
    rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=1000, seed=0)
    tol = 3 * np.sqrt(p.p_safe * (1 - p.p_safe) / 1000)
    assert rep.max_violation_probability <= p.p_safe + tol


def test_keep_prefix_false_keeps_only_whole_edges():
    """RRT adds one node per iteration unless the edge is rejected; a rejected edge counts
    once in ``rejected``. Without prefixes a rejected edge adds nothing, with them the valid
    intervals before the violation still make a node."""
    p = sg.benchmarks.problem("env4")
    added = {}
    for keep in (True, False):
        r = sg.RRT(keep_prefix=keep).solve(p, "ct", seed=4, max_iterations=800,
                                           stop=IterationLimit(800))
        rejected = sum(r.stats["rejected"].values())
        added[keep] = r.stats["nodes_added"] - 1
        if keep:
            assert added[keep] > r.stats["iterations"] - rejected
        else:
            assert added[keep] == r.stats["iterations"] - rejected


def test_a_sampled_belief_with_covariance_changes_the_metric_not_the_guarantee():
    p = sg.benchmarks.problem("env4", system="double_integrator")
    planner = sg.RRT(sample_cov=0.5)
    r = planner.solve(p, "ct", seed=3, stop=RRT_BUDGET)
    assert r.solved
    assert_keeps_its_chance_constraint(p, r.plan)
    # the tree's metric is the exact W2 to N(s, 0.5 I) on the sampled coordinates
    t, idx = planner.tree_, p.sample_indices
    s_ = np.array([20.0, 30.0, 1.0, -1.0])
    alive = np.flatnonzero(t.alive[: t.size] & t.active[: t.size])
    w2 = [sg.wasserstein2(t.mean[i][idx], (t.Sigma[i] + t.Lambda[i])[np.ix_(idx, idx)], s_,
                          0.5 * np.eye(4)) for i in alive]
    np.testing.assert_allclose(np.sqrt(t.distances2(s_)[alive]), w2, rtol=1e-9)
    with pytest.raises(ValueError, match="sample_cov"):
        sg.plan(p, "rrt", sample_cov=-1.0, max_iterations=5)


def test_solve_is_re_entrant():
    """A solve started inside another solve's callback leaves the outer search intact."""
    p, q = sg.benchmarks.problem("env4"), sg.benchmarks.problem("env1")
    planner = sg.SST()
    alone = planner.solve(p, "ct", seed=7, max_iterations=600)
    inner = []

    def cb(iteration, nodes, best_cost, elapsed):
        if iteration == 200:
            inner.append(planner.solve(q, "dt", seed=1, max_iterations=300))

    outer = planner.solve(p, "ct", seed=7, max_iterations=600, callback=cb, callback_every=100)
    np.testing.assert_array_equal(outer.plan.controls, alone.plan.controls)
    assert outer.stats["nodes"] == alone.stats["nodes"] and inner[0].mode == "dt"


def test_the_compiled_nearest_with_a_turn_is_numpy_s(rng):
    # the heading metric's nearest node (W2 plus the turn toward the sample, the robots'
    # RRT and RRBT query) compiled: numpy's argmin of BeliefMetric.adjust, the first of exact
    # ties, with free slots (inf) and headings past +-pi
    from symgbt.kernels.small import compiled_nearest_turn
    from symgbt.models._order import BeliefMetric

    fast = compiled_nearest_turn()
    assert fast is not None
    metric = BeliefMetric([0, 1], np.zeros((2, 2)), heading=(2, 13.2))
    picks = set()
    for t in range(1000):
        r = int(rng.integers(1, 200))
        means = np.column_stack([rng.uniform(0, 50, (r + 3, 2)), rng.uniform(-7, 7, r + 3)])
        if t % 3 == 0:                                   # ties: a grid of keys and headings
            means = np.round(means)
        keys = np.ascontiguousarray(means[:, :2])
        s = np.round(rng.uniform(0, 50, 2)) if t % 2 else rng.uniform(0, 50, 2)
        d2 = ((keys[:r] - s) ** 2).sum(axis=1) + (t % 5 != 0) * rng.uniform(0, 0.2, r)
        d2[rng.uniform(size=r) < 0.2] = np.inf
        want = int(np.argmin(metric.adjust(d2, keys[:r], means[:r], s)))
        assert fast(d2, keys, means, 2, s, 13.2) == want == metric.nearest(d2, keys, means, s)
        picks.add(want > 0)
    assert picks == {True, False}


def test_the_compiled_scans_of_a_tree_are_numpy_s_nearest_and_selection(rng):
    # BeliefTree.nearest and SST's best_within without a mask in one compiled pass over the
    # slots: numpy's argmin of the tree's own distances (and of the heading metric's turned
    # ones), the first of exact ties (repeated means and samples on a grid, rounded costs),
    # with deactivated and freed slots, 2-D and 4-D keys
    from symgbt.kernels.small import compiled_nearest_scan
    from symgbt.models._order import BeliefMetric

    assert compiled_nearest_scan() is not None
    for heading, ns in ((None, 2), (None, 4), ((2, 13.2), 2)):
        n = max(ns, 3)
        metric = BeliefMetric(list(range(ns)), np.zeros((ns, ns)), heading=heading)
        tree = BeliefTree(n, 2, 3, list(range(ns)), np.zeros((ns, ns)), metric=metric)
        picks, ties, within = set(), 0, 0
        for t in range(600):
            mean, var = rng.uniform(0, 20, n), rng.uniform(0, 0.3)
            if t % 3 == 0:                      # on a grid with one covariance: ties
                mean, var = np.round(mean / 4), 0.1
            if heading:
                mean[2] = rng.uniform(-7, 7) if t % 3 else 0.5
            tree.add(-1 if t == 0 else 0, mean, var * np.eye(n), np.zeros((n, n)), 1.0,
                     np.zeros((1, 2)))
            if t % 4 == 3:
                i = int(rng.integers(1, tree.size))
                if tree.alive[i] and tree.children[i] == 0:
                    tree.remove(i) if t % 8 == 3 else tree.deactivate(i)
            s = rng.uniform(0, 20, ns)
            s = np.round(s / 4) + 0.5 if t % 2 else s
            d2 = tree.distances2(s)
            ties += int(np.sum(d2 == d2.min()) > 1)
            want = int(np.argmin(d2))
            assert tree.nearest(s) == want == tree.nearest(s, np.ones(tree.size, bool))
            picks.add(want)
            # SST's selection: the least cost within a radius (costs with ties), else the
            # nearest by W2 alone
            tree.cost[: tree.size] = np.round(rng.uniform(0, 5, tree.size))
            w2 = tree.distances2(s, turn=False)
            for r2 in (0.0, 0.5, 4.0, 50.0):
                near = w2 <= r2
                pick = int(np.argmin(np.where(near, tree.cost[: tree.size], np.inf))
                           if near.any() else np.argmin(w2))
                assert tree.best_within(s, r2) == pick == tree.best_within(
                    s, r2, np.ones(tree.size, bool))
                within += bool(near.any())
        assert len(picks) > 50 and ties > 20 and 600 < within < 1800


def test_the_compiled_nearest_witness_is_numpy_s(rng, monkeypatch):
    # SST's witness query compiled for 2-D keys: the witness numpy's W2 (the Bures closed
    # form) picks, or none, for sets with exact and near ties
    import symgbt.planners.sst as sst
    from symgbt.kernels.small import compiled_nearest_witness
    assert compiled_nearest_witness() is not None
    cases, found = [], 0
    for t in range(300):
        w = sst._Witnesses(2, float(rng.choice([0.5, 2.0, 5.0])), capacity=4)
        for _ in range(int(rng.integers(1, 30))):
            A = rng.normal(size=(2, 2))
            w.add(rng.uniform(0, 10, 2), A @ A.T * rng.choice([0.01, 1.0]), 0)
        A = rng.normal(size=(2, 2))
        key, cov = rng.uniform(0, 10, 2), 0.1 * A @ A.T
        if t % 4 == 0:                       # on (or a rounding beside) a witness
            j = int(rng.integers(w.count))
            key, cov = w.key[j] + rng.choice([0.0, 1e-12, 1e-3]), w.cov[j].copy()
        cases.append((w, key, cov, w.nearest(key, cov)))
    monkeypatch.setattr(sst, "compiled_nearest_witness", lambda: None)
    for w, key, cov, fast in cases:
        assert fast == w.nearest(key, cov)
        found += fast >= 0
    assert 0 < found < len(cases)
