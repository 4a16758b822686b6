"""Risk tuning: sweep P_safe, compare uniform with tight risk allocation and the barrier
check with dense checking, on env6's narrow passage.

For each setting, over a few seeds: planning success and time, cost, and the Monte-Carlo
success and worst p̂(t). ``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer seeds and rollouts.
"""

# %%
import itertools

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)
p_values = [0.05, 0.2] if quick else [0.02, 0.05, 0.1, 0.2]
n_seeds, n_roll = (1, 200) if quick else (5, 1000)

# %% Sweep
base = sg.benchmarks.problem("env6")
results = {}
for p_safe, risk, check in itertools.product(p_values, ("uniform", "tight"),
                                             ("barrier", "dense")):
    problem = base.replace(p_safe=p_safe, risk=risk, check=check)
    cost, t1, worst = [], [], []
    for seed in range(n_seeds):
        r = sg.plan(problem, "rrt", "ct", seed=seed, time_limit=30)
        if r.solved:
            rep = sg.montecarlo.evaluate(problem, r.plan, n_rollouts=n_roll, seed=seed)
            cost.append(r.cost)
            t1.append(r.stats["time_to_first_solution"])
            worst.append(rep.max_violation_probability)
    results[(p_safe, risk, check)] = (np.mean(cost), np.median(t1), np.max(worst))
    print(f"P_safe {p_safe:4g} {risk:7s} {check:7s}: cost {np.mean(cost):6.1f}, "
          f"t1 {np.median(t1):.3f} s, worst p̂ {np.max(worst):.3f}")

# %% Figure: worst p̂ against P_safe (the diagonal is the promise)
fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
for risk, check in itertools.product(("uniform", "tight"), ("barrier", "dense")):
    vals = np.array([results[(p, risk, check)] for p in p_values])
    a1.plot(p_values, vals[:, 2], "o-", label=f"{risk}, {check}")
    a2.plot(p_values, vals[:, 0], "o-", label=f"{risk}, {check}")
a1.plot(p_values, p_values, "k--", lw=1, label="P_safe")
a1.set(xlabel="P_safe", ylabel="worst empirical p̂(t)", title="what the plans keep")
a2.set(xlabel="P_safe", ylabel="cost (path length)", title="what it costs")
a1.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "risk_tuning.png", dpi=100)
print(f"wrote {out / 'risk_tuning.png'}")
