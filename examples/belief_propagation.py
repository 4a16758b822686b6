"""Propagate the expected belief of the benchmark double integrator and check it.

Runs as a script (``python examples/belief_propagation.py --out out``) or cell by cell as a
notebook. It propagates the hybrid belief (continuous flow between measurements, Kalman
jumps at them) through env4's clutter under a fixed nominal control sequence, evaluates the
barrier functions of every constraint with the compiled interval kernel, and draws the
nominal path with 2-σ ellipses of the total covariance on the dense grid, the obstacles, and
the smallest barrier value over time. Set ``SYMGBT_QUICK=1`` (or pass ``--quick``) for a
shorter run.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse, Rectangle  # noqa: E402

import symgbt as sg  # noqa: E402
from symgbt.barriers import risk_quantile  # noqa: E402
from symgbt.constraints import Constraints  # noqa: E402
from symgbt.kernels import IntervalKernel  # noqa: E402

out_dir, quick, _ = sg.experiments.script_options(__doc__)

# %% The system, its LQR gain and the hybrid belief model
system = sg.double_integrator()
dynamics = sg.BeliefDynamics(system)          # K = continuous LQR gain, Qx = I, Ru = I
start = sg.GaussianBelief([5.0, 5.0, 0.0, 0.0], 0.1 * np.eye(4))

# A hand-made nominal plan: accelerate to the north-east, coast, brake.
k = 8 if quick else 16
controls = np.zeros((k, 2))
controls[:2] = [3.0, 2.0]
controls[-2:] = [-3.0, -2.0]
traj = dynamics.propagate(start, controls, substeps=10)
print(f"{len(traj)} grid points; final mean {np.round(traj.final.mean, 3)}")

# %% Barriers of every constraint along the plan, from the compiled kernel
obstacles = sg.benchmarks.problem("env4").obstacles
constraints = Constraints.build(
    system, obstacles, control_bounds=sg.Box([-10, -10], [10, 10]),
    workspace=sg.Box([0, 0], [50, 50]), velocity_bounds=sg.Box([-10, -10], [10, 10]))
M = constraints.n_constraints
kernel = IntervalKernel(dynamics, constraints, np.full(M, risk_quantile(0.1 / M)))
h_min, cond_min, times = [], [], []
b = start
for i, u in enumerate(controls):
    out = kernel(b.mean, b.Sigma, b.Lambda, u)
    h_min.append(out.h.min(axis=1).copy())
    cond_min.append(out.condition.min(axis=1).copy())
    times.append(i * system.dt + kernel.tables.taus)
    b = sg.GaussianBelief(out.mean, out.Sigma, out.Lambda)
np.testing.assert_allclose(b.total_cov, traj.final.total_cov, atol=1e-10)
bad = [(t[j], i) for i, (t, h, g) in enumerate(zip(times, h_min, cond_min))
       for j in range(len(t)) if h[j] < 0 or g[j] < 0]
print(f"kernel backend: {kernel.backend}; grid points failing a barrier check: {len(bad)}")
if bad:
    # This hand-made plan cuts close to a corner of the first box between measurements.
    print(f"first failure at t = {bad[0][0]:.2f} (interval {bad[0][1]})")

# %% Figure
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.5))
for o in obstacles:
    ax.add_patch(Rectangle(o.lo, *(o.hi - o.lo), color="0.35"))
ax.plot(traj.means[:, 0], traj.means[:, 1], "C0-", lw=1.5, label="nominal mean")
for i in range(0, len(traj), 2):
    G = traj.total_cov[i][:2, :2]
    w, V = np.linalg.eigh(G)
    ang = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
    at_measurement = i % 10 == 0
    ax.add_patch(Ellipse(traj.means[i, :2], *(2 * 2 * np.sqrt(w[::-1])), angle=ang,
                         fill=False, lw=1.2 if at_measurement else 0.5,
                         color="C3" if at_measurement else "C0"))
ax.plot([], [], "C3-", label="2σ of Γ at measurement times")
ax.plot([], [], "C0-", lw=0.5, label="2σ of Γ on the dense grid")
ax.set(xlim=(0, 50), ylim=(0, 50), aspect="equal", title="Expected belief, env4",
       xlabel="x", ylabel="y")
ax.legend(loc="upper left", fontsize=8)
for t, h, g in zip(times, h_min, cond_min):
    ax2.plot(t, h, "C0.-", ms=3)
    ax2.plot(t, g / kernel.barrier_rate, "C1.-", ms=3)
ax2.axhline(0, color="k", lw=0.8)
ax2.plot([], [], "C0.-", label="min over constraints of h")
ax2.plot([], [], "C1.-", label="min of (dh/dt + λh) / λ")
ax2.set(xlabel="t", title="Barrier values on the grid (both sides of each jump)",
        ylabel="below 0: chance constraint or barrier condition fails")
ax2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out_dir / "belief.png", dpi=110)
print(f"wrote {out_dir / 'belief.png'}")
