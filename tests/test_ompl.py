"""OMPL's control planners on symgbt's belief model (symgbt.planners.ompl)."""

import subprocess
import sys

import numpy as np
import pytest
from _risk import assert_keeps_its_chance_constraint

import symgbt as sg
from symgbt import models
from symgbt.errors import ArgumentError, MissingExtraError

ompl = pytest.importorskip("ompl")
so = pytest.importorskip("symgbt.planners.ompl")


@pytest.fixture(scope="module")
def env4():
    return {s: sg.benchmarks.problem("env4", system=s) for s in sg.benchmarks.SYSTEMS}


def _model(p):
    model = models.model(p, "ct")
    model.check_feasible()
    model.prepare()
    return model


def _spd(rng, n, scale):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + 0.1 * np.eye(n))


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
def test_a_belief_goes_into_an_ompl_state_and_back_exactly(env4, system):
    p = env4[system]
    model = _model(p)
    space = so.BeliefSpace(p, model)
    rng = np.random.default_rng(0)
    n = p.system.n_states
    s = space.space.allocState()
    for _ in range(5):
        x, S, L = rng.normal(size=n) * 7, _spd(rng, n, 0.3), _spd(rng, n, 0.05)
        t, prog, cost = float(rng.integers(0, 40)) * p.system.dt, int(rng.integers(0, 9)), \
            float(rng.random() * 100)
        space.write(s, x, S, L, t, prog, cost, valid=False, reached=True)
        b = space.read(s)
        np.testing.assert_array_equal(b.mean, x)
        np.testing.assert_array_equal(b.Sigma, S)
        np.testing.assert_array_equal(b.Lambda, L)
        assert (b.time, b.progress, b.cost, b.valid, b.reached) == (t, prog, cost, False, True)
        # OMPL's distance from the state to a point sample is the model's W2 distance
        key = p.sample_indices
        sample = space.space.allocState()
        point = rng.uniform(*p.sample_bounds)
        mean = np.zeros(n)
        mean[key] = point
        space.write(sample, mean, np.zeros((n, n)), np.zeros((n, n)), root=True)
        metric = model.metric(key, np.zeros((len(key), len(key))))
        w2 = np.sqrt(np.sum((x[key] - point) ** 2) + metric.constant(S, L))
        assert space.space.distance(s, sample) == pytest.approx(w2, rel=1e-12)


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
def test_the_propagator_is_the_models_interval_propagation_and_check(env4, system):
    """k intervals through OMPL's SpaceInformation.propagate = the model's follow; an
    interval the model rejects leaves the state invalid for propagateWhileValid."""
    p = env4[system]
    model = _model(p)
    ss, space, world = so.setup(p, model, "KPIECE1")
    si = ss.getSpaceInformation()
    b = p.start
    start, end = space.space.allocState(), space.space.allocState()
    space.write(start, b.mean, b.Sigma, b.Lambda, root=True)
    u = np.full(p.system.n_controls, 0.4)
    c = si.allocControl()
    for j, v in enumerate(u):
        c[j] = float(v)
    si.propagate(start, c, 3, end)
    ref = model.follow(b.mean, b.Sigma, b.Lambda, (u,) * 3, 0, p.task, 0, 0.0)
    got = space.read(end)
    x, S, L = ref.beliefs[-1]
    np.testing.assert_allclose(got.mean, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.Sigma, S, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.Lambda, L, rtol=0, atol=1e-12)
    assert got.valid and got.time == pytest.approx(3 * p.system.dt)
    length = sum(model.interval_length(xj, u) for xj, _, _ in ref.beliefs[:-1])
    assert got.cost == pytest.approx(length, rel=1e-12)
    # straight into the first obstacle: the model rejects an interval, OMPL stops before it
    obstacle = p.obstacles[0]
    aim = (obstacle.lo + obstacle.hi) / 2 - b.mean[list(p.system.position)]
    ulo, uhi = p.control_bounds.bounding_box()
    u = np.zeros(p.system.n_controls)
    u[: len(aim)] = np.clip(aim / np.linalg.norm(aim) * uhi[: len(aim)], ulo[: len(aim)],
                            uhi[: len(aim)])
    for j, v in enumerate(u):
        c[j] = float(v)
    ref = model.follow(b.mean, b.Sigma, b.Lambda, (u,) * 40, 0, p.task, 0, 0.0)
    assert ref.failure is not None
    steps = si.propagateWhileValid(start, c, 40, end)
    assert steps == len(ref.beliefs) - 1
    np.testing.assert_allclose(space.read(end).mean, ref.beliefs[-1][0], atol=1e-12)


@pytest.mark.parametrize("system", sg.benchmarks.SYSTEMS)
@pytest.mark.parametrize("algorithm", ["KPIECE1", "RRT"])
def test_ompl_plans_pass_the_models_check_and_the_exact_risk_on_a_finer_grid(env4, system,
                                                                             algorithm):
    p = env4[system]
    r = sg.plan(p, planner=f"ompl:{algorithm}", seed=7, time_limit=60)
    assert r.status is sg.PlanStatus.SOLVED, r.message
    assert r.planner == f"ompl:{algorithm}" and r.stats["ompl_status"] == "EXACT_SOLUTION"
    plan = r.plan
    # re-checked from the start by the model: every interval valid, the goal test at the end
    model = _model(p)
    run = model.follow(p.start.mean, p.start.Sigma, p.start.Lambda, plan.controls, 0,
                       p.task, 0, 0.0, stop_on_accept=False)
    assert run.failure is None and run.reached
    assert p.goal_test(plan.belief.means[-1], plan.belief.Sigma[-1], plan.belief.Lambda[-1])
    assert r.cost == pytest.approx(plan.length(), rel=1e-9)
    assert_keeps_its_chance_constraint(p, plan)
    st = r.stats
    assert st["nodes"] >= 2 and st["propagations"] >= st["valid_propagations"] >= 1
    assert 0 < st["time_to_first_solution"] <= st["elapsed"]


@pytest.mark.parametrize("mode,system", [("dt", "single_integrator"), ("ct", "unicycle"),
                                         ("dt", "unicycle")])
def test_every_belief_model_plans_through_ompl(mode, system):
    """The DT-LTI, CT- and DT-nonlinear models through OMPL: the plan is the model's and its
    re-check from the start reaches the goal with every interval valid."""
    p = sg.benchmarks.problem("env1", system=system)
    r = sg.plan(p, planner="ompl:RRT", mode=mode, seed=4, time_limit=60)
    assert r.status is sg.PlanStatus.SOLVED, r.message
    assert r.plan.mode == mode
    model = models.model(p, mode)
    run = model.follow(p.start.mean, p.start.Sigma, p.start.Lambda, r.plan.controls, 0,
                       p.task, 0, 0.0, stop_on_accept=False)
    assert run.failure is None and run.reached
    b = r.plan.belief
    assert p.goal_test(b.means[-1], b.Sigma[-1], b.Lambda[-1])


def test_ompl_status_is_mapped_and_a_short_budget_returns_what_it_found(env4):
    p = env4["double_integrator"]
    assert so.STATUSES["EXACT_SOLUTION"] is sg.PlanStatus.SOLVED
    assert so.STATUSES["APPROXIMATE_SOLUTION"] is sg.PlanStatus.APPROXIMATE
    names = {t.name for t in ompl.base.PlannerStatus.PlannerStatusType}
    assert set(so.STATUSES) <= names
    r = sg.plan(p, planner="ompl:KPIECE1", seed=1, time_limit=None, max_iterations=5)
    assert r.stats["iterations"] == 5
    assert r.status in (sg.PlanStatus.APPROXIMATE, sg.PlanStatus.TIMEOUT)
    if r.status is sg.PlanStatus.APPROXIMATE:
        assert r.plan is not None and len(r.plan.controls) >= 1
        assert r.cost == pytest.approx(r.plan.length())
    # the model's own verdicts come before OMPL: a goal no belief can meet
    tiny = p.replace(goal=sg.Box([45, 45], [45.01, 45.01]))
    assert sg.plan(tiny, planner="ompl:RRT", time_limit=1).status is sg.PlanStatus.INVALID_GOAL


def test_the_same_seed_gives_the_same_ompl_search_and_plan(env4):
    p = env4["double_integrator"]
    runs = [sg.plan(p, planner="ompl:KPIECE1", seed=sd, max_iterations=400, time_limit=None)
            for sd in (5, 5, 6)]
    (a, b, c) = runs
    assert a.stats["ompl_seed"] == b.stats["ompl_seed"] != c.stats["ompl_seed"]
    np.testing.assert_array_equal(a.plan.controls, b.plan.controls)
    assert a.stats["propagations"] == b.stats["propagations"]
    assert a.stats["nodes"] == b.stats["nodes"]
    assert a.stats["propagations"] != c.stats["propagations"] or \
        not np.array_equal(a.plan.controls, c.plan.controls)


def test_ompl_parameters_pass_by_name_and_unknown_ones_are_named(env4):
    p = env4["single_integrator"]
    r = sg.plan(p, planner="ompl:RRT", seed=2, time_limit=30, goal_bias=0.2, max_steps=3)
    assert r.params["goal_bias"] == 0.2 and r.params["max_steps"] == 3
    assert r.solved
    with pytest.raises(ArgumentError, match="ompl:KPIECE1 has no parameter 'range'") as e:
        sg.plan(p, planner="ompl:KPIECE1", time_limit=1, range=3.0)
    assert e.value.parameter == "range"
    with pytest.raises(sg.errors.ArgumentTypeError, match="goal_bias of ompl:RRT") as e:
        sg.plan(p, planner="ompl:RRT", time_limit=1, goal_bias="high")
    assert e.value.parameter == "goal_bias"
    with pytest.raises(ArgumentError, match="'ompl:FOO'"):
        sg.plan(p, planner="ompl:FOO", time_limit=1)
    with pytest.raises(ArgumentError, match="min_steps must be <= max_steps"):
        sg.plan(p, planner="ompl:RRT", time_limit=1, min_steps=4, max_steps=2)
    with pytest.raises(ArgumentError, match="warm_start is not supported"):
        sg.plan(p, planner="ompl:RRT", time_limit=1, warm_start=np.zeros((2, 2)))


@pytest.mark.parametrize("algorithm", [a for a in so.ALGORITHMS if a not in so.constructible()])
def test_a_planner_the_ompl_package_cannot_build_is_one_clear_error(env4, algorithm):
    with pytest.raises(ArgumentError, match=f"binds ompl.control.{algorithm} without a "
                                            "constructor; use one of"):
        sg.plan(env4["single_integrator"], planner=f"ompl:{algorithm}", time_limit=1)


def test_without_the_extra_importing_symgbt_never_imports_ompl_and_asking_names_it():
    code = ("import sys\n"
            "import symgbt as sg\n"
            "from symgbt.planners import ompl as so\n"
            "assert 'ompl' not in sys.modules\n"
            "sys.modules['ompl'] = None\n"
            "try:\n"
            "    sg.plan(sg.benchmarks.problem('env1'), planner='ompl:RRT', time_limit=1)\n"
            "except sg.errors.MissingExtraError as e:\n"
            "    assert isinstance(e, ImportError) and e.parameter == 'ompl'\n"
            "    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert 'pip install "symgbt[ompl]"' in out
    assert issubclass(MissingExtraError, ImportError)


def test_ompl_benchmark_logs_and_symgbt_sweeps_load_into_one_planner_arena_database(tmp_path):
    """A sweep with OMPL's planners beside symgbt's, its OMPL logs, and a run of
    ompl.tools.Benchmark itself: one database through the package's statistics reader."""
    import sqlite3

    from ompl.tools import readBenchmarkLog

    from symgbt import experiments

    specs = experiments.run_specs(["single_integrator"], ["env1"], ["rrt", "ompl:KPIECE1"],
                                  ["ct"], runs=1, seed=3, time_limit=20.0)
    records = [experiments.run(sp) for sp in specs]
    assert all(r.solved for r in records) and {r.planner for r in records} == \
        {"rrt", "ompl:KPIECE1"}
    ours = experiments.write_ompl_logs(records, tmp_path / "ompl")
    theirs = experiments.ompl_tools_benchmark("env1", "single_integrator", ["RRT"], runs=2,
                                              time_limit=20.0, directory=tmp_path / "ompl")
    text = theirs.read_text()
    assert text.startswith("OMPL version") and "control_RRT" in text
    db = tmp_path / "benchmark.db"
    readBenchmarkLog(str(db), [str(p) for p in ours + [theirs]], False)
    con = sqlite3.connect(db)
    planners = {name for (name,) in con.execute("SELECT name FROM plannerConfigs")}
    assert {"CT-RRT", "CT-OMPL:KPIECE1", "control_RRT"} <= planners
    cols = {row[1] for row in con.execute("PRAGMA table_info(runs)")}
    assert {"propagations", "seconds_per_propagation", "symgbt_cost"} <= cols
    rows = con.execute("SELECT solved, propagations, symgbt_cost FROM runs "
                       "WHERE propagations IS NOT NULL").fetchall()
    assert len(rows) == 2 and all(p > 0 for _, p, _ in rows)
    # a solved run's symgbt cost is its plan's length, finite
    assert all(c < float("inf") for s, _, c in rows if s)


def test_a_temporal_task_plans_through_ompl_with_its_progress_in_the_state():
    """The task's progress rides in OMPL's state: a plan for "visit A by 15 s, B by 40 s,
    never D in the first 25 s" that the model's re-check with the task accepts."""
    from pathlib import Path

    from symgbt.io import load_toml

    p, _ = load_toml(Path(__file__).parent.parent / "examples/problems/inspection.toml")
    r = sg.plan(p, planner="ompl:RRT", seed=11, time_limit=60)
    assert r.status is sg.PlanStatus.SOLVED, r.message
    task = p.task
    b = p.start
    run = _model(p).follow(b.mean, b.Sigma, b.Lambda, r.plan.controls, 0, task,
                           task.start(b.mean, b.Sigma, b.Lambda), 0.0, stop_on_accept=False)
    assert run.failure is None and run.reached and task.accepting(run.progress)
