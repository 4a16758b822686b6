"""The nonlinear robots' first solutions on the cells the speed targets name: the unicycle on
env6 and the kinematic car on env4, CT-RRT (and the car with a dynamic domain of two
steering reaches, ``RRT(dynamic_domain=2)``), ``--runs`` seeds each within ``--time`` s.

Only public API, so that the same script measures an older revision side by side (one
process per core, at the same time; the searches of two revisions are identical where the
iteration and node counts are)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_robots.py --label new &
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=/path/to/old/checkout \\
        python benchmarks/bench_robots.py --label old --out /tmp/bench_robots_old.json

Prints a table per cell (solved, median and largest time to the first solution, median
iterations) and writes ``benchmarks/results/bench_robots.json`` (every run, the machine, the
revision's path) unless ``--out`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

RESULTS = Path(__file__).resolve().parent / "results"
CELLS = (("unicycle", "env6", "rrt"), ("kinematic_car", "env4", "rrt"),
         ("kinematic_car", "env4", "rrt dynamic_domain=2"))


def _planner(name):
    """``"rrt"`` or ``"rrt key=value ..."``: the planner with those parameters."""
    kind, *params = name.split()
    return sg.planners.planner(kind, **{k: float(v) for k, v in
                                        (p.split("=") for p in params)})


def run(robot, env, planner, seed, limit):
    """One search to its first solution; its record (None where this revision's planner
    has no such parameter)."""
    p = sg.benchmarks.problem(env, system=robot)
    try:
        algo = _planner(planner)
    except TypeError:
        return None
    r = sg.plan(p, algo, "ct", seed=seed, time_limit=limit,
                stop=sg.planners.FirstSolution())
    st = r.stats
    return {"robot": robot, "env": env, "planner": planner, "seed": seed,
            "solved": bool(r.solved), "first": st.get("time_to_first_solution"),
            "iterations": int(st["iterations"]), "nodes": int(st["nodes"]),
            "elapsed": float(st["elapsed"])}


def summary(runs, limit):
    """A row per cell: solved, median and largest first solution (unsolved runs count as
    the limit in the median), median iterations."""
    rows = []
    for robot, env, planner in CELLS:
        cell = [r for r in runs if (r["robot"], r["env"], r["planner"]) == (robot, env, planner)]
        if not cell:
            continue
        t = [r["first"] if r["solved"] else limit for r in cell]
        rows.append({"cell": f"{robot} {env} {planner}",
                     "solved": f"{sum(r['solved'] for r in cell)}/{len(cell)}",
                     "median (s)": float(np.median(t)), "max (s)": float(np.max(t)),
                     "median iterations": float(np.median([r["iterations"] for r in cell]))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--time", type=float, default=60.0)
    ap.add_argument("--label", default="")
    ap.add_argument("--out", default=str(RESULTS / "bench_robots.json"))
    args = ap.parse_args(argv)
    for robot, env, planner in CELLS[:2]:       # compile (or load) before any clock
        run(robot, env, planner, 0, 0.5)
    runs = []
    for robot, env, planner in CELLS:
        for seed in range(args.runs):
            rec = run(robot, env, planner, seed, args.time)
            if rec is None:
                break
            runs.append(rec)
            print(json.dumps(rec), flush=True)
    rows = summary(runs, args.time)
    print(f"\n{args.label} ({sg.__file__})")
    print(f"{'cell':45s} {'solved':>7s} {'median (s)':>11s} {'max (s)':>9s} {'iterations':>11s}")
    for r in rows:
        print(f"{r['cell']:45s} {r['solved']:>7s} {r['median (s)']:11.3f} {r['max (s)']:9.3f} "
              f"{r['median iterations']:11.0f}")
    Path(args.out).write_text(json.dumps(
        {"label": args.label, "symgbt": sg.__file__, "machine": machine(),
         "settings": vars(args), "summary": rows, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
