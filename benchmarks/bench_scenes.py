"""The GaussianBeliefTrees scenes: planners, Monte Carlo and the nearest-neighbour query.

* **Scenes**: for each of ``gbt-empty``, ``gbt-block``, ``gbt-narrow``, ``gbt-underwater``
  (:data:`symgbt.benchmarks.SCENES`) and each of CT-RRT, CT-SST, DT-RRT, DT-SST, ``--runs``
  seeds with the scenes' planner settings (edges of 1 to 20 intervals): solved, the time to
  the first solution, iterations per second, the cost (RRT: its first solution; SST: the best
  after ``--sst-time`` seconds), and Monte Carlo of each plan (``--rollouts`` rollouts, the
  filter by the plan's schedule): the success and the largest ``p̂(t)`` against ``P_safe``.
  RRT runs one at a time (its time to the first solution is the speed figure); SST runs on
  ``--workers`` processes, one per core.
* **Nearest neighbour**: a belief tree of 10⁴ and 10⁵ nodes with differing covariances
  (the W2 distance with its covariance term), the time per query, and SST's witness query.

Prints the tables and writes ``benchmarks/results/bench_scenes.json`` and ``.md``; every run
is appended to ``bench_scenes_runs.jsonl`` as it ends, and a new start keeps those (delete
the file to start over).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scenes.py [--runs 20] [--sst-time 60]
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
from symgbt.planners._tree import BeliefTree

ROOT = Path(__file__).resolve().parent.parent
SCENES = sg.benchmarks.scene_names()
CELLS = [("rrt", "ct"), ("sst", "ct"), ("rrt", "dt"), ("sst", "dt")]


def one_run(scene, planner, mode, seed, sst_time, rrt_limit, rollouts):
    p = sg.benchmarks.problem(scene)
    algo = sg.planners.planner(planner, **sg.benchmarks.planner_settings(scene, planner))
    limit = sst_time if planner == "sst" else rrt_limit
    r = sg.plan(p, algo, mode, seed=seed, time_limit=limit)
    st = r.stats
    out = {"scene": scene, "planner": planner, "mode": mode, "seed": seed,
           "solved": r.solved, "first": st.get("time_to_first_solution"),
           "ips": st["iterations_per_second"], "cost": r.cost if r.solved else None,
           "intervals": r.plan.n_intervals if r.solved else None}
    if r.solved and rollouts:
        rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=rollouts, seed=seed)
        out.update(success=rep.success_probability, max_p=rep.max_violation_probability,
                   max_p_upper=rep.max_violation_upper,
                   dark=int((~r.plan.measured).sum()))
    return out


def scenes(runs, sst_time, rrt_limit, rollouts, workers, log):
    """Every run, each appended to ``log`` (JSON lines) as it ends; runs already there are
    kept (a resumed benchmark does not redo them)."""
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[(r["scene"], r["planner"], r["mode"], r["seed"])] = r
    jobs = [(s, pl, mo, seed) for s in SCENES for pl, mo in CELLS for seed in range(runs)]
    todo = [j for j in jobs if j not in done]

    def keep(r):
        done[(r["scene"], r["planner"], r["mode"], r["seed"])] = r
        with log.open("a") as f:
            f.write(json.dumps(r) + "\n")

    for s, pl, mo, seed in todo:       # RRT alone: its timing is the speed figure
        if pl == "rrt":
            keep(one_run(s, pl, mo, seed, sst_time, rrt_limit, rollouts))
            print(f"  {s} {mo}-{pl} seed {seed}: first {done[(s, pl, mo, seed)]['first']}",
                  flush=True)
    sst = [j for j in todo if j[1] == "sst"]
    with ProcessPoolExecutor(workers) as ex:
        futs = [ex.submit(one_run, s, pl, mo, seed, sst_time, rrt_limit, rollouts)
                for s, pl, mo, seed in sst]
        for f in futs:
            r = f.result()
            keep(r)
            print(f"  {r['scene']} {r['mode']}-sst seed {r['seed']}: cost {r['cost']}",
                  flush=True)
    return [done[j] for j in jobs]


def summarise(records):
    rows = []
    for s in SCENES:
        for pl, mo in CELLS:
            rs = [r for r in records if (r["scene"], r["planner"], r["mode"]) == (s, pl, mo)]
            ok = [r for r in rs if r["solved"]]
            med = (lambda k: float(np.median([r[k] for r in ok])) if ok else None)  # noqa
            rows.append({
                "scene": s, "cell": f"{mo.upper()}-{pl.upper()}", "solved": len(ok),
                "runs": len(rs), "first_median": med("first"), "ips_median": med("ips"),
                "cost_median": med("cost"),
                "success_median": med("success") if ok and "success" in ok[0] else None,
                "max_p": max((r["max_p"] for r in ok if "max_p" in r), default=None),
                "kept": all(r["max_p"] <= 0.05 for r in ok if "max_p" in r),
            })
    return rows


def nearest_neighbour(sizes=(10_000, 100_000), queries=200, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for n in sizes:
        tree = BeliefTree(2, 2, 20, [0, 1], np.zeros((2, 2)), capacity=n)
        for i in range(n):
            A = rng.normal(size=(2, 2))
            S = 0.1 * np.eye(2) + 0.05 * A @ A.T
            tree.add(-1 if i == 0 else 0, rng.uniform(0, 100, 2), S, 0.01 * np.eye(2), 0.0,
                     np.zeros((1, 2)))
        keys = rng.uniform(0, 100, (queries, 2))
        tree.nearest(keys[0])
        t = time.perf_counter()
        for k in keys:
            tree.nearest(k)
        per = (time.perf_counter() - t) / queries
        out.append({"nodes": n, "seconds_per_query": per})
        print(f"  NN over {n} nodes: {per * 1e6:.1f} µs per query", flush=True)
    return out


def markdown(rows, nn, args):
    lines = [f"Scenes: {args.runs} seeds per cell; RRT: first solution (limit "
             f"{args.rrt_limit:g} s); SST: best cost after {args.sst_time:g} s; Monte Carlo "
             f"{args.rollouts} rollouts per plan (P_safe = 0.05).", "",
             "| scene | planner | solved | first solution (median s) | iterations/s | "
             "cost (median) | MC success (median) | max p̂ (all plans) |",
             "|---|---|---|---|---|---|---|---|"]
    f = lambda v, d=3: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    for r in rows:
        lines.append(f"| {r['scene']} | {r['cell']} | {r['solved']}/{r['runs']} | "
                     f"{f(r['first_median'])} | {f(r['ips_median'], 0)} | "
                     f"{f(r['cost_median'], 1)} | {f(r['success_median'])} | "
                     f"{f(r['max_p'], 4)} |")
    lines += ["", "| nodes | NN query (µs) |", "|---|---|"]
    lines += [f"| {r['nodes']} | {r['seconds_per_query'] * 1e6:.1f} |" for r in nn]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--sst-time", type=float, default=60.0)
    ap.add_argument("--rrt-limit", type=float, default=30.0)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only-nn", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    print("nearest neighbour:")
    nn = nearest_neighbour()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = [] if args.only_nn else scenes(args.runs, args.sst_time, args.rrt_limit,
                                             args.rollouts, args.workers,
                                             out / "bench_scenes_runs.jsonl")
    rows = summarise(records)
    md = markdown(rows, nn, args)
    print(md)
    (out / "bench_scenes.json").write_text(json.dumps(
        {"machine": machine(), "args": vars(args), "rows": rows, "nearest_neighbour": nn,
         "records": records}, indent=1))
    (out / "bench_scenes.md").write_text(md + "\n")
    print(f"wrote {out / 'bench_scenes.json'} and .md")


if __name__ == "__main__":
    main()
