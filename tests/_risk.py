"""An independent measure of a CT plan's risk: exact Gaussian probabilities per constraint.

For every point of a belief grid: P(position in each obstacle box) by inclusion-exclusion of
the bivariate normal CDF, P(outside each workspace/velocity face) and P(control outside each
face of U) by the normal CDF. Their sum is the Boole bound of the paper's chance constraint
computed without separating half-spaces, so it must stay below P_safe.
"""

import numpy as np
from scipy.stats import norm

import symgbt as sg
from symgbt.barriers import quantile_risk
from symgbt.kernels import interval_reference

# composite Gauss-Legendre on [-1, 1]: 32 panels of 16 nodes
_PANELS, _ORDER = 32, 16
_x, _w = np.polynomial.legendre.leggauss(_ORDER)
_NODES = ((np.arange(_PANELS)[:, None] + (_x + 1) / 2) * 2 / _PANELS - 1).ravel()
_WEIGHTS = np.tile(_w / _PANELS, _PANELS)


def box_probability(mean, cov, lo, hi):
    """P(x in [lo, hi]) for x ~ N(mean, cov) in 2-D: the integral over x0 (composite
    Gauss-Legendre, 32 x 16 nodes, on the box's part within 10 sigma) of x0's density times
    the conditional probability of x1 (normal CDFs); to about 1e-10 against adaptive
    quadrature, correlations up to 0.998 included. ``mean`` may be (N, 2) and ``cov``
    (N, 2, 2): then one probability per row."""
    mean, cov = np.atleast_2d(mean), np.asarray(cov).reshape(-1, 2, 2)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    s0 = np.sqrt(cov[:, 0, 0])
    a = np.maximum(lo[0], mean[:, 0] - 10 * s0)
    b = np.minimum(hi[0], mean[:, 0] + 10 * s0)
    half = np.maximum(b - a, 0.0) / 2
    x0 = (a + b)[:, None] / 2 + half[:, None] * _NODES           # (N, q)
    density = norm.pdf(x0, mean[:, :1], s0[:, None])
    slope = (cov[:, 0, 1] / cov[:, 0, 0])[:, None]
    s1 = np.sqrt(np.maximum(cov[:, 1, 1] - cov[:, 0, 1] ** 2 / cov[:, 0, 0], 1e-300))[:, None]
    m1 = mean[:, 1:] + slope * (x0 - mean[:, :1])
    inner = norm.cdf((hi[1] - m1) / s1) - norm.cdf((lo[1] - m1) / s1)
    out = np.clip(half * ((density * inner) @ _WEIGHTS), 0.0, 1.0)
    return out if out.shape[0] > 1 else float(out[0])


def exact_risks(problem, means, Sigma, Lambda, controls, substeps):
    """Per-point total risk (N,) of a dense CT belief grid."""
    s = problem.system
    pos = list(s.position)
    K = problem.gain
    N = means.shape[0]
    G = Sigma + Lambda
    out = np.zeros(N)
    for o in problem.obstacles:
        out += np.atleast_1d(box_probability(means[:, pos], G[:, pos][:, :, pos], o.lo, o.hi))
    for box, idx in ((problem.bounds, pos), (problem.velocity_bounds, list(s.velocity))):
        if box is None:
            continue
        for i, k in enumerate(idx):
            sd, x = np.sqrt(G[:, k, k]), means[:, k]
            out += norm.cdf((box.lo[i] - x) / sd) + norm.sf((box.hi[i] - x) / sd)
    u = np.asarray(controls)[np.minimum(np.arange(N) // substeps, len(controls) - 1)]
    var = np.einsum("ia,nab,ib->ni", K, Lambda, K)
    U = problem.control_bounds
    for i in range(U.dim):
        sd = np.sqrt(np.maximum(var[:, i], 0.0))
        ui = u[:, i]
        with np.errstate(divide="ignore", invalid="ignore"):
            spread = norm.cdf((U.lo[i] - ui) / sd) + norm.sf((U.hi[i] - ui) / sd)
        out += np.where(sd == 0, (ui < U.lo[i]).astype(float) + (ui > U.hi[i]), spread)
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
