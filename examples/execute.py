"""Executing a plan: fly a unicycle's plan through env4, reveal an obstacle across its path
mid-run, and fly around it.

The plan (CT-RRT) is flown on the true system by :func:`symgbt.execute`: the robot's EKF and
the plan's feedback online, measured every Δt. A box across the plan's path is revealed a
quarter of the way in; without replanning the robot flies into it, with replanning
(:class:`symgbt.Replanning`) it plans again from its current belief, warm started with the
rest of its plan, and flies around. Then 100 runs each way (``SYMGBT_QUICK=1`` or
``--quick``: 3) count the whole-run successes. Writes ``execute.png`` (both runs over their
plans) and ``execute.gif`` (the replanning run, animated).
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% plan, and a box across the plan's path revealed a quarter of the way in
problem = sg.benchmarks.problem("env4", system="unicycle")
plan = sg.plan(problem, "rrt", "ct", seed=0, time_limit=30).plan
box = sg.benchmarks.blocking_box(plan, fraction=0.55, half_size=2.0)
reveal = [(0.25 * plan.duration, box)]
replan = sg.Replanning(time_limit=3.0)
print(f"plan: {plan.n_intervals} intervals, {plan.duration:g} s; the box {box!r} is revealed "
      f"at t = {reveal[0][0]:g} s")

# %% one run each way
blind = sg.execute(problem, plan, seed=2, reveal=reveal)
run = sg.execute(problem, plan, seed=2, replan=replan, reveal=reveal)
print(f"without replanning: {blind}")
print(f"with replanning:    {run}")
for r in run.replans:
    print(f"  {r}: warm start kept {r.warm_intervals} intervals, new cost {r.cost:.1f}")
fig, axes = plt.subplots(1, 2, figsize=(11, 5.5))
blind.plot(problem, ax=axes[0])
axes[0].set_title(f"without replanning: collided={blind.collided}")
run.plot(problem, ax=axes[1])
axes[1].set_title(f"with replanning: success={run.success}")
fig.tight_layout()
fig.savefig(out / "execute.png", dpi=110)
sg.plotting.animate_run(problem, run, out / "execute.gif", every=120 if quick else 20)

# %% many runs each way
n = 3 if quick else 100
for how in (False, replan):
    rep = sg.montecarlo.runs(problem, plan, n_runs=n, seed=0, replan=how, reveal=reveal)
    print(f"replan={bool(how)}: success {rep.success_probability:.2f} (lower "
          f"{rep.success_lower:.2f}), into the revealed box "
          f"{rep.revealed_collision_probability:.2f}, {rep.replans_per_run:.2f} replans per "
          f"run, median latency {rep.latency(50) * 1e3:.0f} ms")
