"""Analysis: load saved plans and benchmark records, and look at them.

Benchmark records are JSON Lines (``symgbt bench`` writes ``runs.jsonl``), one flat record
per run, so they load straight into plain Python, numpy or ``pandas.DataFrame``. This script
reads the committed sweep in ``docs/bench/runs.jsonl`` (or, when it is missing, runs a small
sweep of its own), tabulates time and cost per algorithm, and plots cost against time to the
first solution. It then plans and saves two results, loads them back and compares their
beliefs. ``SYMGBT_QUICK=1`` (or ``--quick``) keeps everything small.
"""

# %%
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import symgbt as sg  # noqa: E402

out = sg.experiments.script_options(__doc__).out

# %% Benchmark records
path = Path(__file__).resolve().parent.parent / "docs" / "bench" / "runs.jsonl"
if path.exists():
    records = [json.loads(line) for line in path.read_text().splitlines()]
else:  # a small sweep of our own
    specs = sg.experiments.run_specs(["single_integrator"], ["env1", "env4"], runs=2)
    records = [sg.experiments.run(s).__dict__ for s in specs]
print(f"{len(records)} records; fields: {sorted(records[0])}")
try:  # pandas is optional; the records are flat dicts either way
    import pandas as pd

    df = pd.DataFrame(records)
    print(df.groupby(["system", "mode", "planner"])[["time_to_first_solution", "cost"]].mean())
except ImportError:
    pass
table = sg.experiments.table1(records)
print(sg.experiments.table_markdown(table)[:800])

# %% Cost against time to the first solution, per algorithm
fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
for algo in sorted({(r["mode"], r["planner"]) for r in records}):
    rs = [r for r in records if (r["mode"], r["planner"]) == algo and r["solved"]]
    t = [r["time_to_first_solution"] for r in rs]
    c = [r["cost"] for r in rs]
    a1.scatter(t, c, s=6, label=f"{algo[0].upper()}-{algo[1].upper()}")
a1.set(xscale="log", xlabel="time to first solution (s)", ylabel="cost", title="all runs")
a1.legend(fontsize=8)

# %% Saved plans: plan, save, load back, compare
problem = sg.benchmarks.problem("env3")
saved = []
for mode in ("ct", "dt"):
    r = sg.plan(problem, "rrt", mode, seed=0, time_limit=30)
    saved.append(r.save(out / f"analysis_{mode}.json"))
loaded = [sg.PlanResult.load(p) for p in saved]
for r in loaded:
    b = r.plan.belief
    print(f"{r.mode}: {r.plan.n_intervals} intervals, {len(b)} belief points, cost {r.cost:.1f}, "
          f"final tr Γ {np.trace(b.total_cov[-1]):.3f}")
    a2.plot(b.times, np.trace(b.total_cov, axis1=1, axis2=2), ".-" if r.mode == "dt" else "-",
            label=f"{r.mode.upper()} plan: tr Γ(t)")
a2.set(xlabel="time (s)", ylabel="tr Γ", title="the saved plans' total covariance")
a2.legend(fontsize=8)
fig.tight_layout()
fig.savefig(out / "analysis.png", dpi=100)
print(f"wrote {out / 'analysis.png'}")
