"""Time to a first solution of CT-RRBT and CT-SST on the GaussianBeliefTrees scenes, against
the figures issue 26 names: CT-RRBT ≤ 0.45 s on gbt-block and ≤ 3 s on gbt-narrow (the C++
RRBT's medians), CT-SST at most half the C++ SSBT's median (≤ 0.0205 s on gbt-empty,
≤ 0.0235 s on gbt-block, ≤ 0.0885 s on gbt-narrow, ≤ 0.027 s on gbt-underwater); and CT-RRBT
with its neighbours from the start (``neighbors_until_solution=None``; the default joins none
until the first solution). CT-RRT runs first, as the issue's table had it beside.

The targets are seconds on the machine where the issue was filed. Two readings carry them to
this machine:

* ``--beside REV`` runs the same cells from revision ``REV`` (a temporary ``git worktree``)
  in a second process at the same time, one per core, and scales each target by the
  baseline's CT-RRT median on this machine over the issue's (``ISSUE_RRT``): the baseline
  revision's CT-RRT is the code of the issue's CT-RRT column, so the ratio is the machines'
  speed. ``--beside 642c135`` is the revision the issue's table was measured at. A cell the
  revision cannot run (a parameter it does not have) is left out of its side.
* without it, each median is also given as a multiple of this revision's CT-RRT median
  beside the target as a multiple of the issue's CT-RRT (a stricter reading, since this
  revision's CT-RRT is faster than the issue's code as well).

Seeds 0..runs-1, each search stopped at its first solution (``FirstSolution``) or at the
time limit, after one untimed iteration of each cell (kernels loaded); the scenes' planner
settings. ``--only sst`` keeps the cells whose planner starts with ``sst`` (and CT-RRT's).
Prints a table and writes ``benchmarks/results/bench_first_solutions.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_first_solutions.py [--runs 10] [--only K]
        [--beside REV] [--out F]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import symgbt as sg
from symgbt.experiments import machine
from symgbt.planners import FirstSolution, TimeLimit

ROOT = Path(__file__).resolve().parent.parent
#: CT-RRT's medians in the issue's table, on the machine where the targets were set.
ISSUE_RRT = {"gbt-empty": 0.025, "gbt-block": 0.029, "gbt-narrow": 0.135,
             "gbt-underwater": 0.036}
#: Half the C++ SSBT's medians in the issue's table.
SST_TARGET = {"gbt-empty": 0.0205, "gbt-block": 0.0235, "gbt-narrow": 0.0885,
              "gbt-underwater": 0.027}
CELLS = [*((scene, "rrt", 20.0, None) for scene in ISSUE_RRT),
         *((scene, "sst", 20.0, target) for scene, target in SST_TARGET.items()),
         ("gbt-block", "rrbt", 20.0, 0.45), ("gbt-narrow", "rrbt", 40.0, 3.0),
         ("gbt-block", "rrbt neighbors_until_solution=None", 20.0, 0.45),
         ("gbt-narrow", "rrbt neighbors_until_solution=None", 40.0, 3.0)]


def _parameters(planner):
    """``"rrbt"`` or ``"rrbt key=value ..."`` (integers or None): the planner and its
    parameters."""
    kind, *params = planner.split()
    return kind, {k: None if v == "None" else int(v) for k, v in (p.split("=") for p in params)}


def _settings(scene, kind):
    """The scene's planner settings; revisions before ``planner_settings(name, planner)``
    took the scene alone."""
    try:
        return sg.benchmarks.planner_settings(scene, kind)
    except TypeError:
        return sg.benchmarks.planner_settings(scene)


def measure(cells, runs):
    """Each cell's first-solution times over seeds ``0..runs-1``: a row per cell, or the
    reason a cell cannot run here."""
    rows = []
    for scene, planner, limit, target in cells:
        p = sg.benchmarks.problem(scene)
        kind, params = _parameters(planner)
        settings = {**_settings(scene, kind), **params}
        row = {"scene": scene, "planner": planner, "target": target, "time_limit": limit}
        try:
            sg.plan(p, planner=kind, seed=0, max_iterations=1, **settings)
        except (TypeError, ValueError) as e:  # a parameter this revision does not have
            rows.append({**row, "unavailable": str(e)})
            continue
        times = []
        for seed in range(runs):
            r = sg.plan(p, planner=kind, seed=seed, stop=TimeLimit(limit) | FirstSolution(),
                        **settings)
            first = r.stats.get("time_to_first_solution")
            times.append(float("inf") if first is None else first)
        rows.append({**row, "times": times, "median": statistics.median(times),
                     "solved": sum(t < float("inf") for t in times)})
    return rows


def _beside(rev, cells, runs, tmp):
    """Start this script's measurement from revision ``rev`` in a worktree under ``tmp``;
    the running process and the worktree's path."""
    worktree = Path(tmp) / "beside"
    subprocess.run(["git", "worktree", "add", "--detach", str(worktree), rev], cwd=ROOT,
                   capture_output=True, check=True)
    env = dict(os.environ, PYTHONPATH=str(worktree), SYMGBT_CACHE_DIR=str(Path(tmp) / "cache"))
    child = subprocess.Popen([sys.executable, __file__, "--child", json.dumps([cells, runs])],
                             env=env, cwd=tmp, stdout=subprocess.PIPE, text=True)
    return child, worktree


def _cell(rows, scene, planner):
    return next((r for r in rows if r["scene"] == scene and r["planner"] == planner
                 and "median" in r), None)


def _fmt(x, digits=3):
    return "" if x is None else f"{x:.{digits}f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--only", default=None,
                    help="keep the cells whose planner starts with this (and CT-RRT's)")
    ap.add_argument("--beside", default=None, metavar="REV",
                    help="run the same cells from this git revision at the same time")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "bench_first_solutions.json"))
    args = ap.parse_args(argv)
    if args.child is not None:  # the baseline's side of --beside
        cells, runs = json.loads(args.child)
        print(json.dumps({"symgbt": sg.__file__, "rows": measure(cells, runs)}))
        return
    cells = [c for c in CELLS if not args.only or c[1].startswith(("rrt", args.only))]
    out = {"machine": machine(), "runs": args.runs, "beside": args.beside}
    with tempfile.TemporaryDirectory(prefix="symgbt-first-") as tmp:
        child = worktree = None
        if args.beside:
            child, worktree = _beside(args.beside, cells, args.runs, tmp)
        try:
            rows = measure(cells, args.runs)
            base = None
            if child is not None:
                stdout, _ = child.communicate()
                if child.returncode:
                    raise SystemExit(f"the run beside at {args.beside} failed")
                base = json.loads(stdout.strip().splitlines()[-1])
        finally:
            if worktree is not None:
                subprocess.run(["git", "worktree", "remove", "--force", str(worktree)],
                               cwd=ROOT, capture_output=True)
    out["rows"] = rows
    if base is not None:
        out["rev"] = subprocess.run(["git", "rev-parse", args.beside], cwd=ROOT, text=True,
                                    capture_output=True).stdout.strip()
        out["beside_rows"] = base["rows"]
        out["beside_symgbt"] = base["symgbt"]
    print("| scene | planner | solved | first solution, median (s) | "
          + (f"{args.beside}, median (s) | × {args.beside} | machine × | target here (s) | "
             if base else "")
          + "target (s) | × CT-RRT | target × CT-RRT | seeds (s) |")
    print("|---|---|---|---|" + ("---|---|---|---|" if base else "") + "---|---|---|---|")
    for row in (r for r in rows if "median" in r):
        rrt = _cell(rows, row["scene"], "rrt")
        row["over_rrt"] = row["median"] / rrt["median"]
        row["target_over_rrt"] = (None if row["target"] is None
                                  else row["target"] / ISSUE_RRT[row["scene"]])
        beside = ""
        if base is not None:
            other = _cell(base["rows"], row["scene"], row["planner"])
            base_rrt = _cell(base["rows"], row["scene"], "rrt")
            row["machine"] = base_rrt["median"] / ISSUE_RRT[row["scene"]]
            row["beside_median"] = None if other is None else other["median"]
            row["target_here"] = (None if row["target"] is None
                                  else row["target"] * row["machine"])
            ratio = None if other is None else row["median"] / other["median"]
            beside = (f"{_fmt(row['beside_median'])} | {_fmt(ratio, 2)} | "
                      f"{row['machine']:.2f} | {_fmt(row['target_here'], 4)} | ")
        print(f"| {row['scene']} | {row['planner']} | {row['solved']}/{args.runs} | "
              f"{row['median']:.4f} | {beside}{'' if row['target'] is None else row['target']}"
              f" | {row['over_rrt']:.2f} | {_fmt(row['target_over_rrt'], 2)} | "
              f"{' '.join(f'{t:.2f}' for t in row['times'])} |", flush=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
