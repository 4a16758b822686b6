"""A scene that needs the belief: the direct route crosses a dark region, a detour is lit.

The sensor of ``sg.benchmarks.detour()`` works only in parts of the map; the direct gap of
the wall lies in the dark, where the spread grows until the 4-wide gap cannot be afforded
at ``P_safe = 0.1``. A CT-RRT plan takes the lit gap instead; the same problem measured
everywhere is solved through the direct gap. Writes ``detour.png``: both plans with their
2σ ellipses (growing in the dark), Monte-Carlo rollouts of the sensing plan, and ``p̂(t)``.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% the same scene measured everywhere, and with its sensing regions
lit = sg.benchmarks.detour(sensing=False)
problem = sg.benchmarks.detour()
everywhere = sg.plan(lit, "rrt", "ct", seed=0)
result = sg.plan(problem, "rrt", "ct", seed=0)
plan = result.plan
print(f"measured everywhere: length {everywhere.cost:.1f}; with sensing regions: "
      f"{result.cost:.1f}, {int((~plan.measured).sum())} of {plan.n_intervals} measurement "
      f"times in the dark")

# %% Monte Carlo of the sensing plan (the filter measures by the plan's schedule)
rollouts = 300 if quick else 2000
report = sg.montecarlo.evaluate(problem, plan, n_rollouts=rollouts, seed=1, n_samples=30)
print(f"Monte Carlo ({rollouts} rollouts): max p̂ = {report.max_violation_probability:.4f} "
      f"(upper {report.max_violation_upper:.4f}, P_safe = {problem.p_safe}), success "
      f"{report.success_probability:.3f}")
# the robot's filter by its true position instead of the plan's nominal schedule
true = sg.montecarlo.evaluate(problem, plan, n_rollouts=rollouts, seed=1, schedule="true")
print(f"  measuring by the true position: max p̂ = {true.max_violation_probability:.4f}, "
      f"success {true.success_probability:.3f}")

fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
sg.plotting.plot_workspace(lit, ax=ax[0])
sg.plotting.plot_plan(everywhere.plan, ax=ax[0], every=3, label="CT-RRT")
ax[0].set_title("measured everywhere: the direct gap")
sg.plotting.plot_workspace(problem, ax=ax[1])
sg.plotting.plot_plan(plan, ax=ax[1], every=3, label="CT-RRT")
for path in report.samples:
    ax[1].plot(path[:, 0], path[:, 1], color="C1", lw=0.3, alpha=0.5, zorder=2)
ax[1].set_title("dark middle: the lit gap (2σ, rollouts)")
ax[1].legend(loc="lower right", fontsize=7)
report.plot(ax=ax[2])
ax[2].set_title("Monte Carlo p̂(t)")
fig.tight_layout()
fig.savefig(out / "detour.png", dpi=110)
print(f"wrote {out / 'detour.png'}")
