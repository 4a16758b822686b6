"""Quickstart: plan on a benchmark problem, plot the plan, validate it by Monte Carlo.

Runs as a script (``python examples/quickstart.py --out out``) or cell by cell as a notebook.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import plotting  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% A problem of the suite: env4 (clutter), the 2-D single integrator
problem = sg.benchmarks.problem("env4", system="single_integrator")
print(problem)

# %% Plan: continuous-time GBT-RRT, stop at the first solution
result = sg.plan(problem, planner="rrt", mode="ct", seed=0, time_limit=30)
print(result, result.message)
result.save(out / "quickstart_plan.json")      # sg.PlanResult.load(...) gives it back

# %% Validate: simulate the true closed loop
report = sg.montecarlo.evaluate(problem, result.plan, n_rollouts=300 if quick else 2000, seed=0)
print(report)

# %% Plot the plan and the Monte Carlo
fig, axes = plt.subplots(1, 3, figsize=(17, 5.5), width_ratios=[1, 1, 1.3])
plotting.plot_workspace(problem, ax=axes[0])
plotting.plot_plan(result.plan, ax=axes[0], at="measurements", label="CT-RRT")
axes[0].legend(loc="lower right", fontsize=8)
axes[0].set_title(f"plan: cost {result.cost:.1f}")
plotting.plot_montecarlo(report, problem, ax=axes[1:])
fig.tight_layout()
fig.savefig(out / "quickstart.png", dpi=100)
print(f"wrote {out / 'quickstart.png'}")
