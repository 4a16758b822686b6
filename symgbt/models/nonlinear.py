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

Not offered for nonlinear systems: the certified check, convex refinement (the mean is not
affine in the controls), RRBT's exact connections and a choice of gains per edge.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._linalg import care_gain, dare_gain
from ..barriers import capacity, quantile_risk
from ..belief import BeliefTrajectory
from ..dynamics import DiscreteNonlinearDynamics, NonlinearBeliefDynamics, kalman_update
from ..errors import ArgumentError
from ..geometry import Box
from ..kernels import LinearisedKernel, bind_buffers
from ..sensing import Schedule
from ._base import BeliefModel, grid_verdict
from .lti import control_spread

__all__ = ["ContinuousNonlinear", "DiscreteNonlinear", "LinearisedSteering"]


class LinearisedFeedback:
    """``u = ǔ_k − K_k (x̂ − x̌)`` with the plan's gain on each interval (``d = x̂ − x̌``,
    angles wrapped by the caller), on the continuously predicted estimate or, ``held``,
    computed at ``t_k`` after the update and held.

    Parameters
    ----------
    controls : ndarray, shape (k, m)
        Nominal controls.
    gains : ndarray, shape (k, m, n)
        The gain of each interval.
    held : bool
        Whether the feedback is held over each interval.
    """

    def __init__(self, controls, gains, held=False):
        self.held = bool(held)
        self.controls = np.asarray(controls, float)
        self.gains = np.asarray(gains, float)
        self.gains_T = np.swapaxes(self.gains, 1, 2).copy()

    def control(self, k, d):
        """The control of interval ``k`` for deviations ``d`` (shape (c, n)); shape (c, m)."""
        return self.controls[k] - d @ self.gains_T[k]


class ContinuousNonlinear(BeliefModel):
    """The continuous-time belief of a nonlinear system, linearised along the nominal (see
    the module docstring).

    Parameters
    ----------
    problem : Problem
        A problem with a :class:`~symgbt.NonlinearSystem`.
    gain : None
        Refused when given: the gains are designed per interval.
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    """

    mode = "ct"
    designs_gains = True

    def __init__(self, problem, gain=None, backend="auto"):
        super().__init__(problem, backend)
        if gain is not None:
            raise ArgumentError("gain must be None for a nonlinear system: its gain is the LQR "
                                "gain of the linearisation at each interval's start (set the "
                                "weights with NonlinearSystem(Qx=, Ru=)); got a gain.", "gain")
        self.system = s = problem.system
        self.gain = problem.gain
        self.gains = self.gain[None]
        self.substeps = problem.substeps
        self.sensing = problem.sensing
        self.dynamics = NonlinearBeliefDynamics(s)
        self._kernel = None
        self.end = None
        self._p_safe = problem.p_safe
        self._barrier = problem.check == "barrier"
        cons = problem.constraints
        # where no gain stabilises the linearisation the interval fails on its first
        # control face (no controller exists there)
        ctrl = np.flatnonzero(~cons.state_mask)
        self._no_gain = int(ctrl[0]) if ctrl.size else 0
        # the linearisation, evaluated through preallocated buffers (the hot path)
        n, m = s.n_states, s.n_controls
        self._lin_x, self._lin_u = np.zeros(n), np.zeros(m)
        self._lin_f, self._lin_A, self._lin_B = np.zeros(n), np.zeros(n * n), np.zeros(n * m)
        self._lin_buf, self._lin_eval = bind_buffers(
            s.linearization, (self._lin_x, self._lin_u), (self._lin_f, self._lin_A, self._lin_B))
        self._length = None
        self._sensor = None
        # the compiled Newton–Kleinman gain (positive definite state weights only: then a
        # positive definite Lyapunov solution proves the closed loop stable)
        self._K_last = None
        self._warm = {}
        self._newton = None          # built by prepare() or on the first gain
        self._newton_ok = bool(np.linalg.eigvalsh(s.Qx)[0] > 0.0)

    # ---------------------------------------------------------------- pieces
    @classmethod
    def belief_dynamics(cls, system, gain):
        return NonlinearBeliefDynamics(system, gain)

    @classmethod
    def grid_points(cls, n_intervals, substeps):
        return n_intervals * substeps + 1

    @classmethod
    def dense_means(cls, plan):
        return plan.belief.means

    def interval_gain(self, mean, u):
        """The LQR gain of the linearisation at ``(mean, u)`` (the interval's gain), or None
        where it is not stabilisable.

        The hot path: Newton–Kleinman iterations from the last gain, compiled
        (:func:`_newton_gain`), accepted when the Riccati residual is below ``1e-11`` of its
        terms and the solution positive definite (then by Lyapunov's theorem the closed
        loop is stable and the solution the stabilising one); otherwise from the Hamiltonian
        (:func:`symgbt._linalg.care_gain`).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            The interval's start.
        u : ndarray, shape (m,)
            Its nominal control.

        Returns
        -------
        ndarray, shape (m, n), or None
        """
        n, m = self.system.n_states, self.system.n_controls
        if self._newton_ok:
            if self._newton is None:
                self._newton = _NewtonGain(self.system, self.backend)
            # warm start: the gain last designed from this mean (an edge from the same node)
            # or at the interval before it (the same edge), else the last one
            key = mean.tobytes()
            K0 = self._warm.get(key, self._K_last)
            if K0 is not None:
                K, res, minor = self._newton(mean, u, K0)
                if res[0, 0] <= 1e-11 and minor[0, 0] > 0.0:
                    return self._remember(key, K.copy())
        self._lin_x[:] = mean
        self._lin_u[:] = u
        self._lin_eval()
        A = self._lin_A.reshape(n, n, order="F")
        B = self._lin_B.reshape(m, n).T
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            return None
        K = care_gain(A, B, self.system.Qx, self.system.Ru)
        if K is not None and self._newton_ok:
            self._remember(mean.tobytes(), K)
        return K

    def _remember(self, key, K):
        if len(self._warm) > 200000:
            self._warm.clear()
        self._warm[key] = self._K_last = K
        return K

    def check_feasible(self):
        """Nothing to rule out in advance: a nonlinear belief has no steady state to test
        (the start's linearisation was checked by the problem); intervals whose
        linearisation cannot be stabilised fail their check."""
        return None

    def steering(self, max_steps):
        return LinearisedSteering(self, max_steps)

    def interval_length(self, mean, u):
        if self._length is None:
            self._length = _Buffered(_length_function(self.system))
        return float(self._length(mean, u)[0][0, 0])

    # ---------------------------------------------------------------- checking
    @property
    def kernel(self):
        """The compiled interval kernel (built on first use)."""
        if self._kernel is None:
            self.prepare()
        return self._kernel

    def prepare(self):
        if self._newton_ok and self._newton is None:
            self._newton = _NewtonGain(self.system, self.backend)
        if self._kernel is None:
            p = self.problem
            self._kernel = k = LinearisedKernel(
                self.system, p.constraints, p.quantiles, substeps=p.substeps,
                barrier_rate=p.barrier_rate, risk=p.risk, check=p.check, backend=self.backend)
            out = k._result
            self._h, self._cond, self._cap, self._risk = (out.h, out.condition, out.capacity,
                                                          out.risk)
            self.end = (out.mean, out.Sigma, out.Lambda)
            self._sensor = None

    def check(self, mean, Sigma, Lambda, u, gain=0):
        if self._kernel is None:
            self.prepare()
        K = self.interval_gain(mean, u)
        if K is None:
            return self._no_gain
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
            self._warm[out.mean.tobytes()] = K
        return grid_verdict(self._h, self._cond, self._cap, self._risk, self._barrier,
                            self._p_safe)

    def reference(self, mean, Sigma, Lambda, u, risk=None, gain=0):
        """The interval of :meth:`check` with its outputs copied (the kernel of the tight
        allocation when ``risk="tight"``, for the capacities).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        Sigma, Lambda : ndarray, shape (n, n)
            Covariances there.
        u : ndarray, shape (m,)
            Nominal control.
        risk : {"uniform", "tight"}, optional
            The problem's allocation by default.
        gain : int
            Unused (one gain per interval, designed at its start).

        Returns
        -------
        IntervalOutput
        """
        p = self.problem
        risk = p.risk if risk is None else risk
        K = self.interval_gain(mean, u)
        if K is None:
            raise ArgumentError("u must keep the linearisation stabilisable at the interval's "
                                "start; no LQR gain stabilises it there.", "u")
        k = LinearisedKernel(self.system, p.constraints, p.quantiles, substeps=p.substeps,
                             barrier_rate=p.barrier_rate, risk=risk, check=p.check,
                             backend=self.backend)
        k.set_measurement(self.end_noise(mean, u, K))
        return k(mean, Sigma, Lambda, u, K).copy()

    @property
    def taus(self):
        """The grid times of one interval."""
        return np.linspace(0.0, self.system.dt, self.substeps + 1)

    def end_noise(self, mean, u, K=None):
        """The measurement covariance at the end of an interval (None: no measurement).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the interval's start.
        u : ndarray, shape (m,)
            Nominal control.
        K : ndarray, optional
            Unused by the mean (which the measurement is decided by).

        Returns
        -------
        ndarray or None
        """
        if self.sensing is None:
            return self.system.R
        from ..belief import GaussianBelief

        n = self.system.n_states
        b = GaussianBelief(mean, np.eye(n))
        X, _, _, _ = self.dynamics.interval(b, u, np.zeros((self.system.n_controls, n)),
                                            self.substeps, None)
        return self.sensing.noise(self.sensing.sensor(X[-1][list(self.system.position)]))

    # ---------------------------------------------------------------- plans
    def schedule(self, controls):
        """The measurements of a plan at ``t_1 .. t_k``, decided by its nominal.

        Parameters
        ----------
        controls : array_like, shape (k, m)
            Nominal controls from the problem's start.

        Returns
        -------
        Schedule or None
        """
        if self.sensing is None:
            return None
        controls = np.asarray(controls, float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:
            return Schedule([])
        ends = self._nominal(controls)[self.substeps::self.substeps]
        return self.sensing.schedule(ends[:, list(self.system.position)])

    def _nominal(self, controls):
        """The nominal means on the dense grid under ``controls`` (no gain needed)."""
        s = self.system
        zero = np.zeros((len(controls), s.n_controls, s.n_states))
        return self.dynamics.propagate(self.problem.start, controls, substeps=self.substeps,
                                       schedule=Schedule([None] * len(controls)),
                                       gains=zero).means

    def trajectory(self, controls, gains=None):
        start = self.problem.start
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:
            return BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                    start.Lambda[None], controls=controls,
                                    dynamics=self.dynamics)
        return self.dynamics.propagate(start, controls, substeps=self.substeps,
                                       schedule=self.schedule(controls))

    def plan_gains(self, trajectory, gains=None):
        """The gain of each interval of a plan: those its trajectory designed.

        Parameters
        ----------
        trajectory : BeliefTrajectory
            From :meth:`trajectory`.
        gains : array_like of int, optional
            Unused.

        Returns
        -------
        ndarray, shape (k, m, n)
        """
        dyn = trajectory.dynamics
        if not isinstance(dyn, list):
            return np.zeros((0, self.system.n_controls, self.system.n_states))
        return np.array([d.K for d in dyn])

    def feedback(self, controls, fine_steps, gains=None):
        """The controller of the plan: ``u = ǔ_k − K_k (x̂ − x̌)``.

        Parameters
        ----------
        controls : ndarray, shape (k, m)
            Nominal controls.
        fine_steps : int
            Fine steps per interval (unused: the feedback acts on the estimate at each).
        gains : ndarray, shape (k, m, n)
            The plan's gains (:attr:`symgbt.Plan.gains`).

        Returns
        -------
        LinearisedFeedback
        """
        if gains is None or np.ndim(gains) != 3:
            raise ArgumentError("gains must be the plan's gains, shape (k, m, n), for a "
                                "nonlinear model.", "gains")
        return LinearisedFeedback(controls, gains, held=self.held_feedback)


class DiscreteNonlinear(ContinuousNonlinear):
    """The discrete-time baseline for a nonlinear system (``mode="dt"``): the discrete EKF
    belief at the measurement times (:class:`~symgbt.dynamics.DiscreteNonlinearDynamics`:
    ``x_{k+1}`` by the flow, ``Σ⁻ = FΣ⁺Fᵀ + W``, ``Λ⁻ = (F − HK_d)Λ⁺(F − HK_d)ᵀ`` with the
    flow's Jacobians ``F, H`` and the discrete LQR gain ``K_d`` of ``(F, H)`` at each
    interval's start, held), checked at the measurement times only: the states and the held
    control at ``t_k``, the states at ``t_{k+1}``. The nominal, its lengths, the steering and
    the sensing are the continuous-time model's.

    Parameters
    ----------
    problem : Problem
        A problem with a :class:`~symgbt.NonlinearSystem`.
    gain : None
        Refused when given: the gains are designed per interval.
    backend : {"auto", "jit", "sx"}
        Unused (the check has no compiled kernel: two points, in numpy).
    """

    mode = "dt"
    held_feedback = True

    def __init__(self, problem, gain=None, backend="auto"):
        super().__init__(problem, gain, backend)
        self.discrete = DiscreteNonlinearDynamics(self.system, substeps=self.substeps)
        self._dstep = None
        p = problem
        self._ns = p.constraints.n_state
        self._c = p.quantiles
        self._tight = p.risk == "tight"

    @classmethod
    def belief_dynamics(cls, system, gain):
        return DiscreteNonlinearDynamics(system, gain)

    @classmethod
    def grid_points(cls, n_intervals, substeps):
        return n_intervals + 1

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

    def prepare(self):
        if self._dstep is None:
            from ..dynamics import _discrete_function

            self._dstep = _Buffered(_discrete_function(self.system, self.substeps))

    def _terms(self, x, G, u=None, K=None, L=None):
        cons = self.constraints
        z = np.zeros((1, x.shape[0]))
        zz = np.zeros((1,) + G.shape)
        parts = [cons.state_terms(x[None], z, G[None], zz)]
        if u is not None and cons.beta.shape[0]:
            parts.append(cons.control_terms(u, K, L[None], zz))
        return [np.concatenate([q[i] for q in parts], axis=1)[0] for i in (0, 1)]

    def check(self, mean, Sigma, Lambda, u, gain=0):
        self.prepare()
        x, F, H, W = self._dstep(mean, u, self.system.dt)
        x = x[:, 0].copy()
        K = dare_gain(F, H, self.system.Qx, self.system.Ru)
        if K is None:
            return self._no_gain
        Fc = F - H @ K
        Sm = F @ Sigma @ F.T + W
        Lm = Fc @ Lambda @ Fc.T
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
        R = self.system.R if self.sensing is None else self.sensing.noise(
            self.sensing.sensor(x[list(self.system.position)]))
        if R is not None:
            C = np.array(self.system.measurement(x)[1], dtype=float)
            Sm, Lm = kalman_update(C, R, Sm, Lm)
        self.end = (x, 0.5 * (Sm + Sm.T), 0.5 * (Lm + Lm.T))
        return -1

    def reference(self, mean, Sigma, Lambda, u, risk=None, gain=0):
        raise ArgumentError("plan must be of a model with a dense grid for its barrier figure; "
                            "the discrete-time model of a nonlinear system checks the "
                            "measurement times only.", "plan")

    def trajectory(self, controls, gains=None):
        start = self.problem.start
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:
            return BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                    start.Lambda[None], controls=controls,
                                    dynamics=self.discrete)
        return self.discrete.propagate(start, controls, schedule=self.schedule(controls))


def _rk4(f, x, u, h, steps):
    for _ in range(steps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _control_spread_along(model, intervals):
    """The largest spread ``sqrt(βⱼᵀKΛKᵀβⱼ)`` of the feedback's control along each face of
    ``U`` over ``intervals`` intervals from the start under ``u_ref`` and under the centre of
    ``U``'s bounding box (the system's ``R`` at every measurement). The spread grows with
    the speed for a wheeled robot; at the corners of ``U`` it would leave no room to turn,
    so the steering box is a compromise and the check has the last word."""
    s, p = model.system, model.problem
    dyn = model.dynamics
    U = p.control_bounds
    lo, hi = U.bounding_box()
    sig = np.zeros(len(U.unit_faces[1]))
    for u in (s.u_ref, 0.5 * (lo + hi)):
        b = p.start
        for _ in range(intervals):
            K = s.gain_at(b.mean, u)
            if K is None:
                break
            _, _, L, b = dyn.interval(b, u, K, model.substeps)
            sig = np.maximum(sig, control_spread(U, K, L))
    return sig


#: Newton–Kleinman iterations of the compiled gain (quadratic convergence from the last
#: interval's gain; the residual test decides).
_NEWTON_ITERATIONS = 4


def _newton_gain(system, iterations):
    """``(x, u, K0, Qx, Ru) -> (K, residual, minor)``: Newton–Kleinman on the Riccati equation
    of the linearisation at ``(x, u)`` from ``K0``: solve ``A_clᵀP + PA_cl + Qx + KᵀRuK = 0``
    (``A_cl = A − BK``, as a linear system in ``vec P``), then ``K = Ru⁻¹BᵀP``. ``residual``
    is the largest Riccati residual over ``1 + max|P|``, ``minor`` the smallest leading
    principal minor of ``P`` (all positive: ``P ≻ 0``)."""
    n, m = system.n_states, system.n_controls
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    K0, Qx, Ru = ca.SX.sym("K0", m, n), ca.SX.sym("Qx", n, n), ca.SX.sym("Ru", m, m)
    _, A, B = system.linearization(x, u)
    Ri = ca.inv(Ru)
    eye = ca.DM.eye(n)
    K = K0
    P = None
    for _ in range(iterations):
        Acl = A - ca.mtimes(B, K)
        M = Qx + ca.mtimes(ca.mtimes(K.T, Ru), K)
        lyap = ca.kron(eye, Acl.T) + ca.kron(Acl.T, eye)
        P = ca.reshape(ca.solve(lyap, -ca.vec(M)), n, n)
        P = 0.5 * (P + P.T)
        K = ca.mtimes(ca.mtimes(Ri, B.T), P)
    res = (ca.mtimes(A.T, P) + ca.mtimes(P, A)
           - ca.mtimes(ca.mtimes(ca.mtimes(P, B), Ri), ca.mtimes(B.T, P)) + Qx)
    scale = 1 + ca.mmax(ca.fabs(P))
    minors = [ca.det(P[:i, :i]) for i in range(1, n + 1)]
    return ca.Function("newton_gain", [x, u, K0, Qx, Ru],
                       [K, ca.mmax(ca.fabs(res)) / scale, ca.mmin(ca.vertcat(*minors))],
                       ["x", "u", "K0", "Qx", "Ru"], ["K", "residual", "minor"], {"cse": True})


class _NewtonGain:
    """The compiled :func:`_newton_gain` of a system, called through buffers."""

    def __init__(self, system, backend="auto"):
        from ..kernels import compiled_function, signature

        name = "symgbt_gain_" + signature({"system": system.signature,
                                           "iterations": _NEWTON_ITERATIONS,
                                           "n": system.n_states, "m": system.n_controls})
        fn, _, _ = compiled_function(name, lambda: _rename(
            _newton_gain(system, _NEWTON_ITERATIONS), name), backend)
        self._call = _Buffered(fn)
        self._Qx, self._Ru = system.Qx, system.Ru

    def __call__(self, x, u, K0):
        return self._call(x, u, K0, self._Qx, self._Ru)


def _rename(fn, name):
    """``fn`` under another name (the compiled library's)."""
    args = [ca.SX.sym(f"a{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(name, args, fn(*args), fn.name_in(), fn.name_out())


class _Buffered:
    """A CasADi function called through preallocated buffers (no argument conversion):
    ``f(*arrays)`` copies the inputs in (vectors as they are, matrices column-major) and
    returns views of the outputs (column-major, their shapes), overwritten by the next call."""

    def __init__(self, fn):
        self._ins = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        outs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._views = [o.reshape(fn.size_out(i), order="F") for i, o in enumerate(outs)]
        self._buf, self._eval = bind_buffers(fn, self._ins, outs)

    def __call__(self, *args):
        for a, v in zip(self._ins, args):
            if np.ndim(v) == 2:
                a.reshape(v.shape[::-1])[...] = v.T
            else:
                a[:] = v
        self._eval()
        return self._views


#: RK4 steps per interval of the steering's rollouts and of the path length (proposals and
#: costs, not the belief: the check integrates it on its own grid).
_COARSE_STEPS = 4


def _length_function(system):
    """``(x, u) -> ∫ ‖ṗ‖ dt`` over one interval (the path length of the nominal)."""
    n = system.n_states
    pos = list(system.position)
    z, u = ca.SX.sym("z", n + 1), ca.SX.sym("u", system.n_controls)

    def rhs(zz, uu):
        xd = system.f(zz[:n], uu)
        return ca.vertcat(xd, ca.norm_2(xd[pos]))

    zT = _rk4(rhs, z, u, system.dt / _COARSE_STEPS, _COARSE_STEPS)
    x = ca.SX.sym("x", n)
    return ca.Function("length", [x, u], [ca.substitute(zT[n], z, ca.vertcat(x, 0))])


class LinearisedSteering:
    """The steering of one search for a nonlinear model.

    The controls drawn in the bounding box of ``U`` (those inside ``U``), clipped into ``U``
    tightened by the feedback's control spread (estimated once over 20 intervals from the
    start under a few held controls, as the LTI steering does with its transient), are
    rolled out over the edge's ``k`` intervals (RK4, :data:`_COARSE_STEPS` steps per interval:
    the steering only proposes, the check integrates the belief on its grid); the one ending
    nearest the sample is then improved by one Gauss–Newton step on the linearised reach,
    ``Δu = J⁺ (s − p(u))`` with ``J = ∂p/∂u`` by AD, clipped into the bounding box and kept
    when its end is nearer. The sampled coordinates are the problem's
    (:attr:`~symgbt.Problem.sample_indices`). The rollouts of every candidate over every edge
    length up to ``max_steps`` are one compiled function (:func:`_rollouts`).

    Parameters
    ----------
    model : ContinuousNonlinear
        The model.
    max_steps : int
        Most intervals of one edge.

    Attributes
    ----------
    reach : float
        The largest distance the sampled coordinates move from the start in one edge of
        ``max_steps`` intervals, over the corners of ``U``'s bounding box.
    """

    def __init__(self, model, max_steps):
        p, s = model.problem, model.system
        self.system, self.max_steps = s, max_steps
        self.idx = list(p.sample_indices)
        self.U = p.control_bounds
        self._box = isinstance(self.U, Box)
        self.lo, self.hi = self.U.bounding_box()
        self._H, self._g = self.U.unit_faces
        if self._box:   # U tightened by the spread of the feedback's control
            sig = _control_spread_along(model, 20)
            c = p.quantiles[~p.state_columns] * sig
            d = self.U.dim
            lo, hi = self.U.lo + c[d:], self.U.hi - c[:d]
            ok = lo < hi
            self.lo, self.hi = np.where(ok, lo, self.lo), np.where(ok, hi, self.hi)
        self.m = s.n_controls
        self.d = len(self.idx)
        self._backend = model.backend
        self._fns = {}
        corners = np.array(np.meshgrid(*zip(self.lo, self.hi))).reshape(self.m, -1).T
        x0 = p.start.mean
        P, _ = self._rollouts(len(corners))(x0, corners.T)
        ends = P[:, (max_steps - 1)::max_steps]
        self.reach = float(np.max(np.linalg.norm(ends.T - x0[self.idx], axis=1)))

    def _rollouts(self, c):
        """The compiled rollouts of ``c`` candidates (:func:`_rollouts`), built once."""
        f = self._fns.get(c)
        if f is None:
            f = self._fns[c] = _Buffered(_rollouts(self.system, self.idx, self.max_steps, c,
                                                   self._backend))
        return f

    def __call__(self, mean, key, k, candidates, n_candidates, steer):
        """The nominal control of an edge (see the class docstring and
        :meth:`symgbt.models.lti.LeastSquaresSteering.__call__` for the arguments).

        Parameters
        ----------
        mean : ndarray, shape (n,)
            Mean at the edge's start.
        key : ndarray, shape (ns,)
            The sample.
        k : int
            Intervals of the edge.
        candidates : ndarray, shape (n_candidates + 1, m)
            Drawn controls; the last row is scratch space.
        n_candidates : int
            How many rows are drawn.
        steer : bool
            Whether to add the Gauss–Newton control.

        Returns
        -------
        ndarray, shape (m,) or None
        """
        nc = n_candidates
        cands = candidates[:nc] if nc else candidates[nc:nc + 1]
        if not nc:  # no drawn candidate: start from the middle of U's bounding box
            cands[0] = 0.5 * (self.lo + self.hi)
        if self._box:
            cands = np.clip(cands, self.lo, self.hi)
        else:
            cands = cands[(cands @ self._H.T <= self._g).all(axis=1)]
            if len(cands) == 0:
                return None
        c, K, m = len(cands), self.max_steps, self.m
        P, J = self._rollouts(c)(mean, cands.T)
        Pk = P[:, k - 1::K]                                  # (d, c): the ends after k
        d2 = ((Pk - key[:, None]) ** 2).sum(axis=0)
        i = int(np.argmin(d2))
        best = cands[i].copy()
        if not steer:
            return best
        j = i * K + k - 1
        Ji = J[:, j * m:(j + 1) * m]
        r = key - Pk[:, i]
        # the least-norm Gauss–Newton step Jᵀ(JJᵀ + εI)⁻¹ r
        JJ = Ji @ Ji.T
        JJ[np.diag_indices_from(JJ)] += 1e-9 * (1.0 + np.trace(JJ))
        u = candidates[nc]
        np.minimum(np.maximum(best + Ji.T @ np.linalg.solve(JJ, r), self.lo, out=u), self.hi,
                   out=u)
        if not self._box and not np.all(self._H @ u <= self._g):
            return best
        p2 = self._rollouts(1)(mean, u)[0][:, k - 1]
        return u if ((p2 - key) ** 2).sum() < d2[i] else best


def _rollouts(system, idx, max_steps, c, backend="auto"):
    """``(x, U) -> (P, J)`` for ``c`` controls (the columns of ``U``) held from ``x``: the
    sampled coordinates after ``1 .. max_steps`` intervals (column ``i K + k − 1`` of ``P``,
    ``K = max_steps``) and their Jacobians in the control (columns ``(i K + k − 1) m ...``
    of ``J``), by RK4 with :data:`_COARSE_STEPS` steps per interval, compiled."""
    from ..kernels import compiled_function, signature

    n, m = system.n_states, system.n_controls
    name = "symgbt_steer_" + signature({"system": system.signature, "dt": system.dt,
                                        "idx": list(map(int, idx)), "steps": max_steps,
                                        "c": c, "coarse": _COARSE_STEPS})

    def build():
        x, U = ca.SX.sym("x", n), ca.SX.sym("U", m, c)
        Ps, Js = [], []
        for i in range(c):
            u = U[:, i]
            z = x
            for _ in range(max_steps):
                z = _rk4(lambda a, b: system.f(a, b), z, u, system.dt / _COARSE_STEPS,
                         _COARSE_STEPS)
                pk = z[idx]
                Ps.append(pk)
                Js.append(ca.jacobian(pk, u))
        return ca.Function(name, [x, U], [ca.densify(ca.horzcat(*Ps)),
                                          ca.densify(ca.horzcat(*Js))], {"cse": True})

    return compiled_function(name, build, backend)[0]
