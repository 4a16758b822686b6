"""Executing plans: the filter and feedback online, replanning, runs on the true system."""

import math
import warnings

import numpy as np
import pytest

import symgbt as sg
from symgbt.errors import ArgumentError, DimensionError, ProbabilityError


@pytest.fixture(scope="module")
def si():
    p = sg.benchmarks.problem("env1")
    return p, sg.plan(p, seed=0, time_limit=30).plan


@pytest.fixture(scope="module", params=["ct", "dt"])
def di(request):
    p = sg.benchmarks.problem("env5", system="double_integrator")
    return p, sg.plan(p, mode=request.param, seed=0, time_limit=30).plan


def _fly(problem, plan, seed=0):
    """An executor against the true plant, measured at every t_k: its covariance there."""
    model = sg.models.plan_model(problem, plan)[0]
    x, dt, fine = problem.start.mean.copy(), problem.system.dt, 4 * plan.substeps
    plant, ex = model.plant(problem.system, dt / fine), sg.Executor(problem, plan)
    rng = np.random.default_rng(seed)
    h, P = dt / fine, []
    for k in range(plan.n_intervals):
        for j in range(fine):
            u = ex.control(k * dt + j * h)
            x = plant.step(x, u, h, rng)
        ex.measure((k + 1) * dt, plant.observe(x, problem.system.R, rng))
        P.append(ex.covariance)
    return np.array(P), ex


def test_the_online_filter_is_the_plans_estimation_covariance(di):
    # an LTI Kalman filter's covariance does not depend on the measurements: measured at
    # every t_k it is the plan's Σ_k after each update, exactly (CT and DT models)
    problem, plan = di
    P, ex = _fly(problem, plan)
    b = plan.belief
    Sigma = b.Sigma[b.stride::b.stride]
    assert np.allclose(P, Sigma, rtol=1e-8, atol=1e-10)
    assert ex.done and not ex.replans


@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_the_robots_ekf_follows_the_linearised_belief_and_replans(mode):
    # the EKF linearises at its estimate, the model along the nominal: close, not equal
    p = sg.benchmarks.problem("env1", system="unicycle")
    plan = sg.plan(p, mode=mode, seed=0, time_limit=30).plan
    P, _ = _fly(p, plan, seed=1)
    b = plan.belief
    Sigma = b.Sigma[b.stride::b.stride]
    err = np.linalg.norm(P - Sigma, axis=(1, 2)) / np.linalg.norm(Sigma, axis=(1, 2))
    assert err.max() < 0.2
    # an estimate off the plan's tube: a replan from it, warm started by the rest
    off = p.start.mean + np.array([0.8, -0.8, 0.1])      # a rest still valid from there
    ex = sg.Executor(p, plan, replan=sg.Replanning(tube=0.9, control=False),
                     estimate=sg.GaussianBelief(off, p.start.Sigma))
    ex.control(0.0)
    ex.advance(0.5)
    ex.measure(0.5, np.array(p.system.measurement(ex.mean)[0]).ravel())   # no innovation
    (r,) = ex.replans
    assert r.reason == "tube" and r.adopted and r.warm_intervals > 0
    assert ex.plan.mode == mode and np.allclose(ex.plan.belief.means[0], ex.mean)


def test_runs_agree_with_the_batch_monte_carlo(si):
    # the executor's digital loop (the control held over h = Δt/M) and the batch closed
    # loop (continuous feedback) differ by O(h): their success rates agree within the
    # binomial spread of the two samples
    problem, plan = si
    n1, n2 = 2000, 300
    batch = sg.montecarlo.evaluate(problem, plan, n_rollouts=n1, seed=3)
    runs = sg.montecarlo.runs(problem, plan, n_runs=n2, seed=4, keep=n2)
    for a, b in ((batch.success_probability, runs.success_probability),
                 (batch.control_ok_probability, runs.control_ok_probability),
                 (batch.goal_probability, runs.goal_probability)):
        p = (n1 * a + n2 * b) / (n1 + n2)
        tol = 4 * math.sqrt(max(p * (1 - p), 1e-3) * (1 / n1 + 1 / n2))
        assert abs(a - b) <= tol
    # the final states' spread is the plan's total covariance Σ + Λ at its end
    X = np.array([r.states[-1] for r in runs.samples])
    C = np.cov(X.T)
    G = plan.belief.total_cov[-1]
    assert np.linalg.norm(C - G) / np.linalg.norm(G) < 5 * math.sqrt(2 / n2)
    assert np.allclose(X.mean(axis=0), plan.belief.means[-1],
                       atol=4 * math.sqrt(np.max(np.diag(G)) / n2))


def test_runs_do_not_depend_on_where_they_run(si):
    distributed = pytest.importorskip("dask.distributed")
    problem, plan = si
    here = sg.montecarlo.runs(problem, plan, n_runs=12, seed=5, chunk_size=4)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        there = sg.montecarlo.runs(problem, plan, n_runs=12, seed=5, chunk_size=5,
                                   executor=client.get_executor())
    assert [o["success"] for o in here.outcomes] == [o["success"] for o in there.outcomes]
    assert [o["duration"] for o in here.outcomes] == [o["duration"] for o in there.outcomes]


def test_measurements_are_checked_and_gated(si):
    problem, plan = si
    ex = sg.Executor(problem, plan, gate=0.999)
    ex.control(0.0)
    x0 = ex.mean
    with pytest.raises(DimensionError, match=r"z must have shape \(2,\); got shape \(3,\)"):
        ex.measure(0.5, [1.0, 2.0, 3.0])
    with pytest.warns(RuntimeWarning, match="not finite"):
        assert not ex.measure(0.5, [np.nan, 1.0])
    assert ex.rejected == [0.5]
    # an outlier: not used, reported with its normalised innovation squared
    predicted = ex.mean
    assert not ex.measure(0.5, predicted[:2] + 100.0)
    (t, nis), = ex.outliers
    assert t == 0.5 and nis > 1e3 and np.allclose(ex.mean, predicted)
    assert not np.allclose(predicted, x0)       # predicted with the control applied
    # a measurement inside the gate is used
    assert ex.measure(0.5, predicted[:2] + 0.01)
    with pytest.raises(ArgumentError, match="t must not go back in time"):
        ex.control(0.25)
    with pytest.raises(ArgumentError, match="t must not pass the end"):
        ex.control(plan.duration + 1.0)
    with pytest.raises(ProbabilityError, match="gate must lie in the open interval"):
        sg.Executor(problem, plan, gate=1.5)


def test_the_held_feedback_is_held_over_each_interval():
    p = sg.benchmarks.problem("env1")
    plan = sg.plan(p, mode="dt", seed=0, time_limit=30).plan
    ex = sg.Executor(p, plan, estimate=sg.GaussianBelief(p.start.mean + 0.3, p.start.Sigma))
    u = [ex.control(t) for t in (0.0, 0.1, 0.3, 0.49)]
    assert all(np.array_equal(u[0], v) for v in u[1:])
    K = plan.gains[0]
    assert np.allclose(u[0], plan.controls[0] - K @ np.full(2, 0.3))
    ex.measure(0.5, p.start.mean + 0.3)
    assert not np.array_equal(ex.control(0.5), u[0])


def test_a_revealed_obstacle_is_flown_around(si):
    problem, plan = si
    box = sg.benchmarks.blocking_box(plan)
    reveal = [(0.25 * plan.duration, box)]
    blind = sg.execute(problem, plan, seed=2, reveal=reveal)
    assert blind.collided and blind.collided_revealed and not blind.success
    run = sg.execute(problem, plan, seed=2, replan=True, reveal=reveal)
    assert run.success and not run.collided_revealed
    first = run.replans[0]
    assert first.reason == "revealed" and first.adopted and first.status == "solved"
    assert len(run.plans) >= 2 and run.plans[1][0] == pytest.approx(first.time)
    # the new plan starts where the robot's estimate was, and avoids the box
    t1, new = run.plans[1]
    i = int(round(t1 / (run.times[1] - run.times[0])))
    assert np.allclose(new.belief.means[0], run.estimates[i])
    pos = new.belief.means[:, :2]
    assert not np.any(np.all(pos @ box.H.T <= box.g, axis=1))


def test_leaving_the_tube_replans_from_the_estimate(si):
    problem, plan = si
    rp = sg.Replanning(tube=0.9, control=False)
    off = problem.start.mean + np.array([1.5, -1.5])
    ex = sg.Executor(problem, plan, replan=rp,
                     estimate=sg.GaussianBelief(off, problem.start.Sigma))
    ex.control(0.0)
    ex.measure(0.5, ex.mean[:2])
    (r,) = ex.replans
    assert r.reason == "tube" and r.adopted and ex.plan_start == 0.5
    assert np.allclose(ex.plan.belief.means[0], ex.mean)
    # the rest of the old plan, followed from the estimate, is the tree's first branch
    assert r.warm_intervals > 0


def test_a_warm_start_that_still_reaches_the_goal_is_a_solution_at_once(si):
    problem, plan = si
    res = sg.plan(problem, "rrt", seed=9, time_limit=5, warm_start=plan)
    assert res.solved and res.stats["iterations"] == 0
    assert np.array_equal(res.plan.controls, plan.controls)
    assert res.stats["warm_intervals"] == [plan.n_intervals]
    sst = sg.plan(problem, "sst", seed=9, max_iterations=200, warm_start=plan)
    assert sst.solved and sst.cost <= plan.length() + 1e-9
    with pytest.raises(DimensionError, match="warm_start"):
        sg.plan(problem, "rrt", seed=0, time_limit=1, warm_start=np.zeros((3, 5)))


def test_replanning_needs_the_reach_task():
    p = sg.benchmarks.temporal("sequence")
    res = sg.plan(p, seed=0, time_limit=30)
    with pytest.raises(ArgumentError, match="replan must be False"):
        sg.Executor(p, res.plan, replan=True)
    run = sg.execute(p, res.plan, seed=0)            # executed without replanning
    assert run.times[-1] == pytest.approx(res.plan.duration)


def test_execution_with_sensing_regions_measures_only_where_a_sensor_is():
    p = sg.benchmarks.detour()
    plan = sg.plan(p, seed=0, time_limit=30).plan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = sg.execute(p, plan, seed=1)
    got = [z is not None for _, z in run.measurements]
    want = [p.sensing.noise(int(p.sensing.sensor(run.states[i, :2]))) is not None
            for i in range(4 * plan.substeps, len(run.times), 4 * plan.substeps)]
    assert got == want and any(got) and not all(got)


def test_replanning_settings_are_validated():
    with pytest.raises(ProbabilityError, match="tube must lie in the open interval"):
        sg.Replanning(tube=1.0)
    with pytest.raises(ArgumentError, match="time_limit must be a positive"):
        sg.Replanning(time_limit=0)
    with pytest.raises(ArgumentError, match="planner must be one of"):
        sg.Replanning(planner="nope")
    with pytest.raises(TypeError, match="replan must be a bool"):
        sg.Replanning.of("yes")


def test_a_run_is_drawn_and_animated(si, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    problem, plan = si
    box = sg.benchmarks.blocking_box(plan)
    run = sg.execute(problem, plan, seed=2, replan=True, reveal=[(0.25 * plan.duration, box)])
    arts = run.plot(problem)
    assert len(arts) > len(run.times) // (4 * plan.substeps)     # an ellipse per t_k at least
    png = tmp_path / "run.png"
    plt.gcf().savefig(png)
    plt.close("all")
    assert png.stat().st_size > 10_000
    gif = sg.plotting.animate_run(problem, run, tmp_path / "run.gif", every=80)
    with Image.open(gif) as im:
        assert im.n_frames == -(-(len(run.times) - 1) // 80) + 1
    with pytest.raises(ArgumentError, match=r"path must end in \.gif or \.mp4"):
        sg.plotting.animate_run(problem, run, tmp_path / "run.avi")


@pytest.mark.filterwarnings("ignore:.*:UserWarning")   # the checker's advice on spaces
def test_the_gym_environment_is_the_executed_world(si):
    gym = pytest.importorskip("symgbt.gym")
    from gymnasium.utils.env_checker import check_env

    problem, plan = si
    env = gym.ExecutionEnv(problem, plan)
    check_env(env, skip_render_check=True)
    # a zero residual is the plan's own controller: the run sg.execute flies, state by state
    # (to a violation, which ends the episode, or to the plan's end)
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        states, done = [info["state"]], False
        while not done:
            obs, reward, terminated, truncated, info = env.step(np.zeros(2))
            states.append(info["state"])
            done = terminated or truncated
        run = sg.execute(problem, plan, seed=seed)
        fine = 4 * plan.substeps
        assert np.allclose(np.array(states), run.states[::fine][:len(states)], atol=1e-9)
        if run.collided or run.control_violated:
            assert info["violated"] and terminated
        else:
            assert len(states) == len(run.states[::fine])
            assert info["reached_goal"] == run.reached_goal == terminated
    # the control itself: a control outside U ends the episode with the penalty
    env = gym.ExecutionEnv(problem, plan, action="control")
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.array([10.0, 10.0]) * 0.999)
    assert not info["violated"]
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.array([11.0, 0.0]))
    assert terminated and info["violated"] and reward < -problem.system.dt
