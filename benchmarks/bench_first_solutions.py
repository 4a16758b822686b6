"""Time to a first solution of CT-RRBT and CT-SST on the GaussianBeliefTrees scenes, against
the figures issue 26 names (CT-RRBT ≤ 0.45 s on gbt-block and ≤ 3 s on gbt-narrow, CT-SST ≤
0.09 s on gbt-narrow), and of CT-RRBT with its neighbours from the start
(``neighbors_until_solution=None``; the default joins none until the first solution). CT-RRT
runs first, as the issue's table had it beside: each median is also given as a multiple of
CT-RRT's in this run, beside the target as a multiple of CT-RRT's in the issue's table (the
machine there was slower than some since: the multiples compare across machines).

Seeds 0..runs-1, each search stopped at its first solution (``FirstSolution``) or at the
time limit; the scenes' planner settings. To compare two revisions, run the script from
each at the same time, one per core (``PYTHONPATH`` at a ``git worktree`` of the other).

Prints a table and writes ``benchmarks/results/bench_first_solutions.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_first_solutions.py [--runs 10] [--out F]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import symgbt as sg
from symgbt.experiments import machine
from symgbt.planners import FirstSolution, TimeLimit

ROOT = Path(__file__).resolve().parent.parent
#: CT-RRT's medians in the issue's table, on the machine where the targets were set: a target
#: over these is the same target as a multiple of CT-RRT's time in the same run, on any machine.
ISSUE_RRT = {"gbt-block": 0.029, "gbt-narrow": 0.135}
CELLS = [("gbt-block", "rrt", 20.0, None), ("gbt-narrow", "rrt", 20.0, None),
         ("gbt-block", "rrbt", 20.0, 0.45), ("gbt-narrow", "rrbt", 40.0, 3.0),
         ("gbt-narrow", "sst", 20.0, 0.09),
         ("gbt-block", "rrbt neighbors_until_solution=None", 20.0, 0.45),
         ("gbt-narrow", "rrbt neighbors_until_solution=None", 40.0, 3.0)]


def _parameters(planner):
    """``"rrbt"`` or ``"rrbt key=value ..."`` (integers or None): the planner and its
    parameters."""
    kind, *params = planner.split()
    return kind, {k: None if v == "None" else int(v) for k, v in (p.split("=") for p in params)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "bench_first_solutions.json"))
    args = ap.parse_args(argv)
    out = {"machine": machine(), "runs": args.runs, "rows": []}
    print("| scene | planner | solved | first solution, median (s) | target (s) | "
          "× CT-RRT | target × CT-RRT | seeds (s) |")
    print("|---|---|---|---|---|---|---|---|")
    rrt = {}
    for scene, planner, limit, target in CELLS:
        p = sg.benchmarks.problem(scene)
        kind, params = _parameters(planner)
        settings = {**sg.benchmarks.planner_settings(scene, kind), **params}
        times = []
        for seed in range(args.runs):
            r = sg.plan(p, planner=kind, seed=seed, stop=TimeLimit(limit) | FirstSolution(),
                        **settings)
            first = r.stats.get("time_to_first_solution")
            times.append(float("inf") if first is None else first)
        median = statistics.median(times)
        if kind == "rrt":
            rrt[scene] = median
        row = {"scene": scene, "planner": planner, "times": times, "target": target,
               "solved": sum(t < float("inf") for t in times), "median": median,
               "time_limit": limit, "over_rrt": median / rrt[scene],
               "target_over_rrt": None if target is None else target / ISSUE_RRT[scene]}
        out["rows"].append(row)
        ratio = "" if target is None else f"{row['target_over_rrt']:.1f}"
        print(f"| {scene} | {planner} | {row['solved']}/{args.runs} | {median:.3f} | "
              f"{'' if target is None else target} | {row['over_rrt']:.1f} | {ratio} | "
              f"{' '.join(f'{t:.2f}' for t in times)} |", flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
