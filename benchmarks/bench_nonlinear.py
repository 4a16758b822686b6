"""Nonlinear robots: the linearised belief's kernel, its accuracy, the planners on the suite
and the Monte Carlo of the true nonlinear SDE, with the LTI numbers beside.

1. **Kernel** (one process, side by side): one interval of the unicycle on env4 (7 boxes,
   ``m = 10``) by the compiled :class:`~symgbt.kernels.LinearisedKernel`, beside the LTI
   kernel of the single integrator on env4; the per-interval Riccati gain of the hot path
   (compiled Newton–Kleinman from a nearby gain, and the Hamiltonian fallback) beside
   python-control's ``lqr``; the whole ``model.check`` of each (the unicycle's with its
   gain from the warm start).
2. **Accuracy**: one interval's mean, ``Σ`` and ``Λ`` by the kernel's RK4 with 1–6 internal
   steps per sub-step against DOP853 at rtol 1e-12, at the suite's fastest control
   ``(v, ω) = (5, 1.5)``.
3. **Suite**: CT-RRT and CT-SST to their first solution within ``--time`` s on env1–env6
   with the unicycle (``--runs`` seeds), the kinematic car and the fixed-wing (3-D
   buildings) on env1 and env4 (``--robot-runs`` seeds), and CT-RRT with the single
   integrator beside; ``--workers`` processes, each run appended to
   ``bench_nonlinear_runs.jsonl`` (kept by a new start; delete it to start over).
4. **Monte Carlo**: ``--plans`` CT-RRT plans of the unicycle on env1, env4, env6,
   ``--rollouts`` rollouts each: max ``p̂`` with its Clopper–Pearson bound, whether every
   interval keeps its chance constraint on a grid four times finer (dense check, tight
   risk), and the relative error of the empirical position covariance against the
   predicted one at the plan's end.

Prints the tables and writes ``benchmarks/results/bench_nonlinear.json`` and ``.md``
(with ``--skip-suite`` the suite's table is the previous run's).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_nonlinear.py [--runs 20] [--time 60]
"""

from __future__ import annotations

import argparse
import json
import timeit
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import control
import numpy as np
from scipy.integrate import solve_ivp

import symgbt as sg
from symgbt._linalg import care_gain
from symgbt.experiments import machine
from symgbt.kernels import LinearisedKernel

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
ENVS = sg.benchmarks.names()


def _median_us(fn, number=2000, repeat=7):
    return float(np.median(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6)


def kernel_speed():
    nl = sg.benchmarks.problem("env4", system="unicycle")
    li = sg.benchmarks.problem("env4", system="single_integrator")
    mn, ml = sg.models.model(nl, "ct"), sg.models.model(li, "ct")
    mn.prepare()
    ml.prepare()
    x = np.array([5.0, 5.0, np.pi / 4])
    S, L = np.diag([0.05, 0.05, 0.005]), np.diag([0.05, 0.05, 0.004])
    u = np.array([2.0, 0.3])
    K = mn.interval_gain(x, u)
    K0 = nl.system.gain_at(x + [0.0, 0.0, 0.05], u)      # the previous interval's, say
    A, B = nl.system.linearize(x, u)
    k, kl = mn.kernel, ml.kernel
    bl = li.start
    ul = np.array([2.0, 1.0])
    steer = mn.steering(5)
    cands = np.tile([[2.0, 0.0]], (5, 1))
    return {
        "unicycle kernel (us)": _median_us(lambda: k(x, S, L, u, K)),
        "single-integrator kernel (us)": _median_us(
            lambda: kl(bl.mean, bl.Sigma, bl.Lambda, ul)),
        "unicycle gain, compiled Newton-Kleinman from a near gain (us)": _median_us(
            lambda: mn._newton(x, u, K0)),
        "unicycle gain, Hamiltonian fallback (us)": _median_us(
            lambda: care_gain(A, B, nl.system.Qx, nl.system.Ru), number=500),
        "unicycle gain, python-control lqr (us)": _median_us(
            lambda: control.lqr(A, B, nl.system.Qx, nl.system.Ru), number=100),
        "unicycle model.check (us)": _median_us(lambda: mn.check(x, S, L, u), number=500),
        "single-integrator model.check (us)": _median_us(
            lambda: ml.check(bl.mean, bl.Sigma, bl.Lambda, ul)),
        "unicycle steering, 4 candidates, 3 intervals (us)": _median_us(
            lambda: steer(x, np.array([20.0, 30.0]), 3, cands, 4, True), number=500),
        "constraints (unicycle env4)": nl.n_constraints,
        "substeps": nl.substeps,
        "internal RK4 steps": k.internal_steps,
        "backend": k.backend,
    }


def accuracy():
    p = sg.benchmarks.problem("env1", system="unicycle")
    s = p.system
    x = np.array([5.0, 5.0, np.pi / 4])
    S, L = np.diag([0.1, 0.1, 0.01]), np.diag([0.05, 0.05, 0.005])
    u = np.array([5.0, 1.5])
    K = s.gain_at(x, u)
    D = s.process_noise

    def rhs(t, y):
        th = y[2]
        Sm, Lm = y[3:12].reshape(3, 3), y[12:].reshape(3, 3)
        A = np.array([[0, 0, -u[0] * np.sin(th)], [0, 0, u[0] * np.cos(th)], [0, 0, 0]])
        B = np.array([[np.cos(th), 0], [np.sin(th), 0], [0, 1]])
        F = A - B @ K
        return np.concatenate([[u[0] * np.cos(th), u[0] * np.sin(th), u[1]],
                               (A @ Sm + Sm @ A.T + D).ravel(), (F @ Lm + Lm @ F.T).ravel()])

    ref = solve_ivp(rhs, (0, s.dt), np.concatenate([x, S.ravel(), L.ravel()]), rtol=1e-12,
                    atol=1e-14, method="DOP853").y[:, -1]
    rows = []
    for steps in (1, 2, 3, 4, 6):
        k = LinearisedKernel(s, p.constraints, p.quantiles, internal_steps=steps)
        k.set_measurement(None)
        o = k(x, S, L, u, K)
        rows.append({"internal steps": steps,
                     "mean error": float(np.abs(o.mean - ref[:3]).max()),
                     "Sigma error": float(np.abs(o.Sigma.ravel() - ref[3:12]).max()),
                     "Lambda error": float(np.abs(o.Lambda.ravel() - ref[12:]).max()),
                     "kernel (us)": _median_us(lambda k=k: k(x, S, L, u, K), number=1000)})
    return rows


def one_run(env, robot, planner, seed, limit):
    p = sg.benchmarks.problem(env, system=robot)
    r = sg.plan(p, planner, "ct", seed=seed, time_limit=limit,
                stop=sg.planners.FirstSolution())
    st = r.stats
    return {"env": env, "robot": robot, "planner": planner, "seed": seed, "solved": r.solved,
            "first": st.get("time_to_first_solution"), "cost": r.cost if r.solved else None,
            "iterations": st["iterations"], "nodes": st["nodes"],
            "setup": st.get("setup_time")}


def suite(args, log):
    jobs = [(e, "unicycle", pl, s, args.time) for e in ENVS for pl in ("rrt", "sst")
            for s in range(args.runs)]
    jobs += [(e, r, pl, s, args.time) for r in ("kinematic_car", "fixed_wing")
             for e in ("env1", "env4") for pl in ("rrt", "sst") for s in range(args.robot_runs)]
    jobs += [(e, "single_integrator", "rrt", s, args.time) for e in ENVS
             for s in range(args.runs)]
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            d = json.loads(line)
            done[(d["env"], d["robot"], d["planner"], d["seed"])] = d
    todo = [j for j in jobs if j[:4] not in done]
    with ProcessPoolExecutor(args.workers) as pool, log.open("a") as fh:
        for res in pool.map(one_run, *zip(*todo)) if todo else ():
            done[(res["env"], res["robot"], res["planner"], res["seed"])] = res
            fh.write(json.dumps(res) + "\n")
            fh.flush()
    rows = []
    for robot in ("unicycle", "kinematic_car", "fixed_wing", "single_integrator"):
        for env in ENVS:
            for pl in ("rrt", "sst"):
                runs = [d for k, d in done.items() if k[:3] == (env, robot, pl)]
                if not runs:
                    continue
                t = [d["first"] for d in runs if d["solved"]]
                rows.append({"robot": robot, "env": env, "planner": pl,
                             "solved": f"{len(t)}/{len(runs)}",
                             "first median (s)": float(np.median(t)) if t else None,
                             "first max (s)": float(np.max(t)) if t else None,
                             "cost median": float(np.median([d["cost"] for d in runs
                                                             if d["solved"]])) if t else None})
    return rows


def fine_grid_ok(problem, plan, factor=4):
    """Whether every interval of a CT plan keeps its chance constraint on a grid ``factor``
    times finer (dense check, tight risk), each interval under its own design."""
    fine = problem.replace(substeps=factor * problem.substeps, check="dense", risk="tight")
    model = sg.models.model(fine, plan.mode)
    _, index = sg.models.plan_model(problem, plan)
    x, S, L = plan.belief.means[0], plan.belief.Sigma[0], plan.belief.Lambda[0]
    for u, g in zip(plan.controls, index):
        result = model.check(x, S, L, u, int(g))
        if not result.valid:
            return False
        x, S, L = result.end
    return True


def monte_carlo(args):
    rows = []
    for env in ("env1", "env4", "env6"):
        p = sg.benchmarks.problem(env, system="unicycle")
        for seed in range(args.plans):
            r = sg.plan(p, "rrt", "ct", seed=seed, time_limit=args.time)
            if not r.solved:
                rows.append({"env": env, "seed": seed, "solved": False})
                continue
            rep = sg.montecarlo.evaluate(p, r.plan, n_rollouts=args.rollouts, seed=seed)
            err = rep.covariance_error()
            rows.append({"env": env, "seed": seed, "solved": True,
                         "max p": rep.max_violation_probability,
                         "upper": rep.max_violation_upper,
                         "held": rep.chance_constraint_satisfied,
                         "fine grid": fine_grid_ok(p, r.plan),
                         "success": rep.success_probability,
                         "cov error at end": float(err[-1]),
                         "cov error max": float(err.max())})
    return rows


def _fmt(v):
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def table(rows):
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--robot-runs", type=int, default=10)
    ap.add_argument("--time", type=float, default=60.0)
    ap.add_argument("--plans", type=int, default=10)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-suite", action="store_true")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    speed = kernel_speed()
    print("## Kernel (one process)\n")
    print(table([{"measure": k, "value": v} for k, v in speed.items()]), "\n", flush=True)
    acc = accuracy()
    print("## Accuracy of one interval against DOP853 (v = 5, ω = 1.5)\n")
    print(table(acc), "\n", flush=True)
    mc = monte_carlo(args)
    print("## Monte Carlo (unicycle, CT-RRT plans)\n")
    print(table(mc), "\n", flush=True)
    if args.skip_suite:      # the suite's table of the run before
        before = RESULTS / "bench_nonlinear.json"
        rows = json.loads(before.read_text()).get("suite", []) if before.exists() else []
    else:
        rows = suite(args, RESULTS / "bench_nonlinear_runs.jsonl")
    if rows:
        print("## Suite (first solution)\n")
        print(table(rows), "\n")
    out = {"machine": machine(), "settings": vars(args), "kernel": speed, "accuracy": acc,
           "monte_carlo": mc, "suite": rows}
    (RESULTS / "bench_nonlinear.json").write_text(json.dumps(out, indent=1))
    md = ["# Nonlinear robots (benchmarks/bench_nonlinear.py)", "", "## Kernel", "",
          table([{"measure": k, "value": v} for k, v in speed.items()]), "",
          "## Accuracy of one interval against DOP853 (v = 5, ω = 1.5)", "", table(acc), "",
          "## Monte Carlo (unicycle, CT-RRT plans)", "", table(mc), ""]
    if rows:
        title = "## Suite (first solution" + (", the previous run's: not rerun" if
                                              args.skip_suite else "") + ")"
        md += [title, "", table(rows), ""]
    (RESULTS / "bench_nonlinear.md").write_text("\n".join(md))


if __name__ == "__main__":
    main()
