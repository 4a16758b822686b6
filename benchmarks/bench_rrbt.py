"""RRBT on the GaussianBeliefTrees scenes, beside the belief trees.

For each scene (:data:`symgbt.benchmarks.SCENES`) and ``--runs`` seeds, with the scenes'
planner settings (edges of 1 to 20 intervals):

* **CT-RRBT**, anytime for ``--time`` seconds: solved, the time to its first solution, the
  cost at the end, vertices and belief nodes; each plan re-checked on a grid four times finer
  (the model of the same problem with ``4 m`` sub-steps, dense check, tight risk: the Boole
  sum of every constraint's risk at most ``P_safe`` at every point) and by Monte Carlo
  (``--rollouts`` rollouts, the filter by the plan's schedule): success and the largest
  ``p̂(t)``.
* **DT-RRBT**, to its first solution (within ``--time``): solved, time, cost, nodes.

The CT-RRT and CT-SST rows beside them are read from ``bench_scenes.json`` (the same scenes
and seeds, measured by ``bench_scenes.py`` on this kind of machine). Runs go on ``--workers``
processes (one per core); each is appended to ``bench_rrbt_runs.jsonl`` as it ends and kept
by a new start (delete the file to start over). Prints the table and writes
``benchmarks/results/bench_rrbt.json`` and ``.md``.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_rrbt.py [--runs 20] [--time 60]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import symgbt as sg
from symgbt.experiments import machine

ROOT = Path(__file__).resolve().parent.parent
SCENES = sg.benchmarks.scene_names()


def fine_grid_ok(problem, plan, factor=4):
    """Whether every interval of a CT plan keeps its chance constraint on a grid ``factor``
    times finer (dense check, tight risk); the scenes have one gain."""
    fine = problem.replace(substeps=factor * problem.substeps, check="dense", risk="tight")
    model = sg.models.model(fine, plan.mode)
    x, S, L = plan.belief.means[0], plan.belief.Sigma[0], plan.belief.Lambda[0]
    for u in plan.controls:
        if model.check(x, S, L, u) >= 0:
            return False
        x, S, L = (a.copy() for a in model.end)
    return True


def one_run(scene, mode, seed, limit, rollouts):
    p = sg.benchmarks.problem(scene)
    algo = sg.planners.planner("rrbt", **sg.benchmarks.planner_settings(scene))
    stop = None if mode == "ct" else sg.planners.FirstSolution()
    r = sg.plan(p, algo, mode, seed=seed, time_limit=limit, stop=stop)
    st = r.stats
    out = {"scene": scene, "mode": mode, "seed": seed, "solved": r.solved,
           "first": st.get("time_to_first_solution"), "cost": r.cost if r.solved else None,
           "iterations": st["iterations"], "vertices": st["vertices"],
           "belief_nodes": st["belief_nodes"], "belief_nodes_added": st["belief_nodes_added"],
           "propagations": st["propagations"]}
    if r.solved and mode == "ct":
        out["fine_ok"] = fine_grid_ok(p, r.plan)
        if rollouts:
            rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=rollouts, seed=seed)
            out.update(success=rep.success_probability, max_p=rep.max_violation_probability,
                       max_p_upper=rep.max_violation_upper)
    return out


def runs(n, limit, rollouts, workers, log):
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[(r["scene"], r["mode"], r["seed"])] = r
    jobs = [(s, mo, seed) for s in SCENES for mo in ("ct", "dt") for seed in range(n)]
    todo = [j for j in jobs if j not in done]
    with ProcessPoolExecutor(workers) as ex:
        futs = [ex.submit(one_run, s, mo, seed, limit, rollouts) for s, mo, seed in todo]
        for f in futs:
            r = f.result()
            done[(r["scene"], r["mode"], r["seed"])] = r
            with log.open("a") as fh:
                fh.write(json.dumps(r) + "\n")
            print(f"  {r['scene']} {r['mode']}-rrbt seed {r['seed']}: first {r['first']}, "
                  f"cost {r['cost']}, belief nodes {r['belief_nodes']}", flush=True)
    return [done[j] for j in jobs]


def trees(path):
    """CT-RRT and CT-SST rows of ``bench_scenes.json`` (None when it is missing)."""
    if not path.exists():
        return {}
    rows = json.loads(path.read_text())["rows"]
    return {(r["scene"], r["cell"]): r for r in rows if r["cell"] in ("CT-RRT", "CT-SST")}


def summarise(records, limit):
    rows = []
    for s in SCENES:
        for mo in ("ct", "dt"):
            rs = [r for r in records if (r["scene"], r["mode"]) == (s, mo)]
            ok = [r for r in rs if r["solved"]]
            med = (lambda k: float(np.median([r[k] for r in ok])) if ok else None)  # noqa
            rows.append({
                "scene": s, "cell": f"{mo.upper()}-RRBT", "solved": len(ok), "runs": len(rs),
                "first_median": med("first"),
                "first_max": max((r["first"] for r in ok), default=None),
                "cost_median": med("cost"), "cost_at": limit if mo == "ct" else "first",
                "belief_nodes_median": med("belief_nodes"), "vertices_median": med("vertices"),
                "fine_ok": all(r.get("fine_ok", True) for r in ok),
                "success_median": med("success") if mo == "ct" and ok else None,
                "max_p": max((r["max_p"] for r in ok if "max_p" in r), default=None),
            })
    return rows


def markdown(rows, beside, args):
    f = lambda v, d=3: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    lines = [f"{args.runs} seeds per scene; CT-RRBT anytime for {args.time:g} s (cost at the "
             f"end), DT-RRBT to its first solution; CT plans re-checked on a 4x finer grid and "
             f"by Monte Carlo ({args.rollouts} rollouts, P_safe = 0.05). CT-RRT (first "
             f"solution) and CT-SST (cost at 60 s) from bench_scenes.", "",
             "| scene | planner | solved | first solution (median / max s) | cost (median) | "
             "belief nodes (median) | 4x grid | MC success (median) | max p̂ |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in SCENES:
        for r in [r for r in rows if r["scene"] == s]:
            lines.append(
                f"| {s} | {r['cell']} | {r['solved']}/{r['runs']} | {f(r['first_median'])} / "
                f"{f(r['first_max'])} | {f(r['cost_median'], 1)} | "
                f"{f(r['belief_nodes_median'], 0)} | "
                f"{'ok' if r['cell'].startswith('CT') and r['fine_ok'] else '—'} | "
                f"{f(r['success_median'])} | {f(r['max_p'], 4)} |")
        for cell in ("CT-RRT", "CT-SST"):
            b = beside.get((s, cell))
            if b:
                lines.append(f"| {s} | {cell} | {b['solved']}/{b['runs']} | "
                             f"{f(b['first_median'])} / — | {f(b['cost_median'], 1)} | — | — | "
                             f"{f(b['success_median'])} | {f(b['max_p'], 4)} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--time", type=float, default=60.0)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = runs(args.runs, args.time, args.rollouts, args.workers,
                   out / "bench_rrbt_runs.jsonl")
    rows = summarise(records, args.time)
    md = markdown(rows, trees(out / "bench_scenes.json"), args)
    print(md)
    (out / "bench_rrbt.json").write_text(json.dumps(
        {"machine": machine(), "args": vars(args), "rows": rows, "records": records},
        indent=1))
    (out / "bench_rrbt.md").write_text(md + "\n")
    print(f"wrote {out / 'bench_rrbt.json'} and .md")


if __name__ == "__main__":
    main()
