"""Refining plans by convex programming, and tuning the risk with the optimal allocation.

A CT-RRT plan on env6 (the narrow passage) with the double integrator is refined twice: with
the problem's uniform risks and with risks chosen by the program (``allocation="optimal"``,
checked with ``risk="tight"``). Then the risk budget is tuned: the refined cost for several
``P_safe``, each plan checked by the model and measured by 1000 Monte-Carlo rollouts.
Writes ``refine.png`` (plans, cost per iterate, risk per constraint) and ``risk_budget.png``.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer budgets and rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% one plan, refined with fixed and with optimal risks
problem = sg.benchmarks.problem("env6", system="double_integrator")
result = sg.plan(problem, "rrt", "ct", seed=4)
fixed = sg.refine(problem, result)
optimal = sg.refine(problem, result, allocation="optimal")
print(f"CT-RRT: {result.cost:.1f}; refined, fixed risks: {fixed.cost:.1f} "
      f"({fixed.iterations} programs, {fixed.elapsed:.2f} s); optimal risks: "
      f"{optimal.cost:.1f} ({optimal.elapsed:.2f} s)")
optimal.plot()
plt.gcf().tight_layout()
plt.gcf().savefig(out / "refine.png", dpi=110)
print(f"wrote {out / 'refine.png'}")

# %% risk tuning: the refined cost against the risk budget
budgets = [0.05, 0.1, 0.2] if quick else [0.02, 0.05, 0.1, 0.2, 0.3]
rollouts = 200 if quick else 1000
rows = []
for p_safe in budgets:
    p = problem.replace(p_safe=p_safe)
    r = sg.plan(p, "rrt", "ct", seed=4)
    if not r.solved:
        print(f"P_safe = {p_safe:g}: not solved ({r.status.value})")
        continue
    ref = sg.refine(p, r, allocation="optimal")
    rep = sg.montecarlo.evaluate(ref.problem, ref.plan, n_rollouts=rollouts, seed=1)
    rows.append((p_safe, r.cost, ref.cost, rep.max_violation_probability))
    print(f"P_safe = {p_safe:4.2f}: CT-RRT {r.cost:6.1f} -> refined {ref.cost:6.1f}; "
          f"Monte Carlo max p̂ = {rep.max_violation_probability:.3f}")
rows = np.array(rows)
fig, ax = plt.subplots(1, 2, figsize=(10, 4))
ax[0].plot(rows[:, 0], rows[:, 1], "o-", color="0.5", label="CT-RRT")
ax[0].plot(rows[:, 0], rows[:, 2], "o-", color="C0", label="refined, optimal risks")
ax[0].set(xlabel="P_safe", ylabel="path length", title="cost against the risk budget")
ax[0].legend()
ax[1].plot(rows[:, 0], rows[:, 3], "o-", color="C0", label="Monte Carlo max p̂(t)")
ax[1].plot(rows[:, 0], rows[:, 0], "--", color="C3", label="P_safe")
ax[1].set(xlabel="P_safe", ylabel="probability", title="risk kept")
ax[1].legend()
fig.tight_layout()
fig.savefig(out / "risk_budget.png", dpi=110)
print(f"wrote {out / 'risk_budget.png'}")
