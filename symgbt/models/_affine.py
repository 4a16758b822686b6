"""The expected belief of a plan as an affine function of its controls (what convex
refinement programs over; :meth:`BeliefModel.affine_belief` builds it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._docs import shared

__all__ = ["AffineBelief"]


@dataclass(frozen=True)
class AffineBelief:
    """The expected belief of a ``k``-interval plan as an affine function of its controls:
    exact for an LTI model, the linearisation about the plan it was built at for a nonlinear
    robot (valid near it; the model's own check accepts or rejects every candidate).

    The interval means follow ``x_{i+1} = Φ_i x_i + Ψ_i u_i + φ_i`` from ``x_0``; inside
    interval ``i`` the mean at check point ``j`` is ``Φ_ij x_i + Ψ_ij u_i + φ_ij`` (what the
    model's check evaluates there) and its rate ``A_ij x_i + B_ij u_i + a_ij``; the dense grid
    of the path length likewise. The covariances are held: they do not depend on the
    controls of an LTI model, and are those of the linearisation point otherwise. What
    :func:`symgbt.refine` poses its convex programs on.

    Attributes
    ----------
    start : ndarray, shape (n,)
        ``x_0``.
    Phi, Psi, offset : ndarray, shape (k, n, n), (k, n, m), (k, n)
        Each whole interval.
    Phi_j, Psi_j, offset_j : ndarray, shape (k, P, n, n), (k, P, n, m), (k, P, n)
        The ``P`` check points of each interval.
    rate_x, rate_u, rate_offset : ndarray or None
        The mean's rate at the check points, shaped as ``Phi_j, Psi_j, offset_j`` (None
        without the barrier condition).
    Gamma : ndarray, shape (k, P, n, n)
        ``Σ + Λ`` at every check point (state constraints).
    Gamma_rate : ndarray or None, shape (k, P, n, n)
        Its time derivative, when the check has the barrier condition.
    control_points : ndarray of int
        The check points where the control faces are checked.
    control_cov : ndarray, shape (k, Pc, m, m)
        ``K Λ Kᵀ`` there, the covariance of the feedback's control.
    control_rate : ndarray or None, shape (k, Pc, m, m)
        Its time derivative (barrier condition).
    rate : float or None
        The barrier rate ``λ``, None for a check of ``h ≥ 0`` only.
    dense_Phi, dense_Psi, dense_offset : ndarray, shape (k, S, n, n), (k, S, n, m), (k, S, n)
        The dense grid of each interval (the path length).
    Gamma_end : ndarray, shape (n, n)
        ``Σ + Λ`` at the plan's end (the goal test).
    straight : bool
        Whether the nominal position moves on a straight line within every interval (its
        length is then ``|Ψ_i u_i|`` on the position rows).
    exact : bool
        Whether the map is exact for every control (an LTI model) rather than a
        linearisation; shortcuts, which move windows of a plan far from it, need it.
    """

    start: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray
    offset: np.ndarray
    Phi_j: np.ndarray
    Psi_j: np.ndarray
    offset_j: np.ndarray
    rate_x: np.ndarray | None
    rate_u: np.ndarray | None
    rate_offset: np.ndarray | None
    Gamma: np.ndarray
    Gamma_rate: np.ndarray | None
    control_points: np.ndarray
    control_cov: np.ndarray
    control_rate: np.ndarray | None
    rate: float | None
    dense_Phi: np.ndarray
    dense_Psi: np.ndarray
    dense_offset: np.ndarray
    Gamma_end: np.ndarray
    straight: bool = False
    exact: bool = True

    @classmethod
    def invariant(cls, start, Phi_j, Psi_j, dense_Phi, dense_Psi, A, B, k, **covariances):
        """The map of an LTI model, the same in every interval (broadcast views).

        Parameters
        ----------
        start : ndarray, shape (n,)
            ``x_0``.
        Phi_j, Psi_j : ndarray, shape (P, n, n), (P, n, m)
            The check points of one interval (the last is its end).
        dense_Phi, dense_Psi : ndarray, shape (S, n, n), (S, n, m)
            Its dense grid.
        A, B : ndarray
            The system (the mean's rate ``A x + B u``).
        k : int
            Intervals.
        **covariances
            ``Gamma, Gamma_rate, control_points, control_cov, control_rate, rate,
            Gamma_end``.

        Returns
        -------
        AffineBelief
        """
        n = A.shape[0]
        tile = lambda M: np.broadcast_to(M, (k,) + M.shape)  # noqa: E731
        zeros = lambda P: np.broadcast_to(np.zeros(n), (k, P, n))  # noqa: E731
        P = Phi_j.shape[0]
        barrier = covariances["rate"] is not None
        return cls(start, tile(Phi_j[-1]), tile(Psi_j[-1]), np.broadcast_to(np.zeros(n), (k, n)),
                   tile(Phi_j), tile(Psi_j), zeros(P),
                   tile(A @ Phi_j) if barrier else None,
                   tile(A @ Psi_j + B) if barrier else None, zeros(P) if barrier else None,
                   dense_Phi=tile(dense_Phi), dense_Psi=tile(dense_Psi),
                   dense_offset=zeros(dense_Phi.shape[0]), straight=not np.any(A),
                   exact=True, **covariances)

    @property
    def n_intervals(self):
        """``k``."""
        return self.Gamma.shape[0]

    @shared
    def means(self, controls):
        """The interval means ``x_0 .. x_k`` under ``controls``.

        {controls}

        Returns
        -------
        ndarray, shape (k + 1, n)
        """
        X = [self.start]
        for Phi, Psi, c, u in zip(self.Phi, self.Psi, self.offset, controls):
            X.append(Phi @ X[-1] + Psi @ u + c)
        return np.array(X)

    @shared
    def points(self, X, controls):
        """The means at every check point, row ``j k + i`` (point ``j`` of interval ``i``).

        {at_points}
        """
        return _at_points(self.Phi_j, self.Psi_j, self.offset_j, X, controls)

    @shared
    def point_rates(self, X, controls):
        """The mean's rate at every check point (rows as :meth:`points`).

        {at_points}
        """
        return _at_points(self.rate_x, self.rate_u, self.rate_offset, X, controls)


def _at_points(Mx, Mu, M0, X, controls):
    """``Mx_ij x_i + Mu_ij u_i + M0_ij`` in rows ``j k + i``."""
    V = (np.einsum("kjab,kb->jka", Mx, X[:-1]) + np.einsum("kjab,kb->jka", Mu, controls)
         + M0.transpose(1, 0, 2))
    return V.reshape(-1, V.shape[2])
