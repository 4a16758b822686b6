"""The belief of a nonlinear system linearised along the nominal: the grid step (RK4 of the
linearised belief ODEs), its dynamics object, and the discrete-time baseline's EKF step."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._docs import shared
from .._linalg import symmetrize
from .._validation import as_array, as_positive
from ..belief import BeliefTrajectory, GaussianBelief
from ..errors import ArgumentError
from ..systems import NonlinearSystem
from ._common import (
    SYSTEM_NOISE,
    _check_belief,
    _controls,
    _noises,
    belief_rhs,
    kalman_update,
    propagate_grid,
    rk4,
)

__all__ = ["NonlinearBeliefDynamics", "DiscreteNonlinearDynamics", "discrete_step",
           "discrete_function", "linearised_step", "nominal_sensitivities", "belief_rates",
           "INTERNAL_STEPS"]


# --------------------------------------------------------------------------- linearised
def linearised_step(system, internal_steps):
    """One grid step of the belief linearised along the nominal of a nonlinear system, as a
    CasADi SX function ``(y, u, K, D, h) -> y⁺``.

    ``y = (x̄, vec Σ, vec Λ)``; ``ẋ̄ = f(x̄, ǔ)``, ``Σ̇ = AΣ + ΣAᵀ + D``,
    ``Λ̇ = (A − BK)Λ + Λ(A − BK)ᵀ`` with ``A, B`` the Jacobians of ``f`` at ``(x̄, ǔ)``
    (:func:`symgbt.dynamics.belief_rhs`), integrated by ``internal_steps`` classical
    Runge–Kutta (RK4) steps of ``h / internal_steps``. The compiled kernel and the
    model's trajectory both use it.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    internal_steps : int
        RK4 steps per grid step.

    Returns
    -------
    step : casadi.Function
    rhs : casadi.Function
        ``(y, u, K, D) -> ẏ``.
    """
    n, m = system.n_states, system.n_controls
    y, u = ca.SX.sym("y", n * (2 * n + 1)), ca.SX.sym("u", m)
    K, D, h = ca.SX.sym("K", m, n), ca.SX.sym("D", n, n), ca.SX.sym("h")
    rhs = ca.Function("rhs", [y, u, K, D], [_linearised_rhs(system, y, u, K, D)],
                      ["y", "u", "K", "D"], ["ydot"])
    z = rk4(lambda z: rhs(z, u, K, D), y, h / internal_steps, internal_steps)
    step = ca.Function("step", [y, u, K, D, h], [z], ["y", "u", "K", "D", "h"], ["y_next"],
                       {"cse": True})
    return step, rhs


def _linearised_rhs(system, y, u, K, D):
    n = system.n_states
    x = y[:n]
    S = ca.reshape(y[n:n + n * n], n, n)
    L = ca.reshape(y[n + n * n:], n, n)
    fx, A, B = system.linearization(x, u)
    _, Sd, Ld = belief_rhs(A, B, D, K, x, S, L, u)
    return ca.vertcat(fx, ca.vec(Sd), ca.vec(Ld))


#: RK4 steps per grid sub-step of the linearised belief (measured: with the suite's fastest
#: unicycle control, v = 5, ω = 1.5, one interval's Λ is within 2e-9 of an adaptive
#: integrator at rtol 1e-12; benchmarks/bench_nonlinear.py).
INTERNAL_STEPS = 3

_STEPS = {}


def _step_function(system):
    """The grid step of a system's linearised belief and its right-hand side, built once per
    expression."""
    key = (system.signature, system.n_states, system.n_controls)
    if key not in _STEPS:
        _STEPS[key] = linearised_step(system, INTERNAL_STEPS)
    return _STEPS[key][0]


def belief_rates(system, means, Sigma, Lambda, u, K):
    """``(ẋ̄, Σ̇, Λ̇)`` of the linearised belief at a batch of points (the right-hand side of
    :func:`linearised_step`, one call for all of them).

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    means : ndarray, shape (N, n)
        Means.
    Sigma, Lambda : ndarray, shape (N, n, n)
        Covariances.
    u : ndarray, shape (m,)
        The nominal control.
    K : ndarray, shape (m, n)
        The interval's gain.

    Returns
    -------
    xdot : ndarray, shape (N, n)
    Sigma_dot, Lambda_dot : ndarray, shape (N, n, n)
    """
    _step_function(system)
    rhs = _STEPS[(system.signature, system.n_states, system.n_controls)][1]
    N, n = means.shape
    Y = np.concatenate([means, Sigma.transpose(0, 2, 1).reshape(N, -1),
                        Lambda.transpose(0, 2, 1).reshape(N, -1)], axis=1)
    out = np.array(rhs.map(N)(Y.T, u, K, system.process_noise), dtype=float).T
    Sd = out[:, n:n + n * n].reshape(N, n, n).transpose(0, 2, 1)
    Ld = out[:, n + n * n:].reshape(N, n, n).transpose(0, 2, 1)
    return out[:, :n], Sd, Ld


_SENSITIVITIES = {}


def nominal_sensitivities(system, substeps):
    """The nominal on the grid of one interval with its sensitivities, as a CasADi SX
    function ``(x0, u) -> (Z, Zx, Zu, F, A, B)``, built once per system and grid.

    ``Z`` (n, S+1) holds the means at the ``S + 1`` grid points (RK4 with
    :data:`INTERNAL_STEPS` steps per sub-step, the scheme of :func:`linearised_step`),
    ``Zx`` (n(S+1), n) and ``Zu`` (n(S+1), m) their Jacobians in ``x0`` and ``u`` (point
    ``j`` in rows ``j n .. j n + n − 1``), ``F`` (n, S+1) ``f`` there and ``A`` (n, n(S+1)),
    ``B`` (n, m(S+1)) its Jacobians: the linearisation convex refinement poses its programs on.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    substeps : int
        Grid sub-steps ``S`` per interval.

    Returns
    -------
    casadi.Function
    """
    key = (system.signature, system.n_states, system.n_controls, substeps)
    if key in _SENSITIVITIES:
        return _SENSITIVITIES[key]
    n, m = system.n_states, system.n_controls
    x0, u = ca.SX.sym("x0", n), ca.SX.sym("u", m)
    h = system.dt / substeps / INTERNAL_STEPS
    f = lambda x: system.linearization(x, u)[0]  # noqa: E731
    Z = [x0]
    for _ in range(substeps):
        Z.append(rk4(f, Z[-1], h, INTERNAL_STEPS))
    lins = [system.linearization(zj, u) for zj in Z]
    flat = ca.vertcat(*Z)
    fn = ca.Function("nominal_sensitivities", [x0, u],
                     [ca.horzcat(*Z), ca.jacobian(flat, x0), ca.jacobian(flat, u),
                      ca.horzcat(*[q[0] for q in lins]), ca.horzcat(*[q[1] for q in lins]),
                      ca.horzcat(*[q[2] for q in lins])],
                     ["x0", "u"], ["Z", "Zx", "Zu", "F", "A", "B"], {"cse": True})
    _SENSITIVITIES[key] = fn
    return fn


class NonlinearBeliefDynamics:
    """The expected belief of a :class:`~symgbt.NonlinearSystem` linearised along its nominal.

    The nominal follows ``ẋ̄ = f(x̄, ǔ)``; ``Σ`` and ``Λ`` follow Theorem 1's ODEs with
    ``A(t) = ∂f/∂x``, ``B(t) = ∂f/∂u`` along it and the interval's gain ``K_k`` (the LQR
    gain of the linearisation at the interval's start), integrated by
    :func:`linearised_step` (the compiled kernel's scheme); the Kalman update uses
    ``C = ∂h/∂x`` at the nominal.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    K : array_like, shape (m, n), optional
        The gain of :meth:`flow` (an interval's gain); :meth:`propagate` designs its own.
    """

    def __init__(self, system, K=None):
        if not isinstance(system, NonlinearSystem):
            raise TypeError(f"system must be a NonlinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = None if K is None else as_array("K", K, shape=(system.n_controls,
                                                                 system.n_states))
        self._step = _step_function(system)
        self._grids = {}
        self._D = system.process_noise

    def _advance(self, y, u, K, h):
        return np.array(self._step(y, u, K, self._D, h)).ravel()

    @staticmethod
    def _pack(mean, Sigma, Lambda):
        return np.concatenate([mean, np.ravel(Sigma, order="F"), np.ravel(Lambda, order="F")])

    def _unpack(self, y):
        """``(mean, Σ, Λ)`` of packed beliefs ``y`` (..., n + 2n²): each matrix column-major,
        symmetrised."""
        n = self.system.n_states
        shape = y.shape[:-1] + (n, n)
        S = np.swapaxes(y[..., n:n + n * n].reshape(shape), -1, -2)
        L = np.swapaxes(y[..., n + n * n:].reshape(shape), -1, -2)
        return y[..., :n].copy(), symmetrize(S), symmetrize(L)

    @shared
    def gain(self, mean, u, k=0, Ru=None):
        """The LQR gain of the linearisation at ``(mean, u)``.

        {mean_u}
        Ru : ndarray, optional
            The control weight; the system's by default.
        {gain_of_interval}
        """
        K = self.system.gain_at(mean, u, Ru)
        if K is None:
            raise ArgumentError(f"u must keep the linearisation stabilisable; at interval {k} "
                                f"(x̄ = {np.round(mean, 4).tolist()}, ǔ = "
                                f"{np.round(u, 4).tolist()}) no LQR gain stabilises it.", "u")
        return K

    @shared
    def grid(self, mean, Sigma, Lambda, u, K, substeps=10):
        """The belief at the ``substeps + 1`` grid points of one interval under the gain
        ``K``, before the update at its end (one call of the grid step accumulated over the
        interval; no validation: the hot path of a task's grid).

        {interval}
        K : ndarray, shape (m, n)
            The interval's gain.
        substeps : int
            Grid sub-steps.

        Returns
        -------
        means, Sigma, Lambda : ndarray, shape (substeps + 1, n), (substeps + 1, n, n)
        """
        h = self.system.dt / substeps
        y = self._pack(mean, Sigma, Lambda)
        if substeps not in self._grids:
            self._grids[substeps] = self._step.mapaccum(substeps)
        Y = np.empty((substeps + 1, len(y)))
        Y[0] = y
        Y[1:] = np.array(self._grids[substeps](y, u, K, self._D, h), dtype=float).T
        return self._unpack(Y)

    def interval(self, belief, u, K, substeps=10, R=SYSTEM_NOISE):
        """One measurement interval on the grid (as :meth:`BeliefDynamics.interval`) under
        the gain ``K``.

        Parameters
        ----------
        belief : GaussianBelief
            Belief at the interval's start.
        u : array_like, shape (m,)
            Nominal control.
        K : ndarray, shape (m, n)
            The interval's gain.
        substeps : int
            Grid sub-steps.
        R : ndarray or None, optional
            Measurement covariance at the end (None: none); the system's by default.

        Returns
        -------
        means, Sigma, Lambda : ndarray
        posterior : GaussianBelief
        """
        s = self.system
        X, S, L = self.grid(belief.mean, belief.Sigma, belief.Lambda, u, K, substeps)
        R = s.R if R is SYSTEM_NOISE else R
        if R is None:
            Sp, Lp = S[-1], L[-1]
        else:
            C = s.output_jacobian(X[-1])
            Sp, Lp = kalman_update(C, R, S[-1], L[-1])
        return X, S, L, GaussianBelief.computed(X[-1], Sp, Lp)

    @shared
    def flow(self, belief, u, tau):
        """The belief a time ``tau`` after ``belief`` under ``u`` and this object's gain.

        {flow}
        """
        if self.K is None:
            raise ArgumentError("K must be given to flow a belief (the interval's gain); got "
                                "None.", "K")
        steps = max(1, int(np.ceil(tau / (self.system.dt / 10) - 1e-9)))
        y = self._pack(belief.mean, belief.Sigma, belief.Lambda)
        for _ in range(steps):
            y = self._advance(y, np.asarray(u, float), self.K, tau / steps)
        return GaussianBelief(*self._unpack(y))

    @shared
    def propagate(self, b0, u, steps=None, substeps=10, t0=0.0, schedule=None, gains=None,
                  weights=None):
        """Propagate the expected belief over whole intervals, designing each interval's
        gain at its start (or taking ``gains``).

        {propagated}
        substeps : int
            Grid sub-steps.
        t0 : float
            Start time.
        schedule : Schedule, optional
            Measurement covariances at ``t_1 .. t_k``.
        gains : array_like, shape (k, m, n), optional
            The gains; the LQR gains along the nominal by default.
        weights : sequence of ndarray, optional
            The control weight ``Ru`` of each interval's design (a choice of gains); the
            system's by default.

        Returns
        -------
        BeliefTrajectory
            Its ``dynamics`` holds one :class:`NonlinearBeliefDynamics` per interval, with
            that interval's gain.
        """
        per = []

        def interval(i, b, ui, m, R):
            K = (self.gain(b.mean, ui, i, None if weights is None else weights[i])
                 if gains is None else np.asarray(gains[i], float))
            per.append(NonlinearBeliefDynamics(self.system, K))
            return self.interval(b, ui, K, m, R)

        times, means, Sig, Lam, U = propagate_grid(self.system, b0, u, steps, substeps, t0,
                                                   schedule, interval)
        return BeliefTrajectory(times, means, Sig, Lam, controls=U, dynamics=per or self, t0=t0)

    def __repr__(self):
        return f"NonlinearBeliefDynamics({self.system!r})"


def discrete_step(system, steps, name="discrete_step"):
    """The flow of a nonlinear system over a time ``length`` and its sensitivities, as a
    CasADi SX function ``(x0, u, length) -> (x, F, H, W)``: ``F = ∂x/∂x0``, ``H = ∂x/∂u``
    (the variational equations ``Φ̇ = AΦ``, ``Ψ̇ = AΨ + B``) and
    ``W = ∫ Φ(t, s) GQGᵀ Φ(t, s)ᵀ ds`` (``Ẇ = AW + WAᵀ + GQGᵀ`` from 0), by ``steps`` RK4
    steps. The discrete-time model of a nonlinear system (the discrete EKF belief:
    ``Σ⁻ = FΣFᵀ + W``, ``Λ⁻ = (F − HK_d)Λ(F − HK_d)ᵀ``) is built on it.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    steps : int
        RK4 steps over ``length``.
    name : str
        The function's name.

    Returns
    -------
    casadi.Function
    """
    n, m = system.n_states, system.n_controls
    x0, u, T = ca.SX.sym("x0", n), ca.SX.sym("u", m), ca.SX.sym("length")
    D = ca.DM(system.process_noise)

    def rhs(z):
        x = z[:n]
        Ph = ca.reshape(z[n:n + n * n], n, n)
        Ps = ca.reshape(z[n + n * n:n + n * n + n * m], n, m)
        W = ca.reshape(z[n + n * n + n * m:], n, n)
        fx, A, B = system.linearization(x, u)
        return ca.vertcat(fx, ca.vec(ca.mtimes(A, Ph)), ca.vec(ca.mtimes(A, Ps) + B),
                          ca.vec(ca.mtimes(A, W) + ca.mtimes(W, A.T) + D))

    z = ca.vertcat(x0, ca.vec(ca.DM.eye(n)), ca.DM.zeros(n * m), ca.DM.zeros(n * n))
    z = rk4(rhs, z, T / steps, steps)
    W = ca.reshape(z[n + n * n + n * m:], n, n)
    return ca.Function(name, [x0, u, T],
                       [z[:n], ca.reshape(z[n:n + n * n], n, n),
                        ca.reshape(z[n + n * n:n + n * n + n * m], n, m), 0.5 * (W + W.T)],
                       ["x0", "u", "length"], ["x", "F", "H", "W"], {"cse": True})


_DISCRETE = {}


def discrete_function(system, substeps):
    """The discrete EKF step of one interval (:func:`discrete_step` with
    ``substeps × INTERNAL_STEPS`` RK4 steps), built once per system and grid.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    substeps : int
        Grid sub-steps per interval.

    Returns
    -------
    casadi.Function
    """
    key = (system.signature, system.n_states, system.n_controls, substeps)
    if key not in _DISCRETE:
        _DISCRETE[key] = discrete_step(system, substeps * INTERNAL_STEPS)
    return _DISCRETE[key]


class DiscreteNonlinearDynamics:
    """The discrete-time baseline's belief of a :class:`~symgbt.NonlinearSystem`: the
    discrete EKF at the measurement times, with the feedback computed at each ``t_k`` and
    held (:func:`discrete_step`; the gain of each interval is the discrete LQR gain of the
    flow's Jacobians ``(F, H)`` at its start).

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    K : array_like, shape (m, n), optional
        The held gain of :meth:`flow` (an interval's gain).
    substeps : int
        RK4 steps per interval, over :data:`INTERNAL_STEPS` (the grid of the
        continuous-time model's integration).
    """

    def __init__(self, system, K=None, substeps=10):
        if not isinstance(system, NonlinearSystem):
            raise TypeError(f"system must be a NonlinearSystem; got {type(system).__name__}.")
        self.system = system
        self.K = None if K is None else as_array("K", K, shape=(system.n_controls,
                                                                 system.n_states))
        self.substeps = as_positive("substeps", substeps, integer=True)
        self._step = discrete_function(system, self.substeps)

    def sensitivities(self, mean, u, length=None):
        """``(x, F, H, W)`` over ``length`` (:func:`discrete_step`).

        Parameters
        ----------
        mean : array_like, shape (n,)
            The start.
        u : array_like, shape (m,)
            The nominal control.
        length : float, optional
            The time; the interval ``dt`` by default.

        Returns
        -------
        x : ndarray, shape (n,)
        F, H, W : ndarray
        """
        x, F, H, W = (v.full() for v in self._step(mean, u,
                                                   self.system.dt if length is None else length))
        return x.ravel(), F, H, W

    @shared
    def gain(self, F, H, k=0, Ru=None):
        """The discrete LQR gain of ``(F, H)`` with the system's weights.

        Parameters
        ----------
        F, H : ndarray, shape (n, n), (n, m)
            The flow's Jacobians over the interval.
        Ru : ndarray, optional
            The control weight; the system's by default.
        {gain_of_interval}
        """
        from .._linalg import dare_gain

        K = dare_gain(F, H, self.system.Qx, self.system.Ru if Ru is None else Ru)
        if K is None:
            raise ArgumentError(f"u must keep the discretised linearisation stabilisable; at "
                                f"interval {k} no discrete LQR gain stabilises it.", "u")
        return K

    def step(self, belief, u, K=None, R=SYSTEM_NOISE, k=0, Ru=None):
        """One interval: the belief after the update at its end, and the gain used.

        Parameters
        ----------
        belief : GaussianBelief
            Belief after the update at the interval's start.
        u : array_like, shape (m,)
            Nominal control.
        K : ndarray, optional
            The held gain; designed from ``(F, H)`` by default.
        R : ndarray or None, optional
            Measurement covariance at the end (None: none); the system's by default.
        k : int
            The interval (named in errors).
        Ru : ndarray, optional
            The control weight of the gain's design; the system's by default.

        Returns
        -------
        posterior : GaussianBelief
        K : ndarray, shape (m, n)
        """
        x, F, H, W = self.sensitivities(belief.mean, u)
        K = self.gain(F, H, k, Ru) if K is None else K
        Fc = F - H @ K
        S = symmetrize(F @ belief.Sigma @ F.T + W)
        L = symmetrize(Fc @ belief.Lambda @ Fc.T)
        R = self.system.R if R is SYSTEM_NOISE else R
        if R is not None:
            C = self.system.output_jacobian(x)
            S, L = kalman_update(C, R, S, L)
        return GaussianBelief(x, S, L), K

    @shared
    def propagate(self, b0, u, steps=None, t0=0.0, schedule=None, gains=None, weights=None):
        """The belief at ``t_0 .. t_k`` (after each update).

        {propagated}
        t0 : float
            Start time.
        schedule : Schedule, optional
            Measurement covariances at ``t_1 .. t_k``.
        gains : array_like, shape (k, m, n), optional
            The held gains; designed per interval by default.
        weights : sequence of ndarray, optional
            The control weight ``Ru`` of each interval's design; the system's by default.

        Returns
        -------
        BeliefTrajectory
            ``k + 1`` points; its ``dynamics`` one object per interval with its gain.
        """
        s = self.system
        _check_belief(b0, s.n_states)
        U = _controls(u, steps, s.n_controls)
        noises = _noises(schedule, len(U))
        b, out, per = b0, [b0], []
        for i, ui in enumerate(U):
            b, K = self.step(b, ui, None if gains is None else np.asarray(gains[i], float),
                             noises[i], i, None if weights is None else weights[i])
            out.append(b)
            per.append(DiscreteNonlinearDynamics(s, K, self.substeps))
        times = t0 + np.arange(len(U) + 1) * s.dt
        return BeliefTrajectory(times, [o.mean for o in out], [o.Sigma for o in out],
                                [o.Lambda for o in out], controls=U, dynamics=per or self,
                                t0=t0)

    def flow(self, belief, u, tau):
        """The belief a time ``tau`` after a measurement under the held feedback:
        ``Σ(τ) = Φ(τ)ΣΦ(τ)ᵀ + W(τ)``, ``Λ(τ) = (Φ(τ) − Ψ(τ)K)Λ(…)ᵀ``.

        Parameters
        ----------
        belief : GaussianBelief
            The belief at the interval's start (after its update).
        u : array_like, shape (m,)
            The nominal control.
        tau : float
            Elapsed time.

        Returns
        -------
        GaussianBelief
        """
        if self.K is None:
            raise ArgumentError("K must be given to flow a belief (the interval's gain); got "
                                "None.", "K")
        x, F, H, W = self.sensitivities(belief.mean, u, tau)
        Fc = F - H @ self.K
        return GaussianBelief(x, symmetrize(F @ belief.Sigma @ F.T + W),
                              symmetrize(Fc @ belief.Lambda @ Fc.T))

    def __repr__(self):
        return f"DiscreteNonlinearDynamics({self.system!r})"
