"""The steering control among the candidates or not: first solutions of the planners with
``steer=True`` and with ``steer=False`` side by side (one process per setting, at the same
time), for the nonlinear robots on the suite and, beside them, the linear systems.

``steer=None``, the planners' default, takes the model's steering's ``adds_control``: the
LTI least-squares control joins the drawn candidates, the nonlinear Gauss–Newton step does
not. This script is the measurement behind that choice: each cell's solved runs, median and
largest time to the first solution (an unsolved run counts as the limit) and median
iterations, ``--runs`` seeds within ``--time`` s each.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_steer.py [--runs 10] [--time 30]

Prints the table and writes ``benchmarks/results/bench_steer.json`` unless ``--out`` says
otherwise.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

RESULTS = Path(__file__).resolve().parent / "results"
CELLS = ([("unicycle", f"env{i}", "rrt") for i in range(1, 7)]
         + [("unicycle", "env4", "sst"), ("unicycle", "env6", "sst"),
            ("unicycle", "env6", "rrbt"), ("kinematic_car", "env1", "rrt"),
            ("kinematic_car", "env4", "rrt"), ("fixed_wing", "env1", "rrt"),
            ("fixed_wing", "env4", "rrt"), ("single_integrator", "env4", "rrt"),
            ("double_integrator", "env4", "rrt"), ("double_integrator", "env6", "rrt")])


def cells(steer, runs, limit):
    """Every cell's runs with ``steer`` (one process)."""
    out = []
    for robot, env, planner in CELLS:
        p = sg.benchmarks.problem(env, system=robot)
        stop = sg.planners.FirstSolution()
        sg.plan(p, planner, "ct", seed=0, time_limit=0.3, stop=stop, steer=steer)  # compile
        for seed in range(runs):
            r = sg.plan(p, planner, "ct", seed=seed, time_limit=limit, stop=stop, steer=steer)
            out.append({"robot": robot, "env": env, "planner": planner, "steer": steer,
                        "seed": seed, "solved": bool(r.solved),
                        "first": r.stats.get("time_to_first_solution"),
                        "iterations": int(r.stats["iterations"])})
    return out


def summary(runs, limit):
    """A row per cell and setting."""
    rows = []
    for robot, env, planner in CELLS:
        for steer in (True, False):
            cell = [r for r in runs if (r["robot"], r["env"], r["planner"], r["steer"])
                    == (robot, env, planner, steer)]
            t = [r["first"] if r["solved"] else limit for r in cell]
            rows.append({"cell": f"{robot} {env} {planner}", "steer": steer,
                         "solved": f"{sum(r['solved'] for r in cell)}/{len(cell)}",
                         "median (s)": float(np.median(t)), "max (s)": float(np.max(t)),
                         "median iterations": float(np.median([r["iterations"]
                                                               for r in cell]))})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--time", type=float, default=30.0)
    ap.add_argument("--out", default=str(RESULTS / "bench_steer.json"))
    args = ap.parse_args(argv)
    with ProcessPoolExecutor(2) as pool:
        jobs = [pool.submit(cells, steer, args.runs, args.time) for steer in (True, False)]
        runs = [r for j in jobs for r in j.result()]
    rows = summary(runs, args.time)
    print(f"{'cell':32s} {'steer':>6s} {'solved':>7s} {'median (s)':>11s} {'max (s)':>9s} "
          f"{'iterations':>11s}")
    for r in rows:
        print(f"{r['cell']:32s} {str(r['steer']):>6s} {r['solved']:>7s} "
              f"{r['median (s)']:11.3f} {r['max (s)']:9.3f} {r['median iterations']:11.0f}")
    Path(args.out).write_text(json.dumps(
        {"machine": machine(), "settings": vars(args), "summary": rows, "runs": runs},
        indent=1))


if __name__ == "__main__":
    main()
