"""Convex refinement of nonlinear robots' plans: what sequential convex programming on the
linearisation buys and costs.

For every robot (unicycle, kinematic car, fixed-wing), environment (``--envs``) and mode (CT,
DT), ``--runs`` RRT first solutions (``--iterations`` iteration budget, seeds 0 ..) are
refined with the problem's risks: the unrefined and refined path lengths (the plan's
``length()``, the refinement's objective), the programs solved, the iterates the model's check
refused, and the seconds. Every refined plan is re-checked from the start by a fresh model
(``follow``), and the run fails loudly if one is not accepted.

Prints the table and writes ``benchmarks/results/bench_refine_nonlinear.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_refine_nonlinear.py [--runs 3]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = ("unicycle", "kinematic_car", "fixed_wing")


def run(robot, env, mode, seed, iterations):
    p = sg.benchmarks.problem(env, system=robot)
    r = sg.plan(p, "rrt", mode, seed=seed, max_iterations=iterations)
    if not r.solved:
        return None
    f = sg.refine(p, r)
    b = p.start
    model = sg.models.model(p, mode)
    if model.follow(b.mean, b.Sigma, b.Lambda, f.plan.controls).failure is not None:
        raise AssertionError(f"{robot} {env} {mode} seed {seed}: a refined plan the model's "
                             f"check refuses")
    return {"unrefined": f.history[0], "refined": f.cost, "programs": f.iterations,
            "rejected": f.rejected, "seconds": f.elapsed, "intervals": r.plan.n_intervals,
            "status": f.status.value}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--envs", nargs="+", default=["env1", "env4"])
    ap.add_argument("--iterations", type=int, default=3000)
    args = ap.parse_args()
    rows = {}
    print(f"{'robot':14} {'env':5} {'mode':4} {'solved':>6} {'unrefined':>10} {'refined':>9} "
          f"{'saved':>6} {'programs':>8} {'rejected':>8} {'s':>6}")
    for robot in ROBOTS:
        for env in args.envs:
            for mode in ("ct", "dt"):
                got = [run(robot, env, mode, s, args.iterations) for s in range(args.runs)]
                got = [g for g in got if g is not None]
                key = f"{robot}/{env}/{mode}"
                rows[key] = got
                if not got:
                    print(f"{robot:14} {env:5} {mode:4} {0:>6}")
                    continue
                med = lambda k, got=got: float(np.median([g[k] for g in got]))  # noqa: E731
                saved = float(np.median([1 - g["refined"] / g["unrefined"] for g in got]))
                print(f"{robot:14} {env:5} {mode:4} {len(got):>6} {med('unrefined'):>10.2f} "
                      f"{med('refined'):>9.2f} {saved:>6.1%} {med('programs'):>8.0f} "
                      f"{med('rejected'):>8.0f} {med('seconds'):>6.2f}")
    out = ROOT / "benchmarks" / "results" / "bench_refine_nonlinear.json"
    out.write_text(json.dumps({"machine": machine(), "args": vars(args), "runs": rows},
                              indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
