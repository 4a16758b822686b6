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

Beside them, measured by the same script after the RRBT runs: **CT-RRT** to its first
solution (the same seeds, one run at a time) and **CT-SST** for ``--time`` seconds
(``--sst-runs`` seeds), with their tree sizes (belief nodes), and the Monte-Carlo columns of
``bench_scenes.json`` (the same plans' seeds, measured by ``bench_scenes.py``). Runs go on
``--workers`` processes (one per core; CT-RRT alone); each is appended to
``bench_rrbt_runs.jsonl`` as it ends and kept by a new start (delete the file to start
over). Prints the table and writes ``benchmarks/results/bench_rrbt.json`` and ``.md``.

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
        result = model.check(x, S, L, u)
        if not result.valid:
            return False
        x, S, L = result.end
    return True


def one_run(scene, mode, seed, limit, rollouts, planner="rrbt"):
    p = sg.benchmarks.problem(scene)
    algo = sg.planners.planner(planner, **sg.benchmarks.planner_settings(scene, planner))
    stop = sg.planners.FirstSolution() if mode == "dt" or planner == "rrt" else None
    r = sg.plan(p, algo, mode, seed=seed, time_limit=limit, stop=stop)
    st = r.stats
    out = {"scene": scene, "planner": planner, "mode": mode, "seed": seed, "solved": r.solved,
           "first": st.get("time_to_first_solution"), "cost": r.cost if r.solved else None,
           "iterations": st["iterations"], "vertices": st.get("vertices"),
           "belief_nodes": st.get("belief_nodes", st["nodes"]),
           "belief_nodes_added": st.get("belief_nodes_added", st["nodes_added"]),
           "propagations": st.get("propagations")}
    if planner != "rrbt":
        return out
    if r.solved and mode == "ct":
        out["fine_ok"] = fine_grid_ok(p, r.plan)
        if rollouts:
            rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=rollouts, seed=seed)
            out.update(success=rep.success_probability, max_p=rep.max_violation_probability,
                       max_p_upper=rep.max_violation_upper)
    return out


def _key(r):
    return r["scene"], r.get("planner", "rrbt"), r["mode"], r["seed"]


def runs(n, limit, rollouts, workers, log, sst_runs):
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done[_key(r)] = r

    def keep(r):
        done[_key(r)] = r
        with log.open("a") as fh:
            fh.write(json.dumps(r) + "\n")
        print(f"  {r['scene']} {r['mode']}-{r['planner']} seed {r['seed']}: first "
              f"{r['first']}, cost {r['cost']}, belief nodes {r['belief_nodes']}", flush=True)

    jobs = ([(s, "rrbt", mo, seed) for s in SCENES for mo in ("ct", "dt") for seed in range(n)]
            + [(s, "rrt", "ct", seed) for s in SCENES for seed in range(n)]
            + [(s, "sst", "ct", seed) for s in SCENES for seed in range(sst_runs)])
    todo = [j for j in jobs if j not in done]
    pooled = [j for j in todo if j[1] != "rrt"]
    with ProcessPoolExecutor(workers) as ex:
        futs = [ex.submit(one_run, s, mo, seed, limit, rollouts, pl) for s, pl, mo, seed in pooled
                if pl == "rrbt"]
        for f in futs:
            keep(f.result())
    for s, pl, mo, seed in todo:       # CT-RRT alone: its timing is the speed figure
        if pl == "rrt":
            keep(one_run(s, mo, seed, limit, 0, pl))
    with ProcessPoolExecutor(workers) as ex:
        futs = [ex.submit(one_run, s, mo, seed, limit, rollouts, pl) for s, pl, mo, seed in pooled
                if pl == "sst"]
        for f in futs:
            keep(f.result())
    return [done[j] for j in jobs]


def trees(path):
    """CT-RRT and CT-SST rows of ``bench_scenes.json`` (None when it is missing)."""
    if not path.exists():
        return {}
    rows = json.loads(path.read_text())["rows"]
    return {(r["scene"], r["cell"]): r for r in rows if r["cell"] in ("CT-RRT", "CT-SST")}


CELLS = [("rrbt", "ct"), ("rrbt", "dt"), ("rrt", "ct"), ("sst", "ct")]


def summarise(records, limit, beside):
    rows = []
    for s in SCENES:
        for pl, mo in CELLS:
            rs = [r for r in records if (r["scene"], r.get("planner", "rrbt"), r["mode"])
                  == (s, pl, mo)]
            ok = [r for r in rs if r["solved"]]
            med = (lambda k: float(np.median([r[k] for r in ok])) if ok else None)  # noqa
            cell = f"{mo.upper()}-{pl.upper()}"
            row = {
                "scene": s, "cell": cell, "solved": len(ok), "runs": len(rs),
                "first_median": med("first"),
                "first_max": max((r["first"] for r in ok), default=None),
                "cost_median": med("cost"),
                "cost_at": "first" if pl == "rrt" or mo == "dt" else limit,
                "belief_nodes_median": med("belief_nodes"),
                "fine_ok": all(r.get("fine_ok", True) for r in ok) if pl == "rrbt" else None,
                "success_median": med("success") if pl == "rrbt" and mo == "ct" else None,
                "max_p": max((r["max_p"] for r in ok if "max_p" in r), default=None),
            }
            if pl != "rrbt" and (s, cell) in beside:     # Monte Carlo from bench_scenes
                b = beside[(s, cell)]
                row.update(success_median=b["success_median"], max_p=b["max_p"])
            rows.append(row)
    return rows


def markdown(rows, args):
    f = lambda v, d=3: "—" if v is None else f"{v:.{d}f}"  # noqa: E731
    lines = [f"{args.runs} seeds per scene ({args.sst_runs} for CT-SST); CT-RRBT and CT-SST "
             f"anytime for {args.time:g} s (cost at the end), DT-RRBT and CT-RRT to their first "
             f"solution; RRBT's CT plans re-checked on a 4x finer grid and by Monte Carlo "
             f"({args.rollouts} rollouts, P_safe = 0.05; the trees' Monte Carlo from "
             f"bench_scenes).", "",
             "| scene | planner | solved | first solution (median / max s) | cost (median) | "
             "belief nodes (median) | 4x grid | MC success (median) | max p̂ |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        grid = "—" if r["fine_ok"] is None or r["cell"] != "CT-RRBT" else \
            ("ok" if r["fine_ok"] else "FAILED")
        lines.append(
            f"| {r['scene']} | {r['cell']} | {r['solved']}/{r['runs']} | "
            f"{f(r['first_median'])} / {f(r['first_max'])} | {f(r['cost_median'], 1)} | "
            f"{f(r['belief_nodes_median'], 0)} | {grid} | {f(r['success_median'])} | "
            f"{f(r['max_p'], 4)} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--time", type=float, default=60.0)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sst-runs", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    records = runs(args.runs, args.time, args.rollouts, args.workers,
                   out / "bench_rrbt_runs.jsonl", args.sst_runs)
    rows = summarise(records, args.time, trees(out / "bench_scenes.json"))
    md = markdown(rows, args)
    print(md)
    (out / "bench_rrbt.json").write_text(json.dumps(
        {"machine": machine(), "args": vars(args), "rows": rows, "records": records},
        indent=1))
    (out / "bench_rrbt.md").write_text(md + "\n")
    print(f"wrote {out / 'bench_rrbt.json'} and .md")


if __name__ == "__main__":
    main()
