"""Where a benchmark ran (:func:`machine`) and OMPL benchmark logs of the harness's records
(``symgbt bench --format ompl``), in the schema of OMPL's ``ompl_benchmark_statistics.py``
(:func:`write_ompl_logs`); both re-exported by :mod:`symgbt.experiments`."""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import platform
import socket
import sys
from pathlib import Path

import numpy as np

from . import benchmarks
from ._version import __version__
from .plan import PlanStatus
from .planners import planner as make_planner

__all__ = ["ANYTIME", "machine", "write_ompl_logs", "ompl_tools_benchmark"]

#: The planners that improve their plan until the budget (their runs carry a cost history).
ANYTIME = ("sst", "rrbt")


#: The run properties of an OMPL log, in order: (name, type, value of a record dict).
_OMPL_RUN = (
    ("time", "REAL", lambda r: r["elapsed"]),
    ("solved", "BOOLEAN", lambda r: r["status"] in ("solved", "approximate")),
    ("approximate solution", "BOOLEAN", lambda r: r["status"] == "approximate"),
    ("status", "ENUM", lambda r: _STATUS.index(PlanStatus(r["status"]))),
    ("best cost", "REAL", lambda r: r["cost"]),
    ("solution length", "REAL", lambda r: r["cost"]),
    ("time to first solution", "REAL", lambda r: r["time_to_first_solution"]),
    ("iterations", "INTEGER", lambda r: r["iterations"]),
    ("graph states", "INTEGER", lambda r: r["nodes"]),
    ("seed", "INTEGER", lambda r: r["seed"]),
    ("mc success", "REAL", lambda r: r.get("success")),
    ("mc collision free", "REAL", lambda r: r.get("collision_free")),
    ("mc goal", "REAL", lambda r: r.get("goal")),
    ("max violation probability", "REAL", lambda r: r.get("max_violation")),
    ("max violation upper bound", "REAL", lambda r: r.get("max_violation_upper")),
    ("chance constraint held", "BOOLEAN", lambda r: r.get("satisfied")),
)
_STATUS = list(PlanStatus)
#: Progress samples per anytime run (a regular grid over the block's longest run).
_OMPL_PROGRESS_SAMPLES = 100


def _ompl_value(v):
    if v is None:
        return ""
    if isinstance(v, bool | np.bool_):
        return str(int(v))
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    return repr(v) if isinstance(v, float) else str(v)


def write_ompl_logs(records, directory, seed=0, started=None):
    """Write run records as OMPL benchmark logs, one file per problem.

    Each problem (environment, system, control limit and variant) is one OMPL experiment,
    ``<env>_<system>[_u<limit>][_<variant>].log``: the preamble (symgbt's version, the
    problem's settings as experiment properties, host, date, a description of the problem,
    the machine, the sweep's seed, the longest budget, runs per planner, the seconds spent,
    the status enum of :class:`~symgbt.PlanStatus`), then one planner block per planner and
    mode (``CT-RRT``, ``DT-SST``, ``CT-RRBT``, ...) with the planner's parameters, one line of
    run properties per run and, for the anytime planners, the best cost on a regular time grid
    as progress data. The run properties are OMPL's (``time``, ``solved`` — a solution, exact
    or approximate, as in OMPL —, ``approximate solution``, ``status``, ``best cost``,
    ``solution length``, ``iterations``, ``graph states``) and symgbt's (``time to first
    solution``, ``seed``, the Monte-Carlo success, collision-free and goal probabilities, the
    largest ``p̂`` and its upper bound, whether the chance constraint held; empty when the run
    was not validated). ``ompl_benchmark_statistics.py LOG ... -d benchmark.db`` turns them into
    the database that Planner Arena plots.

    Parameters
    ----------
    records : sequence of RunRecord or dict
        Run records (as :func:`sweep` makes or :func:`read_records` reads).
    directory : str or Path
        Where the logs go (created).
    seed : int
        The sweep's root seed.
    started : datetime.datetime, optional
        When the sweep started (default: now).

    Returns
    -------
    list of Path
        The logs written.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    started = datetime.datetime.now() if started is None else started
    experiments = {}
    for r in records:
        r = dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r)
        key = (r["env"], r["system"], r["control_limit"], r.get("variant", ""))
        experiments.setdefault(key, []).append(r)
    host = socket.gethostname()
    info = machine()
    written = []
    for (env, system, limit, variant), rows in sorted(experiments.items()):
        name = "_".join([env, system] + ([f"u{limit:g}"] if limit != 10.0 else [])
                        + ([variant] if variant else []))
        prob = benchmarks.problem(env, system=system, control_limit=limit)
        blocks = {}
        for r in rows:
            blocks.setdefault((r["mode"], r["planner"]), []).append(r)
        runs = max(len(b) for b in blocks.values())
        budget = max((r.get("time_limit") or 0.0) for r in rows)
        lines = [f"symgbt version {__version__}", f"Experiment {name}",
                 "4 experiment properties",
                 f"p_safe REAL = {prob.p_safe!r}", f"dt REAL = {prob.system.dt!r}",
                 f"substeps INTEGER = {prob.substeps}", f"control_limit REAL = {limit!r}",
                 f"Running on {host}", f"Starting at {started:%Y-%m-%d %H:%M:%S}",
                 "<<<|", f"{env}: {benchmarks.describe(env)}; system {system}; "
                 f"{len(prob.obstacles)} obstacles; P_safe {prob.p_safe:g}; risk {prob.risk}; "
                 f"check {prob.check}" + (f"; variant {variant}" if variant else ""), "|>>>",
                 "<<<|", f"{info['platform']}; {info['cpus']} CPUs; Python {info['python']}",
                 "|>>>",
                 f"{int(seed)} is the random seed", f"{budget!r} seconds per run",
                 "0.0 MB per run", f"{runs} runs per planner",
                 f"{sum(r['elapsed'] for r in rows)!r} seconds spent to collect the data",
                 "1 enum type",
                 "status|" + "|".join(s.value for s in _STATUS),
                 f"{len(blocks)} planners"]
        for (mode, planner), block in sorted(blocks.items()):
            lines += _ompl_block(env, mode, planner, sorted(block, key=lambda r: r["run"]))
        path = directory / f"{name}.log"
        path.write_text("\n".join(lines) + "\n")
        written.append(path)
    return written


def _ompl_block(env, mode, planner, rows):
    params = make_planner(planner, **benchmarks.planner_settings(env, planner)).get_params()
    lines = [f"{mode.upper()}-{planner.upper()}", f"{len(params) + 1} common properties",
             f"mode = {mode}"]
    lines += [f"{k} = {v}" for k, v in params.items()]
    lines.append(f"{len(_OMPL_RUN)} properties for each run")
    lines += [f"{n} {t}" for n, t, _ in _OMPL_RUN]
    lines.append(f"{len(rows)} runs")
    lines += ["".join(_ompl_value(get(r)) + "; " for _, _, get in _OMPL_RUN) for r in rows]
    if planner in ANYTIME:
        end = max(r["elapsed"] for r in rows)
        grid = end * np.arange(1, _OMPL_PROGRESS_SAMPLES + 1) / _OMPL_PROGRESS_SAMPLES
        lines += ["2 progress properties for each run", "time REAL", "best cost REAL",
                  f"{len(rows)} runs"]
        for r in rows:
            hist = r.get("cost_history") or []
            samples = []
            times = grid[grid <= r["elapsed"] + 1e-12]
            if not len(times) or times[-1] < r["elapsed"]:
                # the run's own end, so its last improvement is in its last sample
                times = np.append(times, r["elapsed"])
            for t in times:
                best = min((c for e, _, c in hist if e <= t), default=math.inf)
                samples.append(f"{_ompl_value(float(t))},{_ompl_value(float(best))},;")
            lines.append("".join(samples))
    lines.append(".")
    return lines


def machine():
    """What a benchmark record says about where it ran.

    Returns
    -------
    dict
        Python version, platform, host, CPU count, the processor (:func:`processor`) and
        the symgbt version.
    """
    return {"python": platform.python_version(), "platform": platform.platform(),
            "host": socket.gethostname(), "cpus": os.cpu_count(), "processor": processor(),
            "symgbt": __version__, "argv": list(sys.argv)}


def processor():
    """The processor a benchmark ran on, as the system describes its first core: its
    name, family and model, and which of the vector extensions the figures depend on it
    has (machines of one name differ by generation). Empty where the system says nothing.

    Returns
    -------
    dict
    """
    try:
        first = Path("/proc/cpuinfo").read_text().split("\n\n")[0]
    except OSError:
        return {}
    fields = dict(line.split(":", 1) for line in first.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = set(fields.get("flags", "").split())
    return {"name": fields.get("model name"), "family": fields.get("cpu family"),
            "model": fields.get("model"), "mhz": fields.get("cpu MHz"),
            "vector": [f for f in ("avx2", "fma", "avx512f") if f in flags]}


def ompl_tools_benchmark(env, system="single_integrator", algorithms=("RRT", "KPIECE1"),
                         mode="ct", runs=10, time_limit=10.0, directory=".", validate=0,
                         seed=0):
    """Benchmark OMPL's control planners on a suite problem with ``ompl.tools.Benchmark``
    itself, which writes OMPL's own log (the extra ``symgbt[ompl]``).

    The problem is the suite's (:func:`symgbt.benchmarks.problem`) under its belief model,
    set up as for ``sg.plan(problem, planner="ompl:<name>")``
    (:func:`symgbt.planners.ompl.setup`); OMPL runs every planner ``runs`` times and records
    its run properties. After each run symgbt adds its own: the plan's cost (its
    ``"length"``), the propagations, the seconds spent in the Python propagation callback and
    per propagation, and with ``validate`` the Monte-Carlo success probability of the plan
    (:func:`symgbt.montecarlo.evaluate`, ``validate`` rollouts). The log loads with the
    package's ``ompl_benchmark_statistics.py`` beside :func:`write_ompl_logs`'s.

    Parameters
    ----------
    env : str
        An environment or scene name.
    system : str
        The system (:data:`symgbt.benchmarks.SYSTEMS`; the scenes have their own).
    algorithms : sequence of str
        OMPL planners (:func:`symgbt.planners.ompl.constructible`).
    mode : str
        The belief model.
    runs : int
        Runs per planner.
    time_limit : float
        Seconds per run.
    directory : str or Path
        Where the log goes (created).
    validate : int
        Monte-Carlo rollouts per solved plan (0: none).
    seed : int
        OMPL's seed (:func:`symgbt.planners.ompl.reseed`, before the benchmark) and the
        Monte Carlo's.

    Returns
    -------
    Path
        The log, ``<env>_<system>_ompl_tools.log``.
    """
    from . import models
    from .montecarlo import evaluate
    from .plan import Plan
    from .planners import ompl as so

    oc = so.load()[1]
    from ompl import tools

    if env in benchmarks.SCENES:
        system = "single_integrator"
    prob = benchmarks.problem(env, system=system)
    settings = benchmarks.planner_settings(env)
    model = models.model(prob, mode)
    model.check_feasible()
    model.prepare()
    ss, space, world = so.setup(prob, model, None, max_steps=settings.get("max_steps", 5))
    si = ss.getSpaceInformation()
    name = f"{env}_{system}_ompl_tools"
    bench = tools.Benchmark(ss, name)
    for key, value in (("p_safe", prob.p_safe), ("dt", prob.system.dt), ("mode", mode)):
        bench.addExperimentParameter(key, "REAL" if key != "mode" else "ENUM",
                                     str(value) if key != "mode" else "0")
    for a in algorithms:
        so.check_constructible(a)
        bench.addPlanner(getattr(oc, a)(si))
    m = prob.system.n_controls
    counts, added = {}, {}

    def before(planner):
        counts.update(propagations=world.propagations, seconds=world.seconds)

    def after(planner, run):
        calls = world.propagations - counts["propagations"]
        seconds = world.seconds - counts["seconds"]
        cost, success = math.inf, None
        if ss.haveExactSolutionPath():
            plan = Plan.from_model(model, so.path_controls(ss.getSolutionPath(), m,
                                                           prob.system.dt))
            cost = plan.length()
            if validate:
                success = evaluate(prob, plan, n_rollouts=int(validate), seed=seed,
                                   n_samples=0).success_probability
        added.setdefault(planner.getName(), []).append(
            [calls, seconds, seconds / max(calls, 1), float(cost), success])

    so.reseed(seed)
    bench.setPreRunEvent(before)
    bench.setPostRunEvent(after)
    req = tools.Request()
    req.maxTime = float(time_limit)
    req.runCount = int(runs)
    req.displayProgress = False
    req.saveConsoleOutput = False
    bench.benchmark(req)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.log"
    bench.saveResultsToFile(str(path))
    # OMPL's bindings hand the post-run event a copy of the run's properties, so symgbt's
    # columns are appended to each planner block of the log OMPL wrote
    path.write_text(_append_columns(path.read_text(), added, _TOOLS_COLUMNS))
    return path


#: The run properties symgbt adds to an ``ompl.tools.Benchmark`` log.
_TOOLS_COLUMNS = (("propagations", "INTEGER"), ("propagation seconds", "REAL"),
                  ("seconds per propagation", "REAL"), ("symgbt cost", "REAL"),
                  ("mc success", "REAL"))


def _append_columns(text, added, columns):
    """Append run properties to the planner blocks of an OMPL log: ``added[planner]`` holds
    one row of values per run, in the order of the block's runs."""
    lines, out, i = text.splitlines(), [], 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        rows = added.get(line.removeprefix("control_").removeprefix("geometric_"))
        i += 1
        if rows is None:
            continue
        while not lines[i].endswith("properties for each run"):
            out.append(lines[i])
            i += 1
        n = int(lines[i].split()[0])
        out.append(f"{n + len(columns)} properties for each run")
        out += lines[i + 1:i + 1 + n] + [f"{c} {t}" for c, t in columns]
        i += 1 + n
        k = int(lines[i].split()[0])
        out.append(lines[i])
        for row, run in zip(rows, lines[i + 1:i + 1 + k]):
            out.append(run + "".join(_ompl_value(v) + "; " for v in row))
        i += 1 + k
    return "\n".join(out) + "\n"
