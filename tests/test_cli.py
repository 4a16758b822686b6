import json
import re
from concurrent.futures import ThreadPoolExecutor

import pytest

import symgbt as sg
from symgbt import benchmarks, experiments
from symgbt.cli import main
from symgbt.errors import ProblemFileError
from symgbt.io import load_toml, problem_to_dict

PNG = b"\x89PNG\r\n\x1a\n"


def test_plan_validate_plot(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["plan", "--env", "env1", "--planner", "rrt", "--mode", "ct", "--seed", "1",
                 "--max-iterations", "20000", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "CT-RRT on env1 single_integrator: solved" in text
    for name in ("plan.json", "plan.npz", "plan.png"):
        assert (out / name).exists()
    assert (out / "plan.png").read_bytes()[:8] == PNG
    res = sg.PlanResult.load(out / "plan.json")
    assert res.solved
    assert problem_to_dict(res.problem) == problem_to_dict(benchmarks.problem("env1"))
    # the saved plan re-validated
    assert main(["validate", str(out / "plan.json"), "--rollouts", "1200", "--seed", "2"]) == 0
    captured = capsys.readouterr()
    text = captured.out
    assert "1200 rollouts of the CT plan" in text and "chance constraint held" in text
    assert "1200/1200" in captured.err and "rollouts/s" in captured.err  # the tqdm bar
    rep = json.loads((out / "validation.json").read_text())
    assert rep["n_rollouts"] == 1200 and rep["chance_constraint_satisfied"]
    assert (out / "validation.png").read_bytes()[:8] == PNG
    assert main(["plot", str(out / "plan.json"), "--out", str(tmp_path / "again.png")]) == 0
    assert (tmp_path / "again.png").read_bytes()[:8] == PNG
    # flown on the true system, a box revealed across its path, replanning
    box = sg.benchmarks.blocking_box(res.plan)
    t = 0.25 * res.plan.duration
    assert main(["execute", str(out / "plan.json"), "--replan", "--runs", "10", "--reveal",
                 str(t), *map(str, box.lo), *map(str, box.hi)]) == 0
    text = capsys.readouterr().out
    assert "10 runs with replanning" in text and "wrote" in text
    runs = json.loads((out / "runs.json").read_text())
    assert runs["n_runs"] == 10 and runs["revealed_collision_probability"] == 0.0
    assert runs["reasons"]["revealed"] >= 10
    assert (out / "run.png").read_bytes()[:8] == PNG


def test_an_anytime_plan_shows_its_progress(tmp_path, capsys):
    assert main(["plan", "--env", "env1", "--planner", "rrbt", "--seed", "0", "--time-limit",
                 "1.5", "--out", str(tmp_path / "rrbt")]) == 0
    captured = capsys.readouterr()
    assert "CT-RRBT on env1 single_integrator: solved" in captured.out
    assert "/1.5 [" in captured.err and "iterations" in captured.err and "best" in captured.err
    assert (tmp_path / "rrbt" / "plan.png").read_bytes()[:8] == PNG


def test_plan_refined_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "refined"
    assert main(["plan", "--env", "env6", "--planner", "rrt", "--seed", "2", "--max-iterations",
                 "20000", "--refine-allocation", "optimal", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "refined from" in text
    res = sg.PlanResult.load(out / "plan.json")
    # the problem is the one asked; the plan says how it was checked
    assert res.solved and res.params["refine"] and res.plan.settings.risk == "tight"
    assert res.problem.risk == "uniform"
    assert res.cost < res.stats["unrefined_cost"]
    assert res.cost == pytest.approx(res.plan.length(), rel=1e-9)


def test_plan_options_and_a_problem_file(tmp_path, capsys):
    out = tmp_path / "dense"
    assert main(["plan", "--env", "env4", "--system", "double_integrator", "--planner", "sst",
                 "--mode", "dt", "--max-iterations", "2000", "--check", "dense", "--risk",
                 "tight", "--out", str(out)]) == 0
    res = sg.PlanResult.load(out / "plan.json")
    assert res.mode == "dt" and res.planner == "sst"
    assert res.problem.check == "dense" and res.problem.risk == "tight"
    capsys.readouterr()
    ex = benchmarks.__file__.replace("symgbt/benchmarks.py", "examples/problems/offset_walls.toml")
    assert main(["plan", "--problem", ex, "--max-iterations", "20000", "--out",
                 str(tmp_path / "toml")]) == 0
    assert "on offset_walls: solved" in capsys.readouterr().out


def test_envs_lists_the_suite(capsys):
    assert main(["envs"]) == 0
    text = capsys.readouterr().out
    for name in benchmarks.names():
        assert f"{name}: " in text
    assert "[26.5, 50]×[22, 28]" in text
    for name in benchmarks.scene_names():
        assert f"{name}: " in text
    assert "R = 0.1² I in [50, 100]×[0, 30]" in text


def test_plan_a_gbt_scene_and_a_sensing_file(tmp_path, capsys):
    out = tmp_path / "scene"
    assert main(["plan", "--env", "gbt-block", "--seed", "0", "--out", str(out)]) == 0
    assert "CT-RRT on gbt-block: solved" in capsys.readouterr().out
    res = sg.PlanResult.load(out / "plan.json")
    assert res.params["max_steps"] == 20 and res.problem.sensing is not None
    assert len(res.plan.measured) == res.plan.n_intervals
    assert main(["validate", str(out / "plan.json"), "--rollouts", "200"]) == 0
    ex = benchmarks.__file__.replace("symgbt/benchmarks.py", "examples/problems/detour.toml")
    assert main(["plan", "--problem", ex, "--out", str(tmp_path / "detour")]) == 0
    res = sg.PlanResult.load(tmp_path / "detour" / "plan.json")
    assert res.solved and not res.plan.measured.all()


def test_malformed_problem_files_name_the_key(tmp_path, capsys):
    good = (benchmarks.__file__.replace("symgbt/benchmarks.py",
                                        "examples/problems/offset_walls.toml"))
    text = open(good).read()
    cases = {
        "hi = [50.0, 33.0]\n": ("", "'obstacles[1].hi': missing"),
        'kind = "double_integrator"': ('kind = "bicycle"', "'system.kind'"),
        "p_safe = 0.1": ("p_safe = 1.5", "'p_safe'"),
        "mean = [5.0, 5.0, 0.0, 0.0]": ("mean = [20.0, 16.0, 0.0, 0.0]", "'start'"),
        'risk = "uniform"': ('risk = "greedy"', "'settings.risk'"),
        "# A user problem": ("colour = 3\n# A user problem", "'colour': unknown key"),
        "[velocity_bounds]\n": ("[velocity_bounds]\nmid = 1\n",
                                "'velocity_bounds.mid': unknown key"),
    }
    for old, (new, key) in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace(old, new, 1))
        with pytest.raises(ProblemFileError, match=re.escape(key)):
            load_toml(bad)
        assert main(["plan", "--problem", str(bad), "--out", str(tmp_path / "x")]) == 2
        assert key.split(":")[0] in capsys.readouterr().err
    bad.write_text("p_safe = [")
    with pytest.raises(ProblemFileError, match="not valid TOML"):
        load_toml(bad)


def test_bench_on_a_process_pool(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--systems", "single_integrator", "--envs", "env1", "--planners",
                 "rrt", "sst", "--modes", "ct", "--runs", "2", "--workers", "2",
                 "--sst-time", "0.2", "--validate", "100", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "4/4" in captured.err and "runs/s" in captured.err  # tqdm's progress bar
    lines = (out / "runs.jsonl").read_text().splitlines()
    assert len(lines) == 4
    recs = [json.loads(x) for x in lines]
    assert {r["planner"] for r in recs} == {"rrt", "sst"} and all(r["solved"] for r in recs)
    assert len({r["seed"] for r in recs}) == 2  # run i of every cell shares seed i
    md = (out / "table1.md").read_text()
    assert "CT-RRT" in md and "CC held (III)" in md
    assert (out / "runs.csv").read_text().count("\n") == 5
    for name in ("bars_time.png", "bars_cost.png"):
        assert (out / name).read_bytes()[:8] == PNG


def test_bench_on_a_dask_local_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        assert main(["bench", "--systems", "single_integrator", "--envs", "env1", "env2",
                     "--planners", "rrt", "--modes", "ct", "dt", "--runs", "1",
                     "--scheduler", cluster.scheduler_address, "--out", str(out)]) == 0
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    assert len(recs) == 4 and all(r["solved"] for r in recs)
    assert all(r["version"] == sg.__version__ and r["host"] for r in recs)


def test_an_interrupted_sweep_keeps_its_records(tmp_path):
    specs = experiments.run_specs(["single_integrator"], ["env1"], ["rrt"], ["ct", "dt"], runs=2)
    path = tmp_path / "runs.jsonl"

    def stop_after_first(done, total, record):
        raise KeyboardInterrupt

    with ThreadPoolExecutor(1) as pool, pytest.raises(KeyboardInterrupt):
        experiments.sweep(specs, out=path, executor=pool, progress=stop_after_first)
    assert len(path.read_text().splitlines()) == 1


def test_run_specs_validate_their_arguments():
    with pytest.raises(ValueError, match="planners must be among"):
        experiments.run_specs(planners=["prm"])
    with pytest.raises(ValueError, match="modes must be among"):
        experiments.run_specs(modes=["hybrid"])
    with pytest.raises(ValueError, match="name must be one of"):
        experiments.run_specs(envs=["env9"])
    specs = experiments.run_specs(runs=3)
    assert len(specs) == 2 * 6 * 2 * 2 * 3
    assert specs[0].time_limit == 30.0 and specs[-1].time_limit == 60.0


def test_every_failure_is_one_line_and_status_2(tmp_path, capsys, monkeypatch):
    """A compiler that fails, a missing file, a time limit of 0: one line, exit 2."""
    monkeypatch.setenv("SYMGBT_CACHE_DIR", str(tmp_path / "fresh-cache"))
    monkeypatch.setenv("CC", "/bin/false")
    assert main(["plan", "--env", "env1", "--max-iterations", "5", "--out",
                 str(tmp_path / "cc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compiling the interval kernel with '/bin/false' failed" in err
    assert "Traceback" not in err
    monkeypatch.delenv("CC")
    assert main(["validate", str(tmp_path / "missing.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.json" in err
    with pytest.raises(SystemExit) as exc:          # argparse: one line, status 2
        main(["plan", "--env", "env1", "--time-limit", "0", "--out", str(tmp_path / "t0")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert "argument --time-limit: expected a number > 0; got '0'" in err
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["plot", str(bad)]) == 2
    assert "saved PlanResult" in capsys.readouterr().err


def test_a_goal_too_small_for_the_spread_is_reported_by_key(tmp_path, capsys):
    ex = benchmarks.__file__.replace("symgbt/benchmarks.py", "examples/problems/offset_walls.toml")
    text = open(ex).read()
    old = "[goal]\nlo = [42.0, 42.0]\nhi = [48.0, 48.0]"
    assert old in text
    src = tmp_path / "small_goal.toml"
    src.write_text(text.replace(old, "[goal]\nlo = [44.0, 44.0]\nhi = [44.5, 44.5]"))
    with pytest.raises(ProblemFileError, match="key 'goal': goal must be large enough") as exc:
        load_toml(src)
    assert exc.value.parameter == "goal"
    assert main(["plan", "--problem", str(src), "--out", str(tmp_path / "x")]) == 2
    assert "'goal'" in capsys.readouterr().err


def test_bench_writes_ompl_logs_that_parse_into_the_database(tmp_path, capsys):
    from _ompl import read_logs

    out = tmp_path / "bench"
    assert main(["bench", "--systems", "single_integrator", "--envs", "env1", "--planners",
                 "rrt", "sst", "rrbt", "--modes", "ct", "--runs", "2", "--workers", "2",
                 "--sst-time", "0.3", "--validate", "50", "--format", "tables", "ompl",
                 "--out", str(out)]) == 0
    assert "Planner Arena" in capsys.readouterr().out
    log = out / "ompl" / "env1_single_integrator.log"
    recs = [json.loads(x) for x in (out / "runs.jsonl").read_text().splitlines()]
    conn = read_logs(str(tmp_path / "benchmark.db"), [log])
    c = conn.cursor()
    (name, runcount, version, timelimit), = c.execute(
        "SELECT name, runcount, version, timelimit FROM experiments").fetchall()
    assert name == "env1_single_integrator" and runcount == 2
    assert version == f"symgbt {sg.__version__}" and timelimit == 30.0
    assert c.execute("SELECT p_safe FROM experiments").fetchone()[0] == pytest.approx(0.1)
    configs = dict(c.execute("SELECT name, id FROM plannerConfigs").fetchall())
    assert set(configs) == {"CT-RRT", "CT-SST", "CT-RRBT"}
    settings = c.execute("SELECT settings FROM plannerConfigs WHERE name='CT-RRBT'").fetchone()
    assert "max_neighbors = 4" in settings[0] and "mode = ct" in settings[0]
    # one row per run, with OMPL's properties and symgbt's
    rows = c.execute("SELECT plannerid, seed, time, solved, status, best_cost, iterations, "
                     "graph_states, time_to_first_solution, mc_success, "
                     "max_violation_probability, chance_constraint_held FROM runs").fetchall()
    assert len(rows) == len(recs) == 6
    names = {v: k for k, v in configs.items()}
    by_run = {(r["mode"].upper() + "-" + r["planner"].upper(), r["seed"]): r for r in recs}
    statuses = dict(c.execute("SELECT value, description FROM enums WHERE name='status'"))
    assert statuses[0] == "solved" and len(statuses) == len(sg.PlanStatus)
    for pid, seed, t, solved, status, cost, it, states, first, mc, maxp, held in rows:
        r = by_run[(names[pid], seed)]
        assert t == pytest.approx(r["elapsed"]) and solved == 1 and statuses[status] == "solved"
        assert cost == pytest.approx(r["cost"]) and it == r["iterations"]
        assert states == r["nodes"] and first == pytest.approx(r["time_to_first_solution"])
        assert mc == pytest.approx(r["success"]) and maxp == pytest.approx(r["max_violation"])
        assert held == int(r["satisfied"])
    # progress (best cost against time) for the anytime planners only
    prog = c.execute("SELECT runs.plannerid, progress.runid, progress.time, progress.best_cost "
                     "FROM progress JOIN runs ON runs.id = progress.runid").fetchall()
    assert {names[p] for p, *_ in prog} == {"CT-SST", "CT-RRBT"}
    for run_id in {r for _, r, _, _ in prog}:
        series = sorted((t, b) for _, r, t, b in prog if r == run_id)
        costs = [b for _, b in series if b is not None]
        assert costs == sorted(costs, reverse=True)    # the best cost never rises
        final = c.execute("SELECT best_cost FROM runs WHERE id=?", (run_id,)).fetchone()[0]
        assert costs[-1] == pytest.approx(final)


def test_a_scene_runs_once_with_its_own_system():
    specs = experiments.run_specs(envs=["env1", "gbt-narrow"], planners=["rrbt"],
                                  modes=["ct"], runs=2)
    cells = [(s.env, s.system) for s in specs]
    assert cells.count(("gbt-narrow", "single_integrator")) == 2
    assert ("gbt-narrow", "double_integrator") not in cells
    assert cells.count(("env1", "double_integrator")) == 2


def test_plan_a_nonlinear_robot_from_the_command_line_and_a_file(tmp_path, capsys,
                                                                 monkeypatch):
    assert main(["plan", "--env", "env1", "--system", "unicycle", "--planner", "rrt",
                 "--seed", "2", "--out", str(tmp_path / "a")]) == 0
    res = sg.PlanResult.load(tmp_path / "a" / "plan.json")
    assert res.solved and res.problem.system.name == "unicycle"
    assert res.plan.gains.shape == (res.plan.n_intervals, 2, 3)
    assert (tmp_path / "a" / "plan.png").stat().st_size > 1000
    assert main(["validate", str(tmp_path / "a" / "plan.json"), "--rollouts", "300"]) == 0
    # a TOML file: a built-in robot by kind ...
    good = benchmarks.__file__.replace("symgbt/benchmarks.py",
                                       "examples/problems/unicycle_walls.toml")
    problem, settings = load_toml(good)
    assert problem.system == sg.unicycle()
    assert settings["name"] == "rrt"
    # ... and any system by an entry point, its arguments in [system.args]
    (tmp_path / "myrobots.py").write_text(
        "import symgbt as sg\n\ndef slow_car(wheelbase):\n"
        "    return sg.kinematic_car(wheelbase=wheelbase)\n\ndef not_a_system():\n"
        "    return 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    text = open(good).read()
    entry = text.replace('kind = "unicycle"\ndt = 0.5\nprocess_noise = [0.1, 0.1, 0.01]\n'
                         'measurement_noise = [0.1, 0.1, 0.01]\n',
                         'entry = "myrobots:slow_car"\n[system.args]\nwheelbase = 3.0\n')
    (tmp_path / "entry.toml").write_text(entry)
    problem, _ = load_toml(tmp_path / "entry.toml")
    assert problem.system == sg.kinematic_car(wheelbase=3.0)
    for new, key in (('entry = "myrobots:not_a_system"', "'system.entry'"),
                     ('entry = "myrobots:missing"', "'system.entry'"),
                     ('entry = "nomodule"', "'system.entry'")):
        (tmp_path / "bad.toml").write_text(entry.replace('entry = "myrobots:slow_car"', new))
        with pytest.raises(ProblemFileError, match=re.escape(key)):
            load_toml(tmp_path / "bad.toml")
    (tmp_path / "bad.toml").write_text(text.replace('dt = 0.5\n', 'dt = 0.5\nwheels = 4\n'))
    with pytest.raises(ProblemFileError, match=re.escape("'system.wheels'")):
        load_toml(tmp_path / "bad.toml")


def test_a_benchmark_record_names_its_processor(tmp_path, monkeypatch):
    """``machine()`` reads the processor from the system's description of its first core."""
    from symgbt import _ompl_logs
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU\ncpu family\t: 26\nmodel\t\t: 2\n"
                    "cpu MHz\t\t: 2596.1\nflags\t\t: fpu avx2 fma\n\nprocessor\t: 1\n"
                    "model name\t: Other\nflags\t\t: avx512f\n")
    real = _ompl_logs.Path
    monkeypatch.setattr(_ompl_logs, "Path",
                        lambda p: real(info) if p == "/proc/cpuinfo" else real(p))
    assert experiments.machine()["processor"] == {
        "name": "Some CPU", "family": "26", "model": "2", "mhz": "2596.1",
        "vector": ["avx2", "fma"]}
    monkeypatch.setattr(_ompl_logs, "Path", lambda p: real(tmp_path / "none"))
    assert experiments.machine()["processor"] == {}
