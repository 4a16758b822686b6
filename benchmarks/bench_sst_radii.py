"""CT-SST on the GaussianBeliefTrees scenes with the anchor's radii (δ_BN = 5, δ_s = 1,
:data:`symgbt.benchmarks.SCENE_SST_RADII`, what :func:`symgbt.benchmarks.planner_settings`
gives SST there) beside SST's defaults (5 % and 2.5 % of the workspace diagonal: 7.1 and
3.5): the time to a first solution and the best cost after 5 s and at the budget.

Seeds 0..runs-1, each radius setting in its own process at the same time (one per core),
so that the machine's phases hit both alike. Prints a table and writes
``benchmarks/results/bench_sst_radii.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_sst_radii.py [--runs 5] [--budget 20]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import symgbt as sg
from symgbt.experiments import machine
from symgbt.planners import TimeLimit

ROOT = Path(__file__).resolve().parent.parent
SETTINGS = {"defaults": {}, "anchor's radii": sg.benchmarks.SCENE_SST_RADII}


def runs(label, seeds, budget):
    """Every scene and seed under one radius setting: first solution and costs."""
    rows = []
    for scene in sg.benchmarks.SCENES:
        p = sg.benchmarks.problem(scene)
        settings = {"max_steps": sg.benchmarks.planner_settings(scene)["max_steps"],
                    **SETTINGS[label]}
        for seed in range(seeds):
            r = sg.plan(p, "sst", "ct", seed=seed, stop=TimeLimit(budget), **settings)
            history = r.stats["cost_history"]
            rows.append({"scene": scene, "seed": seed,
                         "first": r.stats["time_to_first_solution"],
                         "cost_5s": min([c for t, _, c in history if t <= 5.0],
                                        default=math.inf),
                         "cost": float(r.cost), "nodes": r.stats["nodes"]})
    return rows


def _median(values):
    return statistics.median(math.inf if v is None else v for v in values)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--budget", type=float, default=20.0)
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)   # a child process's setting
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "bench_sst_radii.json"))
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(runs(args.one, args.runs, args.budget)))
        return
    children = {label: subprocess.Popen(
        [sys.executable, __file__, "--one", label, "--runs", str(args.runs), "--budget",
         str(args.budget)], stdout=subprocess.PIPE, text=True) for label in SETTINGS}
    results = {label: json.loads(c.communicate()[0]) for label, c in children.items()}
    out = {"machine": machine(), "runs": args.runs, "budget": args.budget,
           "settings": SETTINGS, "rows": results}
    print(f"| scene | radii | first solution, median (s) | cost after 5 s | "
          f"cost after {args.budget:g} s | nodes |")
    print("|---|---|---|---|---|---|")
    for scene in sg.benchmarks.SCENES:
        for label, rows in results.items():
            mine = [r for r in rows if r["scene"] == scene]
            print(f"| {scene} | {label} | {_median(r['first'] for r in mine):.3f} | "
                  f"{_median(r['cost_5s'] for r in mine):.1f} | "
                  f"{_median(r['cost'] for r in mine):.1f} | "
                  f"{_median(r['nodes'] for r in mine):.0f} |")
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
