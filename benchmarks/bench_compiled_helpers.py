"""The nonlinear models' compiled helpers beside what they replace, in one process: the
discrete step and the path length compiled against CasADi's virtual machine (the same
expressions), the heading metric's nearest node in C against numpy's argmin, the Newton–
Kleinman gain's call, and each helper's first compile (a fresh cache) for the unicycle, the
kinematic car and the fixed-wing.

Prints a table and writes ``benchmarks/results/bench_compiled_helpers.json``::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_compiled_helpers.py
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from symgbt.dynamics import INTERNAL_STEPS, discrete_step
from symgbt.experiments import machine
from symgbt.kernels.small import compiled_nearest_turn
from symgbt.models._linearised import (
    Buffered,
    NewtonGain,
    compiled_length,
    compiled_step,
    length_function,
)
from symgbt.models._order import BeliefMetric
from symgbt.robots import ROBOTS

RESULTS = Path(__file__).resolve().parent / "results"
NAMES = ("unicycle", "kinematic_car", "fixed_wing")


def _us(fn, number, repeats):
    return float(np.median(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6)


def _first(make):
    """Seconds to build ``make()`` into a fresh cache (its compile), and the result."""
    t = time.perf_counter()
    out = make()
    return time.perf_counter() - t, out


def robot_rows(robot, number, repeats):
    s = ROBOTS[robot]()
    n, m = s.n_states, s.n_controls
    rng = np.random.default_rng(0)
    x, u = rng.uniform(-2, 2, n), np.abs(rng.uniform(0.5, 2, m))
    t_gain, gain = _first(lambda: NewtonGain(s))
    t_step, step = _first(lambda: compiled_step(s, 10))
    t_len, length = _first(lambda: compiled_length(s))
    vm_step = Buffered(discrete_step(s, 10 * INTERNAL_STEPS))
    vm_len = Buffered(length_function(s))
    K0 = np.zeros((m, n))
    return [
        {"robot": robot, "what": "Newton-Kleinman gain, first compile (s)", "value": t_gain},
        {"robot": robot, "what": "Newton-Kleinman gain, call (us)",
         "value": _us(lambda: gain(x, u, K0), number, repeats)},
        {"robot": robot, "what": "discrete step, first compile (s)", "value": t_step},
        {"robot": robot, "what": "discrete step compiled (us)",
         "value": _us(lambda: step(x, u, s.dt), number, repeats)},
        {"robot": robot, "what": "discrete step on the virtual machine (us)",
         "value": _us(lambda: vm_step(x, u, s.dt), number // 5, repeats)},
        {"robot": robot, "what": "path length, first compile (s)", "value": t_len},
        {"robot": robot, "what": "path length compiled (us)",
         "value": _us(lambda: length(x, u), number, repeats)},
        {"robot": robot, "what": "path length on the virtual machine (us)",
         "value": _us(lambda: vm_len(x, u), number, repeats)},
    ]


def nearest_rows(nodes, number, repeats):
    rng = np.random.default_rng(1)
    metric = BeliefMetric([0, 1], np.zeros((2, 2)), heading=(2, 13.2))
    means = np.column_stack([rng.uniform(0, 50, (nodes, 2)), rng.uniform(-3, 3, nodes)])
    keys = np.ascontiguousarray(means[:, :2])
    s = rng.uniform(0, 50, 2)
    d2 = ((keys - s) ** 2).sum(axis=1)
    fast = compiled_nearest_turn()
    assert fast(d2, keys, means, 2, s, 13.2) == int(np.argmin(metric.adjust(d2, keys, means, s)))
    return [
        {"robot": "-", "what": f"nearest with the turn, {nodes} nodes, C (us)",
         "value": _us(lambda: fast(d2, keys, means, 2, s, 13.2), number // 10, repeats)},
        {"robot": "-", "what": f"nearest with the turn, {nodes} nodes, numpy (us)",
         "value": _us(lambda: np.argmin(metric.adjust(d2, keys, means, s)), number // 10,
                      repeats)},
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--nodes", type=int, default=4000)
    ap.add_argument("--out", default=str(RESULTS / "bench_compiled_helpers.json"))
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SYMGBT_CACHE_DIR"] = cache        # the first compiles are compiles
        for robot in NAMES:
            rows += robot_rows(robot, args.number, args.repeats)
        rows += nearest_rows(args.nodes, args.number, args.repeats)
    print(f"{'robot':14s} {'what':52s} {'value':>10s}")
    for r in rows:
        print(f"{r['robot']:14s} {r['what']:52s} {r['value']:10.3f}")
    Path(args.out).write_text(json.dumps({"machine": machine(), "settings": vars(args),
                                          "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
