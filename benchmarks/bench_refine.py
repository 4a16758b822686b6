"""What convex refinement buys and costs, measured on the suite.

* **Cost**: for ``--runs`` CT-RRT first solutions per env and system (the suite's time limits),
  the unrefined cost, the refined cost with the problem's risks (``allocation="fixed"``) and
  with optimal risks, against the Euclidean shortest path from the start to the goal among
  the obstacles (:func:`symgbt.geometry.shortest_path_length`, a lower bound of every plan's
  length), with the seconds each refinement took.
* **In the loop**: CT-RRT with ``refine=True``, the median time to the first refined solution.
* **One refinement**: the refinements of 35–45-interval plans on env4 with the double
  integrator (the issue's "40-interval plan"), median seconds.
* **SST**: the best cost at a few instants of a CT-SST search with and without ``refine``
  (``--sst-runs`` seeds, ``--sst-time`` seconds) on env4 and env6.
* **Monte Carlo**: one CT-RRT plan and one CT-SST plan (2 s search) per env and system,
  unrefined and refined in the loop with fixed and optimal risks, ``--rollouts`` rollouts
  each: the largest ``p̂(t)`` (what the chance constraint bounds) and the success (no
  collision along the whole plan and the goal reached, which it does not bound).

Prints the tables and writes ``benchmarks/results/bench_refine.json`` and ``.md``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_refine.py [--runs 20] [--sst-runs 5]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine
from symgbt.geometry import shortest_path_length

ROOT = Path(__file__).resolve().parent.parent
ENVS, SYSTEMS = sg.benchmarks.names(), sg.benchmarks.SYSTEMS
LIMIT = {"single_integrator": 30.0, "double_integrator": 60.0}
INSTANTS = (0.5, 1.0, 2.0, 5.0, 10.0)


def costs(runs):
    rows = {}
    for system in SYSTEMS:
        for env in ENVS:
            p = sg.benchmarks.problem(env, system=system)
            lb = shortest_path_length(p.start.mean[list(p.system.position)], p.goal,
                                      p.obstacles, p.bounds)
            cell = {"lower_bound": lb, "unrefined": [], "fixed": [], "optimal": [],
                    "fixed_s": [], "optimal_s": [], "intervals": [], "in_loop_s": [],
                    "first_s": []}
            for seed in range(runs):
                r = sg.plan(p, "rrt", "ct", seed=seed, time_limit=LIMIT[system])
                if not r.solved:
                    continue
                f = sg.refine(p, r)
                o = sg.refine(p, r, allocation="optimal")
                cell["unrefined"].append(r.cost)
                cell["fixed"].append(f.cost)
                cell["optimal"].append(o.cost)
                cell["fixed_s"].append(f.elapsed)
                cell["optimal_s"].append(o.elapsed)
                cell["intervals"].append(r.plan.n_intervals)
                loop = sg.plan(p, "rrt", "ct", seed=seed, time_limit=LIMIT[system], refine=True)
                cell["in_loop_s"].append(loop.stats["time_to_first_refined"])
                cell["first_s"].append(loop.stats["time_to_first_solution"])
            u, f, o = (np.array(cell[k]) for k in ("unrefined", "fixed", "optimal"))
            cell.update(
                saving_fixed=float(np.mean(1 - f / u)), saving_optimal=float(np.mean(1 - o / u)),
                fixed_over_lb=float(np.mean(f / lb)), fixed_over_lb_max=float(np.max(f / lb)),
                optimal_over_lb=float(np.mean(o / lb)),
                optimal_le_fixed=bool(np.all(o <= f + 1e-9)),
                median_fixed_s=float(np.median(cell["fixed_s"])),
                median_optimal_s=float(np.median(cell["optimal_s"])),
                median_in_loop_s=float(np.median(cell["in_loop_s"])))
            rows[f"{system}/{env}"] = cell
            print(f"{system:18s} {env}: LB {lb:6.2f}  unrefined {u.mean():6.1f}  fixed "
                  f"{f.mean():6.1f} ({100 * cell['saving_fixed']:4.1f}% cheaper, "
                  f"{cell['fixed_over_lb']:.3f} x LB)  optimal {o.mean():6.1f} "
                  f"({cell['optimal_over_lb']:.3f} x LB)  refine {cell['median_fixed_s']:.3f} s"
                  f" / {cell['median_optimal_s']:.3f} s  RRT+refine first "
                  f"{cell['median_in_loop_s']:.3f} s", flush=True)
    return rows


def forty(rows):
    cell = rows["double_integrator/env4"]
    k = np.array(cell["intervals"])
    t = np.array(cell["fixed_s"])
    pick = (k >= 35) & (k <= 45)
    out = {"plans": int(pick.sum()), "median_s": float(np.median(t[pick])) if pick.any()
           else None, "intervals": k[pick].tolist(), "seconds": t[pick].tolist()}
    print(f"one refinement of a 35-45-interval plan on env4 (double integrator): "
          f"median {out['median_s']} s over {out['plans']} plans", flush=True)
    return out


def best_at(history, t):
    vals = [c for s, c in history if s <= t]
    return min(vals) if vals else None


def sst(runs, seconds):
    rows = {}
    for system in SYSTEMS:
        for env in ("env4", "env6"):
            p = sg.benchmarks.problem(env, system=system)
            cell = {}
            for refine in (False, True):
                curves = []
                for seed in range(runs):
                    r = sg.plan(p, "sst", "ct", seed=seed, time_limit=seconds, refine=refine)
                    hist = [(e, c) for e, _, c in r.stats["cost_history"]]
                    if refine:
                        hist = [(x["elapsed"], x["refined_cost"])
                                for x in r.stats["refinements"]]
                    curves.append([best_at(hist, t) for t in INSTANTS if t <= seconds])
                med = []
                for i in range(len(curves[0])):
                    vals = [c[i] for c in curves if c[i] is not None]
                    med.append(float(np.median(vals)) if len(vals) * 2 > len(curves)
                               else None)
                cell["refine" if refine else "plain"] = med
            rows[f"{system}/{env}"] = cell
            print(f"{system:18s} {env} SST median best cost at {INSTANTS}: plain "
                  f"{cell['plain']}  refine {cell['refine']}", flush=True)
    return rows


def validate(rollouts):
    rows = {}
    for system in SYSTEMS:
        for env in ENVS:
            p = sg.benchmarks.problem(env, system=system)
            cell = {}
            for planner in ("rrt", "sst"):
                for allocation in ("none", "fixed", "optimal"):
                    extra = {} if allocation == "none" else dict(
                        refine=True, refine_allocation=allocation)
                    r = sg.plan(p, planner, "ct", seed=0, time_limit=2.0 if planner == "sst"
                                else LIMIT[system], **extra)
                    rep = sg.montecarlo.evaluate(r.problem, r.plan, n_rollouts=rollouts,
                                                 seed=1)
                    cell[f"{planner}_{allocation}"] = {
                        "cost": r.cost, "unrefined": r.stats.get("unrefined_cost", r.cost),
                        "max_p": rep.max_violation_probability,
                        "upper": rep.max_violation_upper,
                        "kept": bool(rep.chance_constraint_satisfied),
                        "success": rep.success_probability}
            rows[f"{system}/{env}"] = cell
            print(f"{system:18s} {env} Monte Carlo max p̂: " + "  ".join(
                f"{k} {v['max_p']:.3f}{'' if v['kept'] else ' (NOT KEPT)'}"
                for k, v in cell.items()), flush=True)
    return rows


def render(data):
    out = [f"Refined CT-RRT first solutions ({data['runs']} seeds; costs are means; LB: the "
           "Euclidean shortest path among the obstacles)", "",
           "| system / env           |    LB | unrefined | fixed | saving | fixed/LB (max) "
           "| optimal | optimal/LB | refine s (fixed, optimal) | RRT+refine first s |",
           "|------------------------|-------|-----------|-------|--------|----------------"
           "|---------|------------|---------------------------|--------------------|"]
    for cell, r in data["costs"].items():
        out.append(
            f"| {cell:22s} | {r['lower_bound']:5.1f} | {np.mean(r['unrefined']):9.1f} | "
            f"{np.mean(r['fixed']):5.1f} | {100 * r['saving_fixed']:5.1f}% | "
            f"{r['fixed_over_lb']:.3f} ({r['fixed_over_lb_max']:.3f}) | "
            f"{np.mean(r['optimal']):7.1f} | {r['optimal_over_lb']:10.3f} | "
            + f"{r['median_fixed_s']:.3f}, {r['median_optimal_s']:.3f}".ljust(25) + " | "
            f"{r['median_in_loop_s']:18.3f} |")
    f = data["forty"]
    out += ["", f"One refinement of a 35–45-interval plan, env4, double integrator: median "
            f"{f['median_s']:.3f} s over {f['plans']} plans.", "",
            f"CT-SST, median best cost at t seconds ({data['sst_runs']} seeds, "
            f"{data['sst_time']:g} s searches)", "",
            "| system / env                   | " + " | ".join(
                f"t = {t:<3g}" for t in INSTANTS if t <= data["sst_time"]) + " |",
            "|--------------------------------|" + "|".join(
                "-" * 9 for t in INSTANTS if t <= data["sst_time"]) + "|"]
    for cell, r in data["sst"].items():
        for name in ("plain", "refine"):
            vals = " | ".join("      —" if v is None else f"{v:7.1f}" for v in r[name])
            out.append(f"| {cell + (' +refine' if name == 'refine' else ''):30s} | {vals} |")
    if "validate" in data:
        keys = [f"{pl}_{a}" for pl in ("rrt", "sst") for a in ("none", "fixed", "optimal")]
        out += ["", f"Monte Carlo ({data['rollouts']} rollouts per plan, P_safe = 0.1): max "
                "p̂(t) / success, unrefined (none) and refined; * marks a chance constraint "
                "not kept", "", "| system / env           | " + " | ".join(
                    f"{k.replace('_', ' '):>13s}" for k in keys) + " |",
                "|------------------------|" + "|".join("-" * 15 for _ in keys) + "|"]
        for cell, r in data["validate"].items():
            vals = [f"{r[k]['max_p']:.3f}{'' if r[k]['kept'] else '*'} / {r[k]['success']:.2f}"
                    for k in keys]
            out.append(f"| {cell:22s} | " + " | ".join(f"{v:>13s}" for v in vals) + " |")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--sst-runs", type=int, default=5)
    ap.add_argument("--sst-time", type=float, default=10.0)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_refine.json"))
    ap.add_argument("--render", action="store_true",
                    help="only rewrite the tables from the JSON of an earlier run")
    ap.add_argument("--only-validate", action="store_true",
                    help="only rerun the Monte-Carlo section into the JSON of an earlier run")
    args = ap.parse_args()
    md = Path(args.out).with_suffix(".md")
    if args.render or args.only_validate:
        data = json.loads(Path(args.out).read_text())
        if args.only_validate:
            data["validate"], data["rollouts"] = validate(args.rollouts), args.rollouts
            Path(args.out).write_text(json.dumps(data, indent=1))
        md.write_text(render(data))
        print(f"wrote {md}")
        return
    print("== refined costs")
    rows = costs(args.runs)
    f = forty(rows)
    print("== SST with and without refine")
    s = sst(args.sst_runs, args.sst_time)
    print("== Monte Carlo of refined plans")
    v = validate(args.rollouts)
    data = {"machine": machine(), "runs": args.runs, "sst_runs": args.sst_runs,
            "sst_time": args.sst_time, "rollouts": args.rollouts, "costs": rows, "forty": f,
            "sst": s, "validate": v}
    Path(args.out).write_text(json.dumps(data, indent=1))
    md.write_text(render(data))
    print(f"wrote {args.out} and {md}")


if __name__ == "__main__":
    main()
