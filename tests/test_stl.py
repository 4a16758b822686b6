"""Temporal-logic tasks: the formula language, its semantics against an independent monitor
(rtamt), the chance semantics of atoms against closed forms, and plans that keep them."""

import numpy as np
import pytest
import rtamt
from scipy.stats import norm

import symgbt as sg
from symgbt import stl
from symgbt.errors import ArgumentError
from symgbt.montecarlo import clopper_pearson_upper

REGIONS = {"A": sg.Box([5, 35], [12, 45]), "B": sg.Box([40, 5], [48, 12]),
           "D": sg.Box([20, 20], [30, 30])}
SEQUENCE = "F[0,15] A & F[0,40] B & G[0,20] !D"


# --------------------------------------------------------------------------- the language
def test_formulas_parse_with_precedence_and_nesting():
    f = stl.formula("F[5,40] A & G[0,60] !B", REGIONS)
    assert f == stl.And((stl.Eventually(5, 40, stl.Atom("A")),
                         stl.Always(0, 60, stl.Atom("B", False))))
    assert stl.formula("F[0,30] G[0,5] A", REGIONS) == stl.Eventually(
        0, 30, stl.Always(0, 5, stl.Atom("A")))
    assert stl.formula("!D U[0,40] A | B", REGIONS) == stl.Or(
        (stl.Until(0, 40, stl.Atom("D", False), stl.Atom("A")), stl.Atom("B")))
    assert stl.horizon(stl.formula("G[0,60] F[0,20] A", REGIONS)) == 80
    assert [str(a) for a in stl.atoms(stl.formula(SEQUENCE, REGIONS))] == ["A", "B", "!D"]


def test_pending_targets_come_soonest_deadline_first_and_progress_moves_them():
    f = stl.formula("F[0,40] B & F[0,15] A & G[0,20] !D", REGIONS)
    assert stl.pending_targets(f) == ["A", "B"]
    # A reached at t = 0: what remains after one step of 0.5 s asks for B only
    after = stl.progress(f, {stl.Atom("A"): True, stl.Atom("B"): False,
                             stl.Atom("D", False): True}, 0.5)
    assert after == stl.formula("F[0,39.5] B & G[0,19.5] !D", REGIONS)
    assert stl.pending_targets(after) == ["B"]
    slow = stl.stretched(stl.formula("!D U[1,20] A & G[0,20] F[0,12] B", REGIONS), 2.0)
    assert slow == stl.formula("!D U[2,40] A & G[0,40] F[0,24] B", REGIONS)
    assert stl.horizon(slow) == 64
    p = sg.benchmarks.temporal("patrol", time_scale=2.0)
    assert p.task.formula == stl.stretched(sg.benchmarks.temporal("patrol").task.formula, 2.0)


@pytest.mark.parametrize("text, match", [
    ("F[5,40 A", r"at position 1: expected an operator window"),
    ("A & ", r"at position 4: expected a region name.*got the end"),
    ("A B", r"at position 2: expected '&', '\|', 'U\[a,b\]' or the end; got 'B'"),
    ("!(A)", r"at position 1: '!' applies to a region name"),
    ("F[a,3] A", r"at position 2: expected a time in seconds; got 'a'"),
    ("(A & B", r"at position 6: expected '\)'; got the end"),
    ("A % B", r"at position 2: expected a region name"),
    ("", r"at position 0: expected a formula"),
])
def test_parse_errors_name_the_position_and_what_was_expected(text, match):
    with pytest.raises(stl.STLSyntaxError, match=match):
        stl.formula(text, REGIONS)


def test_parse_makes_the_task_and_goal_names_the_problems_goal():
    p = sg.benchmarks.problem("env1")
    task = sg.stl.parse("F[0,15] A & F[0,40] goal", {"A": REGIONS["A"]})
    assert isinstance(task, sg.TemporalTask)
    q = p.replace(task=task)
    assert q.task.regions["goal"] is p.goal and q.task.n_constraints == 2
    r = sg.plan(q, "rrt", "ct", seed=0, max_iterations=4000)
    assert r.solved and [w[0] for w in r.plan.witnesses] == ["A", "goal"]


def test_bad_atoms_and_windows_are_clear_errors():
    with pytest.raises(ArgumentError, match=r"'X' names no region; the regions are \['A'"):
        stl.formula("F[0,5] X", REGIONS)
    with pytest.raises(ArgumentError, match=r"the window \[5,4\] of F is empty"):
        stl.formula("F[5,4] A", REGIONS)
    with pytest.raises(sg.errors.ArgumentTypeError, match="regions must be a non-empty dict"):
        stl.formula("A", {})
    with pytest.raises(sg.errors.ArgumentTypeError, match=r"regions\['A'\] must be a Polytope"):
        sg.TemporalTask("A", {"A": [0, 1]})
    p = sg.benchmarks.problem("env1")
    with pytest.raises(sg.errors.DimensionError, match=r"regions\['C'\] must be a polytope of "
                                                      r"the workspace's dimension 2; got 3"):
        p.replace(task=sg.TemporalTask("F[0,5] C", {"C": sg.Box([0, 0, 0], [1, 1, 1])}))
    with pytest.raises(ArgumentError, match="settings.risk must be 'uniform'"):
        p.replace(task=sg.TemporalTask(SEQUENCE, REGIONS), risk="tight")


# --------------------------------------------------------------------------- semantics
def _rtamt_spec(formula):
    """The formula in rtamt's language over signals ``A``, ``B``, ``D`` (+1 in, −1 out),
    windows in grid steps."""
    def write(f):
        if isinstance(f, stl.Atom):
            return f"({f.name} >= 0)" if f.inside else f"(not({f.name} >= 0))"
        if isinstance(f, stl.And | stl.Or):
            return "(" + (" and " if isinstance(f, stl.And) else " or ").join(
                write(g) for g in f.args) + ")"
        w = f"[{int(f.a)}:{int(f.b)}]"
        if isinstance(f, stl.Eventually):
            return f"(eventually{w}{write(f.arg)})"
        if isinstance(f, stl.Always):
            return f"(always{w}{write(f.arg)})"
        return f"(({write(f.left)}) until{w} ({write(f.right)}))"

    spec = rtamt.StlDiscreteTimeSpecification()
    for name in "ABD":
        spec.declare_var(name, "float")
    spec.spec = write(formula)
    spec.parse()
    return spec


@pytest.mark.parametrize("text", ["F[1,3] A & G[0,4] !B", "F[0,3] G[0,2] A", "G[0,3] F[0,1] A",
                                  "!B U[1,3] A", "(A | B) U[0,2] (D & F[0,1] A)",
                                  "G[0,2] (A | F[1,2] B)"])
def test_monitor_and_progression_agree_with_rtamt(text):
    """On random Boolean signals (step 1 s): symgbt's discrete-time monitor at t = 0, the
    formula progressed instant by instant, and rtamt's discrete-time robustness > 0 agree on
    every signal (rtamt's `until` is strict before its witness, as symgbt's)."""
    f = stl.formula(text, REGIONS)
    rng = np.random.default_rng(1)
    N = 14
    for _ in range(150):
        sig = {k: rng.random(N) < 0.55 for k in "ABD"}
        ours = bool(stl.satisfied(f, {stl.Atom(k): v for k, v in sig.items()}, 1.0)[0])
        g = f
        for j in range(N):
            vals = {stl.Atom(k, pol): bool(sig[k][j]) == pol for k in "ABD" for pol in (True,
                                                                                        False)}
            g = stl.progress(g, vals, 1.0)
        assert (g == stl.TRUE) == ours
        spec = _rtamt_spec(f)
        rob = spec.evaluate({"time": list(range(N)),
                             **{k: [1.0 if b else -1.0 for b in v] for k, v in sig.items()}})
        assert (rob[0][1] > 0) == ours


def test_an_inside_atom_is_the_boole_bound_of_the_region_and_an_outside_atom_its_best_face():
    """At a belief N(p, Γ): "in A" holds iff every face's barrier with δ/F is >= 0, "out of
    A" iff the separating face of largest margin has P(wrong side) <= δ (closed forms)."""
    p = sg.benchmarks.problem("env1").replace(task=sg.TemporalTask(SEQUENCE, REGIONS))
    task = p.task
    M = p.constraints.n_constraints
    assert task.delta == pytest.approx(p.p_safe / (M + 3))
    assert p.quantiles[0] == pytest.approx(norm.ppf(1 - task.delta))
    G = np.diag([0.3, 0.5])
    n = p.system.n_states
    S = np.zeros((n, n))
    S[:2, :2] = G
    lo, hi = REGIONS["A"].lo, REGIONS["A"].hi
    c4 = norm.ppf(1 - task.delta / 4)
    for x in np.linspace(5.0, 12.0, 15):
        for y in (36.0, 40.0, 44.5):
            mean = np.zeros(n)
            mean[:2] = x, y
            vals = task._point_values(mean, S, np.zeros((n, n)))
            sx, sy = np.sqrt(0.3), np.sqrt(0.5)
            inside = (min(x - lo[0], hi[0] - x) >= c4 * sx and
                      min(y - lo[1], hi[1] - y) >= c4 * sy)
            assert vals[stl.Atom("A")] == inside
    # out of D: the face of largest margin
    for x in (14.0, 18.0, 19.5):
        mean = np.zeros(n)
        mean[:2] = x, 25.0
        vals = task._point_values(mean, S, np.zeros((n, n)))
        assert vals[stl.Atom("D", False)] == (20.0 - x >= norm.ppf(1 - task.delta) * sx)


# --------------------------------------------------------------------------- planning
@pytest.fixture(scope="module")
def sequence_problem():
    return sg.benchmarks.problem("env1").replace(task=sg.TemporalTask(SEQUENCE, REGIONS))


@pytest.mark.parametrize("planner, mode", [("rrt", "ct"), ("rrt", "dt"), ("sst", "ct")])
def test_planners_solve_a_sequence_with_deadlines(sequence_problem, planner, mode):
    """A plan visits A by 15 s and B by 40 s, never in D, and lasts the 20 s the G window
    needs; the model's check and the task re-followed from the start accept it, and its
    nominal does what the formula asks."""
    p = sequence_problem
    r = sg.plan(p, planner, mode, seed=0, max_iterations=4000, time_limit=60,
                stop=sg.planners.FirstSolution())
    assert r.solved
    plan = r.plan
    task, b = p.task, p.start
    mdl = sg.models.model(p, mode)
    run = mdl.follow(b.mean, b.Sigma, b.Lambda, plan.controls, task=task,
                     progress=task.start(b.mean, b.Sigma, b.Lambda), stop_on_accept=False)
    assert run.failure is None and task.accepting(run.progress)
    assert plan.belief.times[-1] >= 20.0
    pos = plan.belief.means[:, :2]
    h = plan.belief.times[1] - plan.belief.times[0]
    assert task.satisfied(pos[None], h)[0]


def test_a_temporal_plan_keeps_every_chance_constraint_in_monte_carlo(sequence_problem):
    """1000 rollouts of the true closed loop: at every fine instant the share of rollouts
    that break the world's constraints, the control set or an atom the plan needs then (its
    witnesses, its G window) stays within P_safe (Clopper–Pearson at the worst instant), and
    every witness holds with at least 1 − δ. The whole formula's satisfaction over the run
    is reported beside it; it is not what the guarantee bounds."""
    p = sequence_problem
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=4000)
    N = 1000
    rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=N, seed=0)
    inst = rep.instant_violation_probability
    k = int(round(inst.max() * N))
    assert inst.max() - (clopper_pearson_upper(k, N) - k / N) <= p.p_safe
    assert [w[:2] for w in rep.witnesses] == [("A", (0.0, 15.0)), ("B", (0.0, 40.0))]
    assert rep.witnesses == r.plan.witnesses
    delta = p.task.delta
    for _, (a, b), t in rep.witnesses:
        assert a <= t <= b
        i = int(round(t / (r.plan.system.dt / rep.fine_steps)))
        k = int(round(rep.task_violation_probability[i] * N))
        assert k / N - (clopper_pearson_upper(k, N) - k / N) <= delta
    # the needed atoms are checked where the plan needs them: before 20 s (the G window)
    # and at the witnesses, nowhere after the plan's last requirement
    assert 0.0 <= rep.task_satisfaction_probability <= 1.0
    assert np.all(inst >= rep.violation_probability - 1e-12)


@pytest.mark.parametrize("allocation", ["fixed", "optimal"])
def test_refinement_keeps_the_task(allocation):
    """A refined plan is accepted by its model with the task; with the optimal allocation
    the world's constraints share only what the task's atoms leave of P_safe at every
    interval (P_safe M / (M + K)), so that Boole over both stays within P_safe."""
    p = sg.benchmarks.temporal("reach_and_stay")
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=4000)
    ref = sg.refine(p, r, max_iterations=4 if allocation == "fixed" else 30,
                    allocation=allocation)
    assert ref.cost < ref.history[0]
    task, b = p.task, p.start
    mdl = sg.models.model(p, "ct", settings=ref.plan.settings)
    run = mdl.follow(b.mean, b.Sigma, b.Lambda, ref.plan.controls, task=task,
                     progress=task.start(b.mean, b.Sigma, b.Lambda), stop_on_accept=False)
    assert run.failure is None and task.accepting(run.progress)
    if allocation == "optimal":
        M, K = p.n_constraints, task.n_constraints
        assert p.constraint_budget == pytest.approx(p.p_safe * M / (M + K), rel=1e-12)
        assert ref.allocation.sum(axis=1).max() <= p.constraint_budget * (1 + 1e-9)
        assert ref.allocation.sum(axis=1).max() + K * task.delta <= p.p_safe * (1 + 1e-9)


def test_a_task_round_trips_through_plain_data(sequence_problem):
    d = sg.io.problem_to_dict(sequence_problem)
    back = sg.io.problem_from_dict(d)
    assert isinstance(back.task, sg.TemporalTask) and back.task.text == SEQUENCE
    assert back.task.delta == sequence_problem.task.delta
    np.testing.assert_array_equal(back.quantiles, sequence_problem.quantiles)


@pytest.mark.parametrize("mode", ["ct", "dt"])
def test_a_nonlinear_robot_plans_a_temporal_task(mode):
    """The unicycle keeps out of the band W until it has taken the sample in B, then reaches
    the charger C: its plan is accepted by its own model re-followed with the task, its
    nominal does what the formula asks, and the atoms it needs hold on its linearised
    belief at every instant they are needed."""
    p = sg.benchmarks.temporal("until", system="unicycle")
    r = sg.plan(p, "rrt", mode, seed=0, max_iterations=4000, time_limit=120)
    assert r.solved
    task, b = p.task, p.start
    mdl = sg.models.model(p, mode)
    run = mdl.follow(b.mean, b.Sigma, b.Lambda, r.plan.controls, task=task,
                     progress=task.start(b.mean, b.Sigma, b.Lambda), stop_on_accept=False)
    assert run.failure is None and task.accepting(run.progress)
    signals, h = task.plan_signals(mdl, r.plan)
    needed, witnesses, _ = task.requirements(mdl, r.plan)
    assert [w for w, _, _ in witnesses] == ["B", "C"]
    assert all(signals[a][j] for j, atoms in needed.items() for a in atoms)
    dense = mdl.dense_means(r.plan)[:, :2]
    assert task.satisfied(dense[None], p.system.dt / r.plan.substeps)[0]


# --------------------------------------------------------------------------- files, command
EXAMPLE = sg.benchmarks.__file__.replace("symgbt/benchmarks.py", "examples/problems/"
                                                                  "inspection.toml")


def _with(tmp_path, old, new):
    text = open(EXAMPLE).read()
    assert old in text
    f = tmp_path / "task.toml"
    f.write_text(text.replace(old, new))
    return f


def test_a_problem_file_takes_a_task_over_its_regions():
    p, _ = sg.io.load_toml(EXAMPLE)
    assert isinstance(p.task, sg.TemporalTask) and p.task.text == SEQUENCE.replace("20", "25")
    assert sorted(p.task.regions) == ["A", "B", "D"]


@pytest.mark.parametrize("old, new, key, match", [
    ('task = "F[0,15] A', 'task = 3\n#', "task", "must be a formula as a string"),
    ('task = "F[0,15] A', 'task = "F[0,15] X', "task", "'X' names no region"),
    ('task = "F[0,15] A', 'task = "F[0,15 A', "task", "at position 4: expected a time"),
    ("[regions.A]\nlo = [5.0, 35.0]", "[regions.A]\nlo = [5.0, true]", "regions.A.lo",
     "must be a number"),
    ('task = "F[0,15] A & F[0,40] B & G[0,25] !D"', "", "regions", "given without a task"),
])
def test_problem_file_task_errors_name_their_key(tmp_path, old, new, key, match):
    with pytest.raises(sg.errors.ProblemFileError, match=match) as exc:
        sg.io.load_toml(_with(tmp_path, old, new))
    assert exc.value.parameter == key


def test_the_command_line_plans_a_task_and_refuses_half_of_one(tmp_path, capsys,
                                                               monkeypatch):
    from symgbt.cli import main

    regions = tmp_path / "regions.toml"
    regions.write_text("".join(f"[{k}]\nlo = {list(map(float, r.lo))}\nhi = "
                               f"{list(map(float, r.hi))}\n" for k, r in REGIONS.items()))
    monkeypatch.chdir(tmp_path)
    assert main(["plan", "--env", "env1", "--task", SEQUENCE, "--regions", str(regions),
                 "--max-iterations", "4000", "--out", "o"]) == 0
    res = sg.PlanResult.load(tmp_path / "o" / "plan.json")
    assert res.solved and isinstance(res.problem.task, sg.TemporalTask)
    assert (tmp_path / "o" / "plan.png").stat().st_size > 10000
    capsys.readouterr()
    assert main(["plan", "--env", "env1", "--task", SEQUENCE, "--out", "o"]) == 2
    assert "--task and --regions go together" in capsys.readouterr().err


def test_dt_plans_miss_a_task_between_measurements_ct_plans_do_not():
    """A 2-wide strip S across the way to B: the DT plan of seed 2 jumps it between two
    measurement times (its atoms are checked there only) and the rollouts are inside S at
    that instant; the CT plan of the same seed keeps every instant within P_safe."""
    p = sg.benchmarks.problem("env1").replace(task=sg.TemporalTask(
        "F[0,20] B & G[0,20] !S", {"S": sg.Box([24, 0], [26, 12]),
                                   "B": sg.Box([40, 5], [48, 12])}))
    N = 500
    worst = {}
    for mode in ("ct", "dt"):
        r = sg.plan(p, "rrt", mode, seed=2, max_iterations=20000, time_limit=120)
        assert r.solved
        rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=N, seed=0)
        k = int(round(rep.instant_violation_probability.max() * N))
        worst[mode] = (k / N - (clopper_pearson_upper(k, N) - k / N), clopper_pearson_upper(k, N))
    assert worst["ct"][0] <= p.p_safe
    assert worst["dt"][0] > p.p_safe


def test_a_plan_records_its_witnesses_and_keeps_them_when_saved(sequence_problem, tmp_path):
    p = sequence_problem
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=4000)
    w = r.plan.witnesses
    assert [x[0] for x in w] == ["A", "B"] and all(a <= t <= b for _, (a, b), t in w)
    # at each witness the plan's belief puts at least 1 − δ/F on every face of the region
    for name, _, t in w:
        j = int(round(t / (p.system.dt / r.plan.substeps)))
        b = r.plan.belief[j]
        assert p.task._point_values(b.mean, b.Sigma, b.Lambda)[stl.Atom(name)]
    r.save(tmp_path / "plan.json")
    assert sg.PlanResult.load(tmp_path / "plan.json").plan.witnesses == w


def test_a_temporal_problem_needs_no_goal(tmp_path):
    base = sg.benchmarks.problem("env1")
    p = base.replace(goal=None, task=sg.stl.parse("F[0,20] G[0,5] C", {
        "C": sg.benchmarks.temporal("reach_and_stay").task.regions["C"]}))
    assert p.goal is None and p.goal_test is None
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=4000)
    assert r.solved and r.plan.witnesses[0][0] == "G[0,5] C"
    back = sg.io.problem_from_dict(sg.io.problem_to_dict(p))
    assert back.goal is None and back.task.text == p.task.text
    with pytest.raises(sg.errors.ArgumentTypeError, match="goal must be a Polytope"):
        base.replace(goal=None)
    with pytest.raises(ArgumentError, match="task names 'goal'.*has none"):
        base.replace(goal=None, task=sg.stl.parse("F[0,20] goal", {"C": REGIONS["A"]}))
    f = _with(tmp_path, "[goal]                 # not asked by the task; kept for the "
                        "problem's checks\nlo = [42.0, 42.0]\nhi = [48.0, 48.0]\n", "")
    assert sg.io.load_toml(f)[0].goal is None


# --------------------------------------------------------------------------- the baseline
def _mean_signals(task, positions, margin=0.0):
    """Each atom's value on the mean at the grid instants (the baseline's semantics)."""
    out = {}
    for a in set(stl.atoms(task.formula)):
        H, g = task.regions[a.name].unit_faces
        e = positions @ H.T - g
        out[stl.Atom(a.name)] = np.all(e <= -margin + 1e-7, axis=1) if a.inside else \
            ~np.any(e >= margin - 1e-7, axis=1)
    return out


def test_the_deterministic_baseline_finds_the_l1_shortest_mean_path():
    """F[0,1] A from (5, 5) to the box A = [8, 10] x [8, 12]: two intervals of Δt = 0.5 at
    up to 10 a component, so the shortest L1 path of the mean is the L1 distance 6."""
    p = sg.benchmarks.problem("env1").replace(
        task=sg.TemporalTask("F[0,1] A", {"A": sg.Box([8, 8], [10, 12])}))
    r = sg.baselines.stl_milp(p)
    assert r.solved and r.planner == "stl-milp" and r.plan.n_intervals == 2
    assert r.stats["objective"] == pytest.approx(6.0, abs=1e-6)
    assert r.cost == pytest.approx(r.plan.length(), rel=1e-12) and r.cost >= np.sqrt(18) - 1e-9
    end = r.plan.belief.means[-1, :2]
    assert np.all(end >= [8 - 1e-6, 8 - 1e-6])
    # out of reach in 1 s: the program is infeasible and says so
    far = p.replace(task=sg.TemporalTask("F[0,1] A", {"A": sg.Box([30, 40], [35, 45])}))
    r = sg.baselines.stl_milp(far)
    assert r.status is sg.PlanStatus.INFEASIBLE and r.plan is None and "infeasible" in r.message


@pytest.mark.parametrize("dense, margin", [(False, 0.0), (True, 1.0)])
def test_baseline_plans_satisfy_the_formula_at_the_mean_not_the_chance_constraints(dense,
                                                                                    margin):
    """Reach-and-stay on env1 (the benchmark's task; with every grid point, a short one):
    the baseline's mean satisfies the formula on its grid (by ``margin``), keeps out of the
    obstacle there and within the control bounds; the chance semantics reject the plan (its
    mean on a region's boundary), and Monte Carlo of the same closed loop shows the whole
    formula failing in most runs at margin 0."""
    p = sg.benchmarks.temporal("reach_and_stay")
    if dense:
        p = p.replace(task=sg.TemporalTask("F[0,4] G[0,2] C", {"C": sg.Box([12, 4],
                                                                          [18, 10])}))
    r = sg.baselines.stl_milp(p, dense=dense, margin=margin, time_limit=300)
    assert r.solved
    plan, task = r.plan, p.task
    P = p.substeps if dense else 1
    step = p.substeps // P
    pos = plan.belief.means[::step, :2]
    h = p.system.dt / P
    assert len(pos) == plan.n_intervals * P + 1
    assert plan.duration >= stl.horizon(task.formula) - 1e-9
    assert stl.satisfied(task.formula, _mean_signals(task, pos, margin - 1e-5), h)[0]
    assert np.all(p.obstacles[0].signed_distance(pos) >= margin - 1e-5)
    assert np.all(np.abs(plan.controls) <= 10 + 1e-6)
    b = p.start
    run = sg.models.model(p, "ct").follow(b.mean, b.Sigma, b.Lambda, plan.controls, task=task,
                                          progress=task.start(b.mean, b.Sigma, b.Lambda),
                                          stop_on_accept=False)
    assert run.failure is not None or not task.accepting(run.progress)
    assert plan.witnesses == []
    if margin == 0.0:
        rep = sg.montecarlo.evaluate(p, plan, n_rollouts=200, seed=0)
        # the mean stays on C's boundary for 5 s: each instant there is about a coin toss
        assert rep.task_satisfaction_probability < 0.5


def test_the_baseline_refuses_what_it_cannot_plan():
    p = sg.benchmarks.problem("env1")
    with pytest.raises(sg.errors.ArgumentTypeError, match="problem.task must be a TemporalTask"):
        sg.baselines.stl_milp(p)
    t = sg.benchmarks.temporal("reach_and_stay")
    with pytest.raises(ArgumentError, match="margin must be a finite number >= 0; got -1"):
        sg.baselines.stl_milp(t, margin=-1)
    with pytest.raises(ArgumentError, match="time_limit"):
        sg.baselines.stl_milp(t, time_limit=0)
    with pytest.raises(ArgumentError, match="linear system"):
        sg.baselines.stl_milp(sg.benchmarks.temporal("reach_and_stay", system="unicycle"))


def test_a_temporal_task_with_sensing_regions():
    """The detour scene, measured only in its lit regions: take the sample in S, in the dark
    before the wall, within 20 s, then the goal within 40 s. The plan is accepted by its
    model re-followed with the task, its schedule is the sensing model's (with unmeasured
    intervals: it went into the dark), and 500 rollouts keep every instant within P_safe
    (Clopper–Pearson at the worst instant)."""
    p = sg.benchmarks.detour()
    p = p.replace(task=sg.TemporalTask("F[0,20] S & F[0,40] goal",
                                       {"S": sg.Box([20.5, 2], [24.5, 26])}))
    r = sg.plan(p, "rrt", "ct", seed=3, time_limit=30, stop=sg.planners.FirstSolution())
    assert r.solved
    task, b = p.task, p.start
    mdl = sg.models.model(p, "ct")
    run = mdl.follow(b.mean, b.Sigma, b.Lambda, r.plan.controls, task=task,
                     progress=task.start(b.mean, b.Sigma, b.Lambda), stop_on_accept=False)
    assert run.failure is None and task.accepting(run.progress)
    np.testing.assert_array_equal(r.plan.schedule.measured,
                                  mdl.schedule(r.plan.controls).measured)
    assert not r.plan.schedule.measured.all()
    assert [w for w, _, _ in r.plan.witnesses] == ["S", "goal"]
    N = 500
    rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=N, seed=0)
    inst = rep.instant_violation_probability
    k = int(round(inst.max() * N))
    assert inst.max() - (clopper_pearson_upper(k, N) - k / N) <= p.p_safe
