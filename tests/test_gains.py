"""Gains chosen per edge: one kernel, the belief and the closed loop of each interval's gain."""

from pathlib import Path

import numpy as np
import pytest
from _exact import one_step
from scipy.linalg import expm

import symgbt as sg
from symgbt.dynamics import kalman_update
from symgbt.planners.termination import FirstSolution, TimeLimit


@pytest.fixture(scope="module")
def problem():
    return sg.benchmarks.two_gains()


@pytest.fixture(scope="module")
def result(problem):
    res = sg.plan(problem, sg.RRT(max_steps=10), "ct", seed=0, time_limit=30)
    assert res.solved
    return res


def test_the_plan_switches_gains_where_that_helps(problem, result):
    plan = result.plan
    G, index = plan.gain_choices()
    assert len(G) == 2 and np.unique(index).size == 2
    model = sg.models.model(problem, "ct")
    firm = int(np.argmax(np.abs(model.gains).max(axis=(1, 2))))
    # the first interval cannot use the firm gain (the control spread after the update)
    np.testing.assert_array_equal(plan.gains[0], model.gains[1 - firm])
    # the firm one has brought Λ down before the gap: its intervals come first there
    x = sg.models.model_class("ct").dense_means(plan)
    m = problem.substeps
    in_gap = np.flatnonzero((x[:-1:m, 0] > 18) & (x[:-1:m, 0] < 22))
    firm_used = np.flatnonzero(np.all(plan.gains == model.gains[firm], axis=(1, 2)))
    assert in_gap.size and firm_used.size and firm_used[0] < in_gap[0]
    assert np.mean(np.isin(in_gap, firm_used)) > 0.5


@pytest.mark.parametrize("gains", [(4.0,), (0.04,)])
def test_neither_gain_alone_finds_a_plan(gains):
    p = sg.benchmarks.two_gains(gains)
    res = sg.plan(p, sg.RRT(max_steps=10), "ct", seed=0, max_iterations=3000)
    assert not res.solved


def test_the_belief_follows_each_intervals_gain(problem, result):
    plan = result.plan
    s, m = problem.system, problem.substeps
    h = s.dt / m
    Phi, Psi, W = one_step(s, h)
    b = problem.start
    x, S, L = b.mean.copy(), b.Sigma.copy(), b.Lambda.copy()
    for k, (u, K) in enumerate(zip(plan.controls, plan.gains)):
        Pcl = expm((s.A - s.B @ K) * h)
        for j in range(m):
            x, S, L = Phi @ x + Psi @ u, Phi @ S @ Phi.T + W, Pcl @ L @ Pcl.T
            if j < m - 1:
                np.testing.assert_allclose(plan.belief.Lambda[k * m + j + 1], L, atol=1e-9)
        S, L = kalman_update(s.C, s.R, S, L)
        np.testing.assert_allclose(plan.belief.Sigma[(k + 1) * m], S, atol=1e-9)
        np.testing.assert_allclose(plan.belief.Lambda[(k + 1) * m], L, atol=1e-9)


def test_one_kernel_serves_every_gain(problem, result):
    model = sg.models.model(problem, "ct")
    model.prepare()
    name = model.kernel.name
    plan = result.plan
    _, index = plan.gain_choices()
    G = model.gains
    m = problem.substeps
    for k in range(0, plan.n_intervals, 3):
        b = plan.belief[k * m]
        g = int(np.flatnonzero(np.all(G == plan.gains[k], axis=(1, 2)))[0])
        for gain in (g, 1 - g):
            r = model.check(b.mean, b.Sigma, b.Lambda, plan.controls[k], gain, keep_end=True)
            ref = model.reference(b.mean, b.Sigma, b.Lambda, plan.controls[k], gain=gain)
            np.testing.assert_allclose(model._h, ref.h, atol=1e-9)
            np.testing.assert_allclose(model._cond, ref.condition, atol=1e-8)
            np.testing.assert_allclose(r.Lambda, ref.Lambda, atol=1e-10)
    assert model.kernel.name == name


def test_monte_carlo_with_the_per_interval_gains_keeps_p_safe(problem, result):
    rep = sg.montecarlo.evaluate(problem, result.plan, n_rollouts=1000, seed=2)
    assert rep.max_violation_probability <= problem.p_safe
    n = 1000
    L = result.plan.belief.Lambda
    tol = 4 * np.sqrt(2.0 / (n - 1)) * np.abs(L).max()
    assert np.abs(rep.Lambda_hat - L).max() < tol


def test_a_plan_with_a_gain_per_edge_is_refined_with_its_gains(problem, result):
    """Refinement holds each interval's gain: the covariances follow them, the model's own
    check (with each interval's gain, a loop written here) accepts the refined plan, and the
    Monte Carlo of its closed loop keeps P_safe."""
    ref = sg.refine(problem, result)
    assert ref.cost < result.cost
    np.testing.assert_array_equal(ref.plan.gains, result.plan.gains)
    model = sg.models.model(problem, "ct")
    G = model.gains
    b = problem.start
    x, S, L = b.mean, b.Sigma, b.Lambda
    for u, K in zip(ref.plan.controls, ref.plan.gains):
        g = int(np.flatnonzero(np.all(G == K, axis=(1, 2)))[0])
        r = model.check(x, S, L, u, g)
        assert r.valid
        x, S, L = r.end
    assert problem.goal_test(x, S, L)
    rep = sg.montecarlo.evaluate(problem, ref.plan, n_rollouts=1000, seed=3)
    assert rep.chance_constraint_satisfied
    s = sg.plan(problem, sg.RRT(max_steps=10, refine=True), "ct", seed=0, time_limit=30)
    assert s.solved and s.cost <= s.stats["unrefined_cost"] and s.plan.gains is not None


def test_saved_plans_keep_their_gains(problem, result, tmp_path):
    result.save(tmp_path / "p.json")
    back = sg.PlanResult.load(tmp_path / "p.json")
    np.testing.assert_array_equal(back.plan.gains, result.plan.gains)
    b = back.plan.belief.sample(0.55)
    a = result.plan.belief.sample(0.55)
    np.testing.assert_allclose(b.Lambda, a.Lambda, atol=1e-12)
    p2 = sg.io.problem_from_dict(sg.io.problem_to_dict(problem))
    assert p2.gains == problem.gains


def test_sst_and_dt_choose_gains_too(problem):
    res = sg.plan(problem, sg.SST(max_steps=10), "ct", seed=1,
                  stop=FirstSolution() | TimeLimit(30.0))
    assert res.solved and np.unique(res.plan.gain_choices()[1]).size == 2
    dt = sg.plan(problem, sg.RRT(max_steps=10), "dt", seed=1, time_limit=30)
    assert dt.solved
    rep = sg.montecarlo.evaluate(problem, dt.plan, n_rollouts=300, seed=0)
    assert rep.max_violation_probability <= problem.p_safe


def test_fixed_gain_streams_are_unchanged():
    p = sg.benchmarks.problem("env1")
    a = sg.plan(p, "rrt", "ct", seed=3, max_iterations=300)
    b = sg.plan(p.replace(gains=[1.0]), "rrt", "ct", seed=3, max_iterations=300)
    # ρ = 1 is the default LQR gain: one choice draws nothing more, so the same tree
    np.testing.assert_allclose(a.plan.controls, b.plan.controls)


def test_bad_gains():
    p = sg.benchmarks.problem("env1")
    with pytest.raises(sg.errors.ArgumentError, match="gains must hold at least one"):
        p.replace(gains=[])
    with pytest.raises(sg.errors.ArgumentError, match=r"gains\[1\] must be a positive"):
        p.replace(gains=[1.0, -2.0])
    with pytest.raises(sg.errors.ArgumentError, match=r"gains\[0\] must stabilise"):
        p.replace(gains=[-np.eye(2)])
    with pytest.raises(sg.errors.DimensionError, match=r"gains\[0\]"):
        p.replace(gains=[np.eye(3)])
    with pytest.raises(sg.errors.ArgumentTypeError, match="gains must be a sequence"):
        p.replace(gains="lqr")
    q = p.replace(gains=[np.eye(2), 2.0])
    with pytest.raises(sg.errors.ArgumentError, match=r"gains\[0\] must be an LQR weight"):
        sg.models.model(q, "dt")
    with pytest.raises(sg.errors.ArgumentError, match="several gains"):
        sg.models.model(q.replace(check="certified"), "ct")
    model = sg.models.model(q, "ct")
    with pytest.raises(sg.errors.ArgumentError, match="gains must hold one index"):
        model.trajectory(np.zeros((2, 2)), gains=[0, 5])


def test_gains_in_a_problem_file(tmp_path):
    text = (Path(__file__).resolve().parent.parent / "examples" / "problems"
            / "detour.toml").read_text()
    f = tmp_path / "g.toml"
    f.write_text(text.replace("[sensing]", "[settings]\ngains = [4.0, [[2.0, 0.0], [0.0, "
                                            "2.0]]]\n\n[sensing]"))
    p, _ = sg.io.load_toml(f)
    assert p.gains[0] == 4.0 and np.array_equal(p.gains[1], 2.0 * np.eye(2))
    f.write_text(text.replace("[sensing]", "[settings]\ngains = [4.0, -1.0]\n\n[sensing]"))
    with pytest.raises(sg.errors.ProblemFileError, match=r"key .settings\.gains\[1\]."):
        sg.io.load_toml(f)
