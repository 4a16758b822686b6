"""The numpy reference of the interval check (what the compiled kernel is tested against)
and the certification mathematics: the belief between grid points, the growth bounds and
the certified lower bounds of every constraint over every sub-interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._docs import shared
from .._validation import as_vector
from ..barriers import BIG, capacity, certified_bounds, quantile_risk, required_risk
from ..dynamics import SYSTEM_NOISE, FlowTables, kalman_update
from ._emit import IntervalOutput, _certifiable

__all__ = ["interval_reference", "CertificationFlow", "CertifiedOutput", "certified_reference"]


# --------------------------------------------------------------------------- reference
@shared
def interval_reference(dynamics, constraints, quantiles, mean, Sigma, Lambda, u, substeps=10,
                       barrier_rate=None, risk="uniform", check="barrier", tables=None,
                       R=SYSTEM_NOISE):
    """numpy reference of :class:`IntervalKernel` (closed-form derivatives, no CasADi).

    Vectorised over the grid and over the constraints of each kind; ``ḣ`` is written out by
    hand (``ḣ = αᵀẋ̄ − c αᵀΓ̇α / (2σ)``, :meth:`Constraints.state_terms`) rather than taken by
    AD, so the two implementations check each other.

    Parameters
    ----------
    dynamics : BeliefDynamics or DiscreteBeliefDynamics
        Belief dynamics (system and gain).
    {reference_interval}
    substeps : int
        Grid sub-steps.
    barrier_rate : float, optional
        ``λ``; ``m / Δt`` by default.
    risk : {"uniform", "tight"}
        As in :class:`IntervalKernel`.
    check : {"barrier", "dense", "certified"}
        As in :class:`IntervalKernel`, but the values at the grid points are returned for
        ``"certified"`` as for ``"dense"`` (its bounds: :func:`certified_reference`).
    tables : FlowTables, optional
        As in :class:`IntervalKernel`.
    R : ndarray or None, optional
        The measurement covariance at the interval's end (None: no measurement); the
        system's by default (:meth:`IntervalKernel.set_measurement`).

    Returns
    -------
    IntervalOutput
    """
    check = "dense" if check == "certified" else check
    s, K = dynamics.system, dynamics.K
    lam = substeps / s.dt if barrier_rate is None else float(barrier_rate)
    c = np.asarray(quantiles, dtype=float)
    tab = dynamics.flow_tables(substeps) if tables is None else tables
    x0, S0, L0, u = (np.asarray(v, dtype=float) for v in (mean, Sigma, Lambda, u))
    X, S, L = tab.flow(x0, S0, L0, u)                                 # (N, n), (N, n, n)
    G = S + L
    Xd = X @ s.A.T + s.B @ u
    Acl = s.A - s.B @ K
    Ld = Acl @ L + L @ Acl.T
    Gd = s.A @ S + S @ s.A.T + s.process_noise + Ld
    parts = [constraints.state_terms(X, Xd, G, Gd)]
    if constraints.beta.shape[0]:
        parts.append(constraints.control_terms(u, K, L, Ld))
    marg, sig, dmarg, dsig = (np.concatenate([p[i] for p in parts], axis=1) for i in range(4))
    h = marg - c * sig
    cond = dmarg - c * dsig + lam * h
    cap = rsk = None
    if risk == "tight":
        cap = capacity(marg, sig, dmarg, dsig, lam, check)
        rsk = required_risk(marg, sig, dmarg, dsig, lam, check).sum(axis=1)
    Sp, Lp = kalman_update(s.C, s.R if R is SYSTEM_NOISE else R, S[-1], L[-1])
    return IntervalOutput(h, cond, cap, rsk, X[-1].copy(), Sp, Lp)


@dataclass(frozen=True)
class CertificationFlow:
    """How a belief model's belief evolves between the grid points of one interval.

    The mean and ``Σ`` follow the system (``tables``: ``Φ``, ``Ψ``, ``W`` on the grid). The
    covariance of the estimate's deviation from the nominal is written as ``Λ̃`` in a space of
    its own, with ``Λ̃(0) = J Λ Jᵀ`` and ``Λ̃' = F Λ̃ + Λ̃ Fᵀ``; a state normal ``α`` reads it as
    ``(R_s α)ᵀ Λ̃ (R_s α)``, a control face ``β`` (the feedback's spread) as
    ``(R_c β)ᵀ Λ̃ (R_c β)``. The continuous-time model has ``Λ̃ = Λ``, ``F = A − BK``,
    ``R_c = Kᵀ``; the discrete-time model's held feedback lives in ``[d; v]`` with
    ``F = [[A, B], [0, 0]]``, ``J = [I; −K_d]``.

    Attributes
    ----------
    tables : FlowTables
        The grid and the system's flow on it.
    F : ndarray, shape (k, k)
        Generator of ``Λ̃``.
    E : ndarray, shape (N, k, k)
        ``e^{F τ_j}`` on the grid.
    J : ndarray, shape (k, n)
        ``Λ̃(0) = J Λ Jᵀ``.
    Rs : ndarray, shape (k, n)
        Readout of a state normal.
    Rc : ndarray, shape (k, m)
        Readout of a control normal.
    """

    tables: FlowTables
    F: np.ndarray
    E: np.ndarray
    J: np.ndarray
    Rs: np.ndarray
    Rc: np.ndarray

    def belief(self, mean, Sigma, Lambda, u):
        """The belief on the grid from one at the interval's start under a constant control.

        Parameters
        ----------
        mean, Sigma, Lambda : array_like
            Belief at the interval's start.
        u : array_like, shape (m,)
            Nominal control.

        Returns
        -------
        X : ndarray, shape (N, n)
            Means.
        Sigma : ndarray, shape (N, n, n)
            Estimation covariances.
        Lt : ndarray, shape (N, k, k)
            ``Λ̃``.
        """
        x0, S0, L0, u = (np.asarray(v, dtype=float) for v in (mean, Sigma, Lambda, u))
        X, S, _ = self.tables.flow(x0, S0, np.zeros_like(S0), u)
        Lt = self.E @ (self.J @ L0 @ self.J.T) @ np.swapaxes(self.E, -1, -2)
        return X, S, Lt

    def spreads(self, Sigma, Lt):
        """The total covariance ``Γ = Σ + R_sᵀ Λ̃ R_s`` of the state and the covariance
        ``R_cᵀ Λ̃ R_c`` of the feedback's control, from :meth:`belief`.

        Parameters
        ----------
        Sigma : ndarray, shape (N, n, n)
            ``Σ`` on the grid.
        Lt : ndarray, shape (N, q, q)
            ``Λ̃`` on the grid (the flow's lifted estimate covariance).

        Returns
        -------
        Gamma : ndarray, shape (N, n, n)
        control : ndarray, shape (N, m, m)
        """
        return Sigma + self.Rs.T @ Lt @ self.Rs, self.Rc.T @ Lt @ self.Rc

    def constants(self, system):
        """The growth constants of the check: ``κ1`` and the growth of the fourth derivatives.

        ``κ1 = ∫₀^L e^{μ(Ā)τ} dτ`` over the sub-interval length ``L``, where
        ``μ(X) = λ_max((X + Xᵀ)/2)`` is the logarithmic norm (``|e^{Xτ}|₂ <= e^{μ(X)τ}``) and
        ``Ā = [[A, B], [0, 0]]`` generates the nominal ``[x̄; u]``, so that
        ``e^{Āτ}y₀ − y₀ = Ā ∫₀^τ e^{Ās} ds y₀`` moves by at most ``|Ā y₀| κ1``. A matrix
        ``M(τ) = e^{Xτ} M₀ e^{Xᵀτ}`` has ``‖M(τ)‖_F <= e^{2μ(X)τ}‖M₀‖_F``; ``growth[i]`` is the
        largest of that factor on sub-interval ``i`` for ``X = A`` (``Σ⁽⁴⁾``) and ``X = F``
        (``Λ̃⁽⁴⁾``), both fourth derivatives following such flows from the interval's start.

        Parameters
        ----------
        system : LinearSystem
            The system.

        Returns
        -------
        k1 : float
        growth : ndarray, shape (N − 1, 2)
        """
        n, m = system.n_states, system.n_controls
        Abar = np.zeros((n + m, n + m))
        Abar[:n, :n], Abar[:n, n:] = system.A, system.B
        taus = self.tables.taus
        step = float(taus[1] - taus[0])
        rates = 2 * np.array([_log_norm(system.A), _log_norm(self.F)])
        ends = np.exp(np.outer(taus, rates))                       # (N, 2)
        return _growth(_log_norm(Abar), step), np.maximum(ends[:-1], ends[1:])

    def fourth_derivatives(self, system, Sigma, Lt):
        """``‖Σ⁽⁴⁾‖_F`` and ``‖Λ̃⁽⁴⁾‖_F`` at the interval's start, from its ``Σ`` and ``Λ̃``
        (``Σ' = AΣ + ΣAᵀ + D`` then three more homogeneous Lyapunov steps; ``Λ̃`` four).

        Parameters
        ----------
        system : LinearSystem
            The system.
        Sigma : ndarray, shape (n, n)
            ``Σ`` at the interval's start.
        Lt : ndarray, shape (q, q)
            ``Λ̃`` there.

        Returns
        -------
        ndarray, shape (2,)
        """
        A, F = system.A, self.F
        lyap = lambda X, M: X @ M + M @ X.T  # noqa: E731
        S4 = lyap(A, lyap(A, lyap(A, lyap(A, Sigma) + system.process_noise)))
        L4 = lyap(F, lyap(F, lyap(F, lyap(F, Lt))))
        return np.array([np.linalg.norm(S4), np.linalg.norm(L4)])


def _log_norm(X):
    """``μ₂(X) = λ_max((X + Xᵀ)/2)``."""
    return float(np.linalg.eigvalsh(0.5 * (X + X.T))[-1])


def _growth(rate, length):
    """``∫₀^L e^{rate τ} dτ``."""
    return length if abs(rate * length) < 1e-12 else float(np.expm1(rate * length) / rate)


@dataclass
class CertifiedOutput:
    """The certified lower bounds of one interval (arrays over its ``N − 1`` sub-intervals).

    Attributes
    ----------
    lower : ndarray, shape (N − 1, M)
        A lower bound of ``min h_j`` over each sub-interval (``h_j = αᵀx̄ − γ − c(δ_j)σ``, the
        half-space of the sub-interval's first point held fixed).
    risk : ndarray or None, shape (N − 1,)
        An upper bound of ``Σ_j Φ(−m_j/σ_j)`` over each sub-interval (``risk="tight"``).
    """

    lower: np.ndarray
    risk: np.ndarray | None


@shared
def certified_reference(system, flow, constraints, quantiles, mean, Sigma, Lambda, u,
                        risk="uniform"):
    """numpy version of the certified check of one interval (the proof is in docs/concepts).

    On each sub-interval ``[τ_i, τ_{i+1}]`` one half-space is held fixed (the one the
    constraint takes at the midpoint of the two end means), and with the margin
    ``m = αᵀx̄ − γ`` and the variance ``s = αᵀΓα``, ``h = m − c sqrt(s)`` is bounded from
    below by ``lower(m) − c sqrt(upper(s))`` (:func:`symgbt.barriers.certified_bounds`): each
    from the values at the two ends and a bound of a higher derivative over the sub-interval.
    ``m̈ = α̃ᵀĀ²y`` (``α̃ = [α; 0]``, ``y = [x̄; u]``) moves from its value at ``τ_i`` by at
    most ``|Ā³ᵀα̃| κ1 |y(τ_i)|``. ``s̈`` is known at both ends and its own second derivative,
    ``αᵀΣ⁽⁴⁾α + rᵀΛ̃⁽⁴⁾r``, is at most ``g_A ‖Σ⁽⁴⁾(0)‖_F |α|² + g_F ‖Λ̃⁽⁴⁾(0)‖_F |r|²`` in
    size on the sub-interval (``Σ'`` and ``Λ̃`` follow homogeneous Lyapunov flows, ``g`` their
    growth there; :meth:`CertificationFlow.constants`).

    Parameters
    ----------
    system : LinearSystem
        The system.
    flow : CertificationFlow
        The model's belief between grid points.
    {reference_interval}
    risk : {"uniform", "tight"}
        ``"tight"`` adds the bound of the total needed risk per sub-interval.

    Returns
    -------
    CertifiedOutput
    """
    A, B, D = system.A, system.B, system.process_noise
    tab = flow.tables
    L = float(tab.taus[1] - tab.taus[0])
    k1, growth = flow.constants(system)
    c = _certifiable(as_vector("quantiles", quantiles, size=constraints.n_constraints))
    u = np.asarray(u, dtype=float)
    X, S, Lt = flow.belief(mean, Sigma, Lambda, u)
    Xd = X @ A.T + B @ u
    Xdd = Xd @ A.T
    ynorm = np.sqrt(np.sum(X * X, axis=1) + u @ u)
    lyap = lambda F, M: F @ M + M @ F.T  # noqa: E731
    F = flow.F
    Sdd = lyap(A, A @ S + S @ A.T + D)
    Ltdd = lyap(F, lyap(F, Lt))
    fourth = growth * flow.fourth_derivatives(system, S[0], Lt[0])         # (N-1, 2)
    A3 = A @ A @ A
    M3 = np.vstack([A3.T, (A @ A @ B).T])                        # Ā³ᵀ [α; 0] = M3 α
    # state constraints: the half-space of each sub-interval's first point
    alpha, gamma, inside, im = constraints.state_halfspaces(0.5 * (X[:-1] + X[1:]))
    r = alpha @ flow.Rs.T                                                  # (N-1, Ms, k)

    def quad(v, M):       # vᵀ M v for v (N-1, K, dim) and M (N-1, dim, dim)
        return np.einsum("Nkd,Nde,Nke->Nk", v, M, v)

    def spread(v, w, Ms, Ml, shift):
        """``vᵀ Ms v + wᵀ Ml w`` at grid points ``i + shift`` for the normals of
        sub-interval ``i``."""
        i = slice(shift, len(X) - 1 + shift)
        return quad(v, Ms[i]) + quad(w, Ml[i])

    ma = np.einsum("Nkn,Nn->Nk", alpha, X[:-1]) - gamma
    mb = np.einsum("Nkn,Nn->Nk", alpha, X[1:]) - gamma
    mdd = np.einsum("Nkn,Nn->Nk", alpha, Xdd[:-1])
    var_m = np.linalg.norm(alpha @ M3.T, axis=-1) * k1 * ynorm[:-1, None]
    s4 = (fourth[:, :1] * np.sum(alpha * alpha, axis=-1)
          + fourth[:, 1:] * np.sum(r * r, axis=-1))
    state = certified_bounds(ma, mb, mdd + var_m, spread(alpha, r, S, Lt, 0),
                             spread(alpha, r, S, Lt, 1), spread(alpha, r, Sdd, Ltdd, 0),
                             spread(alpha, r, Sdd, Ltdd, 1), 0.0, s4,
                             c[: constraints.n_state], L)
    lo_x = np.where(inside, im, state[0])
    # control faces: a constant margin and the feedback's spread
    beta, eta = constraints.beta, constraints.eta
    N1 = len(X) - 1
    if beta.shape[0]:
        rc = np.broadcast_to(beta @ flow.Rc.T, (N1, beta.shape[0], flow.F.shape[0]))
        mu = np.broadcast_to(beta @ u - eta, (N1, beta.shape[0]))
        ctrl = certified_bounds(mu, mu, 0.0, quad(rc, Lt[:-1]), quad(rc, Lt[1:]),
                                quad(rc, Ltdd[:-1]), quad(rc, Ltdd[1:]), 0.0,
                                fourth[:, 1:] * np.sum(rc * rc, axis=-1),
                                c[constraints.n_state:], L)
        lo_u = ctrl[0]
    else:
        lo_u = np.zeros((N1, 0))
    lower = np.concatenate([lo_x, lo_u], axis=1)
    total = None
    if risk == "tight":
        cap = np.concatenate([np.where(inside, -BIG, state[1]),
                              ctrl[1] if beta.shape[0] else np.zeros((N1, 0))], axis=1)
        total = quantile_risk(cap).sum(axis=1)
    return CertifiedOutput(lower, total)
