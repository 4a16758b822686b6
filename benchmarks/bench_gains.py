"""What a gain chosen per edge costs in the interval check: a buffer copy, not a recompile.

On ``sg.benchmarks.two_gains()`` (two LQR gains), the same intervals checked by one model
(its kernel compiled once with ``K`` and ``Φ_cl`` dense) three ways, interleaved in one
process: always the first gain, always the second, and alternating (every call loads the
other gain's buffers). Beside them, the fixed-gain model's kernel (``K`` and ``Φ_cl``
compiled with their own sparsity) and the time to compile one kernel, which is what a
recompile per gain would cost. Prints the table and writes
``benchmarks/results/bench_gains.json`` and ``.md``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_gains.py
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

ROOT = Path(__file__).resolve().parent.parent


def intervals(problem, n, seed=0):
    """``n`` checkable starts along a plan of the problem (belief, control)."""
    res = sg.plan(problem, sg.RRT(max_steps=10), "ct", seed=seed)
    plan, m = res.plan, problem.substeps
    out = []
    for k in range(plan.n_intervals):
        b = plan.belief[k * m]
        out.append((b.mean, b.Sigma, b.Lambda, plan.controls[k]))
    return [out[i % len(out)] for i in range(n)]


def per_call(model, cases, gains):
    t = time.perf_counter()
    for (x, S, L, u), g in zip(cases, gains):
        model.check(x, S, L, u, g)
    return (time.perf_counter() - t) / len(cases)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    problem = sg.benchmarks.two_gains()
    fixed_problem = sg.benchmarks.two_gains((4.0,))
    cases = intervals(problem, args.calls)
    model = sg.models.model(problem, "ct")
    fixed = sg.models.model(fixed_problem, "ct")
    model.prepare()
    fixed.prepare()
    n = len(cases)
    ways = {"gain 0 always": np.zeros(n, int), "gain 1 always": np.ones(n, int),
            "alternating": np.arange(n) % 2}
    rows = {k: [] for k in [*ways, "fixed-gain kernel"]}
    for _ in range(args.rounds):
        for k, g in ways.items():
            rows[k].append(per_call(model, cases, g))
        rows["fixed-gain kernel"].append(per_call(fixed, cases, np.zeros(n, int)))
    best = {k: min(v) for k, v in rows.items()}
    # one compile, in a fresh cache directory (what a recompile per gain would cost)
    with tempfile.TemporaryDirectory() as d:
        old = os.environ.get("SYMGBT_CACHE_DIR")
        os.environ["SYMGBT_CACHE_DIR"] = d
        try:
            t = time.perf_counter()
            sg.models.model(problem, "ct").prepare()
            compile_s = time.perf_counter() - t
        finally:
            if old is None:
                os.environ.pop("SYMGBT_CACHE_DIR")
            else:
                os.environ["SYMGBT_CACHE_DIR"] = old
    base = best["gain 0 always"]
    lines = [f"Interval checks on two_gains, {n} calls, best of {args.rounds} rounds "
             f"(µs per call; ratio to 'gain 0 always'):", "",
             "| way | µs per check | ratio |", "|---|---|---|"]
    lines += [f"| {k} | {v * 1e6:.2f} | {v / base:.3f} |" for k, v in best.items()]
    lines += ["", f"Compiling one kernel: {compile_s:.2f} s (= {compile_s / base:.0f} checks)."]
    md = "\n".join(lines)
    print(md)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_gains.json").write_text(json.dumps(
        {"machine": machine(), "args": vars(args), "per_call": rows, "best": best,
         "compile_seconds": compile_s}, indent=1))
    (out / "bench_gains.md").write_text(md + "\n")
    print(f"wrote {out / 'bench_gains.json'} and .md")


if __name__ == "__main__":
    main()
