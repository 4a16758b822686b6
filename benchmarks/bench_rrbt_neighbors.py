"""CT-RRBT with no neighbours until its first solution (the default,
``neighbors_until_solution=0``: a tree, then every vertex joined to its neighbours) beside
``max_neighbors`` neighbours from the start (``neighbors_until_solution=None``) on the
GaussianBeliefTrees scenes: the time to a first solution and the best cost after 3 s, 10 s
and at the budget.

Seeds 0..runs-1 with a time budget, each setting in its own process at the same time (one
per core), so that the machine's phases hit both alike. Prints a table and writes
``benchmarks/results/bench_rrbt_neighbors.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_rrbt_neighbors.py [--runs 10] [--budget 30]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import symgbt as sg
from symgbt.experiments import machine
from symgbt.planners import TimeLimit

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = {"none until the first solution (default)": {},
            "max_neighbors from the start": {"neighbors_until_solution": None}}
CHECKPOINTS = (3.0, 10.0)


def runs(label, seeds, budget, scenes):
    """Every scene and seed under one setting: the first solution and the costs."""
    rows = []
    for scene in scenes:
        p = sg.benchmarks.problem(scene)
        settings = {**sg.benchmarks.planner_settings(scene, "rrbt"), **SETTINGS[label]}
        for seed in range(seeds):
            r = sg.plan(p, "rrbt", "ct", seed=seed, stop=TimeLimit(budget), **settings)
            history = r.stats["cost_history"]
            rows.append({"scene": scene, "seed": seed,
                         "first": r.stats["time_to_first_solution"],
                         **{f"cost_{t:g}s": min([c for s, _, c in history if s <= t],
                                                default=math.inf) for t in CHECKPOINTS},
                         "cost": float(r.cost) if r.solved else math.inf,
                         "vertices": r.stats["vertices"],
                         "propagations": r.stats["propagations"]})
    return rows


def _median(values):
    return statistics.median(math.inf if v is None else v for v in values)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--budget", type=float, default=30.0)
    ap.add_argument("--scenes", nargs="+", default=list(sg.benchmarks.SCENES))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "bench_rrbt_neighbors.json"))
    args = ap.parse_args(argv)
    with ProcessPoolExecutor(len(SETTINGS)) as pool:
        futures = {label: pool.submit(runs, label, args.runs, args.budget, args.scenes)
                   for label in SETTINGS}
        results = {label: f.result() for label, f in futures.items()}
    out = {"machine": machine(), "runs": args.runs, "budget": args.budget,
           "settings": SETTINGS, "rows": results}
    costs = [f"cost_{t:g}s" for t in CHECKPOINTS] + ["cost"]
    print("| scene | neighbours | solved | first solution, median (s) | "
          + " | ".join(f"cost after {t:g} s" for t in (*CHECKPOINTS, args.budget))
          + " | vertices |")
    print("|---|---|---|---|" + "---|" * len(costs) + "---|")
    for scene in args.scenes:
        for label, rows in results.items():
            mine = [r for r in rows if r["scene"] == scene]
            solved = sum(r["first"] is not None for r in mine)
            print(f"| {scene} | {label} | {solved}/{len(mine)} | "
                  f"{_median(r['first'] for r in mine):.3f} | "
                  + " | ".join(f"{_median(r[c] for r in mine):.1f}" for c in costs)
                  + f" | {_median(r['vertices'] for r in mine):.0f} |")
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
