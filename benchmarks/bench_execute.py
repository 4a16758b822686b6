"""Executing plans: whole-run success with and without replanning, a revealed obstacle,
replanning latency warm against cold, and the executor's overhead.

1. **Success** (``--runs`` runs per cell, seed 0; one CT-RRT plan per cell, seed 0): the
   unicycle on env1, env4, env6 and the double integrator on env5, env6, each run flown by
   :func:`symgbt.execute` without and with replanning (:class:`symgbt.Replanning`'s
   defaults): the share that reach the goal with no collision and no control outside ``U``,
   its Clopper–Pearson lower bound, the failures by kind, the replans per run by reason.
2. **Revealed obstacle** on env4 (single integrator and unicycle): a box across the plan's
   path (:func:`symgbt.benchmarks.blocking_box`) revealed a quarter of the way in: the share
   of runs that enter it, without and with replanning.
3. **Latency**: the single and double integrator on env1–env6, ``--latency-runs`` runs each
   replanning every 2.5 s (the period trigger, at states the runs reach), warm started with
   the rest of the plan or cold: median and 99th percentile of the time from the trigger to
   the new plan (the executor's whole replan: the problem from the current belief, the
   search, the plan's belief and its controller).
4. **Overhead** of :class:`symgbt.Executor` per ``control`` + ``measure`` pair for the LTI
   models (the plan flown interval by interval, repeated), and per ``control`` alone.

Runs go to a process pool of ``--workers``. Prints the tables and writes
``benchmarks/results/bench_execute.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_execute.py [--runs 500] [--workers 2]
        [--only success revealed latency overhead]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

ROOT = Path(__file__).resolve().parent.parent

SUCCESS_CELLS = [("unicycle", "env1"), ("unicycle", "env4"), ("unicycle", "env6"),
                 ("double_integrator", "env5"), ("double_integrator", "env6")]
REVEALED_CELLS = [("single_integrator", "env4"), ("unicycle", "env4")]
LATENCY_SYSTEMS = ("single_integrator", "double_integrator")
ENVS = ("env1", "env2", "env3", "env4", "env5", "env6")


def base_plan(system, env, limit=60.0):
    p = sg.benchmarks.problem(env, system=system)
    r = sg.plan(p, "rrt", "ct", seed=0, time_limit=limit)
    return p, r


def success(runs, pool):
    rows = []
    for system, env in SUCCESS_CELLS:
        p, r = base_plan(system, env)
        row = {"system": system, "env": env, "solved": r.solved}
        if not r.solved:
            rows.append(row)
            continue
        for key, how in (("open", False), ("replan", sg.Replanning())):
            t0 = time.perf_counter()
            rep = sg.montecarlo.runs(p, r.plan, n_runs=runs, seed=0, replan=how,
                                     executor=pool, chunk_size=10)
            row[key] = {**rep.to_dict(), "seconds": time.perf_counter() - t0}
        rows.append(row)
        print(_success_line(row), flush=True)
    return rows


def _success_line(row):
    if not row["solved"]:
        return f"{row['system']:18s} {row['env']}: no plan"
    o, q = row["open"], row["replan"]
    return (f"{row['system']:18s} {row['env']}: open {o['success_probability']:.3f} "
            f"(ctrl ok {o['control_ok_probability']:.3f}, goal {o['goal_probability']:.3f}, "
            f"free {o['collision_free_probability']:.3f}) -> replan "
            f"{q['success_probability']:.3f} (lower {q['success_lower']:.3f}), "
            f"{q['replans_per_run']:.2f} replans/run {q['reasons']}")


def revealed(runs, pool):
    rows = []
    for system, env in REVEALED_CELLS:
        p, r = base_plan(system, env)
        box = sg.benchmarks.blocking_box(r.plan)
        reveal = [(0.25 * r.plan.duration, box)]
        row = {"system": system, "env": env, "box": [box.lo.tolist(), box.hi.tolist()],
               "revealed_at": reveal[0][0]}
        limit = 3.0 if system == "unicycle" else 1.0
        for key, how in (("open", False), ("replan", sg.Replanning(time_limit=limit))):
            rep = sg.montecarlo.runs(p, r.plan, n_runs=runs, seed=0, replan=how,
                                     reveal=reveal, executor=pool, chunk_size=10)
            row[key] = rep.to_dict()
        rows.append(row)
        print(f"{system:18s} {env} revealed box: into it open "
              f"{row['open']['revealed_collision_probability']:.3f}, replanning "
              f"{row['replan']['revealed_collision_probability']:.3f} (success "
              f"{row['replan']['success_probability']:.3f}, median latency "
              f"{row['replan']['latency_median'] * 1e3:.0f} ms)", flush=True)
    return rows


def latency(runs, pool):
    rows = []
    for system in LATENCY_SYSTEMS:
        for env in ENVS:
            p, r = base_plan(system, env)
            if not r.solved:
                rows.append({"system": system, "env": env, "solved": False})
                continue
            row = {"system": system, "env": env, "solved": True}
            for key, warm in (("warm", True), ("cold", False)):
                how = sg.Replanning(tube=None, control=False, period=2.5, warm=warm,
                                    max_replans=50)
                rep = sg.montecarlo.runs(p, r.plan, n_runs=runs, seed=1, replan=how,
                                         executor=pool, chunk_size=2)
                row[key] = {"n": int(rep.latencies.size), "median": rep.latency(50),
                            "p99": rep.latency(99), "adopted": rep.adopted,
                            "success": rep.success_probability}
            rows.append(row)
            w, c = row["warm"], row["cold"]
            print(f"{system:18s} {env}: warm median {w['median'] * 1e3:6.1f} ms p99 "
                  f"{w['p99'] * 1e3:6.1f} ms (n={w['n']}) | cold median "
                  f"{c['median'] * 1e3:6.1f} ms p99 {c['p99'] * 1e3:6.1f} ms (n={c['n']})",
                  flush=True)
    return rows


def overhead(repeats=20):
    rows = []
    for system in LATENCY_SYSTEMS:
        for mode in ("ct", "dt"):
            p = sg.benchmarks.problem("env1", system=system)
            plan = sg.plan(p, "rrt", mode, seed=0, time_limit=30).plan
            dt, k = p.system.dt, plan.n_intervals
            z = p.system.C @ p.start.mean
            best_pair, best_ctrl = np.inf, np.inf
            for _ in range(repeats):
                ex = sg.Executor(p, plan, gate=None)
                t0 = time.perf_counter()
                for i in range(k):
                    ex.control(i * dt)
                    ex.measure((i + 1) * dt, z)
                best_pair = min(best_pair, (time.perf_counter() - t0) / k)
                ex = sg.Executor(p, plan)
                h = dt / 40
                t0 = time.perf_counter()
                for i in range(40 * k):
                    ex.control(i * h)
                best_ctrl = min(best_ctrl, (time.perf_counter() - t0) / (40 * k))
            rows.append({"system": system, "mode": mode, "pair_us": best_pair * 1e6,
                         "control_us": best_ctrl * 1e6})
            print(f"{system:18s} {mode}: control + measure {best_pair * 1e6:6.1f} us, "
                  f"control alone (at h = dt/40) {best_ctrl * 1e6:6.1f} us", flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=500)
    ap.add_argument("--latency-runs", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="*", default=["success", "revealed", "latency", "overhead"])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_execute.json"))
    args = ap.parse_args()
    out = Path(args.out)
    data = json.loads(out.read_text()) if out.exists() else {}
    data["machine"] = machine()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        if "overhead" in args.only:
            data["overhead"] = overhead()
        if "latency" in args.only:
            data["latency"] = latency(args.latency_runs, pool)
        if "revealed" in args.only:
            data["revealed"] = revealed(args.runs, pool)
        if "success" in args.only:
            data["success"] = success(args.runs, pool)
    data["runs"] = args.runs
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1, default=float))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
