"""Figures. Every function takes ``ax=None`` (a new figure when None), never shows anything,
and returns the artists it drew; matplotlib is imported only when a figure is made.

A workspace of more than two dimensions is drawn as its projection on the first two
position coordinates (:func:`plot_scene_3d` draws a 3-D one in 3-D); a one-dimensional one
as space against time (position on the horizontal axis, time upward, obstacles as vertical
bands).
"""

from __future__ import annotations

import numpy as np

from . import models
from ._docs import shared

__all__ = [
    "plot_workspace",
    "plot_plan",
    "plot_tree",
    "plot_barriers",
    "plot_certificate",
    "plot_refinement",
    "plot_montecarlo",
    "plot_violations",
    "plot_task",
    "plot_rollouts",
    "plot_environments",
    "plot_bench",
    "plot_scene_3d",
    "plot_run",
    "animate_run",
]


def _axes(ax, **fig_kw):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(**fig_kw)
    return ax


@shared
def plot_workspace(problem, ax=None):
    """The workspace with its obstacles, the goal and the start.

    {problem}
    {ax_artists}
    """
    from matplotlib.patches import Polygon, Rectangle

    ax = _axes(ax, figsize=(5.5, 5.5))
    lo, hi = problem.bounds.lo, problem.bounds.hi
    pos = list(problem.system.position)
    if problem.bounds.dim == 1:
        arts = [ax.axvline(lo[0], color="k", lw=1), ax.axvline(hi[0], color="k", lw=1)]
        for o in problem.obstacles:
            olo, ohi = o.bounding_box()
            arts.append(ax.axvspan(olo[0], ohi[0], color="0.35", zorder=1))
        if problem.task.final_region is not None:
            glo, ghi = problem.goal.bounding_box()
            arts.append(ax.axvspan(glo[0], ghi[0], color="C2", alpha=0.35, zorder=1,
                                   label="goal"))
        arts += ax.plot(problem.start.mean[pos[0]], 0.0, "k*", ms=10, zorder=5, label="start")
        pad = 0.02 * (hi[0] - lo[0])
        ax.set(xlim=(lo[0] - pad, hi[0] + pad), xlabel="x", ylabel="time (s)")
        return arts
    arts = [ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], fill=False, color="k", lw=1))]
    arts += _sensing(problem, ax)
    for o in problem.obstacles:
        arts.append(ax.add_patch(Polygon(o.projection(), color="0.35", zorder=1)))
    if problem.task.final_region is not None:
        arts.append(ax.add_patch(Polygon(problem.goal.projection(), color="C2", alpha=0.35,
                                         zorder=1, label="goal")))
    for k, (name, region) in enumerate(problem.task.regions.items()):
        corners = region.projection()
        arts.append(ax.add_patch(Polygon(corners, fill=True, color=f"C{(k + 2) % 10}",
                                         alpha=0.25, ls="--", lw=1.2, zorder=1)))
        arts.append(ax.annotate(name, corners.mean(axis=0), ha="center", va="center",
                                fontsize=10, weight="bold", zorder=6))
    arts += ax.plot(*problem.start.mean[pos[:2]], "k*", ms=10, zorder=5, label="start")
    pad = 0.02 * (hi - lo)
    projected = " (projection)" if problem.bounds.dim > 2 else ""
    ax.set(xlim=(lo[0] - pad[0], hi[0] + pad[0]), ylim=(lo[1] - pad[1], hi[1] + pad[1]),
           aspect="equal", xlabel="x" + projected, ylabel="y" + projected)
    return arts


def _sensing(problem, ax):
    """The sensing regions (lit, with their noise) and, without measurements outside them,
    the dark rest of the workspace."""
    from matplotlib.patches import Polygon, Rectangle

    from .errors import PolytopeError

    sensing = problem.sensing
    if sensing is None:
        return []
    lo, hi = problem.bounds.lo, problem.bounds.hi
    arts = []
    sd = lambda R: float(np.sqrt(np.max(np.diag(R))))  # noqa: E731
    if sensing.outside is None:
        arts.append(ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], color="0.82", lw=0,
                                           zorder=0, label="no measurement")))
    else:
        arts.append(ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], color="0.9", lw=0,
                                           zorder=0, label=f"sensor σ = {sd(sensing.outside):g}")))
    labelled = set()
    for r in sensing.regions:
        try:
            part = r.region.intersect(problem.bounds)
        except PolytopeError:       # a region outside the workspace
            continue
        label = f"sensor σ = {sd(r.R):g}"
        arts.append(ax.add_patch(Polygon(part.projection(), color="#ffe9a8", lw=0, zorder=0.5,
                                         label=None if label in labelled else label)))
        labelled.add(label)
    return arts


def _ellipse(mean, cov, sigma, **kw):
    from matplotlib.patches import Ellipse

    w, V = np.linalg.eigh(cov)
    ang = np.degrees(np.arctan2(V[1, 1], V[0, 1]))
    return Ellipse(mean, *(2 * sigma * np.sqrt(np.maximum(w[::-1], 0))), angle=ang, **kw)


def plot_plan(plan, ax=None, sigma=2.0, at="grid", color="C0", label=None, every=1):
    """A plan's nominal path with σ-ellipses of the total covariance ``Γ``.

    Parameters
    ----------
    plan : Plan
        The plan.
    ax : matplotlib Axes, optional
        Where to draw.
    sigma : float
        Ellipse size in standard deviations.
    at : {"grid", "measurements"}
        Ellipses at every point of the belief grid (dense for CT plans) or at the
        measurement times only.
    color : str
        Colour.
    label : str, optional
        Legend label of the path.
    every : int
        Draw every ``every``-th ellipse.

    Returns
    -------
    list of matplotlib artists
    """
    if at not in ("grid", "measurements"):
        raise ValueError(f"at must be 'grid' or 'measurements'; got {at!r}.")
    ax = _axes(ax, figsize=(5.5, 5.5))
    b = plan.belief
    pos = list(plan.system.position)[:2]
    step = b.stride if at == "measurements" else 1
    G = b.total_cov
    if len(pos) == 1:  # space against time, with the σ band
        x, t = b.means[:, pos[0]], b.times
        sd = sigma * np.sqrt(np.maximum(G[:, pos[0], pos[0]], 0.0))
        arts = ax.plot(x, t, "-", color=color, lw=1.5, label=label, zorder=3)
        arts.append(ax.fill_betweenx(t, x - sd, x + sd, color=color, alpha=0.2, lw=0,
                                     zorder=2))
        arts += ax.plot(x[::step], t[::step], ".", color=color, ms=3, zorder=3)
        return arts
    arts = ax.plot(b.means[:, pos[0]], b.means[:, pos[1]], "-", color=color, lw=1.5,
                   label=label, zorder=3)
    for i in range(0, len(b), step * max(1, int(every))):
        e = _ellipse(b.means[i, pos], G[i][np.ix_(pos, pos)], sigma, fill=False, color=color,
                     lw=0.6, alpha=0.8, zorder=3)
        arts.append(ax.add_patch(e))
    return arts


def plot_tree(tree, ax=None, color="0.6", max_edges=20000, position=None, dt=1.0):
    """The edges of a belief tree, drawn as chords between node means (workspace).

    Parameters
    ----------
    tree : BeliefTree
        A planner's ``tree_``.
    ax : matplotlib Axes, optional
        Where to draw.
    color : str
        Edge colour.
    max_edges : int
        Draw at most this many edges (the first ones).
    position : sequence of int, optional
        State indices of the workspace coordinates (the first sampled coordinates by
        default); with one, nodes are drawn at (position, time).
    dt : float
        Time of one interval, for the time axis of a one-dimensional workspace.

    Returns
    -------
    list of matplotlib artists
    """
    from matplotlib.collections import LineCollection

    ax = _axes(ax, figsize=(5.5, 5.5))
    idx = np.flatnonzero(tree.alive[: tree.size] & (tree.parent[: tree.size] >= 0))[:max_edges]
    pos = list(tree.key_index[:2] if position is None else position)[:2]
    if len(pos) == 1:  # (x, t): the depth of a node is its number of intervals
        def xy(i):
            return np.stack([tree.mean[i][:, pos[0]], tree.depth[i] * dt], axis=1)
    else:
        def xy(i):
            return tree.mean[i][:, pos]
    segs = np.stack([xy(tree.parent[idx]), xy(idx)], axis=1)
    lc = LineCollection(segs, colors=color, linewidths=0.4, zorder=2)
    arts = [ax.add_collection(lc)]
    pts = xy(idx)
    arts += ax.plot(pts[:, 0], pts[:, 1], ".", color=color, ms=1.5, zorder=2)
    return arts


@shared
def plot_barriers(problem, plan, ax=None):
    """``h(t)`` and ``ḣ + λh`` per constraint along a plan, and the risk it uses.

    Evaluated with the numpy reference on the grid of the plan's belief model (every grid
    point of a continuous-time plan, the measurement times of a discrete-time one; the
    barrier condition means something only for the former). The third panel is the risk the
    plan needs at each grid point (``Σ_j Φ(−capacity_j)``, tight allocation) against
    ``P_safe``; with uniform allocation each constraint holds ``P_safe / M`` of it.

    {problem}
    plan : Plan
        The plan.
    ax : sequence of three matplotlib Axes, optional
        Where to draw ``h``, ``ḣ + λh`` and the risk.

    Returns
    -------
    list of matplotlib artists
    """
    from .barriers import quantile_risk

    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    a1, a2, a3 = ax
    model, index = models.plan_model(problem, plan)
    stride = plan.belief.stride
    H, D, R, T = [], [], [], []
    for k, u in enumerate(plan.controls):
        b = plan.belief[k * stride]
        out = model.reference(b.mean, b.Sigma, b.Lambda, u, risk="tight", gain=index[k])
        H.append(out.h)
        D.append(out.condition)
        R.append(quantile_risk(out.capacity).sum(axis=1))
        T.append(k * plan.system.dt + model.taus)
    H, D, R, T = (np.concatenate(v) for v in (H, D, R, T))
    arts = []
    names = problem.constraint_names
    for j in range(H.shape[1]):
        # the constraints that come within 2 units of their limit get a label
        close = np.min(H[:, j]) < 2.0
        arts += a1.plot(T, H[:, j], lw=0.9 if close else 0.5, alpha=1 if close else 0.4,
                        label=names[j][:28] if close else None)
        arts += a2.plot(T, D[:, j], lw=0.6, alpha=0.7)
    arts += a1.plot(T, H.min(axis=1), "k.", ms=2, label="grid points (min)")
    arts.append(a1.axhline(0, color="C3", lw=1))
    arts.append(a2.axhline(0, color="C3", lw=1))
    a1.set(ylabel="h", ylim=(min(-0.5, H.min() - 0.5), min(H.max(), 15)),
           title="barrier values along the plan")
    a1.legend(fontsize=7, loc="upper right", framealpha=0.9)
    a2.set(ylabel="ḣ + λh", ylim=(min(-1, D.min() - 1), np.percentile(D, 90) + 5))
    arts += a3.semilogy(T, np.maximum(R, 1e-300), "C0-", lw=1, label="risk needed (tight)")
    arts.append(a3.axhline(problem.p_safe, color="C3", ls="--", lw=1,
                           label=f"P_safe = {problem.p_safe:g}"))
    a3.set(xlabel="time (s)", ylabel="risk", ylim=(1e-12, 1))
    a3.legend(fontsize=7)
    return arts


#: Colours of labelled curves: the default cycle without red, which marks limits and failures.
_LABEL_COLORS = ("C0", "C1", "C2", "C4", "C5", "C6", "C8", "C9")


def plot_certificate(certificate, ax=None, n_labels=4):
    """The certified lower bounds of a :class:`~symgbt.Certificate` against time.

    Each constraint's bound is drawn as a step over its sub-intervals, with the exact ``h``
    sampled along the plan beside it (the gap between them is what the proof gives away);
    the ``n_labels`` constraints that come closest to zero are labelled and the sub-interval
    where the certificate fails, if any, is shaded. With ``risk="tight"`` a second axes shows
    the bound of the total needed risk against ``P_safe``.

    Parameters
    ----------
    certificate : Certificate
        The certificate.
    ax : matplotlib Axes, or a sequence of two with ``risk="tight"``, optional
        Where to draw.
    n_labels : int
        Constraints labelled.

    Returns
    -------
    list of matplotlib artists
    """
    cert = certificate
    tight = cert.risk is not None
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(2 if tight else 1, 1, figsize=(9, 6.5 if tight else 4.5),
                             sharex=True, squeeze=False)
        ax = ax[:, 0]
    a1, a2 = (ax[0], ax[1]) if tight else (ax if not isinstance(ax, list | tuple | np.ndarray)
                                            else ax[0], None)
    arts = []
    k, m, M = cert.bounds.shape
    T = cert.times
    edges = np.repeat(T, 2)[1:-1]                              # each sub-interval twice
    order = np.argsort(cert.lower.min(axis=0)) if k else np.arange(M)
    for rank, j in enumerate(order):
        close = rank < n_labels
        style = dict(lw=1.2 if close else 0.5, alpha=1.0 if close else 0.35,
                     color=_LABEL_COLORS[rank % len(_LABEL_COLORS)] if close else "0.5")
        arts += a1.plot(edges, np.repeat(cert.bounds[:, :, j].ravel(), 2), **style,
                        label=f"bound: {cert.names[j][:28]}" if close else None)
        if close:
            arts += a1.plot(cert.sampled_times, cert.sampled_h[:, j], ls=":", lw=1.0,
                            color=style["color"])
    arts.append(a1.axhline(0, color="C3", lw=1))
    f = cert.failure
    if f is not None:
        arts.append(a1.axvspan(f.start, f.end, color="C3", alpha=0.25,
                               label=f"fails ({'real' if f.real else 'bound too coarse'})"))
    low = cert.bounds.min() if k else 0.0
    high = np.percentile(cert.sampled_h, 30) if cert.sampled_h.size else 1.0
    a1.set(ylabel="h (bound: solid, exact: dotted)",
           ylim=(min(-0.5, low - 0.5), max(1.0, min(high, 15.0))),
           title=f"{cert.mode.upper()} plan, {m} sub-intervals per interval: "
                 f"{'certified' if cert.valid else 'not certified'}")
    a1.legend(fontsize=7, loc="upper right", framealpha=0.9)
    if tight:
        arts += a2.semilogy(edges, np.maximum(np.repeat(cert.risk.ravel(), 2), 1e-300), "C0-",
                            lw=1, label="total risk (certified bound)")
        arts.append(a2.axhline(cert.p_safe, color="C3", ls="--", lw=1,
                               label=f"P_safe = {cert.p_safe:g}"))
        a2.set(ylabel="risk", ylim=(1e-12, 1))
        a2.legend(fontsize=7)
    (a2 if tight else a1).set(xlabel="time (s)")
    return arts


@shared
def plot_refinement(problem, before, result, axes=None, sigma=2.0, every=5):
    """A refinement: the plan before and after it in the workspace with their σ-ellipses,
    the cost per accepted iterate and, with ``allocation="optimal"``, the risk each
    constraint gets along the plan.

    {problem}
    before : Plan
        The plan that was refined.
    result : RefineResult
        What :func:`symgbt.refine` returned.
    axes : sequence of matplotlib Axes, optional
        Two (workspace, cost), or three with an allocation.
    sigma : float
        Ellipse size in standard deviations.
    every : int
        Draw every ``every``-th ellipse.

    Returns
    -------
    list of matplotlib artists
    """
    alloc = result.allocation
    n = 3 if alloc is not None else 2
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.8),
                               gridspec_kw={"width_ratios": [1.25] + [1] * (n - 1)})
    arts = plot_workspace(problem, axes[0])
    arts += plot_plan(before, axes[0], sigma=sigma, color="0.55", every=every,
                      label=f"before: {result.history[0]:.1f}")
    arts += plot_plan(result.plan, axes[0], sigma=sigma, color="C0", every=every,
                      label=f"refined: {result.cost:.1f}")
    axes[0].legend(fontsize=8, loc="upper left")
    axes[0].set_title(f"{result.status.value}, {result.iterations} programs", fontsize=10)
    arts += axes[1].plot(result.times, result.history, "o-", color="C0", ms=3)
    axes[1].set(xlabel="seconds", ylabel="cost", title="cost of each accepted iterate")
    if alloc is not None:
        t = np.arange(alloc.shape[0]) * problem.system.dt
        names = result.problem.constraint_names
        top = np.argsort(-alloc.max(axis=0))[:6]
        for r, j in enumerate(top):
            arts += axes[2].step(t, alloc[:, j], where="post", lw=1.2,
                                 color=_LABEL_COLORS[r % len(_LABEL_COLORS)],
                                 label=names[j][:26])
        rest = np.setdiff1d(np.arange(alloc.shape[1]), top)
        if len(rest):
            arts += axes[2].step(t, alloc[:, rest].sum(axis=1), where="post", lw=1, ls="--",
                                 color="0.4", label=f"the other {len(rest)}, summed")
        arts.append(axes[2].axhline(problem.p_safe / problem.n_constraints, color="0.6",
                                    lw=0.8, ls=":", label="uniform"))
        axes[2].set(xlabel="time (s)", ylabel="risk δ", yscale="log",
                    title="risk per constraint (optimal allocation)")
        axes[2].legend(fontsize=7)
    return arts


@shared
def plot_task(problem, plan, ax=None):
    """A temporal task along a plan: for each atom, the instants where its chance constraint
    holds on the plan's belief (light), those the plan's satisfaction needs (dark: a ``G``
    window, a witness) and the witnesses of ``F``/``U`` (lines), against time.

    {problem}
    plan : Plan
        A plan of it.
    {ax_artists}
    """
    ax = _axes(ax, figsize=(7.0, 2.8))
    task = problem.task
    model, _ = models.plan_model(problem, plan)
    signals, h = task.plan_signals(model, plan)
    needed, witnesses, _ = task.requirements(model, plan)
    atoms = sorted(signals, key=str)
    arts = []
    for row, atom in enumerate(atoms):
        t = np.arange(len(signals[atom])) * h
        holds = signals[atom]
        arts.append(ax.broken_barh([(ti, h) for ti in t[holds]], (row - 0.35, 0.7),
                                   color="C0", alpha=0.25))
        need = [j for j, a in needed.items() if atom in a]
        arts.append(ax.broken_barh([(j * h, h) for j in sorted(need)], (row - 0.35, 0.7),
                                   color="C0"))
    named = set()
    for operand, (a, b), t in witnesses:   # a G F has a witness per instance: name the first
        name = f"{operand} in [{a:g}, {b:g}]"
        arts.append(ax.axvline(t, color="C3", lw=0.8, ls="--", alpha=0.6))
        if name not in named:
            named.add(name)
            arts.append(ax.annotate(name, (t, len(atoms) - 0.45), fontsize=7, color="C3",
                                    rotation=90, va="top", ha="right"))
    ax.set(yticks=range(len(atoms)), yticklabels=[str(a) for a in atoms],
           ylim=(-0.6, len(atoms) - 0.4), xlabel="time (s)",
           title=f"{task.text}  (light: holds with 1 − δ, dark: needed)")
    return arts


@shared
def plot_violations(report, ax=None):
    """``p̂(t)`` of a Monte-Carlo report, by kind and in total, against ``P_safe``.

    Parameters
    ----------
    report : MonteCarloReport
        The report.
    {ax_artists}
    """
    ax = _axes(ax, figsize=(7, 4))
    arts = []
    for kind, p in report.violation_by_kind.items():
        if np.any(p > 0):
            arts += ax.plot(report.times, p, lw=0.8, label=kind)
    arts += ax.plot(report.times, report.violation_probability, "k-", lw=1.4,
                    label="p̂(t) = p̂_state + p̂_control")
    arts.append(ax.axhline(report.p_safe, color="C3", ls="--", lw=1,
                           label=f"P_safe = {report.p_safe:g}"))
    ax.set(xlabel="time (s)", ylabel="violation probability",
           title=f"{report.mode.upper()} plan, {report.n_rollouts} rollouts: "
                 f"success {report.success_probability:.3f}")
    ax.legend(fontsize=8)
    return arts


@shared
def plot_rollouts(report, problem, ax=None):
    """The sampled rollouts of a Monte-Carlo report in the workspace.

    Parameters
    ----------
    report : MonteCarloReport
        The report (its ``samples``).
    problem : Problem
        The problem (obstacles, goal, workspace).
    {ax_artists}
    """
    ax = _axes(ax, figsize=(5.5, 5.5))
    arts = plot_workspace(problem, ax=ax)
    for s in report.samples:
        x, y = (s[:, 0], report.times) if s.shape[1] == 1 else (s[:, 0], s[:, 1])
        arts += ax.plot(x, y, lw=0.5, alpha=0.6)
    return arts


def plot_montecarlo(report, problem, ax=None):
    """Monte-Carlo rollouts in the workspace and ``p̂(t)`` against ``P_safe``.

    Parameters
    ----------
    report : MonteCarloReport
        The report.
    problem : Problem
        The problem.
    ax : sequence of two matplotlib Axes, optional
        Where to draw the rollouts and ``p̂(t)``.

    Returns
    -------
    list of matplotlib artists
    """
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(1, 2, figsize=(12, 5), width_ratios=[1, 1.3])
    return plot_rollouts(report, problem, ax=ax[0]) + plot_violations(report, ax=ax[1])


def plot_environments(system="single_integrator", axes=None):
    """The six environments of the suite (the paper's Figure 2).

    Parameters
    ----------
    system : str
        Which system's problems to draw (the geometry is the same).
    axes : array of six matplotlib Axes, optional
        Where to draw.

    Returns
    -------
    list of matplotlib artists
    """
    from . import benchmarks

    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 3, figsize=(12, 8))
    arts = []
    for ax, name in zip(np.ravel(axes), benchmarks.names()):
        arts += plot_workspace(benchmarks.problem(name, system=system), ax=ax)
        ax.set_title(f"{name}: {benchmarks.describe(name)}", fontsize=9)
    return arts


@shared
def plot_bench(table, metric="time", ax=None):
    """Bar plots of a benchmark table in the style of the paper's Figure 3 (mean and one
    standard deviation, cut at zero).

    Parameters
    ----------
    table : dict
        ``{(system, env, mode, planner): {"mean_time", "std_time", "mean_cost",
        "std_cost", ...}}`` as made by :func:`symgbt.benchmarks.table1`.
    metric : {"time", "cost"}
        What to draw.
    {ax_artists}
    """
    if metric not in ("time", "cost"):
        raise ValueError(f"metric must be 'time' or 'cost'; got {metric!r}.")
    ax = _axes(ax, figsize=(10, 4))
    envs = sorted({k[1] for k in table})
    groups = sorted({(k[0], k[2], k[3]) for k in table})
    width = 0.8 / max(len(groups), 1)
    x = np.arange(len(envs))
    arts = []
    for i, (system, mode, planner) in enumerate(groups):
        vals = [table.get((system, e, mode, planner), {}) for e in envs]
        mean = [v.get(f"mean_{metric}") or 0.0 for v in vals]
        std = [v.get(f"std_{metric}") or 0.0 for v in vals]
        label = f"{mode.upper()}-{planner.upper()}" + (f" {system}" if len(
            {g[0] for g in groups}) > 1 else "")
        err = [np.minimum(std, mean), std]  # a time or cost is never negative
        arts.append(ax.bar(x + (i - (len(groups) - 1) / 2) * width, mean, width, yerr=err,
                           capsize=2, label=label))
    ax.set_xticks(x, envs)
    ax.set(ylabel="time to first solution (s)" if metric == "time" else "cost (path length)")
    ax.legend(fontsize=7, ncol=2)
    return arts


def _cuboid_faces(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    idx = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 3, 7, 4]]
    return [v[i] for i in idx]


def plot_scene_3d(problem, plan=None, report=None, ax=None, sigma=2.0, every=5):
    """A 3-D workspace: obstacles (their bounding boxes) as buildings, the goal, the start,
    and optionally a plan's path with its ``σ`` spread and a report's rollouts.

    Parameters
    ----------
    problem : Problem
        A problem with a 3-D workspace.
    plan : Plan, optional
        Drawn as its nominal path; at every ``every``-th measurement time a vertical bar of
        ``±σ`` standard deviations of the altitude and a horizontal ``σ``-ellipse of ``Γ``.
    report : MonteCarloReport, optional
        Its sampled rollouts.
    ax : mpl_toolkits.mplot3d.Axes3D, optional
        Where to draw (a new 3-D figure when None).
    sigma : float
        Spread in standard deviations.
    every : int
        Measurement times between spreads.

    Returns
    -------
    list of matplotlib artists
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if problem.bounds.dim != 3:
        raise ValueError(f"problem must have a 3-D workspace; got {problem.bounds.dim}-D.")
    if ax is None:
        import matplotlib.pyplot as plt

        ax = plt.figure(figsize=(7.5, 6.5)).add_subplot(projection="3d")
    arts = []
    for o in problem.obstacles:
        lo, hi = o.bounding_box()
        arts.append(ax.add_collection3d(Poly3DCollection(
            _cuboid_faces(lo, hi), facecolor="0.55", edgecolor="0.25", lw=0.4, alpha=0.55)))
    if problem.task.final_region is not None:
        glo, ghi = problem.goal.bounding_box()
        arts.append(ax.add_collection3d(Poly3DCollection(
            _cuboid_faces(glo, ghi), facecolor="C2", edgecolor="C2", lw=0.4, alpha=0.25)))
    pos = list(problem.system.position)
    arts.append(ax.scatter(*problem.start.mean[pos], color="k", marker="*", s=80,
                           label="start"))
    if report is not None:
        for smp in report.samples:
            arts += ax.plot(smp[:, 0], smp[:, 1], smp[:, 2], lw=0.4, alpha=0.5)
    if plan is not None:
        b = plan.belief
        P = b.means[:, pos]
        arts += ax.plot(P[:, 0], P[:, 1], P[:, 2], color="C0", lw=1.8, label="plan")
        G = b.total_cov
        t = np.linspace(0, 2 * np.pi, 40)
        for i in range(0, len(b), b.stride * max(1, int(every))):
            Gi = G[i][np.ix_(pos, pos)]
            w, V = np.linalg.eigh(Gi[:2, :2])
            ring = (V * (sigma * np.sqrt(np.maximum(w, 0)))) @ np.array([np.cos(t), np.sin(t)])
            arts += ax.plot(P[i, 0] + ring[0], P[i, 1] + ring[1], np.full_like(t, P[i, 2]),
                            color="C0", lw=0.6, alpha=0.8)
            sz = sigma * np.sqrt(max(Gi[2, 2], 0.0))
            arts += ax.plot([P[i, 0]] * 2, [P[i, 1]] * 2, [P[i, 2] - sz, P[i, 2] + sz],
                            color="C0", lw=0.6, alpha=0.8)
    lo, hi = problem.bounds.lo, problem.bounds.hi
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), xlabel="x",
           ylabel="y", zlabel="z")
    ax.set_box_aspect((hi - lo) / (hi - lo).max())
    return arts


def _revealed(ax, poly, label=None):
    """A revealed obstacle, hatched in red."""
    from matplotlib.patches import Polygon

    return ax.add_patch(Polygon(poly.projection(), facecolor="none", edgecolor="C3",
                                hatch="//", lw=1.5, zorder=2, label=label))


@shared
def plot_run(problem, run, ax=None, ellipses=True, sigma=2.0):
    """An execution over its plans (:func:`symgbt.execute`): the true path, the estimate's
    σ-ellipses at the measurement times, each plan flown (dashed, from where it was
    adopted), the replans marked where they were triggered and the revealed obstacles
    hatched in red.

    {problem_run}
    ax : matplotlib Axes, optional
        Where to draw; a new figure when None.
    ellipses : bool
        Draw the estimate's σ-ellipses at the measurement times.
    sigma : float
        Their radius in standard deviations.

    Returns
    -------
    list of matplotlib artists
    """

    ax = _axes(ax, figsize=(5.5, 5.5))
    arts = plot_workspace(problem, ax=ax)
    pos = list(problem.system.position)[:2]
    for j, (_, poly) in enumerate(run.revealed):
        arts.append(_revealed(ax, poly, "revealed" if j == 0 else None))
    for j, (t0, plan) in enumerate(run.plans):
        arts += ax.plot(*plan.belief.means[:, pos].T, "--", color=f"C{j % 10}", lw=1,
                        zorder=3, label="plan" if j == 0 else f"replan at {t0:g} s")
    arts += ax.plot(*run.states[:, pos].T, color="k", lw=1.2, zorder=4, label="true path")
    if ellipses:
        every = max(1, int(round(problem.system.dt / (run.times[1] - run.times[0]))))
        for i in range(every, len(run.times), every):
            arts.append(ax.add_patch(_ellipse(run.estimates[i, pos],
                                              run.covariances[i][np.ix_(pos, pos)], sigma,
                                              fill=False, color="C1", lw=0.6, zorder=4)))
    for r in run.replans:
        i = int(np.argmin(np.abs(run.times - r.time)))
        arts += ax.plot(*run.states[i, pos], "X", ms=8, zorder=6,
                        color="C3" if r.adopted else "0.5")
    ax.set_title(f"success={run.success}, replans={run.n_replans}")
    ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
    return arts


@shared
def animate_run(problem, run, path, fps=20, every=None, dpi=80):
    """An execution as an animation written to ``path``: the robot's true position and its
    estimate's 2σ-ellipse moving over the workspace, each plan drawn when it is adopted and
    each revealed obstacle when it is revealed. A ``.gif`` is written with Pillow (always
    installed with matplotlib), an ``.mp4`` with ffmpeg when the machine has it.

    {problem_run}
    path : str or Path
        The file (``.gif`` or ``.mp4``).
    fps : int
        Frames per second.
    every : int, optional
        Fine steps per frame (one frame per measurement interval by default).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The file written.
    """
    from pathlib import Path

    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    from .errors import ArgumentError

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ArgumentError(f"path must end in .gif or .mp4; got {str(path)!r}.", "path")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise ArgumentError("path must end in .gif on a machine without ffmpeg (an .mp4 needs "
                            f"it); got {str(path)!r}.", "path")
    h = run.times[1] - run.times[0]
    every = max(1, int(round(problem.system.dt / h))) if every is None else int(every)
    frames = list(range(0, len(run.times), every))
    if frames[-1] != len(run.times) - 1:
        frames.append(len(run.times) - 1)
    pos = list(problem.system.position)[:2]
    fig, ax = plt.subplots(figsize=(5, 5))
    plot_workspace(problem, ax=ax)
    trail, = ax.plot([], [], color="k", lw=1.2, zorder=4)
    dot, = ax.plot([], [], "o", color="k", ms=5, zorder=6)
    ell = ax.add_patch(_ellipse(run.estimates[0, pos], run.covariances[0][np.ix_(pos, pos)],
                                2.0, fill=False, color="C1", lw=1.2, zorder=5))
    shown = {"plans": 0, "revealed": 0}
    title = ax.set_title("")

    def draw(i):
        t = run.times[i]
        while shown["plans"] < len(run.plans) and run.plans[shown["plans"]][0] <= t + 1e-9:
            j = shown["plans"]
            ax.plot(*run.plans[j][1].belief.means[:, pos].T, "--", color=f"C{j % 10}", lw=1,
                    zorder=3)
            shown["plans"] += 1
        while shown["revealed"] < len(run.revealed) \
                and run.revealed[shown["revealed"]][0] <= t + 1e-9:
            _revealed(ax, run.revealed[shown["revealed"]][1])
            shown["revealed"] += 1
        trail.set_data(*run.states[: i + 1, pos].T)
        dot.set_data([run.states[i, pos[0]]], [run.states[i, pos[1]]])
        new = _ellipse(run.estimates[i, pos], run.covariances[i][np.ix_(pos, pos)], 2.0)
        ell.set_center(new.get_center())
        ell.set_width(new.get_width())
        ell.set_height(new.get_height())
        ell.set_angle(new.get_angle())
        title.set_text(f"t = {t:5.2f} s")
        return trail, dot, ell, title

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    writer = PillowWriter(fps=fps) if suffix == ".gif" else FFMpegWriter(fps=fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=writer, dpi=dpi)
    plt.close(fig)
    return path
