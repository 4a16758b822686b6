import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import benchmarks, experiments, plotting  # noqa: E402
from symgbt.planners import FirstSolution, IterationLimit  # noqa: E402


@pytest.fixture(scope="module")
def solved():
    p = benchmarks.problem("env2")
    planner = sg.RRT()
    return p, planner.solve(p, "ct", seed=0, stop=FirstSolution() | IterationLimit(20000)), \
        planner.tree_


def test_every_figure_returns_its_artists_and_saves(solved, tmp_path):
    p, r, tree = solved
    fig, ax = plt.subplots()
    arts = plotting.plot_workspace(p, ax=ax)
    assert len(arts) == 1 + len(p.obstacles) + 2          # bounds, obstacles, goal, start
    n_tree = len(plotting.plot_tree(tree, ax=ax))
    dense = plotting.plot_plan(r.plan, ax=ax, at="grid")
    meas = plotting.plot_plan(r.plan, ax=ax, at="measurements")
    k = r.plan.n_intervals
    assert n_tree == 2 and len(dense) == 1 + k * p.substeps + 1 and len(meas) == 1 + k + 1
    fig.savefig(tmp_path / "a.png")
    fig, axes = plt.subplots(3, 1)
    # h and ḣ + λh per constraint, the grid points, two zero lines, the risk and P_safe
    assert len(plotting.plot_barriers(p, r.plan, ax=axes)) == 2 * p.n_constraints + 5
    table = experiments.table1([experiments.run(s) for s in experiments.run_specs(
        ["single_integrator"], ["env1", "env2"], ["rrt"], ["ct", "dt"], runs=2)])
    fig, ax = plt.subplots()
    bars = plotting.plot_bench(table, "cost", ax=ax)
    assert len(bars) == 2 and all(len(b) == 2 for b in bars)  # 2 algorithms x 2 envs
    fig.savefig(tmp_path / "b.png")
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"
    plt.close("all")


def test_figure_arguments_are_checked(solved):
    p, r, _ = solved
    with pytest.raises(ValueError, match="at must be 'grid' or 'measurements'"):
        plotting.plot_plan(r.plan, at="nodes")
    with pytest.raises(ValueError, match="metric must be 'time' or 'cost'"):
        plotting.plot_bench({}, "risk")
    plt.close("all")


def test_barriers_of_a_dt_plan_are_drawn_at_its_measurement_times(solved):
    p, r, _ = solved
    dt = sg.Plan.from_controls(p, r.plan.controls, "dt")
    fig, axes = plt.subplots(3, 1)
    arts = plotting.plot_barriers(p, dt, ax=axes)
    assert len(arts) == 2 * p.n_constraints + 5
    # two points per interval: t_k and t_{k+1}
    assert len(arts[0].get_xdata()) == 2 * dt.n_intervals
    plt.close(fig)


def test_the_3d_scene_draws_buildings_plan_and_rollouts(tmp_path):
    import numpy as np

    p = benchmarks.problem("env1", system="fixed_wing")
    plan = sg.Plan.from_controls(p, np.array([[3.0, 0.0, 0.5]] * 6))
    rep = sg.montecarlo.evaluate(p, plan, n_rollouts=20, n_samples=5, seed=0)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    arts = plotting.plot_scene_3d(p, plan, rep, ax=ax, every=2)
    # buildings, goal, start; 5 rollouts; the path; a ring and a bar at t_0, t_2, t_4, t_6
    assert len(arts) == len(p.obstacles) + 2 + 5 + 1 + 2 * 4
    assert ax.get_zlim() == (0.0, 20.0)
    fig.savefig(tmp_path / "scene.png")
    assert (tmp_path / "scene.png").stat().st_size > 1000
    plt.close(fig)
    with pytest.raises(ValueError, match="3-D workspace"):
        plotting.plot_scene_3d(benchmarks.problem("env1"))
