"""Instructions per CT-RRT iteration, this checkout against another revision, by callgrind.

Wall-clock ratios on a shared machine move by tens of percent between minutes; callgrind
counts instructions, the same for the same code and inputs whatever else runs. For each
side, two fixed-iteration searches (env4, single integrator, seeds 0–2, kernels compiled
beforehand) under ``valgrind --tool=callgrind``; the difference of their totals over the
difference of their iterations is the cost of one iteration, import and set-up cancelled.

    python benchmarks/bench_instructions.py [--base REV] [--low 500] [--high 1500]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SEARCH = r"""
import sys
sys.path.insert(0, {root!r})
import symgbt as sg
from symgbt.planners import IterationLimit
p = sg.benchmarks.problem("env4")
for seed in range(3):
    sg.plan(p, "rrt", "ct", seed=seed, stop=IterationLimit({n}), time_limit=None)
"""


def instructions(root, cache, n, tmp):
    env = dict(os.environ, SYMGBT_CACHE_DIR=str(cache), OPENBLAS_NUM_THREADS="1")
    code = SEARCH.format(root=str(root), n=n)
    out = Path(tmp) / f"cg.{Path(root).name}.{n}.out"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                    sys.executable, "-c", code], env=env, capture_output=True, check=True)
    return int(re.search(r"^summary: (\d+)", out.read_text(), re.M).group(1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD~1")
    ap.add_argument("--low", type=int, default=500)
    ap.add_argument("--high", type=int, default=1500)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "bench_instructions.json"))
    args = ap.parse_args(argv)
    rev = subprocess.run(["git", "rev-parse", args.base], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="symgbt-instr-") as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), rev], cwd=ROOT,
                       capture_output=True, check=True)
        try:
            per = {}
            for name, root in (("base", base), ("new", ROOT)):
                cache = Path(tmp) / f"cache-{name}"
                warm = SEARCH.format(root=str(root), n=10)
                subprocess.run([sys.executable, "-c", warm], check=True,
                               env=dict(os.environ, SYMGBT_CACHE_DIR=str(cache)))
                lo = instructions(root, cache, args.low, tmp)
                hi = instructions(root, cache, args.high, tmp)
                per[name] = (hi - lo) / (3 * (args.high - args.low))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT,
                           capture_output=True)
    ratio = per["new"] / per["base"]
    print(f"{'side':6s} {'instructions / iteration':>26s}")
    for k, v in per.items():
        print(f"{k:6s} {v:26.0f}")
    print(f"new / base = {ratio:.4f} (iterations per second ≈ {1 / ratio:.3f} of base)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"base": rev, "low": args.low, "high": args.high,
                                          "per_iteration": per, "ratio": ratio}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
