"""OMPL's control planners against symgbt's on the suite and the gbt scenes.

1. **Propagation cost.** One measurement interval propagated and checked through OMPL
   (``SpaceInformation.propagate``: C++ calls the Python propagator, which reads the belief
   from the state, runs the model's check and writes the result) against the model's own
   ``follow`` of the same interval, side by side in one process: the single and the double
   integrator on env4, ``--calls`` random beliefs and controls. The difference is what
   running inside OMPL costs per propagation.
2. **Sweep** (:func:`symgbt.experiments.sweep`, ``--workers`` processes): CT-RRT, CT-SST and
   OMPL's RRT, KPIECE1 and EST on env1–env6 (both systems) and the four gbt scenes, ``--runs``
   seeds, ``--time-limit`` seconds per run (SST: its first solution, then
   ``--sst-time`` s), ``--validate`` Monte-Carlo rollouts per solved plan: solved runs,
   median time to the first solution, median cost (path length) at the end of the run,
   median Monte-Carlo success probability ``p̂`` and its share of plans that keep the
   chance constraint. The records' OMPL logs (``write_ompl_logs``) and one run of
   ``ompl.tools.Benchmark`` itself per problem (OMPL's RRT, KPIECE1, EST; its own log with
   symgbt's columns) go to ``benchmarks/results/ompl/``, and one database of all of them
   (``ompl.tools.readBenchmarkLog``, as ``ompl_benchmark_statistics.py``) for Planner Arena.

Prints the tables and writes ``benchmarks/results/bench_ompl.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_ompl.py [--runs 5] [--workers 2]
        [--only propagation sweep]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt import experiments, models
from symgbt.planners import ompl as so

ROOT = Path(__file__).resolve().parent.parent
PLANNERS = ("rrt", "sst", "ompl:RRT", "ompl:KPIECE1", "ompl:EST")
TOOLS = ("RRT", "KPIECE1", "EST")


def propagation(calls):
    rows = []
    for system in sg.benchmarks.SYSTEMS:
        p = sg.benchmarks.problem("env4", system=system)
        model = models.model(p, "ct")
        model.check_feasible()
        model.prepare()
        ss, space, world = so.setup(p, model, "KPIECE1")
        si = ss.getSpaceInformation()
        rng = np.random.default_rng(0)
        lo, hi = p.sample_bounds
        ulo, uhi = p.control_bounds.bounding_box()
        n, m, b = p.system.n_states, p.system.n_controls, p.start
        cases = []
        for _ in range(calls):
            x = b.mean.copy()
            x[p.sample_indices] = rng.uniform(lo, hi)
            cases.append((x, rng.uniform(ulo, uhi) * 0.5))
        states, ctrls = [], []
        for x, u in cases:
            s = space.space.allocState()
            space.write(s, x, b.Sigma, b.Lambda)
            c = si.allocControl()
            for j in range(m):
                c[j] = float(u[j])
            states.append(s)
            ctrls.append(c)
        end = space.space.allocState()
        best = {"ompl": np.inf, "model": np.inf}
        for _ in range(3):     # interleaved repeats, best of three
            t = time.perf_counter()
            for s, c in zip(states, ctrls):
                si.propagate(s, c, 1, end)
            best["ompl"] = min(best["ompl"], (time.perf_counter() - t) / calls)
            t = time.perf_counter()
            for x, u in cases:
                model.follow(x, b.Sigma, b.Lambda, (u,), 0, p.task, 0, 0.0,
                             stop_on_accept=False)
            best["model"] = min(best["model"], (time.perf_counter() - t) / calls)
        row = {"system": system, "n": n, "state_dim": space.size + len(p.sample_indices) + 1,
               "ompl_us": best["ompl"] * 1e6, "model_us": best["model"] * 1e6,
               "overhead_us": (best["ompl"] - best["model"]) * 1e6,
               "valid_share": world.valid / max(world.propagations, 1)}
        rows.append(row)
    print(f"\npropagation of one interval (best of 3, {calls} calls)")
    print("| system | OMPL propagate (µs) | model.follow (µs) | OMPL's extra (µs) |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['system']} | {r['ompl_us']:.1f} | {r['model_us']:.1f} | "
              f"{r['overhead_us']:.1f} |")
    return rows


def _median(v):
    return statistics.median(v) if v else None


def sweep(runs, workers, time_limit, sst_time, validate):
    envs = list(sg.benchmarks.names()) + list(sg.benchmarks.scene_names())
    specs = experiments.run_specs(sg.benchmarks.SYSTEMS, envs, PLANNERS, ["ct"], runs=runs,
                                  seed=0, time_limit=time_limit, sst_time=sst_time,
                                  validate=validate)
    out = ROOT / "benchmarks" / "results" / "ompl"
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "runs.jsonl"
    jsonl.unlink(missing_ok=True)
    t0 = time.time()
    experiments.sweep(specs, out=jsonl, workers=workers)
    wall = time.time() - t0
    records = experiments.read_records(jsonl)[0]
    cells = {}
    for r in records:
        cells.setdefault((r["env"], r["system"], r["planner"]), []).append(r)
    rows = []
    for (env, system, planner), rs in sorted(cells.items()):
        solved = [r for r in rs if r["solved"]]
        p_hat = [r["success"] for r in solved if r.get("success") is not None]
        held = [r["satisfied"] for r in solved if r.get("satisfied") is not None]
        rows.append({"env": env, "system": system, "planner": planner, "runs": len(rs),
                     "solved": len(solved),
                     "median_time": _median([r["time_to_first_solution"] for r in solved]),
                     "median_cost": _median([r["cost"] for r in solved]),
                     "median_success": _median(p_hat),
                     "held": sum(bool(h) for h in held), "validated": len(held)})
    logs = experiments.write_ompl_logs(records, out, seed=0)
    tools_rows = []
    t1 = time.time()
    for env, system in sorted({(sp.env, sp.system) for sp in specs}):
        log = experiments.ompl_tools_benchmark(env, system, TOOLS, "ct", runs,
                                               time_limit or 30.0, out, 0, 0)
        logs.append(log)
        tools_rows.append({"env": env, "system": system, "log": log.name})
    tools_wall = time.time() - t1
    from ompl.tools import readBenchmarkLog

    db = out / "benchmark.db"
    db.unlink(missing_ok=True)
    readBenchmarkLog(str(db), [str(p) for p in logs], False)
    print(f"\nsweep: {len(records)} runs in {wall:.0f} s ({workers} workers); "
          f"ompl.tools.Benchmark: {len(tools_rows)} problems in {tools_wall:.0f} s; {db}")
    print("| env | system | planner | solved | median first solution (s) | median cost | "
          "median p̂ | chance constraint held |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        def f(v, spec):
            return "—" if v is None else format(v, spec)
        print(f"| {r['env']} | {r['system']} | {r['planner']} | {r['solved']}/{r['runs']} | "
              f"{f(r['median_time'], '.3f')} | {f(r['median_cost'], '.1f')} | "
              f"{f(r['median_success'], '.3f')} | {r['held']}/{r['validated']} |")
    return {"rows": rows, "wall": wall, "tools": tools_rows, "tools_wall": tools_wall,
            "database": str(db.relative_to(ROOT))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--time-limit", type=float, default=30.0)
    ap.add_argument("--sst-time", type=float, default=1.0)
    ap.add_argument("--validate", type=int, default=200)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--only", nargs="+", default=["propagation", "sweep"],
                    choices=["propagation", "sweep"])
    args = ap.parse_args()
    path = ROOT / "benchmarks" / "results" / "bench_ompl.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    result["machine"] = experiments.machine()
    result["ompl_constructible"] = so.constructible()
    if "propagation" in args.only:
        result["propagation"] = propagation(args.calls)
    if "sweep" in args.only:
        result["sweep"] = sweep(args.runs, args.workers, args.time_limit, args.sst_time,
                                args.validate)
        result["settings"] = vars(args)
    path.write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
