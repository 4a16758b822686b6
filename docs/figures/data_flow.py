"""Draw the data flow of symgbt (docs/figures/data_flow.png).

    python docs/figures/data_flow.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

STAGES = [
    ("problem", "sg.Problem", "a declaration: system, start,\nobstacles, goal, U, P_safe;\n"
     "Constraints (order, names, kinds)"),
    ("model", "sg.models.model(p, mode)", "ContinuousLTI | DiscreteLTI: gain,\n"
     "steering, interval check (kernel),\nfeasibility, belief, feedback"),
    ("planner", "sg.RRT | sg.SST", "samples, asks the model,\ngrows the BeliefTree"),
    ("plan", "sg.PlanResult, sg.Plan", "status, cost, stats;\ncontrols, gain, belief"),
    ("Monte Carlo", "sg.montecarlo.evaluate", "the true closed loop with\nthe model's feedback;\n"
     "a MonteCarloReport"),
    ("figures", "sg.plotting", "workspace, plan, tree,\nbarriers, p̂(t), benchmarks"),
]


def main(out=None):
    out = Path(__file__).with_suffix(".png") if out is None else Path(out)
    fig, ax = plt.subplots(figsize=(14, 2.6))
    w, h, gap = 2.15, 1.7, 0.35
    for i, (title, cls, what) in enumerate(STAGES):
        x = i * (w + gap)
        ax.add_patch(FancyBboxPatch((x, 0), w, h, boxstyle="round,pad=0.04", fc="#eef3fa",
                                    ec="#2b5c8a", lw=1.2))
        ax.text(x + w / 2, h - 0.22, title, ha="center", va="center", fontsize=11,
                weight="bold")
        ax.text(x + w / 2, h - 0.55, cls, ha="center", va="center", fontsize=8.5,
                family="monospace", color="#2b5c8a")
        ax.text(x + w / 2, 0.55, what, ha="center", va="center", fontsize=7.5)
        if i:
            ax.add_patch(FancyArrowPatch((x - gap + 0.02, h / 2), (x - 0.02, h / 2),
                                         arrowstyle="-|>", mutation_scale=14, lw=1.2))
    ax.set(xlim=(-0.1, len(STAGES) * (w + gap) - gap + 0.1), ylim=(-0.15, h + 0.15),
           aspect="equal")
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=130, bbox_inches="tight")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
