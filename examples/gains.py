"""A gain chosen per edge: gentle where the control spread binds, firm where the state does.

``sg.benchmarks.two_gains()`` starts with ``Σ₀ = 2 I``, so the first Kalman update leaves a
large ``Λ``: a firm gain would spread the control past its bounds, a gentle one leaves the
state spread too wide for the 2-wide gap. With ``CheckSettings(gains=[4.0, 0.04])`` (LQR weights)
the planner draws one gain per edge; the plan starts gently and switches. Writes
``gains.png``: the plan coloured by gain, the spreads against time, and Monte Carlo.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% each gain alone, then the choice of both
for gains in ((4.0,), (0.04,)):
    r = sg.plan(sg.benchmarks.two_gains(gains), sg.RRT(max_steps=10), "ct", seed=0,
                max_iterations=3000)
    print(f"gain ρ = {gains[0]:g} alone: {r.status.value} after {r.stats['iterations']} "
          f"iterations")
problem = sg.benchmarks.two_gains()
result = sg.plan(problem, sg.RRT(max_steps=10), "ct", seed=0)
plan = result.plan
G, index = plan.gain_choices()
print(f"both: {result.status.value} in {result.stats['time_to_first_solution']:.2f} s, "
      f"{plan.n_intervals} intervals, gain of each: "
      + "".join("F" if G[i][0, 0] > 1 else "g" for i in index))

rollouts = 300 if quick else 2000
report = sg.montecarlo.evaluate(problem, plan, n_rollouts=rollouts, seed=1, n_samples=30)
print(f"Monte Carlo ({rollouts} rollouts): max p̂ = {report.max_violation_probability:.4f} "
      f"(P_safe = {problem.p_safe}), success {report.success_probability:.3f}")

# %% the figure
fig, ax = plt.subplots(1, 3, figsize=(15, 4))
sg.plotting.plot_workspace(problem, ax=ax[0])
x = sg.models.model_class("ct").dense_means(plan)
m = plan.substeps
for k, g in enumerate(index):
    firm = G[g][0, 0] > 1
    ax[0].plot(x[k * m:(k + 1) * m + 1, 0], x[k * m:(k + 1) * m + 1, 1],
               color="C3" if firm else "C0", lw=2, zorder=4,
               label=None if k != np.flatnonzero(index == g)[0] else
               f"K = {G[g][0, 0]:.2g} I")
for path in report.samples:
    ax[0].plot(path[:, 0], path[:, 1], color="0.5", lw=0.3, alpha=0.5, zorder=2)
ax[0].legend(loc="upper left", fontsize=7)
ax[0].set_title("the plan, coloured by its gain")
b = plan.belief
t = b.times
ax[1].plot(t, np.sqrt(b.Lambda[:, 0, 0]), label="sqrt Λ_xx (estimate around nominal)")
ax[1].plot(t, np.sqrt(b.total_cov[:, 0, 0]), label="sqrt Γ_xx (state)")
K_t = np.array([plan.gains[min(int(ti / plan.system.dt), plan.n_intervals - 1)][0, 0]
                for ti in t])
ax[1].plot(t, K_t * np.sqrt(b.Lambda[:, 0, 0]), label="K sqrt Λ_xx (control)")
ax[1].set(xlabel="time (s)", ylabel="standard deviation", title="spreads along the plan")
ax[1].legend(fontsize=7)
report.plot(ax=ax[2])
ax[2].set_title("Monte Carlo p̂(t)")
fig.tight_layout()
fig.savefig(out / "gains.png", dpi=110)
print(f"wrote {out / 'gains.png'}")
