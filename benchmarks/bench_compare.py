"""Speed of this checkout against another revision, measured side by side.

Checks out ``--base`` (a git revision, default ``HEAD~1``) into a temporary worktree and runs
the same measurements on both in alternating subprocesses (``--rounds`` rounds, the order
swapped every round, so that machine noise hits both alike):

* the compiled interval kernel: µs per interval, 4-D double integrator on env4 (m = 10,
  19 constraints), median of batches;
* CT-RRT iterations per second on env4 with the single integrator, fixed 3000-iteration
  searches;
* CT-RRT median time to the first solution on env4 and env6, both systems, ``--seeds`` seeds.

Prints, for each measure, the median over rounds and the best round (least time, most
iterations per second: the round least disturbed by the rest of the machine) of each side
with the ratios new / base, and writes
``benchmarks/results/bench_compare.json``. The measurements use only API that both sides
share (``sg.benchmarks.problem``, ``sg.plan``, ``sg.IntervalKernel``).

    python benchmarks/bench_compare.py [--base REV] [--rounds 5] [--seeds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

MEASURE = r"""
import json, sys, time
sys.path.insert(0, {root!r})
import numpy as np
import symgbt as sg
from symgbt.planners import IterationLimit

out = {{"symgbt": sg.__file__}}
p = sg.benchmarks.problem("env4", system="double_integrator")
k = sg.IntervalKernel(sg.BeliefDynamics(p.system, p.gain), p.constraints, p.quantiles)
x0 = np.array([15.0, 19.0, 2.0, 1.0]); S0 = 0.1 * np.eye(4); L0 = 0.05 * np.eye(4)
u = np.array([1.0, -0.5])
batches = []
for _ in range(7):
    t = time.perf_counter()
    for _ in range(3000):
        k(x0, S0, L0, u)
    batches.append((time.perf_counter() - t) / 3000 * 1e6)
out["kernel_us"] = float(np.median(batches))
p = sg.benchmarks.problem("env4")
sg.plan(p, "rrt", "ct", seed=0, max_iterations=1)
its = []
for seed in range(3):
    r = sg.plan(p, "rrt", "ct", seed=seed, stop=IterationLimit(3000), time_limit=None)
    its.append(r.stats["iterations"] / r.stats["elapsed"])
out["rrt_it_per_s"] = float(np.median(its))
for system in ("single_integrator", "double_integrator"):
    for env in ("env4", "env6"):
        q = sg.benchmarks.problem(env, system=system)
        sg.plan(q, "rrt", "ct", seed=0, max_iterations=1)
        t1 = [sg.plan(q, "rrt", "ct", seed=s, time_limit=60).stats["time_to_first_solution"]
              for s in range({seeds})]
        out[f"t1 {{system}} {{env}}"] = float(np.median(t1))
print(json.dumps(out))
"""


def measure(root, cache, seeds):
    env = dict(os.environ, SYMGBT_CACHE_DIR=str(cache))
    code = MEASURE.format(root=str(root), seeds=seeds)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=tempfile.gettempdir(), check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD~1", help="git revision to compare against")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_compare.json"))
    args = ap.parse_args(argv)
    rev = subprocess.run(["git", "rev-parse", args.base], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="symgbt-compare-") as tmp:
        tmp = Path(tmp)
        base = tmp / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), rev], cwd=ROOT,
                       capture_output=True, check=True)
        try:
            sides = {"base": base, "new": ROOT}
            for name, root in sides.items():  # compile the kernels before timing
                measure(root, tmp / f"cache-{name}", 1)
            runs = {"base": [], "new": []}
            t0 = time.time()
            for r in range(args.rounds):
                order = ("base", "new") if r % 2 == 0 else ("new", "base")
                for name in order:
                    runs[name].append(measure(sides[name], tmp / f"cache-{name}", args.seeds))
                print(f"round {r + 1}/{args.rounds} ({time.time() - t0:.0f} s)", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                           capture_output=True)
    keys = [k for k in runs["new"][0] if k != "symgbt"]
    table = {}
    for k in keys:
        best = max if "per_s" in k else min
        b = [x[k] for x in runs["base"]]
        n = [x[k] for x in runs["new"]]
        table[k] = {"base_median": float(np.median(b)), "new_median": float(np.median(n)),
                    "ratio_median": float(np.median(n) / np.median(b)),
                    "base_best": float(best(b)), "new_best": float(best(n)),
                    "ratio_best": float(best(n) / best(b))}
    print(f"\nbase {args.base} = {rev[:10]} against this checkout; {args.rounds} rounds")
    print(f"{'measure':30s} {'base med':>10s} {'new med':>10s} {'ratio':>6s}   "
          f"{'base best':>10s} {'new best':>10s} {'ratio':>6s}")
    for k, v in table.items():
        print(f"{k:30s} {v['base_median']:10.4g} {v['new_median']:10.4g} "
              f"{v['ratio_median']:6.3f}   {v['base_best']:10.4g} {v['new_best']:10.4g} "
              f"{v['ratio_best']:6.3f}")
    from symgbt.experiments import machine

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"machine": machine(), "base": rev, "rounds": args.rounds,
                                          "seeds": args.seeds, "table": table, "runs": runs},
                                         indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
