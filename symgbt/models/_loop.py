"""The true closed loop a plan assumes, for Monte Carlo: the base and the LTI loop.

A belief model gives the closed loop of its plans (:meth:`BeliefModel.closed_loop`);
:mod:`symgbt.montecarlo` runs it on chunks of rollouts and tallies what it records. A loop
calls its tally at every fine step (``record``), at the plan's belief grid (``moments``) and
at the end (``finish``); see :class:`ClosedLoop`.

The LTI loop (:class:`LTIClosedLoop`) runs in error coordinates, which are exact for linear
systems: the estimation error ``e = x − x̂`` obeys ``de = Ae dt + G dw`` (the control
cancels) and jumps to ``(I − LC)e − Lv`` at a measurement; the deviation ``d = x̂ − x̌`` of the
estimate from the nominal follows the controller (``ḋ = (A − BK)d`` for the continuous
feedback, ``d(t_k + τ) = (Φ(τ) − Ψ(τ)K_d) d_k`` for the held one) and jumps by
``L(Ce + v)``; the state is ``x = x̌ + d + e``. The filter's gain ``L_k`` comes from its own
covariance recursion (:func:`filter_update`), written apart from the belief model's Kalman
update, so that the simulation checks the model rather than repeating it.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.linalg import expm

from .._docs import shared
from .._linalg import exact_flow, sqrt_psd, symmetrize

__all__ = ["ClosedLoop", "LTIClosedLoop", "filter_update"]


def filter_update(C, R, P):
    """The filter's own Kalman update of its covariance (Joseph form; batched over leading
    axes): ``(P⁺, L)``.

    Parameters
    ----------
    C : ndarray, shape (p, n) or (..., p, n)
        Measurement matrix (one, or one per covariance).
    R : ndarray, shape (p, p)
        Measurement covariance.
    P : ndarray, shape (..., n, n)
        Prior covariances.

    Returns
    -------
    P : ndarray, shape (..., n, n)
    L : ndarray, shape (..., n, p)
    """
    T = lambda M: np.swapaxes(M, -1, -2)  # noqa: E731
    CP = C @ P
    L = T(np.linalg.solve(CP @ T(C) + R, CP))
    IL = np.eye(P.shape[-1]) - L @ C
    return symmetrize(IL @ P @ T(IL) + L @ R @ T(L)), L


@shared
class ClosedLoop:
    """What every closed loop of a plan shares: its grid and the tally's protocol.

    ``run(noise, tally)`` simulates ``noise.rows`` rollouts: ``tally.begin(rows)``, then
    ``tally.record(i, x, ctrl_bad)`` at fine step ``i`` (true states ``x``, rows of rollouts;
    whether each control left ``U``) or ``tally.record_steps(i, X, ctrl_bad)`` for the fine
    steps from ``i`` on at once (a leading axis of steps), ``tally.moments(x, e, d)`` at
    every belief grid point (the state's deviation measured as :attr:`moment_offset` says,
    the estimation error, the estimate's deviation from the nominal) and
    ``tally.finish(x)`` with the final states. ``noise.normal(cols)`` gives standard
    normals, ``(rows, cols)``; ``noise.normal_steps(steps, cols)`` those of ``steps``
    such calls at once, ``(steps, rows, cols)``; a compiled loop splits the rows into runs of
    seed blocks (``noise.split(parts)``) and has each draw an interval's normals at once
    (``interval_layout``, ``interval_normals``).

    {loop}

    Attributes
    ----------
    step : float
        The fine step ``Δt / M``.
    steps : int
        Fine steps of the whole plan.
    grid : ndarray of int
        The fine steps at the plan's belief grid.
    nominal : ndarray, shape (steps + 1, n)
        The nominal mean on the fine grid.
    moment_offset : float or ndarray
        Added to the empirical mean of ``x`` (0: the moments are of ``x`` itself; the
        nominal where they are of the deviation).
    schedule : str
        ``"plan"`` or ``"true"``: whose measurement schedule the robot's filter follows.
    """

    schedule = "plan"
    #: ``"auto"``: a compiled loop where the loop has one and a compiler exists; ``"numpy"``:
    #: the numpy loop (the reference).
    backend = "auto"
    #: Threads a compiled loop may simulate a chunk's seed blocks in.
    workers = 1

    def __init__(self, problem, plan, fine_steps):
        s = problem.system
        self.problem, self.plan, self.fine_steps = problem, plan, fine_steps
        self.system = s
        self.dt = s.dt
        self.step = s.dt / fine_steps
        self.controls = plan.controls
        self.n_intervals = plan.controls.shape[0]
        self.steps = self.n_intervals * fine_steps
        self.position = list(s.position)
        self.stride = fine_steps // plan.belief.stride   # fine steps between belief points
        self.grid = np.arange(0, self.steps + 1, self.stride)
        self.moment_offset = 0.0

    def run(self, noise, tally):
        """Simulate a chunk of rollouts (see the class docstring).

        Parameters
        ----------
        noise : object
            ``normal(cols)`` and ``rows``.
        tally : object
            ``begin``, ``record``, ``moments``, ``finish``.
        """
        raise NotImplementedError


class _Feedback:
    """What the LTI controllers share: the nominal controls and ``u = ǔ_k − K d``, with
    ``d = x̂ − x̌`` (rows of rollouts)."""

    held = False

    def __init__(self, system, gains, index, controls, step, fine_steps):
        self.controls = controls
        self.index = index
        self.gains_T = np.swapaxes(gains, 1, 2).copy()

    def control(self, k, d):
        """The control at ``t_k`` for deviations ``d`` (shape (c, n)); shape (c, m)."""
        return self.controls[k] - d @ self.gains_T[self.index[k]]


class ContinuousFeedback(_Feedback):
    """``u(t) = ǔ_k − K d(t)`` on the continuously predicted estimate, ``ḋ = (A − BK) d``."""

    def __init__(self, system, gains, index, controls, step, fine_steps):
        super().__init__(system, gains, index, controls, step, fine_steps)
        self.closed_T = [expm((system.A - system.B @ K) * step).T.copy() for K in gains]
        self.flows = np.stack(self.closed_T)          # the compiled loop's, one per gain

    def begin(self, k, d):
        """Start interval ``k`` with the deviations ``d`` at ``t_k`` (after its update)."""
        self._uk = self.controls[k]
        g = self.index[k]
        self._closed_T, self._gain_T = self.closed_T[g], self.gains_T[g]

    def interval(self, d, fine):
        """The deviations at fine steps ``1 .. fine`` of the interval from ``d`` at its start,
        ``(fine, c, n)``, and the controls there, ``(fine, c, m)``."""
        D = np.empty((fine, *d.shape))
        for j in range(fine):          # one fine step of the exact closed-loop flow each
            d = D[j] = d @ self._closed_T
        return D, self._uk - D @ self._gain_T


class HeldFeedback(_Feedback):
    """``u_k = ǔ_k − K_d d_k`` computed at ``t_k`` after the update and held until ``t_{k+1}``;
    then ``d(t_k + τ) = (Φ(τ) − Ψ(τ) K_d) d_k`` (exact from ``t_k``, so ``step`` ignores the
    previous ``d``)."""

    held = True

    def __init__(self, system, gains, index, controls, step, fine_steps):
        super().__init__(system, gains, index, controls, step, fine_steps)
        n = system.n_states
        D = np.empty((len(gains), fine_steps + 1, n, n))     # Φ(τ_j) − Ψ(τ_j) K_d
        for j in range(fine_steps + 1):
            P, Q, _ = exact_flow(system.A, system.B, np.zeros((n, n)), j * step)
            D[:, j] = P - Q @ gains
        self.held_T = self.flows = np.swapaxes(D, 2, 3).copy()

    def begin(self, k, d):
        """Start interval ``k`` with the deviations ``d`` at ``t_k`` (after its update)."""
        self._dk = d
        self._u = self.control(k, d)
        self._held_T = self.held_T[self.index[k]]

    def interval(self, d, fine):
        """The deviations at fine steps ``1 .. fine``, exact from ``t_k``, ``(fine, c, n)``,
        and the control held over them, ``(1, c, m)``."""
        return self._dk @ self._held_T[1:fine + 1], self._u[None]


@shared
class LTIClosedLoop(ClosedLoop):
    """The true closed loop of a plan of an LTI system, in error coordinates (see the module
    docstring).

    {loop}
    gains : ndarray, shape (G, m, n)
        The gains the plan chose from.
    index : ndarray of int, shape (k,)
        The gain of each interval.
    held : bool
        Whether the feedback is computed at each measurement and held.
    true_schedule : bool
        Measure where each rollout's true position is (sensing regions).
    """

    def __init__(self, problem, plan, fine_steps, gains, index, held=False,
                 true_schedule=False):
        super().__init__(problem, plan, fine_steps)
        s = self.system
        h = self.step
        n = s.n_states
        feedback = HeldFeedback if held else ContinuousFeedback
        self.controller = feedback(s, gains, index, self.controls, h, fine_steps)
        Phi, Psi, W = exact_flow(s.A, s.B, s.process_noise, h)
        self.Phi_T = Phi.T.copy()
        self._identity_flow = bool(np.array_equal(Phi, np.eye(n)))   # A = 0: e sums its noise
        self.noise_T = sqrt_psd(W).T.copy()               # W = R Rᵀ, R symmetric
        xn = np.empty((self.steps + 1, n))
        xn[0] = problem.start.mean
        for k in range(self.n_intervals):
            bu = Psi @ self.controls[k]                  # the control's step, held
            for j in range(fine_steps):
                i = k * fine_steps + j
                xn[i + 1] = Phi @ xn[i] + bu
        self.nominal = xn
        # The filter's own covariance recursion and gains (independent of the belief model),
        # with the measurements of the plan's schedule (the R of each t_k, or none).
        PhiD, _, WD = exact_flow(s.A, s.B, s.process_noise, s.dt)
        self.PhiD, self.WD = PhiD, WD
        P = problem.start.Sigma.copy()
        self.kalman_T, self.R_root_T = [], []
        C = s.C
        noises = plan.measurement_noise
        for k in range(self.n_intervals):
            P = symmetrize(PhiD @ P @ PhiD.T + WD)
            if not plan.measured[k]:
                self.kalman_T.append(None)
                self.R_root_T.append(None)
                continue
            R = noises[k]
            P, L = filter_update(C, R, P)
            self.kalman_T.append(L.T.copy())
            self.R_root_T.append(sqrt_psd(R).T.copy())
        self.C_T = C.T.copy()
        # or, with true_schedule, each rollout's own: the sensor of its true position
        self.sensing = problem.sensing if true_schedule else None
        if self.sensing is not None:
            self.schedule = "true"
            sensors = [r.R for r in self.sensing.regions] + [self.sensing.outside]
            self.sensor_roots = [None if R is None else sqrt_psd(R).T.copy() for R in sensors]

    def run(self, noise, tally):
        kernel = self._kernel()
        if kernel is not None:
            return self._run_compiled(kernel, noise, tally)
        n, c = self.system.n_states, noise.rows
        cons, ctrl, xn = self.problem.constraints, self.controller, self.nominal
        fine = self.fine_steps
        b0 = self.problem.start
        e, d, x = self._start(noise, tally)
        p = self.C_T.shape[1]
        P = None if self.sensing is None else np.repeat(b0.Sigma[None], c, axis=0)
        # fine steps 1 .. M of each interval at once: the noise of all of them, then the
        # estimation error by its exact flow step after step, the deviation and the
        # control by the controller's, the states, and what they violate
        grid = np.flatnonzero(np.arange(1, fine + 1) % self.stride == 0)
        for k in range(self.n_intervals):
            ctrl.begin(k, d)
            W = noise.normal_steps(fine, n) @ self.noise_T        # same draws, step by step
            if self._identity_flow:                # e_j = e_{j-1} + w_j: sums in the same order
                E = np.cumsum(np.concatenate([e[None], W]), axis=0)[1:]
            else:
                E = np.empty((fine, c, n))
                for j in range(fine):
                    e = E[j] = e @ self.Phi_T + W[j]
            D, U = ctrl.interval(d, fine)
            bad = cons.control_violations(U.reshape(-1, U.shape[-1])).reshape(U.shape[:2])
            bad = np.broadcast_to(bad, (fine, c)).copy()
            X = xn[k * fine + 1:(k + 1) * fine + 1, None] + D + E
            x, e, d = X[-1], E[-1], D[-1]
            z = noise.normal(p)            # drawn measured or not: same streams
            if P is not None:
                P, Ly = self._own_update(P, x, e, z)
                e, d = e - Ly, d + Ly
            elif self.kalman_T[k] is not None:
                y = e @ self.C_T + z @ self.R_root_T[k]
                Ly = y @ self.kalman_T[k]
                e, d = e - Ly, d + Ly
            if k + 1 < self.n_intervals:  # the control after the update applies from t_k
                bad[-1] |= cons.control_violations(ctrl.control(k + 1, d))
            tally.record_steps(k * fine + 1, X, bad)
            for j in grid:                 # the belief grid's points (the last after the update)
                last = j == fine - 1
                tally.moments(X[j], e if last else E[j], d if last else D[j])
        tally.finish(x)

    def _start(self, noise, tally):
        """A chunk's start: the estimation errors and the deviations drawn from the start
        belief, the states, and what the tally records at ``t_0``; returns ``(e, d, x)``."""
        n, b0, ctrl = self.system.n_states, self.problem.start, self.controller
        e = noise.normal(n) @ sqrt_psd(b0.Sigma)
        d = noise.normal(n) @ sqrt_psd(b0.Lambda)
        tally.begin(noise.rows)
        x = self.nominal[0] + d + e
        tally.record(0, x, self.problem.constraints.control_violations(ctrl.control(0, d)))
        tally.moments(x, e, d)
        return e, d, x

    def _kernel(self):
        """The compiled rollout loop (:mod:`symgbt.kernels.rollout`) when it runs this loop:
        with the plan's schedule, ``backend="auto"`` and a C compiler; else None."""
        if self.backend != "auto" or self.sensing is not None:
            return None
        if not hasattr(self, "_rollout"):
            from ..kernels.rollout import rollout_kernel

            s = self.system
            k = self._rollout = rollout_kernel(self.problem.constraints, s.n_states,
                                               s.n_controls, s.C.shape[0])
            if k is not None:
                ctrl = self.controller
                k.flows(self.Phi_T, self.noise_T, self._identity_flow, ctrl.held, ctrl.flows)
        return self._rollout

    def _run_compiled(self, kernel, noise, tally):
        """:meth:`run` with each interval's fine steps in the compiled loop (the same draws,
        the same counts; the moments to rounding)."""
        n, c = self.system.n_states, noise.rows
        ctrl, xn, fine = self.controller, self.nominal, self.fine_steps
        e, d, x = (np.ascontiguousarray(v, dtype=float) for v in self._start(noise, tally))
        parts, start = [], 0
        for group in noise.split(self.workers):   # whole seed blocks: each its own stream
            offsets = group.interval_layout(fine, n, self.C_T.shape[1])
            parts.append((start, start + group.rows, offsets, group.interval_normals))
            start += group.rows
        grid = np.flatnonzero(np.arange(1, fine + 1) % self.stride == 0)
        kernel.chunk(fine, e, d, x, parts, grid, tally.position_rows(c), tally.needs_flags)
        gains, index, K = ctrl.gains_T, ctrl.index, self.n_intervals
        pool = ThreadPoolExecutor(len(parts)) if len(parts) > 1 else None
        try:
            for k in range(K):
                g = index[k]
                update = None if self.kalman_T[k] is None else \
                    (self.C_T, self.R_root_T[k], self.kalman_T[k])
                nxt = (self.controls[k + 1], gains[index[k + 1]]) if k + 1 < K else None
                kernel.interval(xn[k * fine + 1:(k + 1) * fine + 1], g, gains[g],
                                self.controls[k], update, nxt, pool)
                flags = kernel.flags
                nk = len(kernel.state_kinds)
                tally.record_counted(k * fine + 1,
                                     dict(zip(kernel.state_kinds, kernel.counts[:nk])),
                                     kernel.counts[nk], kernel.counts[nk + 1], kernel.bad,
                                     kernel.positions, None if flags is None else
                                     ((flags & 1).view(bool), (flags >> 1).view(bool)))
                tally.add_moments(kernel.S1, kernel.S2)
        finally:
            if pool is not None:
                pool.shutdown()
        tally.finish(x)

    def _own_update(self, P, x, e, z):
        """Each rollout's filter at a measurement time, with the sensor of its true position:
        returns its covariance after the update and the correction ``L y`` (zero rows where
        nothing is measured)."""
        P = symmetrize(self.PhiD @ P @ self.PhiD.T + self.WD)
        sensor = np.atleast_1d(self.sensing.sensor(x[:, self.position]))
        Ly = np.zeros_like(e)
        C = self.C_T.T
        roots = self.sensor_roots
        for i, root in enumerate(roots):
            rows = np.flatnonzero(sensor == (i if i < len(roots) - 1 else -1))
            if rows.size == 0 or root is None:
                continue
            P[rows], L = filter_update(C, root.T @ root, P[rows])
            y = e[rows] @ self.C_T + z[rows] @ root
            Ly[rows] = np.einsum("cij,cj->ci", L, y)
        return P, Ly
