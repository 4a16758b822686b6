"""CT against DT (the paper's Figure 1): a DT plan safe at the measurement times and unsafe
between them, and the CT plan beside it, with the empirical violation probability p̂(t).

The DT planner checks the chance constraints only at measurement times, so on env5's
zig-zag it may cross a wall between two of them; the CT planner checks every grid point and
the barrier condition. Monte Carlo of the true closed loop shows the difference.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import plotting  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)
n = 300 if quick else 3000

# %% Plan env5 with both variants; keep the first DT plan that the Monte Carlo rejects
problem = sg.benchmarks.problem("env5")
for seed in range(10):
    dt = sg.plan(problem, "rrt", "dt", seed=seed, time_limit=30)
    rep_dt = sg.montecarlo.evaluate(problem, dt.plan, n_rollouts=n, seed=seed)
    if not rep_dt.chance_constraint_satisfied:
        break
ct = sg.plan(problem, "rrt", "ct", seed=seed, time_limit=30)
rep_ct = sg.montecarlo.evaluate(problem, ct.plan, n_rollouts=n, seed=seed)
print(f"seed {seed}\n DT: {rep_dt}\n CT: {rep_ct}")


def at_measurements(rep):
    k = rep.times / problem.system.dt
    return np.isclose(k, np.round(k))


# At the measurement times the DT plan looks safe:
meas = at_measurements(rep_dt)
print(f"DT max p̂ at measurement times {rep_dt.violation_probability[meas].max():.3f}, "
      f"between them {rep_dt.violation_probability[~meas].max():.3f}")

# %% Figure
fig, axes = plt.subplots(2, 2, figsize=(13, 10), width_ratios=[1, 1.3])
for row, (res, rep, name) in enumerate(((dt, rep_dt, "DT"), (ct, rep_ct, "CT"))):
    plotting.plot_montecarlo(rep, problem, ax=axes[row])
    plotting.plot_plan(res.plan, ax=axes[row, 0], at="measurements", color="k")
    axes[row, 0].set_title(f"{name}-RRT plan and {rep.n_rollouts} rollouts")
    meas = at_measurements(rep)
    axes[row, 1].plot(rep.times[meas], rep.violation_probability[meas], "k.", ms=4,
                      label="at measurement times")
    axes[row, 1].legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "ct_vs_dt.png", dpi=100)
print(f"wrote {out / 'ct_vs_dt.png'}")
