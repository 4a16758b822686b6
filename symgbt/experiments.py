"""The experiment harness: planning runs over the benchmark suite, sweeps on a process pool
or a Dask cluster, the paper's Table I and Tables II–III, and benchmark logs in OMPL's format.

Typed per-run records (:class:`RunSpec` in, :class:`RunRecord` out), seeds spawned from one
``SeedSequence`` (run ``i`` of every cell uses child ``i``, so cells are paired), runs
submitted to a ``concurrent.futures.Executor`` (a local process pool by default, a Dask
cluster's executor when a scheduler address is given), and records appended to a JSON Lines
file as they finish, so an interrupted sweep keeps what it did.

:func:`write_ompl_logs` writes the records in the text format of OMPL's benchmark logs, which
OMPL's ``ompl_benchmark_statistics.py`` reads into the SQLite database that Planner Arena
(plannerarena.org) plots: one log per problem (an OMPL *experiment*), one planner block per
planner and mode, OMPL's run properties and symgbt's, and the best cost over time of the
anytime planners as progress data.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import socket
import typing
from pathlib import Path

import numpy as np

from . import benchmarks, models
from ._docs import shared
from ._ompl_logs import ANYTIME, machine, ompl_tools_benchmark, write_ompl_logs
from ._version import __version__
from .errors import ArgumentError
from .montecarlo import evaluate
from .planners import OMPL_PLANNERS, PLANNERS, FirstSolution, TimeLimit
from .planners import plan as make_plan

__all__ = ["RunSpec", "RunRecord", "run_specs", "run", "sweep", "table1", "table_markdown",
           "write_csv", "machine", "run_key", "read_records", "RUN_KEY", "paper_tables",
           "PaperTables", "PAPER_TABLE2", "PAPER_TABLE3", "write_ompl_logs", "ANYTIME",
           "ompl_tools_benchmark", "script_options", "ScriptOptions",
           "SUITE_PLANNERS"]

#: The planners of the paper's Table I (the sweep's default).
SUITE_PLANNERS = ("rrt", "sst")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One planning run of a sweep.

    Attributes
    ----------
    env, system, planner, mode : str
        The cell.
    run : int
        Run index within the cell.
    seed : int
        Seed of the run (spawned from the sweep's root seed).
    time_limit : float
        Budget in seconds (RRT stops at its first solution; SST and RRBT at the later of
        ``sst_time`` and their first solution).
    sst_time : float
        The anytime budget of SST and RRBT in seconds.
    control_limit : float
        Half-width of ``U``.
    validate : int
        Monte-Carlo rollouts of the plan (0: none).
    fine_steps : int or None
        Monte-Carlo fine steps per interval (``4 m`` when None).
    variant : str
        A name for ``changes`` ("" for the suite itself).
    changes : tuple of (str, object)
        Problem arguments changed from the suite's (``(("check", "dense"),)``), applied with
        :meth:`Problem.replace`.
    """

    env: str
    system: str
    planner: str
    mode: str
    run: int
    seed: int
    time_limit: float = 60.0
    sst_time: float = 2.0
    control_limit: float = 10.0
    validate: int = 0
    fine_steps: int | None = None
    variant: str = ""
    changes: tuple = ()


@dataclasses.dataclass
class RunRecord:
    """What one run measured.

    Attributes
    ----------
    env, system, planner, mode : str
        The cell.
    run, seed : int
        Run index and seed.
    control_limit : float
        Half-width of ``U``.
    status : str
        The planner's status.
    solved : bool
        Whether the plan reaches the goal.
    time_to_first_solution : float or None
        Seconds.
    cost : float or None
        Final cost (solved runs).
    iterations, nodes : int
        Search size.
    elapsed : float
        Seconds of search.
    success, collision_free, goal : float or None
        Monte-Carlo success, collision-free and goal probabilities (validated runs).
    max_violation, max_violation_upper : float or None
        Max p̂ and its Clopper–Pearson upper bound (validated runs).
    satisfied : bool or None
        Whether the chance constraint held in the Monte Carlo.
    version, host : str
        symgbt version and host name.
    variant : str
        The run's variant ("" for the suite itself).
    time_limit : float or None
        The run's budget in seconds.
    cost_history : list or None
        The anytime planners' ``[elapsed, iteration, best cost]`` at each improvement.
    """

    env: str
    system: str
    planner: str
    mode: str
    run: int
    seed: int
    control_limit: float
    status: str
    solved: bool
    time_to_first_solution: float | None
    cost: float | None
    iterations: int
    nodes: int
    elapsed: float
    success: float | None = None
    collision_free: float | None = None
    goal: float | None = None
    max_violation: float | None = None
    max_violation_upper: float | None = None
    satisfied: bool | None = None
    version: str = ""
    host: str = ""
    variant: str = ""
    time_limit: float | None = None
    cost_history: list | None = None

    @property
    def iterations_per_second(self):
        """Search iterations per second of this run."""
        return self.iterations / self.elapsed if self.elapsed > 0 else 0.0


def run_specs(systems=benchmarks.SYSTEMS, envs=None, planners=SUITE_PLANNERS, modes=models.MODES,
              runs=20, seed=0, time_limit=None, sst_time=None, control_limit=10.0, validate=0,
              fine_steps=None, variant="", changes=()):
    """The runs of a sweep, one per cell and run index.

    Parameters
    ----------
    systems, envs, planners, modes : sequence of str
        The cells (``envs`` defaults to all six; the GaussianBeliefTrees scenes may be named
        too, each run once with its own system, the single integrator, and its planner
        settings; ``planners`` defaults to RRT and SST, any of
        :data:`symgbt.planners.PLANNERS`).
    runs : int
        Runs per cell.
    seed : int
        Root seed; run ``i`` of every cell gets the ``i``-th child of ``SeedSequence(seed)``.
    time_limit : float, optional
        Budget per run; 30 s (single) / 60 s (double integrator) by default.
    sst_time : float, optional
        SST's anytime budget; 1 s (single) / 2 s (double integrator) by default.
    control_limit : float
        Half-width of ``U`` (10 in the suite, 1 for the Figure 3 variant).
    validate : int
        Monte-Carlo rollouts per solved plan (0: none).
    fine_steps : int, optional
        Monte-Carlo fine steps per interval (``4 m`` by default).
    variant : str
        A name for ``changes``.
    changes : dict or tuple of (str, object)
        Problem arguments changed from the suite's (see :class:`RunSpec`).

    Returns
    -------
    list of RunSpec
    """
    envs = benchmarks.names() if envs is None else list(envs)
    for e in envs:
        benchmarks.describe(e)  # names an unknown environment
    for what, given, allowed in (("systems", systems, benchmarks.SYSTEMS),
                                 ("planners", planners, PLANNERS + OMPL_PLANNERS),
                                 ("modes", modes, models.MODES)):
        for v in given:
            if v not in allowed:
                raise ArgumentError(f"{what} must be among {tuple(allowed)}; got {v!r}.", what)
    if isinstance(runs, bool) or int(runs) < 1:
        raise ArgumentError(f"runs must be a positive integer; got {runs!r}.", "runs")
    changes = tuple(sorted(dict(changes).items()))
    seeds = [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(int(runs))]
    out = {}
    for system in systems:
        for env in envs:
            # a scene has its own system (the single integrator): its runs once, so named
            sys_ = "single_integrator" if env in benchmarks.SCENES else system
            tl = (30.0 if sys_ == "single_integrator" else 60.0) if time_limit is None \
                else time_limit
            st = (1.0 if sys_ == "single_integrator" else 2.0) if sst_time is None else sst_time
            for mode in modes:
                for planner in planners:
                    for i, sd in enumerate(seeds):
                        spec = RunSpec(env, sys_, planner, mode, i, sd, float(tl), float(st),
                                       float(control_limit), int(validate), fine_steps,
                                       variant, changes)
                        out.setdefault(run_key(spec), spec)
    return list(out.values())


def run(spec):
    """Carry out one run (a top-level function, so process pools and Dask can ship it).

    Parameters
    ----------
    spec : RunSpec
        The run.

    Returns
    -------
    RunRecord
    """
    prob = benchmarks.problem(spec.env, system=spec.system, control_limit=spec.control_limit)
    if spec.changes:
        prob = prob.replace(**dict(spec.changes))
    settings = benchmarks.planner_settings(spec.env, spec.planner)
    if spec.planner in ANYTIME:
        stop = TimeLimit(spec.time_limit) | (FirstSolution() & TimeLimit(spec.sst_time))
        res = make_plan(prob, spec.planner, spec.mode, seed=spec.seed, time_limit=None,
                        stop=stop, **settings)
    else:
        res = make_plan(prob, spec.planner, spec.mode, seed=spec.seed,
                        time_limit=spec.time_limit, **settings)
    st = res.stats
    rec = RunRecord(spec.env, spec.system, spec.planner, spec.mode, spec.run, spec.seed,
                    spec.control_limit, res.status.value, res.solved,
                    st.get("time_to_first_solution"), res.cost if res.solved else None,
                    int(st.get("iterations", 0)), int(st.get("nodes", 0)),
                    float(st.get("elapsed", 0.0)), version=__version__,
                    host=socket.gethostname(), variant=spec.variant,
                    time_limit=spec.time_limit,
                    cost_history=st.get("cost_history") if spec.planner in ANYTIME else None)
    if spec.validate and res.solved:
        rep = evaluate(prob, res.plan, n_rollouts=spec.validate, seed=spec.seed,
                       fine_steps=spec.fine_steps, n_samples=0)
        rec.success = rep.success_probability
        rec.collision_free = rep.collision_free_probability
        rec.goal = rep.goal_probability
        rec.max_violation = rep.max_violation_probability
        rec.max_violation_upper = rep.max_violation_upper
        rec.satisfied = rep.chance_constraint_satisfied
    return rec


#: The fields that say which run a record is (a sweep's runs are unique by them).
RUN_KEY = ("env", "system", "planner", "mode", "run", "seed", "control_limit", "variant")


def run_key(run):
    """The identity of a run, from a :class:`RunSpec`, a :class:`RunRecord` or a record dict.

    Parameters
    ----------
    run : RunSpec, RunRecord or dict
        The run.

    Returns
    -------
    tuple
    """
    d = dataclasses.asdict(run) if dataclasses.is_dataclass(run) else run
    return tuple(d.get(k, "" if k == "variant" else None) for k in RUN_KEY)


def read_records(path):
    """The records of a JSON Lines file written by :func:`sweep`, the last of each run.

    A line that is not a complete record (a sweep killed while writing it) is skipped.

    Parameters
    ----------
    path : str or Path
        The JSON Lines file of records.

    Returns
    -------
    records : list of dict
        One per run, in the order of their last line.
    skipped : int
        Lines that were not records.
    """
    fields = {f.name for f in dataclasses.fields(RunRecord)}
    out, skipped = {}, 0
    for line in Path(path).read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = None
        if not isinstance(rec, dict) or not set(RUN_KEY) - {"variant"} <= set(rec) \
                or not set(rec) <= fields:
            skipped += bool(line.strip())
            continue
        key = run_key(rec)
        out.pop(key, None)
        out[key] = rec
    return list(out.values()), skipped


def sweep(specs, out=None, workers=None, scheduler=None, executor=None, progress=None):
    """Run ``specs`` on an executor, appending each record to ``out`` as it finishes.

    Parameters
    ----------
    specs : sequence of RunSpec
        The runs.
    out : str or Path, optional
        JSON Lines file to append records to (created with its directory).
    workers : int, optional
        Local process-pool size (default: the number of CPUs).
    scheduler : str, optional
        Address of a Dask scheduler; the runs go to that cluster's executor.
    executor : concurrent.futures.Executor, optional
        An executor of your own (overrides ``workers`` and ``scheduler``).
    progress : callable, optional
        ``progress(done, total, record)`` after each run.

    Returns
    -------
    list of RunRecord
        In the order of ``specs``.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    specs = list(specs)
    own, client = None, None
    if executor is None:
        if scheduler is not None:
            from dask.distributed import Client

            client = Client(scheduler)
            executor = client.get_executor()
        else:
            executor = own = ProcessPoolExecutor(max_workers=workers)
    fh = None
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fh = open(out, "a")
    results = [None] * len(specs)
    try:
        futures = {executor.submit(run, s): i for i, s in enumerate(specs)}
        for done, fut in enumerate(as_completed(futures), 1):
            i = futures[fut]
            rec = fut.result()
            results[i] = rec
            if fh is not None:
                fh.write(json.dumps(dataclasses.asdict(rec)) + "\n")
                fh.flush()
            if progress is not None:
                progress(done, len(specs), rec)
    finally:
        if fh is not None:
            fh.close()
        if own is not None:
            own.shutdown(cancel_futures=True)
        if client is not None:
            client.close()
    return results


def _stats(v):
    v = [x for x in v if x is not None]
    if not v:
        return None, None, None, None
    a = np.asarray(v, dtype=float)
    return float(a.mean()), float(np.median(a)), float(a.std(ddof=1)) if len(a) > 1 else 0.0, \
        float(np.percentile(a, 90))


def table1(records):
    """The paper's Table I from run records: time and cost per cell.

    Parameters
    ----------
    records : sequence of RunRecord or dict
        Run records.

    Returns
    -------
    dict
        ``{(system, env, mode, planner): {"runs", "solved", "mean_time", "median_time",
        "std_time", "p90_time", "mean_cost", "median_cost", "std_cost", "p90_cost",
        "success", "satisfied"}}``.
    """
    cells = {}
    for r in records:
        r = dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r)
        cells.setdefault((r["system"], r["env"], r["mode"], r["planner"]), []).append(r)
    out = {}
    for key, rows in cells.items():
        solved = [r for r in rows if r["solved"]]
        t = _stats([r["time_to_first_solution"] for r in solved])
        c = _stats([r["cost"] for r in solved])
        val = [r for r in solved if r.get("success") is not None]
        out[key] = {
            "runs": len(rows), "solved": len(solved),
            "mean_time": t[0], "median_time": t[1], "std_time": t[2], "p90_time": t[3],
            "mean_cost": c[0], "median_cost": c[1], "std_cost": c[2], "p90_cost": c[3],
            "success": float(np.mean([r["success"] for r in val])) if val else None,
            "satisfied": float(np.mean([bool(r["satisfied"]) for r in val])) if val else None,
        }
    return dict(sorted(out.items()))


def table_markdown(table):
    """Table I (and, when validated, Tables II–III columns) as markdown.

    Parameters
    ----------
    table : dict
        As made by :func:`table1`.

    Returns
    -------
    str
    """
    f = lambda x, spec: "—" if x is None else format(x, spec)  # noqa: E731
    val = any(v["success"] is not None for v in table.values())
    head = ("| system | env | algorithm | solved | time mean (s) | median | std | cost mean | "
            "median | std |")
    sep = "|---|---|---|---|---|---|---|---|---|---|"
    if val:
        head += " success (II) | CC held (III) |"
        sep += "---|---|"
    lines = [head, sep]
    for (system, env, mode, planner), v in table.items():
        row = (f"| {system} | {env} | {mode.upper()}-{planner.upper()} | "
               f"{v['solved']}/{v['runs']} | {f(v['mean_time'], '.3f')} | "
               f"{f(v['median_time'], '.3f')} | {f(v['std_time'], '.3f')} | "
               f"{f(v['mean_cost'], '.1f')} | {f(v['median_cost'], '.1f')} | "
               f"{f(v['std_cost'], '.1f')} |")
        if val:
            row += f" {f(v['success'], '.2f')} | {f(v['satisfied'], '.2f')} |"
        lines.append(row)
    return "\n".join(lines) + "\n"


@shared
def write_csv(records, path):
    """Write run records as CSV.

    Parameters
    ----------
    records : sequence of RunRecord
        Run records.
    {write_path}
    """
    path = Path(path)
    fields = [f.name for f in dataclasses.fields(RunRecord)]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in records:
            w.writerow(dataclasses.asdict(r) if dataclasses.is_dataclass(r) else r)
    return path


#: The paper's Table II (probability of avoiding obstacles and reaching the goal).
PAPER_TABLE2 = {
    "CT-RRT": {"env3": 1.00, "env4": 1.00, "env5": 1.00, "env6": 0.95},
    "DT-RRT": {"env3": 0.65, "env4": 0.31, "env5": 0.15, "env6": 0.06},
    "CT-SST": {"env3": 1.00, "env4": 1.00, "env5": 1.00, "env6": 0.94},
    "DT-SST": {"env3": 0.63, "env4": 0.22, "env5": 0.12, "env6": 0.05},
}
#: The paper's Table III (fraction of plans whose chance constraint held).
PAPER_TABLE3 = {
    "CT-RRT": {"env3": 1.00, "env4": 0.98, "env5": 0.97, "env6": 0.91},
    "DT-RRT": {"env3": 0.61, "env4": 0.14, "env5": 0.04, "env6": 0.00},
    "CT-SST": {"env3": 1.00, "env4": 0.98, "env5": 0.96, "env6": 0.92},
    "DT-SST": {"env3": 0.59, "env4": 0.11, "env5": 0.03, "env6": 0.00},
}


class PaperTables:
    """The paper's Tables II and III as measured here, beside the paper's numbers.

    Parameters
    ----------
    rows : list of dict
        One record per plan (planning outcome and Monte-Carlo figures).
    settings : dict
        The run's settings (``envs`` at least).

    Attributes
    ----------
    table2, table3 : dict
        ``{(system, algorithm): {env: value}}``: mean success probability, and the fraction
        of plans whose chance constraint held.
    solved : dict
        ``{(system, algorithm): {env: [solved, attempted]}}``.
    """

    def __init__(self, rows, settings):
        self.rows, self.settings = rows, settings
        self.table2, self.table3, self.solved = {}, {}, {}
        for r in rows:
            key = (r["system"], f"{r['mode'].upper()}-{r['planner'].upper()}")
            self.solved.setdefault(key, {}).setdefault(r["env"], [0, 0])
            self.solved[key][r["env"]][1] += 1
            if not r["solved"]:
                continue
            self.solved[key][r["env"]][0] += 1
            self.table2.setdefault(key, {}).setdefault(r["env"], []).append(r["success"])
            self.table3.setdefault(key, {}).setdefault(r["env"], []).append(r["satisfied"])
        for t in (self.table2, self.table3):
            for key in t:
                t[key] = {e: float(np.mean(v)) for e, v in t[key].items()}

    def markdown(self):
        """Both tables as markdown: measured value, then the paper's in parentheses.

        Returns
        -------
        str
        """
        envs = list(self.settings["envs"])
        out = []
        for title, table, paper in (
                ("Table II: probability of avoiding obstacles and reaching the goal",
                 self.table2, PAPER_TABLE2),
                ("Table III: fraction of plans whose chance constraint held",
                 self.table3, PAPER_TABLE3)):
            out.append(f"**{title}** (measured; paper in parentheses)\n")
            out.append("| system | algorithm | " + " | ".join(envs) + " |")
            out.append("|---|---|" + "---|" * len(envs))
            for key in sorted(table):
                system, algo = key
                cells = []
                for e in envs:
                    v = table[key].get(e)
                    ref = paper.get(algo, {}).get(e)
                    ns, nt = self.solved[key].get(e, [0, 0])
                    txt = "—" if v is None else f"{v:.2f}"
                    if ref is not None:
                        txt += f" ({ref:.2f})"
                    if ns < nt:
                        txt += f" [{ns}/{nt} solved]"
                    cells.append(txt)
                out.append(f"| {system} | {algo} | " + " | ".join(cells) + " |")
            out.append("")
        return "\n".join(out)

    def to_dict(self):
        """Plain data: settings, both tables, the paper's tables and every row."""
        key = lambda k: f"{k[0]} {k[1]}"  # noqa: E731
        return {"settings": self.settings,
                "table2": {key(k): v for k, v in self.table2.items()},
                "table3": {key(k): v for k, v in self.table3.items()},
                "solved": {key(k): v for k, v in self.solved.items()},
                "paper_table2": PAPER_TABLE2, "paper_table3": PAPER_TABLE3,
                "rows": self.rows}


def paper_tables(envs=("env3", "env4", "env5", "env6"),
                 systems=("single_integrator", "double_integrator"), modes=("ct", "dt"),
                 planners=("rrt", "sst"), n_plans=10, n_rollouts=500, sst_time=1.0,
                 fine_steps=None, seed=0, workers=1, callback=None):
    """The paper's experiment (section V.C–D): plan, simulate, tabulate.

    For every environment, system, mode and planner: ``n_plans`` plans (seeds spawned from
    ``seed``), each simulated with ``n_rollouts`` rollouts. RRT stops at its first solution
    (within 30 s single / 60 s double integrator); SST runs ``sst_time`` seconds or to its
    first solution. The paper used 100 plans × 5000 rollouts.

    Parameters
    ----------
    envs : sequence of str
        Suite environments (the paper's tables use env3–env6).
    systems : sequence of str
        ``"single_integrator"`` and/or ``"double_integrator"``.
    modes : sequence of str
        ``"ct"`` and/or ``"dt"``.
    planners : sequence of str
        ``"rrt"`` and/or ``"sst"``.
    n_plans : int
        Plans per cell.
    n_rollouts : int
        Rollouts per plan.
    sst_time : float
        SST's planning budget in seconds.
    fine_steps : int, optional
        Fine steps per interval (``4 m`` by default).
    seed : int
        Root seed; plan ``i`` of every cell uses the ``i``-th spawned child.
    workers : int
        Processes to spread the plans over (1: in this process).
    callback : callable, optional
        ``callback(done, total)`` after each plan.

    Returns
    -------
    PaperTables
    """
    n_plans = _positive_int("n_plans", n_plans)
    n_rollouts = _positive_int("n_rollouts", n_rollouts)
    workers = _positive_int("workers", workers)
    specs = run_specs(systems, envs, planners, modes, runs=n_plans, seed=seed,
                      sst_time=float(sst_time), validate=n_rollouts, fine_steps=fine_steps)
    if workers == 1:
        records = []
        for i, spec in enumerate(specs):
            records.append(run(spec))
            if callback is not None:
                callback(i + 1, len(specs))
    else:
        progress = None if callback is None else (lambda done, total, _: callback(done, total))
        records = sweep(specs, workers=workers, progress=progress)
    rows = [dataclasses.asdict(r) for r in records]
    settings = {"envs": list(envs), "systems": list(systems), "modes": list(modes),
                "planners": list(planners), "n_plans": n_plans, "n_rollouts": n_rollouts,
                "sst_time": sst_time, "fine_steps": fine_steps, "seed": seed}
    return PaperTables(rows, settings)


def _positive_int(name, v):
    if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
        raise ArgumentError(f"{name} must be a positive integer; got {v!r}.", name)
    return int(v)


class ScriptOptions(typing.NamedTuple):
    """What an example or experiment script was asked (:func:`script_options`).

    Parameters
    ----------
    out : Path
        The output directory (created).
    quick : bool
        Short budgets (``--quick`` or ``SYMGBT_QUICK=1``).
    seed : int
        The seed.
    """

    out: Path
    quick: bool
    seed: int


def script_options(doc, argv=None, seed=0):
    """The options every example script takes: ``--out DIR`` (created; default ``out``),
    ``--quick`` (or ``SYMGBT_QUICK=1`` in the environment: short budgets) and ``--seed``.
    Arguments it does not know are ignored, so a script also runs as a notebook.

    Parameters
    ----------
    doc : str
        The script's docstring (its first line is the description).
    argv : list of str, optional
        The arguments (``sys.argv[1:]`` by default).
    seed : int
        The default seed.

    Returns
    -------
    ScriptOptions
    """
    description = doc.strip().splitlines()[0] if doc and doc.strip() else None
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", default="out", help="directory for the figures and results")
    parser.add_argument("--quick", action="store_true", help="short budgets")
    parser.add_argument("--seed", type=int, default=seed)
    args, _ = parser.parse_known_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return ScriptOptions(out, bool(args.quick or os.environ.get("SYMGBT_QUICK") == "1"),
                         args.seed)
