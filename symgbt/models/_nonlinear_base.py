"""What the CT and DT belief models of a nonlinear system share (:mod:`symgbt.models.nonlinear`):
the nominal and its sensitivities, the gain of each interval (Newton–Kleinman from a warm
start, the Hamiltonian's where it declines), the steering and metric, the interval lengths,
the sensing, the affine belief of convex refinement and the closed loop.
"""

from __future__ import annotations

import functools

import numpy as np

from .._docs import shared
from .._linalg import care_gain
from ..belief import BeliefTrajectory, GaussianBelief
from ..constraints import goal_risk
from ..dynamics import (
    SYSTEM_NOISE,
    NonlinearBeliefDynamics,
    nominal_sensitivities,
)
from ..errors import ArgumentError, InvalidGoalError
from ..kernels import bind_buffers
from ..sensing import Schedule
from ._affine import AffineBelief
from ._base import BeliefModel
from ._linearised import (
    NEWTON_TOL,
    LinearisedSteering,
    NewtonGain,
    compiled_length,
)
from ._linearised import steering_box as _steering_box
from ._loop_nonlinear import NonlinearClosedLoop
from ._online import ExtendedFilter, NonlinearPlant
from ._order import BeliefMetric
from ._steering import control_spread, require_control_room

__all__ = []


class _LinearisedModel(BeliefModel):
    """What the CT and DT models of a nonlinear system share: the nominal, the interval's
    gain, the steering, the lengths, the sensing and the closed loop."""

    def __init__(self, problem, gain=None, backend="auto", settings=None):
        super().__init__(problem, backend, settings)
        if gain is not None:
            raise ArgumentError("gain must be None for a nonlinear system: its gain is the LQR "
                                "gain of the linearisation at each interval's start (set the "
                                "weights with NonlinearSystem(Qx=, Ru=)); got a gain.", "gain")
        self.system = s = problem.system
        self.gain = problem.gain
        self.gains = self.gain[None]
        # a choice of gains per edge: the LQR design's control weight ρ Ru for each ρ
        choices = self.settings.gains
        self._weights = [s.Ru] if choices is None else [float(r) * s.Ru for r in choices]
        self.sensing = problem.sensing
        self.dynamics = NonlinearBeliefDynamics(s)
        self._end = None
        self._p_safe = problem.constraint_budget   # the tight check's total
        self._references = {}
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
        self._K_last = [None] * len(self._weights)
        self._warm = {}
        self._newton = None          # built by prepare() or on the first gain
        self._newton_ok = bool(np.linalg.eigvalsh(s.Qx)[0] > 0.0)
        self._noise_rows = None         # the sensors' R as a compiled run reads them (_lanes)
        self._regions = None            # the sensing regions as the run loop reads them

    #: The belief dynamics of a saved plan (:meth:`belief_dynamics`).
    _dynamics_class = NonlinearBeliefDynamics

    @classmethod
    def belief_dynamics(cls, system, gain):
        return cls._dynamics_class(system, gain)

    @property
    def n_gains(self):
        """How many LQR designs (control weights ``ρ Ru``) the planner chooses from."""
        return len(self._weights)

    # ---------------------------------------------------------------- pieces
    @shared
    def interval_gain(self, mean, u, gain=0):
        """The LQR gain of the linearisation at ``(mean, u)`` (the interval's gain), or None
        where it is not stabilisable.

        The hot path: Newton–Kleinman iterations from the last gain, compiled
        (:func:`_newton_gain`), accepted when the Riccati residual is below ``1e-11`` of its
        terms and the solution positive definite (then by Lyapunov's theorem the closed
        loop is stable and the solution the stabilising one); otherwise from the Hamiltonian
        (:func:`symgbt._linalg.care_gain`).

        {mean_u}
        gain : int
            Which design (control weight ``ρ Ru`` of the settings' ``gains``; the system's
            ``Ru`` without a choice).

        Returns
        -------
        ndarray, shape (m, n), or None
        """
        n, m = self.system.n_states, self.system.n_controls
        Ru = self._weights[gain]
        if self._newton_ok:
            if self._newton is None:
                self._newton = NewtonGain(self.system, self.backend)
            # warm start: the gain last designed from this mean (an edge from the same node)
            # or at the interval before it (the same edge), else the last one
            key = self._key(mean, gain)
            K0 = self._warm.get(key, self._K_last[gain])
            if K0 is not None:
                K, res, minor = self._newton(mean, u, K0, Ru)
                if res[0, 0] <= NEWTON_TOL and minor[0, 0] > 0.0:
                    return self._remember(key, K.copy(), gain)
        self._lin_x[:] = mean
        self._lin_u[:] = u
        self._lin_eval()
        A = self._lin_A.reshape(n, n, order="F")
        B = self._lin_B.reshape(m, n).T
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
            return None
        K = care_gain(A, B, self.system.Qx, Ru)
        if K is not None and self._newton_ok:
            self._remember(self._key(mean, gain), K, gain)
        return K

    @staticmethod
    def _key(mean, gain):
        """The warm start's key: the mean (and the design, when there is a choice)."""
        return mean.tobytes() if gain == 0 else (gain, mean.tobytes())

    def _remember(self, key, K, gain=0):
        if len(self._warm) > 200000:
            self._warm.clear()
        self._warm[key] = self._K_last[gain] = K
        return K

    def _design(self, mean, u, gain):
        """The gain design ``gain`` gives an interval from ``mean`` under ``u`` (or None)."""
        return self.interval_gain(mean, u, gain)

    def _interval_weights(self, gains, k):
        """The control weight of each of ``k`` intervals' designs."""
        return [self._weights[g] for g in self._gain_indices(gains, k)]

    @shared
    def gain_index(self, plan):
        """The design each interval of a plan of this model used (the one whose LQR gain at
        the interval's start is the plan's; zeros without a choice).

        {model_plan}

        Returns
        -------
        ndarray of int, shape (k,)
        """
        k = plan.n_intervals
        if self.n_gains == 1 or k == 0:
            return np.zeros(k, dtype=np.int64)
        stride = plan.belief.stride
        out = np.zeros(k, dtype=np.int64)
        for i, (u, K) in enumerate(zip(plan.controls, plan.gains)):
            x = plan.belief.means[i * stride]
            errs = [np.inf if G is None else np.abs(G - K).max()
                    for G in (self._design(x, u, g) for g in range(self.n_gains))]
            out[i] = int(np.argmin(errs))
        return out

    #: Intervals the feasibility screen follows from the start (:meth:`check_feasible`).
    SCREEN_INTERVALS = 20

    def reference_runs(self, intervals, R=SYSTEM_NOISE):
        """The belief from the start under each reference control (``system.u_ref`` and
        the centre of ``U``'s bounding box), interval by interval with the gain designed at
        each start: what the steering's box and the feasibility screen read. Computed once
        per ``(intervals, R)``.

        Parameters
        ----------
        intervals : int
            Intervals to follow (a run stops early where no gain stabilises).
        R : ndarray or None, optional
            The measurement covariance at every measurement; the system's by default.

        Returns
        -------
        list of list of tuple
            Per reference control, ``(K, Lambda, posterior)`` of every interval
            (``Lambda`` on the grid, ``posterior`` the belief after the update).
        """
        key = (intervals, None if isinstance(R, str) else np.asarray(R).tobytes()
               if R is not None else "none")
        if key not in self._references:
            s, p = self.system, self.problem
            lo, hi = p.control_bounds.bounding_box()
            runs = []
            for u in (s.u_ref, 0.5 * (lo + hi)):
                b, run = p.start, []
                for _ in range(intervals):
                    K = s.gain_at(b.mean, u)
                    if K is None:
                        break
                    _, _, L, b = self.dynamics.interval(b, u, K, self.substeps, R)
                    run.append((K, L, b))
                runs.append(run)
            self._references[key] = runs
        return self._references[key]

    def check_feasible(self):
        """Raise when the belief linearised at the start rules every plan out.

        A nonlinear belief has no steady state of its own; the screen follows the belief
        from the start for :data:`SCREEN_INTERVALS` intervals under each reference control
        (:meth:`reference_runs`) and each sensor the robot can have, and raises only when
        every one of them fails: the goal test at the goal's centre with the last
        interval's spread, or a nominal control keeping every face of ``U`` with the last
        interval's feedback spread. It is a screen at the start's linearisation, not a proof
        over every path (elsewhere the spread may be smaller); the checks of every interval
        have the last word.

        Raises
        ------
        InvalidGoalError
            When the goal is too small for every screened spread.
        InfeasibleControlError
            When the control set leaves no room for every screened feedback spread.
        """
        p, s = self.problem, self.system
        U = p.control_bounds
        noises = [SYSTEM_NOISE] if self.sensing is None else self._sensors()
        pos = list(s.position)
        goal = p.task.final_region              # the region every plan must end in, if any
        inside = None if goal is None else goal.intersect(p.bounds)
        goal_risk_best, spread_best = (np.inf if goal is not None else 0.0), None
        for R in noises:
            for run in self.reference_runs(self.SCREEN_INTERVALS, R):
                if len(run) < self.SCREEN_INTERVALS:
                    continue              # no gain somewhere on the way: nothing to say
                K, L, b = run[-1]
                G = (b.Sigma + b.Lambda)[np.ix_(pos, pos)]
                if goal is not None:
                    goal_risk_best = min(goal_risk_best,
                                         goal_risk(goal, inside.chebyshev_center, G))
                sig = control_spread(U, K, L[-1:])
                spread_best = sig if spread_best is None else np.minimum(spread_best, sig)
        if spread_best is None:
            return
        if goal_risk_best > p.p_safe:
            raise InvalidGoalError(
                f"goal must be large enough for the goal test P(x in goal) >= 1 - p_safe; at "
                f"its centre the spread of the belief linearised at the start (under u_ref and "
                f"the centre of U, {self.SCREEN_INTERVALS} intervals) leaves "
                f"{goal_risk_best:.3g} > p_safe = {p.p_safe:g} outside it.", "goal")
        require_control_room(p, self.settings, spread_best,
                             "the control of the belief linearised at the start",
                             "raise the control weight Ru")

    def _sensors(self):
        """The measurement covariances the robot can have somewhere."""
        out = [r.R for r in self.sensing.regions]
        return out + ([self.sensing.outside] if self.sensing.outside is not None else [])

    def steering(self, max_steps):
        return LinearisedSteering(self, max_steps)

    @functools.cached_property
    def steering_box(self):
        """The box the steering draws its controls in, ``(lo, hi)``: ``U``'s bounding box
        tightened by the feedback's control spread (:func:`symgbt.models._linearised.
        steering_box`), computed once."""
        return _steering_box(self)

    def metric(self, key_index, sample_cov):
        """Wasserstein-2 on the sampled coordinates, and for a robot with a heading (its
        first angle, turning in the plane of the first two sampled coordinates) the turn
        toward the sample at its turning radius (:class:`BeliefMetric` ``heading``): a node
        that faces the sample is nearer than one beside it that faces away, as the robot's
        own motion has it.

        The turning radius ``ρ`` is the largest planar speed over the corners of the
        steering's box (:attr:`steering_box`: the controls the search proposes) over the
        largest heading rate there (``f`` at heading 0), so ``ρ |φ|`` is the length the
        robot drives at full speed while it turns by ``φ``.
        """
        s = self.system
        if not s.angles or len(key_index) < 2:
            return BeliefMetric(key_index, sample_cov)
        i, (a, b) = s.angles[0], key_index[:2]
        lo, hi = self.steering_box
        corners = np.array(np.meshgrid(*zip(lo, hi))).reshape(len(lo), -1).T
        x = np.zeros(s.n_states)
        rates = np.array([np.asarray(s.f(x, u), dtype=float).ravel() for u in corners])
        speed, turn = np.hypot(rates[:, a], rates[:, b]).max(), np.abs(rates[:, i]).max()
        if turn <= 0.0 or speed <= 0.0:
            return BeliefMetric(key_index, sample_cov)
        return BeliefMetric(key_index, sample_cov, heading=(i, speed / turn))

    def interval_length(self, mean, u):
        if self._length is None:
            self._length = compiled_length(self.system, self.backend)
        return float(self._length(mean, u)[0][0, 0])

    @property
    def taus(self):
        """The grid times of one interval."""
        return np.linspace(0.0, self.system.dt, self.substeps + 1)

    @shared
    def end_noise(self, mean, u, K=None):
        """The measurement covariance at the end of an interval (None: no measurement).

        {mean_u}
        K : ndarray, optional
            Unused by the mean (which the measurement is decided by).

        Returns
        -------
        ndarray or None
        """
        if self.sensing is None:
            return self.system.R
        n = self.system.n_states
        b = GaussianBelief(mean, np.eye(n))
        X, _, _, _ = self.dynamics.interval(b, u, np.zeros((self.system.n_controls, n)),
                                            self.substeps, None)
        return self.sensing.noise(self.sensing.sensor(X[-1][list(self.system.position)]))

    # ---------------------------------------------------------------- plans
    def schedule(self, controls):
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


    def affine_belief(self, n_intervals, schedule=None, gains=None, controls=None):
        if controls is None:
            raise ArgumentError("controls must be the plan to linearise about: a nonlinear "
                                "robot's belief is affine in its controls only to first order "
                                "around a nominal; got None.", "controls")
        s = self.system
        n, m = s.n_states, s.n_controls
        U = np.asarray(controls, dtype=float).reshape(-1, m)
        if len(U) != n_intervals:
            raise ArgumentError(f"controls must hold {n_intervals} controls; got {len(U)}.",
                                "controls")
        noises = self._affine_noises(n_intervals, schedule)
        index = self._gain_indices(gains, n_intervals)
        sens = nominal_sensitivities(s, self.substeps)
        rate = None if self.settings.check == "dense" or not self.dense_grid else \
            float(self.settings.rate(s.dt))
        b = self.problem.start
        x, S, L = b.mean, b.Sigma, b.Lambda
        parts = []
        for i, u in enumerate(U):
            Z, Zx, Zu, F, A, B = (np.array(q, dtype=float) for q in sens(x, u))
            G = Z.shape[1]
            Z, F = Z.T, F.T                                            # (G, n)
            Zx, Zu = Zx.reshape(G, n, n), Zu.reshape(G, n, m)
            A = A.reshape(n, G, n).transpose(1, 0, 2)                  # (G, n, n)
            B = B.reshape(n, G, m).transpose(1, 0, 2)
            offset = Z - Zx @ x - Zu @ u
            held = self._held(i, x, S, L, u, index[i], noises[i], rate is not None)
            pts = held["points"]
            rx = A[pts] @ Zx[pts] if rate is not None else None
            ru = A[pts] @ Zu[pts] + B[pts] if rate is not None else None
            parts.append(dict(
                Phi=Zx[-1], Psi=Zu[-1], offset=offset[-1], Phi_j=Zx[pts], Psi_j=Zu[pts],
                offset_j=offset[pts], rate_x=rx, rate_u=ru,
                rate_offset=None if rx is None else F[pts] - rx @ x - ru @ u,
                dense_Phi=Zx, dense_Psi=Zu, dense_offset=offset, **held["covariances"]))
            x, (S, L) = Z[-1], held["next"]
        return self._stack_affine(b.mean.copy(), parts, n_intervals, rate, S + L)

    def _stack_affine(self, start, parts, k, rate, Gamma_end):
        """The :class:`AffineBelief` of the intervals' pieces (empty arrays for ``k = 0``)."""
        s, P = self.system, len(self._check_points())
        n, m = s.n_states, s.n_controls
        G, Pc = self.substeps + 1, len(self._control_points())
        shapes = dict(Phi=(n, n), Psi=(n, m), offset=(n,), Phi_j=(P, n, n), Psi_j=(P, n, m),
                      offset_j=(P, n), rate_x=(P, n, n), rate_u=(P, n, m), rate_offset=(P, n),
                      dense_Phi=(G, n, n), dense_Psi=(G, n, m), dense_offset=(G, n),
                      Gamma=(P, n, n), Gamma_rate=(P, n, n), control_cov=(Pc, m, m),
                      control_rate=(Pc, m, m))
        rated = ("rate_x", "rate_u", "rate_offset", "Gamma_rate", "control_rate")
        fields = {key: None if rate is None and key in rated else
                  (np.array([p[key] for p in parts]) if k else np.zeros((0,) + shape))
                  for key, shape in shapes.items()}
        return AffineBelief(start, control_points=self._control_points(), rate=rate,
                            Gamma_end=Gamma_end, straight=False, exact=False, **fields)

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

    def _start_trajectory(self, controls):
        """The plan of no interval: the start alone."""
        start = self.problem.start
        return BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                start.Lambda[None], controls=controls,
                                dynamics=self.dynamics)

    @classmethod
    def certificate_settings(cls, settings):
        """Refused: the certificate's bounds rest on the exact flow of an LTI system (a
        constant ``A``, the growth of its matrix exponentials bounded by log norms); the
        linearised belief's ``A(t)`` varies along the nominal, and bounds of ``∂f/∂x`` over
        each sub-interval, which a certificate of it would need, are not built."""
        raise ArgumentError(f"plan must be of a belief model with a certified check for a "
                            f"certificate; the {cls.mode!r} model {cls.__name__} has none: "
                            f"the certificate's bounds assume the exact LTI flow (constant A), "
                            f"and the linearised belief's A(t) varies along the nominal.",
                            "plan")

    def closed_loop(self, plan, fine_steps, true_schedule=False):
        return NonlinearClosedLoop(self.problem, plan, fine_steps,
                                   held=self.can("held_feedback"), true_schedule=true_schedule)

    @classmethod
    def _filter(cls, system, step):
        return ExtendedFilter(system, step)

    @classmethod
    def plant(cls, system, step):
        return NonlinearPlant(system, step)
