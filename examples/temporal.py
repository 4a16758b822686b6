"""Temporal-logic tasks: plan the four STL tasks of env1, check them by Monte Carlo, draw them.

Each task of :data:`symgbt.benchmarks.TEMPORAL_TASKS` (a sequence with deadlines,
reach-and-stay, a patrol, avoid-until) is planned by CT-RRT with the single integrator; 1000
rollouts of the true closed loop (``SYMGBT_QUICK=1`` or ``--quick``: 100) measure, at every
instant, the share that breaks the world's constraints or an atom the plan needs then (what
the plan bounds by ``P_safe``), and the whole formula's satisfaction over the run (what it
does not bound). Writes ``temporal.png``: each plan among its regions, and its atoms against
time (light: the chance constraint holds, dark: the plan needs it; dashed: the witnesses).
Last, the deterministic baseline (:func:`symgbt.baselines.stl_milp`) on reach-and-stay, at
margin 0 and 1, under the same closed loop.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% plan every task, check it, draw it
names = list(sg.benchmarks.TEMPORAL_TASKS)
fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 7.2),
                         gridspec_kw={"height_ratios": [3, 1.3]})
for k, name in enumerate(names):
    problem = sg.benchmarks.temporal(name)
    result = sg.plan(problem, "rrt", "ct", seed=0, max_iterations=20000)
    print(f"{name}: {problem.task.text}: {result.status.value}, cost {result.cost:.1f}, "
          f"{result.stats['time_to_first_solution']:.2f} s")
    report = sg.montecarlo.evaluate(problem, result.plan, n_rollouts=100 if quick else 1000,
                                    seed=0)
    print(f"  max over instants of P(break a constraint the plan needs then) = "
          f"{report.instant_violation_probability.max():.3f} (P_safe = {problem.p_safe}); "
          f"the whole formula held in {report.task_satisfaction_probability:.1%} of the runs; "
          f"{len(report.witnesses)} witnesses, the first "
          f"{[(w, round(t, 2)) for w, _, t in report.witnesses[:3]]}")
    sg.plotting.plot_workspace(problem, ax=axes[0, k])
    sg.plotting.plot_plan(result.plan, ax=axes[0, k], every=10)
    axes[0, k].set_title(name.replace("_", " "))
    sg.plotting.plot_task(problem, result.plan, ax=axes[1, k])
    axes[1, k].set_title(problem.task.text, fontsize=8)
fig.tight_layout()
fig.savefig(out / "temporal.png", dpi=110)
print(f"wrote {out / 'temporal.png'}")

# %% the deterministic baseline: the same formula at the mean only (a mixed-integer program)
problem = sg.benchmarks.temporal("reach_and_stay")
for margin in (0.0, 1.0):
    base = sg.baselines.stl_milp(problem, margin=margin, time_limit=10)
    report = sg.montecarlo.evaluate(problem, base.plan, n_rollouts=100 if quick else 1000,
                                    seed=0)
    print(f"baseline, margin {margin:g}: {base.message}, {base.stats['binaries']} binaries; "
          f"the whole formula held in {report.task_satisfaction_probability:.1%} of the runs, "
          f"max over instants of P(break a world constraint) = "
          f"{report.max_violation_probability:.3f}")
