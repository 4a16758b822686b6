"""The belief model of a nonlinear system, linearised along the nominal.

For ``dx = f(x, u) dt + G dw`` (:class:`~symgbt.NonlinearSystem`) the nominal ``x̌`` solves
``ẋ = f(x, ǔ)``; ``A(t) = ∂f/∂x`` and ``B(t) = ∂f/∂u`` along it. On each interval the
feedback gain ``K_k`` is the LQR gain of the linearisation at the interval's start (weights
``system.Qx``, ``system.Ru``), held over the interval; ``Σ`` and ``Λ`` obey Theorem 1's ODEs
with ``A(t), B(t), K_k``, and the Kalman update at ``t_k`` uses ``C = ∂h/∂x`` at the nominal.
This is the expected belief of an extended Kalman filter whose linearisation is exact to
first order around the nominal; the chance constraints are checked on it, at every grid
point with the barrier condition, exactly as for an LTI system. What it guarantees is
therefore a statement about the linearised belief: the Monte-Carlo simulation of the true
nonlinear SDE with the robot's own EKF (:func:`symgbt.montecarlo.evaluate`) measures how far
the true spread is from it.

* :class:`ContinuousNonlinear` (``mode="ct"``): the compiled interval kernel
  (:class:`~symgbt.kernels.LinearisedKernel`: RK4 on the grid, ``h`` and ``ḣ + λh`` by AD
  along the right-hand side), the gain designed per interval on the hot path by compiled
  Newton–Kleinman iterations from a warm start, certified, with the Hamiltonian as the
  fallback (both tested against python-control's ``lqr``).
* :class:`LinearisedSteering`: candidates drawn in ``U`` plus one Gauss–Newton step on the
  linearised reach of the sample.

* :class:`DiscreteNonlinear` (``mode="dt"``): the discrete-time baseline, the discrete EKF
  belief at the measurement times with a discrete LQR gain per interval, held, checked at
  the measurement times only.

A choice of gains per edge (``CheckSettings(gains=[ρ, ...])``) is a choice of LQR designs:
the control weight ``ρ Ru``. RRBT's exact connections are a shooting problem solved by
Gauss–Newton (:meth:`LinearisedSteering.connect`). Convex refinement poses its programs on
the linearisation about the current plan (:meth:`_LinearisedModel.affine_belief`: the
nominal's sensitivities, the plan's covariances held), re-linearised after every accepted
step, and keeps only what the model's own check accepts. Not offered: the certified check
(its bounds assume the exact LTI flow).
"""

from __future__ import annotations

import numpy as np

from .._docs import shared
from .._linalg import dare_gain
from ..barriers import capacity, quantile_risk
from ..belief import BeliefTrajectory, GaussianBelief, IntervalGrid
from ..dynamics import (
    DiscreteNonlinearDynamics,
    NonlinearBeliefDynamics,
    belief_rates,
    kalman_update,
)
from ..errors import ArgumentError
from ..kernels import LinearisedKernel
from ._check import NO_GAIN, VALID, grid_verdict
from ._lanes import sensing_regions
from ._linearised import (
    NEWTON_TOL,
    LinearisedSteering,
    NewtonGain,
    compiled_step,
)
from ._nonlinear_base import _LinearisedModel

__all__ = ["ContinuousNonlinear", "DiscreteNonlinear", "LinearisedSteering"]


@shared
class ContinuousNonlinear(_LinearisedModel):
    """The continuous-time belief of a nonlinear system, linearised along the nominal (see
    the module docstring).

    {nonlinear_model}
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    settings : CheckSettings, optional
        How intervals are checked; the problem's by default.
    """

    mode = "ct"
    capabilities = frozenset({"designs_gains", "gain_choice", "true_schedule", "reference",
                              "connect", "refine"})

    def __init__(self, problem, gain=None, backend="auto", settings=None):
        super().__init__(problem, gain, backend, settings)
        self._kernel = None
        self._barrier = self.settings.check == "barrier"

    @classmethod
    def dense_means(cls, plan):
        return plan.belief.means

    # ---------------------------------------------------------------- checking
    @property
    def kernel(self):
        """The compiled interval kernel (built on first use)."""
        if self._kernel is None:
            self.prepare()
        return self._kernel

    def prepare(self, many=False):
        if self._newton_ok and self._newton is None:
            self._newton = NewtonGain(self.system, self.backend)
        if self._kernel is None:
            self._kernel = k = self._linearised_kernel(self.settings.risk)
            out = k._result
            self._h, self._cond, self._cap, self._risk = (out.h, out.condition, out.capacity,
                                                          out.risk)
            self._end = (out.mean, out.Sigma, out.Lambda)
            self._sensor = None
            self._run = False                # the compiled run, built on the first edge

    def _compiled_run(self):
        """The kernel's compiled runs with their gains designed in the loop
        (:meth:`LinearisedKernel.runner`), or None (no compiler, the SX backend, or gains
        that need the Hamiltonian: state weights not positive definite)."""
        if self._run is False:
            self._run = None if not self._newton_ok else self._kernel.runner(
                self._newton.loop_parts(), self._p_safe, NEWTON_TOL, sensing_regions(self))
        return self._run

    def _ends(self, mean, Sigma, Lambda, controls, gain, each):
        # a run under one design: its gains and checks in one compiled call, each interval's
        # gain from the previous one's as interval_gain designs them one by one, the warm
        # starts and the measurement left as the checks one by one leave them; an interval
        # whose gain the Newton iterations do not accept, and the rest, one by one
        if self._kernel is None:
            self.prepare()
        run = None if each or not len(controls) else self._compiled_run()
        K0 = None if run is None else self._warm.get(self._key(mean, gain),
                                                      self._K_last[gain])
        if K0 is None:
            yield from super()._ends(mean, Sigma, Lambda, controls, gain, each)
            return
        k = self._kernel
        k.load_belief(mean, Sigma, Lambda)
        self._newton.set_weight(self._weights[gain])
        run.sensor = self._sensor
        X, S, L, Ks, done, status = run(np.asarray(controls, dtype=float), K0)
        self._sensor = run.sensor
        start = mean
        for j in range(done):
            self._remember(self._key(start, gain), Ks[j], gain)
            self._warm[self._key(X[j], gain)] = Ks[j]
            start = X[j]
            yield X[j], S[j], L[j]
        if status == 1:                        # interval `done` fails: the kernel's outputs
            K = k.gain.copy()
            self._remember(self._key(start, gain), K, gain)
            self._warm[self._key(k.end_mean, gain)] = K
            yield self._failures[grid_verdict(self._h, self._cond, self._cap, self._risk,
                                              self._barrier, self._p_safe)]
        elif status == 2:                      # its gain from the Hamiltonian, one by one
            if done:
                Sigma, Lambda = S[done - 1], L[done - 1]
            yield from super()._ends(start, Sigma, Lambda, controls[done:], gain, each)

    def _linearised_kernel(self, risk):
        p, st = self.problem, self.settings
        return LinearisedKernel(self.system, p.constraints, p.quantiles, substeps=st.substeps,
                                barrier_rate=st.rate(self.system.dt), risk=risk,
                                check=st.check, backend=self.backend)

    def _check(self, mean, Sigma, Lambda, u, gain):
        if self._kernel is None:
            self.prepare()
        K = self.interval_gain(mean, u, gain)
        if K is None:
            return NO_GAIN
        k = self._kernel
        out = k(mean, Sigma, Lambda, u, K)
        if self.sensing is not None:
            # the nominal's end decides the measurement; the mean does not depend on it
            i = self.sensing.sensor(out.mean[list(self.system.position)])
            if i != self._sensor:
                k.set_measurement(self.sensing.noise(i))
                self._sensor = i
                k(mean, Sigma, Lambda, u, K)
        if self._newton_ok:   # the next interval of the edge starts from there
            self._warm[self._key(out.mean, gain)] = K
        return grid_verdict(self._h, self._cond, self._cap, self._risk, self._barrier,
                            self._p_safe)

    def _check_points(self):
        return np.arange(self.substeps + 1)            # every grid point

    _control_points = _check_points

    def interval_grid(self, mean, Sigma, Lambda, u, gain=0):
        K = self.interval_gain(mean, u, gain)
        if K is None:
            raise ArgumentError("u must keep the linearisation stabilisable at the interval's "
                                "start; no LQR gain stabilises it there.", "u")
        X, Sg, Lg = self.dynamics.grid(mean, Sigma, Lambda, u, K, self.substeps)
        if self.settings.check == "dense":
            return IntervalGrid(self.taus, X, None, Sg + Lg, None, None)
        Xd, Sd, Ld = belief_rates(self.system, X, Sg, Lg, u, K)
        return IntervalGrid(self.taus, X, Xd, Sg + Lg, Sd + Ld,
                            float(self.settings.rate(self.system.dt)))

    def _held(self, i, x, S, L, u, gain, R, rated):
        """The covariances of interval ``i`` at the linearisation point: the grid's (before
        the update at its end), their rates, the feedback's control covariance, and the
        covariances after the update."""
        K = self.interval_gain(x, u, gain)
        if K is None:
            raise ArgumentError(f"controls must keep the linearisation stabilisable at the "
                                f"start of every interval; no LQR gain stabilises interval "
                                f"{i}.", "controls")
        X, Sg, Lg, post = self.dynamics.interval(GaussianBelief(x, S, L), u, K,
                                                 self.substeps, R)
        cov = dict(Gamma=Sg + Lg, control_cov=K @ Lg @ K.T)
        if rated:
            _, Sd, Ld = belief_rates(self.system, X, Sg, Lg, u, K)
            cov["Gamma_rate"] = Sd + Ld
            cov["control_rate"] = K @ Ld @ K.T
        return dict(points=self._check_points(), covariances=cov,
                    next=(post.Sigma, post.Lambda))

    @shared
    def reference(self, mean, Sigma, Lambda, u, risk=None, gain=0):
        """The interval of :meth:`check` with its outputs copied (the kernel of the tight
        allocation when ``risk="tight"``, for the capacities).

        {interval}
        risk : {"uniform", "tight"}, optional
            The problem's allocation by default.
        gain : int
            Unused (one gain per interval, designed at its start).

        Returns
        -------
        IntervalOutput
        """
        risk = self.settings.risk if risk is None else risk
        K = self.interval_gain(mean, u, gain)
        if K is None:
            raise ArgumentError("u must keep the linearisation stabilisable at the interval's "
                                "start; no LQR gain stabilises it there.", "u")
        k = self._linearised_kernel(risk)
        k.set_measurement(self.end_noise(mean, u, K))
        return k(mean, Sigma, Lambda, u, K).copy()

    def trajectory(self, controls, gains=None):
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:
            return self._start_trajectory(controls)
        return self.dynamics.propagate(self.problem.start, controls, substeps=self.substeps,
                                       schedule=self.schedule(controls),
                                       weights=self._interval_weights(gains, len(controls)))


@shared
class DiscreteNonlinear(_LinearisedModel):
    """The discrete-time baseline for a nonlinear system (``mode="dt"``): the discrete EKF
    belief at the measurement times (:class:`~symgbt.dynamics.DiscreteNonlinearDynamics`:
    ``x_{k+1}`` by the flow, ``Σ⁻ = FΣ⁺Fᵀ + W``, ``Λ⁻ = (F − HK_d)Λ⁺(F − HK_d)ᵀ`` with the
    flow's Jacobians ``F, H`` and the discrete LQR gain ``K_d`` of ``(F, H)`` at each
    interval's start, held), checked at the measurement times only: the states and the held
    control at ``t_k``, the states at ``t_{k+1}``. The nominal, its lengths, the steering and
    the sensing are the continuous-time model's.

    {nonlinear_model}
    backend : {"auto", "jit", "sx"}
        Unused (the check has no compiled kernel: two points, in numpy).
    settings : CheckSettings, optional
        How intervals are checked (its ``risk``); the problem's by default.
    """

    mode = "dt"
    capabilities = frozenset({"designs_gains", "gain_choice", "held_feedback",
                              "true_schedule", "connect", "refine"})
    dense_grid = False
    _dynamics_class = DiscreteNonlinearDynamics

    def __init__(self, problem, gain=None, backend="auto", settings=None):
        super().__init__(problem, gain, backend, settings)
        self.discrete = DiscreteNonlinearDynamics(self.system, substeps=self.substeps)
        self._dstep = None
        p = problem
        self._ns = p.constraints.n_state
        self._c = p.quantiles
        self._tight = self.settings.risk == "tight"

    @classmethod
    def dense_means(cls, plan):
        s = plan.system
        zero = np.zeros((plan.n_intervals, s.n_controls, s.n_states))
        return NonlinearBeliefDynamics(s).propagate(plan.belief[0], plan.controls,
                                                    substeps=plan.substeps, gains=zero).means

    @property
    def kernel(self):
        """None: the discrete-time check evaluates two points in numpy."""
        return None

    def prepare(self, many=False):
        if self._dstep is None:
            self._dstep = compiled_step(self.system, self.substeps, self.backend)

    def _terms(self, x, G, u=None, K=None, L=None):
        cons = self.constraints
        z = np.zeros((1, x.shape[0]))
        zz = np.zeros((1,) + G.shape)
        parts = [cons.state_terms(x[None], z, G[None], zz)]
        if u is not None and cons.beta.shape[0]:
            parts.append(cons.control_terms(u, K, L[None], zz))
        return [np.concatenate([q[i] for q in parts], axis=1)[0] for i in (0, 1)]

    def _predict(self, mean, Sigma, Lambda, u, gain=0):
        """``(x, K, Σ⁻, Λ⁻)`` at ``t_{k+1}`` before its update, or None without a gain."""
        self.prepare()
        x, F, H, W = self._dstep(mean, u, self.system.dt)
        x = x[:, 0].copy()
        K = dare_gain(F, H, self.system.Qx, self._weights[gain])
        if K is None:
            return None
        Fc = F - H @ K
        return x, K, F @ Sigma @ F.T + W, Fc @ Lambda @ Fc.T

    def _update(self, x, Sm, Lm):
        R = self.system.R if self.sensing is None else self.sensing.noise(
            self.sensing.sensor(x[list(self.system.position)]))
        if R is not None:
            C = self.system.output_jacobian(x)
            Sm, Lm = kalman_update(C, R, Sm, Lm)
        return x, 0.5 * (Sm + Sm.T), 0.5 * (Lm + Lm.T)

    def _check(self, mean, Sigma, Lambda, u, gain):
        self._end = None                 # computed only for a valid interval
        step = self._predict(mean, Sigma, Lambda, u, gain)
        if step is None:
            return NO_GAIN
        x, K, Sm, Lm = step
        m0, s0 = self._terms(mean, Sigma + Lambda, u, K, Lambda)      # t_k: states, control
        m1, s1 = self._terms(x, Sm + Lm)                              # t_{k+1}: states
        ns = self._ns
        if self._tight:
            r0 = quantile_risk(capacity(m0, s0, 0.0, 0.0, 1.0, check="dense"))
            r1 = quantile_risk(capacity(m1, s1, 0.0, 0.0, 1.0, check="dense"))
            if r0.sum() > self._p_safe:
                return int(np.argmax(r0))
            if r1.sum() > self._p_safe:
                return int(np.argmax(r1))
        else:
            h0, h1 = m0 - self._c * s0, m1 - self._c[:ns] * s1
            if h0.min() < 0.0:
                return int(np.argmax(h0 < 0.0))
            if h1.min() < 0.0:
                return int(np.argmax(h1 < 0.0))
        self._end = self._update(x, Sm, Lm)
        return VALID

    def _check_points(self):
        return np.array([0, self.substeps])       # t_k and t_{k+1} on the nominal's grid

    def _control_points(self):
        return np.array([0])                      # the held feedback at t_k

    def interval_grid(self, mean, Sigma, Lambda, u, gain=0):
        x1, _, Sm, Lm = self._predicted(mean, Sigma, Lambda, u, gain)
        return IntervalGrid(np.array([0.0, self.system.dt]), np.stack([mean, x1]), None,
                            np.stack([Sigma + Lambda, Sm + Lm]), None, None)

    def _held(self, i, x, S, L, u, gain, R, rated):
        """The covariances of interval ``i`` at its two check points, the held feedback's
        control covariance at ``t_k`` and the covariances after the update."""
        step = self._predict(x, S, L, u, gain)
        if step is None:
            raise ArgumentError(f"controls must keep the linearisation stabilisable at the "
                                f"start of every interval; no discrete LQR gain stabilises "
                                f"interval {i}.", "controls")
        x1, K, Sm, Lm = step
        if R is not None:
            C = self.system.output_jacobian(x1)
            Sm, Lm = kalman_update(C, R, Sm, Lm)
        return dict(points=self._check_points(),
                    covariances=dict(Gamma=np.stack([S + L, step[2] + step[3]]),
                                     control_cov=(K @ L @ K.T)[None]),
                    next=(0.5 * (Sm + Sm.T), 0.5 * (Lm + Lm.T)))

    def _design(self, mean, u, gain):
        n = self.system.n_states
        step = self._predict(mean, np.zeros((n, n)), np.zeros((n, n)), u, gain)
        return None if step is None else step[1]

    def end_belief(self, mean, Sigma, Lambda, u, gain=0):
        x, _, Sm, Lm = self._predicted(mean, Sigma, Lambda, u, gain)
        return self._update(x, Sm, Lm)

    def _predicted(self, mean, Sigma, Lambda, u, gain):
        """:meth:`_predict`, or the error of an interval without a stabilising gain."""
        step = self._predict(mean, Sigma, Lambda, u, gain)
        if step is None:
            raise ArgumentError("u must keep the linearisation stabilisable at the interval's "
                                "start; no discrete LQR gain stabilises it there.", "u")
        return step

    def trajectory(self, controls, gains=None):
        start = self.problem.start
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:
            return BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                    start.Lambda[None], controls=controls,
                                    dynamics=self.discrete)
        return self.discrete.propagate(start, controls, schedule=self.schedule(controls),
                                       weights=self._interval_weights(gains, len(controls)))


