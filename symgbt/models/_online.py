"""The plan's controller online, one measurement at a time, and the true system it drives.

A belief model gives both (:meth:`BeliefModel.controller`, :meth:`BeliefModel.plant`);
:class:`symgbt.Executor` runs the first against a user's robot or the second.

The controller is a digital one: the control :meth:`Controller.control` returns is applied
and held until the next call (zero-order hold), and the robot's filter predicts with exactly
that control, so the filter is the exact Kalman filter of the system it drives (LTI: the
exact discretisation over the elapsed time; nonlinear: the robot's EKF, RK4 on the estimate
and Heun on ``Ṗ = A(x̂)P + PA(x̂)ᵀ + GQGᵀ`` in steps of at most the fine step ``h = Δt / M``).
The feedback is the plan's: ``u = ǔ_k − K_k wrap(x̂ − x̌(t))`` on the current estimate, or,
for a model whose feedback is held (capability ``"held_feedback"``), computed at the first
call of each interval, after its measurement, and held until the next. The nominal ``x̌(t)``
is the plan's, on its dense grid, flowed exactly (LTI) or by RK4 (nonlinear) between its
points. The Kalman update is
:func:`kalman_update`, compiled once per system with its innovation.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .._docs import shared
from .._linalg import exact_flow, sqrt_psd, symmetrize
from ..kernels import bind_buffers, compiled_function, signature

__all__ = ["Controller", "LinearFilter", "ExtendedFilter", "LinearPlant", "NonlinearPlant"]

#: Relative tolerance on times (a call at ``t_k`` within it is at ``t_k``).
TIME_TOL = 1e-9

#: Exact flows ``(Φ, Ψ, W, √W)`` of LTI systems over a duration, shared by every filter and
#: plant of a system (a loop at a fixed rate computes each once).
_FLOWS = {}


def _lti_flow(system, tau):
    key = (id(system), round(tau, 12))
    f = _FLOWS.get(key)
    if f is None or f[4] is not system:       # (the system kept: its id is not reused)
        if len(_FLOWS) > 4096:
            _FLOWS.clear()
        Phi, Psi, W = exact_flow(system.A, system.B, system.process_noise, tau)
        f = _FLOWS[key] = (Phi, Psi, W, sqrt_psd(W), system)
    return f


class _Filter:
    """What the robot's filters share: the Kalman update in Joseph form
    (:func:`kalman_update`, compiled once per system with its innovation) and the normalised
    innovation squared that gates outliers."""

    def __init__(self, system):
        self.system = system
        self._update = compiled_for("symgbt_kalman_", system, self._update_function)

    def _update_function(self):
        n, p = self.system.n_states, self.system.n_outputs
        x, P = ca.SX.sym("x", n), ca.SX.sym("P", n, n)
        z, R = ca.SX.sym("z", p), ca.SX.sym("R", p, p)
        y, C = self._innovation_expr(x, z)
        x1, P1, nis = kalman_update(C, R, P, x, y)
        return ca.Function("kalman_update", [x, P, z, R], [x1, P1, nis], {"cse": True})

    @shared
    def update(self, x, P, z, R):
        """The Kalman update of an estimate by a measurement.

        {estimate}
        {measurement}

        Returns
        -------
        x, P : ndarray
            Updated.
        nis : float
            ``yᵀ S⁻¹ y`` of the innovation ``y`` and its covariance ``S``.
        """
        x1, P1, nis = self._update(x, P, z, R)
        return self.system.wrap(x1.copy()), P1.copy(), float(nis[0])


def kalman_update(C, R, P, x, y):
    """The Kalman update in Joseph form, symbolic (CasADi): ``(x + L y, P⁺, yᵀ S⁻¹ y)``
    with ``S = C P Cᵀ + R``, ``L = P Cᵀ S⁻¹`` and ``P⁺ = (I − LC) P (I − LC)ᵀ + L R Lᵀ``
    (the online filters'; :func:`filter_update` is the batch loops' in numpy).

    Parameters
    ----------
    C : casadi.SX, shape (p, n)
        Measurement matrix.
    R : casadi.SX, shape (p, p)
        Measurement covariance.
    P : casadi.SX, shape (n, n)
        Prior covariance.
    x : casadi.SX, shape (n,)
        Prior estimate.
    y : casadi.SX, shape (p,)
        Innovation.

    Returns
    -------
    x, P, nis : casadi.SX
    """
    n = P.shape[0]
    CP = ca.mtimes(C, P)
    X = ca.solve(ca.mtimes(CP, C.T) + R, ca.horzcat(CP, y))
    L = X[:, :n].T
    IL = ca.SX.eye(n) - ca.mtimes(L, C)
    M = ca.mtimes([IL, P, IL.T]) + ca.mtimes([L, R, L.T])
    return x + ca.mtimes(L, y), 0.5 * (M + M.T), ca.dot(y, X[:, n])


@shared
class LinearFilter(_Filter):
    """The Kalman filter of an LTI system, exact over any elapsed time (flows cached by
    duration, so a loop at a fixed rate computes each once). Its covariance's prediction
    does not depend on the control (:attr:`separable`): a controller predicts it only when
    it is read, over the whole time elapsed.

    Parameters
    ----------
    system : LinearSystem
        The system.
    """

    #: The covariance's prediction is independent of the control (:meth:`covariance`).
    separable = True

    def __init__(self, system):
        super().__init__(system)
        self._predict_update = compiled_for("symgbt_kalman_after_", system,
                                            self._predict_update_function)

    def _predict_update_function(self):
        n, p = self.system.n_states, self.system.n_outputs
        x, P, Phi, W = (ca.SX.sym(k, *sh) for k, sh in (("x", (n, 1)), ("P", (n, n)),
                                                         ("Phi", (n, n)), ("W", (n, n))))
        z, R = ca.SX.sym("z", p), ca.SX.sym("R", p, p)
        y, C = self._innovation_expr(x, z)
        x1, P1, nis = kalman_update(C, R, ca.mtimes([Phi, P, Phi.T]) + W, x, y)
        return ca.Function("kalman_after", [x, P, z, R, Phi, W], [x1, P1, nis],
                           {"cse": True})

    def update_after(self, x, P, tau, z, R):
        """The covariance predicted over ``tau`` (:meth:`covariance`), then the update
        (:meth:`update`), in one compiled call.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The estimate (predicted already).
        P : ndarray, shape (n, n)
            Its covariance ``tau`` earlier.
        tau : float
            Elapsed time, ``tau > 0``.
        z, R : ndarray
            The measurement and its noise covariance.

        Returns
        -------
        x, P : ndarray
        nis : float
        """
        Phi, _, W = self._flow(tau)
        x1, P1, nis = self._predict_update(x, P, z, R, Phi, W)
        return x1.copy(), P1.copy(), float(nis[0])

    def _flow(self, tau):
        return _lti_flow(self.system, tau)[:3]

    @shared
    def mean(self, x, u, tau):
        """A state flowed noise-free under a held control.

        {state_flow}
        """
        Phi, Psi, _ = self._flow(tau)
        return Phi @ x + Psi @ u

    def covariance(self, P, tau):
        """The prediction of the covariance alone (it does not depend on the control).

        Parameters
        ----------
        P : ndarray, shape (n, n)
            The covariance.
        tau : float
            Elapsed time, ``tau > 0``.

        Returns
        -------
        ndarray, shape (n, n)
        """
        Phi, _, W = self._flow(tau)
        return symmetrize(Phi @ P @ Phi.T + W)

    def _innovation_expr(self, x, z):
        C = ca.DM(self.system.C)
        return z - ca.mtimes(C, x), C



def expression_name(prefix, system, fn, **extra):
    """The cache name of a compiled function of a system's expressions: the expression itself
    keys it (these modules are not among the kernel sources)."""
    syms = [ca.SX.sym(f"a{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
    return prefix + signature({"system": getattr(system, "signature", type(system).__name__),
                               **extra,
                               "expression": str(fn) + str(fn.call(syms))})


#: The compiled online functions of each system, by (prefix, id): built once per process.
_COMPILED = {}


def compiled_for(prefix, system, function):
    """The :class:`_Compiled` function ``function()`` of ``system`` (built on first use)."""
    key = (prefix, id(system))
    hit = _COMPILED.get(key)
    if hit is None or hit[1] is not system:       # (the system kept: its id is not reused)
        hit = _COMPILED[key] = (_Compiled(prefix, system, function()), system)
    return hit[0]


class _Compiled:
    """A small function of dense arguments compiled once and called on bound buffers (no
    conversion per call): ``f(*args)`` copies the arguments in and returns the results
    (views of the output buffers, overwritten by the next call)."""

    def __init__(self, prefix, system, fn):
        name = expression_name(prefix, system, fn)

        def build():
            args = [ca.SX.sym(f"a{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
            return ca.Function(name, args, fn.call(args))

        compiled = compiled_function(name, build)[0]
        self._in = [np.zeros(fn.sparsity_in(i).numel()) for i in range(fn.n_in())]
        self._out = [np.zeros(fn.sparsity_out(i).numel()) for i in range(fn.n_out())]
        self._buf, self._eval = bind_buffers(compiled, self._in, self._out)
        # column-major views of the buffers, in the arguments' and results' shapes
        self._args = [a.reshape(fn.sparsity_in(i).shape, order="F")
                      for i, a in enumerate(self._in)]
        self._results = [o.reshape(fn.sparsity_out(i).shape, order="F")
                         if fn.sparsity_out(i).shape[1] > 1 else o
                         for i, o in enumerate(self._out)]

    def __call__(self, *args):
        for a, v in zip(self._args, args):
            a[...] = v if a.shape[1] > 1 else np.reshape(v, a.shape)
        self._eval()
        return self._results


def _ekf_step(system):
    """One step of the robot's EKF prediction with the control held, symbolic: RK4 on the
    estimate, Heun on its covariance; and the nominal by RK4 alone."""
    n, m = system.n_states, system.n_controls
    sx = ca.SX.sym
    x, P, u, D, h = sx("x", n), sx("P", n, n), sx("u", m), sx("D", n, n), sx("h")
    f, lin = system.f, system.linearization
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    x1 = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    P1 = covariance_heun(lin, x, u, x1, u, P, D, h)
    return (ca.Function("ekf_predict", [x, P, u, D, h], [x1, P1], {"cse": True}),
            ca.Function("rk4", [x, u, h], [x1], {"cse": True}))


def covariance_heun(lin, x0, u0, x1, u1, P, D, h):
    """Heun's step of ``Ṗ = A(x)P + PA(x)ᵀ + D`` from ``(x0, u0)`` to ``(x1, u1)``
    (symbolic; the one copy the batch and online EKFs use)."""
    A0, A1 = lin(x0, u0)[1], lin(x1, u1)[1]
    dP0 = ca.mtimes(A0, P) + ca.mtimes(P, A0.T) + D
    Pp = P + h * dP0
    return P + 0.5 * h * (dP0 + ca.mtimes(A1, Pp) + ca.mtimes(Pp, A1.T) + D)


def wrapped_innovation(system, z, z_hat):
    """``z − ẑ`` with the output angles wrapped into ``[−π, π)`` (rows of rollouts or one)."""
    y = z - z_hat
    a = list(system.output_angles)
    if a:
        y[..., a] = (y[..., a] + np.pi) % (2 * np.pi) - np.pi
    return y


@shared
class ExtendedFilter(_Filter):
    """The robot's extended Kalman filter (see the module docstring). Its covariance's
    prediction follows the estimate's (not :attr:`separable`).

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    step : float
        Longest step of the prediction's integration.
    """

    separable = False

    def __init__(self, system, step):
        super().__init__(system)
        self.max_step = float(step)
        self._predict = compiled_for("symgbt_ekf_", system, lambda: _ekf_step(system)[0])
        self._rk4 = compiled_for("symgbt_rk4_", system, lambda: _ekf_step(system)[1])
        self._D = np.asarray(system.process_noise, dtype=float)

    def _pieces(self, tau):
        k = max(1, math.ceil(tau / self.max_step - TIME_TOL))
        return k, tau / k

    @shared
    def mean(self, x, u, tau):
        """A state flowed noise-free under a held control (RK4).

        {state_flow}
        """
        k, h = self._pieces(tau)
        for _ in range(k):
            x = self._rk4(x, u, h)[0].copy()
        return x

    @shared
    def predict(self, x, P, u, tau):
        """The EKF's prediction with the control applied.

        {filter_predict}
        """
        k, h = self._pieces(tau)
        for _ in range(k):
            x, P = (a.copy() for a in self._predict(x, P, u, self._D, h))
        return x, symmetrize(P)

    def _innovation_expr(self, x, z):
        z_hat, C = self.system.measurement(x)
        y = z - z_hat
        for i in self.system.output_angles:
            y[i] = y[i] - 2 * np.pi * ca.floor((y[i] + np.pi) / (2 * np.pi))
        return y, C



class _Plant:
    """What the true systems share: the sensor ``z = h(x) + v``, ``v ~ N(0, R)``."""

    def __init__(self, system):
        self.system = system
        self._roots = {}

    def observe(self, x, R, rng):
        """A measurement of the true state.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The true state.
        R : ndarray, shape (p, p)
            The sensor's noise covariance.
        rng : numpy.random.Generator
            The noise's stream.

        Returns
        -------
        ndarray, shape (p,)
        """
        key = R.tobytes()
        root = self._roots.get(key)
        if root is None:
            root = self._roots[key] = sqrt_psd(R)
        return self.output(x) + root @ rng.standard_normal(R.shape[0])


class LinearPlant(_Plant):
    """The true LTI system, exact over any duration with the control held.

    Parameters
    ----------
    system : LinearSystem
        The system.
    """

    @shared
    def step(self, x, u, tau, rng):
        """The true state after ``tau`` with the control held.

        {plant_step}
        """
        Phi, Psi, _, root, _ = _lti_flow(self.system, tau)
        return Phi @ x + Psi @ u + root @ rng.standard_normal(x.shape[0])

    @shared
    def output(self, x):
        """``C x``.

        {output}
        """
        return self.system.C @ x


def _heun_step(system):
    """One stochastic Heun step of the true SDE with the control held, symbolic."""
    n, m = system.n_states, system.n_controls
    x, u, dW, h = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("dW", n), ca.SX.sym("h")
    f0 = system.f(x, u)
    xp = x + h * f0 + dW
    return ca.Function("heun", [x, u, dW, h], [x + 0.5 * h * (f0 + system.f(xp, u)) + dW])


class NonlinearPlant(_Plant):
    """The true nonlinear SDE by the stochastic Heun scheme (the batch loop's), with the
    control held.

    Parameters
    ----------
    system : NonlinearSystem
        The system.
    step : float
        Longest step of the integration.
    """

    def __init__(self, system, step):
        super().__init__(system)
        self.max_step = float(step)
        self._heun = compiled_for("symgbt_heun_", system, lambda: _heun_step(system))
        self._root = sqrt_psd(system.process_noise)

    @shared
    def step(self, x, u, tau, rng):
        """The true state after ``tau`` with the control held.

        {plant_step}
        """
        k = max(1, math.ceil(tau / self.max_step - TIME_TOL))
        h = tau / k
        scale = math.sqrt(h)
        for _ in range(k):
            dW = scale * (self._root @ rng.standard_normal(x.shape[0]))
            x = self._heun(x, u, dW, h)[0].copy()
        return x

    @shared
    def output(self, x):
        """``h(x)``.

        {output}
        """
        return np.array(self.system.measurement(x)[0]).ravel()


@shared
class Controller:
    """A plan's controller online: its feedback on the robot's filter (see the module
    docstring). Times are the plan's, from its ``t0 = 0``.

    Parameters
    ----------
    plan : Plan
        The plan.
    filter : LinearFilter or ExtendedFilter
        The robot's filter.
    nominal : ndarray, shape (k m + 1, n)
        The plan's nominal mean on its dense grid (:meth:`BeliefModel.dense_means`).
    held : bool
        Whether the feedback is computed at the first call of each interval and held.
    mean : ndarray, shape (n,)
        The robot's estimate at ``t0``.
    P : ndarray, shape (n, n)
        Its filter's covariance.

    Attributes
    ----------
    t : float
        The time the filter has been predicted to.
    mean : ndarray, shape (n,)
        The estimate there.
    P : ndarray, shape (n, n)
        Its covariance.
    u : ndarray
        The control applied since :attr:`t` (the last one :meth:`control` gave).
    """

    def __init__(self, plan, filter, nominal, held, mean, P):
        s = plan.system
        self.plan, self.filter, self.nominal = plan, filter, nominal
        self.system, self.dt = s, s.dt
        self.step = s.dt / plan.substeps          # of the nominal's grid
        self.held = held
        self.controls, self.gains = plan.controls, plan.gains
        self.duration = plan.n_intervals * s.dt
        self.t, self.mean = 0.0, np.array(mean, dtype=float)
        self._P, self._P_tau = np.array(P, dtype=float), 0.0
        self._held_k = -1
        self.u = self.law(0.0)

    @shared
    def interval(self, t):
        """The interval whose control applies at ``t`` (the last one at the plan's end).

        {plan_time}

        Returns
        -------
        int
        """
        k = int(math.floor(t / self.dt + TIME_TOL))
        return min(max(k, 0), self.plan.n_intervals - 1)

    @shared
    def nominal_at(self, t):
        """The plan's nominal mean at ``t``.

        {plan_time}

        Returns
        -------
        ndarray, shape (n,)
        """
        i = int(math.floor(t / self.step + TIME_TOL))
        i = min(max(i, 0), len(self.nominal) - 1)
        tau = t - i * self.step
        if tau <= TIME_TOL * self.step:
            return self.nominal[i]
        return self.filter.mean(self.nominal[i], self.controls[self.interval(t)], tau)

    @shared
    def advance(self, t):
        """Predict the filter to ``t`` with the control applied since :attr:`t`.

        {plan_time}
        """
        tau = t - self.t
        if tau > TIME_TOL * self.step:
            if self.filter.separable:          # the covariance when it is read (exact)
                self.mean = self.filter.mean(self.mean, self.u, tau)
                self._P_tau += tau
            else:
                self.mean, self._P = self.filter.predict(self.mean, self._P, self.u, tau)
        self.t = max(t, self.t)

    @property
    def P(self):
        """The filter's covariance at :attr:`t`."""
        if self._P_tau > 0.0:
            self._P = self.filter.covariance(self._P, self._P_tau)
            self._P_tau = 0.0
        return self._P

    @shared
    def control(self, t):
        """The control to apply from ``t`` (the filter predicted there first).

        {plan_time}

        Returns
        -------
        ndarray, shape (m,)
        """
        self.advance(t)
        self.u = self.law(t)
        return self.u

    @shared
    def update(self, t, z, R, nis_max=math.inf):
        """The filter's update by a measurement, unless its normalised innovation squared
        exceeds ``nis_max``.

        {plan_time}
        {measurement}
        nis_max : float
            The gate.

        Returns
        -------
        nis : float
        used : bool
        """
        self.advance(t)
        if self._P_tau > 0.0:             # the covariance's prediction folded in
            mean, P, nis = self.filter.update_after(self.mean, self._P, self._P_tau, z, R)
        else:
            mean, P, nis = self.filter.update(self.mean, self._P, z, R)
        if nis > nis_max:
            return nis, False
        self.mean, self._P, self._P_tau = mean, P, 0.0
        return nis, True

    @shared
    def deviation(self, t):
        """``wrap(x̂ − x̌(t))`` of the current estimate.

        {plan_time}

        Returns
        -------
        ndarray, shape (n,)
        """
        return self.system.wrap(self.mean - self.nominal_at(t))

    def rest(self, k, share=1.0):
        """The plan's controls from interval ``k`` re-anchored at the current estimate: each
        ``ǔ_j − share · K_j wrap(x_j − x̌(t_j))`` along the mean they steer from it, which
        returns to the plan's nominal as the feedback would (``share = 1``), more gently
        (``0 < share < 1``), or not at all (``share = 0``: the plan's controls as they were),
        each component kept within the range of the plan's own controls (where its check
        had room for the feedback's spread); a warm start for replanning from here (the
        planner's check decides whether it holds).

        Parameters
        ----------
        k : int
            The first interval (the current estimate is taken as at ``t_k``).
        share : float
            How much of the feedback's correction, in [0, 1].

        Returns
        -------
        ndarray, shape (k', m)
        """
        x, out, dt = self.mean.copy(), [], self.dt
        wrap, stride = self.system.wrap, self.plan.substeps
        lo, hi = self.controls.min(axis=0), self.controls.max(axis=0)
        for j in range(k, self.plan.n_intervals):
            u = self.controls[j] - share * (self.gains[j] @ wrap(x - self.nominal[j * stride]))
            u = np.clip(u, lo, hi)       # within the range of the plan's own controls
            out.append(u)
            x = self.filter.mean(x, u, dt)
        return np.array(out).reshape(-1, self.controls.shape[1])

    @shared
    def law(self, t):
        """The feedback's control at ``t`` on the current estimate (a held feedback's, once
        computed in an interval, until the next).

        {plan_time}

        Returns
        -------
        ndarray, shape (m,)
        """
        k = self.interval(t)
        if self.held:
            if k == self._held_k:
                return self.u
            self._held_k = k
        return self.controls[k] - self.gains[k] @ self.deviation(t)
