"""Plan through env6's narrow passage with CT-GBT and the DT baseline, and draw both.

Runs as a script (``python examples/plan_narrow_passage.py --out out``) or cell by cell as a
notebook. It builds the suite problem env6 for the single integrator, plans with CT-RRT (every
interval checked on the dense grid with the barrier condition) and DT-RRT (measurement times
only), then improves the CT plan with anytime CT-SST. The figure shows the nominal paths with
2-σ ellipses of the total covariance at the measurement times, and SST's best cost over
time. Set ``SYMGBT_QUICK=1`` (or pass ``--quick``) for short budgets.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse, Rectangle  # noqa: E402

import symgbt as sg  # noqa: E402

out, quick, seed = sg.experiments.script_options(__doc__)

# %% The problem: env6 of the suite (a passage 3 units wide), single integrator
problem = sg.benchmarks.problem("env6", system="single_integrator")
print(problem)

# %% CT-RRT and DT-RRT: first solutions
ct = sg.plan(problem, "rrt", "ct", seed=seed, time_limit=30)
dt = sg.plan(problem, "rrt", "dt", seed=seed, time_limit=30)
for r in (ct, dt):
    print(f"{r.mode.upper()}-RRT: {r.status.value}, cost {r.cost:.1f}, "
          f"{r.stats['iterations']} iterations, {r.stats['nodes']} nodes, "
          f"first solution after {r.stats['time_to_first_solution']:.3f} s")

# %% CT-SST: anytime improvement
sst = sg.plan(problem, "sst", "ct", seed=seed, time_limit=1.0 if quick else 5.0)
print(f"CT-SST: cost {sst.cost:.1f} after {sst.stats['iterations']} iterations "
      f"({sst.stats['pruned']} nodes pruned, {sst.stats['nodes']} left)")
sst.save(out / "plan_sst.json")

# %% Figure
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.5), width_ratios=[1.3, 1])
for o in problem.obstacles:
    ax.add_patch(Rectangle(o.lo, *(o.hi - o.lo), color="0.35"))
g = problem.goal
ax.add_patch(Rectangle(g.lo, *(g.hi - g.lo), color="C2", alpha=0.3, label="goal"))
styles = ((ct, "C0", "CT-RRT", 3.5), (dt, "C3", "DT-RRT", 1.2), (sst, "C1", "CT-SST", 1.5))
for r, colour, label, lw in styles:
    if r.plan is None:
        continue
    b = r.plan.belief
    ax.plot(b.means[:, 0], b.means[:, 1], "-", color=colour, lw=lw, alpha=0.8,
            label=f"{label} (cost {r.cost:.0f})")
    step = problem.substeps if r.mode == "ct" else 1
    for i in range(0, len(b), step):
        w, V = np.linalg.eigh(b.total_cov[i][:2, :2])
        ang = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
        ax.add_patch(Ellipse(b.means[i, :2], *(4 * np.sqrt(w[::-1])), angle=ang, fill=False,
                             color=colour, lw=0.6))
ax.plot(*problem.start.mean, "k*", ms=10, label="start")
ax.set(xlim=(0, 50), ylim=(0, 50), aspect="equal", xlabel="x", ylabel="y",
       title="env6: nominal plans with 2-σ ellipses of Γ at measurements")
ax.legend(loc="lower right", fontsize=8)
hist = np.array(sst.stats["cost_history"])
if len(hist):
    ax2.step(hist[:, 0], hist[:, 2], where="post", color="C1")
    ax2.plot(hist[:, 0], hist[:, 2], "o", color="C1", ms=3)
ax2.axhline(ct.cost, color="C0", ls="--", lw=1, label="CT-RRT first solution")
ax2.set(xlabel="time (s)", ylabel="best cost (path length)", title="CT-SST best cost over time")
ax2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "plan.png", dpi=120)
print(f"wrote {out / 'plan.png'}")
