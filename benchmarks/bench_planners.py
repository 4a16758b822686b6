"""Planner benchmark on the suite: {CT, DT} × {RRT, SST} × env1–env6 × both systems.

For every cell, over ``--seeds`` seeds: how many runs solve within the limit (30 s single
integrator, 60 s double integrator), the median time to the first solution, iterations per
second, nodes and the mean cost of the solved runs. RRT stops at its first solution; SST is
anytime and runs until its budget (3 s single / 5 s double integrator by
default) or its first solution, whichever is later, so its cost is the cost at that budget,
which is at least RRT's time to first solution ("equal time" or more for RRT).

Beside it: CT-RRT with the paper's ``λ = 1`` and with ``check="dense"`` (capped at
``--variant-limit`` seconds), CT against DT time per iteration in interleaved fixed-size runs,
and the memory of a 100,000-node double-integrator tree.

Prints the tables and writes ``benchmarks/results/bench_planners.json``.

    python benchmarks/bench_planners.py [--seeds 20] [--workers 2] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import tracemalloc
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import run_specs, sweep
from symgbt.planners import BeliefTree, IterationLimit

LIMIT = {"single_integrator": 30.0, "double_integrator": 60.0}
SST_BUDGET = {"single_integrator": 3.0, "double_integrator": 5.0}
SHORT = {"single_integrator": "SI", "double_integrator": "DI"}
VARIANTS = {"lambda1": {"barrier_rate": 1.0}, "dense": {"check": "dense"}}


def specs(seeds, variant_seeds, variant_limit):
    """The suite cells, then the CT-RRT variants, as harness runs."""
    out = []
    for system in sg.benchmarks.SYSTEMS:
        out += run_specs([system], runs=seeds, time_limit=LIMIT[system],
                         sst_time=SST_BUDGET[system])
    for variant, changes in VARIANTS.items():
        out += run_specs(sg.benchmarks.SYSTEMS, planners=["rrt"], modes=["ct"],
                         runs=variant_seeds, time_limit=variant_limit, variant=variant,
                         changes=changes)
    return out


def summarise(rows):
    solved = [r for r in rows if r.solved]
    t1 = [r.time_to_first_solution for r in solved]
    its = sum(r.iterations for r in rows)
    secs = sum(r.elapsed for r in rows)
    return {
        "runs": len(rows),
        "solved": len(solved),
        "median_t1": float(np.median(t1)) if t1 else None,
        "max_t1": float(np.max(t1)) if t1 else None,
        "it_per_s": its / secs if secs > 0 else None,
        "median_nodes": float(np.median([r.nodes for r in rows])),
        "mean_cost": float(np.mean([r.cost for r in solved])) if solved else None,
    }


def fmt(x, spec):
    return "—" if x is None else format(x, spec)


def print_table(title, summary, keys):
    print(f"\n{title}")
    print(f"{'cell':34s} {'solved':>7s} {'med t1 s':>9s} {'max t1 s':>9s} {'it/s':>8s} "
          f"{'nodes':>7s} {'cost':>7s}")
    for key in keys:
        s = summary.get(key)
        if s is None:
            continue
        print(f"{' '.join(key):34s} {s['solved']:>3d}/{s['runs']:<3d} "
              f"{fmt(s['median_t1'], '9.3f')} {fmt(s['max_t1'], '9.3f')} "
              f"{fmt(s['it_per_s'], '8.0f')} {s['median_nodes']:7.0f} "
              f"{fmt(s['mean_cost'], '7.1f')}")


def per_iteration_ct_vs_dt(rounds, iterations):
    """Interleaved fixed-size CT-RRT and DT-RRT runs on env4 (single integrator)."""
    p = sg.benchmarks.problem("env4")
    times = {"ct": [], "dt": []}
    for r in range(rounds):
        for mode in ("ct", "dt"):
            res = sg.plan(p, "rrt", mode, seed=r, stop=IterationLimit(iterations),
                          time_limit=None)
            times[mode].append(res.stats["elapsed"] / res.stats["iterations"] * 1e6)
    ct, dt = np.median(times["ct"]), np.median(times["dt"])
    return {"ct_us_per_iteration": float(ct), "dt_us_per_iteration": float(dt),
            "ratio": float(ct / dt), "iterations": iterations, "rounds": rounds}


def tree_memory(n_nodes=100_000):
    """Bytes of a 100,000-node double-integrator tree (arrays and Python overhead)."""
    tracemalloc.start()
    tree = BeliefTree(4, 2, 5, [0, 1, 2, 3], np.zeros((4, 4)))
    S = 0.1 * np.eye(4)
    rng = np.random.default_rng(0)
    means = rng.uniform(0, 50, (n_nodes, 4))
    tree.add(-1, means[0], S, S, 0.0, np.zeros((0, 2)))
    for i in range(1, n_nodes):
        tree.add(int(rng.integers(i)), means[i], S, S, 1.0, np.ones((5, 2)))
    current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"nodes": len(tree), "array_bytes": tree.nbytes, "traced_current_bytes": current,
            "traced_peak_bytes": peak}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variant-seeds", type=int, default=10)
    ap.add_argument("--variant-limit", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="3 seeds, short budgets")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                          "bench_planners.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.variant_seeds, args.variant_limit = 3, 2, 3.0
    envs, systems = sg.benchmarks.names(), list(sg.benchmarks.SYSTEMS)
    # Compile (or load) every kernel once before the timed runs.
    for system in systems:
        for env in envs:
            for mode in sg.models.MODES:
                sg.plan(sg.benchmarks.problem(env, system=system), "rrt", mode, seed=0,
                        max_iterations=1)
    jobs = specs(args.seeds, args.variant_seeds, args.variant_limit)
    t0 = time.time()
    rows = sweep(jobs, workers=args.workers)
    wall = time.time() - t0
    groups = {}
    for r in rows:
        key = (r.variant or "suite", SHORT[r.system], r.env, r.mode.upper(), r.planner.upper())
        groups.setdefault(key, []).append(r)
    summary = {k: summarise(v) for k, v in groups.items()}
    keys = [("suite", SHORT[s], e, m, pl) for s in systems for e in envs
            for m in ("CT", "DT") for pl in ("RRT", "SST")]
    print_table(f"Suite ({args.seeds} seeds; limit 30 s SI / 60 s DI; SST budget "
                f"{SST_BUDGET['single_integrator']:g} s SI / {SST_BUDGET['double_integrator']:g}"
                " s DI)", summary, keys)
    vkeys = [(v, SHORT[s], e, "CT", "RRT") for v in ("lambda1", "dense") for s in systems
             for e in envs]
    print_table(f"CT-RRT variants ({args.variant_seeds} seeds, limit {args.variant_limit:g} s):"
                " paper's λ = 1, and check='dense'", summary, vkeys)
    # SST against RRT at equal (or more, for RRT) time
    print("\nSST mean cost / RRT mean cost (suite)")
    ratios = {}
    for s in systems:
        for e in envs:
            for m in ("CT", "DT"):
                a = summary[("suite", SHORT[s], e, m, "SST")]["mean_cost"]
                b = summary[("suite", SHORT[s], e, m, "RRT")]["mean_cost"]
                ratios[f"{SHORT[s]} {e} {m}"] = None if a is None or b is None else a / b
                print(f"  {SHORT[s]} {e} {m}: {fmt(ratios[f'{SHORT[s]} {e} {m}'], '.3f')}")
    periter = per_iteration_ct_vs_dt(rounds=5 if not args.quick else 2, iterations=3000)
    print(f"\nCT vs DT time per iteration (env4 SI, interleaved, {periter['iterations']} "
          f"iterations): CT {periter['ct_us_per_iteration']:.1f} µs, DT "
          f"{periter['dt_us_per_iteration']:.1f} µs, ratio {periter['ratio']:.2f}")
    mem = tree_memory()
    print(f"100,000-node DI tree: arrays {mem['array_bytes'] / 1e6:.1f} MB, traced peak "
          f"{mem['traced_peak_bytes'] / 1e6:.1f} MB")
    out = {
        "machine": {**sg.experiments.machine(), "workers": args.workers},
        "wall_seconds": wall, "seeds": args.seeds,
        "summary": {" ".join(k): v for k, v in summary.items()},
        "sst_over_rrt_cost": ratios, "ct_vs_dt_per_iteration": periter, "tree_memory": mem,
        "runs": [dataclasses.asdict(r) for r in rows],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.out} ({wall:.0f} s of runs)")


if __name__ == "__main__":
    main()
