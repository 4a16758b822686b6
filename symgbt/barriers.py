"""Belief barrier functions for state and control constraints, and risk allocation.

For a safe half-space ``{x : αᵀx >= γ}`` with risk ``δ`` the state barrier is

    h = αᵀx̄ − γ − c(δ) σ,   σ = sqrt(αᵀ Γ α),   c(δ) = Φ⁻¹(1 − δ) = √2 erfinv(1 − 2δ),

and for a control face ``{u : βᵀu >= η}``

    h_u = βᵀǔ − η − c(δ) sqrt(βᵀ K Λ Kᵀ β).

The barrier condition (Theorem 2) is ``ḣ + λ h >= 0`` with ``ḣ = ∂h/∂b · ḃ`` taken by
CasADi's algorithmic differentiation along the symbolic right-hand side, the half-space held
fixed. Where a square root's argument is zero its derivative is taken as 0.

Risk is allocated by Boole's inequality: ``uniform`` gives every one of the ``M``
constraints ``P_safe / M``; ``tight`` gives each constraint exactly the risk it needs,
``δ_j = Φ(−r_j)`` with the capacity ``r_j`` of :func:`capacity`, and compares the sum with
``P_safe``. :func:`allocate_risk` distributes any remaining budget by water-filling; the same
allocation posed as a convex program (:class:`RiskAllocationProgram`, cvxpy + Clarabel) is
what the tests compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.special import ndtr, ndtri

from ._validation import as_array, as_probability, as_vector
from .dynamics import BeliefDynamics, belief_rhs

__all__ = [
    "risk_quantile",
    "quantile_risk",
    "uniform_risk",
    "state_barrier",
    "control_barrier",
    "barrier_derivative",
    "barrier_condition",
    "capacity",
    "required_risk",
    "allocate_risk",
    "RiskAllocation",
    "RiskAllocationProgram",
    "BIG",
]

#: Stand-in for an unbounded capacity (no risk needed) and its negative (infeasible).
BIG = 1e30


# --------------------------------------------------------------------------- quantiles
def risk_quantile(delta):
    """``c(δ) = Φ⁻¹(1 − δ)``, the number of standard deviations a risk ``δ`` demands.

    Parameters
    ----------
    delta : float or array_like
        Risk in (0, 1).

    Returns
    -------
    float or ndarray
    """
    if np.ndim(delta) == 0:
        return float(-ndtri(as_probability("delta", delta)))
    d = as_array("delta", delta)
    if np.any((d <= 0) | (d >= 1)):
        from .errors import ProbabilityError

        bad = d[(d <= 0) | (d >= 1)][0]
        raise ProbabilityError(f"delta must lie in the open interval (0, 1); got {bad!r}.")
    return -ndtri(d)  # = Φ⁻¹(1 − δ), without the cancellation in 1 − δ


def quantile_risk(c):
    """Inverse of :func:`risk_quantile`: ``δ = Φ(−c)``.

    Parameters
    ----------
    c : float or array_like
        Quantile(s).

    Returns
    -------
    float or ndarray
    """
    return ndtr(-np.asarray(c, dtype=float))


def uniform_risk(p_safe, n_constraints):
    """The paper's allocation ``δ_j = P_safe / M``.

    Parameters
    ----------
    p_safe : float
        Total risk bound in (0, 1).
    n_constraints : int
        Number ``M`` of constraints sharing it.

    Returns
    -------
    float
    """
    p_safe = as_probability("p_safe", p_safe)
    if int(n_constraints) < 1:
        raise ValueError(f"n_constraints must be at least 1; got {n_constraints!r}.")
    return p_safe / int(n_constraints)


# --------------------------------------------------------------------------- symbolic
def safe_sqrt(s):
    """``sqrt(s)`` for ``s > 0`` and 0 otherwise, with derivative 0 (not NaN) at 0."""
    pos = s > 0
    return ca.if_else(pos, ca.sqrt(ca.if_else(pos, s, 1)), 0)


def state_barrier_terms(x, Sigma, Lambda, alpha, gamma):
    """Symbolic margin ``αᵀx̄ − γ`` and spread ``σ = sqrt(αᵀ(Σ+Λ)α)`` of a state half-space."""
    G = Sigma + Lambda
    margin = ca.dot(alpha, x) - gamma
    sigma = safe_sqrt(ca.dot(alpha, ca.mtimes(G, alpha)))
    return margin, sigma


def control_barrier_terms(u, Lambda, K, beta, eta):
    """Symbolic margin ``βᵀǔ − η`` and spread ``sqrt(βᵀKΛKᵀβ)`` of a control face."""
    kb = ca.mtimes(K.T, beta)
    margin = ca.dot(beta, u) - eta
    sigma = safe_sqrt(ca.dot(kb, ca.mtimes(Lambda, kb)))
    return margin, sigma


def _belief_vector(x, S, L):
    return ca.vertcat(x, ca.vec(S), ca.vec(L))


def barrier_rates(margin, sigma, b, bdot):
    """Directional derivatives of ``(margin, σ)`` along ``ḃ`` by forward-mode AD."""
    d = ca.jtimes(ca.vertcat(margin, sigma), b, bdot)
    return d[0], d[1]


class _SymbolicBarriers:
    """CasADi Functions of the barriers of one :class:`BeliefDynamics`, built once."""

    def __init__(self, dynamics):
        s = dynamics.system
        n, m = s.n_states, s.n_controls
        x = ca.SX.sym("x", n)
        S = ca.SX.sym("Sigma", n, n)
        L = ca.SX.sym("Lambda", n, n)
        u = ca.SX.sym("u", m)
        a = ca.SX.sym("alpha", n)
        g = ca.SX.sym("gamma")
        be = ca.SX.sym("beta", m)
        et = ca.SX.sym("eta")
        c = ca.SX.sym("c")
        K = ca.DM(dynamics.K)
        xd, Sd, Ld = belief_rhs(
            ca.DM(s.A), ca.DM(s.B), ca.DM(s.process_noise), K, x, S, L, u
        )
        b, bd = _belief_vector(x, S, L), _belief_vector(xd, Sd, Ld)
        mx, sx = state_barrier_terms(x, S, L, a, g)
        hx = mx - c * sx
        hx_dot = ca.jtimes(hx, b, bd)
        mu, su = control_barrier_terms(u, L, K, be, et)
        hu = mu - c * su
        hu_dot = ca.jtimes(hu, b, bd)
        self.state = ca.Function("state_barrier", [x, S, L, u, a, g, c], [hx, hx_dot])
        self.control = ca.Function("control_barrier", [x, S, L, u, be, et, c], [hu, hu_dot])


def _symbolic(dynamics):
    if not isinstance(dynamics, BeliefDynamics):
        raise TypeError(f"dynamics must be a BeliefDynamics; got {type(dynamics).__name__}.")
    sym = getattr(dynamics, "_barriers", None)
    if sym is None:
        sym = _SymbolicBarriers(dynamics)
        dynamics._barriers = sym
    return sym


# --------------------------------------------------------------------------- numeric
def state_barrier(mean, cov, alpha, gamma, delta):
    """``h = αᵀx̄ − γ − c(δ) sqrt(αᵀΓα)`` for a state half-space ``αᵀx >= γ``.

    Parameters
    ----------
    mean : array_like, shape (n,)
        Mean ``x̄``.
    cov : array_like, shape (n, n)
        Total covariance ``Γ``.
    alpha : array_like, shape (n,)
        Half-space normal.
    gamma : float
        Half-space offset.
    delta : float
        Risk in (0, 1).

    Returns
    -------
    float
    """
    mean = as_vector("mean", mean)
    n = mean.shape[0]
    cov = as_array("cov", cov, shape=(n, n))
    alpha = as_vector("alpha", alpha, size=n)
    s = max(float(alpha @ cov @ alpha), 0.0)
    return float(alpha @ mean - gamma - risk_quantile(delta) * np.sqrt(s))


def control_barrier(u, K, Lambda, beta, eta, delta):
    """``h_u = βᵀǔ − η − c(δ) sqrt(βᵀKΛKᵀβ)`` for a control face ``βᵀu >= η``.

    Parameters
    ----------
    u : array_like, shape (m,)
        Nominal control ``ǔ``.
    K : array_like, shape (m, n)
        Feedback gain.
    Lambda : array_like, shape (n, n)
        Estimate covariance.
    beta : array_like, shape (m,)
        Face normal.
    eta : float
        Face offset.
    delta : float
        Risk in (0, 1).

    Returns
    -------
    float
    """
    u = as_vector("u", u)
    K = as_array("K", K, shape=(u.shape[0], None))
    Lambda = as_array("Lambda", Lambda, shape=(K.shape[1], K.shape[1]))
    beta = as_vector("beta", beta, size=u.shape[0])
    kb = K.T @ beta
    s = max(float(kb @ Lambda @ kb), 0.0)
    return float(beta @ u - eta - risk_quantile(delta) * np.sqrt(s))


def barrier_derivative(dynamics, belief, u, alpha, gamma, delta, kind="state"):
    """``(h, ḣ)`` with ``ḣ = ∂h/∂b · ḃ`` by CasADi's algorithmic differentiation.

    Parameters
    ----------
    dynamics : BeliefDynamics
        Supplies ``ḃ`` (Theorem 1) and, for control faces, the gain ``K``.
    belief : GaussianBelief
        The belief ``b``.
    u : array_like, shape (m,)
        Nominal control.
    alpha : array_like
        Half-space normal: shape (n,) for ``kind="state"``, (m,) for ``kind="control"``.
    gamma : float
        Half-space offset.
    delta : float
        Risk in (0, 1).
    kind : {"state", "control"}
        Which barrier.

    Returns
    -------
    h, hdot : float
    """
    sym = _symbolic(dynamics)
    if kind not in ("state", "control"):
        raise ValueError(f"kind must be 'state' or 'control'; got {kind!r}.")
    fn = sym.state if kind == "state" else sym.control
    c = risk_quantile(delta)
    h, hd = fn(belief.mean, belief.Sigma, belief.Lambda, u, alpha, gamma, c)
    return float(h), float(hd)


def barrier_condition(dynamics, belief, u, alpha, gamma, delta, rate, kind="state"):
    """``ḣ + λ h``: non-negative where the barrier condition of Theorem 2 holds.

    Parameters
    ----------
    dynamics : BeliefDynamics
        The belief model.
    belief : GaussianBelief
        The belief.
    u : array_like, shape (m,)
        Nominal control.
    alpha : array_like
        Half-space normal (state or control, see ``kind``).
    gamma : float
        Half-space offset.
    delta : float
        Risk in (0, 1).
    rate : float
        The barrier rate ``λ > 0``.
    kind : {"state", "control"}
        Which barrier.

    Returns
    -------
    float
    """
    h, hd = barrier_derivative(dynamics, belief, u, alpha, gamma, delta, kind=kind)
    return hd + float(rate) * h


def capacity(margin, sigma, margin_rate, sigma_rate, rate, check="barrier"):
    """The largest quantile ``c`` for which the constraint holds (vectorised).

    ``h >= 0`` needs ``c <= margin / σ``; where ``σ̇ + λσ > 0`` the barrier condition needs
    ``c <= (ṁ + λ m) / (σ̇ + λσ)``, where ``σ̇ + λσ < 0`` it needs ``c >=`` that ratio and
    where it vanishes it needs ``ṁ + λ m >= 0``. Returns ``-BIG`` when no ``c`` works and
    ``BIG`` when every ``c`` does.

    Parameters
    ----------
    margin, sigma, margin_rate, sigma_rate : array_like
        ``m = αᵀx̄ − γ``, ``σ``, and their time derivatives.
    rate : float
        Barrier rate ``λ``.
    check : {"barrier", "dense"}
        ``"dense"`` uses ``h >= 0`` only.

    Returns
    -------
    ndarray
    """
    m, s = np.asarray(margin, float), np.asarray(sigma, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(s > 0, m / np.where(s > 0, s, 1.0), np.where(m >= 0, BIG, -BIG))
        if check == "dense":
            return r1
        num = np.asarray(margin_rate, float) + rate * m
        den = np.asarray(sigma_rate, float) + rate * s
        safe = np.where(den != 0, den, 1.0)
        r2 = np.where(den > 0, num / safe, BIG)
        r = np.minimum(r1, r2)
        ok = np.where(den < 0, r >= num / safe, np.where(den == 0, num >= 0, True))
    return np.where(ok, r, -BIG)


def required_risk(margin, sigma, margin_rate, sigma_rate, rate, check="barrier"):
    """The least risk ``δ = Φ(−r)`` a constraint needs, ``r`` its :func:`capacity`.

    Parameters
    ----------
    margin, sigma, margin_rate, sigma_rate : array_like
        As in :func:`capacity`.
    rate : float
        Barrier rate ``λ``.
    check : {"barrier", "dense"}
        As in :func:`capacity`.

    Returns
    -------
    ndarray
    """
    return quantile_risk(capacity(margin, sigma, margin_rate, sigma_rate, rate, check))


# --------------------------------------------------------------------------- allocation
@dataclass(frozen=True)
class RiskAllocation:
    """The result of :func:`allocate_risk`.

    Attributes
    ----------
    deltas : ndarray
        Risk given to each constraint (each at least its need).
    needs : ndarray
        The least risk each constraint needs.
    p_safe : float
        The total bound.
    feasible : bool
        Whether the needs fit in ``p_safe``.
    """

    deltas: np.ndarray
    needs: np.ndarray
    p_safe: float
    feasible: bool

    @property
    def total_need(self):
        """``Σ_j need_j``."""
        return float(np.sum(self.needs))


def allocate_risk(needs, p_safe):
    """Tight allocation by water-filling.

    When ``Σ need_j <= P_safe`` the budget is shared as ``δ_j = max(need_j, ν)`` with the
    level ``ν`` chosen so that ``Σ δ_j = P_safe``; this maximises ``Σ log δ_j`` (the most
    balanced allocation that meets every need). Otherwise the needs themselves are returned
    with ``feasible=False``.

    Parameters
    ----------
    needs : array_like, shape (M,)
        Least risk of each constraint, in [0, 1].
    p_safe : float
        Total risk bound in (0, 1).

    Returns
    -------
    RiskAllocation
    """
    p_safe = as_probability("p_safe", p_safe)
    w = as_vector("needs", needs)
    if np.any(w < 0) or np.any(w > 1):
        raise ValueError("needs must lie in [0, 1]; got values outside.")
    if w.sum() > p_safe:
        return RiskAllocation(w.copy(), w, p_safe, False)
    srt = np.sort(w)[::-1]
    M = len(w)
    # Level with the k largest needs kept: ν = (P − Σ_{i<k} w_i) / (M − k), valid when
    # ν >= w_(k) and (k == 0 or ν < w_(k−1)).
    head = np.concatenate([[0.0], np.cumsum(srt)])
    nu = None
    for k in range(M):
        level = (p_safe - head[k]) / (M - k)
        if level >= srt[k] and (k == 0 or level < srt[k - 1]):
            nu = level
            break
    if nu is None:  # every need binds (Σ w = P exactly)
        return RiskAllocation(w.copy(), w, p_safe, True)
    return RiskAllocation(np.maximum(w, nu), w, p_safe, True)


class RiskAllocationProgram:
    """Risk allocation as a convex program (cvxpy DPP, solved by Clarabel).

    ``maximise Σ log δ_j  s.t.  δ_j >= need_j,  Σ δ_j <= P_safe``; built once for ``M``
    constraints, re-solved with new needs and budget as parameters.

    Parameters
    ----------
    n_constraints : int
        Number ``M`` of constraints.
    """

    def __init__(self, n_constraints):
        import cvxpy as cp

        M = int(n_constraints)
        if M < 1:
            raise ValueError(f"n_constraints must be at least 1; got {n_constraints!r}.")
        self.delta = cp.Variable(M)
        self.needs = cp.Parameter(M, nonneg=True)
        self.budget = cp.Parameter(nonneg=True)
        self.lower = self.delta >= self.needs
        self.total = cp.sum(self.delta) <= self.budget
        self.problem = cp.Problem(cp.Maximize(cp.sum(cp.log(self.delta))), [self.lower, self.total])
        if not self.problem.is_dpp():  # pragma: no cover - structural guarantee
            raise RuntimeError("risk allocation program is not DPP")

    def solve(self, needs, p_safe):
        """Solve for the given needs and budget.

        Parameters
        ----------
        needs : array_like, shape (M,)
            Least risk of each constraint.
        p_safe : float
            Total bound.

        Returns
        -------
        RiskAllocation
        """
        import cvxpy as cp

        p_safe = as_probability("p_safe", p_safe)
        w = as_vector("needs", needs, size=self.delta.shape[0])
        self.needs.value = w
        self.budget.value = p_safe
        self.problem.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9,
                           tol_feas=1e-9)
        feasible = self.problem.status in ("optimal", "optimal_inaccurate")
        deltas = np.asarray(self.delta.value, float) if feasible else w.copy()
        return RiskAllocation(deltas, w, p_safe, feasible)
