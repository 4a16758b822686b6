"""An exact belief flow written independently of the library, for checking certificates.

Between measurements under a constant nominal control: the mean ``x̄' = Ax̄ + Bu``, the
estimation covariance ``Σ' = AΣ + ΣAᵀ + GQGᵀ`` and the estimate's deviation from the nominal,
continuous feedback ``d' = (A − BK)d`` or feedback held since the interval's start
``d' = Ad − BK_d d₀``. Stepped on a uniform grid with the one-step maps of the matrix
exponential (a semigroup, so exact up to rounding).
"""

import numpy as np
from scipy.linalg import expm
from scipy.special import ndtr


def one_step(system, h):
    """``Φ, Ψ, W`` of the open loop over ``h`` (Van Loan for ``W``)."""
    A, B = system.A, system.B
    n, m = B.shape
    GQG = system.G @ system.Q @ system.G.T
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    E = expm(aug * h)
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -A, GQG, A.T
    V = expm(vl * h)
    W = V[n:, n:].T @ V[:n, n:]
    return E[:n, :n], E[:n, n:], 0.5 * (W + W.T)


def interval(system, gain, held, mean, Sigma, Lambda, u, samples, dt=None):
    """The belief at ``samples + 1`` equally spaced instants of one interval.

    Returns
    -------
    X : (N, n) means, Gamma : (N, n, n) total state covariances ``Σ + Cov(d)``,
    U : (N, m, m) covariances of the feedback's control ``−K d``, taus : (N,)
    """
    dt = system.dt if dt is None else dt
    h = dt / samples
    Phi, Psi, W = one_step(system, h)
    n, m = system.B.shape
    K = np.asarray(gain)
    # deviation coordinates z = [d; v]: continuous feedback v = −K d, held v = −K d₀
    Z = np.zeros((n + m, n + m))
    if held:
        Z[:n, :n], Z[:n, n:] = system.A, system.B
    else:
        Z[:n, :n] = system.A - system.B @ K
    Ez = expm(Z * h)
    J = np.vstack([np.eye(n), -K])
    x, S, L = np.array(mean, float), np.array(Sigma, float), J @ Lambda @ J.T
    X, G, U = [], [], []
    for _ in range(samples + 1):
        X.append(x)
        G.append(S + L[:n, :n])
        U.append(L[n:, n:] if held else K @ L[:n, :n] @ K.T)
        x = Phi @ x + Psi @ u
        S = Phi @ S @ Phi.T + W
        L = Ez @ L @ Ez.T
    return np.array(X), np.array(G), np.array(U), np.linspace(0.0, dt, samples + 1)


def at(system, gain, held, mean, Sigma, Lambda, u, tau):
    """The belief at one instant ``tau`` of an interval (mean, Γ, control covariance)."""
    X, G, U, _ = interval(system, gain, held, mean, Sigma, Lambda, u, 1, dt=tau)
    return X[-1], G[-1], U[-1]


def halfspace_h(alpha, gamma, c, x, G):
    """``αᵀx − γ − c sqrt(αᵀΓα)``."""
    return alpha @ x - gamma - c * np.sqrt(max(alpha @ G @ alpha, 0.0))


def halfspace_risk(alpha, gamma, x, G):
    """``P(αᵀx < γ)`` for ``x ~ N(x̄, Γ)``."""
    s = np.sqrt(max(alpha @ G @ alpha, 0.0))
    m = alpha @ x - gamma
    return float(ndtr(-m / s)) if s > 0 else float(m < 0)


def halfspace_h_along(alpha, gamma, c, X, G):
    """:func:`halfspace_h` at every instant: ``X`` (N, n) means, ``G`` (N, n, n)."""
    var = np.einsum("i,nij,j->n", alpha, G, alpha)
    return X @ alpha - gamma - c * np.sqrt(np.maximum(var, 0.0))


def halfspace_risk_along(alpha, gamma, X, G):
    """:func:`halfspace_risk` at every instant: ``X`` (N, n) means, ``G`` (N, n, n)."""
    s = np.sqrt(np.maximum(np.einsum("i,nij,j->n", alpha, G, alpha), 0.0))
    m = X @ alpha - gamma
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(s > 0, ndtr(-m / np.where(s > 0, s, 1.0)), (m < 0).astype(float))
