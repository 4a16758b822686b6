"""The true closed loop of a plan of a nonlinear system, on the state itself.

The true SDE ``dx = f(x, u) dt + G dw`` by the stochastic Heun scheme on the fine steps
(strong order 1 for additive noise, order 2 on the drift), the robot's extended Kalman
filter predicting its estimate by ``ẋ̂ = f(x̂, u)`` (RK4) and its covariance by
``Ṗ = A(x̂)P + PA(x̂)ᵀ + GQGᵀ`` (Heun), updated at each ``t_k`` with ``C = ∂h/∂x`` at its own
estimate and the innovation's angles wrapped, and the controller ``u = ǔ_k − K_k wrap(x̂ − x̌)``
with the plan's gains (for a held feedback computed at ``t_k`` and held). One fine step of
every rollout is one compiled function, mapped over blocks of rollouts. With
``true_schedule`` each rollout's filter measures with the sensor of its true position at
``t_k`` (sensing regions), else by the plan's schedule.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._docs import shared
from .._linalg import sqrt_psd
from ..kernels import bind_buffers, compiled_function
from ._loop import ClosedLoop, filter_update
from ._online import covariance_heun, expression_name, wrapped_innovation

__all__ = ["NonlinearClosedLoop"]


@shared
class NonlinearClosedLoop(ClosedLoop):
    """The true closed loop of a plan of a nonlinear system (see the module docstring).
    Moments are of ``wrap(x − x̌)`` (:attr:`moment_offset` adds ``x̌`` back).

    {loop}
    held : bool
        Whether the feedback is computed at each measurement and held.
    true_schedule : bool
        Measure with the sensor of each rollout's true position.
    """

    def __init__(self, problem, plan, fine_steps, held=False, true_schedule=False):
        super().__init__(problem, plan, fine_steps)
        s = self.system
        h = self.step
        self.gains_T = np.swapaxes(plan.gains, 1, 2).copy()
        # the nominal on the half steps of the fine grid (RK4 stages need the midpoints)
        f = lambda x, u: np.array(s.f(x, u)).ravel()  # noqa: E731
        half = np.empty((2 * self.steps + 1, s.n_states))
        half[0] = problem.start.mean
        for i in range(2 * self.steps):
            u = self.controls[i // (2 * fine_steps)]
            x, hh = half[i], h / 2
            k1 = f(x, u)
            k2 = f(x + 0.5 * hh * k1, u)
            k3 = f(x + 0.5 * hh * k2, u)
            k4 = f(x + hh * k3, u)
            half[i + 1] = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.half = half
        self.nominal = half[::2]
        self.noise_T = sqrt_psd(s.process_noise * h).T.copy()
        self.measured = plan.measured
        self.R_roots = [sqrt_psd(R).T.copy() if m else None
                        for R, m in zip(plan.measurement_noise, self.measured)]
        self.R = plan.measurement_noise
        self.sensing = problem.sensing if true_schedule else None
        if self.sensing is not None:
            self.schedule = "true"
            sensors = [r.R for r in self.sensing.regions] + [self.sensing.outside]
            self.sensors = [None if R is None else (R, sqrt_psd(R).T.copy()) for R in sensors]
        self.moment_offset = self.nominal[self.grid]
        self.held = held
        self._maps = {}

    def _functions(self, c):
        fns = self._maps.get(c)
        if fns is None:
            fns = self._maps[c] = self.system.measurement.map(c)
        return fns

    def run(self, noise, tally):
        s, c = self.system, noise.rows
        n = s.n_states
        MEAS = self._functions(c)
        cons, fine, h = self.problem.constraints, self.fine_steps, self.step
        wrap = s.wrap
        b0 = self.problem.start
        e = noise.normal(n) @ sqrt_psd(b0.Sigma)
        d = noise.normal(n) @ sqrt_psd(b0.Lambda)
        loop = _CompiledStep(s, c, h)
        loop.xh[:c] = self.nominal[0] + d          # the robot's estimate
        loop.x[:c] = loop.xh[:c] + e               # the true state
        loop.P[:c] = b0.Sigma.ravel()              # its filter's covariance
        tally.begin(c)

        def control(k, xh, i2):
            return self.controls[k] - wrap(xh - self.half[i2]) @ self.gains_T[k]

        def moments(i, x, xh):
            tally.moments(wrap(x - self.nominal[i]), wrap(x - xh), wrap(xh - self.nominal[i]))

        x, xh = loop.x[:c], loop.xh[:c]
        tally.record(0, x, cons.control_violations(control(0, xh, 0)))
        moments(0, x, xh)
        for k in range(self.n_intervals):
            # the held feedback is computed at t_k after the update
            held = control(k, xh, 2 * k * fine) if self.held else None
            loop.set_interval(self.controls[k], self.gains_T[k], held)
            for j in range(1, fine + 1):
                i = k * fine + j
                i2 = 2 * i
                loop.dW[:c] = noise.normal(n) @ self.noise_T
                u = loop.step(self.half[i2 - 2], self.half[i2 - 1], self.half[i2])[:c]
                x, xh = loop.x[:c], loop.xh[:c]
                ctrl_bad = cons.control_violations(u)
                if j == fine:
                    z = noise.normal(s.n_outputs)      # drawn measured or not: same streams
                    P = loop.P[:c].reshape(c, n, n)
                    for rows, R, root in self._groups(k, x):
                        xh[rows], P[rows] = self._update(x, xh, P, z, rows, R, root, MEAS)
                    if k + 1 < self.n_intervals:      # the control after the update
                        ctrl_bad = ctrl_bad | cons.control_violations(
                            control(k + 1, xh, i2))
                tally.record(i, x, ctrl_bad)
                if i % self.stride == 0:
                    moments(i, x, xh)
        tally.finish(x)

    def _groups(self, k, x):
        """``(rows, R, root)`` of the rollouts measured at ``t_{k+1}``: all of them by the
        plan's schedule, or grouped by the sensor of each one's true position."""
        if self.sensing is None:
            if self.measured[k]:
                yield slice(None), self.R[k], self.R_roots[k]
            return
        sensor = np.atleast_1d(self.sensing.sensor(x[:, self.position]))
        last = len(self.sensors) - 1
        for i, pair in enumerate(self.sensors):
            rows = np.flatnonzero(sensor == (i if i < last else -1))
            if rows.size and pair is not None:
                yield rows, pair[0], pair[1]

    def _update(self, x, xh, P, z, rows, R, root, MEAS):
        """The robot's EKF update of ``rows``: ``C`` at its estimate, the innovation's angles
        wrapped (the measurement functions are evaluated for every rollout)."""
        n, c = x.shape[1], x.shape[0]
        z_true, _ = MEAS(x.T)
        z_hat, C = MEAS(xh.T)
        C = np.array(C).reshape(-1, c, n).transpose(1, 0, 2)[rows]
        y = wrapped_innovation(self.system, (np.array(z_true).T + z @ root)[rows],
                               np.array(z_hat).T[rows])
        P, L = filter_update(C, R, P[rows])
        xh = xh[rows] + np.einsum("cij,cj->ci", L, y)
        return xh, P


#: Rollouts per call of the compiled closed-loop step.
_LOOP_BLOCK = 500


def _closed_loop_function(system, block):
    """One fine step of ``block`` rollouts of the true closed loop, compiled: the estimate by
    RK4 under ``u = ǔ − K wrap(x̂ − x̌)`` (the control at each stage) or, with ``hold``, under
    each rollout's held control ``uh``; the true state by the stochastic Heun scheme with the
    control at both ends; the filter's covariance by Heun on ``Ṗ = A(x̂)P + PA(x̂)ᵀ + D``."""
    n, m = system.n_states, system.n_controls
    sx = ca.SX.sym
    x, xh, P, dW, uh = sx("x", n), sx("xh", n), sx("P", n * n), sx("dW", n), sx("uh", m)
    xn0, xnm, xn1 = sx("xn0", n), sx("xnm", n), sx("xn1", n)
    un, K, D, h, hold = sx("un", m), sx("K", m, n), sx("D", n, n), sx("h"), sx("hold")
    ang = list(system.angles)

    def wrap(v):
        return ca.vertcat(*[v[i] - 2 * np.pi * ca.floor((v[i] + np.pi) / (2 * np.pi))
                            if i in ang else v[i] for i in range(n)])

    def ctl(y, xn):   # continuous feedback on the estimate, or the held control
        return ca.if_else(hold > 0.5, uh, un - ca.mtimes(K, wrap(y - xn)))

    f = system.f
    lin = system.linearization
    u0 = ctl(xh, xn0)
    k1 = f(xh, u0)
    y = xh + 0.5 * h * k1
    k2 = f(y, ctl(y, xnm))
    y = xh + 0.5 * h * k2
    k3 = f(y, ctl(y, xnm))
    y = xh + h * k3
    k4 = f(y, ctl(y, xn1))
    xh1 = xh + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    u1 = ctl(xh1, xn1)
    f0 = f(x, u0)
    xp = x + h * f0 + dW
    x1 = x + 0.5 * h * (f0 + f(xp, u1)) + dW
    P1 = covariance_heun(lin, xh, u0, xh1, u1, ca.reshape(P, n, n), D, h)
    one = ca.Function("loop_step", [x, xh, P, dW, uh, xn0, xnm, xn1, un, K, D, h, hold],
                      [x1, xh1, ca.vec(P1), u1], {"cse": True})
    name = expression_name("symgbt_loop_", system, one, angles=ang, block=block)

    def build():
        mapped = one.map(block, [False] * 5 + [True] * 8, [False] * 4)
        args = [ca.MX.sym(f"a{i}", mapped.sparsity_in(i)) for i in range(mapped.n_in())]
        return ca.Function(name, args, mapped(*args))

    return compiled_function(name, build)[0]


class _CompiledStep:
    """The compiled closed-loop step on preallocated arrays (rows are rollouts, padded to
    whole blocks of :data:`_LOOP_BLOCK`)."""

    def __init__(self, system, rows, h):
        n, m = system.n_states, system.n_controls
        blocks = -(-rows // _LOOP_BLOCK)
        R = blocks * _LOOP_BLOCK
        self.x, self.xh = np.zeros((R, n)), np.zeros((R, n))
        self.P = np.tile(np.eye(n).ravel(), (R, 1))
        self.dW = np.zeros((R, n))
        self.uh = np.zeros((R, m))
        out = [np.zeros((R, n)), np.zeros((R, n)), np.zeros((R, n * n)), np.zeros((R, m))]
        self._out = out
        self.u = out[3]
        self._nom = [np.zeros(n) for _ in range(3)]
        self._un, self._K = np.zeros(m), np.zeros((n, m))      # K column-major
        self._D = np.ascontiguousarray(system.process_noise)
        self._h = np.array([h])
        self._hold = np.zeros(1)
        fn = _closed_loop_function(system, _LOOP_BLOCK)
        self._calls = []
        for b in range(blocks):
            sl = slice(b * _LOOP_BLOCK, (b + 1) * _LOOP_BLOCK)
            self._calls.append(bind_buffers(
                fn, [self.x[sl], self.xh[sl], self.P[sl], self.dW[sl], self.uh[sl], *self._nom,
                     self._un, self._K, self._D, self._h, self._hold], [a[sl] for a in out]))

    def set_interval(self, u, K_T, held=None):
        """The nominal control and gain (transposed) of the interval, or the held control of
        each rollout (``held``, shape (rows, m))."""
        self._un[:] = u
        self._K[:] = K_T
        self._hold[0] = 0.0 if held is None else 1.0
        if held is not None:
            self.uh[:len(held)] = held

    def step(self, xn0, xnm, xn1):
        """Advance every rollout one fine step (nominal at its start, middle and end); returns
        the control at its end."""
        for a, v in zip(self._nom, (xn0, xnm, xn1)):
            a[:] = v
        for _, ev in self._calls:
            ev()
        self.x[:], self.xh[:], self.P[:] = self._out[0], self._out[1], self._out[2]
        return self.u
