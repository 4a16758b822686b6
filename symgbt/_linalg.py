"""Small dense linear-algebra helpers: exact LTI discretisation and PSD square roots."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def exact_flow(A, B, D, tau):
    """Return ``(Phi, Psi, W)`` of the LTI flow over a time ``tau >= 0``.

    ``Phi = e^{A tau}``, ``Psi = int_0^tau e^{A s} ds B`` and
    ``W = int_0^tau e^{A s} D e^{A^T s} ds`` for a diffusion ``D = G Q Gᵀ`` (Van Loan's
    block exponential).
    """
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = expm(blk * tau)
    Phi, Psi = E[:n, :n], E[:n, n:]
    van = np.zeros((2 * n, 2 * n))
    van[:n, :n] = -A
    van[:n, n:] = D
    van[n:, n:] = A.T
    V = expm(van * tau)
    W = V[n:, n:].T @ V[:n, n:]
    return Phi, Psi, symmetrize(W)


def symmetrize(M):
    """Return the symmetric part of ``M`` (last two axes)."""
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def sqrt_psd(M):
    """Symmetric square root of a symmetric positive semi-definite matrix (last two axes)."""
    w, V = np.linalg.eigh(symmetrize(M))
    return (V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]) @ np.swapaxes(V, -1, -2)
