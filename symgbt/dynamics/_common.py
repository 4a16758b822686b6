"""What every belief dynamics shares: the symbolic right-hand side and Kalman jump (CasADi),
the numpy Kalman update, the exact LTI flow tables, and the argument helpers."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .._linalg import exact_flow, symmetrize
from .._memo import ContentMemo, frozen
from .._validation import as_array, as_positive
from ..belief import GaussianBelief
from ..errors import DimensionError

__all__ = ["FlowTables", "belief_rhs", "kalman_jump", "kalman_update", "SYSTEM_NOISE"]

#: The default measurement covariance of an update: the system's own ``R``.
SYSTEM_NOISE = "system"


# --------------------------------------------------------------------------- symbolic
def belief_rhs(A, B, D, K, x, Sigma, Lambda, u):
    """Symbolic right-hand side of Theorem 1.

    Works on CasADi SX/MX symbols and on numeric matrices alike.

    Parameters
    ----------
    A, B : casadi matrix
        Drift and input matrices.
    D : casadi matrix
        The diffusion ``G Q Gᵀ``.
    K : casadi matrix
        The feedback gain.
    x : casadi vector
        The mean.
    Sigma, Lambda : casadi matrix
        The covariances.
    u : casadi vector
        The nominal control.

    Returns
    -------
    xdot, Sigmadot, Lambdadot
    """
    Acl = A - ca.mtimes(B, K)
    xdot = ca.mtimes(A, x) + ca.mtimes(B, u)
    Sdot = ca.mtimes(A, Sigma) + ca.mtimes(Sigma, A.T) + D
    Ldot = ca.mtimes(Acl, Lambda) + ca.mtimes(Lambda, Acl.T)
    return xdot, Sdot, Ldot


def rk4(f, z, h, steps):
    """``steps`` classical Runge–Kutta steps of ``h`` of ``ż = f(z)`` (symbolic or numeric).

    Parameters
    ----------
    f : callable
        The right-hand side.
    z : casadi matrix or ndarray
        The start.
    h : float or casadi scalar
        The step.
    steps : int
        How many.

    Returns
    -------
    casadi matrix or ndarray
    """
    for _ in range(steps):
        k1 = f(z)
        k2 = f(z + 0.5 * h * k1)
        k3 = f(z + 0.5 * h * k2)
        k4 = f(z + h * k3)
        z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def kalman_jump(C, R, Sigma, Lambda):
    """Symbolic Kalman update of the expected belief (Joseph form).

    Parameters
    ----------
    C : casadi matrix
        Measurement matrix.
    R : casadi matrix
        Measurement covariance.
    Sigma, Lambda : casadi matrix
        Covariances just before the measurement.

    Returns
    -------
    Sigma_plus, Lambda_plus
    """
    n = Sigma.shape[0]
    S = ca.mtimes(ca.mtimes(C, Sigma), C.T) + R
    # L = Σ Cᵀ S⁻¹, computed as a solve with the symmetric S.
    L = ca.solve(S, ca.mtimes(C, Sigma)).T
    IL = ca.DM.eye(n) - ca.mtimes(L, C)
    Sp = ca.mtimes(ca.mtimes(IL, Sigma), IL.T) + ca.mtimes(ca.mtimes(L, R), L.T)
    Lp = Lambda + ca.mtimes(ca.mtimes(L, S), L.T)
    return Sp, Lp


def kalman_update(C, R, Sigma, Lambda):
    """Kalman update of the expected belief in numpy (Joseph form; batched over leading axes).

    The numeric twin of :func:`kalman_jump`: ``S = CΣ⁻Cᵀ + R``, ``L = Σ⁻CᵀS⁻¹``,
    ``Σ⁺ = (I − LC)Σ⁻(I − LC)ᵀ + LRLᵀ``, ``Λ⁺ = Λ⁻ + LSLᵀ``, both symmetrised.

    Parameters
    ----------
    C : ndarray, shape (p, n)
        Measurement matrix.
    R : ndarray, shape (p, p), or None
        Measurement covariance; None for no measurement (no jump: the covariances are
        returned, symmetrised).
    Sigma, Lambda : ndarray, shape (..., n, n)
        Covariances just before the measurement.

    Returns
    -------
    Sigma_plus, Lambda_plus : ndarray
    """
    if R is None:
        return symmetrize(Sigma), symmetrize(Lambda)
    CS = C @ Sigma
    S = CS @ C.T + R
    L = np.linalg.solve(S, CS).swapaxes(-1, -2)
    LT = L.swapaxes(-1, -2)
    IL = np.eye(Sigma.shape[-1]) - L @ C
    Sp = IL @ Sigma @ IL.swapaxes(-1, -2) + L @ R @ LT
    Lp = Lambda + L @ S @ LT
    return symmetrize(Sp), symmetrize(Lp)


# --------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class FlowTables:
    """The exact flow over the sub-step grid ``τ_j = j Δt / m``, ``j = 0..m``.

    Attributes
    ----------
    taus : ndarray, shape (m + 1,)
    Phi : ndarray, shape (m + 1, n, n)
        ``e^{A τ_j}``.
    Psi : ndarray, shape (m + 1, n, m_u)
        ``∫_0^{τ_j} e^{As} ds B``.
    W : ndarray, shape (m + 1, n, n)
        ``∫_0^{τ_j} e^{As} G Q Gᵀ e^{Aᵀs} ds``.
    Phi_cl : ndarray, shape (m + 1, n, n)
        ``e^{(A − BK) τ_j}``.
    """

    taus: np.ndarray
    Phi: np.ndarray
    Psi: np.ndarray
    W: np.ndarray
    Phi_cl: np.ndarray

    @property
    def substeps(self):
        """Number of sub-steps ``m``."""
        return self.taus.shape[0] - 1

    def flow(self, mean, Sigma, Lambda, u=None):
        """The exact flow from one belief to every grid point (no jump, not symmetrised).

        The one numpy implementation of the interval flow: the belief model, the numpy
        kernel reference and the steady-state iteration all call it.

        Parameters
        ----------
        mean : ndarray, shape (n,) or None
            Mean at the interval's start (None: covariances only).
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start.
        u : ndarray, shape (m_u,), optional
            Nominal control (needed with ``mean``).

        Returns
        -------
        means : ndarray, shape (N, n) or None
        Sigma, Lambda : ndarray, shape (N, n, n)
        """
        X = None if mean is None else self.Phi @ mean + self.Psi @ u
        S = self.Phi @ Sigma @ np.swapaxes(self.Phi, 1, 2) + self.W
        L = self.Phi_cl @ Lambda @ np.swapaxes(self.Phi_cl, 1, 2)
        return X, S, L


    def end(self, Sigma, Lambda):
        """The covariances at the interval's end alone (no jump, not symmetrised): the
        flow's last grid point, for the recursions that need only the interval ends.

        Parameters
        ----------
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances at the interval's start.

        Returns
        -------
        Sigma, Lambda : ndarray, shape (n, n)
        """
        P, C = self.Phi[-1], self.Phi_cl[-1]
        return P @ Sigma @ P.T + self.W[-1], C @ Lambda @ C.T

    def grids(self, means, Sigma, Lambda, controls=None):
        """The flow from many interval starts at once (:meth:`flow` of each, not
        symmetrised).

        Parameters
        ----------
        means : ndarray, shape (k, n) or None
            Means at the starts (None: covariances only).
        Sigma, Lambda : ndarray, shape (k, n, n)
            Covariances at the starts.
        controls : ndarray, shape (k, m_u), optional
            Each interval's nominal control (needed with ``means``).

        Returns
        -------
        means : ndarray, shape (k, N, n) or None
        Sigma, Lambda : ndarray, shape (k, N, n, n)
        """
        X = None if means is None else (np.einsum("jab,ib->ija", self.Phi, means)
                                        + np.einsum("jab,ib->ija", self.Psi, controls))
        S = self.Phi[None] @ Sigma[:, None] @ np.swapaxes(self.Phi, 1, 2)[None] + self.W[None]
        L = self.Phi_cl[None] @ Lambda[:, None] @ np.swapaxes(self.Phi_cl, 1, 2)[None]
        return X, S, L


#: Flow tables by their content (the same system and gain give the same tables).
_TABLES = ContentMemo(64)


def _tables(A, B, D, Acl, dt, substeps):
    key = ContentMemo.key(*(np.asarray(M, dtype=float) for M in (A, B, D, Acl)), float(dt),
                          int(substeps))
    hit = _TABLES.get(key)
    if hit is None:
        hit = _TABLES.put(key, _compute_tables(A, B, D, Acl, dt, substeps))
    return hit


def _compute_tables(A, B, D, Acl, dt, substeps):
    taus = np.linspace(0.0, dt, substeps + 1)
    n, mu = B.shape
    Phi = np.empty((substeps + 1, n, n))
    Psi = np.empty((substeps + 1, n, mu))
    W = np.empty((substeps + 1, n, n))
    Pcl = np.empty((substeps + 1, n, n))
    zero_b = np.zeros((n, 0))
    for j, tau in enumerate(taus):
        Phi[j], Psi[j], W[j] = exact_flow(A, B, D, tau)
        Pcl[j] = exact_flow(Acl, zero_b, np.zeros((n, n)), tau)[0]
    return FlowTables(*frozen(taus, Phi, Psi, W, Pcl))


def propagate_grid(system, b0, u, steps, substeps, t0, schedule, interval):
    """The expected belief over whole measurement intervals on the grid, interval by
    interval: ``interval(i, belief, u_i, m, R_i) -> (means, Sigma, Lambda, posterior)`` on
    the ``m + 1`` points of interval ``i`` (the model's own step).

    Parameters
    ----------
    system : LinearSystem or NonlinearSystem
        The system.
    b0 : GaussianBelief
        Belief at ``t0``.
    u : array_like, shape (m,) or (k, m)
        Nominal controls.
    steps : int or None
        ``k`` when ``u`` is one control.
    substeps : int
        Grid sub-steps ``m`` per interval.
    t0 : float
        Start time.
    schedule : Schedule or None
        The measurement of each interval.
    interval : callable
        One interval.

    Returns
    -------
    times, means, Sigma, Lambda : ndarray
        ``k m + 1`` grid points; at each measurement time the belief after the update.
    controls : ndarray, shape (k, m)
    """
    U, k, m, noises = _grid_inputs(system, b0, u, steps, substeps, schedule)
    n = system.n_states
    N = k * m + 1
    means, Sig, Lam = np.empty((N, n)), np.empty((N, n, n)), np.empty((N, n, n))
    b = b0
    for i in range(k):
        X, S, L, b = interval(i, b, U[i], m, noises[i])
        sl = slice(i * m, (i + 1) * m)
        means[sl], Sig[sl], Lam[sl] = X[:-1], S[:-1], L[:-1]
    means[-1], Sig[-1], Lam[-1] = b.mean, b.Sigma, b.Lambda
    return _grid_times(system, t0, k, m), means, Sig, Lam, U


def propagate_tables(system, b0, u, steps, substeps, t0, schedule, tables, update,
                     chain=None):
    """:func:`propagate_grid` for dynamics whose interval is a flow of its tables (the LTI
    models): the interval ends one after another (the flow's end, the jump), then the grid
    of every interval from its start at once (:meth:`FlowTables.grids`).

    Parameters
    ----------
    system, b0, u, steps, substeps, t0, schedule
        As :func:`propagate_grid`.
    tables : FlowTables
        The flow of one interval on the grid.
    update : callable
        ``update(Sigma, Lambda, R) -> (Sigma, Lambda)``, the jump at an interval's end.
    chain : callable, optional
        ``chain(mean, Sigma, Lambda, controls, noises) -> (means, Sigma, Lambda)``: the
        belief at every interval's start and after the last, in place of the numpy
        recursion of the tables' ends and ``update`` (a compiled kernel's
        :meth:`~symgbt.kernels.IntervalKernel.chain`; ``noises`` holds ``R`` or None).

    Returns
    -------
    times, means, Sigma, Lambda, controls : ndarray
        As :func:`propagate_grid`.
    """
    U, k, m, noises = _grid_inputs(system, b0, u, steps, substeps, schedule)
    n = system.n_states
    if chain is not None:
        R = system.R
        x0, S0, L0 = chain(b0.mean, b0.Sigma, b0.Lambda, U,
                           [R if r is SYSTEM_NOISE else r for r in noises])
        end = GaussianBelief.computed(x0[-1], S0[-1], L0[-1])
        x0, S0, L0 = x0[:-1], S0[:-1], L0[:-1]
    else:
        x0, S0, L0 = np.empty((k, n)), np.empty((k, n, n)), np.empty((k, n, n))
        x, S, L = b0.mean, b0.Sigma, b0.Lambda
        P, Q = tables.Phi[-1], tables.Psi[-1]
        for i in range(k):
            x0[i], S0[i], L0[i] = x, S, L
            Se, Le = tables.end(S, L)
            S, L = update(symmetrize(Se), symmetrize(Le), noises[i])
            x = P @ x + Q @ U[i]
        end = GaussianBelief.computed(x, S, L)
    X, Sg, Lg = tables.grids(x0, S0, L0, U)
    N = k * m + 1
    means, Sig, Lam = np.empty((N, n)), np.empty((N, n, n)), np.empty((N, n, n))
    means[:-1] = X[:, :-1].reshape(k * m, n)
    Sig[:-1] = symmetrize(Sg[:, :-1]).reshape(k * m, n, n)
    Lam[:-1] = symmetrize(Lg[:, :-1]).reshape(k * m, n, n)
    means[-1], Sig[-1], Lam[-1] = end.mean, end.Sigma, end.Lambda
    return _grid_times(system, t0, k, m), means, Sig, Lam, U


def _grid_inputs(system, b0, u, steps, substeps, schedule):
    """The checked inputs of a propagation: controls ``(k, m_u)``, ``k``, sub-steps ``m``
    and each interval's measurement covariance."""
    _check_belief(b0, system.n_states)
    U = _controls(u, steps, system.n_controls)
    k = U.shape[0]
    return U, k, as_positive("substeps", substeps, integer=True), _noises(schedule, k)


def _grid_times(system, t0, k, m):
    """The times of ``k`` intervals of ``m`` sub-steps from ``t0``, exact at the
    measurement times."""
    times = t0 + np.arange(k * m + 1) * (system.dt / m)
    times[::m] = t0 + np.arange(k + 1) * system.dt
    return times


# --------------------------------------------------------------------------- controls
def _controls(u, steps, m):
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        if steps is None:
            raise TypeError("steps must be given when u is a single control of shape (m,).")
        steps = as_positive("steps", steps, integer=True)
        u = np.broadcast_to(as_array("u", u, shape=(m,)), (steps, m)).copy()
    elif u.ndim == 2:
        u = as_array("u", u, shape=(None, m))
        if u.shape[0] == 0:
            raise DimensionError("u must hold at least one control; got shape (0, m).")
        if steps is not None and steps != u.shape[0]:
            raise DimensionError(
                f"steps must equal the number of controls u.shape[0] = {u.shape[0]}; got {steps}."
            )
    else:
        raise DimensionError(f"u must have shape ({m},) or (k, {m}); got shape {u.shape}.")
    return u


def _noises(schedule, k):
    """The measurement covariance of each of ``k`` intervals' ends from a schedule."""
    if schedule is None:
        return [SYSTEM_NOISE] * k
    if len(schedule) != k:
        raise DimensionError(f"schedule must hold one measurement per interval ({k}); got "
                             f"{len(schedule)}.", "schedule")
    return list(schedule.noises)


def _check_belief(belief, n):
    if not isinstance(belief, GaussianBelief):
        raise TypeError(f"b0 must be a GaussianBelief; got {type(belief).__name__}.")
    if belief.n != n:
        raise DimensionError(f"b0 must have dimension {n}; got {belief.n}.")


# --------------------------------------------------------------------------- CT model
