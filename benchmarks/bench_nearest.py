"""A belief tree's nearest-neighbour query: the compiled pass over the slots
(:meth:`symgbt.planners.BeliefTree.nearest`, :func:`symgbt.kernels.small.compiled_nearest_scan`)
beside numpy's expression over every node with its argmin (what the query was, and is with
a mask), for the W2 metric and for the heading metric's turn (the robots'), on trees of
``10³ .. 10⁵`` nodes with differing covariances, a tenth of them deactivated. Both give the
same node for every query (checked).

Prints a table and writes ``benchmarks/results/bench_nearest.json``::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_nearest.py
"""

from __future__ import annotations

import argparse
import json
import timeit
from pathlib import Path

import numpy as np

from symgbt.experiments import machine
from symgbt.models._order import BeliefMetric
from symgbt.planners._tree import BeliefTree

RESULTS = Path(__file__).resolve().parent / "results"


def tree_of(nodes, heading, rng):
    metric = BeliefMetric([0, 1], np.zeros((2, 2)), heading=heading)
    tree = BeliefTree(3, 2, 5, [0, 1], np.zeros((2, 2)), capacity=nodes, metric=metric)
    for i in range(nodes):
        mean = np.array([*rng.uniform(0, 50, 2), rng.uniform(-3, 3)])
        tree.add(i - 1, mean, rng.uniform(0.01, 1.0) * np.eye(3), 0.05 * np.eye(3), 0.0,
                 np.zeros((1, 2)))
    for i in rng.choice(np.arange(1, nodes), nodes // 10, replace=False):
        tree.deactivate(int(i))
    return tree


def numpy_nearest(tree, s):
    d2 = tree.distances2(s, turn=False)
    return tree.metric.nearest(d2, tree.key, tree.mean, s) if tree._heading \
        else int(np.argmin(d2))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=str(RESULTS / "bench_nearest.json"))
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    rows = []
    for heading in (None, (2, 10.9)):
        for nodes in (1000, 10000, 100000):
            tree = tree_of(nodes, heading, rng)
            samples = rng.uniform(0, 50, (args.queries, 2))
            assert all(tree.nearest(s) == numpy_nearest(tree, s) for s in samples)
            row = {"metric": "W2 + turn" if heading else "W2", "nodes": nodes}
            for name, call in (("compiled (us)", tree.nearest),
                               ("numpy (us)", lambda s, tree=tree: numpy_nearest(tree, s))):
                times = timeit.repeat(lambda call=call, qs=samples: [call(s) for s in qs], number=1,
                                      repeat=args.repeats)
                row[name] = float(np.median(times)) / args.queries * 1e6
            row["speed-up"] = row["numpy (us)"] / row["compiled (us)"]
            rows.append(row)
    print("| metric | nodes | compiled (µs) | numpy (µs) | speed-up |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['metric']} | {r['nodes']} | {r['compiled (us)']:.1f} | "
              f"{r['numpy (us)']:.1f} | {r['speed-up']:.1f}x |")
    Path(args.out).write_text(json.dumps({"machine": machine(), "settings": vars(args),
                                          "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
