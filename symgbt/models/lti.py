"""The belief models of linear time-invariant systems: continuous-time (CT) and the
discrete-time baseline (DT).

Both take the exact LTI flow: the nominal mean over ``k`` whole intervals under one control
is ``x_k = Φ_k x + Ψ_k u`` (``Φ_k = F^k``, ``Ψ_k = Σ_{i<k} F^i H``), so the least-squares
control that brings the sampled coordinates of the mean to a sample is ``Ψ_k⁺ (s − Φ_k x)``.
The steering clips it into ``U`` tightened by the feedback's largest control spread over the
transient from the start (the spread peaks just after the first update, above its steady
value), where the control chance constraints can hold.

* :class:`ContinuousLTI` (``mode="ct"``): the hybrid belief of Theorem 1 with the continuous
  gain, every interval checked on the dense grid of ``m`` sub-steps by the compiled kernel:
  ``h ≥ 0`` and, with ``check="barrier"``, ``ḣ + λh ≥ 0`` at every grid point (both sides of
  every measurement), or with ``check="certified"`` a proven lower bound of ``h`` over every
  sub-interval; with ``risk="tight"`` the risks each constraint needs, summed, against
  ``P_safe``. Its controller feeds back the continuously predicted estimate.
* :class:`DiscreteLTI` (``mode="dt"``): the discrete-time GBT baseline (discrete LQR gain,
  eqs. discreteKF1–4) checked at the measurement times only: the control faces at the start
  of each interval with ``K_d Λ⁺ K_dᵀ`` (the feedback is computed there and held), the state
  constraints at its end. Its controller holds the feedback over each interval.

Both models certify an interval under their own controller (:meth:`certify_interval`,
:func:`symgbt.certify`), the DT model with the feedback held between measurements.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import expm

from .._docs import shared
from .._linalg import flow_powers
from .._memo import ContentMemo, frozen
from ..barriers import quantile_risk
from ..belief import BeliefTrajectory, IntervalGrid
from ..constraints import goal_risk
from ..dynamics import BeliefDynamics, DiscreteBeliefDynamics, kalman_update
from ..errors import ArgumentError, InvalidGoalError
from ..kernels import CertificationFlow, IntervalKernel, certified_reference, interval_reference
from ..sensing import Schedule
from ..systems import check_gain, dlqr_gain, lqr_gain
from ._affine import AffineBelief
from ._base import BeliefModel
from ._check import VALID, grid_verdict
from ._lanes import follow_lanes, noise_table, sensing_regions
from ._loop import LTIClosedLoop
from ._online import LinearFilter, LinearPlant
from ._steering import LeastSquaresSteering, control_spread, require_control_room

__all__ = ["ContinuousLTI", "DiscreteLTI", "control_spread"]

#: Steady states computed so far, by the content that decides them (the model's tables, ``C``,
#: ``R``, the start, the tolerance): a sweep or a replanning loop builds the same model again
#: and again, and the iteration is most of a model's fixed cost.
_STEADY = ContentMemo(64)


def _steady_key(tables, C, R, start, max_intervals, tol):
    arrays = [getattr(tables, f.name) for f in dataclasses.fields(tables)] + [C, R]
    if start is not None:
        arrays += [start.Sigma, start.Lambda]
    return ContentMemo.key(*(np.asarray(a, dtype=float) for a in arrays),
                           (start is None, int(max_intervals), float(tol)))


class _LTIModel(BeliefModel):
    """What the CT and DT models of an LTI system share."""

    #: Name of the gain in messages.
    _gain_name = None

    def __init__(self, problem, gain=None, backend="auto", settings=None):
        super().__init__(problem, backend, settings)
        self.system = problem.system
        choices = self.settings.gains
        if gain is None and choices is not None:
            Ks = [self._choice_gain(problem, g, i) for i, g in enumerate(choices)]
            self._gain_label = "every gain of the settings' gains"
        elif gain is None:
            Ks = [self._default_gain(problem)]
            self._gain_label = self._gain_name
        elif np.ndim(gain) == 3:
            Ks = [check_gain(problem.system, g, f"gain[{i}]", discrete=self._discrete)
                  for i, g in enumerate(gain)]
            self._gain_label = "the given gains"
        else:
            Ks = [check_gain(problem.system, gain, "gain", discrete=self._discrete)]
            self._gain_label = "the given gain"
        if len(Ks) > 1 and self.settings.check == "certified":
            raise ArgumentError("check must be 'barrier' or 'dense' with several gains (the "
                                "certified check takes one); got 'certified'.", "check")
        #: The belief dynamics of each gain the planner may choose (one for a fixed gain).
        self.gain_dynamics = [self.belief_dynamics(self.system, K) for K in Ks]
        self.dynamics = self.gain_dynamics[0]
        self.gains = np.array([d.K for d in self.gain_dynamics])
        self.gain = self.gains[0]
        self.gain_tables = [self._grid_tables(d) for d in self.gain_dynamics]
        self.tables = self.gain_tables[0]
        self._gain_loaded = 0
        self.sensing = problem.sensing
        self._pos = list(problem.system.position)
        self._sensor = None             # the sensor the kernel's buffers hold
        # the nominal mean at the interval's end decides its measurement (sensing regions)
        self._end_Phi, self._end_Psi = self.tables.Phi[-1], self.tables.Psi[-1]
        self._end_pos = (np.ascontiguousarray(self._end_Phi[self._pos]),
                         np.ascontiguousarray(self._end_Psi[self._pos]))
        self._kernel = None
        self._cert = None
        self._end = None
        self._maps = {}                 # the nominal's end positions over runs (_run_maps)
        self._lanes = None              # follow_many's KernelLanes (False: the kernel has none)
        self._noise_rows = None         # the sensors' R as the lanes read them (_lanes)
        self._regions = None            # the sensing regions as the run loop reads them
        self._run_sensors = ContentMemo(4096)   # a run's sensors by its nominal (RRBT's
        # propagations follow the same edges from many beliefs)
        # The nominal path of one interval: straight under a constant control when A = 0,
        # else the positions on the dense grid, P = T [x; u].
        s, pos = self.system, list(self.system.position)
        self._straight = not np.any(s.A)
        self._H_pos = s.discretize()[1][pos]
        dense = self._dense_tables()
        self._T = np.concatenate([dense.Phi[:, pos, :], dense.Psi[:, pos, :]], axis=2).reshape(
            -1, s.n_states + s.n_controls)

    # ---------------------------------------------------------------- pieces
    @classmethod
    def belief_dynamics(cls, system, gain):
        return cls._dynamics_type(system, gain)

    @classmethod
    def _default_gain(cls, problem):
        raise NotImplementedError

    def _grid_tables(self, dynamics=None):
        raise NotImplementedError

    def _choice_gain(self, problem, choice, i):
        raise NotImplementedError

    @property
    def n_gains(self):
        """How many gains the planner chooses from (1 for a fixed gain)."""
        return len(self.gain_dynamics)

    @property
    def taus(self):
        """The times of the check's grid in one interval."""
        return self.tables.taus

    def _dense_tables(self):
        """The exact flow on the dense grid of one interval (what the nominal path uses)."""
        raise NotImplementedError

    def trajectory(self, controls, gains=None):
        start = self.problem.start
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        if len(controls) == 0:  # the start already meets the goal test
            return BeliefTrajectory([0.0], start.mean[None], start.Sigma[None],
                                    start.Lambda[None], controls=controls,
                                    dynamics=self.dynamics)
        schedule = self.schedule(controls)
        gains = self._gain_indices(gains, len(controls))
        if not gains.any():
            return self._propagate(self.dynamics, start, controls, schedule)
        # runs of one gain, each propagated by its dynamics, joined at their measurements
        cuts = [0] + (np.flatnonzero(np.diff(gains)) + 1).tolist() + [len(gains)]
        parts, b, dyn = [], start, []
        for a, z in zip(cuts[:-1], cuts[1:]):
            sub = None if schedule is None else Schedule(schedule.noises[a:z])
            d = self.gain_dynamics[gains[a]]
            part = self._propagate(d, b, controls[a:z], sub, t0=a * self.system.dt)
            parts.append(part if not parts else _tail(part))
            b = part.final
            dyn += [d] * (z - a)
        cat = lambda name: np.concatenate([getattr(q, name) for q in parts])  # noqa: E731
        return BeliefTrajectory(cat("times"), cat("means"), cat("Sigma"), cat("Lambda"),
                                controls=controls, dynamics=dyn, t0=0.0)

    # ---------------------------------------------------------------- sensing
    def schedule(self, controls):
        if self.sensing is None:
            return None
        controls = np.asarray(controls, dtype=float).reshape(-1, self.system.n_controls)
        x, ends = self.problem.start.mean, []
        for u in controls:
            x = self._end_Phi @ x + self._end_Psi @ u
            ends.append(x)
        pos = list(self.system.position)
        ends = np.array(ends).reshape(-1, self.system.n_states)
        return self.sensing.schedule(ends[:, pos])

    @shared
    def end_noise(self, mean, u):
        if self.sensing is None:
            return self.system.R
        return self.sensing.noise(self._end_sensor(mean, u))

    def _end_sensor(self, mean, u):
        P, Q = self._end_pos
        return self.sensing.sensor(P @ mean + Q @ u)

    def _sensors(self):
        """The measurement covariances the robot can have somewhere (the system's R alone
        without sensing regions)."""
        if self.sensing is None:
            return [self.system.R]
        out = [r.R for r in self.sensing.regions]
        return out + ([self.sensing.outside] if self.sensing.outside is not None else [])

    # ---------------------------------------------------------------- steady state
    def steady_state(self, start=None, max_intervals=1000, tol=1e-12, R=None, gain=0):
        """The periodic steady state of the covariances under repeated intervals.

        Parameters
        ----------
        start : GaussianBelief, optional
            Where to start the iteration (zero covariances by default); the transient from
            it is returned too.
        R : ndarray, optional
            The measurement covariance of every interval; the system's by default.
        gain : int
            Which of the model's gains (:attr:`gains`).
        max_intervals : int
            Iteration cap.
        tol : float
            Convergence tolerance on the posterior covariances.

        Returns
        -------
        dict
            ``Sigma``, ``Lambda`` (grid over one steady interval, (N, n, n)), ``Gamma_meas``
            (total covariance at a measurement time, after the update) and
            ``Lambda_transient`` (every grid point of every interval until convergence).
        """
        tab, C = self.gain_tables[gain], self.system.C
        R = self.system.R if R is None else R
        key = _steady_key(tab, C, R, start, max_intervals, tol)
        hit = _STEADY.get(key)
        if hit is not None:
            return dict(hit)
        n, m = self.system.n_states, self.system.n_controls
        S, L = np.zeros((n, n)), np.zeros((n, n))
        if start is not None:
            S, L = start.Sigma.copy(), start.Lambda.copy()
        # the interval ends by the kernel's chain, a block at a time, to the first interval
        # whose update moves neither covariance by more than tol; then every grid at once
        chain, block, mean = self._chain(gain), 64, np.zeros(n)
        S0, L0, done_intervals = [], [], 0
        while done_intervals < max_intervals:
            b = min(block, max_intervals - done_intervals)
            _, Ss, Ls = chain(mean, S, L, np.zeros((b, m)), [R] * b)
            moved = np.maximum(np.abs(np.diff(Ss, axis=0)).max(axis=(1, 2)),
                               np.abs(np.diff(Ls, axis=0)).max(axis=(1, 2)))
            done = np.flatnonzero(moved <= tol * (1 + np.abs(Ls[1:]).max(axis=(1, 2))))
            j = int(done[0]) + 1 if done.size else b
            S0.append(Ss[:j])
            L0.append(Ls[:j])
            done_intervals += j
            S, L = Ss[j], Ls[j]
            if done.size:
                break
        _, Sg, Lg = tab.flow(None, S, L)
        S0, L0 = np.concatenate(S0), np.concatenate(L0)
        transient = tab.grids(None, S0, L0)[2].reshape(-1, n, n)
        out = {"Sigma": Sg, "Lambda": Lg, "Gamma_meas": S + L,
               "Lambda_transient": np.concatenate([transient, Lg])}
        frozen(*out.values())           # shared by every model that asks the same
        return dict(_STEADY.put(key, out))

    def check_feasible(self):
        """Raise when the model's steady state rules every plan out.

        The goal must be large enough for the goal test ``P(x ∈ X_goal) ≥ 1 − P_safe`` at
        the steady-state spread, even at its centre; and with the steady-state estimate
        covariance ``Λ∞`` the control ``u = ǔ − K(x̂ − x̌)`` spreads by
        ``σ_j = sqrt(βⱼᵀKΛ∞Kᵀβⱼ)`` along each face of ``U``: some nominal ``ǔ`` must keep
        every face with its risk, ``{ǔ : βⱼᵀǔ ≥ ηⱼ + c(δⱼ)σⱼ} ≠ ∅``.

        Raises
        ------
        InvalidGoalError
            When the goal is too small for the spread.
        InfeasibleControlError
            When the tightened control set is empty.
        """
        p = self.problem
        sensors = self._sensors()
        if not sensors:     # nothing is measured anywhere: no steady state to test
            return
        # With sensing regions these are necessary conditions: the best sensor must pass.
        # and so must the best gain
        steadies = [(g, self.steady_state(R=R, gain=g)) for R in sensors
                    for g in range(self.n_gains)]
        pos = list(self.system.position)
        goal = p.task.final_region              # the region every plan must end in, if any
        inside = None if goal is None else goal.intersect(p.bounds)
        risk = 0.0 if goal is None else min(
            goal_risk(goal, inside.chebyshev_center, st["Gamma_meas"][np.ix_(pos, pos)])
            for _, st in steadies)
        if risk > p.p_safe:
            raise InvalidGoalError(
                f"goal must be large enough for the goal test P(x in goal) >= 1 - p_safe; even "
                f"at its centre the steady-state spread of the {self.mode.upper()} model leaves "
                f"{risk:.3g} > p_safe = {p.p_safe:g} outside it.", "goal")
        U = p.control_bounds
        sig = np.min([control_spread(U, self.gains[g], st["Lambda"]) for g, st in steadies],
                     axis=0)
        require_control_room(p, self.settings, sig,
                             f"with {self._gain_label} the steady-state control",
                             "use a gentler gain")

    # ---------------------------------------------------------------- steering
    def steering(self, max_steps):
        return LeastSquaresSteering(self, max_steps)

    def interval_lengths(self, means, u):
        if self._straight and len(means):    # the same for every mean: one computation
            return [self.interval_length(means[0], u)] * len(means)
        return super().interval_lengths(means, u)

    def interval_length(self, mean, u):
        if self._straight:
            dp = self._H_pos @ u
            return math.sqrt(dp @ dp)
        P = (self._T @ np.concatenate([mean, u])).reshape(self.substeps + 1, -1)
        dP = P[1:] - P[:-1]
        return float(np.sqrt(np.einsum("ij,ij->i", dP, dP)).sum())

    # ---------------------------------------------------------------- checking
    @property
    def kernel(self):
        """The compiled interval kernel of this model (built on first use)."""
        if self._kernel is None:
            self._build_kernel()
        return self._kernel

    @shared
    def reference(self, mean, Sigma, Lambda, u, risk=None, gain=0):
        p = self.problem
        risk = self.settings.risk if risk is None else risk
        return interval_reference(self.gain_dynamics[gain], p.constraints, p.quantiles, mean,
                                  Sigma, Lambda, u, risk=risk,
                                  tables=self.gain_tables[gain], R=self.end_noise(mean, u),
                                  **self._check_settings())

    def _build_kernel(self):
        p = self.problem
        k = IntervalKernel(self.dynamics, p.constraints, p.quantiles, risk=self.settings.risk,
                           backend=self.backend, tables=self.tables,
                           gain_set=[(K, tab.Phi_cl) for K, tab in
                                     zip(self.gains[1:], self.gain_tables[1:])] or None,
                           **self._check_settings())
        self._kernel = k
        self._gain_buffers = [k.gain_buffers(K, tab.Phi_cl)
                              for K, tab in zip(self.gains, self.gain_tables)]
        self._gain_loaded = 0
        self._sensor = None
        out = k._result
        self._h, self._cond = out.h, out.condition
        self._cap, self._risk = out.capacity, out.risk
        self._end = (out.mean, out.Sigma, out.Lambda)
        self._x, self._S, self._L, self._u = k.inputs
        n = self.system.n_states
        self._Sv, self._Lv = self._S.reshape(n, n), self._L.reshape(n, n)
        self._n_state = self.constraints.n_state
        self._barrier = self.settings.check == "barrier"
        self._violations = k.violations
        # the CT barrier check under uniform risk holds where no h and no ḣ + λh is negative
        self._fast_verdict = self._barrier and self._risk is None and self.dense_grid
        self._p_safe = self.problem.constraint_budget   # the tight check's total

    def certification_flow(self):
        """The model's belief between the grid points of one interval, for certificates.

        Returns
        -------
        CertificationFlow
        """
        if self._cert is None:
            self._cert = self._certification_flow()
        return self._cert

    def certify_interval(self, mean, Sigma, Lambda, u):
        """Certified lower bounds of every constraint over one interval, from the numpy
        reference (:func:`symgbt.kernels.certified_reference`) on the grid of ``substeps``
        sub-steps, under the model's own feedback (held over the interval for ``"dt"``)."""
        p = self.problem
        return certified_reference(self.system, self.certification_flow(), p.constraints,
                                   p.quantiles, mean, Sigma, Lambda, u, risk=self.settings.risk)

    def affine_belief(self, n_intervals, schedule=None, gains=None, controls=None):
        noises = self._affine_noises(n_intervals, schedule)
        index = self._gain_indices(gains, n_intervals)
        s, tab, p = self.system, self.tables, self.problem
        b = p.start
        S, L = b.Sigma, b.Lambda
        cp = self._control_points()
        rate = self._affine_rate()
        Gam, Gd, Cc, Cd = [], [], [], []
        for i in range(n_intervals):
            # the mean's flow is the open loop's, the same for every gain; the covariances
            # follow the interval's gain and the schedule's measurement
            K = self.gains[index[i]]
            F = s.A - s.B @ K
            _, Sg, Lg = self.gain_tables[index[i]].flow(None, S, L)
            Gam.append(Sg + Lg)
            Cc.append(K @ Lg[cp] @ K.T)
            if rate is not None:
                Sd = s.A @ Sg + Sg @ s.A.T + s.process_noise
                Ld = F @ Lg + Lg @ F.T
                Gd.append(Sd + Ld)
                Cd.append(K @ Ld[cp] @ K.T)
            S, L = (Sg[-1], Lg[-1]) if noises[i] is None else kalman_update(
                s.C, noises[i], Sg[-1], Lg[-1])
        n, m = s.n_states, s.n_controls
        dense = self._dense_tables()
        stack = (lambda v, shape: np.array(v) if v else np.zeros((0, *shape)))  # noqa: E731
        P = tab.Phi.shape[0]
        return AffineBelief.invariant(
            b.mean.copy(), tab.Phi, tab.Psi, dense.Phi, dense.Psi, s.A, s.B, n_intervals,
            Gamma=stack(Gam, (P, n, n)), Gamma_rate=stack(Gd, (P, n, n)) if rate is not None
            else None, control_points=cp, control_cov=stack(Cc, (len(cp), m, m)),
            control_rate=stack(Cd, (len(cp), m, m)) if rate is not None else None, rate=rate,
            Gamma_end=S + L)

    def interval_grid(self, mean, Sigma, Lambda, u, gain=0):
        s, tab = self.system, self.gain_tables[gain]
        X, S, L = tab.flow(mean, Sigma, Lambda, u)
        rate = self._affine_rate()
        if rate is None:
            return IntervalGrid(tab.taus, X, None, S + L, None, None)
        K = self.gains[gain]
        F = s.A - s.B @ K
        At, Ft = s.A.T, F.T
        Gd = s.A @ S + S @ At + s.process_noise + F @ L + L @ Ft
        return IntervalGrid(tab.taus, X, X @ At + s.B @ u, S + L, Gd, rate)

    def prepare(self, many=False):
        if self._kernel is None:
            self._build_kernel()
        if many:
            self._lanes_ok()            # the kernel's lanes compiled (or found unavailable)

    def _check(self, mean, Sigma, Lambda, u, gain, sensor=None):
        # sensor: the interval's measurement where the caller decided it (a run's)
        if self._kernel is None:
            self._build_kernel()
        self._load_gain(gain)
        self._x[:] = mean
        self._Sv[...] = Sigma
        self._Lv[...] = Lambda
        self._u[:] = u
        if self.sensing is not None:
            i = self._end_sensor(mean, u) if sensor is None else sensor
            if i != self._sensor:
                self._kernel.set_measurement(self.sensing.noise(i))
                self._sensor = i
        self._kernel.evaluate_loaded()
        if self._fast_verdict and self._violations[0] == 0.0:
            return -1                   # every h and ḣ + λh holds: one reduction
        return self._verdict()

    #: The longest run whose measurements :meth:`_run_check` decides at once (a planner's
    #: edge; a whole plan's follow decides them interval by interval, without the run's
    #: maps, which grow with the square of its length).
    RUN_MAPS = 32

    def _run_check(self, mean, controls, gain, each):
        if self.sensing is None or not 0 < len(controls) <= self.RUN_MAPS:
            return super()._run_check(mean, controls, gain, each)
        # every interval's measurement at once, from the nominal ends of the whole run
        U = np.asarray(controls, dtype=float).reshape(len(controls), -1)
        sensors = self._run_sensor_list(mean, U)
        check = self._check
        if each:
            return lambda i, x, S, L: check(x, S, L, U[i], int(gain[i]), sensors[i])
        return lambda i, x, S, L: check(x, S, L, U[i], gain, sensors[i])

    def _ends(self, mean, Sigma, Lambda, controls, gain, each):
        # a run under one gain checked by the uniform CT verdict: the kernel's compiled run,
        # stopped at the first interval with a violation (then the verdict names it)
        k = len(controls)
        if not self._runs_compiled(k, each):
            yield from super()._ends(mean, Sigma, Lambda, controls, gain, each)
            return
        self._load_gain(gain)
        U = np.asarray(controls, dtype=float).reshape(k, -1)
        rows = table = regions = None
        if self.sensing is not None and self._kernel.compiled_runs:
            regions = self._regions or sensing_regions(self)   # each decided from its end
        elif self.sensing is not None:
            rows = np.add(self._run_sensor_list(mean, U), 1)   # sensor -1 is row 0
            table = noise_table(self)
            self._sensor = None               # the run sets the kernel's measurements
        self._x[:], self._Sv[...], self._Lv[...] = mean, Sigma, Lambda
        X, S, L, done = self._kernel.run(U, rows, table, sensing=regions, sensor=self._sensor)
        if regions is not None:
            self._sensor = self._kernel.run_sensor
        # the interval that stopped the run: a value below 0 or NaN, which the verdict names
        # (read now: the kernel's outputs are its until the next evaluation)
        v = self._verdict() if done < k else VALID
        for j in range(done):
            yield X[j], S[j], L[j]
        if done < k:
            yield self._failures[v]

    def _runs_compiled(self, k, each):
        """Whether a run of ``k`` intervals (one gain each when ``each``) is checked by the
        kernel's compiled run: one gain, at most :data:`RUN_MAPS` intervals (its sensors
        decided at once), the uniform CT verdict."""
        if each or not 0 < k <= self.RUN_MAPS:
            return False
        if self._kernel is None:
            self._build_kernel()
        return self._fast_verdict

    def _run_sensor_list(self, mean, U):
        """Every interval's measurement (sensor index) of the run of controls ``U`` (at most
        :data:`RUN_MAPS` intervals) from ``mean``: decided by the nominal alone, the same
        every time (kept by content)."""
        key = np.asarray(mean, dtype=float).tobytes() + U.tobytes()
        sensors = self._run_sensors.get(key)
        if sensors is None:
            E, M = self._run_maps(len(U))
            ends = (E @ mean + M @ U.ravel()).reshape(len(U), -1)
            sensors = self._run_sensors.put(
                key, np.atleast_1d(self.sensing.sensor(ends)).tolist())
        return sensors

    def follow_many(self, mean, Sigma, Lambda, runs, gains):
        # the runs' intervals side by side in the kernel's lanes (the fast verdict only)
        if (len(runs) < 2 or not self._lanes_ok() or max(len(U) for U in runs) > self.RUN_MAPS):
            return super().follow_many(mean, Sigma, Lambda, runs, gains)
        return follow_lanes(self, mean, Sigma, Lambda, runs, gains)

    def _lanes_ok(self):
        """Whether :meth:`follow_many` runs on the kernel's lanes (compiled on the first call)."""
        if self._lanes is None:
            self.prepare()
            self._lanes = (self._fast_verdict and self._kernel.lanes(1)) or False
        return self._lanes is not False

    def _load_gain(self, gain):
        """Gain ``gain`` in the kernel's buffers (the check, the chain and the lanes read it)."""
        if gain != self._gain_loaded:
            self._kernel.load(self._gain_buffers[gain])
            self._gain_loaded = gain

    def _run_maps(self, k):
        """``(E, M)`` with the nominal positions at the ends of ``k`` intervals from mean
        ``x`` under controls ``u_0 .. u_{k−1}`` equal to ``E x + M [u_0; …; u_{k−1}]``
        (stacked, ``(k d, n)`` and ``(k d, k m)``), built once per ``k ≤ RUN_MAPS``."""
        maps = self._maps.get(k)
        if maps is None:
            powers, stacked = flow_powers(self._end_Phi, self._end_Psi, k)
            pos, m = self._pos, self._end_Psi.shape[1]
            d = len(pos)
            E, M = np.zeros((k * d, self._end_Phi.shape[0])), np.zeros((k * d, k * m))
            for i in range(k):                        # the ends of intervals 1 .. k
                E[i * d:(i + 1) * d] = powers[i + 1][pos]
                M[i * d:(i + 1) * d, :(i + 1) * m] = stacked[i + 1][pos]
            maps = self._maps[k] = (E, M)
        return maps

    def _chain(self, gain):
        """The kernel's :meth:`~symgbt.kernels.IntervalKernel.chain` under gain ``gain``."""
        self.prepare()

        def chain(mean, Sigma, Lambda, controls, noises):
            self._load_gain(gain)              # checks between calls may load another
            self._sensor = None          # the chain sets the kernel's measurements
            return self._kernel.chain(mean, Sigma, Lambda, controls, noises)
        return chain

    # ---------------------------------------------------------------- closed loop
    def closed_loop(self, plan, fine_steps, true_schedule=False):
        gains, index = plan.gain_choices()
        return LTIClosedLoop(self.problem, plan, fine_steps, gains, index,
                             held=self.can("held_feedback"), true_schedule=true_schedule)

    @classmethod
    def _filter(cls, system, step):
        return LinearFilter(system)

    @classmethod
    def plant(cls, system, step):
        return LinearPlant(system)


class ContinuousLTI(_LTIModel):
    """The continuous-time belief model of an LTI system (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem (its ``gain``, ``substeps``, ``risk``, ``check``, ``barrier_rate``).
    gain : array_like, shape (m, n), optional
        Feedback gain; the problem's (continuous LQR by default).
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    settings : CheckSettings, optional
        How intervals are checked; the problem's by default.
    """

    mode = "ct"
    capabilities = frozenset({"certify", "refine", "connect", "affine_mean", "gain_choice",
                              "true_schedule", "reference"})
    _gain_name = "the continuous LQR gain"
    _discrete = False

    @classmethod
    def _default_gain(cls, problem):
        return problem.gain

    @classmethod
    def certificate_settings(cls, settings):
        """The certified check on the plan's grid (every instant of every sub-interval)."""
        return settings.replace(check="certified")

    def _choice_gain(self, problem, choice, i):
        if isinstance(choice, float):   # the LQR weights Q = I, R = ρ I
            return lqr_gain(problem.system, Ru=choice * np.eye(problem.system.n_controls))
        return choice

    _dynamics_type = BeliefDynamics

    @classmethod
    def dense_means(cls, plan):
        return plan.belief.means                 # the belief's own grid is the dense one

    def _grid_tables(self, dynamics=None):
        return (dynamics or self.dynamics).flow_tables(self.substeps)

    def _dense_tables(self):
        return self._grid_tables()

    def _propagate(self, dynamics, start, controls, schedule, t0=0.0):
        # the interval ends by the check's kernel (what the search saw), the grid by numpy
        return dynamics.propagate(start, controls, substeps=self.substeps, schedule=schedule,
                                  t0=t0, chain=self._chain(self.gain_dynamics.index(dynamics)))

    def _control_points(self):
        return np.arange(self.tables.taus.shape[0])     # every grid point

    def _affine_rate(self):
        # the barrier condition holds the certified check's h well-behaved between points too
        st = self.settings
        return None if st.check == "dense" else float(st.rate(self.system.dt))

    def _certification_flow(self):
        n = self.system.n_states
        return CertificationFlow(self.tables, self.dynamics.A_cl, self.tables.Phi_cl,
                                 np.eye(n), np.eye(n), self.gain.T.copy())

    def _check_settings(self):
        st = self.settings
        return dict(substeps=st.substeps, barrier_rate=st.rate(self.system.dt), check=st.check)

    def _verdict(self):
        return grid_verdict(self._h, self._cond, self._cap, self._risk, self._barrier,
                            self._p_safe)


class DiscreteLTI(_LTIModel):
    """The discrete-time baseline belief model of an LTI system (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem (its ``risk``; the DT check is ``h ≥ 0`` at measurement times).
    gain : array_like, shape (m, n), optional
        Discrete feedback gain; the discrete LQR gain with identity weights by default.
    backend : {"auto", "jit", "sx"}
        Kernel backend.
    settings : CheckSettings, optional
        How intervals are checked (its ``risk``); the problem's by default.
    """

    mode = "dt"
    capabilities = frozenset({"certify", "refine", "connect", "affine_mean", "gain_choice",
                              "held_feedback", "true_schedule", "reference"})
    dense_grid = False
    _gain_name = "the discrete LQR gain"
    _discrete = True

    @classmethod
    def _default_gain(cls, problem):
        return dlqr_gain(problem.system)

    def _choice_gain(self, problem, choice, i):
        if isinstance(choice, float):   # the discrete LQR weights Q = I, R = ρ I
            return dlqr_gain(problem.system, Ru=choice * np.eye(problem.system.n_controls))
        raise ArgumentError(f"gains[{i}] must be an LQR weight (a positive number) for the "
                            f"'dt' model, whose held feedback needs its own discrete gain; got "
                            f"a matrix, a gain of the continuous-time controller.", "gains")

    _dynamics_type = DiscreteBeliefDynamics

    @classmethod
    def dense_means(cls, plan):
        # The DT belief lives at the measurement times; its nominal mean between them is the
        # same exact LTI flow as the continuous-time model's.
        dyn = BeliefDynamics(plan.system, plan.gain)
        return dyn.propagate(plan.belief[0], plan.controls, substeps=plan.substeps).means

    def _grid_tables(self, dynamics=None):
        return (dynamics or self.dynamics).grid_tables()

    def _dense_tables(self):
        return BeliefDynamics(self.system, self.gain).flow_tables(self.substeps)

    def _propagate(self, dynamics, start, controls, schedule, t0=0.0):
        return dynamics.propagate(start, controls, schedule=schedule, t0=t0)

    def _certification_flow(self):
        # The held feedback: d(t_k + τ) = (Φ(τ) − Ψ(τ)K_d) d_k, so [d; v] with v = −K_d d_k
        # constant follows ż = Ā z, Ā = [[A, B], [0, 0]], from z = [I; −K_d] d_k.
        s = self.system
        n, m = s.n_states, s.n_controls
        tables = self._dense_tables()
        Abar = np.zeros((n + m, n + m))
        Abar[:n, :n], Abar[:n, n:] = s.A, s.B
        E = np.stack([expm(Abar * t) for t in tables.taus])
        J = np.vstack([np.eye(n), -self.gain])
        Rs = np.vstack([np.eye(n), np.zeros((m, n))])
        Rc = np.vstack([np.zeros((n, m)), np.eye(m)])
        return CertificationFlow(tables, Abar, E, J, Rs, Rc)

    def _check_settings(self):
        return dict(substeps=1, barrier_rate=None, check="dense")

    def _control_points(self):
        return np.array([0])           # the held feedback, computed after the update

    def _affine_rate(self):
        return None

    def _verdict(self):
        ns = self._n_state
        if self._risk is not None:
            # Boole at t_k: states and the held control there; at t_{k+1}: the states (its
            # control is checked at the start of the next interval).
            if self._risk[0] > self._p_safe:
                return int(np.argmin(self._cap[0]))
            if quantile_risk(self._cap[1, :ns]).sum() > self._p_safe:
                return int(np.argmin(self._cap[1, :ns]))
            return -1
        h0, h1 = self._h[0], self._h[1, :ns]
        if h0.min() >= 0.0 and h1.min() >= 0.0:
            return -1
        if h0.min() < 0.0:
            return int(np.argmax(h0 < 0.0))
        return int(np.argmax(h1 < 0.0))


# --------------------------------------------------------------------------- steering


def _tail(traj):
    """A trajectory without its first point (joined onto the one before it)."""
    return BeliefTrajectory(traj.times[1:], traj.means[1:], traj.Sigma[1:], traj.Lambda[1:])
