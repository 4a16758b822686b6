"""Belief barrier functions for state and control constraints, and risk allocation.

For a safe half-space ``{x : αᵀx >= γ}`` with risk ``δ`` the state barrier is

    h = αᵀx̄ − γ − c(δ) σ,   σ = sqrt(αᵀ Γ α),   c(δ) = Φ⁻¹(1 − δ) = √2 erfinv(1 − 2δ),

and for a control face ``{u : βᵀu >= η}``

    h_u = βᵀǔ − η − c(δ) sqrt(βᵀ K Λ Kᵀ β).

The barrier condition (Theorem 2) is ``ḣ + λ h >= 0`` with ``ḣ = ∂h/∂b · ḃ`` taken by
CasADi's algorithmic differentiation along the belief's time derivative ``ḃ``, the half-space
held fixed. :func:`barrier_functions` builds that derivative once, as CasADi Functions of
the margin ``αᵀx̄ − γ``, the spread ``σ`` and their rates; the compiled interval kernel is
made of them. Where a square root's argument is zero its derivative is taken as 0.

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
from .errors import ArgumentError, ProbabilityError

__all__ = [
    "risk_quantile",
    "quantile_risk",
    "uniform_risk",
    "state_barrier",
    "control_barrier",
    "barrier_functions",
    "capacity",
    "chord_lower",
    "certified_bounds",
    "required_risk",
    "allocate_risk",
    "RiskAllocation",
    "RiskAllocationProgram",
    "BIG",
    "RISKS",
    "CHECKS",
]

#: Stand-in for an unbounded capacity (no risk needed) and its negative (infeasible).
BIG = 1e30
#: The risk allocations: ``P_safe / M`` per constraint, or each constraint's need, summed.
RISKS = ("uniform", "tight")
#: The checks: ``h ≥ 0`` and the barrier condition at every grid point, ``h ≥ 0`` only, or a
#: certified lower bound of ``h`` over every sub-interval (every instant).
CHECKS = ("barrier", "dense", "certified")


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
        bad = d[(d <= 0) | (d >= 1)][0]
        raise ProbabilityError(f"delta must lie in the open interval (0, 1); got {bad!r}.",
                               "delta")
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
        raise ArgumentError(f"n_constraints must be at least 1; got {n_constraints!r}.",
                            "n_constraints")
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


def barrier_rates(margin, sigma, b, bdot):
    """Directional derivatives of ``(margin, σ)`` along ``ḃ`` by forward-mode AD."""
    d = ca.jtimes(ca.vertcat(margin, sigma), b, bdot)
    return d[0], d[1]


_FUNCTIONS = {}


def barrier_functions(n_states, n_controls):
    """The symbolic barrier terms and their rates along the belief flow, built once per size.

    ``state(x, Sigma, Lambda, bdot, alpha, gamma) -> (margin, sigma, dmargin, dsigma)`` for a
    state half-space ``αᵀx ≥ γ`` and ``control(x, Sigma, Lambda, bdot, u, K, beta, eta)`` for
    a control face ``βᵀu ≥ η``; ``bdot`` is the time derivative of the belief
    ``(x, vec Σ, vec Λ)``, and the rates are ``∂(·)/∂b · ḃ`` by CasADi's forward-mode AD
    (:func:`casadi.jtimes`). Then ``h = margin − c σ`` and ``ḣ = dmargin − c dsigma``. The
    compiled interval kernel evaluates these Functions at every grid point.

    Parameters
    ----------
    n_states, n_controls : int
        Dimensions ``n`` and ``m``.

    Returns
    -------
    state, control : casadi.Function
    """
    key = (int(n_states), int(n_controls))
    if key not in _FUNCTIONS:
        n, m = key
        x = ca.SX.sym("x", n)
        S = ca.SX.sym("Sigma", n, n)
        L = ca.SX.sym("Lambda", n, n)
        b = ca.vertcat(x, ca.vec(S), ca.vec(L))
        bdot = ca.SX.sym("bdot", b.shape[0])
        a, g = ca.SX.sym("alpha", n), ca.SX.sym("gamma")
        ms, ss = state_barrier_terms(x, S, L, a, g)
        state = ca.Function("state_terms", [x, S, L, bdot, a, g],
                            [ms, ss, *barrier_rates(ms, ss, b, bdot)],
                            ["x", "Sigma", "Lambda", "bdot", "alpha", "gamma"],
                            ["margin", "sigma", "dmargin", "dsigma"])
        u, K = ca.SX.sym("u", m), ca.SX.sym("K", m, n)
        be, et = ca.SX.sym("beta", m), ca.SX.sym("eta")
        mu, su = control_barrier_terms(u, L, K, be, et)
        control = ca.Function("control_terms", [x, S, L, bdot, u, K, be, et],
                              [mu, su, *barrier_rates(mu, su, b, bdot)],
                              ["x", "Sigma", "Lambda", "bdot", "u", "K", "beta", "eta"],
                              ["margin", "sigma", "dmargin", "dsigma"])
        _FUNCTIONS[key] = (state, control)
    return _FUNCTIONS[key]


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


def capacity(margin, sigma, margin_rate, sigma_rate, rate, check="barrier"):
    """The largest quantile ``c`` for which the constraint holds (vectorised).

    ``h >= 0`` needs ``c <= margin / σ``; where ``σ̇ + λσ > 0`` the barrier condition needs
    ``c <= (ṁ + λ m) / (σ̇ + λσ)``, where ``σ̇ + λσ < 0`` it needs ``c >=`` that ratio and
    where it vanishes it needs ``ṁ + λ m >= 0``. Returns ``-BIG`` when no ``c`` works and
    ``BIG`` when every ``c`` does.

    The same expression serves NumPy arrays and CasADi symbols (the compiled kernel's
    ``risk="tight"`` outputs are built from it).

    Parameters
    ----------
    margin, sigma, margin_rate, sigma_rate : array_like or casadi.SX
        ``m = αᵀx̄ − γ``, ``σ``, and their time derivatives.
    rate : float or casadi.SX
        Barrier rate ``λ``.
    check : {"barrier", "dense"}
        ``"dense"`` uses ``h >= 0`` only.

    Returns
    -------
    ndarray or casadi.SX
    """
    symbolic = isinstance(margin, ca.SX)
    if symbolic:
        where, fmin = ca.if_else, ca.fmin
        m, s = margin, sigma
        num = margin_rate + rate * m
        den = sigma_rate + rate * s
    else:
        where, fmin = np.where, np.minimum
        m, s = np.asarray(margin, float), np.asarray(sigma, float)
        num = np.asarray(margin_rate, float) + rate * m
        den = np.asarray(sigma_rate, float) + rate * s
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = where(s > 0, m / where(s > 0, s, 1.0), where(m >= 0, BIG, -BIG))
        if check == "dense":
            return r1
        safe = where(den != 0, den, 1.0)
        r = fmin(r1, where(den > 0, num / safe, BIG))
        ok = where(den < 0, r >= num / safe, where(den == 0, num >= 0, True))
        return where(ok, r, -BIG)


def chord_lower(fa, fb, curvature, length):
    """A lower bound of ``min f`` on ``[0, L]`` when ``f'' <= K``: the chord minus ``K L²/8``.

    ``g = f − chord`` vanishes at both ends and ``g − K τ(τ − L)/2`` is concave, hence
    non-negative: ``f(τ) >= chord(τ) − K τ(L − τ)/2 >= min(f(0), f(L)) − max(K, 0) L²/8``. (A
    concave ``f``, ``K <= 0``, takes its minimum at an end.) Works on NumPy arrays and CasADi
    symbols.

    Parameters
    ----------
    fa, fb : array_like or casadi.SX
        ``f(0)`` and ``f(L)``.
    curvature : array_like or casadi.SX
        ``K``, an upper bound of ``f''`` on the interval.
    length : float or casadi.SX
        ``L``.

    Returns
    -------
    ndarray or casadi.SX
    """
    symbolic = any(isinstance(v, ca.SX) for v in (fa, fb, curvature, length))
    fmin, fmax = (ca.fmin, ca.fmax) if symbolic else (np.minimum, np.maximum)
    return fmin(fa, fb) - fmax(curvature, 0.0) * (length * length / 8.0)


def certified_bounds(ma, mb, m_curv, sa, sb, s2a, s2b, s4, s4_var, c, length):
    """Certified lower bounds of ``h = m − c sqrt(s)`` and of ``m / sqrt(s)`` over ``[0, L]``.

    From the margin ``m`` and the variance ``s`` at both ends, an upper bound ``m_curv`` of
    ``m''`` on the interval, ``s''`` at both ends and the range ``s4 ± s4_var`` of the fourth
    derivative of ``s`` on the interval, by :func:`chord_lower` twice: first ``s''`` is
    bounded on the interval (from its ends and the fourth derivative), then ``s`` (from its
    ends and that bound of ``s''``), so ``lower(s) <= s <= upper(s)``; with
    ``m >= lower(m)``, ``h >= lower(m) − c sqrt(upper(s))`` for ``c >= 0`` (every risk at
    most 1/2, which a problem's allocation always is: it has at least four constraints). The
    capacity ``m / sqrt(s)`` (what the tight allocation needs) is bounded by ``lower(m)``
    over the largest (``lower(m) >= 0``) or least (``lower(m) < 0``) variance. Works on NumPy
    arrays and CasADi symbols.

    Parameters
    ----------
    ma, mb : array_like or casadi.SX
        ``m`` at both ends.
    m_curv : array_like or casadi.SX
        An upper bound of ``m''`` on the interval.
    sa, sb : array_like or casadi.SX
        ``s`` at both ends.
    s2a, s2b : array_like or casadi.SX
        ``s''`` at both ends.
    s4, s4_var : array_like or casadi.SX
        The fourth derivative of ``s`` lies in ``[s4 − s4_var, s4 + s4_var]`` on the interval.
    c : array_like or casadi.SX
        The quantile ``c(δ) >= 0``.
    length : float or casadi.SX
        ``L``.

    Returns
    -------
    lower, capacity : ndarray or casadi.SX
    """
    symbolic = any(isinstance(v, ca.SX) for v in (ma, sa, c, length))
    sel, fmax, sqrt = (ca.if_else, ca.fmax, ca.sqrt) if symbolic \
        else (np.where, np.maximum, np.sqrt)
    m_lo = chord_lower(ma, mb, m_curv, length)
    s2_lo = chord_lower(s2a, s2b, s4 + s4_var, length)
    s_hi = -chord_lower(-sa, -sb, -s2_lo, length)
    lower = m_lo - c * sqrt(fmax(s_hi, 0.0))
    s2_hi = -chord_lower(-s2a, -s2b, s4_var - s4, length)
    s_lo = chord_lower(sa, sb, s2_hi, length)
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = sel(m_lo >= 0,
                  sel(s_hi > 0, m_lo / sqrt(sel(s_hi > 0, s_hi, 1.0)), BIG),
                  sel(s_lo > 0, m_lo / sqrt(sel(s_lo > 0, s_lo, 1.0)), -BIG))
    return lower, cap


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
        raise ArgumentError(f"needs must lie in [0, 1]; got {w[(w < 0) | (w > 1)][0]!r}.",
                            "needs")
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
            raise ArgumentError(f"n_constraints must be at least 1; got {n_constraints!r}.",
                                "n_constraints")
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
