"""A unicycle through the narrow passage (env6), and a fixed-wing among buildings in 3-D.

The unicycle ``(x, y, θ)`` with ``u = (v, ω)`` (:func:`symgbt.unicycle`) plans with CT-RRT
on the belief linearised along its nominal; the Monte Carlo simulates the true nonlinear SDE
with the robot's own EKF and compares the empirical spread with the predicted one along the
plan (the guarantee is for the linearised belief; the rollouts measure how far). The
fixed-wing ``(x, y, z, ψ)`` (:func:`symgbt.fixed_wing`) flies env4's blocks as buildings of
different heights. Writes ``unicycle_env6.png`` and ``fixed_wing_env4.png``.
``SYMGBT_QUICK=1`` uses fewer rollouts and env1 (one obstacle) for both robots.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import plotting  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)
rollouts = 200 if quick else 2000
env2d, env3d = ("env1", "env1") if quick else ("env6", "env4")

# %% The unicycle through the narrow passage
problem = sg.benchmarks.problem(env2d, system="unicycle")
result = sg.plan(problem, planner="rrt", mode="ct", seed=0, time_limit=60)
print(result)
plan = result.plan
print("gains per interval:", plan.gains.shape, "first:", np.round(plan.gains[0], 3).tolist())
report = sg.montecarlo.evaluate(problem, plan, n_rollouts=rollouts, seed=0)
print(report)
err = report.covariance_error()
print(f"position covariance, empirical against predicted: {100 * err[-1]:.1f} % at the end, "
      f"{100 * err.max():.1f} % at most along the plan")

fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(17, 5.6))
plotting.plot_rollouts(report, problem, ax=a1)
plotting.plot_plan(plan, ax=a1, at="measurements", color="k", label="plan (2σ of Γ)")
a1.legend(loc="upper left", fontsize=8)
a1.set_title(f"CT-RRT, unicycle, {env2d}: {len(report.samples)} rollouts of the true SDE")
t = report.grid_times
pos = list(problem.system.position)
for i, name in ((0, "x"), (1, "y")):
    a2.plot(t, report.predicted_cov[:, pos[i], pos[i]], f"C{i}-", label=f"Γ_{name}{name} predicted")
    a2.plot(t, report.cov[:, pos[i], pos[i]], f"C{i}--", label=f"{name} variance, rollouts")
a2.plot(t, report.predicted_cov[:, 2, 2], "C2-", label="Γ_θθ predicted")
a2.plot(t, report.cov[:, 2, 2], "C2--", label="θ variance, rollouts")
a2.set(xlabel="time (s)", ylabel="variance", title="linearised belief against the rollouts")
a2.legend(fontsize=8)
plotting.plot_violations(report, ax=a3)
fig.tight_layout()
fig.savefig(out / "unicycle_env6.png", dpi=110)
plt.close(fig)

# %% The fixed-wing among buildings (env4 in 3-D)
problem3 = sg.benchmarks.problem(env3d, system="fixed_wing")
result3 = sg.plan(problem3, planner="rrt", mode="ct", seed=0, time_limit=60)
print(result3)
report3 = sg.montecarlo.evaluate(problem3, result3.plan, n_rollouts=rollouts // 2, seed=0)
print(report3)
fig = plt.figure(figsize=(13, 6))
ax = fig.add_subplot(1, 2, 1, projection="3d")
plotting.plot_scene_3d(problem3, result3.plan, report3, ax=ax)
ax.view_init(elev=28, azim=-60)
ax.set_title(f"CT-RRT, fixed-wing, {env3d} as buildings")
ax2 = fig.add_subplot(1, 2, 2)
plotting.plot_workspace(problem3, ax=ax2)
plotting.plot_plan(result3.plan, ax=ax2, at="measurements")
ax2.set_title("seen from above")
fig.tight_layout()
fig.savefig(out / "fixed_wing_env4.png", dpi=110)
plt.close(fig)
print("wrote", out / "unicycle_env6.png", out / "fixed_wing_env4.png")
