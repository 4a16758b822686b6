import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt.montecarlo import clopper_pearson_upper, evaluate  # noqa: E402
from symgbt.validity import ContinuousValidity, DiscreteValidity  # noqa: E402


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
    for name, emp, model in (("mean", rep.mean, traj.means), ("cov", rep.cov, G),
                             ("Sigma", rep.Sigma_hat, traj.Sigma),
                             ("Lambda", rep.Lambda_hat, traj.Lambda)):
        if name == "mean":
            se = np.sqrt(np.diagonal(G, axis1=1, axis2=2) / N)
        else:
            d = np.diagonal(model, axis1=1, axis2=2)
            se = np.sqrt((d[:, :, None] * d[:, None, :] + model ** 2) / N)
        assert np.all(np.abs(emp - model) <= 5 * se + 1e-12), name


@pytest.mark.parametrize("system", [sg.single_integrator(), sg.double_integrator()])
@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_empirical_moments_agree_with_the_belief_model(system, mode):
    p = open_problem(system)
    controls = np.array([[4.0, 1.0], [3.0, 2.0], [0.0, 3.0], [-2.0, 2.0], [1.0, -1.0],
                         [2.0, 0.0]])
    gain = p.gain if mode == "ct" else p.dt_gain
    plan = sg.Plan.from_controls(mode, p.system, gain, p.start, controls, p.substeps)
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
    assert DiscreteValidity(p)(b.mean, b.Sigma, b.Lambda, u[0]) == -1
    ct = ContinuousValidity(p)
    v = ct(b.mean, b.Sigma, b.Lambda, u[0])
    assert v >= 0 and ct.kind(v) == "obstacle"
    for mode, gain in (("dt", p.dt_gain), ("ct", p.gain)):
        plan = sg.Plan.from_controls(mode, p.system, gain, b, u)
        rep = evaluate(p, plan, n_rollouts=3000, seed=1)
        assert not rep.chance_constraint_satisfied
        i = int(np.argmax(rep.violation_probability))
        assert 10.0 + 10.0 * rep.times[i] == pytest.approx(12.5, abs=1.0)  # over the box
        # the measurement times themselves are clear of it
        assert rep.violation_by_kind["obstacle"][[0, -1]].max() < 0.01


def test_same_seed_same_report():
    p = sg.benchmarks.problem("env3")
    r = sg.plan(p, "rrt", "ct", seed=0, time_limit=30)
    a = evaluate(p, r.plan, n_rollouts=500, seed=3)
    b = evaluate(p, r.plan, n_rollouts=500, seed=3)
    c = evaluate(p, r.plan, n_rollouts=500, seed=4)
    np.testing.assert_array_equal(a.violation_probability, b.violation_probability)
    np.testing.assert_array_equal(a.cov, b.cov)
    assert a.success_probability == b.success_probability
    assert not np.array_equal(a.cov, c.cov)
    assert a.to_dict()["n_rollouts"] == 500


def test_clopper_pearson():
    # k = 0: the bound solves (1 - p)^n = 1 - confidence.
    assert clopper_pearson_upper(0, 1000) == pytest.approx(1 - 0.05 ** (1 / 1000))
    assert clopper_pearson_upper(10, 10) == 1.0
    assert 0.1 < clopper_pearson_upper(100, 1000) < 0.13


def test_input_errors():
    p = sg.benchmarks.problem("env1")
    plan = sg.Plan.from_controls("ct", p.system, p.gain, p.start, [[1.0, 1.0]])
    with pytest.raises(ValueError, match="fine_steps must be a multiple"):
        evaluate(p, plan, fine_steps=15)
    with pytest.raises(ValueError, match="n_rollouts must be a positive integer"):
        evaluate(p, plan, n_rollouts=0)
    with pytest.raises(TypeError, match="plan must be a Plan"):
        evaluate(p, "plan")
    q = sg.benchmarks.problem("env1", system="double_integrator")
    with pytest.raises(ValueError, match="plan must be a plan for problem.system"):
        evaluate(q, plan)


def test_plots_draw_real_artists(tmp_path):
    import matplotlib.pyplot as plt

    p = sg.benchmarks.problem("env3")
    r = sg.plan(p, "rrt", "dt", seed=0, time_limit=30)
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
        r = sg.plan(p, "rrt", "ct", seed=0, time_limit=60)
        rep = evaluate(p, r.plan, n_rollouts=N, seed=0)
        tol = 3 * np.sqrt(p.p_safe * (1 - p.p_safe) / N)  # sampling error at p = P_safe
        assert rep.max_violation_probability <= p.p_safe + tol, env


def test_dt_plans_violate_between_measurements_on_a_walled_environment():
    p = sg.benchmarks.problem("env5")
    worst = 0.0
    for seed in range(3):
        r = sg.plan(p, "rrt", "dt", seed=seed, time_limit=30)
        rep = evaluate(p, r.plan, n_rollouts=500, seed=seed)
        worst = max(worst, rep.max_violation_probability)
    assert worst > p.p_safe
