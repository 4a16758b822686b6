"""Small dense linear-algebra helpers: exact LTI discretisation, PSD square roots, the
Riccati gain of the hot path and angle wrapping."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, schur, solve_discrete_are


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


def flow_powers(F, H, k):
    """The powers of a discretised flow and its stacked input maps: ``F^j`` for
    ``j = 0 .. k`` and ``M_j = [F^{j−1}H, …, FH, H]`` for ``j = 1 .. k`` (None for ``j = 0``),
    so that ``j`` intervals of one control each take ``x`` to ``F^j x + M_j [u_0; …; u_{j−1}]``.

    Parameters
    ----------
    F : ndarray, shape (n, n)
        The state's flow over one interval.
    H : ndarray, shape (n, m)
        The control's.
    k : int
        The most intervals.

    Returns
    -------
    powers, maps : list of ndarray
    """
    powers = [np.eye(F.shape[0])]
    for _ in range(k):
        powers.append(F @ powers[-1])
    FH = [P @ H for P in powers[:k]]                  # F^i H, i = 0 .. k − 1
    return powers, [None] + [np.hstack(FH[j - 1::-1]) for j in range(1, k + 1)]


def symmetrize(M):
    """Return the symmetric part of ``M`` (last two axes)."""
    M = np.asarray(M)
    return 0.5 * (M + M.swapaxes(-1, -2))


def sqrt_psd(M):
    """Symmetric square root of a symmetric positive semi-definite matrix (last two axes)."""
    w, V = np.linalg.eigh(symmetrize(M))
    return (V * np.sqrt(np.clip(w, 0.0, None))[..., None, :]) @ np.swapaxes(V, -1, -2)


def care_gain(A, B, Qx, Ru):
    """The LQR gain ``K = Ru⁻¹ Bᵀ P`` of the continuous algebraic Riccati equation
    ``AᵀP + PA − PBRu⁻¹BᵀP + Qx = 0``, from the stable invariant subspace of the
    Hamiltonian.

    The hot path of a model that designs one gain per interval (python-control's ``lqr``
    takes about ten times as long; the tests compare them). The subspace is taken from the
    eigenvectors of the Hamiltonian and the solution accepted when the Riccati residual is
    below ``1e-9`` of its terms; otherwise from the ordered real Schur form (Laub's method,
    robust where eigenvectors are ill-conditioned).

    Returns
    -------
    ndarray, shape (m, n), or None
        None when ``(A, B)`` is not stabilisable or ``(A, Qx)`` not detectable (no
        stabilising solution: an eigenvalue of the Hamiltonian on the imaginary axis, or
        within ``1e-6 |H|`` of it).
    """
    n = A.shape[0]
    RiBT = np.linalg.solve(Ru, B.T)
    H = np.empty((2 * n, 2 * n))
    H[:n, :n], H[:n, n:] = A, -B @ RiBT
    H[n:, :n], H[n:, n:] = -Qx, -A.T
    scale = max(1.0, float(np.abs(H).max()))
    w, V = np.linalg.eig(H)
    # an uncontrollable mode at the origin is a defective eigenvalue 0 of H, which
    # rounding splits by about sqrt(eps)·|H|: stable means clear of that
    stable = w.real < -1e-6 * scale
    P = None
    if np.count_nonzero(stable) == n and np.all(np.isfinite(V)):
        X = V[:, stable]
        try:
            P = np.real(np.linalg.solve(X[:n].T, X[n:].T).T)
        except np.linalg.LinAlgError:
            P = None
    if P is not None:
        P = symmetrize(P)
        res = A.T @ P + P @ A - P @ B @ RiBT @ P + Qx
        if np.abs(res).max() > 1e-9 * scale * max(1.0, float(np.abs(P).max())):
            P = None
    if P is None:
        try:
            tol = -1e-6 * scale
            _, Z, sdim = schur(H, output="real", sort=lambda re, im: re < tol)
        except np.linalg.LinAlgError:     # eigenvalues on the imaginary axis: no solution
            return None
        if sdim != n:
            return None
        try:
            P = symmetrize(np.linalg.solve(Z[:n, :n].T, Z[n:, :n].T).T)
        except np.linalg.LinAlgError:
            return None
    K = RiBT @ P
    if not np.all(np.isfinite(K)):
        return None
    return K


def dare_gain(F, H, Qx, Ru):
    """The discrete LQR gain ``K = (Ru + HᵀPH)⁻¹ HᵀPF`` of the discrete algebraic Riccati
    equation, from the stable eigenvectors of the symplectic matrix (``F`` invertible, as a
    flow's Jacobian is), accepted when the Riccati residual is below ``1e-9`` of its terms;
    otherwise scipy's ``solve_discrete_are``. The hot path of the discrete-time model of a
    nonlinear system (python-control's ``dlqr`` solves the same equation; the tests compare).

    Returns
    -------
    ndarray, shape (m, n), or None
        None when no stabilising solution exists.
    """
    n = F.shape[0]
    P = None
    try:
        FiT = np.linalg.inv(F).T
        Gm = H @ np.linalg.solve(Ru, H.T)
        Z = np.empty((2 * n, 2 * n))
        Z[:n, :n], Z[:n, n:] = F + Gm @ FiT @ Qx, -Gm @ FiT
        Z[n:, :n], Z[n:, n:] = -FiT @ Qx, FiT
        w, V = np.linalg.eig(Z)
        inside = np.abs(w) < 1.0 - 1e-9
        if np.count_nonzero(inside) == n:
            X = V[:, inside]
            P = symmetrize(np.real(np.linalg.solve(X[:n].T, X[n:].T).T))
    except np.linalg.LinAlgError:
        P = None

    def residual(P):
        S = Ru + H.T @ P @ H
        return P - (F.T @ P @ F - F.T @ P @ H @ np.linalg.solve(S, H.T @ P @ F) + Qx)

    scale = max(1.0, float(np.abs(F).max()) ** 2, float(np.abs(Qx).max()))
    if P is None or np.abs(residual(P)).max() > 1e-9 * scale * max(1.0, np.abs(P).max()):
        try:
            P = solve_discrete_are(F, H, Qx, Ru)
        except (np.linalg.LinAlgError, ValueError):
            return None
    K = np.linalg.solve(Ru + H.T @ P @ H, H.T @ P @ F)
    if not np.all(np.isfinite(K)) or np.abs(np.linalg.eigvals(F - H @ K)).max() >= 1.0:
        return None
    return K


def wrap_angle(a):
    """Angles (array) wrapped into ``[−π, π)``."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class SparseRows:
    """Sparse linear rows ``a·v >= b`` over the program's variable vector (COO pieces)."""

    def __init__(self):
        self.r, self.c, self.v, self.b, self.n = [], [], [], [], 0

    def add(self, cols, vals, rhs):
        """Rows with the given column indices and values, (R, w) each, and right sides (R,)."""
        R = len(rhs)
        if R == 0:
            return
        self.r.append(np.repeat(np.arange(self.n, self.n + R), cols.shape[1]))
        self.c.append(cols.ravel())
        self.v.append(vals.ravel())
        self.b.append(np.asarray(rhs, float))
        self.n += R

    def matrix(self, size):
        from scipy.sparse import csr_matrix

        if self.n == 0:
            return None, None
        A = csr_matrix((np.concatenate(self.v), (np.concatenate(self.r),
                                                 np.concatenate(self.c))), shape=(self.n, size))
        return A, np.concatenate(self.b)
