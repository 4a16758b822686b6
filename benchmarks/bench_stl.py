"""Temporal-logic tasks on env1: time to the first solution, and what Monte Carlo measures.

1. **Search**: for each task of :data:`symgbt.benchmarks.TEMPORAL_TASKS`, CT-RRT and CT-SST
   on the single integrator, CT-RRT on the double integrator and the unicycle (windows
   twice as long), CT-RRBT on the single integrator, to their first solution, ``--seeds``
   seeds, ``--time`` s each: the median and the share solved.
2. **Monte Carlo** (``--rollouts`` rollouts of one CT-RRT and one DT-RRT plan per task, seed
   0): the largest share of rollouts that break, at one instant, the world's constraints or
   an atom the plan needs then (what the per-instant guarantee bounds by ``P_safe``; with
   its Clopper–Pearson upper bound), the worst witness's failure against ``δ``, and the
   whole formula's satisfaction over the run (which the guarantee does not bound). The DT
   plans are checked at the measurement times only: the contrast shows what happens between
   them.
3. **The deterministic baseline** (:func:`symgbt.baselines.stl_milp`, ``--milp-time`` s, at
   margin 0 and ``--margin``): its status and time, and Monte Carlo of its plan under the
   same closed loop: the whole formula's satisfaction and the largest per-instant violation
   of the world's constraints, beside a CT-RRT plan's.
4. **CT against DT between measurements**: "reach B within 20 s, never in the strip S" with
   S a 2-wide strip across the way (``--contrast`` seeds, CT-RRT and DT-RRT): the share of
   plans whose largest per-instant violation exceeds ``P_safe``.

Prints the tables and writes ``benchmarks/results/bench_stl.json``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_stl.py [--seeds 20] [--time 10]
        [--only search montecarlo baseline contrast]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine
from symgbt.montecarlo import clopper_pearson_upper

ROOT = Path(__file__).resolve().parent.parent


#: (system, planner, time scale): the unicycle, at 5 m/s less its feedback's spread, on the
#: tasks with their windows twice as long (sg.benchmarks.temporal(time_scale=2)).
SEARCHES = [("single_integrator", "rrt", 1.0), ("single_integrator", "sst", 1.0),
            ("double_integrator", "rrt", 1.0), ("unicycle", "rrt", 2.0),
            ("single_integrator", "rrbt", 1.0)]


def search(name, system, planner, seeds, limit, scale=1.0):
    p = sg.benchmarks.temporal(name, system=system, time_scale=scale)
    out = []
    for seed in range(seeds):
        r = sg.plan(p, planner, "ct", seed=seed, time_limit=limit,
                    stop=sg.planners.FirstSolution())
        out.append(r.stats.get("time_to_first_solution") if r.solved else None)
    return out


def monte_carlo(name, mode, rollouts, system="single_integrator"):
    p = sg.benchmarks.temporal(name, system=system)
    r = sg.plan(p, "rrt", mode, seed=0, max_iterations=20000, time_limit=60)
    if not r.solved:
        return None
    rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=rollouts, seed=0)
    inst = rep.instant_violation_probability
    i = int(np.argmax(inst))
    k = int(round(inst[i] * rollouts))
    step = p.system.dt / rep.fine_steps
    worst = max((rep.task_violation_probability[int(round(t / step))]
                 for _, _, t in rep.witnesses), default=0.0)
    return {"instant_max": float(inst[i]), "instant_time": float(rep.times[i]),
            "instant_upper": float(clopper_pearson_upper(k, rollouts)),
            "p_safe": p.p_safe, "delta": p.task.delta, "witness_worst": float(worst),
            "witnesses": rep.witnesses, "satisfaction": rep.task_satisfaction_probability,
            "world_max": rep.max_violation_probability, "cost": r.cost, **_by_kind(rep)}


def _by_kind(rep):
    """The largest per-instant violation of the state constraints (obstacles, workspace,
    velocity) and of the control set, apart."""
    kinds = rep.violation_by_kind
    state = sum(v for k, v in kinds.items() if k != "control")
    return {"state_max": float(np.max(state)),
            "control_max": float(np.max(kinds["control"])) if "control" in kinds else 0.0}


def baseline(name, system, margin, limit, rollouts):
    p = sg.benchmarks.temporal(name, system=system)
    r = sg.baselines.stl_milp(p, margin=margin, time_limit=limit)
    out = {"status": r.status.value, "elapsed": r.stats.get("elapsed"),
           "binaries": r.stats["binaries"], "message": r.message, "cost": r.cost}
    if r.solved:
        rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=rollouts, seed=0)
        out.update(satisfaction=rep.task_satisfaction_probability,
                   world_max=rep.max_violation_probability, **_by_kind(rep))
    return out


CONTRAST_PROBLEM = sg.benchmarks.problem("env1").replace(task=sg.TemporalTask(
    "F[0,20] B & G[0,20] !S", {"S": sg.Box([24, 0], [26, 12]), "B": sg.Box([40, 5], [48, 12])}))


def contrast(mode, seeds, rollouts):
    out = []
    for seed in range(seeds):
        r = sg.plan(CONTRAST_PROBLEM, "rrt", mode, seed=seed, max_iterations=20000,
                    time_limit=30)
        if not r.solved:
            out.append(None)
            continue
        rep = sg.montecarlo.evaluate(CONTRAST_PROBLEM, r.plan, n_rollouts=rollouts, seed=0)
        out.append(float(rep.instant_violation_probability.max()))
    return out


def run_search(args, rows):
    print(f"{'task':15} {'system':18} {'planner':7} {'median s':>9} {'solved':>7}")
    for name in sg.benchmarks.TEMPORAL_TASKS:
        for system, planner, scale in SEARCHES:
            t = search(name, system, planner, args.seeds, args.time, scale)
            rows[f"{name}/{system}/{planner}"] = t
            ok = [x for x in t if x is not None]
            med = float(np.median([x if x is not None else np.inf for x in t]))
            print(f"{name:15} {system:18} {planner:7} {med:>9.3f} {len(ok)}/{len(t):<5}",
                  flush=True)


def run_montecarlo(args, rows):
    print(f"\n{'task':15} {'mode':4} {'max p̂(t)':>10} {'upper':>7} {'P_safe':>7} "
          f"{'witness':>8} {'δ':>7} {'formula':>8}")
    for name in sg.benchmarks.TEMPORAL_TASKS:
        for mode in ("ct", "dt"):
            m = monte_carlo(name, mode, args.rollouts)
            rows[f"{name}/{mode}"] = m
            if m is None:
                print(f"{name:15} {mode:4} unsolved")
                continue
            print(f"{name:15} {mode:4} {m['instant_max']:>10.4f} {m['instant_upper']:>7.4f} "
                  f"{m['p_safe']:>7.3f} {m['witness_worst']:>8.4f} {m['delta']:>7.4f} "
                  f"{m['satisfaction']:>8.3f}")


def run_baseline(args, rows):
    print(f"\n{'task':15} {'system':18} {'planner':16} {'status':>9} {'s':>6} {'formula':>8} "
          f"{'max p̂(t)':>10} {'state':>7} {'control':>7}")
    for name in sg.benchmarks.TEMPORAL_TASKS:
        for system in ("single_integrator", "double_integrator"):
            m = monte_carlo(name, "ct", args.rollouts, system)
            rows[f"{name}/{system}/ct-rrt"] = m
            if m is not None:
                print(f"{name:15} {system:18} {'CT-RRT':16} {'solved':>9} {'':>6} "
                      f"{m['satisfaction']:>8.3f} {m['world_max']:>10.4f} "
                      f"{m['state_max']:>7.4f} {m['control_max']:>7.4f}")
            for margin in (0.0, args.margin):
                b = baseline(name, system, margin, args.milp_time, args.rollouts)
                label = f"milp margin {margin:g}"
                rows[f"{name}/{system}/{label}"] = b
                sat = (f"{b['satisfaction']:>8.3f} {b['world_max']:>10.4f} "
                       f"{b['state_max']:>7.4f} {b['control_max']:>7.4f}") \
                    if "satisfaction" in b else ""
                print(f"{name:15} {system:18} {label:16} {b['status']:>9} "
                      f"{b['elapsed']:>6.1f} {sat}", flush=True)


def run_contrast(args, rows):
    print(f"\n{'mode':4} {'plans':>5} {'max p̂(t) > P_safe':>19}  max p̂(t) per seed")
    for mode in ("ct", "dt"):
        got = contrast(mode, args.contrast, args.rollouts)
        rows[mode] = got
        done = [g for g in got if g is not None]
        bad = sum(g > CONTRAST_PROBLEM.p_safe for g in done)
        print(f"{mode:4} {len(done):>5} {bad:>19}  {[round(g, 3) for g in done]}")


SECTIONS = {"search": run_search, "montecarlo": run_montecarlo, "baseline": run_baseline,
            "contrast": run_contrast}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--time", type=float, default=10.0)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--contrast", type=int, default=10)
    ap.add_argument("--milp-time", type=float, default=30.0)
    ap.add_argument("--margin", type=float, default=1.0)
    ap.add_argument("--only", nargs="+", choices=list(SECTIONS),
                    help="run these sections and keep the others of the saved JSON")
    args = ap.parse_args()
    out = ROOT / "benchmarks" / "results" / "bench_stl.json"
    saved = json.loads(out.read_text()) if args.only and out.exists() else {}
    rows = {k: saved.get(k, {}) for k in SECTIONS}
    for name, section in SECTIONS.items():
        if args.only is None or name in args.only:
            rows[name] = {}
            section(args, rows[name])
    out.write_text(json.dumps({"machine": machine(), "args": vars(args), **rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
