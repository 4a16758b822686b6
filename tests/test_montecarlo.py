import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt.models import model  # noqa: E402
from symgbt.montecarlo import SEED_BLOCK, clopper_pearson_upper, evaluate  # noqa: E402
from symgbt.planners import FirstSolution, IterationLimit  # noqa: E402

FIRST = FirstSolution() | IterationLimit(20000)


def open_problem(system):
    n = system.n_states
    start = np.zeros(n)
    start[:2] = 10.0
    vel = sg.Box([-10, -10], [10, 10]) if n == 4 else None
    return sg.Problem(system, sg.GaussianBelief(start, 0.1 * np.eye(n)),
                      [sg.Box([40, 2], [45, 8])], sg.Box([42, 42], [48, 48]),
                      sg.Box([0, 0], [50, 50]), sg.Box([-10, -10], [10, 10]), 0.1,
                      velocity_bounds=vel)


def assert_moments(rep, traj, N):
    """Empirical mean and covariances within 5 standard errors of the belief, entrywise."""
    G = traj.total_cov
    for name, emp, ref in (("mean", rep.mean, traj.means), ("cov", rep.cov, G),
                           ("Sigma", rep.Sigma_hat, traj.Sigma),
                           ("Lambda", rep.Lambda_hat, traj.Lambda)):
        if name == "mean":
            se = np.sqrt(np.diagonal(G, axis1=1, axis2=2) / N)
        else:
            d = np.diagonal(ref, axis1=1, axis2=2)
            se = np.sqrt((d[:, :, None] * d[:, None, :] + ref ** 2) / N)
        assert np.all(np.abs(emp - ref) <= 5 * se + 1e-12), name


@pytest.mark.parametrize("system", [sg.single_integrator(), sg.double_integrator()])
@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_empirical_moments_agree_with_the_belief_model(system, mode):
    p = open_problem(system)
    controls = np.array([[4.0, 1.0], [3.0, 2.0], [0.0, 3.0], [-2.0, 2.0], [1.0, -1.0],
                         [2.0, 0.0]])
    plan = sg.Plan.from_controls(p, controls, mode)
    N = 4000
    rep = evaluate(p, plan, n_rollouts=N, seed=7, chunk_size=1500)
    np.testing.assert_allclose(rep.grid_times, plan.belief.times, atol=1e-12)
    assert_moments(rep, plan.belief, N)
    assert rep.success_probability == 0.0 and rep.goal_probability == 0.0  # goal not reached
    assert rep.chance_constraint_satisfied


def test_a_corner_cut_between_measurements():
    """The mean passes 0.2 above a box between two measurement times, far from it at both."""
    p = sg.Problem(sg.single_integrator(), sg.GaussianBelief([10.0, 21.0], 0.1 * np.eye(2)),
                   [sg.Box([11.5, 15.0], [13.5, 20.8])], sg.Box([42, 42], [48, 48]),
                   sg.Box([0, 0], [50, 50]), sg.Box([-10, -10], [10, 10]), 0.1)
    u = np.array([[10.0, 0.0]])
    b = p.start
    assert model(p, "dt").check(b.mean, b.Sigma, b.Lambda, u[0]).valid
    ct = model(p, "ct")
    r = ct.check(b.mean, b.Sigma, b.Lambda, u[0])
    assert r.reason == "constraint" and ct.kinds[r.index] == "obstacle"
    for mode in ("dt", "ct"):
        plan = sg.Plan.from_controls(p, u, mode)
        rep = evaluate(p, plan, n_rollouts=3000, seed=1)
        assert not rep.chance_constraint_satisfied
        i = int(np.argmax(rep.violation_probability))
        assert 10.0 + 10.0 * rep.times[i] == pytest.approx(12.5, abs=1.0)  # over the box
        # the measurement times themselves are clear of it
        assert rep.violation_by_kind["obstacle"][[0, -1]].max() < 0.01


def test_same_seed_same_report_whatever_the_chunk_size():
    """The seed fixes every rollout (one stream per block of rollouts), not the chunking: the
    counts and probabilities are equal, the moments equal to rounding (sums by chunk)."""
    p = sg.benchmarks.problem("env3")
    r = sg.plan(p, "rrt", "ct", seed=0, stop=FIRST)
    n = 2 * SEED_BLOCK + 101
    a = evaluate(p, r.plan, n_rollouts=n, seed=3)
    b = evaluate(p, r.plan, n_rollouts=n, seed=3, chunk_size=1)      # one block at a time
    c = evaluate(p, r.plan, n_rollouts=n, seed=4)
    for name in ("violation_probability", "_state_counts", "_control_counts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for k in a.violation_by_kind:
        np.testing.assert_array_equal(a.violation_by_kind[k], b.violation_by_kind[k])
    assert a.success_probability == b.success_probability
    # (the covariance is E[xxᵀ] − x̄x̄ᵀ with |x| ~ 50: rounding of the sums is ~1e-12 absolute)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert not np.array_equal(a.cov, c.cov)
    assert a.to_dict()["n_rollouts"] == n


def test_clopper_pearson():
    # k = 0: the bound solves (1 - p)^n = 1 - confidence.
    assert clopper_pearson_upper(0, 1000) == pytest.approx(1 - 0.05 ** (1 / 1000))
    assert clopper_pearson_upper(10, 10) == 1.0
    assert 0.1 < clopper_pearson_upper(100, 1000) < 0.13


def test_input_errors():
    p = sg.benchmarks.problem("env1")
    plan = sg.Plan.from_controls(p, [[1.0, 1.0]])
    with pytest.raises(ValueError, match="fine_steps must be a multiple"):
        evaluate(p, plan, fine_steps=15)
    with pytest.raises(ValueError, match="n_rollouts must be a positive integer"):
        evaluate(p, plan, n_rollouts=0)
    with pytest.raises(TypeError, match="plan must be a Plan"):
        evaluate(p, "plan")
    with pytest.raises(ValueError, match="workers must be a positive integer; got 0"):
        evaluate(p, plan, workers=0)
    with pytest.raises(ValueError, match="backend must be 'auto' or 'numpy'; got 'jit'"):
        evaluate(p, plan, backend="jit")
    q = sg.benchmarks.problem("env1", system="double_integrator")
    with pytest.raises(ValueError, match="plan must be a plan for problem.system"):
        evaluate(q, plan)


def test_plots_draw_real_artists(tmp_path):
    import matplotlib.pyplot as plt

    p = sg.benchmarks.problem("env3")
    r = sg.plan(p, "rrt", "dt", seed=0, stop=FIRST)
    rep = evaluate(p, r.plan, n_rollouts=200, seed=0, n_samples=10)
    fig, (a1, a2) = plt.subplots(1, 2)
    arts = rep.plot(ax=a1)
    arts2 = rep.plot_rollouts(p, ax=a2)
    assert len(arts) >= 2 and len(arts2) >= 10 + len(p.obstacles)
    assert rep.samples.shape == (10, len(rep.times), 2)
    fig.savefig(tmp_path / "mc.png")
    assert (tmp_path / "mc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plt.close(fig)


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
def test_ct_plans_keep_their_chance_constraint_on_the_suite(system):
    N = 1000
    for env in sg.benchmarks.names():
        p = sg.benchmarks.problem(env, system=system)
        r = sg.plan(p, "rrt", "ct", seed=0, stop=FIRST)
        rep = evaluate(p, r.plan, n_rollouts=N, seed=0)
        tol = 3 * np.sqrt(p.p_safe * (1 - p.p_safe) / N)  # sampling error at p = P_safe
        assert rep.max_violation_probability <= p.p_safe + tol, env


def test_dt_plans_violate_between_measurements_on_a_walled_environment():
    p = sg.benchmarks.problem("env5")
    worst = 0.0
    for seed in range(3):
        r = sg.plan(p, "rrt", "dt", seed=seed, stop=FIRST)
        rep = evaluate(p, r.plan, n_rollouts=500, seed=seed)
        worst = max(worst, rep.max_violation_probability)
    assert worst > p.p_safe


def _rollout_cases():
    """Plans that take every branch of the compiled loop: missed measurements (the dark of
    the detour), the held feedback with velocity bounds, two gains, a dense task."""
    detour = sg.benchmarks.detour()
    yield "dark", detour, sg.Plan.from_controls(detour, np.tile([4.0, 0.2], (40, 1)))
    di = open_problem(sg.double_integrator())
    u = np.array([[9.0, 1.0], [9.0, 4.0], [-9.5, 3.0], [-2.0, 2.0], [1.0, -9.9], [2.0, 0.0]])
    yield "held", di, sg.Plan.from_controls(di, u, "dt")
    two = sg.benchmarks.problem("env1").replace(gains=[0.3, 3.0])
    yield "gains", two, sg.Plan.from_model(model(two, "ct"), np.tile([9.9, 2.9], (12, 1)),
                                           gains=[0, 1] * 6)


@pytest.mark.parametrize("case", ["dark", "held", "gains"])
def test_the_compiled_rollout_loop_counts_what_the_numpy_loop_counts(case):
    """The same draws give the same violations at every fine step and the same outcomes;
    the kept samples and the moments equal to rounding (products and sums in another
    order). 1003 rollouts: two seed blocks, the second not a whole group of lanes."""
    p, plan = next((p, plan) for name, p, plan in _rollout_cases() if name == case)
    loop = model(p, plan.mode).closed_loop(plan, plan.fine_steps(None))
    assert loop._kernel() is not None                     # the machine has a compiler
    a = evaluate(p, plan, n_rollouts=SEED_BLOCK + 3, seed=5, backend="numpy")
    b = evaluate(p, plan, n_rollouts=SEED_BLOCK + 3, seed=5)
    c = evaluate(p, plan, n_rollouts=SEED_BLOCK + 3, seed=5, workers=2)   # a block each
    for name in ("_state_counts", "_control_counts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name)
    np.testing.assert_array_equal(b.samples, c.samples)
    np.testing.assert_allclose(b.cov, c.cov, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.samples, b.samples, rtol=0, atol=1e-10)
    for k in a.violation_by_kind:
        np.testing.assert_array_equal(a.violation_by_kind[k], b.violation_by_kind[k])
    for name in ("success_probability", "collision_free_probability", "goal_probability",
                 "control_ok_probability"):
        assert getattr(a, name) == getattr(b, name), name
    assert a._state_counts.sum() > 0 and a._control_counts.sum() + a._state_counts.sum() > 0
    for name in ("mean", "cov", "Sigma_hat", "Lambda_hat"):    # |x| ~ 50: sums ~1e-12
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9,
                                   atol=1e-9, err_msg=name)


def test_the_compiled_loop_serves_dense_tasks_with_every_position():
    """A temporal task reads every rollout's position at every step: the compiled loop hands
    them over, and the task's counts are the numpy loop's."""
    base = sg.benchmarks.problem("env1")
    regions = {"A": sg.Box([19.0, 9.2], [25.0, 9.5])}       # brushed by the mean
    p = base.replace(task=sg.TemporalTask("F[0,6] A", regions))
    plan = sg.Plan.from_controls(p, np.tile([4.0, 1.0], (12, 1)))
    a = evaluate(p, plan, n_rollouts=600, seed=2, backend="numpy")
    b = evaluate(p, plan, n_rollouts=600, seed=2)
    for name in ("task_violation_probability", "instant_violation_probability",
                 "_state_counts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.task_satisfaction_probability == b.task_satisfaction_probability
    assert 0 < a.task_satisfaction_probability < 1
