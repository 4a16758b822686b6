"""What the certified check costs and gives away, measured on the suite.

* **Conservatism**: the intervals that the barrier check accepts in CT-RRT searches (every
  edge interval of the trees of ``--tree-seeds`` searches per env and system), and the share
  of them the certified check rejects, at m = 10, 2 and 1 sub-steps.
* **Cost**: µs per interval check (``model.check``: the compiled kernel and the verdict, what
  a planner pays per interval) and per kernel call alone, barrier against certified on the
  same recorded intervals, alternating in rounds in one process (median and best round).
* **Planning**: CT-RRT median time to the first solution per env and system with the barrier
  check at m = 10 and the certified check at m = 10, 5, 2 and 1, ``--runs`` seeds each (the
  suite's time limits: 30 s single, 60 s double integrator); and CT-SST with the certified
  check at m = 10 under the suite's stop rule, to count solved runs in every cell.

Prints the tables and writes ``benchmarks/results/bench_certified.json`` and, as text tables,
``bench_certified.md`` beside it (``--render`` rewrites the tables from the JSON alone).

    python benchmarks/bench_certified.py [--runs 20] [--tree-seeds 5] [--rounds 7] [--render]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine
from symgbt.models import model
from symgbt.planners import FirstSolution, TimeLimit

ROOT = Path(__file__).resolve().parent.parent
ENVS, SYSTEMS = sg.benchmarks.names(), sg.benchmarks.SYSTEMS
LIMIT = {"single_integrator": 30.0, "double_integrator": 60.0}
SST_TIME = {"single_integrator": 1.0, "double_integrator": 2.0}


def suite_problem(env, system, check, substeps):
    return sg.benchmarks.problem(env, system=system).replace(check=check, substeps=substeps)


def tree_intervals(problem, seed):
    """Every interval of every edge of a CT-RRT tree: (mean, Sigma, Lambda, u) at its start."""
    algo = sg.RRT()
    sg.plan(problem, algo, "ct", seed=seed, time_limit=LIMIT[problem_system(problem)])
    tree, mdl = algo.tree_, model(problem, "ct")
    out = []
    for i in np.flatnonzero(tree.alive[: tree.size]):
        parent = tree.parent[i]
        if parent < 0:
            continue
        b = (tree.mean[parent], tree.Sigma[parent], tree.Lambda[parent])
        for u in tree.edge_u[i, : tree.edge_k[i]]:
            out.append((*b, u.copy()))
            b = mdl.end_belief(*b, u)
    return out


def problem_system(problem):
    return "single_integrator" if problem.system.n_states == 2 else "double_integrator"


def conservatism(tree_seeds):
    rows = {}
    for m in (10, 2, 1):
        total = rejected = 0
        per = {}
        for system in SYSTEMS:
            for env in ENVS:
                p = suite_problem(env, system, "barrier", m)
                cert = model(p.replace(check="certified"), "ct")
                n = r = 0
                for seed in range(tree_seeds):
                    for x, S, L, u in tree_intervals(p, seed):
                        n += 1
                        r += bool(cert.certify_interval(x, S, L, u).lower.min() < 0)
                per[f"{system}/{env}"] = [n, r]
                total, rejected = total + n, rejected + r
        rows[m] = {"intervals": total, "rejected": rejected,
                   "share": rejected / max(total, 1), "per_cell": per}
        print(f"m = {m:2d}: the certified check rejects {rejected} of {total} barrier-accepted "
              f"intervals ({100 * rejected / max(total, 1):.2f} %)", flush=True)
    return rows


def cost(rounds, tree_seeds):
    rows = {}
    for system in SYSTEMS:
        for env in ("env1", "env4", "env6"):
            p = suite_problem(env, system, "barrier", 10)
            intervals = tree_intervals(p, 0)[:300]
            models = {chk: model(p.replace(check=chk), "ct") for chk in ("barrier", "certified")}
            for mdl in models.values():
                mdl.prepare()
            check = {c: [] for c in models}
            call = {c: [] for c in models}
            for r in range(rounds):
                order = list(models) if r % 2 == 0 else list(models)[::-1]
                for c in order:
                    mdl = models[c]
                    t = time.perf_counter()
                    for x, S, L, u in intervals:
                        mdl.check(x, S, L, u)
                    check[c].append((time.perf_counter() - t) / len(intervals) * 1e6)
                    k = mdl.kernel
                    t = time.perf_counter()
                    for x, S, L, u in intervals:
                        k(x, S, L, u)
                    call[c].append((time.perf_counter() - t) / len(intervals) * 1e6)
            row = {}
            for name, d in (("check", check), ("kernel", call)):
                for c in models:
                    row[f"{name}_{c}_median_us"] = float(np.median(d[c]))
                    row[f"{name}_{c}_best_us"] = float(np.min(d[c]))
                row[f"{name}_ratio_median"] = (row[f"{name}_certified_median_us"]
                                               / row[f"{name}_barrier_median_us"])
                row[f"{name}_ratio_best"] = (row[f"{name}_certified_best_us"]
                                             / row[f"{name}_barrier_best_us"])
            rows[f"{system}/{env}"] = row
            print(f"{system:18s} {env}: check {row['check_barrier_best_us']:.1f} -> "
                  f"{row['check_certified_best_us']:.1f} µs ({row['check_ratio_best']:.2f}x "
                  f"best, {row['check_ratio_median']:.2f}x median); kernel call "
                  f"{row['kernel_barrier_best_us']:.1f} -> {row['kernel_certified_best_us']:.1f}"
                  f" µs ({row['kernel_ratio_best']:.2f}x)", flush=True)
    return rows


CONFIGS = [("barrier", 10), ("certified", 10), ("certified", 5), ("certified", 2),
           ("certified", 1)]


def planning(runs):
    rows = {}
    for system in SYSTEMS:
        for env in ENVS:
            cell = {}
            for chk, m in CONFIGS:
                p = suite_problem(env, system, chk, m)
                times, solved = [], 0
                for seed in range(runs):
                    res = sg.plan(p, "rrt", "ct", seed=seed, time_limit=LIMIT[system])
                    solved += res.solved
                    times.append(res.stats["time_to_first_solution"] if res.solved else np.nan)
                cell[f"{chk}_m{m}"] = {"solved": solved,
                                       "median_s": float(np.nanmedian(times)) if solved else None}
            p = suite_problem(env, system, "certified", 10)
            stop = TimeLimit(LIMIT[system]) | (FirstSolution() & TimeLimit(SST_TIME[system]))
            cell["sst_certified_m10"] = {"solved": sum(
                sg.plan(p, "sst", "ct", seed=s, time_limit=None, stop=stop).solved
                for s in range(runs))}
            rows[f"{system}/{env}"] = cell
            print(f"{system:18s} {env}: " + "  ".join(
                f"{k} {v['solved']}/{runs}" + (f" {v['median_s']:.3f}s" if v.get("median_s")
                                              is not None else "")
                for k, v in cell.items()), flush=True)
    return rows


def render(data):
    """The measurements as plain-text tables (what docs/results includes)."""
    out = ["Conservatism: barrier-accepted CT-RRT tree intervals the certified check rejects",
           f"({data['tree_seeds']} trees per env and system)", "",
           "| m  | intervals | rejected | share   |", "|----|-----------|----------|---------|"]
    for m, row in data["conservatism"].items():
        out.append(f"| {int(m):<2d} | {row['intervals']:9d} | {row['rejected']:8d} | "
                   f"{100 * row['share']:6.2f}% |")
    out += ["", "Cost per interval at m = 10 (µs, best of the rounds; ratio certified / barrier)",
            "", "| system / env           | check: barrier | certified | ratio "
            "| kernel call ratio |",
            "|------------------------|----------------|-----------|-------|-------------------|"]
    for cell, row in data["cost"].items():
        out.append(f"| {cell:22s} | {row['check_barrier_best_us']:14.1f} | "
                   f"{row['check_certified_best_us']:9.1f} | {row['check_ratio_best']:5.2f} | "
                   f"{row['kernel_ratio_best']:17.2f} |")
    names = [f"{c}_m{m}" for c, m in CONFIGS]
    out += ["", f"CT-RRT median time to the first solution (s), solved of {data['runs']}; "
            "CT-SST solved runs with the certified check at m = 10", "",
            "| system / env           | " + " | ".join(f"{n:>13s}" for n in names)
            + " | SST cert m10 |",
            "|------------------------|" + "|".join("-" * 15 for _ in names) + "|--------------|"]
    for cell, row in data["planning"].items():
        vals = [f"{row[n]['median_s']:.3f} ({row[n]['solved']})".rjust(13) for n in names]
        out.append(f"| {cell:22s} | " + " | ".join(vals)
                   + f" | {row['sst_certified_m10']['solved']:12d} |")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--tree-seeds", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"
                                         / "bench_certified.json"))
    ap.add_argument("--render", action="store_true",
                    help="only rewrite the tables from the JSON of an earlier run")
    args = ap.parse_args()
    md = Path(args.out).with_suffix(".md")
    if args.render:
        md.write_text(render(json.loads(Path(args.out).read_text())))
        print(f"wrote {md}")
        return
    print("== conservatism")
    cons = conservatism(args.tree_seeds)
    print("== cost per interval (m = 10)")
    cst = cost(args.rounds, args.tree_seeds)
    print("== CT-RRT first solution and CT-SST solved runs")
    plans = planning(args.runs)
    data = {"machine": machine(), "runs": args.runs, "tree_seeds": args.tree_seeds,
            "rounds": args.rounds, "conservatism": cons, "cost": cst, "planning": plans}
    Path(args.out).write_text(json.dumps(data, indent=1))
    md.write_text(render(data))
    print(f"wrote {args.out} and {md}")


if __name__ == "__main__":
    main()
