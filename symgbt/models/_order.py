"""How the planners compare beliefs: the Wasserstein-2 metric of their nearest neighbour
and the Loewner order of their dominance (the belief model's defaults)."""

from __future__ import annotations

import numpy as np

from .._docs import shared
from .._linalg import sqrt_psd, wrap_angle
from ..belief import bures2
from ..kernels.small import compiled_loewner, compiled_nearest_turn

__all__ = ["BeliefMetric", "loewner_orders"]


class BeliefMetric:
    """Wasserstein-2 between a node's belief ``N(x̄, Σ + Λ)`` and the sample ``N(s, S_s)`` on
    the sampled coordinates, split for the planners' nearest-neighbour query: ``W2² =
    |x̄ − s|² + constant(Σ, Λ)`` with the covariance part a constant of each node.

    Parameters
    ----------
    key_index : array_like of int
        The sampled state indices.
    sample_cov : ndarray, shape (ns, ns)
        The sample's covariance (zeros for point samples).
    heading : tuple of (int, float), optional
        ``(i, ρ)`` for a robot that must face where it goes: the state ``x_i`` is its
        heading in the plane of the first two sampled coordinates and ``ρ`` its turning
        radius at full speed. The distance to a sample is then ``W2 + ρ |φ|`` with ``φ``
        the turn from the node's mean heading toward the sample (:meth:`adjust`): at full
        speed, the length driven while turning to face it, before driving there.
    """

    def __init__(self, key_index, sample_cov, heading=None):
        self.key_index = np.asarray(key_index, dtype=int)
        ns = self.key_index.shape[0]
        self.sample_cov = np.asarray(sample_cov, dtype=float).reshape(ns, ns)
        self._point = not np.any(self.sample_cov)
        self._sample_root = sqrt_psd(self.sample_cov) if not self._point else None
        self._kx = np.ix_(self.key_index, self.key_index)
        self._keys, self._few = self.key_index.tolist(), ns < 8
        self.heading = None if heading is None else (int(heading[0]), float(heading[1]))

    def adjust(self, d2, keys, means, sample_key):
        """The squared distances ``d2`` (``W2²``, one per node) with the heading's turn
        added (``(W2 + ρ|φ|)²``); ``d2`` itself without a heading.

        Parameters
        ----------
        d2 : ndarray, shape (r,)
            ``W2²`` of each node.
        keys : ndarray, shape (r, ns)
            The nodes' sampled coordinates.
        means : ndarray, shape (r, n)
            Their means.
        sample_key : ndarray, shape (ns,)
            The sample.

        Returns
        -------
        ndarray, shape (r,)
        """
        if self.heading is None:
            return d2
        i, rho = self.heading
        dx, dy = sample_key[0] - keys[:, 0], sample_key[1] - keys[:, 1]
        turn = np.abs(wrap_angle(np.arctan2(dy, dx) - means[:, i]))
        return np.square(np.sqrt(np.maximum(d2, 0.0)) + rho * turn)

    def nearest(self, d2, keys, means, sample_key):
        """The index of the least of :meth:`adjust`'s distances (the first of equal ones):
        compiled for a heading (:func:`symgbt.kernels.small.compiled_nearest_turn`, the same
        index as numpy's, and it passes over the nodes whose ``W2`` alone is farther than
        the best so far), else numpy's argmin.

        Parameters
        ----------
        d2 : ndarray, shape (r,)
            ``W2²`` of each node (``inf`` for the slots to pass over).
        keys : ndarray, shape (≥ r, ns)
            The nodes' sampled coordinates (the first ``r`` rows are used).
        means : ndarray, shape (≥ r, n)
            Their means.
        sample_key : ndarray, shape (ns,)
            The sample.

        Returns
        -------
        int
        """
        if self.heading is not None:
            fast = compiled_nearest_turn()
            if fast is not None:
                return fast(d2, keys, means, self.heading[0], sample_key, self.heading[1])
            r = d2.shape[0]
            d2 = self.adjust(d2, keys[:r], means[:r], sample_key)
        return int(np.argmin(d2))

    @shared
    def constant(self, Sigma, Lambda):
        """The covariance part of ``W2²`` (``tr Γ`` for point samples).

        {node_covariances}
        """
        if self._point:   # tr Γ on the sampled coordinates, from the diagonals alone
            if self._few:     # in order, as numpy sums fewer than 8 terms (and sooner)
                t = 0.0
                for j in self._keys:
                    t += Sigma.item(j, j) + Lambda.item(j, j)
                return t
            return float((Sigma.diagonal() + Lambda.diagonal())[self.key_index].sum())
        G = (Sigma + Lambda)[self._kx]
        return float(bures2(G, self.sample_cov, root2=self._sample_root))


@shared
def loewner_orders(covs, cov, tol):
    """For each of ``covs`` (r, d, d): whether it is ⪰ ``cov`` and whether it is ⪯ ``cov`` in
    the Loewner order, to the relative tolerance ``tol`` (of ``max(1, largest entry)``).

    {orders}
    """
    d = cov.shape[-1]
    if d <= 2 and (fast := compiled_loewner()) is not None:    # the same verdicts, compiled
        return fast(covs, cov, float(tol))
    return _loewner_numpy(covs, cov, tol)


def _loewner_numpy(covs, cov, tol):
    """:func:`loewner_orders` in numpy (every ``d``; the compiled one's reference)."""
    D = covs - cov
    big = tol * np.maximum(np.abs(covs).max(axis=(1, 2)),
                           np.maximum(1.0, np.abs(cov).max(axis=(-2, -1))))
    # |eigenvalues| <= d max|D_ij|: equal within the tolerance without an eigen-solve (the
    # common case: beliefs at one place that share their covariance)
    d = cov.shape[-1]
    over = d * np.abs(D).max(axis=(1, 2)) <= big
    if d <= 2:           # the closed form for every one: cheaper than choosing
        lo, hi = _extreme_eigenvalues(D)
        return over | (lo >= -big), over | (hi <= big)
    under = over.copy()
    rest = np.flatnonzero(~over)
    if rest.size:
        lo, hi = _extreme_eigenvalues(D[rest])
        over[rest] = lo >= -big[rest]
        under[rest] = hi <= big[rest]
    return over, under


def _extreme_eigenvalues(D):
    """The smallest and largest eigenvalue of the symmetric part of each of ``D`` (r, d, d):
    in closed form for ``d ≤ 2`` (the mean of the diagonal ∓ the radius
    ``hypot((a − c)/2, b)``), by ``eigvalsh`` beyond."""
    d = D.shape[-1]
    if d == 1:
        return D[:, 0, 0], D[:, 0, 0]
    if d == 2:
        a, c, b = D[:, 0, 0], D[:, 1, 1], 0.5 * (D[:, 0, 1] + D[:, 1, 0])
        mid, rad = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
        return mid - rad, mid + rad
    ev = np.linalg.eigvalsh(0.5 * (D + np.swapaxes(D, 1, 2)))
    return ev[:, 0], ev[:, -1]
