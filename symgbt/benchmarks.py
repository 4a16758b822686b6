"""The benchmark suite (design.md §4): six 2-D environments for two systems.

Workspace ``[0, 50]²``, ``P_safe = 0.1``, ``Δt = 0.5``, ``m = 10``, ``C = I``, ``R = 0.1 I``,
controls ``U = [−L, L]²`` (``L = 10`` by default), LQR weights ``I``, uniform risk, barrier
check with the default ``λ``; goal box ``[42, 48]²``. Single integrator: ``G = I``,
``Q = 0.1 I``, start ``(5, 5)``; double integrator: noise through the acceleration,
``Q = 0.1 I``, start ``(5, 5, 0, 0)``, velocity keep-in ``[−10, 10]²``; ``Σ₀ = 0.1 I``.

The suite is fixed: it is what the figures of the paper reproduction and the planner
benchmarks refer to.

The harness (:func:`run_specs`, :func:`run`, :func:`sweep`, :func:`table1`) runs planners over
the suite: typed per-run records, seeds spawned from one ``SeedSequence`` (run ``i`` of
every cell uses child ``i``, so cells are paired), runs submitted to a
``concurrent.futures.Executor`` (a local process pool by default, a Dask cluster's executor
when a scheduler address is given), and records appended to a JSON Lines file as they
finish, so an interrupted sweep keeps what it did.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import platform
import socket
from pathlib import Path

import numpy as np

from .belief import GaussianBelief
from .geometry import Box
from .problem import Problem
from .systems import double_integrator, single_integrator

__all__ = ["problem", "names", "describe", "ENVIRONMENTS", "SYSTEMS", "RunSpec", "RunRecord",
           "run_specs", "run", "sweep", "table1", "table_markdown", "write_csv"]

#: Obstacles of each environment, boxes as ``((x_lo, x_hi), (y_lo, y_hi))``.
ENVIRONMENTS = {
    "env1": [((17, 33), (17, 33))],
    "env2": [((10, 21), (23, 40)), ((27, 40), (8, 25))],
    "env3": [((0, 30), (23, 27)), ((38, 50), (23, 27))],
    "env4": [((8, 14), (12, 18)), ((20, 26), (4, 12)), ((18, 24), (20, 28)),
             ((32, 40), (14, 22)), ((10, 18), (34, 42)), ((28, 36), (30, 38)),
             ((40, 46), (28, 34))],
    "env5": [((0, 38), (14, 17)), ((12, 50), (31, 34))],
    "env6": [((0, 23.5), (22, 28)), ((26.5, 50), (22, 28))],
}

#: The two systems of the suite.
SYSTEMS = ("single_integrator", "double_integrator")

_DESCRIPTIONS = {
    "env1": "one central block",
    "env2": "two offset blocks",
    "env3": "a wall with a wide gap",
    "env4": "clutter of seven blocks",
    "env5": "zig-zag between two walls",
    "env6": "a narrow passage (3 units wide)",
}


def names():
    """The environment names, ``["env1", ..., "env6"]``."""
    return list(ENVIRONMENTS)


def describe(name):
    """A one-line description of an environment.

    Parameters
    ----------
    name : str
        Environment name.

    Returns
    -------
    str
    """
    _check_name(name)
    return _DESCRIPTIONS[name]


def _check_name(name):
    if name not in ENVIRONMENTS:
        raise ValueError(f"name must be one of {names()}; got {name!r}.")


def problem(name, system="single_integrator", control_limit=10.0):
    """A problem of the benchmark suite.

    Parameters
    ----------
    name : str
        ``"env1"`` … ``"env6"``.
    system : {"single_integrator", "double_integrator"}
        The robot.
    control_limit : float
        Half-width ``L`` of the control box ``U = [−L, L]²`` (10 in the suite; 1 is the
        paper's Figure 3 variant, for the single integrator only).

    Returns
    -------
    Problem
    """
    _check_name(name)
    if system not in SYSTEMS:
        raise ValueError(f"system must be one of {SYSTEMS}; got {system!r}.")
    L = float(control_limit)
    if not np.isfinite(L) or L <= 0:
        raise ValueError(f"control_limit must be a positive number; got {control_limit!r}.")
    if system == "single_integrator":
        sys_ = single_integrator(dt=0.5, process_noise=0.1, measurement_noise=0.1)
        start = GaussianBelief([5.0, 5.0], 0.1 * np.eye(2))
        velocity = None
    else:
        sys_ = double_integrator(dt=0.5, process_noise=0.1, measurement_noise=0.1)
        start = GaussianBelief([5.0, 5.0, 0.0, 0.0], 0.1 * np.eye(4))
        velocity = Box([-10.0, -10.0], [10.0, 10.0])
    obstacles = [Box([x[0], y[0]], [x[1], y[1]]) for x, y in ENVIRONMENTS[name]]
    return Problem(
        sys_, start, obstacles,
        goal=Box([42.0, 42.0], [48.0, 48.0]),
        bounds=Box([0.0, 0.0], [50.0, 50.0]),
        control_bounds=Box([-L, -L], [L, L]),
        p_safe=0.1,
        velocity_bounds=velocity,
        substeps=10,
        risk="uniform",
        check="barrier",
    )


# --------------------------------------------------------------------------- harness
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
        Budget in seconds (RRT stops at its first solution; SST at the later of
        ``sst_time`` and its first solution).
    sst_time : float
        SST's anytime budget in seconds.
    control_limit : float
        Half-width of ``U``.
    validate : int
        Monte-Carlo rollouts of the plan (0: none).
    fine_steps : int or None
        Monte-Carlo fine steps per interval (``4 m`` when None).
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


def run_specs(systems=SYSTEMS, envs=None, planners=("rrt", "sst"), modes=("ct", "dt"), runs=20,
              seed=0, time_limit=None, sst_time=None, control_limit=10.0, validate=0,
              fine_steps=None):
    """The runs of a sweep, one per cell and run index.

    Parameters
    ----------
    systems, envs, planners, modes : sequence of str
        The cells (``envs`` defaults to all six).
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

    Returns
    -------
    list of RunSpec
    """
    envs = names() if envs is None else list(envs)
    for e in envs:
        _check_name(e)
    for s_ in systems:
        if s_ not in SYSTEMS:
            raise ValueError(f"systems must be among {SYSTEMS}; got {s_!r}.")
    for p_ in planners:
        if p_ not in ("rrt", "sst"):
            raise ValueError(f"planners must be among ('rrt', 'sst'); got {p_!r}.")
    for m_ in modes:
        if m_ not in ("ct", "dt"):
            raise ValueError(f"modes must be among ('ct', 'dt'); got {m_!r}.")
    if int(runs) < 1:
        raise ValueError(f"runs must be a positive integer; got {runs!r}.")
    seeds = [int(c.generate_state(1)[0]) for c in np.random.SeedSequence(seed).spawn(int(runs))]
    out = []
    for system in systems:
        tl = (30.0 if system == "single_integrator" else 60.0) if time_limit is None else time_limit
        st = (1.0 if system == "single_integrator" else 2.0) if sst_time is None else sst_time
        for env in envs:
            for mode in modes:
                for planner in planners:
                    for i, sd in enumerate(seeds):
                        out.append(RunSpec(env, system, planner, mode, i, sd, float(tl),
                                           float(st), float(control_limit), int(validate),
                                           fine_steps))
    return out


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
    from ._version import __version__
    from .montecarlo import evaluate
    from .planners import FirstSolution, TimeLimit
    from .planners import plan as make_plan

    prob = problem(spec.env, system=spec.system, control_limit=spec.control_limit)
    if spec.planner == "sst":
        stop = TimeLimit(spec.time_limit) | (FirstSolution() & TimeLimit(spec.sst_time))
        res = make_plan(prob, "sst", spec.mode, seed=spec.seed, time_limit=None, stop=stop)
    else:
        res = make_plan(prob, "rrt", spec.mode, seed=spec.seed, time_limit=spec.time_limit)
    st = res.stats
    rec = RunRecord(spec.env, spec.system, spec.planner, spec.mode, spec.run, spec.seed,
                    spec.control_limit, res.status.value, res.solved,
                    st.get("time_to_first_solution"), res.cost if res.solved else None,
                    int(st.get("iterations", 0)), int(st.get("nodes", 0)),
                    float(st.get("elapsed", 0.0)), version=__version__,
                    host=socket.gethostname())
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


def write_csv(records, path):
    """Write run records as CSV.

    Parameters
    ----------
    records : sequence of RunRecord
        Run records.
    path : str or Path
        File to write.

    Returns
    -------
    Path
    """
    path = Path(path)
    fields = [f.name for f in dataclasses.fields(RunRecord)]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in records:
            w.writerow(dataclasses.asdict(r) if dataclasses.is_dataclass(r) else r)
    return path


def machine():
    """Python version, platform and host of this machine."""
    return {"python": platform.python_version(), "platform": platform.platform(),
            "host": socket.gethostname()}
