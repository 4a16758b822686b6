"""Certificates: prove that a plan keeps its chance constraints at every instant, or see
where it does not.

Three plans on env4 (single integrator): a CT plan of the certified check on a coarse grid
(two sub-steps per measurement interval), a CT plan of the paper's barrier check, and a DT
plan, which is checked at measurement times only. ``sg.certify`` bounds every constraint's
barrier value from below over every sub-interval; the DT plan fails between measurements and
the certificate names where, with the exact value there. Writes ``certificates.png``.
``SYMGBT_QUICK=1`` (or ``--quick``) is accepted for symmetry with the other examples.
"""

# %%

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import symgbt as sg  # noqa: E402

out = sg.experiments.script_options(__doc__).out

# %% three plans
problem = sg.benchmarks.problem("env4")
plans = {
    "CT, certified check, m = 2": sg.plan(problem.replace(check="certified", substeps=2),
                                          "rrt", "ct", seed=3).plan,
    "CT, barrier check, m = 10": sg.plan(problem, "rrt", "ct", seed=3).plan,
    "DT": sg.plan(problem, "rrt", "dt", seed=3).plan,
}

# %% certify each on its own grid (the DT plan: 10 sub-intervals per interval)
fig, axes = plt.subplots(len(plans), 1, figsize=(9, 10), sharex=True)
for ax, (name, plan) in zip(axes, plans.items()):
    cert = sg.certify(problem, plan)
    print(f"{name}: {cert.summary()}")
    cert.plot(ax=ax)
    ax.set_title(f"{name}: {'certified' if cert.valid else 'not certified'}", fontsize=10)
fig.tight_layout()
fig.savefig(out / "certificates.png", dpi=110)
print(f"wrote {out / 'certificates.png'}")
