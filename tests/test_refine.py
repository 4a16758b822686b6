"""Convex refinement: the chords, the affine belief, and refined plans that keep the guarantee."""

import numpy as np
import pytest
from _risk import assert_keeps_its_chance_constraint

import symgbt as sg
from symgbt.barriers import risk_quantile
from symgbt.errors import ArgumentError
from symgbt.models import model
from symgbt.montecarlo import evaluate
from symgbt.planners import FirstSolution, IterationLimit
from symgbt.refinement import Refiner, RefineStatus, refine
from symgbt.refinement._program import _chords

FIRST = FirstSolution() | IterationLimit(20000)


class _Solved(dict):
    """One CT-RRT plan per (env, system), planned when a test first asks for it
    (deterministic: stops at the first solution)."""

    def __missing__(self, key):
        env, system = key
        p = sg.benchmarks.problem(env, system=system)
        self[key] = (p, sg.plan(p, "rrt", "ct", seed=3, stop=FIRST, time_limit=None))
        return self[key]


@pytest.fixture(scope="module")
def solved():
    return _Solved()


# Refinement on both robots and on the scenes that stress it most: the narrow passages of
# env4 and env5, the many obstacles of env6 and the open env1 (the whole suite is the
# refinement benchmark's, benchmarks/bench_refine.py).
REFINED = [("env1", "single_integrator"), ("env4", "double_integrator"),
           ("env5", "single_integrator"), ("env6", "double_integrator")]
REFINED_IN_THE_LOOP = [("env1", "double_integrator"), ("env3", "single_integrator"),
                       ("env6", "double_integrator")]


def accepted(p, plan):
    """The model's own check (with the plan's settings) on every interval and the goal test
    at the end."""
    mdl = model(p, plan.mode, settings=plan.settings)
    b = p.start
    x, S, L = b.mean, b.Sigma, b.Lambda
    for u in plan.controls:
        r = mdl.check(x, S, L, u)
        if not r.valid:
            return False
        x, S, L = r.end
    return bool(p.goal_test(x, S, L))


@pytest.mark.parametrize("p_safe, M", [(0.1, 15), (0.05, 9), (0.3, 19), (0.01, 4)])
def test_the_chords_lie_above_the_quantile_and_meet_it_at_the_uniform_risk(p_safe, M):
    pts, a, b = _chords(p_safe, M)
    assert pts[0] > 0 and pts[-1] <= min(p_safe, 0.5)
    assert np.any(np.isclose(pts, p_safe / M, rtol=1e-12))
    d = np.geomspace(pts[0], pts[-1], 4001)
    upper = np.max(a[:, None] + b[:, None] * d, axis=0)      # the interpolant: max of chords
    assert np.all(upper >= risk_quantile(d) - 1e-12)
    np.testing.assert_allclose(np.max(a[:, None] + b[:, None] * pts, axis=0),
                               risk_quantile(pts), rtol=1e-12)


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_the_affine_belief_is_the_model_belief(system, mode):
    p = sg.benchmarks.problem("env1", system=system)
    rng = np.random.default_rng(0)
    U = rng.uniform(-3, 3, (5, 2))
    mdl = model(p, mode)
    ab = mdl.affine_belief(len(U))
    traj = mdl.trajectory(U)
    X = ab.means(U)
    step = 1 if mode == "dt" else p.substeps
    np.testing.assert_allclose(X, traj.means[::step], atol=1e-9)
    G = traj.Sigma + traj.Lambda
    # the first check point of each interval is its start, after the update
    np.testing.assert_allclose(ab.Gamma[:, 0], G[:-1:step], atol=1e-9)
    np.testing.assert_allclose(ab.Gamma_end, G[-1], atol=1e-9)
    if mode == "ct":   # every grid point inside an interval
        for j in range(1, p.substeps):
            np.testing.assert_allclose(ab.Gamma[:, j], G[j::step][: len(U)], atol=1e-9)
        # the rate is the derivative of Γ (central differences on a grid 100x finer)
        f = 100 * p.substeps
        fine = mdl.dynamics.propagate(p.start, U, substeps=f)
        Gf = fine.Sigma + fine.Lambda
        at = np.arange(len(U)) * f + 100                     # check point 1 of each interval
        fd = (Gf[at + 1] - Gf[at - 1]) / (2 * p.system.dt / f)
        np.testing.assert_allclose(ab.Gamma_rate[:, 1], fd, atol=1e-4 * np.abs(fd).max())
    else:
        assert ab.rate is None and ab.Gamma_rate is None


@pytest.mark.parametrize("env, system", REFINED)
def test_refined_rrt_plans_are_cheaper_and_keep_the_guarantee(solved, env, system):
    p, r = solved[(env, system)]
    assert r.solved
    ref = refine(p, r)
    assert ref.cost <= r.cost + 1e-9 and ref.cost == pytest.approx(ref.plan.length(), rel=1e-9)
    assert ref.history[0] == pytest.approx(r.cost, rel=1e-9)
    assert all(b <= a for a, b in zip(ref.history, ref.history[1:]))
    assert ref.plan.n_intervals == r.plan.n_intervals
    assert accepted(p, ref.plan)
    assert_keeps_its_chance_constraint(p, ref.plan)


@pytest.mark.parametrize("env, system", REFINED_IN_THE_LOOP)
def test_sst_refined_in_the_loop_keeps_the_guarantee(env, system):
    p = sg.benchmarks.problem(env, system=system)
    stop = (FirstSolution() & IterationLimit(400)) | IterationLimit(20000)
    r = sg.plan(p, "sst", "ct", seed=1, stop=stop, time_limit=None, refine=True)
    assert r.solved
    assert r.cost <= r.stats["unrefined_cost"] + 1e-9
    assert r.cost == pytest.approx(r.plan.length(), rel=1e-9)
    assert accepted(p, r.plan)
    assert_keeps_its_chance_constraint(p, r.plan)


@pytest.mark.parametrize("env, system", [("env4", "double_integrator"),
                                         ("env6", "single_integrator")])
def test_refined_plans_keep_p_safe_in_monte_carlo(solved, env, system):
    p, r = solved[(env, system)]
    ref = refine(p, r)
    n = 1000
    rep = evaluate(p, ref.plan, n_rollouts=n, seed=5)
    # the protocol's test: the Clopper-Pearson lower bound of the violation probability
    # never above P_safe (the upper bound may be, with n = 1000 and a plan at its limit)
    assert rep.chance_constraint_satisfied
    assert rep.max_violation_probability <= p.p_safe + 3 * np.sqrt(p.p_safe / n)


@pytest.mark.parametrize("env, system", [("env6", "double_integrator"),
                                         ("env4", "single_integrator")])
def test_optimal_allocation_is_no_costlier_and_keeps_the_tight_check(solved, env, system):
    p, r = solved[(env, system)]
    fixed = refine(p, r)
    opt = refine(p, r, allocation="optimal")
    assert opt.cost <= fixed.cost + 1e-9
    assert opt.plan.settings.risk == "tight" and opt.problem is p
    a = opt.allocation
    assert a.shape == (r.plan.n_intervals, p.n_constraints)
    assert np.all(a > 0) and np.all(a.sum(axis=1) <= p.p_safe * (1 + 1e-9))
    assert accepted(p, opt.plan)
    assert_keeps_its_chance_constraint(p, opt.plan)


def test_energy_refinement_lowers_the_energy(solved):
    p, r = solved[("env4", "double_integrator")]
    ref = refine(p, r, objective="energy")
    energy = float(np.sum(ref.plan.controls ** 2) * p.system.dt)
    assert energy == pytest.approx(ref.cost, rel=1e-9)
    assert energy < float(np.sum(r.plan.controls ** 2) * p.system.dt)
    assert accepted(p, ref.plan)


def test_a_dt_plan_is_refined_under_the_dt_check(solved):
    p = sg.benchmarks.problem("env4")
    r = sg.plan(p, "rrt", "dt", seed=1, stop=FIRST, time_limit=None)
    ref = refine(p, r)
    assert ref.plan.mode == "dt" and ref.cost <= r.cost + 1e-9
    assert accepted(p, ref.plan)


def test_the_budget_and_the_iterations_are_kept(solved):
    p, r = solved[("env4", "double_integrator")]
    one = refine(p, r, max_iterations=1)
    assert one.iterations == 1 and one.status in (RefineStatus.MAX_ITERATIONS,
                                                  RefineStatus.CONVERGED)
    assert accepted(p, one.plan)
    p1, r1 = solved[("env4", "single_integrator")]
    plain = Refiner(p1, "ct", shortcuts=False).refine(r1.plan.controls)
    assert plain.cost <= r1.cost + 1e-9 and accepted(p1, plain.plan)
    ref = Refiner(p, "ct")
    out = ref.refine(r.plan.controls, time_limit=1e-9)
    assert out.status is RefineStatus.TIME_LIMIT and out.iterations == 0
    assert out.cost == pytest.approx(r.cost, rel=1e-9)


def test_refine_in_the_planners(solved):
    p = sg.benchmarks.problem("env6", system="double_integrator")
    r = sg.plan(p, "rrt", "ct", seed=3, stop=FIRST, time_limit=None, refine=True)
    assert r.solved and r.cost <= r.stats["unrefined_cost"]
    assert r.cost == pytest.approx(r.plan.length(), rel=1e-9)
    assert r.stats["elapsed"] >= r.stats["refine_time"] > 0
    assert r.stats["time_to_first_refined"] >= r.stats["time_to_first_solution"]
    assert accepted(p, r.plan)
    # the same search without refine finds the same unrefined plan
    plain = sg.plan(p, "rrt", "ct", seed=3, stop=FIRST, time_limit=None)
    assert plain.cost == pytest.approx(r.stats["unrefined_cost"], rel=1e-12)
    s = sg.plan(p, "sst", "ct", seed=3, stop=(FirstSolution() & IterationLimit(600))
                | IterationLimit(20000), time_limit=None, refine=True, refine_allocation="optimal")
    assert s.solved and s.plan.settings.risk == "tight" and s.problem is p
    assert len(s.stats["refinements"]) >= 1
    assert s.cost == pytest.approx(min(x["refined_cost"] for x in s.stats["refinements"]),
                                   rel=1e-12)
    assert accepted(p, s.plan)


def test_bad_input_is_refused_clearly(solved):
    p, r = solved[("env1", "single_integrator")]
    with pytest.raises(ArgumentError, match="objective"):
        refine(p, r, objective="time")
    with pytest.raises(ArgumentError, match="allocation"):
        refine(p, r, allocation="greedy")
    with pytest.raises(ArgumentError, match="max_iterations"):
        refine(p, r, max_iterations=0)
    other = p.replace(start=sg.GaussianBelief([6.0, 6.0], 0.1 * np.eye(2)))
    with pytest.raises(ArgumentError, match="start"):
        refine(other, r)
    # a plan that hits an obstacle (straight through env1's centre box)
    bad = sg.Plan.from_controls(p, np.tile([4.0, 4.0], (10, 1)))
    with pytest.raises(ArgumentError, match="check"):
        refine(p, bad)
    short = sg.plan(p, "rrt", "ct", seed=1, max_iterations=2, time_limit=None)
    assert not short.solved
    with pytest.raises(ArgumentError, match="solved"):
        refine(p, short)
    with pytest.raises(ArgumentError, match="refine"):
        sg.plan(p, "rrt", "ct", refine=True, cost="duration")
    with pytest.raises(ArgumentError, match="refine_allocation"):
        sg.plan(p, "rrt", "ct", refine=True, refine_allocation="greedy")


def test_the_refinement_figure(solved, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, r = solved[("env6", "double_integrator")]
    for allocation, panels in (("fixed", 2), ("optimal", 3)):
        ref = refine(p, r, allocation=allocation)
        assert ref.original is not None and ref.original.n_intervals == r.plan.n_intervals
        arts = ref.plot()
        fig = plt.gcf()
        assert len(fig.axes) == panels and arts
        path = tmp_path / f"{allocation}.png"
        fig.savefig(path)
        plt.close(fig)
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
