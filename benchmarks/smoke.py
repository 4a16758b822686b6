"""Every benchmark script run once with tiny budgets, so that a script the API has moved away
from says so at once (a benchmark run rarely, at full size, is where that shows otherwise).

Each script runs as its own process from a copy of ``benchmarks/`` (its results included:
some scripts read the tables of others) in a temporary directory, so that nothing under
``benchmarks/results`` is written; the figures mean nothing at these budgets, only whether
the script ran to its end. Scripts that need what this machine may lack say so and are
skipped: OMPL's Python bindings (``bench_ompl.py``), valgrind (``bench_instructions.py``);
``bench_compare.py`` and ``bench_instructions.py`` check out another revision, which is not
a smoke test's business.

    python benchmarks/smoke.py [--only NAME ...] [--workers 2]

Prints a table (script, ok, seconds, the last line of its error) and writes
``benchmarks/results/smoke.json``; exits 1 when a script failed.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Each script's tiny budget.
TINY = {
    "bench_certified": ["--runs", "1", "--tree-seeds", "1", "--rounds", "1"],
    "bench_compiled_helpers": ["--number", "10", "--repeats", "1", "--nodes", "100"],
    "bench_execute": ["--runs", "4", "--latency-runs", "1", "--workers", "1"],
    "bench_first_solutions": ["--runs", "1"],
    "bench_fixed_cost": ["--runs", "1"],
    "bench_gains": ["--calls", "10", "--rounds", "1"],
    "bench_kernel": ["--calls", "10", "--repeats", "1"],
    "bench_montecarlo": ["--rollouts", "200", "--repeats", "1", "--fine-steps", "10"],
    "bench_nearest": ["--queries", "5", "--repeats", "1"],
    "bench_nonlinear": ["--runs", "1", "--robot-runs", "1", "--time", "2", "--plans", "1",
                        "--rollouts", "50", "--workers", "1"],
    "bench_ompl": ["--runs", "1", "--workers", "1", "--time-limit", "1", "--sst-time", "0.2",
                   "--validate", "5", "--calls", "10"],
    "bench_planners": ["--seeds", "1", "--variant-seeds", "1", "--variant-limit", "0.5",
                       "--workers", "1"],
    "bench_refine": ["--runs", "1", "--sst-runs", "1", "--sst-time", "0.5",
                     "--rollouts", "50"],
    "bench_refine_nonlinear": ["--runs", "1", "--envs", "env1", "--iterations", "500"],
    "bench_robots": ["--runs", "1", "--time", "5"],
    "bench_rrbt": ["--runs", "1", "--time", "1", "--rollouts", "50", "--workers", "1",
                   "--sst-runs", "1"],
    "bench_rrbt_neighbors": ["--runs", "1", "--budget", "1", "--scenes", "gbt-empty"],
    "bench_scenes": ["--runs", "1", "--sst-time", "0.5", "--rrt-limit", "2",
                     "--rollouts", "50", "--workers", "1"],
    "bench_sst_radii": ["--runs", "1", "--budget", "0.5"],
    "bench_steer": ["--runs", "1", "--time", "2"],
    "bench_stl": ["--seeds", "1", "--time", "1", "--rollouts", "50", "--contrast", "1",
                  "--milp-time", "2"],
    "paper_tables": ["--plans", "1", "--rollouts", "50", "--sst-time", "0.2",
                     "--workers", "1"],
    "same_plans": ["--quick"],
}

#: Scripts not run here, and why.
SKIPPED = {"bench_compare": "checks out another revision",
           "bench_instructions": "checks out another revision (under valgrind)"}


def _missing(name):
    """Why this machine cannot run the script, or None."""
    if name == "bench_ompl" and importlib.util.find_spec("ompl") is None:
        return "no OMPL Python bindings"
    return None


def run(name, root, timeout):
    """One script from the copy at ``root``; its record."""
    t0 = time.perf_counter()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    try:
        res = subprocess.run([sys.executable, str(root / "benchmarks" / f"{name}.py"),
                              *TINY[name]], cwd=root, env=env, capture_output=True,
                             text=True, timeout=timeout)
        ok, tail = res.returncode == 0, (res.stderr.strip().splitlines() or [""])[-1]
    except subprocess.TimeoutExpired:
        ok, tail = False, f"no end within {timeout} s"
    return {"script": name, "ok": ok, "seconds": time.perf_counter() - t0,
            "error": "" if ok else tail}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args(argv)
    scripts = sorted(p.stem for p in HERE.glob("*.py")
                     if p.stem not in ("__init__", "smoke"))
    unknown = [s for s in scripts if s not in TINY and s not in SKIPPED]
    if unknown:
        raise SystemExit(f"smoke.py: no tiny budget for {unknown}: add them to TINY")
    names = [s for s in scripts if s in TINY and (args.only is None or s in args.only)]
    rows = [{"script": s, "ok": None, "seconds": 0.0, "error": why}
            for s in names if (why := _missing(s))]
    names = [s for s in names if not _missing(s)]
    with tempfile.TemporaryDirectory(prefix="symgbt-smoke-") as tmp:
        root = Path(tmp)
        shutil.copytree(HERE, root / "benchmarks",
                        ignore=shutil.ignore_patterns("__pycache__", "*.jsonl"))
        with ThreadPoolExecutor(args.workers) as pool:
            rows += list(pool.map(lambda s: run(s, root, args.timeout), names))
    rows += [{"script": s, "ok": None, "seconds": 0.0, "error": why}
             for s, why in SKIPPED.items()]
    rows.sort(key=lambda r: r["script"])
    print(f"{'script':26s} {'ok':>5s} {'s':>7s}  error")
    for r in rows:
        ok = "skip" if r["ok"] is None else ("yes" if r["ok"] else "NO")
        print(f"{r['script']:26s} {ok:>5s} {r['seconds']:7.1f}  {r['error']}")
    (HERE / "results" / "smoke.json").write_text(json.dumps(rows, indent=1))
    return 1 if any(r["ok"] is False for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
