"""The fixed cost of a plan: what ``sg.plan`` spends beyond its search.

For gbt-empty (its planner settings) and env4 (both systems), ``--runs`` CT-RRT plans (seeds
0..runs-1) after one warm-up plan (the kernel compiled and loaded): the wall time of
``sg.plan`` minus the search (``stats["elapsed"]``), split into the setup before the search
(``stats["setup_time"]``: the model, its feasibility screen, the kernel, the steering, the
tree) and what follows it (the plan's belief, the result). Then the same with the start
moved and its Σ scaled for every plan (as a replan does: what depends on the start is
computed afresh). Medians, ms.

Prints the table and writes ``benchmarks/results/bench_fixed_cost.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_fixed_cost.py [--runs 20]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

ROOT = Path(__file__).resolve().parent.parent
CELLS = [("gbt-empty", "single_integrator"), ("env4", "single_integrator"),
         ("env4", "double_integrator")]


def measure(problem, settings, runs, moved):
    rows = []
    rng = np.random.default_rng(0)
    for seed in range(runs):
        p = problem
        if moved:     # a replan's start: the mean moved, another Σ, Λ = 0
            b = problem.start
            mean = b.mean.copy()
            mean[list(problem.system.position)] += rng.uniform(-0.5, 0.5, 2)
            p = problem.replace(start=sg.GaussianBelief(mean, b.Sigma * rng.uniform(0.8, 1.2),
                                                        None))
        t = time.perf_counter()
        r = sg.plan(p, seed=seed, time_limit=30, **settings)
        wall = time.perf_counter() - t
        st = r.stats
        rows.append({"wall": wall, "search": st["elapsed"], "setup": st["setup_time"],
                     "fixed": wall - st["elapsed"],
                     "after": wall - st["elapsed"] - st["setup_time"], "solved": r.solved})
    return {k: statistics.median(r[k] for r in rows) * 1e3
            for k in ("wall", "search", "setup", "after", "fixed")} | {
        "solved": sum(r["solved"] for r in rows), "runs": runs}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args()
    out = {"machine": machine(), "runs": args.runs, "rows": []}
    print("| problem | system | start | fixed (ms) | setup | after the search | search | "
          "solved |")
    print("|---|---|---|---|---|---|---|---|")
    for env, system in CELLS:
        p = sg.benchmarks.problem(env, system=system)
        settings = sg.benchmarks.planner_settings(env)
        sg.plan(p, seed=0, time_limit=30, **settings)       # warm-up: kernel compiled
        for moved in (False, True):
            m = measure(p, settings, args.runs, moved)
            m.update(env=env, system=system, start="moved" if moved else "same")
            out["rows"].append(m)
            print(f"| {env} | {system} | {m['start']} | {m['fixed']:.1f} | {m['setup']:.1f} | "
                  f"{m['after']:.1f} | {m['search']:.1f} | {m['solved']}/{m['runs']} |")
    path = ROOT / "benchmarks" / "results" / "bench_fixed_cost.json"
    path.write_text(json.dumps(out, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
