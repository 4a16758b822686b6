"""The ``symgbt`` command.

    symgbt plan --env env6 --system double_integrator --planner sst --mode ct --out DIR
    symgbt validate DIR/plan.json --rollouts 5000
    symgbt execute DIR/plan.json [--replan] [--runs 100] [--reveal T X0 Y0 X1 Y1]
    symgbt certify DIR/plan.json [--substeps M]
    symgbt bench --runs 20 --workers 2 --out DIR [--validate 1000] [--scheduler ADDRESS]
                 [--planners rrt sst rrbt] [--envs env1 gbt-narrow] [--format ompl]
    symgbt envs
    symgbt plot DIR/plan.json

Every failure ends the command with a one-line message on standard error and exit status 2
(``SYMGBT_DEBUG=1`` prints the traceback as well); ``plan`` exits with 1 when the search
ended without reaching the goal, ``certify`` when the plan is not certified. Long work
(``bench``, ``validate``, a plan with a time limit) shows a progress bar (tqdm) on standard
error.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
import traceback
from pathlib import Path

from ._version import __version__
from .errors import SymgbtError


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(kind, low, strict):
    """An argparse type: a number of ``kind`` above ``low`` (or at least, if not strict)."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}") from None
        if not (value > low if strict else value >= low) or value != value:
            rel = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"expected a number {rel} {low:g}; got {text!r}")
        return value
    parse.__name__ = kind.__name__
    return parse


_POS_INT = _number(int, 0, True)
_NONNEG_INT = _number(int, 0, False)
_POS_FLOAT = _number(float, 0.0, True)


def build_parser():
    """The argument parser of the ``symgbt`` command.

    Returns
    -------
    argparse.ArgumentParser
    """
    from . import benchmarks, models
    from .barriers import CHECKS
    from .planners import OMPL_PLANNERS, PLANNERS

    parser = _Parser(
        prog="symgbt",
        description="Continuous-time Gaussian belief trees for motion planning under uncertainty.",
    )
    parser.add_argument("--version", action="version", version=f"symgbt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("plan", help="plan on a built-in or TOML problem; write plan and PNG")
    p.add_argument("--env", default="env6", choices=benchmarks.names() + benchmarks.scene_names(),
                   help="a suite environment, or a GaussianBeliefTrees scene (gbt-...)")
    p.add_argument("--system", default="single_integrator",
                   choices=benchmarks.SYSTEMS + tuple(benchmarks.ROBOT_SETTINGS),
                   help="an integrator of the suite or a built-in nonlinear robot")
    p.add_argument("--control-limit", type=_POS_FLOAT, default=10.0)
    p.add_argument("--problem", metavar="FILE", help="a TOML problem (overrides --env)")
    p.add_argument("--planner", choices=PLANNERS + OMPL_PLANNERS, default=None)
    p.add_argument("--mode", choices=models.MODES, default=None)
    p.add_argument("--seed", type=_NONNEG_INT, default=None)
    p.add_argument("--time-limit", type=_POS_FLOAT, default=None,
                   help="seconds (default: the file's, else 30)")
    p.add_argument("--max-iterations", type=_POS_INT, default=None,
                   help="iteration budget (with or instead of the time limit)")
    p.add_argument("--risk", choices=("uniform", "tight"))
    p.add_argument("--check", choices=CHECKS)
    p.add_argument("--barrier-rate", type=_POS_FLOAT)
    p.add_argument("--refine", action="store_true",
                   help="refine the solutions by convex programming (sg.refine)")
    p.add_argument("--refine-allocation", choices=("fixed", "optimal"), default=None,
                   help="the refinement's risks (implies --refine)")
    p.add_argument("--task", metavar="FORMULA", default=None,
                   help="a temporal-logic task, e.g. 'F[0,15] A & G[0,20] !B' (with --regions)")
    p.add_argument("--regions", metavar="FILE", default=None,
                   help="a TOML file of the task's regions: one table each, lo/hi or H/g")
    p.add_argument("--out", default="out", help="output directory")

    v = sub.add_parser("validate", help="Monte Carlo on a saved plan")
    v.add_argument("plan", help="a plan.json written by `symgbt plan`")
    v.add_argument("--rollouts", type=_POS_INT, default=5000)
    v.add_argument("--seed", type=_NONNEG_INT, default=0)
    v.add_argument("--fine-steps", type=_POS_INT, default=None)
    v.add_argument("--out", default=None, help="output directory (default: the plan's)")

    e = sub.add_parser("execute", help="fly a saved plan on the true system, replanning or not")
    e.add_argument("plan", help="a plan.json written by `symgbt plan`")
    e.add_argument("--replan", action="store_true", help="replan (sg.Replanning's defaults)")
    e.add_argument("--replan-time", type=_POS_FLOAT, default=1.0, metavar="SECONDS",
                   help="the budget of one replan")
    e.add_argument("--runs", type=_POS_INT, default=100, help="runs counted (one is drawn)")
    e.add_argument("--seed", type=_NONNEG_INT, default=0)
    e.add_argument("--reveal", type=float, nargs=5, action="append", default=[],
                   metavar=("T", "X0", "Y0", "X1", "Y1"),
                   help="a box [X0, X1] x [Y0, Y1] revealed at time T (repeatable)")
    e.add_argument("--animate", action="store_true", help="also write run.gif")
    e.add_argument("--out", default=None, help="output directory (default: the plan's)")

    c = sub.add_parser("certify", help="prove a saved plan safe at every instant, or not")
    c.add_argument("plan", help="a plan.json written by `symgbt plan`")
    c.add_argument("--substeps", type=_POS_INT, default=None,
                   help="sub-intervals per measurement interval (default: the plan's)")
    c.add_argument("--out", default=None, help="output directory (default: the plan's)")

    b = sub.add_parser("bench", help="Table I (and II-III) over the suite")
    b.add_argument("--systems", nargs="+", default=list(benchmarks.SYSTEMS),
                   choices=benchmarks.SYSTEMS)
    b.add_argument("--envs", nargs="+", default=benchmarks.names(),
                   choices=benchmarks.names() + benchmarks.scene_names())
    b.add_argument("--planners", nargs="+", default=["rrt", "sst"],
                   choices=PLANNERS + OMPL_PLANNERS)
    b.add_argument("--modes", nargs="+", default=list(models.MODES), choices=models.MODES)
    b.add_argument("--runs", type=_POS_INT, default=20)
    b.add_argument("--seed", type=_NONNEG_INT, default=0)
    b.add_argument("--time-limit", type=_POS_FLOAT, default=None)
    b.add_argument("--sst-time", type=_POS_FLOAT, default=None)
    b.add_argument("--control-limit", type=_POS_FLOAT, default=10.0)
    b.add_argument("--validate", type=_NONNEG_INT, default=0, metavar="ROLLOUTS",
                   help="Monte-Carlo rollouts per plan (Tables II-III)")
    group = b.add_mutually_exclusive_group()
    group.add_argument("--workers", type=_POS_INT, default=None)
    group.add_argument("--scheduler", default=None, help="address of a Dask scheduler")
    b.add_argument("--out", default="bench")
    b.add_argument("--format", nargs="+", default=["tables"], choices=("tables", "ompl"),
                   help="ompl: also write OMPL benchmark logs (OUT/ompl/*.log) for "
                        "ompl_benchmark_statistics.py and Planner Arena")
    b.add_argument("--ompl-tools", nargs="+", default=None, metavar="PLANNER",
                   choices=[p.removeprefix("ompl:") for p in OMPL_PLANNERS],
                   help="also run these OMPL control planners through ompl.tools.Benchmark "
                        "itself on every problem of the sweep (OUT/ompl/*_ompl_tools.log; "
                        "the extra symgbt[ompl]); with --format ompl, OUT/ompl/benchmark.db "
                        "holds every log")
    again = b.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="skip the runs already in OUT/runs.jsonl and complete the tables")
    again.add_argument("--force", action="store_true",
                       help="start over, discarding OUT/runs.jsonl")

    sub.add_parser("envs", help="list the built-in problems")

    pl = sub.add_parser("plot", help="redraw a saved plan")
    pl.add_argument("plan", help="a plan.json written by `symgbt plan`")
    pl.add_argument("--out", default=None, help="PNG file (default: next to the plan)")
    return parser


def main(argv=None):
    """Entry point of the ``symgbt`` console script.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return {"plan": _plan, "validate": _validate, "execute": _execute, "certify": _certify,
                "bench": _bench, "envs": _envs, "plot": _plot}[args.command](args)
    except KeyboardInterrupt:
        print(f"symgbt {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # every failure is one line and status 2, never a traceback
        if os.environ.get("SYMGBT_DEBUG"):
            traceback.print_exc()
        what = "" if isinstance(exc, SymgbtError | OSError) else f"{type(exc).__name__}: "
        line = " ".join(str(exc).split()) or type(exc).__name__
        print(f"symgbt {args.command}: error: {what}{line}", file=sys.stderr)
        return 2


# --------------------------------------------------------------------------- files
def _input_file(option, path):
    """``path`` as a readable file, or an error naming the option."""
    p = Path(path)
    if not p.exists():
        raise SymgbtError(f"{option}: {str(p)!r} does not exist.", option)
    if not p.is_file():
        raise SymgbtError(f"{option}: {str(p)!r} is not a file.", option)
    if not os.access(p, os.R_OK):
        raise SymgbtError(f"{option}: {str(p)!r} cannot be read.", option)
    return p


def _output_dir(option, path):
    """``path`` created as a directory and written to once, before any work is done."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".symgbt-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SymgbtError(f"{option}: {str(p)!r} cannot be written to "
                          f"({exc.strerror or exc}).", option) from None
    return p


# --------------------------------------------------------------------------- commands
def _plan(args):
    import numpy as np

    from . import benchmarks
    from .io import load_toml
    from .plan import PlanStatus
    from .planners import plan as make_plan
    from .planners import planner as make_planner

    out = _output_dir("--out", args.out)
    settings = {}
    if args.problem:
        problem, settings = load_toml(_input_file("--problem", args.problem))
        name = Path(args.problem).stem
    else:
        problem = benchmarks.problem(args.env, args.system, args.control_limit)
        name = args.env if args.env in benchmarks.SCENES else f"{args.env} {args.system}"
        settings = benchmarks.planner_settings(args.env, args.planner or "rrt")
    changes = {k: v for k, v in (("risk", args.risk), ("check", args.check),
                                 ("barrier_rate", args.barrier_rate)) if v is not None}
    if (args.task is None) != (args.regions is None):
        raise SymgbtError("--task and --regions go together: a formula and the file of the "
                          "regions it names.", "--task")
    if args.task is not None:
        from .io import load_regions
        from .tasks import TemporalTask

        changes["task"] = TemporalTask(args.task, load_regions(_input_file("--regions",
                                                                           args.regions)))
    if changes:
        problem = problem.replace(**changes)
    # the command line overrides the file's [planner] table; the rest of it are parameters
    planner = args.planner or settings.pop("name", "rrt")
    mode = args.mode or settings.pop("mode", "ct")
    seed = settings.pop("seed", 0) if args.seed is None else args.seed
    limit = settings.pop("time_limit", None if args.max_iterations else 30.0) \
        if args.time_limit is None else args.time_limit
    for k in ("name", "mode", "seed", "time_limit"):
        settings.pop(k, None)
    if args.refine or args.refine_allocation:
        settings["refine"] = True
    if args.refine_allocation:
        settings["refine_allocation"] = args.refine_allocation
    algo = make_planner(planner, **settings)
    bar = _Progress(limit, unit="s") if limit else None

    def progress(iteration, nodes, best, elapsed):
        bar.update_to(round(min(elapsed, limit), 1),
                      f"{iteration} iterations, {nodes} nodes, best {best:.1f}")

    try:
        res = make_plan(problem, algo, mode, seed=seed, time_limit=limit,
                        max_iterations=args.max_iterations,
                        callback=progress if bar is not None else None, callback_every=20)
    finally:
        if bar is not None:
            bar.close()
    res.save(out / "plan.json")
    if res.plan is not None:
        b = res.plan.belief
        np.savez(out / "plan.npz", controls=res.plan.controls, gain=res.plan.gain,
                 times=b.times, means=b.means, Sigma=b.Sigma, Lambda=b.Lambda)
    if res.status in (PlanStatus.INVALID_START, PlanStatus.INVALID_GOAL):
        raise SymgbtError(f"{res.status.value}: {res.message} (wrote {out / 'plan.json'})")
    written = [out / "plan.json"] + ([out / "plan.npz"] if res.plan is not None else [])
    try:  # the work is saved: a figure that cannot be drawn is reported, not fatal
        written.append(_draw_result(res, out / "plan.png", tree=getattr(algo, "tree_", None),
                                    title=name))
    except Exception as exc:  # noqa: BLE001
        print(f"symgbt plan: warning: no figure ({type(exc).__name__}: {exc})", file=sys.stderr)
    st = res.stats
    t1 = st.get("time_to_first_solution")
    stopped = " (interrupted)" if st.get("interrupted") else ""
    refined = ""
    if "unrefined_cost" in st and res.solved:
        refined = (f" (refined from {st['unrefined_cost']:.2f} in {st['refine_time']:.2f} s, "
                   f"{len(st['refinements'])} refinements)")
    print(f"{mode.upper()}-{planner.upper()} on {name}: {res.status.value}{stopped}; cost "
          f"{res.cost:.2f}{refined}; first solution {'—' if t1 is None else f'{t1:.3f} s'}; "
          f"{st['elapsed']:.2f} s, {st['iterations']} iterations, {st['nodes']} nodes")
    print("wrote " + ", ".join(str(p) for p in written))
    if st.get("interrupted"):
        return 130
    return 0 if res.solved else 1


def _draw_result(res, path, tree=None, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plotting import plot_plan, plot_tree, plot_workspace

    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    plot_workspace(res.problem, ax=ax)
    if tree is not None:
        plot_tree(tree, ax=ax, position=res.problem.system.position, dt=res.problem.system.dt)
    if res.plan is not None:
        plot_plan(res.plan, ax=ax, at="measurements",
                  label=f"{res.mode.upper()}-{res.planner.upper()} (cost {res.cost:.1f})")
    ax.set_title(f"{title}: {res.status.value}", fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _load(path):
    from .plan import PlanResult

    res = PlanResult.load(_input_file("PLAN", path))
    if res.plan is None or res.problem is None:
        raise SymgbtError(f"{path} holds no plan (status {res.status.value}).", "PLAN")
    return res


def _validate(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .montecarlo import evaluate
    from .plotting import plot_montecarlo

    res = _load(args.plan)
    out = _output_dir("--out", args.out if args.out else Path(args.plan).parent)
    bar = _Progress(args.rollouts, unit="rollouts")
    try:
        rep = evaluate(res.problem, res.plan, n_rollouts=args.rollouts, seed=args.seed,
                       fine_steps=args.fine_steps, chunk_size=500,
                       progress=lambda done, total: bar.update_to(done))
    finally:
        bar.close()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), width_ratios=[1, 1.3])
    plot_montecarlo(rep, res.problem, ax=axes)
    fig.tight_layout()
    fig.savefig(out / "validation.png", dpi=120)
    plt.close(fig)
    (out / "validation.json").write_text(json.dumps(rep.to_dict()))
    print(f"{rep.n_rollouts} rollouts of the {res.mode.upper()} plan: success "
          f"{rep.success_probability:.4f} (collision-free {rep.collision_free_probability:.4f}, "
          f"goal {rep.goal_probability:.4f}); max p̂ {rep.max_violation_probability:.4f} at "
          f"t = {rep.max_violation_time:.2f} s (upper bound {rep.max_violation_upper:.4f}); "
          f"chance constraint {'held' if rep.chance_constraint_satisfied else 'VIOLATED'} "
          f"(P_safe {rep.p_safe:g})")
    print(f"wrote {out / 'validation.png'}, {out / 'validation.json'}")
    return 0


def _execute(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .execution import Replanning, execute
    from .geometry import Box
    from .montecarlo import runs
    from .plotting import animate_run

    res = _load(args.plan)
    out = _output_dir("--out", args.out if args.out else Path(args.plan).parent)
    reveal = [(t, Box([x0, y0], [x1, y1])) for t, x0, y0, x1, y1 in args.reveal]
    replan = Replanning(time_limit=args.replan_time) if args.replan else False
    run = execute(res.problem, res.plan, seed=args.seed, replan=replan, reveal=reveal)
    run.plot(res.problem)
    plt.gcf().savefig(out / "run.png", dpi=120)
    plt.close("all")
    wrote = [out / "run.png"]
    if args.animate:
        wrote.append(animate_run(res.problem, run, out / "run.gif"))
    bar = _Progress(args.runs, unit="runs")
    try:
        rep = runs(res.problem, res.plan, n_runs=args.runs, seed=args.seed, replan=replan,
                   reveal=reveal, progress=lambda done, total: bar.update_to(done))
    finally:
        bar.close()
    (out / "runs.json").write_text(json.dumps(rep.to_dict()))
    wrote.append(out / "runs.json")
    print(f"one run: {run}")
    print(f"{rep.n_runs} runs {'with' if args.replan else 'without'} replanning: success "
          f"{rep.success_probability:.3f} (lower bound {rep.success_lower:.3f}; goal "
          f"{rep.goal_probability:.3f}, collision-free {rep.collision_free_probability:.3f}, "
          f"controls in U {rep.control_ok_probability:.3f}), {rep.replans_per_run:.2f} "
          f"replans per run")
    print("wrote " + ", ".join(str(w) for w in wrote))
    return 0


def _certify(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .certificate import certify

    res = _load(args.plan)
    out = _output_dir("--out", args.out if args.out else Path(args.plan).parent)
    cert = certify(res.problem, res.plan, substeps=args.substeps)
    (out / "certificate.json").write_text(json.dumps(cert.to_dict()))
    try:
        tight = cert.risk is not None
        fig, ax = plt.subplots(2 if tight else 1, 1, figsize=(9, 6.5 if tight else 4.5),
                               sharex=True)
        cert.plot(ax=ax)
        fig.tight_layout()
        fig.savefig(out / "certificate.png", dpi=120)
        plt.close(fig)
        wrote = f"{out / 'certificate.png'}, {out / 'certificate.json'}"
    except Exception as exc:  # the verdict stands without its figure
        print(f"symgbt certify: warning: the figure failed ({exc})", file=sys.stderr)
        wrote = str(out / "certificate.json")
    print(cert.summary())
    print(f"wrote {wrote}")
    return 0 if cert.valid else 1


class _Progress:
    """A tqdm progress bar on standard error.

    Parameters
    ----------
    total : float
        What complete is (runs, rollouts or seconds).
    unit : str
        Its unit.
    stream : file, optional
        Where to draw (standard error by default).
    disable : bool or None
        True: no bar; None: a bar only when ``stream`` is a terminal.
    """

    def __init__(self, total, unit="runs", stream=None, disable=False):
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit=unit, file=sys.stderr if stream is None else stream,
                        disable=disable, dynamic_ncols=True, leave=True)

    def update_to(self, done, note=None):
        """Move the bar to ``done`` (with an optional note after it)."""
        self.bar.update(done - self.bar.n)
        if note is not None:
            self.bar.set_postfix_str(note, refresh=False)

    def __call__(self, done, total, record=None):
        # experiments.sweep's progress(done, total, record)
        self.update_to(done)

    def close(self):
        """End the bar."""
        self.bar.close()


def _bench(args):
    import matplotlib

    matplotlib.use("Agg")

    from . import experiments

    specs = experiments.run_specs(args.systems, args.envs, args.planners, args.modes,
                                  args.runs, args.seed, args.time_limit, args.sst_time,
                                  args.control_limit, args.validate)
    out = _output_dir("--out", args.out)
    jsonl = out / "runs.jsonl"
    todo = specs
    if jsonl.exists() and jsonl.stat().st_size and not args.force:
        if not args.resume:
            raise SymgbtError(f"--out: {str(jsonl)!r} already holds records; give --resume to "
                              "complete that sweep or --force to start over.", "--out")
        done, skipped = experiments.read_records(jsonl)
        keys = {experiments.run_key(r) for r in done}
        todo = [sp for sp in specs if experiments.run_key(sp) not in keys]
        print(f"resuming: {len(specs) - len(todo)} of {len(specs)} runs already in {jsonl}"
              + (f" ({skipped} incomplete lines skipped)" if skipped else ""), file=sys.stderr)
    elif args.force and jsonl.exists():
        jsonl.unlink()
    t0 = time.time()
    interrupted = False
    started = datetime.datetime.now()
    bar = _Progress(len(todo))
    try:
        if todo:
            experiments.sweep(todo, out=jsonl, workers=args.workers, scheduler=args.scheduler,
                              progress=bar)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    wall = time.time() - t0
    wanted = {experiments.run_key(sp) for sp in specs}
    records = [r for r in (experiments.read_records(jsonl)[0] if jsonl.exists() else [])
               if experiments.run_key(r) in wanted]
    _bench_tables(args, out, records, len(specs), wall)
    logs = []
    if "ompl" in args.format:
        logs = experiments.write_ompl_logs(records, out / "ompl", seed=args.seed,
                                           started=started)
    if args.ompl_tools and not interrupted:
        for env, system, limit in sorted({(sp.env, sp.system, sp.time_limit) for sp in specs}):
            logs.append(experiments.ompl_tools_benchmark(
                env, system, args.ompl_tools, args.modes[0], args.runs, limit, out / "ompl",
                args.validate, args.seed))
    if logs:
        print("wrote " + ", ".join(str(p) for p in logs) + " (OMPL benchmark logs: "
              "ompl_benchmark_statistics.py LOG ... -d benchmark.db, then open the database "
              "in Planner Arena)")
    if logs and "ompl" in args.format and args.ompl_tools:
        from ompl.tools import readBenchmarkLog

        db = out / "ompl" / "benchmark.db"
        db.unlink(missing_ok=True)
        readBenchmarkLog(str(db), [str(p) for p in logs], False)
        print(f"wrote {db} (every log above, for Planner Arena)")
    if interrupted:
        print(f"symgbt bench: interrupted after {len(records)} of {len(specs)} runs; the "
              f"tables cover those; `--resume` completes the sweep", file=sys.stderr)
        return 130
    return 0


def _bench_tables(args, out, records, n_specs, wall):
    import matplotlib.pyplot as plt

    from . import experiments
    from .plotting import plot_bench

    experiments.write_csv(records, out / "runs.csv")
    table = experiments.table1(records)
    cmd = "symgbt bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else \
        f"symgbt bench --runs {args.runs}"
    md = (f"Produced by `{cmd}` ({len(records)} of {n_specs} runs, {wall:.0f} s, symgbt "
          f"{__version__}).\n"
          "Time: time to first solution (s) of the solved runs; cost: path length at the end of "
          "the run (RRT: first solution; SST: after its anytime budget).\n\n"
          + experiments.table_markdown(table))
    (out / "table1.md").write_text(md)
    (out / "table1.json").write_text(json.dumps(
        {" ".join(k): v for k, v in table.items()}, indent=1))
    for metric in ("time", "cost"):
        systems = sorted({k[0] for k in table})
        fig, axes = plt.subplots(max(1, len(systems)), 1,
                                 figsize=(10, 3.6 * max(1, len(systems))), squeeze=False)
        for ax, system in zip(axes[:, 0], systems):
            plot_bench({k: v for k, v in table.items() if k[0] == system}, metric, ax=ax)
            ax.set_title(f"{system}, U = [-{args.control_limit:g}, {args.control_limit:g}]²",
                         fontsize=9)
        fig.tight_layout()
        fig.savefig(out / f"bars_{metric}.png", dpi=110)
        plt.close(fig)
    print(md)
    print(f"wrote {out}/runs.jsonl, runs.csv, table1.md, table1.json, bars_time.png, "
          "bars_cost.png")


def _envs(args):
    from . import benchmarks

    def boxes(p):
        return "; ".join(f"[{o.lo[0]:g}, {o.hi[0]:g}]×[{o.lo[1]:g}, {o.hi[1]:g}]"
                         for o in p.obstacles) or "none"

    for name in benchmarks.names():
        p = benchmarks.problem(name)
        print(f"{name}: {benchmarks.describe(name)} — {len(p.obstacles)} obstacles: "
              f"{boxes(p)}")
    print("systems: " + ", ".join(benchmarks.SYSTEMS) + " (workspace [0, 50]², goal "
          "[42, 48]², P_safe 0.1, Δt 0.5, m 10)")
    for robot, cfg in benchmarks.ROBOT_SETTINGS.items():
        lo, hi = cfg["controls"]
        where = " among buildings in [0, 50]²×[0, 20]" if len(cfg["start"]) == 4 else ""
        print(f"robot {robot}: start {tuple(round(v, 3) for v in cfg['start'])}, controls "
              f"{list(lo)} .. {list(hi)}{where} (--system {robot})")
    print()
    for name in benchmarks.scene_names():
        p = benchmarks.problem(name)
        lit = "; ".join(f"[{r.region.bounding_box()[0][0]:g}, {r.region.bounding_box()[1][0]:g}]"
                        f"×[{r.region.bounding_box()[0][1]:g}, "
                        f"{r.region.bounding_box()[1][1]:g}]" for r in p.sensing.regions)
        print(f"{name}: {benchmarks.describe(name)} — obstacles: {boxes(p)}; sensing "
              f"R = 0.1² I in {lit or 'no region'}, 5² I elsewhere; start "
              f"({p.start.mean[0]:g}, {p.start.mean[1]:g})")
    print("scenes: single integrator, workspace [0, 100]², goal a disc of radius 10, "
          "P_safe 0.05, Δt 0.1, edges of 1-20 intervals")
    return 0


def _plot(args):
    res = _load(args.plan)
    path = Path(args.out) if args.out else Path(args.plan).with_suffix(".png")
    _output_dir("--out", path.parent)
    _draw_result(res, path, title=Path(args.plan).stem)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
