"""Gain tuning: sweep the LQR control weight and see what it does to a plan.

A stiffer feedback (small ``Ru``) pulls the estimate onto the nominal harder, so the estimate
covariance Λ stays small and the state tracks the plan closely, but the feedback itself uses
more of the control budget; a soft one (large ``Ru``) does the opposite. For each weight:
the steady-state ``tr Λ``, the control spread ``σ_u``, and, over a few plans on env6, the
cost, Monte-Carlo success and the control-constraint violation probability.
``SYMGBT_QUICK=1`` (or ``--quick``) uses fewer plans and rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)
weights = [0.1, 1.0, 10.0]
n_plans, n_roll = (2, 200) if quick else (8, 1000)

# %% Sweep
base = sg.benchmarks.problem("env6")
rows = []
for ru in weights:
    K = sg.lqr_gain(base.system, Ru=ru * np.eye(2))
    problem = base.replace(gain=K)
    ss = sg.models.model(problem, "ct").steady_state()      # the CT model with this gain
    lam = float(np.trace(ss["Lambda"][0]))
    sigma_u = float(np.sqrt(np.max((K @ ss["Lambda"] @ K.T)[:, 0, 0])))
    cost, succ, ctrl = [], [], []
    for seed in range(n_plans):
        r = sg.plan(problem, "rrt", "ct", seed=seed, time_limit=30)
        if not r.solved:
            continue
        rep = sg.montecarlo.evaluate(problem, r.plan, n_rollouts=n_roll, seed=seed)
        cost.append(r.cost)
        succ.append(rep.success_probability)
        ctrl.append(rep.violation_by_kind["control"].max())
    rows.append((ru, lam, sigma_u, np.mean(cost), np.mean(succ), np.mean(ctrl)))
    print(f"Ru = {ru:5g}: K[0,0] = {K[0, 0]:.3f}, tr Λ⁺ = {lam:.4f}, σ_u = {sigma_u:.3f}, "
          f"cost {np.mean(cost):.1f}, success {np.mean(succ):.3f}, "
          f"max control p̂ {np.mean(ctrl):.4f}")

# %% Figure
rows = np.array(rows)
fig, axes = plt.subplots(1, 4, figsize=(15, 3.5))
for ax, j, label in zip(axes, (1, 2, 4, 5), ("steady tr Λ⁺", "control spread σ_u",
                                             "MC success", "max control p̂")):
    ax.semilogx(rows[:, 0], rows[:, j], "o-")
    ax.set(xlabel="LQR control weight Ru", title=label)
fig.tight_layout()
fig.savefig(out / "gain_tuning.png", dpi=100)
print(f"wrote {out / 'gain_tuning.png'}")
