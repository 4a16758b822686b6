"""Monte-Carlo simulation of the true closed loop, and what it says about a plan.

The protocol of design.md §5. Each rollout draws the true initial state from the start
belief and simulates the true SDE ``dx = (Ax + Bu)dt + G dw`` exactly over fine steps
``h = Δt / M``, with an online Kalman filter updated at every ``t_k`` with a sampled
measurement ``z = Cx + v`` and the controller the plan's belief model assumed
(:meth:`symgbt.models.BeliefModel.feedback`), for example:

* ``"ct"``: ``u(t) = ǔ_k − K (x̂(t) − x̌(t))`` on the continuously predicted estimate;
* ``"dt"``: ``u_k = ǔ_k − K_d (x̂_k − x̌_k)`` computed at ``t_k`` after the update and held.

The simulation runs in error coordinates, which are exact for linear systems: the
estimation error ``e = x − x̂`` obeys ``de = Ae dt + G dw`` (the control cancels) and jumps
to ``(I − LC)e − Lv`` at a measurement; the deviation ``d = x̂ − x̌`` of the estimate from the
nominal follows the controller (``ḋ = (A − BK)d`` for ``"ct"``,
``d(t_k + τ) = (Φ(τ) − Ψ(τ)K_d) d_k`` for ``"dt"``) and jumps by ``L(Ce + v)``; the state is
``x = x̌ + d + e``. The filter's gain ``L_k`` comes from its own covariance recursion, written
here on purpose apart from the belief model's Kalman update, so that the simulation checks
the model rather than repeating it.

For a :class:`~symgbt.NonlinearSystem` the simulation runs on the state itself
(:class:`_NonlinearSimulator`): the true SDE ``dx = f(x, u) dt + G dw`` by the stochastic
Heun scheme on the fine steps (strong order 1 for additive noise, order 2 on the drift),
the robot's extended Kalman filter predicting its estimate by ``ẋ̂ = f(x̂, u)`` (RK4) and
its covariance by ``Ṗ = A(x̂)P + PA(x̂)ᵀ + GQGᵀ`` (Heun), updated at each ``t_k`` with
``C = ∂h/∂x`` at its own estimate and the innovation's angles wrapped, and the controller
``u = ǔ_k − K_k wrap(x̂ − x̌)`` with the plan's gains (for ``"dt"`` computed at ``t_k`` and
held). The report's :attr:`predicted_cov`
beside its empirical :attr:`cov` shows where the linearised belief stops holding.

At every fine step the simulator records collisions (inside an obstacle, outside the
workspace or the velocity bounds) and controls outside ``U`` (at a measurement time both the
control before and after the update). Rollouts are vectorised and processed in chunks, so
memory stays bounded whatever their number. Randomness is drawn per block of
:data:`SEED_BLOCK` rollouts, each block with its own stream spawned from the seed, so the
same seed gives the same rollouts whatever the chunk size.
"""

from __future__ import annotations

import numbers

import casadi as ca
import numpy as np
from scipy.stats import beta as beta_dist

from . import models
from ._linalg import exact_flow, sqrt_psd, symmetrize
from ._validation import as_seed, check_names
from .errors import ArgumentError, ArgumentTypeError
from .kernels import bind_buffers, compiled_function, signature
from .plan import Plan
from .problem import Problem
from .systems import NonlinearSystem

__all__ = ["evaluate", "MonteCarloReport", "clopper_pearson_upper", "SEED_BLOCK"]

#: Rollouts that share one random stream (a chunk holds whole blocks).
SEED_BLOCK = 1000


def clopper_pearson_upper(k, n, confidence=0.95):
    """One-sided Clopper–Pearson upper confidence bound of a binomial proportion.

    Parameters
    ----------
    k : int or array_like
        Successes (here: rollouts violating).
    n : int
        Trials.
    confidence : float
        Confidence level in (0, 1).

    Returns
    -------
    float or ndarray
    """
    k = np.asarray(k, dtype=float)
    up = beta_dist.ppf(confidence, k + 1, n - k)
    return np.where(k >= n, 1.0, up)


class MonteCarloReport:
    """What the Monte-Carlo simulation of one plan measured.

    Attributes
    ----------
    success_probability : float
        Fraction of rollouts with no violation at any fine step and the final state in
        the goal.
    collision_free_probability : float
        Fraction with no state violation at any fine step.
    goal_probability : float
        Fraction whose final state is in the goal.
    control_ok_probability : float
        Fraction whose control stayed in ``U`` at every fine step.
    times : ndarray, shape (K M + 1,)
        Fine time grid.
    violation_probability : ndarray, shape (K M + 1,)
        ``p̂(t) = p̂_state(t) + p̂_control(t)`` (the paper's sum).
    violation_by_kind : dict of str to ndarray
        Per-instant fraction of rollouts violating each kind of constraint.
    max_violation_probability : float
        ``max_t p̂(t)``.
    max_violation_upper : float
        Clopper–Pearson upper bound (at ``confidence``) of ``p̂`` at its maximum: the sum of
        the bounds of its state and control parts.
    chance_constraint_satisfied : bool
        ``max p̂ <= P_safe``.
    grid_times : ndarray
        The plan's belief grid (CT: dense, DT: measurement times).
    mean : ndarray
        Empirical mean of the true state at ``grid_times`` (to compare with the belief's).
    cov : ndarray
        Empirical covariance of the true state at ``grid_times`` (to compare with ``Γ``).
    Sigma_hat : ndarray
        Empirical covariance of the estimation error at ``grid_times`` (after the update at
        measurement times; to compare with ``Σ``).
    Lambda_hat : ndarray
        Empirical covariance of the estimate around the nominal (to compare with ``Λ``).
    predicted_cov : ndarray
        The plan's predicted total covariance ``Γ = Σ + Λ`` at ``grid_times``.
    samples : ndarray, shape (n_samples, K M + 1, d)
        Positions of the first rollouts, for plotting.
    schedule : str
        Whose schedule the robot's filter measured by: ``"plan"`` or ``"true"``.
    """

    _FIELDS = frozenset({
        "n_rollouts", "seed", "fine_steps", "mode", "p_safe", "confidence",
        "success_probability", "collision_free_probability", "goal_probability",
        "control_ok_probability", "times", "violation_probability", "violation_by_kind",
        "max_violation_probability", "max_violation_time", "max_violation_upper",
        "chance_constraint_satisfied", "grid_times", "mean", "cov", "Sigma_hat",
        "Lambda_hat", "samples", "schedule", "_state_counts", "_control_counts",
        "predicted_cov", "position"})

    def __init__(self, **fields):
        check_names("MonteCarloReport got unknown fields", fields, self._FIELDS)
        self.__dict__.update(fields)

    def covariance_error(self, components=None):
        """Relative error of the empirical covariance against the predicted one along the
        plan: ``‖Ĉ(t) − Γ(t)‖_F / ‖Γ(t)‖_F`` on the chosen state components.

        Parameters
        ----------
        components : sequence of int, optional
            State indices; the positions by default.

        Returns
        -------
        ndarray, shape (len(grid_times),)
        """
        idx = list(self.position if components is None else components)
        C = self.cov[:, idx][:, :, idx]
        G = self.predicted_cov[:, idx][:, :, idx]
        return np.linalg.norm(C - G, axis=(1, 2)) / np.linalg.norm(G, axis=(1, 2))

    @property
    def violation_upper(self):
        """Clopper–Pearson upper bound of ``p̂(t)`` at every instant."""
        n, c = self.n_rollouts, self.confidence
        return (clopper_pearson_upper(self._state_counts, n, c)
                + clopper_pearson_upper(self._control_counts, n, c))

    def to_dict(self):
        """Plain-data summary (scalars and the per-instant probabilities)."""
        return {
            "n_rollouts": self.n_rollouts, "seed": self.seed, "fine_steps": self.fine_steps,
            "mode": self.mode, "p_safe": self.p_safe, "schedule": self.schedule,
            "success_probability": self.success_probability,
            "collision_free_probability": self.collision_free_probability,
            "goal_probability": self.goal_probability,
            "control_ok_probability": self.control_ok_probability,
            "max_violation_probability": self.max_violation_probability,
            "max_violation_upper": self.max_violation_upper,
            "max_violation_time": self.max_violation_time,
            "chance_constraint_satisfied": self.chance_constraint_satisfied,
            "times": self.times.tolist(),
            "violation_probability": self.violation_probability.tolist(),
            "violation_by_kind": {k: v.tolist() for k, v in self.violation_by_kind.items()},
        }

    def plot(self, ax=None):
        """Draw ``p̂(t)`` by kind and in total against ``P_safe`` (:func:`plotting.plot_violations`).

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.

        Returns
        -------
        list of matplotlib artists
        """
        from .plotting import plot_violations

        return plot_violations(self, ax=ax)

    def plot_rollouts(self, problem, ax=None):
        """Draw the sampled rollouts in the workspace (:func:`plotting.plot_rollouts`).

        Parameters
        ----------
        problem : Problem
            The problem (obstacles, goal, workspace).
        ax : matplotlib Axes, optional
            Where to draw; a new figure when None.

        Returns
        -------
        list of matplotlib artists
        """
        from .plotting import plot_rollouts

        return plot_rollouts(self, problem, ax=ax)

    def __repr__(self):
        return (f"MonteCarloReport({self.mode}, n={self.n_rollouts}, "
                f"success={self.success_probability:.4f}, "
                f"max_violation={self.max_violation_probability:.4f} "
                f"(upper {self.max_violation_upper:.4f}), "
                f"satisfied={self.chance_constraint_satisfied})")


def evaluate(problem, plan, n_rollouts=1000, seed=0, fine_steps=None, chunk_size=2000,
             n_samples=20, confidence=0.95, schedule="plan", progress=None):
    """Simulate the true closed loop of ``plan`` and report what it measured.

    Parameters
    ----------
    problem : Problem
        The problem the plan solves (sets, noise, start belief).
    plan : Plan
        The plan (its belief model decides the controller).
    n_rollouts : int
        Number of rollouts (the paper's tables use 5000).
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Randomness of the rollouts. Rollout ``i`` draws from the stream of block
        ``i // SEED_BLOCK`` spawned from it, so the same seed gives the same rollouts, hence
        the same counts and probabilities, whatever ``chunk_size``; the empirical moments
        agree to rounding (they are sums taken chunk by chunk).
    fine_steps : int, optional
        Fine steps ``M`` per measurement interval, a multiple of the plan's sub-steps ``m``;
        ``4 m`` by default (the protocol asks for ``M >= 4m``).
    chunk_size : int
        Rollouts simulated at once (bounds the memory); rounded up to whole seed blocks.
    n_samples : int
        Rollouts whose positions are kept for plotting.
    confidence : float
        Level of the Clopper–Pearson bounds.
    schedule : {"plan", "true"}
        With sensing regions (:class:`symgbt.Sensing`): the robot's filter measures when the
        plan's schedule says so (``"plan"``, decided by the nominal, what the belief
        assumed), or where its true position at ``t_k`` is (``"true"``, each rollout its own
        schedule and Kalman gains), to show how far the nominal rule is from it.
    progress : callable, optional
        ``progress(done, n_rollouts)`` after each chunk.

    Returns
    -------
    MonteCarloReport
    """
    if not isinstance(problem, Problem):
        raise ArgumentTypeError(f"problem must be a Problem; got {type(problem).__name__}.",
                                "problem")
    if not isinstance(plan, Plan):
        raise ArgumentTypeError(f"plan must be a Plan; got {type(plan).__name__}.", "plan")
    plan.check_problem(problem, "the rollouts are checked against this problem")
    n_rollouts = _positive_int("n_rollouts", n_rollouts)
    chunk_size = _positive_int("chunk_size", chunk_size)
    substeps = plan.substeps
    fine_steps = 4 * substeps if fine_steps is None else _positive_int("fine_steps", fine_steps)
    if fine_steps % substeps:
        raise ArgumentError(f"fine_steps must be a multiple of the plan's substeps m = "
                            f"{substeps}; got {fine_steps}.", "fine_steps")
    if isinstance(n_samples, bool) or not isinstance(n_samples, numbers.Integral) \
            or n_samples < 0:
        raise ArgumentError(f"n_samples must be an integer >= 0; got {n_samples!r}.",
                            "n_samples")
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real) \
            or not 0 < confidence < 1:
        raise ArgumentError(f"confidence must lie in (0, 1); got {confidence!r}.",
                            "confidence")
    if schedule not in ("plan", "true"):
        raise ArgumentError(f"schedule must be 'plan' or 'true'; got {schedule!r}.", "schedule")
    if schedule == "true" and problem.sensing is None:
        raise ArgumentError("schedule must be 'plan' for a problem without sensing regions "
                            "(every t_k is measured); got 'true'.", "schedule")
    if progress is not None and not callable(progress):
        raise ArgumentTypeError(f"progress must be callable; got {type(progress).__name__}.",
                                "progress")
    seed = as_seed("seed", seed)
    blocks = -(-n_rollouts // SEED_BLOCK)
    if isinstance(seed, np.random.Generator):
        streams = seed.spawn(blocks)
    else:
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        streams = [np.random.default_rng(c) for c in ss.spawn(blocks)]
    per_chunk = max(1, -(-chunk_size // SEED_BLOCK))
    if isinstance(problem.system, NonlinearSystem):
        if schedule == "true":
            raise ArgumentError("schedule must be 'plan' for a nonlinear system; got 'true'.",
                                "schedule")
        sim = _NonlinearSimulator(problem, plan, fine_steps)
    else:
        sim = _Simulator(problem, plan, fine_steps, true_schedule=schedule == "true")
    acc = sim.accumulators(n_samples)
    done = 0
    for b0 in range(0, blocks, per_chunk):
        chunk = streams[b0:b0 + per_chunk]
        sizes = [min(SEED_BLOCK, n_rollouts - (b0 + i) * SEED_BLOCK) for i in range(len(chunk))]
        c = sum(sizes)
        sim.run(_BlockStreams(chunk, sizes), acc, keep=max(0, min(n_samples - done, c)))
        done += c
        if progress is not None:
            progress(done, n_rollouts)
    return sim.report(acc, n_rollouts, seed if isinstance(seed, numbers.Integral) else None,
                      confidence)



def _positive_int(name, v):
    if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
        raise ArgumentError(f"{name} must be a positive integer; got {v!r}.", name)
    return int(v)


def _filter_update(C, R, P):
    """The filter's own Kalman update of its covariance (Joseph form; batched over leading
    axes): ``(P⁺, L)``."""
    T = lambda M: np.swapaxes(M, -1, -2)  # noqa: E731
    L = T(np.linalg.solve(C @ P @ C.T + R, C @ P))
    IL = np.eye(P.shape[-1]) - L @ C
    return symmetrize(IL @ P @ T(IL) + L @ R @ T(L)), L


class _BlockStreams:
    """Standard normals for a chunk of rollouts, each block of rows from its own stream."""

    def __init__(self, streams, sizes):
        self.streams, self.sizes = streams, sizes
        self.rows = sum(sizes)
        self._buffers = {}

    def normal(self, cols):
        """``(rows, cols)`` standard normals, each block's rows drawn from its stream.

        The array is a buffer that the next call with the same ``cols`` overwrites.
        """
        out = self._buffers.get(cols)
        if out is None:
            out = self._buffers[cols] = np.empty((self.rows, cols))
        i = 0
        for rng, k in zip(self.streams, self.sizes):
            rng.standard_normal(out=out[i:i + k])
            i += k
        return out


class _Simulator:
    """The true closed loop of one plan, in error coordinates (see the module docstring)."""

    def __init__(self, problem, plan, fine_steps, true_schedule=False):
        s = problem.system
        self.problem, self.plan, self.fine_steps = problem, plan, fine_steps
        self.dt = s.dt
        self.step = h = s.dt / fine_steps
        n = s.n_states
        self.controls = plan.controls
        self.n_intervals = self.controls.shape[0]
        model, index = models.plan_model(problem, plan)
        self.controller = model.feedback(self.controls, fine_steps, gains=index)
        Phi, Psi, W = exact_flow(s.A, s.B, s.process_noise, h)
        self.Phi_T = Phi.T.copy()
        self.noise_T = sqrt_psd(W).T.copy()               # W = R Rᵀ, R symmetric
        # nominal on the fine grid
        steps = self.n_intervals * fine_steps
        xn = np.empty((steps + 1, n))
        xn[0] = problem.start.mean
        for k in range(self.n_intervals):
            for j in range(fine_steps):
                i = k * fine_steps + j
                xn[i + 1] = Phi @ xn[i] + Psi @ self.controls[k]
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
            P, L = _filter_update(C, R, P)
            self.kalman_T.append(L.T.copy())
            self.R_root_T.append(sqrt_psd(R).T.copy())
        self.C_T = C.T.copy()
        # or, with true_schedule, each rollout's own: the sensor of its true position
        self.sensing = problem.sensing if true_schedule else None
        if self.sensing is not None:
            sensors = [r.R for r in self.sensing.regions] + [self.sensing.outside]
            self.sensor_roots = [None if R is None else sqrt_psd(R).T.copy() for R in sensors]
        self.constraints = problem.constraints
        self.kinds = [k for k in dict.fromkeys(self.constraints.kinds)]
        self.goal_H, self.goal_g = problem.goal.unit_faces
        self.position = list(s.position)
        self.stride = fine_steps // plan.belief.stride   # fine steps between belief points
        self.grid = np.arange(0, steps + 1, self.stride)
        self.steps = steps
        self.moment_offset = 0.0         # the state's moments are of x itself

    def accumulators(self, n_samples):
        n, steps, G = self.problem.system.n_states, self.steps, len(self.grid)
        d = len(self.position)
        return {
            "state": np.zeros(steps + 1, dtype=np.int64),
            **{k: np.zeros(steps + 1, dtype=np.int64) for k in self.kinds},
            "success": 0, "free": 0, "goal": 0, "ctrl_ok": 0,
            "sx": np.zeros((G, n)), "sxx": np.zeros((G, n, n)),
            "se": np.zeros((G, n)), "see": np.zeros((G, n, n)),
            "sd": np.zeros((G, n)), "sdd": np.zeros((G, n, n)),
            "samples": np.zeros((n_samples, steps + 1, d)), "kept": 0,
        }

    def run(self, noise, acc, keep):
        s = self.problem.system
        n, c = s.n_states, noise.rows
        cons, ctrl, xn = self.constraints, self.controller, self.nominal
        fine = self.fine_steps
        b0 = self.problem.start
        e = noise.normal(n) @ sqrt_psd(b0.Sigma)
        d = noise.normal(n) @ sqrt_psd(b0.Lambda)
        bad_state = np.zeros(c, dtype=bool)
        bad_ctrl = np.zeros(c, dtype=bool)
        g = 0

        def record(i, x, ctrl_bad):
            self._record(acc, i, x, ctrl_bad, bad_state, bad_ctrl, keep)

        def moments(x, e, d):
            nonlocal g
            acc["sx"][g] += x.sum(axis=0)
            acc["sxx"][g] += x.T @ x
            acc["se"][g] += e.sum(axis=0)
            acc["see"][g] += e.T @ e
            acc["sd"][g] += d.sum(axis=0)
            acc["sdd"][g] += d.T @ d
            g += 1

        x = xn[0] + d + e
        record(0, x, cons.control_violations(ctrl.control(0, d)))
        moments(x, e, d)
        p = self.C_T.shape[1]
        P = None if self.sensing is None else np.repeat(b0.Sigma[None], c, axis=0)
        for k in range(self.n_intervals):
            ctrl.begin(k, d)
            held_bad = None
            for j in range(1, fine + 1):
                i = k * fine + j
                e = e @ self.Phi_T + noise.normal(n) @ self.noise_T
                d, u = ctrl.step(j, d)
                if ctrl.held:
                    if held_bad is None:
                        held_bad = cons.control_violations(u)
                    ctrl_bad = held_bad
                else:
                    ctrl_bad = cons.control_violations(u)
                x = xn[i] + d + e
                if j == fine:
                    z = noise.normal(p)            # drawn measured or not: same streams
                    if P is not None:
                        P, Ly = self._own_update(P, x, e, z)
                        e = e - Ly
                        d = d + Ly
                    elif self.kalman_T[k] is not None:
                        y = e @ self.C_T + z @ self.R_root_T[k]
                        Ly = y @ self.kalman_T[k]
                        e = e - Ly
                        d = d + Ly
                    if k + 1 < self.n_intervals:  # the control after the update applies from t_k
                        ctrl_bad = ctrl_bad | cons.control_violations(ctrl.control(k + 1, d))
                record(i, x, ctrl_bad)
                if i % self.stride == 0:
                    moments(x, e, d)
        self._finish(acc, x, bad_state, bad_ctrl, keep)

    def _record(self, acc, i, x, ctrl_bad, bad_state, bad_ctrl, keep):
        """Count the violations of the rollouts' states ``x`` and controls at fine step ``i``
        and mark the rollouts that violated (``bad_state``, ``bad_ctrl``, in place)."""
        st = np.zeros(len(x), dtype=bool)
        for kind, hit in self.constraints.state_violations(x).items():
            acc[kind][i] += np.count_nonzero(hit)
            st |= hit
        acc["state"][i] += np.count_nonzero(st)
        acc["control"][i] += np.count_nonzero(ctrl_bad)
        np.logical_or(bad_state, st, out=bad_state)
        np.logical_or(bad_ctrl, ctrl_bad, out=bad_ctrl)
        if keep:
            acc["samples"][acc["kept"]:acc["kept"] + keep, i] = x[:keep, self.position]

    def _finish(self, acc, x, bad_state, bad_ctrl, keep):
        """The outcome of the rollouts with final states ``x``."""
        in_goal = (x[:, self.position] @ self.goal_H.T <= self.goal_g).all(axis=1)
        acc["success"] += int(np.count_nonzero(~bad_state & ~bad_ctrl & in_goal))
        acc["free"] += int(np.count_nonzero(~bad_state))
        acc["goal"] += int(np.count_nonzero(in_goal))
        acc["ctrl_ok"] += int(np.count_nonzero(~bad_ctrl))
        acc["kept"] += keep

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
            P[rows], L = _filter_update(C, root.T @ root, P[rows])
            y = e[rows] @ self.C_T + z[rows] @ root
            Ly[rows] = np.einsum("cij,cj->ci", L, y)
        return P, Ly

    def report(self, acc, N, seed, confidence):
        fine = self.fine_steps
        times = np.arange(self.steps + 1) * self.step
        # measurement times exactly
        times[::fine] = np.arange(self.n_intervals + 1) * self.dt
        p_state = acc["state"] / N
        p_ctrl = acc["control"] / N
        p = p_state + p_ctrl
        i = int(np.argmax(p))
        upper = float(clopper_pearson_upper(acc["state"][i], N, confidence)
                      + clopper_pearson_upper(acc["control"][i], N, confidence))

        def cov(s1, s2):
            mu = acc[s1] / N
            return mu, (acc[s2] - N * np.einsum("gi,gj->gij", mu, mu)) / (N - 1)

        mean, C = cov("sx", "sxx")
        mean = mean + self.moment_offset
        _, Se = cov("se", "see")
        _, Sd = cov("sd", "sdd")
        return MonteCarloReport(
            n_rollouts=N, seed=seed, fine_steps=fine, mode=self.plan.mode,
            p_safe=self.problem.p_safe, confidence=confidence,
            success_probability=acc["success"] / N,
            collision_free_probability=acc["free"] / N,
            goal_probability=acc["goal"] / N,
            control_ok_probability=acc["ctrl_ok"] / N,
            times=times, violation_probability=p,
            violation_by_kind={k: acc[k] / N for k in self.kinds},
            max_violation_probability=float(p[i]), max_violation_time=float(times[i]),
            max_violation_upper=upper,
            chance_constraint_satisfied=bool(p[i] <= self.problem.p_safe),
            grid_times=times[self.grid], mean=mean, cov=C, Sigma_hat=Se, Lambda_hat=Sd,
            samples=acc["samples"][: acc["kept"]],
            schedule="plan" if self.sensing is None else "true",
            predicted_cov=self.plan.belief.total_cov, position=tuple(self.position),
            _state_counts=acc["state"], _control_counts=acc["control"],
        )


class _NonlinearSimulator(_Simulator):
    """The true closed loop of a plan of a nonlinear system, on the state itself (see the
    module docstring). Moments are of ``wrap(x − x̌)`` (the report adds ``x̌`` back)."""

    def __init__(self, problem, plan, fine_steps):
        s = problem.system
        self.problem, self.plan, self.fine_steps = problem, plan, fine_steps
        self.system = s
        self.dt = s.dt
        self.step = h = s.dt / fine_steps
        self.controls = plan.controls
        self.n_intervals = k = self.controls.shape[0]
        self.gains_T = np.swapaxes(plan.gains, 1, 2).copy()
        steps = k * fine_steps
        # the nominal on the half steps of the fine grid (RK4 stages need the midpoints)
        f = lambda x, u: np.array(s.f(x, u)).ravel()  # noqa: E731
        half = np.empty((2 * steps + 1, s.n_states))
        half[0] = problem.start.mean
        for i in range(2 * steps):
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
        self.D = s.process_noise
        self.measured = plan.measured
        self.R_roots = [sqrt_psd(R).T.copy() if m else None
                        for R, m in zip(plan.measurement_noise, self.measured)]
        self.R = plan.measurement_noise
        self.sensing = None
        self.constraints = problem.constraints
        self.kinds = [kk for kk in dict.fromkeys(self.constraints.kinds)]
        self.goal_H, self.goal_g = problem.goal.unit_faces
        self.position = list(s.position)
        self.stride = fine_steps // plan.belief.stride
        self.grid = np.arange(0, steps + 1, self.stride)
        self.steps = steps
        self.moment_offset = self.nominal[self.grid]
        self.held = models.model_class(plan.mode, s).held_feedback
        self._maps = {}
        self._out_angles = list(s.output_angles)

    def _functions(self, c):
        fns = self._maps.get(c)
        if fns is None:
            fns = self._maps[c] = self.system.measurement.map(c)
        return fns

    def run(self, noise, acc, keep):
        s, c = self.system, noise.rows
        n = s.n_states
        MEAS = self._functions(c)
        cons, fine, h = self.constraints, self.fine_steps, self.step
        wrap = s.wrap
        b0 = self.problem.start
        e = noise.normal(n) @ sqrt_psd(b0.Sigma)
        d = noise.normal(n) @ sqrt_psd(b0.Lambda)
        loop = _ClosedLoop(s, c, h)
        loop.xh[:c] = self.nominal[0] + d          # the robot's estimate
        loop.x[:c] = loop.xh[:c] + e               # the true state
        loop.P[:c] = b0.Sigma.ravel()              # its filter's covariance
        bad_state = np.zeros(c, dtype=bool)
        bad_ctrl = np.zeros(c, dtype=bool)
        g = 0

        def control(k, xh, i2):
            return self.controls[k] - wrap(xh - self.half[i2]) @ self.gains_T[k]

        def record(i, x, ctrl_bad):
            self._record(acc, i, x, ctrl_bad, bad_state, bad_ctrl, keep)

        def moments(i, x, xh):
            nonlocal g
            dev, ee, dd = wrap(x - self.nominal[i]), wrap(x - xh), wrap(xh - self.nominal[i])
            for key, v in (("x", dev), ("e", ee), ("d", dd)):
                acc["s" + key][g] += v.sum(axis=0)
                acc["s" + key + key][g] += v.T @ v
            g += 1

        x, xh = loop.x[:c], loop.xh[:c]
        record(0, x, cons.control_violations(control(0, xh, 0)))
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
                    if self.measured[k]:
                        P = loop.P[:c].reshape(c, n, n)
                        xh[:], P[:] = self._update(x, xh, P, z @ self.R_roots[k], self.R[k],
                                                   MEAS)
                    if k + 1 < self.n_intervals:      # the control after the update
                        ctrl_bad = ctrl_bad | cons.control_violations(
                            control(k + 1, xh, i2))
                record(i, x, ctrl_bad)
                if i % self.stride == 0:
                    moments(i, x, xh)
        self._finish(acc, x, bad_state, bad_ctrl, keep)

    def _update(self, x, xh, P, v, R, MEAS):
        """The robot's EKF update: ``C`` at its estimate, the innovation's angles wrapped."""
        n, c = x.shape[1], x.shape[0]
        z_true, _ = MEAS(x.T)
        z = np.array(z_true).T + v
        z_hat, C = MEAS(xh.T)
        C = np.array(C).reshape(-1, c, n).transpose(1, 0, 2)
        y = z - np.array(z_hat).T
        if self._out_angles:
            y[:, self._out_angles] = (y[:, self._out_angles] + np.pi) % (2 * np.pi) - np.pi
        CT = np.swapaxes(C, 1, 2)
        S = C @ P @ CT + R
        L = np.swapaxes(np.linalg.solve(S, C @ P), 1, 2)
        xh = xh + np.einsum("cij,cj->ci", L, y)
        IL = np.eye(n) - L @ C
        P = symmetrize(IL @ P @ np.swapaxes(IL, 1, 2) + L @ R @ np.swapaxes(L, 1, 2))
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
    Pm = ca.reshape(P, n, n)
    A0, A1 = lin(xh, u0)[1], lin(xh1, u1)[1]
    dP0 = ca.mtimes(A0, Pm) + ca.mtimes(Pm, A0.T) + D
    Pp = Pm + h * dP0
    P1 = Pm + 0.5 * h * (dP0 + ca.mtimes(A1, Pp) + ca.mtimes(Pp, A1.T) + D)
    one = ca.Function("loop_step", [x, xh, P, dW, uh, xn0, xnm, xn1, un, K, D, h, hold],
                      [x1, xh1, ca.vec(P1), u1], {"cse": True})
    # montecarlo.py is not among the kernel sources: the expression itself keys the cache
    name = "symgbt_loop_" + signature({"system": system.signature, "angles": ang,
                                       "block": block, "expression": str(one)
                                       + str(one.call([ca.SX.sym(f"a{i}", one.sparsity_in(i))
                                                       for i in range(one.n_in())]))})

    def build():
        mapped = one.map(block, [False] * 5 + [True] * 8, [False] * 4)
        args = [ca.MX.sym(f"a{i}", mapped.sparsity_in(i)) for i in range(mapped.n_in())]
        return ca.Function(name, args, mapped(*args))

    return compiled_function(name, build)[0]


class _ClosedLoop:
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
