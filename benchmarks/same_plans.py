"""Same seed, same plan: fingerprints of plans on the suites, to compare two revisions.

Plans every cell of the suite (both linear systems, env1–env6, CT and DT, RRT and SST), the
four GaussianBeliefTrees scenes (RRT, SST, RRBT) and the unicycle on env1 and env4, each
with seed 0 and an iteration budget (so that the plan does not depend on the machine's
speed), and records per cell the status, the cost, the iterations, the tree size and a
SHA-256 of the plan's nominal controls (and gain indices). ``--compare FILE`` prints the
cells whose fingerprint differs from a saved run.

    python benchmarks/same_plans.py [--out FILE] [--compare FILE] [--quick]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import symgbt as sg  # noqa: E402

BUDGET = {"rrt": 3000, "sst": 400, "rrbt": 150}


def cells(quick=False):
    envs = ("env1", "env4") if quick else tuple(f"env{i}" for i in range(1, 7))
    for system in ("single_integrator", "double_integrator"):
        for env in envs:
            for mode in ("ct", "dt"):
                for planner in ("rrt", "sst"):
                    yield env, system, mode, planner
    for scene in () if quick else ("gbt-empty", "gbt-block", "gbt-narrow", "gbt-underwater"):
        for mode in ("ct", "dt"):
            for planner in ("rrt", "sst", "rrbt"):
                yield scene, None, mode, planner
    for env in ("env1",) if quick else ("env1", "env4"):
        for mode in ("ct", "dt"):
            for planner in ("rrt", "sst"):
                yield env, "unicycle", mode, planner


def fingerprint(env, system, mode, planner):
    problem = (sg.benchmarks.problem(env) if system is None
               else sg.benchmarks.problem(env, system=system))
    params = sg.benchmarks.planner_settings(env, planner)
    r = sg.plan(problem, planner, mode, seed=0, time_limit=None,
                max_iterations=BUDGET[planner], **params)
    h = hashlib.sha256()
    if r.plan is not None:
        h.update(np.ascontiguousarray(r.plan.controls, dtype=float).tobytes())
        if r.plan.gains is not None:
            h.update(np.ascontiguousarray(r.plan.gains, dtype=float).tobytes())
    return {"status": r.status.value, "cost": float(r.cost), "iterations": r.stats["iterations"],
            "nodes": r.stats["nodes"], "controls": h.hexdigest()[:16],
            "intervals": 0 if r.plan is None else int(r.plan.n_intervals)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "same_plans.json"))
    ap.add_argument("--compare", default=None, help="a saved run to compare with")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    # read before anything is written: --compare may name the file --out overwrites
    old = json.loads(Path(args.compare).read_text()) if args.compare else None
    out, t0 = {}, time.time()
    for cell in cells(args.quick):
        key = " ".join(str(c) for c in cell)
        out[key] = fingerprint(*cell)
        f = out[key]
        print(f"{key:40s} {f['status']:12s} {f['cost']:10.4f} {f['iterations']:6d} "
              f"{f['nodes']:6d} {f['controls']}", flush=True)
    print(f"{len(out)} cells in {time.time() - t0:.0f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")
    if old is not None:
        diff = [k for k in out if k in old and out[k] != old[k]]
        missing = [k for k in out if k not in old]
        for k in diff:
            print(f"DIFFERS {k}: {old[k]} -> {out[k]}")
        print(f"{len(out) - len(diff) - len(missing)} identical, {len(diff)} differ, "
              f"{len(missing)} not in {args.compare}")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
