"""The figures of symgbt on the benchmark suite, one PNG each.

Runs as a script (``python examples/figures.py --out out``) or cell by cell as a notebook:

* ``environments.png``: the six environments (the paper's Figure 2);
* ``plan_ellipses.png``: a CT plan on env4 (double integrator) with 2-σ ellipses on the dense
  grid beside the same plan with ellipses at the measurement times only;
* ``barriers.png``: ``h(t)`` and ``ḣ + λh`` per constraint along that plan, and the risk it
  needs at every grid point against ``P_safe``;
* ``montecarlo.png``: rollouts of a DT plan on env5 and its ``p̂(t)``, which crosses ``P_safe``
  between measurements;
* ``scenes.png``: a CT-RRT plan on each GaussianBeliefTrees scene, with the sensing regions.

Set ``SYMGBT_QUICK=1`` (or pass ``--quick``) for fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import plotting  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% Figure 2: the environments
fig, axes = plt.subplots(2, 3, figsize=(12, 8))
plotting.plot_environments(axes=axes)
fig.tight_layout()
fig.savefig(out / "environments.png", dpi=100)

# %% A CT plan with ellipses on the dense grid and at measurements only
problem = sg.benchmarks.problem("env4", system="double_integrator")
result = sg.plan(problem, "rrt", "ct", seed=2, time_limit=60)
fig, (a, b) = plt.subplots(1, 2, figsize=(12, 6))
for ax, at in ((a, "grid"), (b, "measurements")):
    plotting.plot_workspace(problem, ax=ax)
    plotting.plot_plan(result.plan, ax=ax, at=at, label="CT-RRT")
    ax.set_title(f"2-σ ellipses of Γ: {'dense grid' if at == 'grid' else 'measurement times'}")
fig.tight_layout()
fig.savefig(out / "plan_ellipses.png", dpi=100)

# %% Barriers along the plan
fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
plotting.plot_barriers(problem, result.plan, ax=axes)
fig.tight_layout()
fig.savefig(out / "barriers.png", dpi=100)

# %% Monte Carlo of a DT plan on the zig-zag
zig = sg.benchmarks.problem("env5")
dt = sg.plan(zig, "rrt", "dt", seed=0, time_limit=30)
report = sg.montecarlo.evaluate(zig, dt.plan, n_rollouts=300 if quick else 2000, seed=0)
print(report)
fig, axes = plt.subplots(1, 2, figsize=(12, 5), width_ratios=[1, 1.3])
plotting.plot_montecarlo(report, zig, ax=axes)
fig.tight_layout()
fig.savefig(out / "montecarlo.png", dpi=100)
print(f"wrote the figures to {out}")

# %% the GaussianBeliefTrees scenes: a CT-RRT plan on each, the sensing regions drawn
fig, axes = plt.subplots(1, 4, figsize=(18, 4.8))
for ax, name in zip(axes, sg.benchmarks.scene_names()):
    p = sg.benchmarks.problem(name)
    r = sg.plan(p, sg.RRT(**sg.benchmarks.planner_settings(name)), "ct", seed=0)
    plotting.plot_workspace(p, ax=ax)
    plotting.plot_plan(r.plan, ax=ax, every=4, label=f"CT-RRT ({r.cost:.0f})")
    ax.set_title(f"{name}: {r.stats['time_to_first_solution']:.2f} s")
    ax.legend(loc="lower right", fontsize=6)
fig.tight_layout()
fig.savefig(out / "scenes.png", dpi=100)
print(f"wrote {out / 'scenes.png'}")
