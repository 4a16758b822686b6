"""An independent measure of a CT plan's risk: exact Gaussian probabilities per constraint.

For every point of a belief grid: P(position in each obstacle box) by inclusion-exclusion of
the bivariate normal CDF, P(outside each workspace/velocity face) and P(control outside each
face of U) by the normal CDF. Their sum is the Boole bound of the paper's chance constraint
computed without separating half-spaces, so it must stay below P_safe.
"""

import numpy as np
from scipy.stats import multivariate_normal, norm

import symgbt as sg
from symgbt.barriers import quantile_risk
from symgbt.kernels import interval_reference


def box_probability(mean, cov, lo, hi):
    """P(x in [lo, hi]) for x ~ N(mean, cov) in 2-D (inclusion-exclusion of the CDF)."""
    mvn = multivariate_normal(mean=mean, cov=cov, allow_singular=True)
    c = lambda x, y: mvn.cdf([x, y])  # noqa: E731
    return max(c(hi[0], hi[1]) - c(lo[0], hi[1]) - c(hi[0], lo[1]) + c(lo[0], lo[1]), 0.0)


def exact_risks(problem, means, Sigma, Lambda, controls, substeps):
    """Per-point total risk (N,) of a dense CT belief grid."""
    s = problem.system
    pos = list(s.position)
    K = problem.gain
    N = means.shape[0]
    out = np.zeros(N)
    for j in range(N):
        G = Sigma[j] + Lambda[j]
        Gp = G[np.ix_(pos, pos)]
        p = means[j, pos]
        r = 0.0
        for o in problem.obstacles:
            r += box_probability(p, Gp, o.lo, o.hi)
        for box, idx in ((problem.bounds, pos), (problem.velocity_bounds, list(s.velocity))):
            if box is None:
                continue
            for i, k in enumerate(idx):
                sd, x = np.sqrt(G[k, k]), means[j, k]
                r += norm.cdf((box.lo[i] - x) / sd) + norm.sf((box.hi[i] - x) / sd)
        k_int = min(j // substeps, len(controls) - 1)
        u = controls[k_int]
        Cu = K @ Lambda[j] @ K.T
        U = problem.control_bounds
        for i in range(U.dim):
            sd = np.sqrt(max(Cu[i, i], 0.0))
            if sd == 0:
                r += float(u[i] < U.lo[i]) + float(u[i] > U.hi[i])
            else:
                r += norm.cdf((U.lo[i] - u[i]) / sd) + norm.sf((U.hi[i] - u[i]) / sd)
        out[j] = r
    return out


def assert_keeps_its_chance_constraint(p, plan):
    """Re-propagate a CT plan (numpy, 4x finer grid); the exact Boole sum and the one of the
    separating half-spaces stay at most P_safe at every point."""
    U, fine_m = plan.controls, 4 * p.substeps
    dyn = sg.BeliefDynamics(p.system, plan.gain)
    fine = dyn.propagate(p.start, U, substeps=fine_m, schedule=plan.schedule)
    # 1. exact Gaussian probabilities of each constraint (box CDFs, faces), summed (Boole).
    exact = exact_risks(p, fine.means, fine.Sigma, fine.Lambda, U, fine_m)
    assert exact.max() <= p.p_safe
    # 2. the separating half-spaces of the numpy reference: Σ_j Φ(−margin_j/σ_j) per point.
    zeros = np.zeros(p.n_constraints)
    for k, u in enumerate(U):
        b = fine[k * fine_m]
        out = interval_reference(dyn, p.constraints, zeros, b.mean, b.Sigma, b.Lambda,
                                 u, substeps=fine_m, risk="tight", check="dense",
                                 R=_end_noise(plan, k))
        assert quantile_risk(out.capacity).sum(axis=1).max() <= p.p_safe


def _end_noise(plan, k):
    """The measurement covariance at the end of interval ``k`` of a plan (None: none)."""
    return plan.system.R if plan.schedule is None else plan.schedule[k]
