"""Small dense linear-algebra helpers: exact LTI discretisation, PSD square roots, the
Riccati gain of the hot path and angle wrapping."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, schur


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


def care_gain(A, B, Qx, Ru):
    """The LQR gain ``K = Ru⁻¹ Bᵀ P`` of the continuous algebraic Riccati equation, by the
    ordered real Schur form of the Hamiltonian (Laub's method).

    The hot path of a model that designs one gain per interval (python-control's
    ``lqr`` solves the same equation in about ten times the time; the tests compare them).

    Returns
    -------
    ndarray, shape (m, n), or None
        None when ``(A, B)`` is not stabilisable or ``(A, Qx)`` not detectable (no
        stabilising solution: the closed loop keeps an eigenvalue with real part >= -1e-9).
    """
    n = A.shape[0]
    Ri = np.linalg.inv(Ru)
    H = np.block([[A, -B @ Ri @ B.T], [-Qx, -A.T]])
    try:
        _, Z, sdim = schur(H, output="real", sort="lhp")
    except np.linalg.LinAlgError:     # eigenvalues on the imaginary axis: no solution
        return None
    if sdim != n:
        return None
    U1, U2 = Z[:n, :n], Z[n:, :n]
    try:
        P = np.linalg.solve(U1.T, U2.T).T
    except np.linalg.LinAlgError:
        return None
    K = Ri @ B.T @ symmetrize(P)
    if not np.all(np.isfinite(K)) or np.linalg.eigvals(A - B @ K).real.max() >= -1e-9:
        return None
    return K


def wrap_angle(a):
    """Angles (array) wrapped into ``[−π, π)``."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
