"""Bad input by class: every failure is a clear error that names the user's argument.

Shapes, NaN/inf, types and ranges through the Python API (property tests); files (saved
results, problem files); the command line (run as a subprocess: exit 2, one line, no
traceback); the kernel cache's faults; interrupts of `plan` and `bench`.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import symgbt as sg
from symgbt.cli import main
from symgbt.constraints import Constraints
from symgbt.errors import SymgbtError

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "problems" / "offset_walls.toml"


def raises_about(parameter, fn, *args, **kwargs):
    """``fn`` raises a SymgbtError about ``parameter`` whose message starts with it."""
    with pytest.raises(SymgbtError) as exc:
        fn(*args, **kwargs)
    assert exc.value.parameter == parameter, (parameter, str(exc.value))
    assert str(exc.value).startswith(parameter), (parameter, str(exc.value))
    return str(exc.value)


def system_args():
    return dict(A=np.zeros((2, 2)), B=np.eye(2), G=np.eye(2), Q=0.1 * np.eye(2), C=np.eye(2),
                R=0.1 * np.eye(2), dt=0.5)


def problem_args(**changes):
    args = dict(system=sg.single_integrator(),
                start=sg.GaussianBelief([5.0, 5.0], 0.1 * np.eye(2)),
                obstacles=[sg.Box([17, 17], [33, 33])], goal=sg.Box([42, 42], [48, 48]),
                bounds=sg.Box([0, 0], [50, 50]), control_bounds=sg.Box([-10, -10], [10, 10]),
                p_safe=0.1)
    args.update(changes)
    return args


# --------------------------------------------------------------------------- arrays
BAD_VALUES = st.sampled_from([np.nan, np.inf, -np.inf])


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["A", "B", "G", "Q", "C", "R"]), st.integers(0, 3), BAD_VALUES,
       st.integers(0, 3))
def test_a_non_finite_matrix_entry_is_named(name, i, bad, j):
    args = system_args()
    M = np.array(args[name], dtype=float)
    M[i % M.shape[0], j % M.shape[1]] = bad
    msg = raises_about(name, sg.LinearSystem, **{**args, name: M})
    assert "must be finite" in msg or "must be symmetric" in msg


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["A", "B", "G", "C"]), st.integers(1, 4), st.integers(1, 4))
def test_a_matrix_of_the_wrong_shape_is_named(name, r, c):
    args = system_args()
    shape = np.shape(args[name])
    if (r, c) == shape or (name == "B" and r == 2) or (name == "G" and r == 2) \
            or (name == "C" and c == 2) or (name == "A" and r == c):
        return  # a shape that fits (or an A that is square but mismatches later)
    msg = raises_about(name, sg.LinearSystem, **{**args, name: np.ones((r, c))})
    assert "shape" in msg


@pytest.mark.parametrize("name, value", [("A", np.zeros((0, 0))), ("B", np.zeros((2, 0))),
                                         ("C", np.zeros((0, 2))), ("G", np.zeros((2, 0)))])
def test_an_empty_system_is_named(name, value):
    args = system_args()
    if name == "G":
        args["Q"] = np.zeros((0, 0))
    raises_about(name, sg.LinearSystem, **{**args, name: value})


@settings(max_examples=30, deadline=None)
@given(st.one_of(st.text(max_size=3), st.none(), st.dictionaries(st.text(max_size=2),
                                                                  st.integers(), max_size=2)))
def test_a_belief_from_something_else_than_numbers_is_named(value):
    raises_about("mean", sg.GaussianBelief, value, np.eye(2))
    raises_about("Sigma", sg.GaussianBelief, [0.0, 0.0], value)


@settings(max_examples=40, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True) | st.booleans() | st.text(max_size=2))
def test_p_safe_outside_the_open_unit_interval_is_named(p):
    if isinstance(p, float) and 0 < p < 1:
        return
    msg = raises_about("p_safe", sg.Problem, **problem_args(p_safe=p))
    assert "(0, 1)" in msg


@pytest.mark.parametrize("name, value, expect", [
    ("substeps", 0, "positive integer"), ("substeps", 2.5, "positive integer"),
    ("barrier_rate", -1.0, "positive"), ("risk", "greedy", "one of"),
    ("check", True, "one of"), ("gain", np.zeros((2, 3)), "shape"),
    ("gain", -np.eye(2), "stabilise"), ("start", [5.0, 5.0], "GaussianBelief"),
    ("bounds", sg.Polytope([[1, 0], [0, 1], [-1, -1]], [50, 50, 0]), "Box"),
    ("obstacles", 3, "sequence"), ("obstacles[0]", ["box"], "Polytope"),
    ("velocity_bounds", sg.Box([-1, -1], [1, 1]), "None"),
])
def test_every_problem_argument_is_named(name, value, expect):
    key = name.split("[")[0]
    value = [value] if name == "obstacles[0]" and not isinstance(value, list) else value
    if key in sg.settings.SETTING_NAMES:      # how a problem is checked: its settings
        msg = raises_about(name, sg.CheckSettings, **{key: value})
    else:
        msg = raises_about(name, sg.Problem, **problem_args(**{key: value}))
    assert expect in msg


def test_a_gain_that_does_not_stabilise_is_named_not_blamed_on_the_goal():
    p = sg.Problem(**problem_args())
    for mode, K in (("ct", -np.eye(2)), ("dt", 5.0 * np.eye(2))):
        msg = raises_about("gain", sg.models.model, p, mode, gain=K)
        assert "stabilise" in msg


@pytest.mark.parametrize("name, value", [
    ("goal_bias", 1.5), ("goal_bias", True), ("max_steps", 0), ("n_candidates", -1),
    ("steer", "no"), ("keep_prefix", 1), ("cost", "risk"), ("backend", "gpu"),
    ("sample_cov", -1.0), ("sample_cov", "x"),
])
def test_every_planner_parameter_is_named(name, value):
    p = sg.Problem(**problem_args())
    raises_about(name, sg.plan, p, "rrt", max_iterations=5, **{name: value})


@pytest.mark.parametrize("name, value", [
    ("time_limit", 0), ("time_limit", -1.0), ("max_iterations", 0), ("max_iterations", 2.5),
    ("seed", -3), ("seed", "abc"), ("callback_every", 0), ("mode", "hybrid"),
])
def test_every_search_argument_is_named(name, value):
    p = sg.Problem(**problem_args())
    args = {"max_iterations": 5, name: value}
    raises_about(name, sg.plan, p, "rrt", **args)


# --------------------------------------------------------------------------- geometry
def test_no_vertex_enumeration_on_a_problems_path():
    """A 1-D workspace (Qhull cannot enumerate it) and an 8-D one (beyond the three
    dimensions vertices are enumerated in) are validated and planned on by linear programs.
    (The 8-D problem stands for any dimension: 20-D took 54 s to compile its kernel.)"""
    one = sg.single_integrator(dim=1)
    p = sg.Problem(one, sg.GaussianBelief([2.0], [[0.1]]), [sg.Polytope([[1.0], [-1.0]],
                                                                         [12.0, -10.0])],
                   sg.Box([40.0], [48.0]), sg.Box([0.0], [50.0]), sg.Box([-10.0], [10.0]), 0.1)
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=3000)
    assert r.status is sg.PlanStatus.APPROXIMATE or r.solved  # the wall blocks the line
    d = 8
    hi = sg.Polytope(np.vstack([np.eye(d), -np.eye(d), np.ones((1, d))]),
                     np.concatenate([np.full(d, 48.0), np.full(d, -42.0), [46.0 * d]]))
    big = sg.Problem(sg.single_integrator(dim=d), sg.GaussianBelief(np.full(d, 5.0),
                                                                    0.1 * np.eye(d)),
                     [sg.Box(np.full(d, 20.0), np.full(d, 30.0))], hi,
                     sg.Box(np.zeros(d), np.full(d, 50.0)),
                     sg.Box(np.full(d, -10.0), np.full(d, 10.0)), 0.1)
    sg.models.model(big, "ct").check_feasible()
    with pytest.raises(SymgbtError, match="up to 3 dimensions"):
        hi.vertices()
    assert hi.projection().shape[1] == 2


# --------------------------------------------------------------------------- files
@pytest.mark.parametrize("content, expect", [
    (b"not json", "not valid JSON"), (b"[]", "got a JSON list"), (b"", "not valid JSON"),
    (b"\xff\xfe\x00binary", "not a text file"),
    (json.dumps({"format": "symgbt-plan-result/1"}).encode(), "missing"),
])
def test_a_bad_result_file_names_the_file(tmp_path, content, expect):
    f = tmp_path / "plan.json"
    f.write_bytes(content)
    with pytest.raises(sg.errors.ResultFileError, match=expect) as exc:
        sg.PlanResult.load(f)
    assert str(f) in str(exc.value)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    p = sg.benchmarks.problem("env1")
    r = sg.plan(p, "rrt", "ct", seed=0, max_iterations=20000)
    path = tmp_path_factory.mktemp("saved") / "plan.json"
    r.save(path)
    return p, r, path


def test_a_tampered_result_is_refused(saved, tmp_path):
    _, _, path = saved
    data = json.loads(path.read_text())
    bad = dict(data, status="half done")
    (tmp_path / "a.json").write_text(json.dumps(bad))
    with pytest.raises(sg.errors.ResultFileError, match="key 'status'"):
        sg.PlanResult.load(tmp_path / "a.json")
    data["plan"]["controls"] = data["plan"]["controls"][:-1]    # no longer the belief's grid
    (tmp_path / "b.json").write_text(json.dumps(data))
    with pytest.raises(sg.errors.ResultFileError, match="key 'plan': belief must hold"):
        sg.PlanResult.load(tmp_path / "b.json")


def test_a_plan_for_another_problem_is_named_in_the_monte_carlo(saved):
    p, r, _ = saved
    moved = p.replace(start=sg.GaussianBelief([6.0, 5.0], 0.1 * np.eye(2)))
    raises_about("plan", sg.montecarlo.evaluate, moved, r.plan, n_rollouts=10)
    other = p.replace(obstacles=[sg.Box([17, 17], [30, 30])])
    with pytest.warns(UserWarning, match="obstacles differ"):
        sg.montecarlo.evaluate(other, r.plan, n_rollouts=10)


def toml_with(tmp_path, old, new):
    text = EXAMPLE.read_text()
    assert old in text
    f = tmp_path / "p.toml"
    f.write_text(text.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old, new, key", [
    ("lo = [0.0, 15.0]\nhi = [30.0, 18.0]", "lo = [0.0, 15.0]\nhi = [30.0, 18.0]\n"
     "H = [[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]\ng = [1.0, 1.0, 1.0]", "obstacles[0]"),
    ("p_safe = 0.1", "p_safe = 0.0", "p_safe"),
    ("mean = [5.0, 5.0, 0.0, 0.0]", "mean = [5.0, 5.0, 0.0]", "start.mean"),
    ("lo = [0.0, 15.0]\nhi = [30.0, 18.0]", "lo = [0.0, 15.0, 1.0]\nhi = [30.0, 18.0, 2.0]",
     "obstacles[0]"),
    ('risk = "uniform"', 'risk = 3', "settings.risk"),
    ("substeps = 10", "substeps = -1", "settings.substeps"),
    # values of the wrong type, by their key (not a bare ValueError or TypeError)
    ("Sigma = 0.1", 'Sigma = "big"', "start.Sigma"),
    ("mean = [5.0, 5.0, 0.0, 0.0]", 'mean = [5.0, "5", 0.0, 0.0]', "start.mean"),
    ("substeps = 10", 'substeps = "10"', "settings.substeps"),
    ("p_safe = 0.1", 'p_safe = "0.1"', "p_safe"),
    ("lo = [0.0, 15.0]", 'lo = [0.0, true]', "obstacles[0].lo"),
    ("measurement_noise = 0.1", 'measurement_noise = "low"', "system.measurement_noise"),
    ("time_limit = 30.0", 'time_limit = "30"', "planner.time_limit"),
    ('name = "rrt"', 'name = "rrt"\nseed = 1.5', "planner.seed"),
    ('name = "rrt"', 'name = 3', "planner.name"),
])
def test_problem_file_errors_name_their_key(tmp_path, old, new, key):
    with pytest.raises(sg.errors.ProblemFileError, match=re.escape(f"key {key!r}")) as exc:
        sg.io.load_toml(toml_with(tmp_path, old, new))
    assert exc.value.parameter == key


# --------------------------------------------------------------------------- the command
def symgbt(*argv, cwd=None, env=None):
    exe = Path(sys.executable).parent / "symgbt"
    e = dict(os.environ, **(env or {}))
    return subprocess.run([str(exe), *argv], capture_output=True, text=True, cwd=cwd, env=e,
                          timeout=300)


def test_every_cli_failure_is_one_line_and_status_2(tmp_path, capsys, monkeypatch):
    bad_utf8 = tmp_path / "bad.toml"
    bad_utf8.write_bytes(b"\xff\xfe p_safe = 0.1")
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    empty = tmp_path / "empty.json"
    empty.write_text("")
    cases = [
        (["plan", "--problem", str(tmp_path)], "--problem"),
        (["plan", "--problem", str(tmp_path / "nope.toml")], "does not exist"),
        (["plan", "--problem", str(bad_utf8)], "not a text file"),
        (["plan", "--env", "env1", "--out", str(a_file / "sub")], "--out"),
        (["plan", "--env", "env9"], "invalid choice"),
        (["plan", "--time-limit", "0"], "--time-limit"),
        (["plan", "--max-iterations", "2.5"], "--max-iterations"),
        (["plan", "--seed", "-1"], "--seed"),
        (["validate", str(empty)], "not valid JSON"),
        (["validate", str(tmp_path / "nope.json")], "PLAN"),
        (["validate", str(EXAMPLE), "--rollouts", "0"], "--rollouts"),
        (["plot", str(tmp_path)], "PLAN"),
        (["bench", "--runs", "0"], "--runs"),
        (["bench", "--workers", "-2"], "--workers"),
        (["frobnicate"], "invalid choice"),
    ]
    # the console script itself for an argument error and a failure at run time; the
    # rest through the same entry point in this process (the script is sys.exit(main()))
    for i, (argv, expect) in enumerate(cases):
        if i in (0, len(cases) - 1):
            res = symgbt(*argv, cwd=tmp_path)
            status, err = res.returncode, res.stderr
        else:
            monkeypatch.chdir(tmp_path)
            try:
                status = main(argv)
            except SystemExit as exc:           # argparse's own errors
                status = exc.code
            err = capsys.readouterr().err
        assert status == 2, (argv, err)
        err = err.strip()
        assert "Traceback" not in err and len(err.splitlines()) == 1, (argv, err)
        assert expect in err, (argv, err)


def test_the_output_is_checked_before_any_work(tmp_path):
    """With a bad problem file and an unusable --out, the --out is what is reported: it is
    checked before the problem is even read (so no search is ever thrown away)."""
    f = tmp_path / "a-file"
    f.write_text("")
    bad = toml_with(tmp_path, "p_safe = 0.1", "p_safe = 2.0")
    res = symgbt("plan", "--problem", str(bad), "--out", str(f / "x"))
    assert res.returncode == 2 and "--out" in res.stderr and "p_safe" not in res.stderr
    res = symgbt("plan", "--problem", str(bad), "--out", str(tmp_path / "fine"))
    assert res.returncode == 2 and "'p_safe'" in res.stderr


def test_a_3d_problem_plans_and_draws(tmp_path):
    text = """p_safe = 0.1
[system]
kind = "single_integrator"
dim = 3
[start]
mean = [5.0, 5.0, 5.0]
Sigma = 0.1
[[obstacles]]
lo = [15.0, 0.0, 0.0]
hi = [20.0, 40.0, 50.0]
[goal]
lo = [40.0, 40.0, 40.0]
hi = [48.0, 48.0, 48.0]
[bounds]
lo = [0.0, 0.0, 0.0]
hi = [50.0, 50.0, 50.0]
[control_bounds]
H = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
     [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 1.0, 1.0]]
g = [10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 20.0]
"""
    f = tmp_path / "p3.toml"
    f.write_text(text)
    res = symgbt("plan", "--problem", str(f), "--max-iterations", "20000", "--out",
                 str(tmp_path / "o"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "o" / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "warning" not in res.stderr


# --------------------------------------------------------------------------- kernel cache
def small_kernel():
    s = sg.single_integrator()
    cons = Constraints.build(s, [sg.Box([17, 17], [33, 33])])
    return sg.BeliefDynamics(s), cons


def other_device(path):
    dev = os.stat(path).st_dev
    for cand in ("/dev/shm", "/run", "/tmp", "/var/tmp"):
        if os.path.isdir(cand) and os.access(cand, os.W_OK) and os.stat(cand).st_dev != dev:
            return cand
    return None


def test_a_temporary_directory_on_another_device(tmp_path, monkeypatch):
    tmp = other_device(tmp_path)
    if tmp is None:
        pytest.skip("no second filesystem to put the temporary directory on")
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", tmp)
    monkeypatch.setenv("SYMGBT_CACHE_DIR", str(tmp_path / "cache"))
    dyn, cons = small_kernel()
    k = sg.IntervalKernel(dyn, cons, [2.0], substeps=3)
    assert k.backend == "jit" and k.library.parent == tmp_path / "cache"


@pytest.mark.parametrize("damage", ["truncate", "empty", "garbage", "no-sidecar"])
def test_a_damaged_cache_entry_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("SYMGBT_CACHE_DIR", str(tmp_path / "cache"))
    dyn, cons = small_kernel()
    x = ([3.0, 4.0], 0.1 * np.eye(2), 0.02 * np.eye(2), [1.0, 2.0])
    good = sg.IntervalKernel(dyn, cons, [2.0], substeps=4)
    want = good(*x).copy()
    so = good.library
    data = so.read_bytes()
    bad = {"truncate": data[: len(data) // 3], "empty": b"", "garbage": bytes(len(data))}
    if damage in bad:
        # a new file in its place: this process has the old one mapped, and writing into a
        # mapped library would kill it (the fault the cache guards other processes from)
        tmp = so.with_name("damaged")
        tmp.write_bytes(bad[damage])
        os.replace(tmp, so)
    else:
        so.with_name(so.name + ".sha256").unlink()
    # in a fresh process: a truncated library loaded there would kill it with a bus error
    code = (f"import numpy as np, symgbt as sg\nfrom symgbt.constraints import Constraints\n"
            f"s = sg.single_integrator()\n"
            f"c = Constraints.build(s, [sg.Box([17, 17], [33, 33])])\n"
            f"k = sg.IntervalKernel(sg.BeliefDynamics(s), c, [2.0], substeps=4)\n"
            f"print(k.backend, float(k({x[0]}, 0.1 * np.eye(2), 0.02 * np.eye(2), "
            f"{x[3]}).h.min()))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, SYMGBT_CACHE_DIR=str(tmp_path / "cache")))
    assert res.returncode == 0, res.stderr
    backend, hmin = res.stdout.split()
    assert backend == "jit" and float(hmin) == pytest.approx(want.h.min(), rel=1e-12)
    side = so.with_name(so.name + ".sha256").read_text().split()
    assert int(side[0]) == so.stat().st_size and \
        side[1] == __import__("hashlib").sha256(so.read_bytes()).hexdigest()


@pytest.mark.parametrize("how", ["uncreatable", "read-only"])
def test_an_unwritable_cache_falls_back_with_one_warning(tmp_path, monkeypatch, how):
    if how == "uncreatable":                       # its parent is a file
        (tmp_path / "a-file").write_text("")
        cache = tmp_path / "a-file" / "cache"
    else:
        cache = tmp_path / "ro"
        cache.mkdir()
        cache.chmod(0o500)
        if os.access(cache, os.W_OK):
            pytest.skip("running as a user who may write anywhere (root)")
    monkeypatch.setenv("SYMGBT_CACHE_DIR", str(cache))
    dyn, cons = small_kernel()
    with pytest.warns(RuntimeWarning, match="not writable") as rec:
        k1 = sg.IntervalKernel(dyn, cons, [2.0], substeps=5)
        k2 = sg.IntervalKernel(dyn, cons, [2.0], substeps=6)
    assert len(rec) == 1 and k1.backend == k2.backend == "jit"
    assert k1.library.parent == k2.library.parent != cache


def test_concurrent_writers_share_one_entry(tmp_path):
    code = ("import symgbt as sg\nfrom symgbt.constraints import Constraints\n"
            "s = sg.single_integrator()\n"
            "c = Constraints.build(s, [sg.Box([1, 1], [3, 3]), sg.Box([5, 5], [9, 9])])\n"
            "k = sg.IntervalKernel(sg.BeliefDynamics(s), c, [2.0, 2.0], substeps=9)\n"
            "print(k.backend, k.library)\n")
    env = dict(os.environ, SYMGBT_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(4)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    libs = {o[0].split()[1] for o in outs}
    assert {o[0].split()[0] for o in outs} == {"jit"} and len(libs) == 1
    so = Path(libs.pop())
    # one entry and its checksum, no temporary file left behind; the entry's build lock
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == [".locks", so.name,
                                                                       so.name + ".sha256"]
    assert [p.name for p in (tmp_path / "cache" / ".locks").iterdir()] == [so.stem]


# --------------------------------------------------------------------------- interrupts
def _interruptible():
    """In the child: SIGINT back to its default, whatever the test runner inherited (a
    shell starts background jobs with SIGINT ignored, and Python then never raises
    KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for(path, timeout=120):
    t = time.time()
    while not path.exists() and time.time() - t < timeout:
        time.sleep(0.2)
    return path.exists()


def test_an_interrupted_plan_saves_the_best_so_far(tmp_path):
    exe = Path(sys.executable).parent / "symgbt"
    out = tmp_path / "o"
    proc = subprocess.Popen([str(exe), "plan", "--env", "env4", "--planner", "sst",
                             "--time-limit", "120", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_interruptible)
    time.sleep(8)  # set-up and a few seconds of search
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    res = sg.PlanResult.load(out / "plan.json")
    assert res.stats["interrupted"] and res.status in (sg.PlanStatus.SOLVED,
                                                        sg.PlanStatus.APPROXIMATE)
    assert "(interrupted)" in stdout and "Traceback" not in stderr
    assert (out / "plan.png").exists()


def test_an_interrupted_bench_keeps_its_records_and_resumes(tmp_path):
    exe = Path(sys.executable).parent / "symgbt"
    out = tmp_path / "b"
    argv = [str(exe), "bench", "--systems", "single_integrator", "--envs", "env1", "env2",
            "--planners", "sst", "--modes", "ct", "--runs", "3", "--sst-time", "0.5",
            "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_interruptible)
    jsonl = out / "runs.jsonl"
    t = time.time()
    while time.time() - t < 120 and (not jsonl.exists() or not jsonl.read_text().strip()):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    first = [json.loads(x) for x in jsonl.read_text().splitlines()]
    assert 1 <= len(first) < 6 and (out / "table1.md").exists()
    assert "resume" in stderr
    again = subprocess.run(argv, capture_output=True, text=True)
    assert again.returncode == 2 and "--resume" in again.stderr
    done = subprocess.run(argv + ["--resume"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    recs = [json.loads(x) for x in jsonl.read_text().splitlines()]
    keys = [(r["env"], r["run"]) for r in recs]
    assert len(keys) == len(set(keys)) == 6
    assert "6 of 6 runs" in (out / "table1.md").read_text()


# --------------------------------------------------------------------------- reproducibility
def test_what_a_seed_reproduces():
    """Under an iteration or first-solution stop the whole tree; under a time limit RRT's
    plan (its first solution) but not SST's tree."""
    p = sg.benchmarks.problem("env4")
    a, b = sg.SST(), sg.SST()
    ra = a.solve(p, "ct", seed=9, max_iterations=700)
    rb = b.solve(p, "ct", seed=9, max_iterations=700)
    np.testing.assert_array_equal(a.tree_.mean[: a.tree_.size], b.tree_.mean[: b.tree_.size])
    np.testing.assert_array_equal(ra.plan.controls, rb.plan.controls)
    r1 = sg.plan(p, "rrt", "ct", seed=9, time_limit=60)
    r2 = sg.plan(p, "rrt", "ct", seed=9, time_limit=120)
    np.testing.assert_array_equal(r1.plan.controls, r2.plan.controls)
    assert r1.stats["iterations"] == r2.stats["iterations"]
