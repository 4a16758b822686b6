"""Sensing regions: the schedule decided by the nominal, beliefs that depend on the path."""

from pathlib import Path

import numpy as np
import pytest
from _exact import one_step
from _risk import assert_keeps_its_chance_constraint
from scipy.linalg import expm

import symgbt as sg
from symgbt.errors import CovarianceError, DimensionError, ProblemFileError
from symgbt.planners.termination import FirstSolution, TimeLimit

DIRECT_GAP = ((25.0, 35.0), (18.0, 22.0))


@pytest.fixture(scope="module")
def detour():
    return sg.benchmarks.detour()


@pytest.fixture(scope="module")
def detour_plan(detour):
    res = sg.plan(detour, "rrt", "ct", seed=0, time_limit=30)
    assert res.solved
    return res.plan


def _lit(sensing, p):
    """The R of the first region containing ``p`` (written apart from the library)."""
    for r in sensing.regions:
        lo, hi = r.region.bounding_box()
        if np.all(p >= lo) and np.all(p <= hi):
            return r.R
    return sensing.outside


def _repropagate(problem, plan, substeps):
    """The CT belief of a plan on its grid: exact flows, the schedule from the nominal."""
    s, K = problem.system, plan.gain
    h = s.dt / substeps
    Phi, Psi, W = one_step(s, h)
    Pcl = expm((s.A - s.B @ K) * h)
    b = problem.start
    x, S, L = b.mean.copy(), b.Sigma.copy(), b.Lambda.copy()
    X, Ss, Ls = [x], [S], [L]
    for u in plan.controls:
        for j in range(substeps):
            x, S, L = Phi @ x + Psi @ u, Phi @ S @ Phi.T + W, Pcl @ L @ Pcl.T
            if j == substeps - 1:
                R = _lit(problem.sensing, x[list(s.position)])
                if R is not None:
                    C = s.C
                    G = S @ C.T @ np.linalg.inv(C @ S @ C.T + R)
                    L = L + G @ (C @ S @ C.T + R) @ G.T
                    S = (np.eye(len(x)) - G @ C) @ S
            X.append(x)
            Ss.append(S)
            Ls.append(L)
    return np.array(X), np.array(Ss), np.array(Ls)


def _crosses(plan, box):
    (x0, x1), (y0, y1) = box
    P = sg.models.model_class(plan.mode).dense_means(plan)
    return bool(np.any((P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)))


# --------------------------------------------------------------------------- the belief
def test_plan_through_a_region_boundary_matches_an_independent_propagation(detour,
                                                                           detour_plan):
    plan = detour_plan
    assert (~plan.measured).any() and plan.measured.any()      # it crosses a boundary
    X, S, L = _repropagate(detour, plan, detour.substeps)
    b = plan.belief
    np.testing.assert_allclose(b.means, X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.Sigma, S, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.Lambda, L, rtol=0, atol=1e-9)


def test_no_measurement_means_no_jump(detour, detour_plan):
    plan, m = detour_plan, detour.substeps
    dark = np.flatnonzero(~plan.measured)
    lit = np.flatnonzero(plan.measured)
    flow = sg.BeliefDynamics(detour.system, plan.gain)
    for k in dark[:3]:
        before = flow.flow(plan.belief[k * m], plan.controls[k], detour.system.dt)
        after = plan.belief[(k + 1) * m]
        np.testing.assert_allclose(after.Sigma, before.Sigma, atol=1e-12)
        np.testing.assert_allclose(after.Lambda, before.Lambda, atol=1e-12)
    k = lit[0]
    before = flow.flow(plan.belief[k * m], plan.controls[k], detour.system.dt)
    after = plan.belief[(k + 1) * m]
    assert np.trace(after.Sigma) < np.trace(before.Sigma)          # a jump
    np.testing.assert_allclose(after.Sigma + after.Lambda, before.Sigma + before.Lambda,
                               atol=1e-9)                           # Γ continuous


def test_exact_risk_on_a_finer_grid_stays_below_p_safe(detour, detour_plan):
    assert_keeps_its_chance_constraint(detour, detour_plan)


def test_monte_carlo_keeps_the_chance_constraint(detour, detour_plan):
    rep = sg.montecarlo.evaluate(detour, detour_plan, n_rollouts=1000, seed=3)
    assert rep.max_violation_probability <= detour.p_safe
    # the filter's own covariances (by the plan's schedule) agree with the belief's Σ
    n = 1000
    tol = 4 * np.sqrt(2.0 / (n - 1)) * np.abs(detour_plan.belief.Sigma).max()
    assert np.abs(rep.Sigma_hat - detour_plan.belief.Sigma).max() < tol
    true = sg.montecarlo.evaluate(detour, detour_plan, n_rollouts=1000, seed=3,
                                  schedule="true")
    assert true.schedule == "true" and rep.schedule == "plan"
    assert true.max_violation_upper <= detour.p_safe


def test_kernel_and_reference_agree_with_and_without_a_measurement(detour, detour_plan):
    for mode in ("ct", "dt"):
        model = sg.models.model(detour, mode)
        plan = detour_plan
        m = detour.substeps
        for k in (0, int(np.flatnonzero(~plan.measured)[0])):
            b = plan.belief[k * m]
            u = plan.controls[k]
            r = model.check(b.mean, b.Sigma, b.Lambda, u, keep_end=True)
            ref = model.reference(b.mean, b.Sigma, b.Lambda, u)
            for got, want in zip(r.end, (ref.mean, ref.Sigma, ref.Lambda)):
                np.testing.assert_allclose(got, want, atol=1e-10)
            np.testing.assert_allclose(model._h, ref.h, atol=1e-9)


def test_the_dt_model_follows_the_schedule(detour, detour_plan):
    plan = sg.Plan.from_controls(detour, detour_plan.controls, mode="dt")
    np.testing.assert_array_equal(plan.measured, detour_plan.measured)
    dyn = sg.DiscreteBeliefDynamics(detour.system, plan.gain)
    b = detour.start
    for k, u in enumerate(plan.controls):
        R = plan.schedule[k]
        _, b = dyn.step(b, u, R)
        np.testing.assert_allclose(plan.belief.Sigma[k + 1], b.Sigma, atol=1e-12)


# --------------------------------------------------------------------------- the detour
def test_the_direct_route_is_rejected_only_in_the_dark():
    direct = np.tile([8.0, 0.0], (32, 1))                 # (5, 20) straight through the gap
    for sensing, rejected in ((False, False), (True, True)):
        p = sg.benchmarks.detour(sensing=sensing)
        model = sg.models.model(p, "ct")
        x, S, L = p.start.mean, p.start.Sigma, p.start.Lambda
        r = None
        for u in direct:
            r = model.check(x, S, L, u)
            if not r.valid:
                break
            x, S, L = r.end
        assert (not r.valid) == rejected
        if rejected:
            assert r.kind == "obstacle" == model.kinds[r.index]
        else:
            assert p.goal_test(x, S, L)


@pytest.mark.parametrize("planner", ["rrt", "sst"])
def test_ct_planners_take_the_lit_detour_in_every_seed(detour, planner):
    for seed in range(20):
        res = sg.plan(detour, planner, "ct", seed=seed,
                      stop=FirstSolution() | TimeLimit(30.0))
        assert res.solved, (planner, seed)
        assert not _crosses(res.plan, DIRECT_GAP), (planner, seed)


# --------------------------------------------------------------------------- the data
def test_plan_and_problem_round_trips_keep_the_schedule(detour, detour_plan, tmp_path):
    back = sg.Plan.from_dict(detour_plan.to_dict())
    np.testing.assert_array_equal(back.measured, detour_plan.measured)
    np.testing.assert_array_equal(back.measurement_noise, detour_plan.measurement_noise)
    p2 = sg.io.problem_from_dict(sg.io.problem_to_dict(detour))
    assert sg.io.problem_to_dict(p2) == sg.io.problem_to_dict(detour)
    again = sg.Plan.from_controls(p2, detour_plan.controls)
    np.testing.assert_array_equal(again.belief.Sigma, detour_plan.belief.Sigma)


def test_toml_sensing(tmp_path):
    text = """
p_safe = 0.1
[system]
kind = "single_integrator"
dt = 0.2
[start]
mean = [5.0, 20.0]
Sigma = 0.05
[goal]
lo = [52.0, 17.0]
hi = [58.0, 23.0]
[bounds]
lo = [0.0, 0.0]
hi = [60.0, 40.0]
[control_bounds]
lo = [-10.0, -10.0]
hi = [10.0, 10.0]
[sensing]
outside = 4.0
[[sensing.regions]]
lo = [0.0, 28.0]
hi = [60.0, 40.0]
R = 0.01
[[sensing.regions]]
H = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
g = [20.0, 0.0, 40.0, 0.0]
R = [[0.02, 0.0], [0.0, 0.03]]
"""
    f = tmp_path / "p.toml"
    f.write_text(text)
    p, _ = sg.io.load_toml(f)
    s = p.sensing
    assert len(s.regions) == 2
    np.testing.assert_array_equal(s.outside, 4.0 * np.eye(2))
    np.testing.assert_array_equal(s.regions[1].R, np.diag([0.02, 0.03]))
    assert s.sensor(np.array([30.0, 30.0])) == 0 and s.sensor(np.array([10.0, 5.0])) == 1
    assert s.sensor(np.array([30.0, 5.0])) == -1
    bad = text.replace("R = [[0.02, 0.0], [0.0, 0.03]]", "R = [[0.02, 0.0], [0.0, -0.03]]")
    f.write_text(bad)
    with pytest.raises(ProblemFileError, match=r"sensing\.regions\[1\]"):
        sg.io.load_toml(f)
    f.write_text(text.replace("R = 0.01", "R = [1.0, 2.0, 3.0]"))
    with pytest.raises(ProblemFileError, match=r"sensing\.regions\[0\]"):
        sg.io.load_toml(f)


def test_bad_sensing_names_the_region():
    good = sg.SensingRegion(sg.Box([0, 0], [1, 1]), 0.1 * np.eye(2))
    with pytest.raises(CovarianceError, match=r"regions\[1\]\.R must be symmetric positive "
                                              r"definite") as exc:
        sg.Sensing([good, sg.SensingRegion(sg.Box([0, 0], [1, 1]), np.diag([1.0, 0.0]))])
    assert exc.value.parameter == "regions[1].R"
    with pytest.raises(DimensionError, match=r"regions\[0\]\.R"):
        sg.Sensing([sg.SensingRegion(sg.Box([0, 0], [1, 1]), np.ones((2, 3)))])
    p = sg.benchmarks.detour()
    with pytest.raises(DimensionError, match=r"regions\[1\] must be a 2-D region"):
        sg.Sensing([good, sg.SensingRegion(sg.Box([0, 0, 0], [1, 1, 1]), 0.1 * np.eye(2))])
    with pytest.raises(DimensionError, match=r"sensing\.regions\[0\] must be a 2-D region"):
        p.replace(sensing=sg.Sensing([sg.SensingRegion(sg.Box([0, 0, 0], [1, 1, 1]),
                                                       0.1 * np.eye(2))]))
    with pytest.raises(DimensionError, match=r"sensing\.regions\[0\]\.R must have shape "
                                             r"\(2, 2\)"):
        p.replace(sensing=sg.Sensing([sg.SensingRegion(sg.Box([0, 0], [1, 1]), np.eye(3))]))
    with pytest.raises(DimensionError, match=r"sensing\.outside"):
        p.replace(sensing=sg.Sensing([good], outside=np.eye(3)))
    with pytest.raises(sg.errors.ArgumentTypeError, match="sensing must be a Sensing"):
        p.replace(sensing=[good])
    with pytest.raises(sg.errors.ArgumentTypeError, match=r"regions\[0\] must be a "
                                                          r"SensingRegion"):
        sg.Sensing([sg.Box([0, 0], [1, 1])])
    with pytest.raises(sg.errors.PolytopeError):       # an empty region cannot be made
        sg.SensingRegion(sg.Box([1, 1], [0, 0]), np.eye(2))


def _accepted_by_its_own_check(p, plan):
    """Every interval passes the model's check (the schedule from the plan's own nominal)
    and the last belief meets the goal test (a loop written here, not the library's)."""
    m = sg.models.model(p, plan.mode, settings=plan.settings)
    x, S, L = p.start.mean, p.start.Sigma, p.start.Lambda
    _, index = plan.gain_choices()
    for u, g in zip(plan.controls, index):
        r = m.check(x, S, L, u, int(g) if m.n_gains > 1 else 0)
        if not r.valid:
            return False
        x, S, L = r.end
    return bool(p.goal_test(x, S, L))


def test_a_sensing_plan_is_refined_with_its_schedule_held_in_each_program(detour,
                                                                          detour_plan):
    """Each convex program holds the iterate's measurement schedule (the covariances are
    then fixed); the model's own check, which decides the schedule from the refined nominal,
    accepts the result, and the exact risk on a 4x finer grid stays below P_safe."""
    ref = sg.refine(detour, detour_plan)
    assert ref.cost < ref.history[0] and ref.cost == pytest.approx(ref.plan.length())
    assert ref.plan.schedule is not None
    assert _accepted_by_its_own_check(detour, ref.plan)
    assert_keeps_its_chance_constraint(detour, ref.plan)


def test_planners_refine_sensing_plans_in_the_loop(detour):
    r = sg.plan(detour, sg.RRT(refine=True), "ct", seed=0, time_limit=30)
    assert r.solved and r.cost <= r.stats["unrefined_cost"]
    assert _accepted_by_its_own_check(detour, r.plan)
    assert_keeps_its_chance_constraint(detour, r.plan)


def test_monte_carlo_options_refuse_clearly(detour, detour_plan):
    with pytest.raises(sg.errors.ArgumentError, match="schedule must be 'plan' or 'true'"):
        sg.montecarlo.evaluate(detour, detour_plan, n_rollouts=10, schedule="both")
    lit = sg.benchmarks.detour(sensing=False)
    plan = sg.Plan.from_controls(lit, detour_plan.controls)
    with pytest.raises(sg.errors.ArgumentError, match="without sensing regions"):
        sg.montecarlo.evaluate(lit, plan, n_rollouts=10, schedule="true")


def test_the_certificate_follows_the_schedule(detour, detour_plan):
    cert = sg.certify(detour, detour_plan)
    assert cert.valid


# --------------------------------------------------------------------------- the search
def test_dominance_rule():
    from symgbt.planners.sst import dominates

    G = np.array([[2.0, 0.3], [0.3, 1.0]])
    small = G - 0.2 * np.eye(2)
    assert dominates(1.0, G, 1.0, G) and dominates(1.0, G, 2.0, G)  # equal: by cost
    assert not dominates(2.0, G, 1.0, G)
    assert dominates(1.0, small, 2.0, G)              # cheaper and tighter
    assert not dominates(2.0, small, 1.0, G)          # tighter but costlier: keep both
    assert not dominates(1.0, G, 2.0, small)          # cheaper but looser: keep both
    skew = G + np.array([[0.3, 0.0], [0.0, -0.3]])    # neither order
    assert not dominates(1.0, skew, 2.0, G) and not dominates(1.0, G, 2.0, skew)
    near = G * (1 + 1e-12)                            # rounding counts as equal
    assert dominates(1.0, near, 2.0, G) and dominates(1.0, G, 2.0, near)
    assert not dominates(1.0, G + 0.01 * np.eye(2), 2.0, G, tol=1e-9)


def test_sst_keeps_the_better_belief_beside_the_cheaper_one(detour):
    from symgbt.planners.sst import dominates

    planner = sg.SST()
    res = planner.solve(detour, "ct", seed=1, max_iterations=3000)
    assert res.solved and res.stats["kept_beside"] > 0
    t, wit = planner.tree_, planner.witnesses_
    G = (t.Sigma + t.Lambda)[:, detour.sample_indices][:, :, detour.sample_indices]
    several = 0
    for reps in wit.reps[: wit.count]:
        reps = [r for r in reps if t.alive[r]]
        several += len(reps) > 1
        for a in reps:                  # a Pareto set: none dominates another
            for b in reps:
                if a != b:
                    assert not dominates(t.cost[a], G[a], t.cost[b], G[b],
                                         tol=planner.dominance_tol)
        if len(reps) > 1:               # so a costlier one is tighter somewhere
            c = t.cost[reps]
            assert np.ptp(c) > 0
    assert several > 0


def test_the_w2_distance_is_never_nan_for_equal_and_near_equal_covariances(rng):
    from symgbt.belief import bures2

    for _ in range(200):
        A = rng.normal(size=(2, 2))
        G = A @ A.T + 1e-6 * np.eye(2)
        for other in (G, G * (1 + 1e-15), G + 1e-13 * np.eye(2), G.copy()):
            d2 = bures2(G, other)
            assert np.isfinite(d2) and d2 >= 0.0
            assert np.isfinite(sg.wasserstein2(np.zeros(2), G, np.zeros(2), other))
    G = np.diag([1e8, 1e-8])
    assert bures2(G, G) >= 0.0 and np.isfinite(np.sqrt(bures2(G, G)))


@pytest.mark.parametrize("scene", sg.benchmarks.scene_names())
def test_every_gbt_scene_is_solved_and_keeps_its_chance_constraint(scene):
    p = sg.benchmarks.problem(scene)
    res = sg.plan(p, sg.RRT(**sg.benchmarks.planner_settings(scene)), "ct", seed=0,
                  time_limit=60)
    assert res.solved
    assert len(res.plan.measured) == res.plan.n_intervals
    rep = sg.montecarlo.evaluate(p, res.plan, n_rollouts=300, seed=0)
    assert rep.max_violation_probability <= p.p_safe
    s = p.sensing
    assert s.sensor(np.array([95.0, 95.0])) in (-1, 0)
    assert np.all(s.sensor(np.array([[1.0, 1.0], [60.0, 10.0]])) >= -1)


def test_scene_settings_are_the_anchors_for_each_planner():
    # edges of 1..20 intervals for every planner, SST's radii of the anchor's configuration
    # for SST alone (another planner would reject them), nothing for the environments
    for scene in sg.benchmarks.scene_names():
        assert sg.benchmarks.planner_settings(scene) == {"max_steps": 20}
        assert sg.benchmarks.planner_settings(scene, "rrbt") == {"max_steps": 20}
        sst = sg.benchmarks.planner_settings(scene, "sst")
        assert sst == {"max_steps": 20, "selection_radius": 5.0, "pruning_radius": 1.0}
        assert sg.SST(**sst).get_params()["pruning_radius"] == 1.0
    assert sg.benchmarks.planner_settings("env4", "sst") == {}
    with pytest.raises(ValueError, match="env9"):
        sg.benchmarks.planner_settings("env9", "sst")


def test_anchor_gain_conversion():
    dt, g = 0.1, 0.7
    Kd = sg.benchmarks.anchor_gain("dt", dt, g)
    Kc = sg.benchmarks.anchor_gain("ct", dt, g)
    np.testing.assert_allclose(np.eye(2) - dt * Kd, (1 - g) * np.eye(2))  # held over Δt
    np.testing.assert_allclose(expm(-Kc * dt), (1 - g) * np.eye(2))      # continuous


def test_the_detour_problem_file_is_the_built_in_scene():
    p, _ = sg.io.load_toml(Path(__file__).resolve().parent.parent / "examples" / "problems"
                           / "detour.toml")
    assert sg.io.problem_to_dict(p) == sg.io.problem_to_dict(sg.benchmarks.detour())
