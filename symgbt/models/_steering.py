"""The steering of the LTI models: least-squares controls toward a sample, clipped into the
control set tightened by the feedback's spread, and RRBT's exact connections."""

from __future__ import annotations

import numpy as np
from scipy.linalg import block_diag
from scipy.optimize import linprog

from .._docs import shared
from .._linalg import flow_powers
from .._memo import ContentMemo
from ..barriers import risk_quantile
from ..errors import InfeasibleControlError
from ..geometry import Box

__all__ = ["LeastSquaresSteering", "control_spread", "require_control_room"]


#: The steering's tables by the content that decides them (``F``, ``H``, the sampled
#: coordinates, the edge length): the same for every start of one system.
_TABLES = ContentMemo(32)


def _powers(F, H, idx, max_steps):
    """``F^k`` and the sampled rows of ``F^k`` and of ``Ψ_k = Σ F^i H`` with the latter's
    pseudo-inverses, for ``k = 0 .. max_steps``, and the exact connections' ``M_k`` (the full
    state after ``k`` intervals of one control each is ``F^k x + M_k [u_0; …; u_{k−1}]``,
    ``M_k = [F^{k−1} H, …, F H, H]``) with theirs."""
    n, m = H.shape
    PhiK, Mk = flow_powers(F, H, max_steps)
    PsiK = [np.zeros((n, m))]
    for _ in range(max_steps):
        PsiK.append(F @ PsiK[-1] + H)
    PsiKs = [P[idx] for P in PsiK]
    Mk_pinv = [None] + [np.linalg.pinv(M) for M in Mk[1:]]
    return ([P[idx] for P in PhiK], [np.ascontiguousarray(P.T) for P in PsiKs],
            [np.linalg.pinv(P) if k else None for k, P in enumerate(PsiKs)], PhiK, Mk, Mk_pinv)


class LeastSquaresSteering:
    """The steering of one search for an LTI model (see the module docstring).

    Parameters
    ----------
    model : ContinuousLTI or DiscreteLTI
        The model.
    max_steps : int
        Most measurement intervals of one edge.

    Attributes
    ----------
    reach : float
        The largest distance, in the sampled coordinates, that the mean moves in one edge
        of ``max_steps`` intervals under a control of the (tightened) control set.
    adds_control : bool
        Whether the planners add the least-squares control to the drawn candidates unless
        told (``steer=None``): yes, it is the exact answer for the linear dynamics.
    """

    adds_control = True

    def __init__(self, model, max_steps):
        p, s = model.problem, model.system
        idx = p.sample_indices
        F, H = s.discretize()[:2]
        key = ContentMemo.key(F, H, np.asarray(idx), int(max_steps))
        tables = _TABLES.get(key) or _TABLES.put(key, _powers(F, H, idx, max_steps))
        self._PhiK, self._PsiKT, self._pinv, PhiK, self._Mk, self._Mk_pinv = tables
        # The steering box: U tightened by the largest spread of the control, the transient
        # from the start included.
        U = p.control_bounds
        Hn, gn = U.unit_faces
        sensors = model._sensors()
        sig = np.zeros(len(gn)) if not sensors else np.min(
            [control_spread(U, model.gains[g], model.steady_state(start=p.start, R=R, gain=g)
                            ["Lambda_transient"])
             for R in sensors for g in range(model.n_gains)], axis=0)
        c = p.quantiles[~p.state_columns]
        self._U_H, self._U_g_tight, self._U_g = Hn, gn - c * sig, gn
        self._box = isinstance(U, Box)
        if self._box:
            d = U.dim
            self._lo = U.lo + (c * sig)[d:]
            self._hi = U.hi - (c * sig)[:d]
            corners = np.array(np.meshgrid(*zip(self._lo, self._hi))).reshape(d, -1).T
        else:  # vertices for small control sets, else support points along the axes (LPs)
            corners = U.vertices() if U.dim <= 3 else _axis_supports(U)
        self.reach = float(np.max(np.linalg.norm(corners @ self._PsiKT[max_steps], axis=1)))
        self._Fk = PhiK
        self.m = s.n_controls
        self.max_steps = max_steps
        self._screens = None            # connect's tables over every k, on its first call

    @shared
    def connect(self, mean, target):
        """The controls that bring the mean exactly to ``target`` in the fewest intervals.

        For ``k = 1 .. max_steps``, the least-norm sequence of one control per interval that
        ends at ``target`` (all states, not only the sampled ones), taken at the first ``k``
        where it reaches ``target`` (to 1e-9 of the distance) and every control lies in the
        tightened ``U`` (where the control chance constraints can hold). The edges of
        RRBT's graph (:class:`~symgbt.planners.RRBT`) are made by it.

        {connect}
        """
        tol = 1e-9 * max(1.0, float(np.abs(target - mean).max()))
        first = self._screen(mean, target, tol)
        if first is None:
            return None
        for k in range(first, self.max_steps + 1):
            r = target - self._Fk[k] @ mean
            u = self._Mk_pinv[k] @ r
            if np.abs(self._Mk[k] @ u - r).max() > tol:
                continue
            U = u.reshape(k, self.m)
            if self._box:
                if np.all(U >= self._lo) and np.all(U <= self._hi):
                    return U
            elif np.all(U @ self._U_H.T <= self._U_g_tight):
                return U
        return None

    def _screen(self, mean, target, tol):
        """The fewest intervals :meth:`connect` may join in, all at once: every ``k`` by one
        batch of products, each test loosened by far more than the batch's rounding can
        differ from :meth:`connect`'s own (``1e-9`` of the magnitudes involved), so that no
        ``k`` it would take is skipped; None where no ``k`` can be."""
        if self._screens is None:
            self._screens = _screen_tables(self._Fk, self._Mk, self._Mk_pinv, self.max_steps,
                                           self.m)
            if self._box:                        # the tightened box, every k's controls
                rows = self._screens[4].shape[0] // self.m
                self._screen_box = np.tile(self._lo, rows), np.tile(self._hi, rows)
        I, F, absF, Q, P, S, In, Qn, r_starts, u_starts = self._screens
        r = I @ target - F @ mean                             # every k's (K n,), stacked
        scale = In @ (np.abs(r) + absF @ np.abs(mean))       # (K,): the magnitudes
        ok = np.logical_and.reduceat(np.abs(Q @ r) <= In.T @ (tol + 1e-9 * Qn * scale),
                                     r_starts)               # reaches the target
        u = P @ r                                            # every k's controls, stacked
        slack = 1e-9 * (S @ scale) + 1e-300
        if self._box:
            lo, hi = self._screen_box
            fits = (u >= lo - slack) & (u <= hi + slack)
        else:
            V, sl = u.reshape(-1, self.m), slack.reshape(-1, self.m)
            fits = np.repeat((V @ self._U_H.T <= self._U_g_tight + sl @ np.abs(
                self._U_H).T).all(axis=1), self.m)
        ok &= np.logical_and.reduceat(fits, u_starts)
        return int(np.argmax(ok)) + 1 if ok.any() else None

    def __call__(self, mean, key, k, candidates, n_candidates, steer):
        """The nominal control of an edge: the candidate whose mean ends nearest the sample.

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the edge's start.
        key : ndarray, shape (ns,)
            The sample, on the sampled coordinates.
        k : int
            Intervals of the edge.
        candidates : ndarray, shape (n_candidates + 1, m)
            Controls drawn in the bounding box of ``U``; the last row is scratch space for
            the steering control.
        n_candidates : int
            How many of the rows are drawn candidates.
        steer : bool
            Whether to add the least-squares steering control.

        Returns
        -------
        ndarray, shape (m,) or None
            None when no candidate lies in ``U``.
        """
        nc = n_candidates
        cands = candidates
        r = key - self._PhiK[k] @ mean                    # what the control must add
        if steer:
            u = cands[nc]
            np.dot(self._pinv[k], r, out=u)
            if self._box:
                np.minimum(np.maximum(u, self._lo, out=u), self._hi, out=u)
                cands = cands if nc else cands[nc:]
            else:
                ok = (self._U_H @ u <= self._U_g_tight).all()
                cands = cands if ok else cands[:nc]
        else:
            cands = cands[:nc]
        if not self._box:
            cands = cands[(cands @ self._U_H.T <= self._U_g).all(axis=1)]
            if len(cands) == 0:
                return None
        if len(cands) == 1:
            return cands[0]
        diff = cands @ self._PsiKT[k] - r
        diff *= diff
        d2 = diff[:, 0]              # the squared distances, summed column by column: the
        for j in range(1, diff.shape[1]):   # rounding of numpy's row sums for m < 8
            d2 = d2 + diff[:, j]
        return cands[int(d2.argmin())]


def _screen_tables(PhiK, Mk, Mk_pinv, K, m):
    """:meth:`LeastSquaresSteering._screen`'s tables for ``k = 1 .. K``, every ``k``'s
    vectors stacked: ``[I; …; I]``, ``[F; …; F^K]`` and its absolute values, the residual
    maps ``M_k M_k⁺ − I`` and the least-norm maps ``M_k⁺`` block-diagonal, the least-norm
    maps' absolute row sums by ``k``, the sums over each ``k``'s states, a bound of the
    residuals' rounding growth, and where each ``k`` starts in the stacked residuals and
    controls."""
    n = PhiK[0].shape[0]
    ks = range(1, K + 1)
    F = np.concatenate(PhiK[1:K + 1])
    Q = block_diag(*[Mk[k] @ Mk_pinv[k] - np.eye(n) for k in ks])
    P = block_diag(*[Mk_pinv[k] for k in ks])                      # (m K(K+1)/2, K n)
    In = np.kron(np.eye(K), np.ones((1, n)))                        # (K, K n)
    S = block_diag(*[np.abs(Mk_pinv[k]).sum(axis=1, keepdims=True) for k in ks])
    Qn = np.array([float((np.abs(Mk[k]) @ np.abs(Mk_pinv[k])).sum(axis=1).max()) + 1.0
                   for k in ks])
    u_starts = m * np.concatenate([[0], np.cumsum(np.arange(1, K))])
    return (np.tile(np.eye(n), (K, 1)), F, np.abs(F), Q, P, S, In, Qn, n * np.arange(K),
            u_starts)


def _axis_supports(polytope):
    """Points of the polytope farthest along ±e_i (one LP each)."""
    d = polytope.dim
    Hn, gn = polytope.unit_faces
    out = []
    for i in range(d):
        for sgn in (1.0, -1.0):
            obj = np.zeros(d)
            obj[i] = -sgn
            out.append(linprog(obj, A_ub=Hn, b_ub=gn, bounds=[(None, None)] * d,
                               method="highs").x)
    return np.array(out)


def control_spread(control_bounds, K, Lambda):
    """Largest spread ``max_t sqrt(βⱼᵀKΛ(t)Kᵀβⱼ)`` of the feedback along each face of ``U``.

    Parameters
    ----------
    control_bounds : Polytope
        The control set ``U``.
    K : ndarray, shape (m, n)
        The feedback gain.
    Lambda : ndarray, shape (N, n, n)
        Estimate covariances over time.

    Returns
    -------
    ndarray, shape (faces,)
    """
    kb = control_bounds.unit_faces[0] @ K                              # rows βᵀK (sign-free)
    s2 = np.einsum("kn,Nnm,km->Nk", kb, Lambda, kb)
    return np.sqrt(np.maximum(s2, 0.0)).max(axis=0)


def require_control_room(problem, settings, spread, how, remedy):
    """Raise unless some nominal control keeps every face of ``U`` with its risk when the
    feedback spreads the control by ``spread`` along the faces: the tightened set
    ``{ǔ : βⱼᵀǔ ≥ ηⱼ + c(δⱼ)σⱼ}`` must not be empty (a linear program).

    Parameters
    ----------
    problem : Problem
        The problem (``U``, ``P_safe``, the uniform quantiles).
    settings : CheckSettings
        Its check settings (the risk allocation).
    spread : ndarray, shape (faces,)
        ``σⱼ`` along each face.
    how : str
        Where the spread comes from, for the message.
    remedy : str
        What to change besides ``control_bounds`` and ``p_safe``, for the message.

    Raises
    ------
    InfeasibleControlError
        When the tightened set is empty.
    """
    Hn, gn = problem.control_bounds.unit_faces
    if settings.risk == "uniform":
        c = problem.quantiles[~problem.state_columns]
    else:
        c = np.full(len(gn), risk_quantile(problem.p_safe / len(gn)))
    res = linprog(np.zeros(Hn.shape[1]), A_ub=Hn, b_ub=gn - c * spread,
                  bounds=[(None, None)] * Hn.shape[1], method="highs")
    if res.status == 2:
        raise InfeasibleControlError(
            f"control_bounds must leave room for the feedback's spread: {how} spreads by "
            f"σ = {np.array2string(spread, precision=3)} along the faces, and with "
            f"c(δ) = {c.max():.3g} no nominal control keeps every face (the tightened set is "
            f"empty). Widen control_bounds, raise p_safe or {remedy}.", "control_bounds")
