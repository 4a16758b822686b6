"""The paper's Tables II and III (section V.C–D) on the suite, beside the paper's numbers.

For env3–env6, both systems, CT and DT, RRT and SST: ``--plans`` plans per cell, each
simulated with ``--rollouts`` rollouts of the true closed loop (design.md §5). Table II is the
mean success probability (no violation at any fine step and the final state in the goal),
Table III the fraction of plans whose chance constraint held (max p̂(t) ≤ P_safe). The
defaults take minutes; ``--paper`` runs the paper's 100 plans × 5000 rollouts.

Writes ``benchmarks/results/paper_tables.md`` and ``paper_tables.json``.

    python benchmarks/paper_tables.py [--plans 10] [--rollouts 1000] [--workers 2] [--paper]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import symgbt as sg


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=10)
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--sst-time", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper", action="store_true", help="100 plans x 5000 rollouts")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "paper_tables"))
    args = ap.parse_args(argv)
    if args.paper:
        args.plans, args.rollouts = 100, 5000
    t0 = time.time()

    def progress(done, total):
        if done % 20 == 0 or done == total:
            print(f"  {done}/{total} plans ({time.time() - t0:.0f} s)", flush=True)

    tables = sg.experiments.paper_tables(n_plans=args.plans, n_rollouts=args.rollouts,
                                         sst_time=args.sst_time, seed=args.seed,
                                         workers=args.workers, callback=progress)
    md = tables.markdown()
    header = (f"{args.plans} plans per cell, {args.rollouts} rollouts per plan, SST budget "
              f"{args.sst_time:g} s, seed {args.seed}; {time.time() - t0:.0f} s.\n\n")
    print(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(header + md)
    data = tables.to_dict()
    data["wall_seconds"] = time.time() - t0
    data["machine"] = sg.experiments.machine()
    out.with_suffix(".json").write_text(json.dumps(data, indent=1))
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
