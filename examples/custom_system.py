"""A user-defined system in an environment of polytopes.

Three states, two controls, partial observation: the robot's x-velocity has its own
first-order dynamics (``v̇x = −0.5 vx + u₁``), y is driven directly (``ṗy = u₂``), and the
sensor measures the two positions only (``C = [[1, 0, 0], [0, 0, 1]]``). The obstacles are
a hexagon and a triangle, the goal a pentagon. ``SYMGBT_QUICK=1`` uses fewer rollouts.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt import plotting  # noqa: E402

out, quick, _ = sg.experiments.script_options(__doc__)

# %% The system: state (px, vx, py), positions at indices 0 and 2
A = np.array([[0.0, 1.0, 0.0], [0.0, -0.5, 0.0], [0.0, 0.0, 0.0]])
B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
G = np.eye(3)
Q = np.diag([0.02, 0.05, 0.05])
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])      # vx is not measured
R = 0.05 * np.eye(2)
system = sg.LinearSystem(A, B, G, Q, C, R, dt=0.5, position=(0, 2))
print(system, "velocity states:", system.velocity)


def regular(n, center, radius, phase=0.0):
    """A regular n-gon as {p : H p <= g} (unit normals, apothem ``radius``)."""
    ang = phase + 2 * np.pi * np.arange(n) / n
    H = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return sg.Polytope(H, H @ np.asarray(center) + radius)


# %% The environment and the problem
obstacles = [regular(6, (12.0, 12.0), 4.0), regular(3, (22.0, 24.0), 3.0, phase=np.pi / 2)]
goal = regular(5, (28.0, 28.0), 2.0)
problem = sg.Problem(
    system, sg.GaussianBelief([3.0, 0.0, 3.0], np.diag([0.05, 0.05, 0.05])), obstacles, goal,
    bounds=sg.Box([0, 0], [32, 32]), control_bounds=sg.Box([-4, -4], [4, 4]), p_safe=0.1,
    velocity_bounds=sg.Box([-5.0], [5.0]),
)
print(problem)
for name in problem.constraint_names:
    print("  ", name)

# %% Plan (CT-SST, a short anytime budget) and validate
result = sg.plan(problem, "sst", "ct", seed=0, time_limit=1.0 if quick else 5.0)
print(result, result.message)
report = sg.montecarlo.evaluate(problem, result.plan, n_rollouts=300 if quick else 2000, seed=0)
print(report)

# %% Figure
fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), width_ratios=[1, 1.3])
plotting.plot_montecarlo(report, problem, ax=axes)
plotting.plot_plan(result.plan, ax=axes[0], at="measurements", color="k")
axes[0].set_title("a 3-state system with partial observation")
fig.tight_layout()
fig.savefig(out / "custom_system.png", dpi=100)
print(f"wrote {out / 'custom_system.png'}")
