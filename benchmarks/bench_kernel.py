"""Speed of the interval kernel: one Δt interval of the 4-D double integrator, m = 10,
7 boxes (env4) + 4 workspace and 4 velocity keep-ins + 4 control faces.

Prints a table and writes ``benchmarks/results/bench_kernel.json``. All variants run side by
side in one process, interleaved, on identical inputs.

    python benchmarks/bench_kernel.py [--calls 5000] [--repeats 7]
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

import casadi as ca
import numpy as np

import symgbt as sg
from symgbt.barriers import risk_quantile
from symgbt.kernels import IntervalKernel, bind_buffers, compiled_function, interval_reference
from symgbt.kernels._compile import signature
from symgbt.kernels.lanes import LANES


def setup():
    """The env4 double-integrator problem's dynamics, constraints and uniform quantiles."""
    p = sg.benchmarks.problem("env4", system="double_integrator")
    dyn = sg.BeliefDynamics(p.system, p.gain)
    cons = p.constraints
    c = np.full(cons.n_constraints, risk_quantile(0.1 / cons.n_constraints))
    return dyn, cons, c


def per_call(fn, calls, repeats):
    """Median and best time per call (µs) over ``repeats`` batches of ``calls``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - t) / calls * 1e6)
    return float(np.median(times)), float(np.min(times))


def call_floor():
    """A compiled one-operation function called through its buffers, as the kernel is: what
    a call costs whatever it computes (the share that evaluating several intervals in one
    call could save)."""
    x = ca.SX.sym("x")
    name = "symgbt_floor_" + signature({"what": "one operation"})
    fn, _, _ = compiled_function(name, lambda: ca.Function(name, [x], [2.0 * x]))
    a, b = np.zeros(1), np.zeros(1)
    keep = (a, b, *bind_buffers(fn, [a], [b]))     # the arrays too: the buffer has addresses
    return lambda keep=keep: keep[3]()


#: Groups of lanes the batched variant evaluates in one call.
LANE_GROUPS = 16


def _lane_variant(k, lanes, x0, S0, L0, u):
    """``LANE_GROUPS × LANES`` copies of the interval in the kernel's lanes, checked equal to
    the kernel's own result (bit for bit), as a callable evaluating them all."""
    lanes.mean[...], lanes.Sigma[...], lanes.Lambda[...] = x0, S0, L0
    lanes.u[0], lanes.R[0] = u, k._R.reshape(lanes.R.shape[-2:])
    lanes.measured[0] = k._meas[0]
    active = np.array([LANE_GROUPS])
    lanes.evaluate(active)
    one = k(x0, S0, L0, u)
    if not (np.all(lanes.end_mean[0] == one.mean) and np.all(lanes.end_Sigma[0] == one.Sigma)
            and np.all(lanes.violations[0] == k.violations[0])):
        raise AssertionError("the lanes differ from the kernel")
    return lambda: lanes.evaluate(active)


#: Intervals of the run variant (one edge of a planner, each interval's end the next start).
RUN_INTERVALS = 10


def _run_variant(k, x0, S0, L0, u):
    """``RUN_INTERVALS`` consecutive intervals in one call (:meth:`IntervalKernel.run`, no
    stop), checked equal to the kernel called interval by interval (bit for bit)."""
    U = np.tile(u, (RUN_INTERVALS, 1))
    x, S, L = x0, S0, L0
    for _ in range(RUN_INTERVALS):
        out = k(x, S, L, u)
        x, S, L = out.mean.copy(), out.Sigma.copy(), out.Lambda.copy()
    k(x0, S0, L0, u)          # (the start in the inputs)
    X, Ss, Ls, done = k.run(U, stop=False)
    if not (done == RUN_INTERVALS and np.all(X[-1] == x) and np.all(Ss[-1] == S)):
        raise AssertionError("the run differs from the kernel's calls")
    x0v, S0v, L0v = k.inputs[:3]

    def run():
        x0v[:], S0v[:], L0v[:] = x0, S0.ravel(), L0.ravel()
        k.run(U, stop=False)
    return run


CACHED_LOAD = """
import time, sys
sys.path.insert(0, {root!r})
import numpy as np
from benchmarks.bench_kernel import setup
from symgbt.kernels import IntervalKernel
dyn, cons, c = setup()
t = time.perf_counter()
IntervalKernel(dyn, cons, c, risk={risk!r})
print(time.perf_counter() - t)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_kernel.json"))
    args = ap.parse_args(argv)

    dyn, cons, c = setup()
    rng = np.random.default_rng(0)
    x0 = np.array([15.0, 19.0, 2.0, 1.0])
    A = rng.normal(size=(4, 4))
    S0, L0, u = 0.1 * np.eye(4) + 0.01 * A @ A.T, 0.05 * np.eye(4), np.array([1.0, -0.5])
    rows, record = [], {"machine": sg.experiments.machine(),
                        "constraints": cons.n_constraints, "substeps": 10, "variants": {}}
    root = str(Path(__file__).resolve().parent.parent)
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SYMGBT_CACHE_DIR"] = cache
        floor = call_floor()
        for risk in ("uniform", "tight"):
            t = time.perf_counter()
            k = IntervalKernel(dyn, cons, c, risk=risk)
            first = time.perf_counter() - t
            t = time.perf_counter()
            k = IntervalKernel(dyn, cons, c, risk=risk)
            cached_in = time.perf_counter() - t
            out = subprocess.run([sys.executable, "-c", CACHED_LOAD.format(root=root, risk=risk)],
                                 capture_output=True, text=True, env=dict(os.environ), check=True)
            cached_new = float(out.stdout.strip().splitlines()[-1])
            sx = IntervalKernel(dyn, cons, c, risk=risk, backend="sx")
            ref = interval_reference(dyn, cons, c, x0, S0, L0, u, risk=risk)
            err = float(np.max(np.abs(k(x0, S0, L0, u).h - ref.h)))
            timings = {}
            # Interleave the variants so that machine noise hits them alike.
            variants = {
                "compiled (call)": lambda k=k: k(x0, S0, L0, u),
                "compiled (loaded buffers)": k.evaluate_loaded,
                "SX virtual machine": lambda sx=sx: sx(x0, S0, L0, u),
                "numpy reference": lambda risk=risk: interval_reference(
                    dyn, cons, c, x0, S0, L0, u, risk=risk),
            }
            variants["compiled, one operation (the call's floor)"] = floor
            lanes = k.lanes(LANE_GROUPS)
            if lanes is not None:       # 64 intervals a call: the time per interval
                variants[f"compiled lanes ({LANE_GROUPS * LANES} intervals a call)"] = \
                    _lane_variant(k, lanes, x0, S0, L0, u)
            variants[f"compiled run ({RUN_INTERVALS} intervals a call)"] = _run_variant(
                k, x0, S0, L0, u)
            for name, fn in variants.items():
                calls = args.calls if "numpy" not in name and "SX" not in name else args.calls // 20
                timings[name] = per_call(fn, max(calls, 50), args.repeats)
            ratio = timings["numpy reference"][0] / timings["compiled (call)"][0]
            run_name = f"compiled run ({RUN_INTERVALS} intervals a call)"
            timings[run_name] = tuple(v / RUN_INTERVALS for v in timings[run_name])
            lane_name = next((nm for nm in timings if nm.startswith("compiled lanes")), None)
            if lane_name is not None:       # per interval: the time of a call / intervals
                timings[lane_name] = tuple(v / (LANE_GROUPS * LANES)
                                           for v in timings[lane_name])
                lane_ratio = timings["numpy reference"][0] / timings[lane_name][0]
            record["variants"][risk] = {
                "first_compile_s": first, "cached_load_same_process_s": cached_in,
                "cached_load_new_process_s": cached_new,
                "per_interval_us": {name: {"median": v[0], "best": v[1]}
                                    for name, v in timings.items()},
                "speedup_vs_numpy": ratio, "max_abs_diff_vs_reference": err,
            }
            for name, (med, best) in timings.items():
                rows.append((risk, name, f"{med:9.2f}", f"{best:9.2f}"))
            rows.append((risk, "speed-up compiled vs numpy", f"{ratio:9.1f}x", ""))
            if lane_name is not None:
                record["variants"][risk]["speedup_lanes_vs_numpy"] = lane_ratio
                rows.append((risk, "speed-up compiled lanes vs numpy", f"{lane_ratio:9.1f}x",
                             ""))
            rows.append((risk, "first JIT compile (s)", f"{first:9.3f}", ""))
            rows.append((risk, "cached load, new process (s)", f"{cached_new:9.4f}", ""))
            rows.append((risk, "cached load, same process (s)", f"{cached_in:9.4f}", ""))
    w = max(len(r[1]) for r in rows)
    print(f"{'risk':8} {'what':{w}} {'median':>10} {'best':>10}   (µs per interval unless noted)")
    for r in rows:
        print(f"{r[0]:8} {r[1]:{w}} {r[2]:>10} {r[3]:>10}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
