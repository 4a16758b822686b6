"""Speed and memory of the Monte-Carlo simulator.

For both systems of the suite: a 40-interval plan on env1 (hand-made, the figures do not
depend on the path), 5,000 rollouts with M = 40 fine steps per interval (1,601 fine steps per
rollout), in chunks of 2,000 rollouts; rollout fine-steps per second (median of repeats) and
the peak memory the simulation allocates (tracemalloc), for the compiled rollout loop
(``backend="auto"``; one thread, and two simulating a chunk's two seed blocks at once) and
the numpy loop (``backend="numpy"``), their repeats interleaved.
Beside them, the rate of numpy's standard normals and the ceiling it alone sets (``n``
draws per rollout fine step).

Prints a table and writes ``benchmarks/results/bench_montecarlo.json``.

    python benchmarks/bench_montecarlo.py [--rollouts 5000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.montecarlo import evaluate


def plan_for(problem, intervals=40):
    """The controls of a 40-interval plan: out along the bottom of the workspace and back."""
    k = intervals // 2
    controls = np.vstack([np.tile([2.0, 0.5], (k, 1)), np.tile([-1.0, 0.5], (intervals - k, 1))])
    return controls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fine-steps", type=int, default=40)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" /
                                          "bench_montecarlo.json"))
    args = ap.parse_args(argv)
    rows = []
    variants = {"compiled": ("auto", 1), "threads2": ("auto", 2), "numpy": ("numpy", 1)}
    for system in sg.benchmarks.SYSTEMS:
        p = sg.benchmarks.problem("env1", system=system)
        for mode in ("ct", "dt"):
            plan = sg.Plan.from_controls(p, plan_for(p), mode)
            times = {v: [] for v in variants}
            for r in range(args.repeats):
                for v, (backend, workers) in variants.items():   # interleaved repeats
                    t = time.perf_counter()
                    rep = evaluate(p, plan, n_rollouts=args.rollouts, seed=r,
                                   fine_steps=args.fine_steps, backend=backend,
                                   workers=workers)
                    times[v].append(time.perf_counter() - t)
            steps = args.rollouts * (len(rep.times) - 1)
            for v, (backend, workers) in variants.items():
                tracemalloc.start()
                evaluate(p, plan, n_rollouts=args.rollouts, seed=0, fine_steps=args.fine_steps,
                         backend=backend, workers=workers)
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
                med = float(np.median(times[v]))
                rows.append({"system": system, "mode": mode, "variant": v,
                             "backend": backend, "workers": workers,
                             "rollouts": args.rollouts, "intervals": plan.n_intervals,
                             "fine_steps": args.fine_steps, "seconds": med,
                             "rollout_steps_per_second": steps / med, "peak_bytes": peak})
    print(f"{'system':18s} {'mode':4s} {'variant':8s} {'rollouts':>8s} {'seconds':>8s} "
          f"{'M steps/s':>10s} {'peak MB':>8s}")
    for r in rows:
        print(f"{r['system']:18s} {r['mode']:4s} {r['variant']:8s} {r['rollouts']:8d} "
              f"{r['seconds']:8.2f} {r['rollout_steps_per_second'] / 1e6:10.2f} "
              f"{r['peak_bytes'] / 1e6:8.1f}")
    rate = {(r["system"], r["mode"], r["variant"]): r["rollout_steps_per_second"] for r in rows}
    si_name, di_name = sg.benchmarks.SYSTEMS
    for mode in ("ct", "dt"):
        for v in ("compiled", "threads2"):
            si, di = rate[(si_name, mode, v)], rate[(di_name, mode, v)]
            print(f"{mode} {v}: / numpy {si / rate[(si_name, mode, 'numpy')]:.2f}x (SI), "
                  f"{di / rate[(di_name, mode, 'numpy')]:.2f}x (DI); SI / DI {si / di:.2f}")
    # the ceiling the random numbers alone set: n standard normals per rollout fine step
    # (the process noise; the measurement's p per interval aside), numpy's generator
    rng, buf = np.random.default_rng(0), np.empty((2000, 2 * 40))
    t = time.perf_counter()
    for _ in range(100):
        rng.standard_normal(out=buf)
    normals = 100 * buf.size / (time.perf_counter() - t)
    ceiling = {system: normals / sg.benchmarks.problem("env1", system=system).system.n_states
               for system in sg.benchmarks.SYSTEMS}
    print(f"numpy normals: {normals / 1e6:.1f} M/s; the draws alone allow at most "
          + ", ".join(f"{k} {v / 1e6:.1f}" for k, v in ceiling.items()) + " M steps/s")
    out = {"machine": sg.experiments.machine(), "rows": rows, "normals_per_second": normals,
           "rng_ceiling_steps_per_second": ceiling}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
